"""Shared pieces of the security, limits, crash, fuzz and load tests.

Synthetic landmarks (one random hand shape per class plus noise: separable, no dataset needed), an
in-process server on a free loopback port, and throwaway certificates made with ``cryptography``.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import ipaddress
import threading
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hagil_service.config import HagilSettings, load_settings
from hagil_service.training.workers import InlineExecutor


def epochs(first: int, incremental: int) -> dict[str, Any]:
    """``model_defaults`` training ``first`` epochs on a model's first task, ``incremental`` after:
    iCaRL, which trains (the default, ncm, has no epochs to count, stop or watch)."""
    return {
        "strategy": "icarl",
        "strategy_params": {"epochs_first": first, "epochs_incremental": incremental},
    }


FAST_TRAINING = epochs(6, 3)


def hands(cls: str, n: int = 12, seed: int = 0, dims: int = 3) -> np.ndarray:
    """``n`` hands of class ``cls``: its own random shape (fixed by the name) plus small noise."""
    shape = np.random.default_rng(zlib.crc32(cls.encode())).uniform(0.1, 0.9, (21, dims))
    noise = np.random.default_rng(seed).normal(0.0, 0.01, (n, 21, dims))
    return (shape[None] + noise).astype(np.float32)


def settings(tmp_path: Path, **overrides: Any) -> HagilSettings:
    """Loopback, free port, inline training with few epochs; ``overrides`` merge per section."""
    base: dict[str, Any] = {
        "server": {"port": 0, "grace_seconds": 2},
        "storage": {"data_dir": tmp_path / "data"},
        "training": {"isolation": "thread"},
        "model_defaults": FAST_TRAINING,
    }
    for key, value in overrides.items():
        base[key] = {**base.get(key, {}), **value} if isinstance(value, dict) else value
    return load_settings(None, **base)


class GatedExecutor(InlineExecutor):
    """Inline training that waits at ``gate``: a job stays "training" until the test opens it
    (``seconds`` at most; ``strict``: a gate that never opened fails the job, else it trains then).
    ``entered`` is set, and ``started`` released, by each job that reaches the gate."""

    def __init__(self, seconds: float = 30.0, strict: bool = True) -> None:
        super().__init__()
        self.gate = threading.Event()
        self.entered = threading.Event()
        self.started = threading.Semaphore(0)
        self.seconds, self.strict = seconds, strict

    def train(self, request: Any, progress: Any = None) -> Any:
        self.entered.set()
        self.started.release()
        opened = self.gate.wait(self.seconds)
        assert opened or not self.strict, "gate never opened"
        return super().train(request, progress)


@contextlib.contextmanager
def running(config: HagilSettings, grace: float = 1.0, **kwargs: Any) -> Iterator[Any]:
    """A started HagilServer (in this process), stopped on exit with ``grace`` seconds for what
    runs; yields it (``.port``)."""
    from hagil_service.server.server import HagilServer

    server = HagilServer(config, **kwargs)
    server.start()
    try:
        yield server
    finally:
        server.stop(grace)


@contextlib.contextmanager
def serving_at(tmp_path: Path, **overrides: Any) -> Iterator[str]:
    """``running(settings(tmp_path, **overrides))``, yielding the address a client dials."""
    with running(settings(tmp_path, **overrides)) as server:
        yield f"127.0.0.1:{server.port}"


@dataclass
class Pki:
    """A throwaway CA, a server certificate for 127.0.0.1 / localhost, and a client certificate."""

    ca: Path
    server_cert: Path
    server_key: Path
    client_cert: Path
    client_key: Path
    other_ca: Path  # a CA nobody's certificate chains to


def make_pki(root: Path) -> Pki:
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    root.mkdir(parents=True, exist_ok=True)
    now = dt.datetime.now(dt.UTC)

    def name(cn: str) -> x509.Name:
        return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])

    def write_key(key: ec.EllipticCurvePrivateKey, path: Path) -> Path:
        path.write_bytes(
            key.private_bytes(
                serialization.Encoding.PEM,
                serialization.PrivateFormat.PKCS8,
                serialization.NoEncryption(),
            )
        )
        return path

    def write_cert(cert: x509.Certificate, path: Path) -> Path:
        path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        return path

    def make_ca(cn: str) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (
            x509.CertificateBuilder()
            .subject_name(name(cn))
            .issuer_name(name(cn))
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(now + dt.timedelta(days=1))
            .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
            .sign(key, hashes.SHA256())
        )
        return key, cert

    def leaf(
        ca_key: ec.EllipticCurvePrivateKey, ca_cert: x509.Certificate, cn: str, server: bool
    ) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
        key = ec.generate_private_key(ec.SECP256R1())
        builder = (
            x509.CertificateBuilder()
            .subject_name(name(cn))
            .issuer_name(ca_cert.subject)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(now + dt.timedelta(days=1))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(
                x509.ExtendedKeyUsage(
                    [ExtendedKeyUsageOID.SERVER_AUTH if server else ExtendedKeyUsageOID.CLIENT_AUTH]
                ),
                critical=False,
            )
        )
        if server:
            builder = builder.add_extension(
                x509.SubjectAlternativeName(
                    [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
                ),
                critical=False,
            )
        return key, builder.sign(ca_key, hashes.SHA256())

    ca_key, ca_cert = make_ca("hagil test CA")
    _, other_cert = make_ca("some other CA")
    s_key, s_cert = leaf(ca_key, ca_cert, "localhost", server=True)
    c_key, c_cert = leaf(ca_key, ca_cert, "robot-1", server=False)
    return Pki(
        ca=write_cert(ca_cert, root / "ca.pem"),
        server_cert=write_cert(s_cert, root / "server.pem"),
        server_key=write_key(s_key, root / "server.key"),
        client_cert=write_cert(c_cert, root / "client.pem"),
        client_key=write_key(c_key, root / "client.key"),
        other_ca=write_cert(other_cert, root / "other-ca.pem"),
    )
