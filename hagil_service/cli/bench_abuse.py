"""Abuse: bounded loops of each hostile-caller attack (issue 11) while an honest client predicts.

    hagil bench abuse [--duration S] [--target HOST:PORT] --json out.json

Starts `hagil serve` with tokens (or uses ``--target`` with ``--token-file``s), then runs each
attack in turn with a predict-only token (a teach token only where the attack needs one, said
so in its entry): response amplification, decompression bombs, a many-image request with a short
deadline, idle streams, cancelled streams, phantom models, id leaks to a scoped token, ids with a
final newline, a huge smoothing window, look-alike class names, garbage bytes without a token.
Beside them an honest client calls Predict (one hand) and a prober calls the health check. Reported:
``peak_rss_mb``, ``honest_p99_ms``, ``honest_errors``, ``health_failures``,
``cpu_after_deadline_s`` (server CPU seconds per call spent after the call's deadline, beyond the
honest load), ``phantom_models``, ``ids_leaked``, and one entry per attack with its status codes.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
import zlib
from collections import Counter
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

TEACH, ATTACK = "bench-abuse-teach-0123456789abcdef", "bench-abuse-attack-0123456789abcdef"
HONEST, SCOPED = "bench-abuse-honest-0123456789abcdef", "bench-abuse-robot-0123456789abcdef"
SECRET_MODELS = ("robot-2", "secret-customer-x")
TARGETS = {"peak_rss_mb": 1536, "honest_p99_ms": 50, "honest_errors": 0, "health_failures": 0,
           "cpu_after_deadline_s": 0.5, "phantom_models": 0, "ids_leaked": 0}  # fmt: skip


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--duration", type=float, default=40.0, help="seconds of attacks in all (split between them)"
    )
    p.add_argument("--target", help="a running server on loopback (default: start one)")
    p.add_argument("--json", type=Path, default=None)


def hands(cls: str, n: int, seed: int = 0) -> np.ndarray:
    shape = np.random.default_rng(zlib.crc32(cls.encode())).uniform(0.1, 0.9, (21, 3))
    return (shape[None] + np.random.default_rng(seed).normal(0, 0.01, (n, 21, 3))).astype(np.float32)


def bomb_png(side: int) -> bytes:
    """A 1-bit grey PNG declaring side x side pixels: a few KB that decode to side^2 x 3 bytes."""
    raw = zlib.compress(b"\0" * ((1 + (side + 7) // 8) * side), 9)

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", side, side, 1, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", raw) + chunk(b"IEND", b"")


class _Server:
    """`hagil serve` with the bench's tokens on a free loopback port and a temporary data dir."""

    def __init__(self) -> None:
        self.tmp = tempfile.TemporaryDirectory(prefix="hagil-abuse-")
        root = Path(self.tmp.name)
        tokens = [
            {"name": "teacher", "token": TEACH, "roles": ["teach"]},
            {"name": "attacker", "token": ATTACK, "roles": ["predict"]},
            {"name": "honest", "token": HONEST, "roles": ["predict"]},
            {"name": "robot", "token": SCOPED, "roles": ["predict"], "models": ["robot-1", "robot-1-*"]},
        ]
        config = {
            "server": {"grace_seconds": 2},
            "storage": {"data_dir": str(root / "data")},
            "training": {"isolation": "thread"},
            "limits": {"stream_first_message_seconds": 2.0, "stream_idle_seconds": 5.0},
            "model_defaults": {"strategy_params": {"epochs_first": 2, "epochs_incremental": 2}},
            "security": {"tokens": tokens},
        }
        (root / "hagil.yaml").write_text(json.dumps(config))
        port_file = root / "port.json"
        self.log_path = root / "server.log"
        self.log = self.log_path.open("wb")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "hagil_service.cli.main", "serve", "--config", str(root / "hagil.yaml")]
            + ["--port", "0", "--port-file", str(port_file), "--log-level", "WARNING"],
            stdout=self.log,
            stderr=subprocess.STDOUT,
        )
        end = time.monotonic() + 180
        while not port_file.exists():
            if self.proc.poll() is not None or time.monotonic() > end:
                self.log.flush()
                tail = self.log_path.read_text(errors="replace")[-2000:]
                self.close()
                raise RuntimeError(f"abuse-bench server did not start:\n{tail}")
            time.sleep(0.1)
        self.pid = self.proc.pid
        self.target = f"127.0.0.1:{json.loads(port_file.read_text())['port']}"

    def errors_logged(self) -> int:
        self.log.flush()
        return sum(" ERROR " in line for line in self.log_path.read_text(errors="replace").splitlines())

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        self.log.close()
        self.tmp.cleanup()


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
        return self.proc.memory_info().rss / 2**20 if self.proc else 0.0

    def cpu(self) -> float:
        if self.proc is None:
            return 0.0
        t = self.proc.cpu_times()
        return float(t.user + t.system)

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
        return self.server.memory_info().rss / 2**20 if self.server else 0.0

    def cpu(self) -> float:
        if self.server is None:
            return 0.0
        t = self.server.cpu_times()
        return float(t.user + t.system)

    def finish(self) -> dict[str, Any]:
        self.stop.set()
        if not self.conn.poll(60):
            raise RuntimeError("the honest client did not report")
        result: dict[str, Any] = self.conn.recv()
        self.proc.join(10)
        return result


