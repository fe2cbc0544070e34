# Prometheus for docker-compose.yml: scrapes hagil-service's /metrics (port 9464, off the gRPC port).
global:
  scrape_interval: 15s
  evaluation_interval: 15s

rule_files:
  - alerts.yml  # relative to this file (both are mounted in /etc/prometheus)

scrape_configs:
  - job_name: hagil
    static_configs:
      - targets: ["hagil:9464", "hagil-2:9464"]  # the two replicas
        labels:
          app: hagil-service  # not "service": the metrics have their own (the gRPC service name)
    # When hagil-service requires a token on /metrics (observability.metrics_token_file):
    # authorization:
    #   credentials_file: /etc/prometheus/hagil-metrics-token

  - job_name: prometheus
    static_configs:
      - targets: ["localhost:9090"]
