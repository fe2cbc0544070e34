"""Load: N clients streaming and calling Predict for a fixed time while AddClass jobs train.

    hagil bench load                                   # 64 clients, 60 s, own server on loopback
    hagil bench load --clients 8 --duration 5 --json out.json
    hagil bench load --target 127.0.0.1:50051          # a running server (loopback only)

Each client alternates unary Predict calls (one hand) with StreamPredict streams of landmark frames,
spread over a few processes so the clients are not all behind one GIL. Meanwhile ``--teachers``
threads keep teaching new classes to the model the clients query, through a queue that holds only
``--queue`` jobs, so some AddClass calls meet a full queue: those RESOURCE_EXHAUSTED answers are
intended and counted apart. Reported: ``requests`` (Predict calls + stream frames + AddClass calls),
``errors`` (unexpected statuses, by code; {} when none), ``p50_ms`` / ``p99_ms`` of every prediction,
and ``rss_growth_mb`` of the server process, from the end of a warm-up (a tenth of the run, at most
30 s: allocator pools and caches fill first) to the end; the growth from the start is reported too.
The server it starts runs with the default process isolation, so training happens in its worker
process, whose memory is reported apart (``worker_rss_mb``).
"""

from __future__ import annotations

import argparse
import contextlib
import multiprocessing as mp
import sys
import threading
import time
import zlib
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from hagil_tools.bench.server import BenchServer

MODEL = "load"
BASE_CLASSES = tuple("abcdefghij")
STREAM_FRAMES = 20
INTENDED = "RESOURCE_EXHAUSTED"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--clients", type=int, default=64, help="concurrent Predict / StreamPredict clients")
    p.add_argument("--duration", type=float, default=60.0, help="seconds of load")
    p.add_argument("--processes", type=int, default=4, help="client processes the clients are spread over")
    p.add_argument("--teachers", type=int, default=3, help="threads submitting AddClass jobs meanwhile")
    p.add_argument("--queue", type=int, default=2, help="AddClass jobs per model the server queues")
    p.add_argument("--epochs", type=int, default=20, help="training epochs of each AddClass")
    p.add_argument("--isolation", choices=("process", "thread"), default="process", help="server training")
    p.add_argument("--target", help="HOST:PORT of a running server on this machine (loopback only)")
    p.add_argument("--token-file", type=Path, help="bearer token for --target (default $HAGIL_TOKEN)")
    p.add_argument("--json", type=Path, default=None, help="also write the figures here")


def hands(cls: str, n: int, seed: int) -> np.ndarray:
    """Synthetic hands: one random shape per class name plus noise (separable, no dataset needed)."""
    shape = np.random.default_rng(zlib.crc32(cls.encode())).uniform(0.1, 0.9, (21, 3))
    return (shape[None] + np.random.default_rng(seed).normal(0, 0.01, (n, 21, 3))).astype(np.float32)


# ----- server ---------------------------------------------------------------------------------------
def _Server(args: argparse.Namespace, threads: int) -> BenchServer:  # noqa: N802
    """`hagil serve` on a free loopback port with a temporary data dir."""
    config = {
        "server": {"grpc_threads": threads, "grace_seconds": 5},
        "training": {"isolation": args.isolation},
        "limits": {  # every client may hold a stream open at once (one connection, no token)
            "max_queue_per_model": args.queue,
            "max_streams": args.clients + 8,
            "max_streams_per_token": args.clients + 8,
        },
        "model_defaults": {
            "strategy_params": {"epochs_first": args.epochs, "epochs_incremental": args.epochs}
        },
    }
    return BenchServer(config, prefix="hagil-load-")


def _server_pid(port: int) -> int | None:
    """The process listening on ``port`` here (for RSS), if it can be found."""
    import psutil

    with contextlib.suppress(psutil.Error):
        for conn in psutil.net_connections(kind="tcp"):
            if conn.status == psutil.CONN_LISTEN and conn.laddr and conn.laddr.port == port and conn.pid:
                return int(conn.pid)
    return None


class _RssSampler(threading.Thread):
    """Samples the server's RSS (and its children's) once a second."""

    def __init__(self, pid: int) -> None:
        super().__init__(daemon=True, name="rss-sampler")
        import psutil

        self.process = psutil.Process(pid)
        self.samples: list[tuple[float, float, float]] = []  # (time, server MB, children MB)
        self.stop = threading.Event()

    def sample(self) -> tuple[float, float, float]:
        import psutil

        mb = self.process.memory_info().rss / 2**20
        children = 0.0
        for child in self.process.children(recursive=True):
            with contextlib.suppress(psutil.Error):
                children += child.memory_info().rss / 2**20
        s = (time.monotonic(), mb, children)
        self.samples.append(s)
        return s

    def run(self) -> None:
        while not self.stop.wait(1.0):
            with contextlib.suppress(Exception):
                self.sample()


