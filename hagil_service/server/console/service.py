"""Wiring of the console into ``hagil serve``: a private loopback gRPC listener, the HTTP server.

``ConsoleService(server)`` is made before ``server.start()``: it checks the console's address with the
gRPC listen policy (``check_exposure``: loopback, or authenticated) and gives the server an extra
listener on a Unix socket in a fresh 0700 directory, which only this user can reach; ``start()``
(after the server's) opens the HTTP port. With ``security.tls`` the console speaks HTTPS with the
same certificate, and with a client CA it asks browsers for client certificates as gRPC does.
"""

from __future__ import annotations

import logging
import shutil
import ssl
import tempfile
import threading
from pathlib import Path
from typing import TYPE_CHECKING

from hagil_service.common.errors import FailedPreconditionError
from hagil_service.config.security import TlsSettings
from hagil_service.server.console.gateway import Gateway
from hagil_service.server.console.web import ConsoleApp, ConsoleHTTPServer
from hagil_service.server.security.exposure import check_exposure, is_loopback

if TYPE_CHECKING:
    from hagil_service.server.server import HagilServer

log = logging.getLogger("hagil.console")
MAX_CONNECTIONS = 32
BASE64_SLACK = 1 << 20


def tls_context(tls: TlsSettings) -> ssl.SSLContext | None:
    if not tls.enabled:
        return None
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    ctx.minimum_version = ssl.TLSVersion.TLSv1_2
    ctx.load_cert_chain(str(tls.cert_file), str(tls.key_file))
    if tls.client_ca_file is not None:
        ctx.load_verify_locations(str(tls.client_ca_file))
        ctx.verify_mode = ssl.CERT_REQUIRED if tls.require_client_cert else ssl.CERT_OPTIONAL
    return ctx


class ConsoleService:
    def __init__(self, server: HagilServer) -> None:
        s = server.settings.server
        self.settings = server.settings
        self.host = s.console_host or s.host
        self.port = s.console_port or 0
        check_exposure(self.host, server.settings.security)  # the gRPC rule: loopback, or authenticated
        self._dir = Path(tempfile.mkdtemp(prefix="hagil-console-"))  # mode 0700
        self.grpc_target = f"unix:{self._dir / 'grpc.sock'}"
        server.local_address = self.grpc_target
        self._httpd: ConsoleHTTPServer | None = None
        self._thread: threading.Thread | None = None

    def start(self) -> int:
        """Serve HTTP(S); the bound port."""
        limit = self.settings.limits.max_message_bytes
        gateway = Gateway(self.grpc_target, limit)
        app = ConsoleApp(gateway, limit * 4 // 3 + BASE64_SLACK, loopback_only_hosts=is_loopback(self.host))
        try:
            httpd = ConsoleHTTPServer((self.host.strip("[]"), self.port), app, MAX_CONNECTIONS)
        except OSError as exc:
            gateway.close()
            raise FailedPreconditionError(
                f"console: cannot listen on {self.host}:{self.port}: {exc}"
            ) from None
        ctx = tls_context(self.settings.security.tls)
        if ctx is not None:  # the handshake runs on the connection's own thread, not the accept loop
            httpd.socket = ctx.wrap_socket(httpd.socket, server_side=True, do_handshake_on_connect=False)
        self._httpd = httpd
        self.port = httpd.server_address[1]
        self._thread = threading.Thread(target=httpd.serve_forever, name="hagil-console", daemon=True)
        self._thread.start()
        scheme = "https" if ctx is not None else "http"
        log.info("web console on %s://%s:%d/", scheme, self.host, self.port)
        return self.port

    def stop(self) -> None:
        if self._httpd is not None:
            self._httpd.shutdown()
            self._httpd.app.streams.close_all()
            self._httpd.server_close()
            self._httpd.app.gateway.close()
            self._httpd = None
        shutil.rmtree(self._dir, ignore_errors=True)
