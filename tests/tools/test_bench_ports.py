"""A benchmark's own server never takes the default /metrics port (issue 22, item 13): with the
quick start's `hagil serve` holding 127.0.0.1:9464, `hagil bench service`, `load` and `abuse`
(they all start their server through ``BenchServer``) still start, on a free metrics port."""

from __future__ import annotations

import contextlib
import errno
import socket

from hagil_service.config import DEFAULT_METRICS_PORT
from hagil_tools.bench.server import BenchServer


@contextlib.contextmanager
def something_on_the_default_metrics_port():
    sock = socket.socket()
    try:
        sock.bind(("127.0.0.1", DEFAULT_METRICS_PORT))
        sock.listen(1)
    except OSError as exc:  # already held by something else: as good for this test
        assert exc.errno == errno.EADDRINUSE, exc
    try:
        yield
    finally:
        sock.close()


def test_a_bench_server_starts_beside_a_server_on_the_default_metrics_port(monkeypatch):
    monkeypatch.delenv("HAGIL_OBSERVABILITY__METRICS_PORT", raising=False)  # as in an operator's shell
    with something_on_the_default_metrics_port():
        server = BenchServer({"model_defaults": {"backend": {"name": "precomputed"}}}, prefix="hagil-ports-")
        try:
            assert server.metrics_port not in (None, DEFAULT_METRICS_PORT)
        finally:
            server.close()
        quiet = BenchServer({"observability": {"metrics_port": None}}, prefix="hagil-ports-")
        try:
            assert quiet.metrics_port is None  # or none at all, when the bench asks for none
        finally:
            quiet.close()
