# hagil-service as two replicas sharing a PostgreSQL registry, with Prometheus and Grafana (and,
# optionally, the Rerun web viewer).
#
#   HAGIL_TOKEN=$(openssl rand -hex 16) docker compose up --build
#                         # gRPC :50051 and :50052 (the two replicas; clients send the token and may list
#                         # both: HagilClient(["127.0.0.1:50051", "127.0.0.1:50052"])), /metrics on
#                         # 127.0.0.1:9464 and :9465, Prometheus :9090, Grafana :3000
#   HAGIL_TOKEN=... HAGIL_RERUN_MODE=connect docker compose --profile rerun up --build
#                         # + Rerun web viewer on :9091 (its gRPC on :9876)
#
# The replicas share one registry in the `postgres` service (not published outside the compose
# network; set POSTGRES_PASSWORD to change its password): a version one replica commits is served by
# both, and one model trains on one replica at a time. The service listens on 0.0.0.0 inside its
# container, so it needs a bearer token (it refuses to serve other hosts unauthenticated); HAGIL_TOKEN
# is that token, with the predict and teach roles.
# Grafana opens the provisioned "hagil-service" dashboard anonymously (admin password: $GRAFANA_ADMIN_PASSWORD,
# default "admin"). See docs/OBSERVABILITY.md and docs/DEPLOY.md. Not run in this repository's CI: it has no
# Docker engine (tests/observability/test_observability_deploy.py checks the file statically).
x-hagil: &hagil
  build: .
  image: hagil-service:latest
  environment: &hagil-env
    HAGIL_SERVER__HOST: 0.0.0.0
    HAGIL_SERVER__PORT: "50051"
    HAGIL_SERVER__DRAIN_SECONDS: "2"
    HAGIL_STORAGE__DATA_DIR: /data
    HAGIL_REGISTRY__URL: postgresql://hagil:${POSTGRES_PASSWORD:-hagil}@postgres:5432/hagil
    HAGIL_OBSERVABILITY__METRICS_PORT: "9464"
    HAGIL_OBSERVABILITY__RERUN__MODE: ${HAGIL_RERUN_MODE:-off}
    HAGIL_OBSERVABILITY__RERUN__URL: rerun+http://rerun:9876/proxy
    HAGIL_SECURITY__TOKENS: '[{"name": "compose", "token_env": "HAGIL_TOKEN", "roles": ["predict", "teach"]}]'
    HAGIL_TOKEN: ${HAGIL_TOKEN:?set HAGIL_TOKEN to the bearer token clients will send}
  command: ["hagil", "serve"]
  depends_on:
    postgres:
      condition: service_healthy
  stop_grace_period: 30s
  restart: unless-stopped

services:
  hagil:
    <<: *hagil
    ports:
      - "50051:50051"
      - "127.0.0.1:9464:9464"  # Prometheus scrapes it inside the compose network
    volumes:
      - hagil-data:/data

  hagil-2:
    <<: *hagil
    ports:
      - "50052:50051"
      - "127.0.0.1:9465:9464"
    volumes:
      - hagil-data-2:/data

  postgres:
    image: postgres:15-bookworm
    environment:
      POSTGRES_USER: hagil
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:-hagil}
      POSTGRES_DB: hagil
    volumes:
      - postgres-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "hagil", "-d", "hagil"]
      interval: 2s
      timeout: 5s
      retries: 30
    restart: unless-stopped

  prometheus:
    image: prom/prometheus:v2.53.0
    command:
      - --config.file=/etc/prometheus/prometheus.yml
      - --storage.tsdb.path=/prometheus
      - --storage.tsdb.retention.time=15d
    volumes:
      - ./deploy/prometheus/prometheus.yml:/etc/prometheus/prometheus.yml:ro
      - ./deploy/prometheus/alerts.yml:/etc/prometheus/alerts.yml:ro
      - prometheus-data:/prometheus
    ports:
      - "9090:9090"
    depends_on:
      - hagil
      - hagil-2
    restart: unless-stopped

  grafana:
    image: grafana/grafana:11.1.0
    environment:
      GF_SECURITY_ADMIN_PASSWORD: ${GRAFANA_ADMIN_PASSWORD:-admin}
      GF_AUTH_ANONYMOUS_ENABLED: "true"
      GF_AUTH_ANONYMOUS_ORG_ROLE: Viewer
      GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH: /var/lib/grafana/dashboards/hagil-service.json
      GF_ANALYTICS_REPORTING_ENABLED: "false"
    volumes:
      - ./deploy/grafana/provisioning:/etc/grafana/provisioning:ro
      - ./deploy/grafana/dashboards:/var/lib/grafana/dashboards:ro
      - grafana-data:/var/lib/grafana
    ports:
      - "3000:3000"
    depends_on:
      - prometheus
    restart: unless-stopped

  # The Rerun viewer of rerun-sdk (already in the service's image), served to the browser; the service
  # streams to it when HAGIL_RERUN_MODE=connect. Only with `--profile rerun`.
  rerun:
    image: hagil-service:latest
    profiles: ["rerun"]
    command: ["rerun", "--serve-web", "--bind", "0.0.0.0", "--port", "9876", "--web-viewer-port", "9090"]
    ports:
      - "9091:9090"
      - "9876:9876"
    restart: unless-stopped

volumes:
  hagil-data:
  hagil-data-2:
  postgres-data:
  prometheus-data:
  grafana-data:
