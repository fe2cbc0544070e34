"""`hagil serve --workers N`: N serving processes on one port, under one supervisor.

A Predict is mostly Python, and one process runs one thread of Python at a time (the GIL): one
process serves about one core, less once many concurrent calls fight for its GIL. Workers bind the
same port with SO_REUSEPORT (Linux) and the kernel spreads new connections over them. Each worker
is a whole `hagil serve`: it loads the models and follows the shared registry (SQLite, with its
per-model file lock and change counter, or PostgreSQL) exactly like replicas behind a load
balancer, so a version one worker commits is served by all within a fraction of a second.

The supervisor reserves the port (a bound, non-listening SO_REUSEPORT socket, so `--port 0` gives
every worker the same free port), starts the workers, writes the port file once all of them serve,
restarts a worker that dies, and on SIGTERM or Ctrl-C passes the signal on and waits for each to
drain. Limits that say "per server" (decode budget, stream caps, training pool) are per worker.

A worker that dies soon after its start is restarted after a growing pause (1 s, doubling to a
minute) while the other workers keep serving; the supervisor gives up only when every worker keeps
dying. A supervisor killed outright (SIGKILL) cannot stop its workers, so each worker asks the
kernel for a SIGTERM when its parent dies (``PR_SET_PDEATHSIG``, Linux) and also checks that its
supervisor still runs: it drains and exits, and the port is free for a new supervisor.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import ctypes.util
import json
import logging
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from hagil_service.common.errors import FailedPreconditionError
from hagil_service.config import HagilSettings

log = logging.getLogger("hagil.server")
START_TIMEOUT_S = 300.0
RESTART_BACKOFF_S = 1.0  # the first pause before restarting a worker that died soon after its start
MAX_BACKOFF_S = 60.0
CRASH_LOOP = 3  # deaths in a row, each within QUICK_DEATH_S of its start: that worker is crash-looping
QUICK_DEATH_S = 15.0
SUPERVISOR_ENV = "HAGIL_SUPERVISOR_PID"
_PR_SET_PDEATHSIG = 1


def follow_supervisor() -> Callable[[], bool]:
    """In a worker: a SIGTERM from the kernel when the supervisor dies (Linux), and a check that it
    is gone (other systems, and a supervisor that died before the request was made)."""
    supervisor = int(os.environ.get(SUPERVISOR_ENV, "0") or 0)
    if not supervisor:
        return lambda: False
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    return lambda: os.getppid() != supervisor


def reserve_port(host: str, port: int) -> socket.socket:
    """A bound, non-listening SO_REUSEPORT socket on (host, port): workers bind the same port."""
    if not hasattr(socket, "SO_REUSEPORT"):
        raise FailedPreconditionError("server.workers > 1 needs SO_REUSEPORT (Linux); use workers: 1")
    family, _, _, _, address = socket.getaddrinfo(
        host.strip("[]"), port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE
    )[0]
    if port and _listening(family, address):
        # SO_REUSEPORT would let a second deployment share the port and split the traffic
        raise FailedPreconditionError(f"cannot listen on {host}:{port}: something already listens there")
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    try:
        sock.bind(address)
    except OSError as exc:
        sock.close()
        raise FailedPreconditionError(f"cannot listen on {host}:{port}: {exc.strerror}") from None
    return sock


def _listening(family: int, address: tuple[Any, ...]) -> bool:
    host = address[0]
    if host in ("0.0.0.0", "::"):  # a wildcard bind: ask the loopback address of the same family
        host = "127.0.0.1" if family == socket.AF_INET else "::1"
    try:
        with socket.create_connection((host, address[1]), timeout=0.5):
            return True
    except OSError:
        return False


def worker_metrics_port(settings: HagilSettings, index: int) -> int | None:
    """Worker ``index``'s /metrics port: the configured one plus the index (0: any free; None: off)."""
    port = settings.observability.metrics_port
    return port if port is None or port == 0 else port + index


class _Worker:
    def __init__(self, index: int, command: list[str], port_file: Path) -> None:
        self.index = index
        self.command = command
        self.port_file = port_file
        self.proc: subprocess.Popen[bytes] | None = None
        self.started = 0.0
        self.quick_deaths = 0
        self.restart_at: float | None = None  # when a dead worker is started again

    def start(self) -> None:
        self.port_file.unlink(missing_ok=True)
        env = {**os.environ, SUPERVISOR_ENV: str(os.getpid())}  # the worker exits when we die
        self.proc = subprocess.Popen(self.command, env=env)
        self.started = time.monotonic()
        self.restart_at = None

    def info(self) -> dict[str, Any] | None:
        try:
            return dict(json.loads(self.port_file.read_text()))
        except (OSError, ValueError):
            return None


