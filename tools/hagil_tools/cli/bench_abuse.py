"""Abuse: bounded loops of each hostile-caller attack (issue 11) while an honest client predicts.

    hagil bench abuse [--duration S] [--target HOST:PORT] --json out.json

Starts `hagil serve` with tokens (or uses ``--target`` with ``--token-file``s), then runs each
attack in turn with a predict-only token (a teach token only where the attack needs one, said
so in its entry): response amplification, decompression bombs, a many-image request with a short
deadline, idle streams, cancelled streams, phantom models, id leaks to a scoped token, ids with a
final newline, a huge smoothing window, look-alike class names, garbage bytes without a token; and
the serving attacks of issue 22 (``bench_abuse_serving``): the lock-order load, oversized stream
frames, concurrent near-limit answers, silent connections past the descriptor limit, a huge subject
tag.
Beside them an honest client calls Predict (one hand) and a prober calls the health check. Reported:
``peak_rss_mb``, ``honest_p99_ms``, ``honest_errors``, ``health_failures``,
``cpu_after_deadline_s`` (server CPU seconds per call spent after the call's deadline, beyond the
honest load), ``phantom_models``, ``ids_leaked``, ``stuck_jobs`` (jobs left open by the lock-order
load), and one entry per attack with its status codes.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import threading
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from hagil_tools.bench.server import BenchServer
from hagil_tools.cli.bench_abuse_attacks import (
    ATTACK,
    HONEST,
    SCOPED,
    SECRET_MODELS,
    TARGETS,
    TEACH,
    Attacks,
    hands,
)
from hagil_tools.cli.bench_abuse_serving import ServingAttacks


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--duration", type=float, default=40.0, help="seconds of attacks in all (split between them)"
    )
    p.add_argument("--target", help="a running server on loopback (default: start one)")
    p.add_argument("--json", type=Path, default=None)


def _Server() -> BenchServer:  # noqa: N802
    """`hagil serve` with the bench's tokens on a free loopback port and a temporary data dir."""
    tokens = [
        {"name": "teacher", "token": TEACH, "roles": ["teach"]},
        {"name": "attacker", "token": ATTACK, "roles": ["predict"]},
        {"name": "honest", "token": HONEST, "roles": ["predict"]},
        {"name": "robot", "token": SCOPED, "roles": ["predict"], "models": ["robot-1", "robot-1-*"]},
    ]
    config = {
        "server": {"grace_seconds": 2},
        "training": {"isolation": "thread"},
        "limits": {"stream_first_message_seconds": 2.0, "stream_idle_seconds": 5.0, "max_models": 7},
        "model_defaults": {"strategy_params": {"epochs_first": 2, "epochs_incremental": 2}},
        "security": {"tokens": tokens},
    }
    # 1,024 descriptors, as on many hosts: the silent-connection attack opens more than that
    return BenchServer(config, prefix="hagil-abuse-", stop_timeout=30, max_open_files=1024)


def _rss_mib(proc: Any) -> float:
    """The resident memory of ``proc`` (a psutil.Process; None: not watched, 0) in MiB."""
    return proc.memory_info().rss / 2**20 if proc else 0.0


def _cpu_seconds(proc: Any) -> float:
    """The CPU time ``proc`` used so far (user + system; None: not watched, 0)."""
    if proc is None:
        return 0.0
    t = proc.cpu_times()
    return float(t.user + t.system)


