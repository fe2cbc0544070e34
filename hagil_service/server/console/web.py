"""The console's HTTP server: the pages, their assets and the JSON API, with the browser defences.

Standard library only (``http.server``): a bounded number of connection threads (past it: 503), a
bounded body (``Content-Length`` required, at most the gRPC message limit in base64), socket timeouts.
Defences: the API takes no cookies and no token in the URL (``Authorization: Bearer`` only);
state-changing calls need the ``X-Hagil-CSRF`` header and JSON (which a cross-site form or simple
request cannot send) and an Origin, when sent, equal to the page's own; on a loopback address the
Host must be a loopback name (DNS rebinding); every response has a strict Content-Security-Policy.
"""

from __future__ import annotations

import contextlib
import json
import logging
import re
import socket
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Any
from urllib.parse import urlsplit

import grpc

from hagil_service.server.console.gateway import METHODS, PREFIX, Gateway, GatewayError, parse, to_json
from hagil_service.server.console.streams import StreamSessions
from hagil_service.server.security.exposure import LOOPBACK_NAMES, is_loopback

log = logging.getLogger("hagil.console")
CSRF_HEADER = "X-Hagil-CSRF"
CSP = (
    "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data: blob:; "
    "media-src 'self' blob: mediastream:; connect-src 'self'; object-src 'none'; base-uri 'none'; "
    "frame-ancestors 'none'; form-action 'none'"
)
SECURITY_HEADERS = {
    "Content-Security-Policy": CSP,
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",
    "Referrer-Policy": "no-referrer",
    "Cross-Origin-Opener-Policy": "same-origin",
    "Cross-Origin-Resource-Policy": "same-origin",
    "Permissions-Policy": "camera=(self), microphone=(), geolocation=()",
}
TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8", ".css": "text/css"}
STREAM_PATH = re.compile(r"^/v1/StreamPredict/([A-Za-z0-9_-]{1,64})$")


def load_assets() -> dict[str, tuple[bytes, str]]:
    """Every file of the package's static/ folder by URL path (the page is index.html at '/')."""
    out: dict[str, tuple[bytes, str]] = {}
    root = resources.files("hagil_service.server.console") / "static"
    stack = [(root, "/static")]
    while stack:
        folder, prefix = stack.pop()
        for entry in folder.iterdir():
            if entry.is_dir():
                stack.append((entry, f"{prefix}/{entry.name}"))
                continue
            suffix = "." + entry.name.rpartition(".")[2]
            if suffix in TYPES:
                out[f"{prefix}/{entry.name}"] = (entry.read_bytes(), TYPES[suffix])
    out["/"] = out["/static/index.html"]
    return out


class ConsoleHTTPServer(ThreadingHTTPServer):
    daemon_threads = True
    request_queue_size = 64

    def __init__(self, address: tuple[str, int], app: ConsoleApp, max_connections: int) -> None:
        self.address_family = socket.AF_INET6 if ":" in address[0] else socket.AF_INET
        self.app = app
        self._slots = threading.BoundedSemaphore(max_connections)
        super().__init__(address, make_handler(app))

    def process_request(self, request: Any, client_address: Any) -> None:
        if not self._slots.acquire(blocking=False):  # every slot busy: answer 503 on this thread, close
            with contextlib.suppress(OSError):
                request.sendall(
                    b"HTTP/1.1 503 Service Unavailable\r\nContent-Length: 0\r\nConnection: close\r\n\r\n"
                )
            self.shutdown_request(request)
            return
        super().process_request(request, client_address)

    def handle_error(self, request: Any, client_address: Any) -> None:
        """A connection that broke (a failed TLS handshake, a reset): logged, never printed."""
        log.debug("console connection from %s ended with an error", client_address, exc_info=True)

    def process_request_thread(self, request: Any, client_address: Any) -> None:
        try:
            super().process_request_thread(request, client_address)
        finally:
            self._slots.release()


