# The service's config file (mounted at /etc/hagil/config.yaml). Secrets (the registry URL with its
# password, the bearer token) come from the Secret as environment variables, never from here.
apiVersion: v1
kind: ConfigMap
metadata:
  name: hagil-config
data:
  config.yaml: |
    server:
      host: 0.0.0.0
      port: 50051
      grace_seconds: 20   # in-flight calls and a running AddClass get this long on SIGTERM
      drain_seconds: 5    # NOT_SERVING but still serving: endpoints and clients move away first
    registry:
      # url: from the Secret (HAGIL_REGISTRY__URL)
      pool_size: 8
      recheck_seconds: 5  # safety net beside LISTEN/NOTIFY
    storage:
      data_dir: /data     # unused by the PostgreSQL registry; scratch space
    training:
      isolation: process
      workers: 1
    observability:
      metrics_port: 9464
    security:
      tokens:
        - name: kubernetes
          token_env: HAGIL_TOKEN
          roles: [predict, teach]