class _Watch(threading.Thread):
    """Peak RSS and CPU time of the server, the honest client's latencies, and health checks."""

    def __init__(self, target: str, pid: int | None) -> None:
        super().__init__(daemon=True)
        import grpc
        import psutil
        from grpc_health.v1 import health_pb2, health_pb2_grpc

        from hagil_service._proto.hagil.v1 import gesture_service_pb2 as pb
        from hagil_service._proto.hagil.v1 import gesture_service_pb2_grpc as pb_grpc

        self.proc = psutil.Process(pid) if pid else None
        self.channel = grpc.insecure_channel(target)
        self.stub = pb_grpc.GestureServiceStub(self.channel)
        self.health = health_pb2_grpc.HealthStub(self.channel)
        self.check = health_pb2.HealthCheckRequest()
        req = pb.PredictRequest(model_id="default")
        req.landmarks.dims = 3
        req.landmarks.values.extend(hands("a", 1).ravel().tolist())
        self.request = req
        self.md = (("authorization", f"Bearer {HONEST}"),)
        self.latencies: list[float] = []
        self.times: list[float] = []  # perf_counter at each honest call's start
        self.errors: Counter[str] = Counter()
        self.health_failures = 0
        self.peak_rss = self.rss()
        self.stop = threading.Event()

    def rss(self) -> float:
        return _rss_mib(self.proc)

    def cpu(self) -> float:
        return _cpu_seconds(self.proc)

    def run(self) -> None:
        import grpc

        tick = 0
        while not self.stop.wait(0.02):
            tick += 1
            t0 = time.perf_counter()
            try:
                self.stub.Predict(self.request, timeout=2, metadata=self.md)
                self.latencies.append(time.perf_counter() - t0)
                self.times.append(t0)
            except grpc.RpcError as exc:
                self.errors[exc.code().name] += 1
            if tick % 10 == 0:
                try:
                    ok = self.health.Check(self.check, timeout=1).status == 1
                except grpc.RpcError:
                    ok = False
                self.health_failures += not ok
                with contextlib.suppress(Exception):
                    self.peak_rss = max(self.peak_rss, self.rss())


def _watch_process(target: str, pid: int | None, stop: Any, conn: Any) -> None:
    watch = _Watch(target, pid)
    watch.start()
    conn.send("ready")
    stop.wait()
    watch.stop.set()
    watch.join(10)
    conn.send(
        {
            "latencies": watch.latencies,
            "times": watch.times,
            "errors": dict(watch.errors),
            "health_failures": watch.health_failures,
            "peak_rss": watch.peak_rss,
        }
    )


class _HonestClient:
    """The honest client and the health prober in a process of their own, so the attackers' threads
    (and their GIL) in this process do not slow them; the server's CPU is read from here."""

    def __init__(self, target: str, pid: int | None) -> None:
        import multiprocessing

        import psutil

        ctx = multiprocessing.get_context("spawn")
        self.stop = ctx.Event()
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_watch_process, args=(target, pid, self.stop, child), daemon=True)
        self.proc.start()
        if not self.conn.poll(120) or self.conn.recv() != "ready":
            raise RuntimeError("the honest client did not start")
        self.server = psutil.Process(pid) if pid else None

    def rss(self) -> float:
        return _rss_mib(self.server)

    def cpu(self) -> float:
        return _cpu_seconds(self.server)

    def finish(self) -> dict[str, Any]:
        self.stop.set()
        if not self.conn.poll(60):
            raise RuntimeError("the honest client did not report")
        result: dict[str, Any] = self.conn.recv()
        self.proc.join(10)
        return result


def _setup(target: str) -> None:
    from hagil_client import NO_RETRY, HagilClient
    from hagil_client.auth import bearer

    with HagilClient(target, retry=NO_RETRY, timeout=600, metadata=bearer(TEACH)) as c:
        c.wait_until_serving(120)
        known = {m.model_id for m in c.list_models() if m.current_version}
        for model_id in ("default", "robot-1", *SECRET_MODELS):
            if model_id not in known:
                c.add_class({k: hands(k, 20) for k in ("a", "b")}, model_id=model_id)
        if "wide" not in known:  # 100 classes with 128-character names: the amplification target
            names = [f"{i:03d}-" + "n" * 124 for i in range(100)]
            c.add_class({n: hands(n, 3) for n in names}, model_id="wide")