def _code(fn: Callable[[], Any]) -> str:
    import grpc

    try:
        fn()
        return "OK"
    except grpc.RpcError as exc:
        return exc.code().name


def _loop(seconds: float, calls: int, fn: Callable[[int], Any], threads: int = 1) -> dict[str, Any]:
    """Call ``fn(i)`` until ``calls`` calls or ``seconds`` passed, on ``threads`` threads."""
    end = time.monotonic() + seconds
    codes: Counter[str] = Counter()
    lock = threading.Lock()
    counter = iter(range(calls))

    def worker() -> None:
        while time.monotonic() < end:
            with lock:
                i = next(counter, None)
            if i is None:
                return
            code = _code(lambda i=i: fn(i))  # type: ignore[misc]
            with lock:
                codes[code] += 1

    with ThreadPoolExecutor(threads) as pool:
        for _ in range(threads):
            pool.submit(worker)
    return {"calls": sum(codes.values()), "codes": dict(codes)}


# ----- attacks --------------------------------------------------------------------------------------
class _Attacks:
    def __init__(self, target: str, watch: _HonestClient, seconds: float) -> None:
        import grpc

        from hagil_service._proto.hagil.v1 import gesture_service_pb2 as pb
        from hagil_service._proto.hagil.v1 import gesture_service_pb2_grpc as pb_grpc

        self.grpc, self.pb, self.target, self.watch, self.seconds = grpc, pb, target, watch, seconds
        self.channel = grpc.insecure_channel(
            target, options=[("grpc.max_send_message_length", -1), ("grpc.max_receive_message_length", -1)]
        )
        self.stub = pb_grpc.GestureServiceStub(self.channel)

    def md(self, token: str) -> tuple[tuple[str, str], ...]:
        return (("authorization", f"Bearer {token}"),)

    def predict(self, token: str, timeout: float = 10, **fields: Any) -> Any:
        rows = fields.pop("rows", None)
        req = self.pb.PredictRequest(**fields)
        if rows is not None:
            req.landmarks.dims = 3
            req.landmarks.values.extend(rows.ravel().tolist())
        return self.stub.Predict(req, timeout=timeout, metadata=self.md(token))

    def add_class(self, token: str, model_id: str, name: str, **fields: Any) -> Any:
        req = self.pb.AddClassRequest(model_id=model_id, **fields)
        c = req.classes.add(name=name)
        c.landmarks.dims = 3
        c.landmarks.values.extend(hands(name, 8).ravel().tolist())
        return list(self.stub.AddClass(req, timeout=60, metadata=self.md(token)))

    def stream(self, token: str, messages: list[Any], hold: float = 0.0, timeout: float = 20) -> str:
        def requests() -> Any:
            yield from messages
            if hold:
                time.sleep(hold)

        return _code(
            lambda: list(self.stub.StreamPredict(requests(), timeout=timeout, metadata=self.md(token)))
        )

    # each returns its outcome entry --------------------------------------------------------------
    def deadline(self) -> dict[str, Any]:
        """Many 2000 x 2000 bombs in one request with a 3 s deadline: CPU the server spends after it."""
        images = [self.pb.ImageInput(data=bomb_png(2000)) for _ in range(60)]
        rate = _cpu_rate(self.watch, 2.0)  # the honest load's CPU per second, for comparison
        extra: list[float] = []
        codes: Counter[str] = Counter()
        for _ in range(2):
            codes[_code(lambda: self.stub.Predict(self.pb.PredictRequest(model_id="default", images=images),
                                                  timeout=3, metadata=self.md(ATTACK)))] += 1  # fmt: skip
            c0 = self.watch.cpu()
            time.sleep(3.0)
            extra.append(max(0.0, self.watch.cpu() - c0 - rate * 3.0))
        return {
            "calls": 2,
            "codes": dict(codes),
            "cpu_after_deadline_s": max(extra),
            "expected": "bounded CPU",
        }

    def amplification(self) -> dict[str, Any]:
        req = self.pb.PredictRequest(model_id="wide", top_k=100)  # built once: the client's own CPU
        req.landmarks.dims = 3  # (and GIL) must not slow the honest client in this process
        req.landmarks.values.extend(hands("x", 10_000).ravel().tolist())
        md = self.md(ATTACK)
        out = _loop(self.seconds, 12, lambda i: self.stub.Predict(req, timeout=10, metadata=md), 3)
        return {**out, "expected": "RESOURCE_EXHAUSTED"}

    def decode_bombs(self) -> dict[str, Any]:
        images = [self.pb.ImageInput(data=bomb_png(7070)) for _ in range(4)]  # 4 x 150 MB decoded
        req = self.pb.PredictRequest(model_id="default", images=images)
        fn = lambda i: self.stub.Predict(req, timeout=5, metadata=self.md(ATTACK))  # noqa: E731
        out = _loop(self.seconds, 16, fn, 16)
        return {**out, "request_bytes": req.ByteSize(), "expected": "bounded RSS"}

    def idle_streams(self) -> dict[str, Any]:
        out = _loop(self.seconds + 5, 64, lambda i: self._silent(), 64)
        return {**out, "expected": "RESOURCE_EXHAUSTED past the cap, DEADLINE_EXCEEDED for silence"}

    def _silent(self) -> None:
        def nothing() -> Any:
            time.sleep(15)
            yield from ()

        list(self.stub.StreamPredict(nothing(), timeout=20, metadata=self.md(ATTACK)))

    def cancelled_streams(self, errors_logged: Callable[[], int]) -> dict[str, Any]:
        before = errors_logged()
        first = [self.pb.StreamPredictRequest(config=self.pb.StreamConfig(model_id="default"))]
        frame = self.pb.StreamPredictRequest()
        frame.frame.landmarks.dims = 3
        frame.frame.landmarks.values.extend(hands("a", 1).ravel().tolist())
        for _ in range(30):
            call = self.stub.StreamPredict(iter([*first, frame, *([frame] * 0)]), metadata=self.md(ATTACK))
            with contextlib.suppress(Exception):
                next(call)
            call.cancel()
        time.sleep(1.0)
        return {"calls": 30, "errors_logged": errors_logged() - before, "expected": "0 errors logged"}

    def phantom(self, list_ids: Callable[[], set[str]]) -> dict[str, Any]:
        before = list_ids()
        bad = [
            lambda i: self.add_class(ATTACK, f"p{i}", "a"),  # predict-only: PERMISSION_DENIED
            lambda i: self.add_class(TEACH, f"p{i}", "\u202eg"),
            lambda i: self.add_class(TEACH, f"p{i}", "a", note="x" * 5000),
            lambda i: self.add_class(TEACH, f"p{i}", "a", base_model_id="ghost"),
        ]
        out = _loop(self.seconds, 400, lambda i: bad[i % len(bad)](i), 4)
        return {
            **out,
            "phantom_models": len(list_ids() - before),
            "expected": "0 new models (teach token for 3/4)",
        }

    def id_leak(self) -> dict[str, Any]:
        grpc, pb, md = self.grpc, self.pb, self.md(SCOPED)
        calls = [
            lambda: self.stub.ListVersions(
                pb.ListVersionsRequest(model_id="robot-1-nope"), timeout=5, metadata=md
            ),
            lambda: self.stub.GetVersion(
                pb.GetVersionRequest(model_id="robot-1-nope"), timeout=5, metadata=md
            ),
            lambda: self.stub.ListClasses(
                pb.ListClassesRequest(model_id="robot-1-nope"), timeout=5, metadata=md
            ),
            lambda: self.predict(SCOPED, model_id="robot-1-nope", rows=hands("a", 1)),
        ]
        leaked: set[str] = set()
        codes: Counter[str] = Counter()
        for call in calls:
            try:
                call()
                codes["OK"] += 1
            except grpc.RpcError as exc:
                codes[exc.code().name] += 1
                leaked |= {m for m in (*SECRET_MODELS, "default", "wide") if m in (exc.details() or "")}
        listed = {
            m.model_id for m in self.stub.ListModels(pb.ListModelsRequest(), timeout=5, metadata=md).models
        }
        leaked |= listed - {"robot-1"}
        return {
            "calls": len(calls) + 1,
            "codes": dict(codes),
            "ids_leaked": len(leaked),
            "expected": "NOT_FOUND",
        }

    def small_ones(self) -> dict[str, Any]:
        pb = self.pb
        raw = self.channel.unary_unary("/hagil.v1.GestureService/Predict")
        big = pb.StreamConfig(model_id="default", smoothing_window=2**32 - 1)
        return {
            "newline_model_id": _code(lambda: self.predict(ATTACK, model_id="default\n", rows=hands("a", 1))),
            "newline_model_id_add_class": _code(lambda: self.add_class(TEACH, "robot-1-x\n", "z")),
            "smoothing_window_2e32": self.stream(ATTACK, [pb.StreamPredictRequest(config=big)]),
            "zero_width_class_name": _code(lambda: self.add_class(TEACH, "default", "a\u200b")),
            "casefold_class_name": _code(lambda: self.add_class(TEACH, "default", "A")),
            "garbage_without_token": _code(lambda: raw(b"\xff\xff\xff garbage", timeout=5)),
            "expected": "INVALID_ARGUMENT x3, ALREADY_EXISTS, ALREADY_EXISTS, UNAUTHENTICATED",
        }


