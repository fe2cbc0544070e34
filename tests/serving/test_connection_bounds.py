"""Silent TCP connections cannot take the server's file descriptors: a connection cap below the
descriptor limit (``server.fd_reserve`` kept for the registry), a handshake timeout, and idle and
age bounds. A real ``hagil serve`` runs under a 256-descriptor limit while 400 sockets sit silent."""

from __future__ import annotations

import contextlib
import json
import os
import resource
import socket
import subprocess
import sys
import time
from pathlib import Path

from hardening_helpers import hands
from service_helpers import write_config

from hagil_client import NO_RETRY, HagilClient
from hagil_service.config import ServerSettings
from hagil_service.serving.limits.connections import connection_cap, connection_options

FD_LIMIT = 256
SILENT = 400

_LAUNCH = (
    "import resource, runpy, sys; N = resource.RLIMIT_NOFILE; "
    f"resource.setrlimit(N, ({FD_LIMIT}, resource.getrlimit(N)[1])); "
    "sys.argv = ['hagil'] + sys.argv[1:]; runpy.run_module('hagil_service.cli.main', run_name='__main__')"
)


@contextlib.contextmanager
def limited_server(tmp_path: Path):
    config = write_config(
        tmp_path / "hagil.yaml",
        {
            "server": {"fd_reserve": 64, "handshake_timeout_seconds": 2, "grace_seconds": 2},
            "storage": {"data_dir": str(tmp_path / "data")},
            "training": {"isolation": "thread"},
            "model_defaults": {
                "backend": {"name": "precomputed"},
                "strategy_params": {"epochs_first": 6, "epochs_incremental": 3},
            },
        },
    )
    port_file = tmp_path / "port.json"
    log = (tmp_path / "server.log").open("wb")
    args = ["serve", "--config", str(config), "--port", "0", "--port-file", str(port_file)]
    proc = subprocess.Popen(
        [sys.executable, "-c", _LAUNCH, *args],
        stdout=log,
        stderr=subprocess.STDOUT,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        deadline = time.monotonic() + 180
        while not port_file.exists():
            assert proc.poll() is None, (tmp_path / "server.log").read_text()[-3000:]
            assert time.monotonic() < deadline, "server did not start"
            time.sleep(0.1)
        yield proc, json.loads(port_file.read_text())["port"]
    finally:
        proc.terminate()
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
        log.close()


def _closed_by_peer(sock: socket.socket) -> bool:
    sock.setblocking(False)
    try:
        while True:
            data = sock.recv(65536)
            if not data:
                return True
    except BlockingIOError:
        return False
    except OSError:
        return True


def test_silent_connections_leave_predict_health_and_the_registry_working(tmp_path):
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft < SILENT + 200:  # this process opens the silent sockets
        resource.setrlimit(resource.RLIMIT_NOFILE, (min(hard, 4096), hard))
    with limited_server(tmp_path) as (proc, port):
        target = f"127.0.0.1:{port}"
        with HagilClient(target, retry=NO_RETRY, timeout=60) as client:
            client.add_class({"a": hands("a"), "b": hands("b")})
            silent = [socket.create_connection(("127.0.0.1", port), timeout=5) for _ in range(SILENT)]
            try:
                held = len(os.listdir(f"/proc/{proc.pid}/fd"))
                assert held < FD_LIMIT - 32, f"the server holds {held} descriptors of {FD_LIMIT}"
                assert client.health() == "SERVING"
                assert client.predict(landmarks=hands("a", 2)).hands[0].label == "a"
                # the registry still opens files (blobs, the catalogue) while the sockets sit there
                assert client.add_class({"c": hands("c")}, model_id="second").version == 1
                deadline = time.monotonic() + 30  # the handshake timeout (2 s) closes every silent one
                while time.monotonic() < deadline and not all(_closed_by_peer(s) for s in silent):
                    time.sleep(0.2)
                assert all(_closed_by_peer(s) for s in silent), "silent connections are still open"
            finally:
                for s in silent:
                    s.close()
        with HagilClient(target, retry=NO_RETRY, timeout=30) as fresh:  # new callers get in again
            assert fresh.predict(landmarks=hands("b", 1)).hands[0].label == "b"


def test_the_connection_cap_keeps_descriptors_for_the_registry():
    soft, _ = resource.getrlimit(resource.RLIMIT_NOFILE)
    s = ServerSettings(max_connections=10**6, fd_reserve=100)
    cap = connection_cap(s)
    assert cap <= soft - 100 and cap >= 1
    assert connection_cap(ServerSettings(max_connections=5)) == 5
    options = dict(connection_options(ServerSettings(handshake_timeout_seconds=3, connection_idle_seconds=7)))
    assert options["grpc.server_handshake_timeout_ms"] == 3000
    assert options["grpc.max_connection_idle_ms"] == 7000
    assert options["grpc.max_connection_age_ms"] > options["grpc.max_connection_idle_ms"]
