"""Bounds on client connections, so silent or idle sockets cannot take the server's file descriptors.

Without them a TCP connection that never speaks stays open for gRPC's 120 s handshake default, and
one that did speak stays open forever: 1,100 silent sockets against a 1,024-descriptor limit stopped
Predict and health, and the registry's next file open failed with EMFILE. Here:

- a handshake (TLS and the HTTP/2 preface) must finish within ``handshake_timeout_seconds``;
- a connection with no call for ``connection_idle_seconds`` is closed (clients reconnect on demand);
- a connection older than ``connection_max_age_seconds`` is asked to go away, its calls get
  ``connection_age_grace_seconds`` to end (so load spreads again over replicas);
- at most ``max_connections`` are held at once, and never more than the descriptors left after
  ``fd_reserve`` are kept back for the registry, models and logs: a connection past the cap is
  accepted and closed at once.
"""

from __future__ import annotations

import logging
import os
import resource

from hagil_service.config import ServerSettings

log = logging.getLogger("hagil.server")


def open_fds() -> int:
    """Descriptors this process holds now (Linux; 0 where /proc is missing)."""
    try:
        return len(os.listdir("/proc/self/fd"))
    except OSError:
        return 0


def connection_cap(s: ServerSettings) -> int:
    """``max_connections``, lowered so the registry keeps ``fd_reserve`` descriptors."""
    soft, _ = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft == resource.RLIM_INFINITY:
        return s.max_connections
    left = soft - open_fds() - s.fd_reserve
    cap = max(1, min(s.max_connections, left))
    if cap < s.max_connections:
        log.warning(
            "at most %d client connections (the file-descriptor limit is %d, %d are open, %d kept for the "
            "registry: server.fd_reserve); raise `ulimit -n` to allow server.max_connections (%d)",
            cap,
            soft,
            open_fds(),
            s.fd_reserve,
            s.max_connections,
        )
    return cap


def connection_options(s: ServerSettings) -> list[tuple[str, int]]:
    """gRPC server channel arguments for the bounds above."""
    return [
        ("grpc.max_allowed_incoming_connections", connection_cap(s)),
        ("grpc.server_handshake_timeout_ms", int(s.handshake_timeout_seconds * 1000)),
        ("grpc.max_connection_idle_ms", int(s.connection_idle_seconds * 1000)),
        ("grpc.max_connection_age_ms", int(s.connection_max_age_seconds * 1000)),
        ("grpc.max_connection_age_grace_ms", int(s.connection_age_grace_seconds * 1000)),
    ]