# ----- clients --------------------------------------------------------------------------------------
def _stream(stub: Any, pb: Any, rows: np.ndarray, cls: str, md: list, out: list[float]) -> int:
    """One StreamPredict of STREAM_FRAMES frames, each sent once the previous answer arrived."""
    import queue

    frames: queue.Queue[Any] = queue.Queue()

    def requests() -> Iterator[Any]:
        yield pb.StreamPredictRequest(config=pb.StreamConfig(model_id=MODEL))
        while (item := frames.get()) is not None:
            yield item

    call = stub.StreamPredict(requests(), timeout=60, metadata=md)
    wrong = 0
    try:
        for i in range(STREAM_FRAMES):
            msg = pb.StreamPredictRequest()
            msg.frame.landmarks.dims = 3
            msg.frame.landmarks.values.extend(rows[i % len(rows)].ravel().tolist())
            t0 = time.perf_counter()
            frames.put(msg)
            resp = next(call)
            out.append(time.perf_counter() - t0)
            wrong += resp.hands[0].label != cls
        frames.put(None)
        for _ in call:
            pass
    finally:
        frames.put(None)
        call.cancel()
    return wrong


def _client_process(
    target: str, clients: int, first: int, go: Any, seconds: float, metadata: list, q: Any
) -> None:
    """One client process: ``clients`` threads, each alternating Predict calls and streams."""
    import grpc

    from hagil_service._proto.hagil.v1 import gesture_service_pb2 as pb
    from hagil_service._proto.hagil.v1 import gesture_service_pb2_grpc as pb_grpc

    md = [tuple(m) for m in metadata]
    lat: list[list[float]] = [[] for _ in range(clients)]
    stream_lat: list[list[float]] = [[] for _ in range(clients)]
    errors: list[Counter[str]] = [Counter() for _ in range(clients)]
    wrong = [0] * clients
    probes = [(c, hands(c, 16, 1000 + i)) for i, c in enumerate(BASE_CLASSES)]

    def one(k: int) -> None:
        rng = np.random.default_rng(first + k)
        with grpc.insecure_channel(target) as channel:
            stub = pb_grpc.GestureServiceStub(channel)
            grpc.channel_ready_future(channel).result(timeout=60)
            ready.release()
            go.wait()
            end = time.time() + seconds
            while time.time() < end:
                cls, rows = probes[int(rng.integers(len(probes)))]
                if rng.random() < 0.7:
                    req = pb.PredictRequest(model_id=MODEL)
                    req.landmarks.dims = 3
                    req.landmarks.values.extend(rows[int(rng.integers(len(rows)))].ravel().tolist())
                    t0 = time.perf_counter()
                    try:
                        resp = stub.Predict(req, timeout=30, metadata=md)
                    except grpc.RpcError as exc:
                        errors[k][exc.code().name] += 1
                        continue
                    lat[k].append(time.perf_counter() - t0)
                    wrong[k] += resp.hands[0].label != cls
                else:
                    try:
                        wrong[k] += _stream(stub, pb, rows, cls, md, stream_lat[k])
                    except grpc.RpcError as exc:
                        errors[k][exc.code().name] += 1

    ready = threading.Semaphore(0)
    threads = [threading.Thread(target=one, args=(k,)) for k in range(clients)]
    for t in threads:
        t.start()
    for _ in threads:
        ready.acquire()
    q.put("ready")
    for t in threads:
        t.join()
    q.put(
        {
            "unary": np.concatenate([np.asarray(x) for x in lat]).tolist(),
            "stream": np.concatenate([np.asarray(x) for x in stream_lat]).tolist(),
            "errors": dict(sum(errors, Counter())),
            "wrong": sum(wrong),
        }
    )


class _Teachers:
    """Threads that keep teaching new classes to MODEL; a full queue (RESOURCE_EXHAUSTED) is intended."""

    def __init__(self, target: str, n: int, metadata: tuple, until: float) -> None:
        from hagil_client import NO_RETRY, HagilClient

        self.client = HagilClient(target, retry=NO_RETRY, timeout=0, metadata=metadata)
        self.until = until
        self.calls = 0
        self.committed = 0
        self.train_s: list[float] = []
        self.statuses: Counter[str] = Counter()
        self.lock = threading.Lock()
        self.threads = [threading.Thread(target=self._teach, args=(i,), daemon=True) for i in range(n)]

    def start(self) -> None:
        for t in self.threads:
            t.start()

    def _teach(self, i: int) -> None:
        from hagil_client import HagilRpcError

        n = 0
        while time.time() < self.until:
            name = f"t{i}-{n}"
            n += 1
            t0 = time.perf_counter()
            try:
                self.client.add_class({name: hands(name, 24, n)})
            except HagilRpcError as exc:
                with self.lock:
                    self.calls += 1
                    self.statuses[exc.code.name] += 1
                time.sleep(0.25)  # the queue is full: try again a little later
                continue
            with self.lock:
                self.calls += 1
                self.committed += 1
                self.train_s.append(time.perf_counter() - t0)

    def join(self) -> None:
        for t in self.threads:
            t.join(600)
        self.client.close()


