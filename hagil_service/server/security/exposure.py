"""The listen policy: a server reachable from other machines must authenticate its callers.

Robots on a shared network must not rewrite each other's models, so ``check_exposure`` refuses to
start a server on a non-loopback address with neither bearer tokens nor mutual TLS, unless
``security.allow_insecure_no_auth`` (``hagil serve --allow-insecure-no-auth``) says so explicitly.
"""

from __future__ import annotations

import ipaddress
import logging

from hagil_service.common.errors import FailedPreconditionError
from hagil_service.config.security import SecuritySettings

log = logging.getLogger("hagil.security")
LOOPBACK_NAMES = frozenset({"localhost", "localhost.localdomain", "ip6-localhost", "ip6-loopback"})


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and localhost; False for wildcards (0.0.0.0, ::, '') and others."""
    h = host.strip().strip("[]").lower()
    if h in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(h).is_loopback
    except ValueError:
        return False  # any other host name may resolve to a public address


def split_target(target: str) -> tuple[str, int]:
    """("host", port) of "host:port", "[v6]:port" or "dns:///host:port"; ValueError if malformed."""
    t = target.removeprefix("dns:///").removeprefix("ipv4:").removeprefix("ipv6:")
    host, sep, port = t.rpartition(":")
    if not sep or not port.isdigit() or not host:
        raise ValueError(f"not HOST:PORT: {target!r}")
    return host.strip("[]"), int(port)


def check_exposure(host: str, security: SecuritySettings) -> None:
    """Refuse (FailedPreconditionError) an unauthenticated listener on a non-loopback address."""
    if is_loopback(host):
        return
    authenticated = security.auth_enabled or security.tls.mutual
    if not authenticated:
        if not security.allow_insecure_no_auth:
            raise FailedPreconditionError(
                f"refusing to listen on {host!r} without authentication: anyone on the network could "
                "teach or roll back models. Configure security.tokens (bearer tokens) or mutual TLS, "
                "or pass --allow-insecure-no-auth (security.allow_insecure_no_auth) to accept the risk"
            )
        log.warning("listening on %s WITHOUT authentication (allow_insecure_no_auth)", host)
    if security.auth_enabled and not security.tls.enabled:
        log.warning("bearer tokens travel in plaintext on %s: configure security.tls for other hosts", host)
