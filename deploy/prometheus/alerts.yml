# Alerts on hagil-service's metrics (checked by `promtool check rules` in tests/observability/test_observability_deploy.py).
groups:
  - name: hagil-service
    rules:
      - alert: HagilDown
        expr: up{job="hagil"} == 0
        for: 2m
        labels:
          severity: critical
        annotations:
          summary: "hagil-service {{ $labels.instance }} is not answering /metrics"

      - alert: HagilHighErrorRatio
        expr: |
          sum(rate(hagil_rpc_requests_total{service="hagil.v1.GestureService", code!~"OK|NOT_FOUND|INVALID_ARGUMENT|ALREADY_EXISTS"}[5m]))
            / clamp_min(sum(rate(hagil_rpc_requests_total{service="hagil.v1.GestureService"}[5m])), 1e-9)
            > 0.05
        for: 5m
        labels:
          severity: warning
        annotations:
          summary: "More than 5 % of GestureService calls fail on the server side"

      - alert: HagilPredictSlow
        expr: |
          histogram_quantile(0.99, sum by (le) (rate(hagil_rpc_duration_seconds_bucket{rpc="Predict", code="OK"}[5m])))
            > 0.25
        for: 10m
        labels:
          severity: warning
        annotations:
          summary: "Predict p99 latency above 250 ms for 10 minutes"

      - alert: HagilTrainingFailures
        expr: sum by (strategy) (increase(hagil_training_jobs_completed_total{outcome="failed"}[1h])) > 3
        labels:
          severity: warning
        annotations:
          summary: "More than 3 AddClass jobs failed in the last hour ({{ $labels.strategy }})"

      - alert: HagilTrainingQueueBacklog
        expr: max by (model_id) (hagil_training_queue_length) >= 8
        for: 15m
        labels:
          severity: warning
        annotations:
          summary: "Model {{ $labels.model_id }} has 8 or more AddClass jobs waiting for 15 minutes"
