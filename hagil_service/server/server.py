"""The gRPC server: GestureService, grpc.health.v1 and reflection around one ModelManager.

Start-up order: bind and start serving health (NOT_SERVING), load the models, then SERVING, so
orchestrators can probe the port while a large registry loads. Shutdown order (a drain): health
goes NOT_SERVING and new AddClass get UNAVAILABLE, calls are still served for ``drain_seconds`` so
clients watching health (round_robin over replicas) and readiness probes move away, then new calls
are refused, in-flight calls get the rest of ``grace`` seconds, queued AddClass jobs are dropped
(UNAVAILABLE) and a running one may finish and commit within the same grace.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Sequence
from concurrent import futures

import grpc
from grpc_health.v1 import health, health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection

from hagil_service._proto.hagil.v1 import gesture_service_pb2_grpc as pb_grpc
from hagil_service.common.errors import FailedPreconditionError
from hagil_service.common.ports import port_in_use, port_owner, port_taken_message
from hagil_service.config import HagilSettings
from hagil_service.observability.service import Observability
from hagil_service.server.interceptors import default_interceptors
from hagil_service.server.manager import ModelManager
from hagil_service.server.security.exposure import check_exposure
from hagil_service.server.security.tls import server_credentials
from hagil_service.server.servicer import SERVICE_NAME, GestureServicer
from hagil_service.serving.limits.connections import connection_options
from hagil_service.serving.progress import ProgressWatchdog

log = logging.getLogger("hagil.server")
SERVING = health_pb2.HealthCheckResponse.SERVING
NOT_SERVING = health_pb2.HealthCheckResponse.NOT_SERVING


def _address(host: str, port: int) -> str:
    if ":" in host and not host.startswith("["):
        host = f"[{host}]"
    return f"{host}:{port}"


class HagilServer:
    """Owns the grpc.Server and the ModelManager; ``start`` then ``wait``/``stop``.

    ``interceptors`` default to ``default_interceptors(settings)``; ``credentials`` (TLS) default to
    those of ``settings.security.tls``, an insecure port when it names no certificate.
    """

    def __init__(
        self,
        settings: HagilSettings,
        manager: ModelManager | None = None,
        interceptors: Sequence[grpc.ServerInterceptor] | None = None,
        credentials: grpc.ServerCredentials | None = None,
    ) -> None:
        self.settings = settings
        self.manager = manager or ModelManager(settings)
        self.observability = Observability(settings, self.manager)  # /metrics, Rerun (off by default)
        self.interceptors = list(default_interceptors(settings) if interceptors is None else interceptors)
        self.credentials = (
            credentials if credentials is not None else server_credentials(settings.security.tls)
        )
        self.health = health.HealthServicer(
            experimental_non_blocking=True,
            experimental_thread_pool=futures.ThreadPoolExecutor(
                max_workers=1, thread_name_prefix="hagil-health"
            ),
        )
        self.port = 0
        # an extra plaintext listener (e.g. "unix:/private/dir/sock") with the same interceptors: the
        # web console's gateway forwards HTTP calls through it (hagil_service.server.console)
        self.local_address: str | None = None
        self._server: grpc.Server | None = None
        self._stopped = threading.Event()
        self._stopping = False
        self.progress = ProgressWatchdog(
            [("slot table", self.manager.cache._lock), ("job runner", self.manager.runner._lock)],
            settings.server.progress_stall_seconds,
            self._progress_changed,
        )

    def _progress_changed(self, healthy: bool) -> None:
        if not self._stopping:
            for name in ("", SERVICE_NAME):
                self.health.set(name, SERVING if healthy else NOT_SERVING)

    def start(self) -> int:
        """Bind, serve health as NOT_SERVING, load the models, then SERVING; returns the bound port."""
        s, lim = self.settings.server, self.settings.limits
        options = [
            ("grpc.max_receive_message_length", lim.max_message_bytes),
            ("grpc.max_send_message_length", lim.max_message_bytes),
            # workers > 1: every serving process binds the same port and the kernel spreads
            # connections over them; otherwise a second server on the port must fail to bind
            ("grpc.so_reuseport", 1 if s.workers > 1 else 0),
            *connection_options(s),  # handshake and idle timeouts, connection age, the connection cap
        ]
        server = grpc.server(
            futures.ThreadPoolExecutor(max_workers=s.grpc_threads, thread_name_prefix="hagil-rpc"),
            interceptors=self.interceptors,
            options=options,
            maximum_concurrent_rpcs=lim.max_concurrent_rpcs,
        )
        self.servicer = GestureServicer(self.manager)  # holds the stream admission (caps, timeouts)
        pb_grpc.add_GestureServiceServicer_to_server(self.servicer, server)
        health_pb2_grpc.add_HealthServicer_to_server(self.health, server)
        for name in ("", SERVICE_NAME):
            self.health.set(name, NOT_SERVING)
        if s.reflection:
            reflection.enable_server_reflection(
                (SERVICE_NAME, health.SERVICE_NAME, reflection.SERVICE_NAME), server
            )
        check_exposure(s.host, self.settings.security)  # no unauthenticated non-loopback listener
        address = _address(s.host, s.port)
        if s.port and s.workers <= 1 and port_in_use(s.host, s.port):  # say who, not gRPC's native error
            raise FailedPreconditionError(port_taken_message(s.host, s.port, "--port", "server.port"))
        try:
            if self.credentials is not None:
                port = server.add_secure_port(address, self.credentials)
            else:
                port = server.add_insecure_port(address)
        except RuntimeError as exc:  # gRPC's advice names its variable; ours is the log level
            if s.port and port_owner(s.port):  # taken after all (a dual-stack address, a race)
                raise FailedPreconditionError(
                    port_taken_message(s.host, s.port, "--port", "server.port")
                ) from None
            why = str(exc).replace(
                "set GRPC_VERBOSITY=debug environment variable", "run with --log-level DEBUG"
            )
            raise FailedPreconditionError(f"cannot listen on {address}: {why}") from None
        if not port:
            raise FailedPreconditionError(f"cannot listen on {address} (in use, or not a local address)")
        self.port = port
        if self.local_address and not server.add_insecure_port(self.local_address):
            raise FailedPreconditionError(f"cannot listen on {self.local_address}")
        self.observability.start()  # /metrics before serving, so a port file can name both ports
        server.start()
        self._server = server
        log.info("listening on %s (loading models)", _address(s.host, port))
        t0 = time.perf_counter()
        self.manager.start()
        self.observability.models_loaded()
        for name in ("", SERVICE_NAME):
            self.health.set(name, SERVING)
        self.progress.start()
        log.info("serving on %s after %.1f s", _address(s.host, port), time.perf_counter() - t0)
        return port

    def stop(self, grace: float | None = None) -> None:
        """Drain: NOT_SERVING, refuse new calls, let in-flight calls and training finish within grace."""
        if self._server is None or self._stopped.is_set():
            return
        grace = self.settings.server.grace_seconds if grace is None else grace
        log.info("shutting down (grace %.0f s)", grace)
        self._stopping = True
        self.health.enter_graceful_shutdown()
        self.manager.stop_accepting_jobs()
        drain = min(self.settings.server.drain_seconds, grace)
        time.sleep(drain)  # still serving: clients watching health (round_robin) leave first
        grace -= drain
        done = self._server.stop(grace)
        self.manager.shutdown(grace)
        done.wait(grace + 1)
        self.progress.close()
        self.observability.close()
        self._stopped.set()
        log.info("stopped")

    def wait(self, timeout: float | None = None) -> bool:
        """Block until ``stop`` has finished; True when stopped."""
        return self._stopped.wait(timeout)