class Supervisor:
    """Starts, watches and stops the workers (see the module docstring)."""

    def __init__(self, settings: HagilSettings, argv: Sequence[str], port_file: Path | None) -> None:
        self.settings = settings
        self.argv = list(argv)
        self.port_file = port_file
        self.stop = threading.Event()
        self._tmp = tempfile.TemporaryDirectory(prefix="hagil-workers-")
        self.workers: list[_Worker] = []
        self._port = 0

    def _command(self, index: int, port: int, port_file: Path) -> list[str]:
        # argparse keeps the last of a repeated flag: these override what the user gave
        metrics = worker_metrics_port(self.settings, index)
        return [sys.executable, "-m", "hagil_service.cli.main", *self.argv,
            "--port", str(port), "--port-file", str(port_file), "--worker-index", str(index),
            "--metrics-port", "off" if metrics is None else str(metrics)]  # fmt: skip

    def run(self) -> int:
        s = self.settings.server
        reserved = reserve_port(s.host, s.port)
        port = reserved.getsockname()[1]
        try:
            root = Path(self._tmp.name)
            for i in range(s.workers):
                pf = root / f"worker-{i}.json"
                self.workers.append(_Worker(i, self._command(i, port, pf), pf))
            for w in self.workers:
                w.start()
            if not self._wait_all_serving():
                return 0 if self.stop.is_set() else 1  # asked to stop while starting: not a failure
            self._write_port_file(port)
            log.info("serving on %s:%d with %d workers", s.host, port, s.workers)
            return self._watch()
        finally:
            self._stop_all()
            reserved.close()
            self._tmp.cleanup()

    def _wait_all_serving(self) -> bool:
        end = time.monotonic() + START_TIMEOUT_S
        while not self.stop.is_set():
            if all(w.info() is not None for w in self.workers):
                return True
            for w in self.workers:
                assert w.proc is not None
                if w.proc.poll() is not None:
                    log.error("worker %d exited with code %s while starting", w.index, w.proc.returncode)
                    return False
            if time.monotonic() > end:
                log.error("workers did not start within %.0f s", START_TIMEOUT_S)
                return False
            time.sleep(0.1)
        return False

    def _watch(self) -> int:
        while not self.stop.wait(0.5):
            now = time.monotonic()
            for w in self.workers:
                assert w.proc is not None
                if w.restart_at is not None:
                    if now >= w.restart_at:
                        w.start()
                        self._rewrite_port_file_when_serving(w)
                    continue
                code = w.proc.poll()
                if code is None:
                    continue
                quick = now - w.started < QUICK_DEATH_S
                w.quick_deaths = w.quick_deaths + 1 if quick else 0
                pause = min(MAX_BACKOFF_S, RESTART_BACKOFF_S * 2 ** max(0, w.quick_deaths - 1))
                w.restart_at = now + pause
                log.error(
                    "worker %d (pid %d) exited with code %s; restarting it in %.0f s%s",
                    w.index,
                    w.proc.pid,
                    code,
                    pause,
                    " (it keeps dying soon after its start; the other workers keep serving)"
                    if w.quick_deaths >= CRASH_LOOP
                    else "",
                )
            if all(w.quick_deaths >= CRASH_LOOP for w in self.workers):
                log.error("every worker keeps dying soon after its start; stopping")
                return 1
        return 0

    def _rewrite_port_file_when_serving(self, worker: _Worker) -> None:
        def wait() -> None:
            end = time.monotonic() + START_TIMEOUT_S
            while worker.info() is None and time.monotonic() < end and not self.stop.is_set():
                time.sleep(0.1)
            if worker.info() is not None and self.workers:
                self._write_port_file(self._port)

        threading.Thread(target=wait, name="hagil-worker-restart", daemon=True).start()

    def _write_port_file(self, port: int) -> None:
        self._port = port
        if self.port_file is None:
            return
        infos = [w.info() or {} for w in self.workers]
        info = {
            "host": self.settings.server.host,
            "port": port,
            "pid": os.getpid(),
            "workers": [{"pid": i.get("pid"), "metrics_port": i.get("metrics_port")} for i in infos],
        }
        if infos and infos[0].get("metrics_port") is not None:
            info["metrics_port"] = infos[0]["metrics_port"]
        tmp = self.port_file.with_name(self.port_file.name + ".tmp")
        tmp.write_text(json.dumps(info))
        tmp.replace(self.port_file)

    def _stop_all(self) -> None:
        """SIGTERM to every worker (each drains), then wait; SIGKILL what outlives its grace."""
        alive = [w.proc for w in self.workers if w.proc is not None and w.proc.poll() is None]
        for p in alive:
            p.send_signal(signal.SIGTERM)
        s = self.settings.server
        end = time.monotonic() + s.grace_seconds + s.drain_seconds + 10
        for p in alive:
            try:
                p.wait(max(0.1, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.error("worker pid %d did not stop within its grace; killing it", p.pid)
                p.kill()
                p.wait(10)


def run_supervisor(settings: HagilSettings, args: argparse.Namespace) -> int:
    supervisor = Supervisor(settings, args.argv, args.port_file)

    def on_signal(signum: int, frame: object) -> None:
        log.info("received %s; stopping the workers", signal.Signals(signum).name)
        supervisor.stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    return supervisor.run()
