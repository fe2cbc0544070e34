"""Observability: Prometheus metrics, Rerun recordings, and the hooks the service calls.

``metrics`` holds the process-wide Prometheus metrics (prometheus-client's default registry, so
process and GC collectors come along), the gRPC interceptor and the ``/metrics`` server;
``rerun_log`` logs what the model sees and how accuracy evolves, off the request path;
``hooks`` is the small interface the ModelManager calls, so the service imports neither.
Nothing here imports torch or rerun at module import time.
"""