def run(args: argparse.Namespace) -> int:
    from hagil_service.server.security.exposure import split_target
    from hagil_tools.cli.bench import emit
    from hagil_tools.cli.bench_load import _server_pid

    server = None if args.target else _Server()
    target = args.target or server.target  # type: ignore[union-attr]
    pid = server.pid if server else _server_pid(split_target(target)[1])
    try:
        _setup(target)
        watch = _HonestClient(target, pid)
        rss_start = watch.rss()
        attacks = Attacks(target, watch, max(1.0, args.duration / 8))
        out: dict[str, Any] = {}
        windows: dict[str, tuple[float, float]] = {}
        t = time.perf_counter()
        time.sleep(3.0)  # the honest client alone: the baseline its figures compare with
        windows["baseline"] = (t, time.perf_counter())

        def list_ids() -> set[str]:
            resp = attacks.stub.ListModels(
                attacks.pb.ListModelsRequest(), timeout=10, metadata=attacks.md(TEACH)
            )
            return {m.model_id for m in resp.models}

        def timed(name: str, attack: Callable[[], Any]) -> None:
            """Run one attack: its figures, and the window the honest client's p99 is read in."""
            t = time.perf_counter()
            out[name] = attack()
            windows[name] = (t, time.perf_counter())

        timed("deadline", attacks.deadline)
        timed("amplification", attacks.amplification)
        timed("decode_bombs", attacks.decode_bombs)
        timed("idle_streams", attacks.idle_streams)
        errors_logged = server.errors_logged if server else lambda: 0
        timed("cancelled_streams", lambda: attacks.cancelled_streams(errors_logged))
        timed("phantom", lambda: attacks.phantom(list_ids))
        timed("id_leak", attacks.id_leak)
        timed("small_ones", attacks.small_ones)
        serving = ServingAttacks(attacks, pid, server.data_dir if server else None)
        for name in (
            "lock_order",
            "stream_frames",
            "near_limit_answers",
            "silent_connections",
            "huge_subject",
        ):
            timed(name, getattr(serving, name))
        honest = watch.finish()
        lat = np.asarray(honest["latencies"]) * 1000 if honest["latencies"] else np.zeros(1)
        res: dict[str, Any] = {
            "rss_start_mb": rss_start,
            "peak_rss_mb": max(honest["peak_rss"], watch.rss()),
            "honest_calls": len(honest["latencies"]),
            "honest_p50_ms": float(np.percentile(lat, 50)),
            "honest_p99_ms": float(np.percentile(lat, 99)),
            "honest_errors": sum(honest["errors"].values()),
            "health_failures": honest["health_failures"],
            "cpu_after_deadline_s": out["deadline"]["cpu_after_deadline_s"],
            "phantom_models": out["phantom"]["phantom_models"],
            "ids_leaked": out["id_leak"]["ids_leaked"],
            "stuck_jobs": out["lock_order"]["stuck_jobs"] + out["lock_order"]["stuck_calls"],
        }
        res["targets_met"] = {k: bool(res[k] <= v) for k, v in TARGETS.items()}
        times = np.asarray(honest["times"])
        for name, (t0, t1) in windows.items():  # the honest p99 during each attack, and alone
            inside = lat[(times >= t0) & (times < t1)] if len(times) == len(lat) else np.zeros(0)
            entry = out.setdefault(name, {})
            entry["honest_p99_ms"] = float(np.percentile(inside, 99)) if len(inside) else None
        res["honest_p99_baseline_ms"] = out["baseline"]["honest_p99_ms"]
        emit({**res, "targets_met": json.dumps(res["targets_met"])}, None)
        for name, entry in out.items():
            print(f"{name}: {json.dumps(entry)}")
        if args.json:
            args.json.write_text(json.dumps({**res, "honest_error_codes": honest["errors"], **out}, indent=2))
        return 0
    finally:
        if server:
            server.close()