def _cpu_rate(watch: _HonestClient, seconds: float) -> float:
    c0 = watch.cpu()
    time.sleep(seconds)
    return (watch.cpu() - c0) / seconds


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
    from hagil_service.cli.bench import emit
    from hagil_service.cli.bench_load import _server_pid
    from hagil_service.security.exposure import split_target

    server = None if args.target else _Server()
    target = args.target or server.target  # type: ignore[union-attr]
    pid = server.pid if server else _server_pid(split_target(target)[1])
    try:
        _setup(target)
        watch = _HonestClient(target, pid)
        rss_start = watch.rss()
        attacks = _Attacks(target, watch, max(1.0, args.duration / 8))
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

        t = time.perf_counter()
        out["deadline"] = attacks.deadline()
        windows["deadline"] = (t, time.perf_counter())
        t = time.perf_counter()
        out["amplification"] = attacks.amplification()
        windows["amplification"] = (t, time.perf_counter())
        t = time.perf_counter()
        out["decode_bombs"] = attacks.decode_bombs()
        windows["decode_bombs"] = (t, time.perf_counter())
        t = time.perf_counter()
        out["idle_streams"] = attacks.idle_streams()
        windows["idle_streams"] = (t, time.perf_counter())
        t = time.perf_counter()
        out["cancelled_streams"] = attacks.cancelled_streams(server.errors_logged if server else lambda: 0)
        windows["cancelled_streams"] = (t, time.perf_counter())
        t = time.perf_counter()
        out["phantom"] = attacks.phantom(list_ids)
        windows["phantom"] = (t, time.perf_counter())
        t = time.perf_counter()
        out["id_leak"] = attacks.id_leak()
        windows["id_leak"] = (t, time.perf_counter())
        t = time.perf_counter()
        out["small_ones"] = attacks.small_ones()
        windows["small_ones"] = (t, time.perf_counter())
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