# ----- run ------------------------------------------------------------------------------------------
def run(args: argparse.Namespace) -> int:
    from hagil_client import NO_RETRY, HagilClient
    from hagil_client.auth import bearer, token_from
    from hagil_service.server.security.exposure import is_loopback, split_target
    from hagil_tools.cli.bench import emit

    if args.clients < 1 or args.duration <= 0:
        print("hagil bench load: --clients must be >= 1 and --duration > 0", file=sys.stderr)
        return 2
    server = None
    if args.target:
        try:
            host, port = split_target(args.target)
        except ValueError as exc:
            print(f"hagil bench load: {exc}", file=sys.stderr)
            return 2
        if not is_loopback(host):
            print(f"hagil bench load: --target must be a loopback address, got {host!r}", file=sys.stderr)
            return 2
        target, pid = args.target, _server_pid(port)
    else:
        server = _Server(args, threads=args.clients + args.teachers + 16)
        target, pid = server.target, server.pid
    token = token_from(args.token_file)
    metadata = bearer(token) if token else ()
    try:
        with HagilClient(target, retry=NO_RETRY, timeout=600, metadata=metadata) as setup:
            setup.wait_until_serving(120)
            if MODEL not in {m.model_id for m in setup.list_models() if m.current_version}:
                setup.add_class({c: hands(c, 40, i) for i, c in enumerate(BASE_CLASSES)}, model_id=MODEL)
        sampler = _RssSampler(pid) if pid else None
        rss_start = sampler.sample() if sampler else None
        if sampler:
            sampler.start()
        results = _load(args, target, list(metadata))
        if sampler:
            sampler.stop.set()
            sampler.join(5)
            end = sampler.sample()
        client_results, teachers, warmup_end = results
    finally:
        if server is not None:
            server.close()

    unary = np.asarray([x for r in client_results for x in r["unary"]]) * 1000
    stream = np.asarray([x for r in client_results for x in r["stream"]]) * 1000
    every = np.concatenate([unary, stream]) if len(unary) + len(stream) else np.zeros(1)
    client_errors: Counter[str] = Counter()
    for r in client_results:
        client_errors.update(r["errors"])
    errors = client_errors + Counter({k: v for k, v in teachers.statuses.items() if k != INTENDED})

    def pct(a: np.ndarray, q: float) -> float:
        return float(np.percentile(a, q)) if len(a) else float("nan")

    out: dict[str, Any] = {
        "clients": args.clients,
        "duration_s": args.duration,
        "requests": int(len(unary) + len(stream) + sum(client_errors.values()) + teachers.calls),
        "errors": dict(errors),
        "resource_exhausted_intended": teachers.statuses.get(INTENDED, 0),
        "predict_calls": int(len(unary)),
        "stream_frames": int(len(stream)),
        "predictions_per_s": (len(unary) + len(stream)) / args.duration,
        "p50_ms": pct(every, 50),
        "p99_ms": pct(every, 99),
        "predict_p99_ms": pct(unary, 99),
        "stream_frame_p99_ms": pct(stream, 99),
        "wrong_labels": int(sum(r["wrong"] for r in client_results)),
        "add_class_calls": teachers.calls,
        "add_class_committed": teachers.committed,
        "add_class_median_s": float(np.median(teachers.train_s)) if teachers.train_s else float("nan"),
    }
    if sampler and rss_start:
        warm = [s for s in sampler.samples if s[0] >= warmup_end] or [end]
        out.update(
            rss_start_mb=rss_start[1],
            rss_after_warmup_mb=warm[0][1],
            rss_end_mb=end[1],
            rss_peak_mb=max(s[1] for s in sampler.samples),
            rss_growth_mb=end[1] - warm[0][1],
            rss_growth_from_start_mb=end[1] - rss_start[1],
            worker_rss_mb=end[2],
        )
    else:
        out["rss_growth_mb"] = None  # the server process was not found
    emit(out, args.json)
    return 0


def _load(args: argparse.Namespace, target: str, metadata: list) -> tuple[list[dict], _Teachers, float]:
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    processes = max(1, min(args.processes, args.clients))
    share = [args.clients // processes + (1 if i < args.clients % processes else 0) for i in range(processes)]
    go = ctx.Event()
    procs = []
    first = 0
    for n in share:
        procs.append(
            ctx.Process(
                target=_client_process,
                args=(target, n, first, go, args.duration, metadata, q),
                daemon=True,
            )
        )
        first += n
    for p in procs:
        p.start()
    try:
        for _ in procs:  # every client has started and connected
            assert q.get(timeout=120) == "ready"
        teachers = _Teachers(target, args.teachers, tuple(metadata), time.time() + args.duration)
        go.set()
        warmup_end = time.monotonic() + min(30.0, args.duration / 10)
        teachers.start()
        results = [q.get(timeout=args.duration + 300) for _ in procs]
    finally:
        for p in procs:
            p.join(30)
            if p.is_alive():
                p.kill()
    teachers.join()
    return results, teachers, warmup_end