class ConsoleApp:
    """What the handler needs: the gateway, the stream sessions, the assets, the host policy."""

    def __init__(self, gateway: Gateway, max_body_bytes: int, loopback_only_hosts: bool) -> None:
        self.gateway = gateway
        self.streams = StreamSessions(gateway)
        self.assets = load_assets()
        self.max_body_bytes = max_body_bytes
        self.loopback_only_hosts = loopback_only_hosts
        self.frame_timeout_s = 30.0


def _host_name(host_header: str) -> str:
    host = host_header.strip().lower()
    if host.startswith("["):
        return host[1 : host.find("]")] if "]" in host else host
    return host.rpartition(":")[0] if host.count(":") == 1 else host


def make_handler(app: ConsoleApp) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"
        server_version = "hagil-console"
        sys_version = ""
        timeout = 60  # seconds a connection may idle or trickle

        def setup(self) -> None:
            super().setup()
            with contextlib.suppress(OSError):  # headers and body go out at once, not after an ACK wait
                self.connection.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

        def log_message(self, format: str, *args: Any) -> None:
            log.debug("%s %s", self.address_string(), format % args)

        # ----- responses ------------------------------------------------------------------------
        def _headers(self, status: int, ctype: str, length: int | None, cache: str = "no-store") -> None:
            self.send_response(status)
            for k, v in SECURITY_HEADERS.items():
                self.send_header(k, v)
            self.send_header("Content-Type", ctype)
            self.send_header("Cache-Control", cache)
            if length is None:
                self.send_header("Transfer-Encoding", "chunked")
            else:
                self.send_header("Content-Length", str(length))
            self.end_headers()

        def _json(self, status: int, body: Any) -> None:
            data = json.dumps(body, separators=(",", ":")).encode("utf-8")
            self._headers(status, "application/json", len(data))
            self.wfile.write(data)

        def _error(self, err: GatewayError) -> None:
            self._json(err.http_status, err.body())

        # ----- checks ---------------------------------------------------------------------------
        def _check_host(self) -> None:
            if app.loopback_only_hosts:
                name = _host_name(self.headers.get("Host", ""))
                if not (name in LOOPBACK_NAMES or is_loopback(name)):
                    raise GatewayError(
                        grpc.StatusCode.PERMISSION_DENIED,
                        f"Host {self.headers.get('Host', '')!r} is not this loopback console's address",
                    )

        def _check_csrf(self) -> None:
            if self.headers.get(CSRF_HEADER) != "1":
                raise GatewayError(
                    grpc.StatusCode.PERMISSION_DENIED, f"missing the '{CSRF_HEADER}: 1' header (CSRF defence)"
                )
            site = self.headers.get("Sec-Fetch-Site")
            if site not in (None, "same-origin", "none"):
                raise GatewayError(grpc.StatusCode.PERMISSION_DENIED, f"cross-site request ({site})")
            origin = self.headers.get("Origin")
            if origin is not None and urlsplit(origin).netloc.lower() != self.headers.get("Host", "").lower():
                raise GatewayError(
                    grpc.StatusCode.PERMISSION_DENIED, f"Origin {origin!r} is not this console"
                )

        def _body(self) -> bytes:
            ctype = self.headers.get("Content-Type", "").split(";")[0].strip().lower()
            length_text = self.headers.get("Content-Length")
            if self.headers.get("Transfer-Encoding") or length_text is None:
                self.close_connection = True
                raise GatewayError(
                    grpc.StatusCode.INVALID_ARGUMENT, "send a Content-Length (no chunked bodies)"
                )
            try:
                length = int(length_text)
            except ValueError:
                self.close_connection = True
                raise GatewayError(grpc.StatusCode.INVALID_ARGUMENT, "malformed Content-Length") from None
            if length < 0 or length > app.max_body_bytes:
                self.close_connection = True
                raise GatewayError(
                    grpc.StatusCode.RESOURCE_EXHAUSTED,
                    f"request body of {length} bytes; the limit is {app.max_body_bytes}",
                )
            body = self.rfile.read(length)
            if length and ctype != "application/json":
                raise GatewayError(grpc.StatusCode.INVALID_ARGUMENT, "the body must be application/json")
            return body

        def _authorization(self) -> str | None:
            return self.headers.get("Authorization")

        # ----- routes ---------------------------------------------------------------------------
        def do_GET(self) -> None:
            try:
                self._check_host()
            except GatewayError as err:
                return self._error(err)
            path = urlsplit(self.path).path
            asset = app.assets.get(path)
            if asset is None:
                return self._error(GatewayError(grpc.StatusCode.NOT_FOUND, f"no page {path!r}"))
            data, ctype = asset
            self._headers(200, ctype, len(data), cache="no-cache")
            self.wfile.write(data)

        def do_HEAD(self) -> None:
            self._error(GatewayError(grpc.StatusCode.UNIMPLEMENTED, "HEAD is not served"))

        def do_DELETE(self) -> None:
            try:
                self._check_host()
                self._check_csrf()
                self._body()
                match = STREAM_PATH.match(urlsplit(self.path).path)
                if match is None:
                    raise GatewayError(grpc.StatusCode.NOT_FOUND, "DELETE is only for /v1/StreamPredict/<id>")
                app.streams.close(match.group(1), self._authorization())
                self._json(200, {})
            except GatewayError as err:
                self._error(err)

        def do_POST(self) -> None:
            try:
                self._check_host()
                self._check_csrf()
                body = self._body()
                path = urlsplit(self.path).path
                match = STREAM_PATH.match(path)
                if match is not None:
                    return self._frame(match.group(1), body)
                name = path.removeprefix("/v1/") if path.startswith("/v1/") else path.removeprefix(PREFIX)
                info = METHODS.get(name)
                if info is None or name == path:
                    raise GatewayError(grpc.StatusCode.NOT_FOUND, f"no method {path!r}: POST /v1/<Method>")
                if info.client_streaming:
                    return self._open_stream(body)
                request = parse(info.request, body)
                if info.server_streaming:
                    return self._stream(name, request)
                self._json(200, to_json(app.gateway.unary(name, request, self._authorization())))
            except GatewayError as err:
                self._error(err)
            except (BrokenPipeError, ConnectionResetError):  # the caller left (a closed tab)
                self.close_connection = True

        def _open_stream(self, body: bytes) -> None:
            from hagil_service._proto.hagil.v1 import gesture_service_pb2 as pb

            config = parse(pb.StreamConfig, body)
            self._json(200, {"streamId": app.streams.open(config, self._authorization())})

        def _frame(self, sid: str, body: bytes) -> None:
            from hagil_service._proto.hagil.v1 import gesture_service_pb2 as pb

            frame = parse(pb.VideoFrame, body)
            session = app.streams.get(sid, self._authorization())
            self._json(200, to_json(session.frame(frame, app.frame_timeout_s)))

        def _stream(self, name: str, request: Any) -> None:
            """Server streaming as chunked NDJSON, one ``{"result": ...}`` per message (grpc-gateway's
            shape); a status before the first message is the HTTP status, a later one an ``{"error"}``
            line. The caller leaving cancels the call (a queued job is then dropped)."""
            call = app.gateway.server_stream(name, request, self._authorization())
            try:
                try:
                    first = next(call)
                except StopIteration:
                    first = None
                except grpc.RpcError as exc:
                    raise GatewayError.of(exc) from None
                self._headers(200, "application/x-ndjson", None)
                if first is not None:
                    self._chunk({"result": to_json(first)})
                    try:
                        for message in call:
                            self._chunk({"result": to_json(message)})
                    except grpc.RpcError as exc:
                        self._chunk({"error": GatewayError.of(exc).body()})
                self.wfile.write(b"0\r\n\r\n")
            except (BrokenPipeError, ConnectionResetError, TimeoutError):
                log.debug("%s: the HTTP caller left; cancelling the call", name)
                call.cancel()
                self.close_connection = True
            finally:
                if call.is_active():
                    call.cancel()

        def _chunk(self, obj: Any) -> None:
            data = json.dumps(obj, separators=(",", ":")).encode("utf-8") + b"\n"
            self.wfile.write(b"%x\r\n%s\r\n" % (len(data), data))
            self.wfile.flush()

    return Handler
