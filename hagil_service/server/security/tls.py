"""Server TLS and mutual-TLS credentials from PEM files (clients: ``hagil_client.auth``).

Files are read once at start-up; a missing or unreadable file is a configuration error that names
the file, so the server never falls back to plaintext silently.
"""

from __future__ import annotations

from pathlib import Path

import grpc

from hagil_service.common.errors import InvalidInputError
from hagil_service.config.security import TlsSettings


def _read(path: Path, what: str) -> bytes:
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise InvalidInputError(f"tls: cannot read the {what} {path}: {exc.strerror or exc}") from None
    if b"-----BEGIN" not in data:
        raise InvalidInputError(f"tls: the {what} {path} is not PEM")
    return data


def server_credentials(tls: TlsSettings) -> grpc.ServerCredentials | None:
    """Credentials for ``add_secure_port``; None when TLS is off (no certificate configured)."""
    if not tls.enabled:
        return None
    assert tls.cert_file is not None and tls.key_file is not None
    pair = (_read(tls.key_file, "private key"), _read(tls.cert_file, "certificate"))
    client_ca = _read(tls.client_ca_file, "client CA bundle") if tls.client_ca_file else None
    return grpc.ssl_server_credentials(
        [pair],
        root_certificates=client_ca,
        require_client_auth=client_ca is not None and tls.require_client_cert,
    )
