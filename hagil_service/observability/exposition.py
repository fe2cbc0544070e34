"""The ``/metrics`` HTTP endpoint (prometheus-client's WSGI app on its own port), optionally
behind a bearer token. Knows nothing of what the metrics are."""

from __future__ import annotations

import errno
import hashlib
import logging
import threading
from typing import Any

from prometheus_client import REGISTRY, CollectorRegistry

log = logging.getLogger("hagil.metrics")


def bearer_guard(app: Any, token: str) -> Any:
    """WSGI middleware: 401 unless the request carries ``Authorization: Bearer <token>``."""
    import hmac

    expected = hashlib.sha256(f"Bearer {token}".encode()).digest()

    def guarded(environ: dict[str, Any], start_response: Any) -> Any:
        got = hashlib.sha256(environ.get("HTTP_AUTHORIZATION", "").encode()).digest()
        if not hmac.compare_digest(got, expected):
            start_response(
                "401 Unauthorized",
                [("WWW-Authenticate", 'Bearer realm="hagil metrics"'), ("Content-Type", "text/plain")],
            )
            return [b"/metrics needs 'Authorization: Bearer <token>' (observability.metrics_token_*)\n"]
        return app(environ, start_response)

    return guarded


def _serve_wsgi(host: str, port: int, app: Any) -> tuple[Any, threading.Thread]:
    """prometheus_client's start_wsgi_server, but serving ``app`` (so it can be wrapped)."""
    import socket
    from wsgiref.simple_server import WSGIRequestHandler, make_server

    from prometheus_client.exposition import ThreadingWSGIServer

    class Server(ThreadingWSGIServer):
        address_family = socket.AF_INET6 if ":" in host else socket.AF_INET

    class QuietHandler(WSGIRequestHandler):
        def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 - the stdlib's name
            pass

    httpd = make_server(host, port, app, Server, handler_class=QuietHandler)
    thread = threading.Thread(target=httpd.serve_forever, name="hagil-metrics", daemon=True)
    thread.start()
    return httpd, thread


class MetricsServer:
    """The ``/metrics`` HTTP endpoint on its own port (0 picks a free one), in a daemon thread;
    with ``token``, only for requests that bear it (Prometheus: ``authorization.credentials_file``)."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 9464,
        registry: CollectorRegistry = REGISTRY,
        token: str | None = None,
    ):
        from prometheus_client import make_wsgi_app

        host = host.strip("[]")
        app = make_wsgi_app(registry)
        try:
            self._httpd, self._thread = _serve_wsgi(host, port, bearer_guard(app, token) if token else app)
        except OSError as exc:
            from hagil_service.common.errors import FailedPreconditionError

            if exc.errno == errno.EADDRINUSE:
                from hagil_service.common.ports import port_taken_message

                taken = port_taken_message(host, port, "--metrics-port", "observability.metrics_port")
                raise FailedPreconditionError(
                    f"cannot serve /metrics: {taken}, or --metrics-port off"
                ) from None
            raise FailedPreconditionError(f"cannot serve /metrics on {host}:{port}: {exc}") from None
        self.host = host
        self.port = int(self._httpd.server_port)
        log.info("metrics on http://%s:%d/metrics", host, self.port)

    def close(self) -> None:
        self._httpd.shutdown()
        self._httpd.server_close()
