"""Client credentials: bearer-token metadata and TLS / mutual-TLS channel credentials.

creds = tls_credentials(ca_file="ca.pem")                       # server-authenticated TLS
client = HagilClient("robot-host:50051", credentials=creds, metadata=bearer("..."))
"""

from __future__ import annotations

import os
from pathlib import Path

import grpc

TOKEN_ENV = "HAGIL_TOKEN"


def bearer(token: str) -> tuple[tuple[str, str], ...]:
    """Call metadata that authenticates with ``token`` (``authorization: Bearer <token>``)."""
    token = token.strip()
    if not token:
        raise ValueError("empty token")
    return (("authorization", f"Bearer {token}"),)


def token_from(path: str | os.PathLike[str] | None = None) -> str | None:
    """The token in ``path`` (a file), else in ``$HAGIL_TOKEN``, else None."""
    if path is not None:
        return Path(path).read_text(encoding="utf-8").strip()
    return os.environ.get(TOKEN_ENV, "").strip() or None


def tls_credentials(
    ca_file: str | os.PathLike[str] | None = None,
    cert_file: str | os.PathLike[str] | None = None,
    key_file: str | os.PathLike[str] | None = None,
) -> grpc.ChannelCredentials:
    """Trust ``ca_file`` (default: the system's roots); add a certificate and key for mutual TLS."""
    if (cert_file is None) != (key_file is None):
        raise ValueError("give both a client certificate and its key, or neither")

    def read(p: str | os.PathLike[str] | None) -> bytes | None:
        return None if p is None else Path(p).read_bytes()

    return grpc.ssl_channel_credentials(
        root_certificates=read(ca_file), private_key=read(key_file), certificate_chain=read(cert_file)
    )
