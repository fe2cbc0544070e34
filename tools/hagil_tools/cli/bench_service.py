"""Service: Predict latency and throughput over loopback gRPC, JPEG vs in-process, p99 while training.

Run from the repository root (the defaults point at ../shared/datasets):

    hagil bench service                   # starts its own server on a free port, temporary data dir
    hagil bench service --target H:P      # an already running server (teaches model "bench-*")
    hagil bench service --server-workers 2  # `hagil serve --workers 2` against a 2-process no-op

Figures, all on this machine with the server and the clients sharing its cores, each beside the
same figure for a no-op server (``bench_noop``: the same proto, clients and run, answering every
Predict with a fixed response; what Python gRPC itself costs), measured back to back, with the ratio:
- Predict from landmarks, one hand per call, one client: p50 / p99 (target <= 1.3 x / <= 2 x the
  no-op server: ``ratio_p50_vs_noop``, ``ratio_p99_vs_noop``), and the same for 8 hands per call;
- throughput with 16 concurrent clients (in 4 processes), one hand per call and a batch of 8 hands
  per call (target >= 0.8 x the no-op server's calls/s: ``ratio_throughput_vs_noop``,
  ``ratio_throughput_batch8_vs_noop``; batched >= 10,000 predictions/s); with ``--server-workers
  N`` the no-op server has as many processes, and ``ratio_throughput_vs_noop1`` compares with one;
- Predict from a 200 x 200 JPEG against the same backend in this process (decode + detect) on the
  same photos: ratio of the medians (target <= 1.2);
- scoring alone (``LoadedVersion.scores``, in this process) at batch 1, 8, 64 and 1024 hands:
  µs per call and per hand (concurrent calls are combined into such batches);
- Predict p99 while an AddClass trains (landmarks, in the server's training worker) against its p99
  when idle, measured back to back (target <= 3x).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from hagil_service.cli.argtypes import int_at_least
from hagil_tools.bench.server import BenchServer
from hagil_tools.cli.bench_service_probes import CLASSES, batch_scoring, jpeg_predict

DEFAULT_LANDMARKS = Path("../shared/datasets/massey_asl_mediapipe/landmarks.npz")
DEFAULT_IMAGES = Path("../shared/datasets/massey_asl_photos")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--target", help="HOST:PORT of a running server (default: start one)")
    p.add_argument("--landmarks", type=Path, default=DEFAULT_LANDMARKS, help="landmark dataset .npz")
    p.add_argument("--images", type=Path, default=DEFAULT_IMAGES, help="<class>/<jpeg> folder (200 x 200)")
    p.add_argument("--requests", type=int, default=3000, help="calls in each latency run")
    p.add_argument("--clients", type=int, default=16, help="concurrent clients in the throughput run")
    p.add_argument("--processes", type=int, default=4, help="client processes they are spread over")
    p.add_argument("--batch", type=int, default=8, help="hands per call in the batched throughput run")
    p.add_argument("--seconds", type=float, default=5.0, help="length of each throughput run")
    p.add_argument(
        "--rounds", type=int_at_least(1), default=3,
        help="throughput runs per server, alternating between them; figures are medians",
    )  # fmt: skip
    p.add_argument("--jpeg-images", type=int, default=60, help="photos in the JPEG comparison (0: skip)")
    p.add_argument("--train-epochs", type=int, default=400, help="epochs of the AddClass run during Predict")
    p.add_argument("--skip-training", action="store_true", help="no p99-during-AddClass run")
    p.add_argument(
        "--server-workers", type=int_at_least(1, 64), default=1,
        help="serving processes of the started server (hagil serve --workers); the no-op server "
        "gets as many, and the throughput runs are repeated against one no-op process",
    )  # fmt: skip
    p.add_argument("--json", type=Path, default=None, help="also write the figures here")


# ----- server ---------------------------------------------------------------------------------------
TRAINING_MODEL = "bench-training"
"""The model AddClass trains while Predict is timed: iCaRL, whose epochs load the CPU (the default
model, which Predict asks, is ncm: it never trains)."""


def _Server(epochs: int, workers: int = 1) -> BenchServer:  # noqa: N802 (was a class)
    """`hagil serve` on a free loopback port with a temporary data dir."""
    defaults = {"strategy_params": {"epochs_first": 30, "epochs_incremental": epochs}}
    models = {TRAINING_MODEL: {"strategy": "icarl"}}
    return BenchServer({"model_defaults": defaults, "models": models, "server": {"workers": workers}})


class _NoopServer:
    """The ceiling: ``bench_noop`` in its own process (``workers`` processes sharing one port, as
    `hagil serve --workers` does), answering with the real server's responses."""

    def __init__(self, requests: list[Any], stub: Any, workers: int = 1) -> None:
        from hagil_service.cli.serve_workers import reserve_port

        self.tmp = tempfile.TemporaryDirectory(prefix="hagil-noop-")
        root = Path(self.tmp.name)
        responses = {
            str(len(r.landmarks.values)): stub.Predict(r, timeout=10).SerializeToString().hex()
            for r in requests
        }
        (root / "responses.json").write_text(json.dumps(responses))
        self.reserved = reserve_port("127.0.0.1", 0) if workers > 1 else None
        shared = [str(self.reserved.getsockname()[1])] if self.reserved is not None else []
        files = [root / f"port-{i}.json" for i in range(workers)]
        module = [sys.executable, "-m", "hagil_tools.cli.bench_noop"]
        self.procs = [
            subprocess.Popen([*module, str(f), str(root / "responses.json"), *shared]) for f in files
        ]
        deadline = time.monotonic() + 60
        while not all(f.exists() for f in files):
            if any(p.poll() is not None for p in self.procs) or time.monotonic() > deadline:
                self.close()
                raise RuntimeError("the no-op bench server did not start")
            time.sleep(0.05)
        self.target = f"127.0.0.1:{json.loads(files[0].read_text())['port']}"

    def close(self) -> None:
        for p in self.procs:
            p.send_signal(signal.SIGTERM)
        for p in self.procs:
            try:
                p.wait(30)
            except subprocess.TimeoutExpired:
                p.kill()
        if self.reserved is not None:
            self.reserved.close()
        self.tmp.cleanup()


# ----- measurements ---------------------------------------------------------------------------------
def _percentiles(seconds: list[float]) -> dict[str, float]:
    ms = np.asarray(seconds) * 1000
    return {"p50_ms": float(np.percentile(ms, 50)), "p99_ms": float(np.percentile(ms, 99)), "n": len(ms)}


def _latencies(stub: Any, requests: list[Any], n: int, stop: threading.Event | None = None) -> list[float]:
    out = []
    for i in range(n):
        if stop is not None and stop.is_set():
            break
        t0 = time.perf_counter()
        stub.Predict(requests[i % len(requests)], timeout=10)
        out.append(time.perf_counter() - t0)
    return out


def _throughput_worker(
    target: str, threads: int, payloads: list[bytes], start: float, seconds: float, q: Any
) -> None:
    """One client process: ``threads`` clients, each with its own channel, calling in a loop."""
    import grpc

    from hagil_service._proto.hagil.v1 import gesture_service_pb2 as pb
    from hagil_service._proto.hagil.v1 import gesture_service_pb2_grpc as pb_grpc

    requests = [pb.PredictRequest.FromString(p) for p in payloads]
    counts = [0] * threads
    first = requests[0].landmarks
    hands = len(first.values) // (21 * (first.dims or 3))  # 63 values a hand in 3-D

    def client(k: int) -> None:
        with grpc.insecure_channel(target) as channel:
            stub = pb_grpc.GestureServiceStub(channel)
            for r in requests[:5]:
                stub.Predict(r, timeout=10)
            while time.time() < start:
                time.sleep(0.001)
            i = k
            while time.time() < start + seconds:
                stub.Predict(requests[i % len(requests)], timeout=10)
                counts[k] += 1
                i += 1

    ts = [threading.Thread(target=client, args=(k,)) for k in range(threads)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    q.put((sum(counts), sum(counts) * hands))


def _throughput(
    target: str, clients: int, processes: int, payloads: list[bytes], seconds: float
) -> dict[str, float]:
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    processes = max(1, min(processes, clients))
    share = [clients // processes + (1 if i < clients % processes else 0) for i in range(processes)]
    start = time.time() + 6.0  # every process has imported grpc and warmed up by then
    procs = [
        ctx.Process(target=_throughput_worker, args=(target, n, payloads, start, seconds, q)) for n in share
    ]
    for p in procs:
        p.start()
    results = [q.get(timeout=seconds + 120) for _ in procs]
    for p in procs:
        p.join(30)
    calls, hands = sum(r[0] for r in results), sum(r[1] for r in results)
    return {"calls_per_s": calls / seconds, "predictions_per_s": hands / seconds}


def _landmark_requests(pb: Any, lm: np.ndarray, model: str, batch: int) -> list[Any]:
    out = []
    for i in range(0, len(lm) - batch + 1, batch):
        chunk = lm[i : i + batch].astype(np.float32)
        out.append(
            pb.PredictRequest(
                model_id=model, landmarks=pb.LandmarkArray(dims=3, values=chunk.ravel().tolist())
            )
        )
    return out


def run(args: argparse.Namespace) -> int:
    import grpc

    from hagil_client import HagilClient
    from hagil_service._proto.hagil.v1 import gesture_service_pb2 as pb
    from hagil_service._proto.hagil.v1 import gesture_service_pb2_grpc as pb_grpc
    from hagil_tools.cli.bench import emit

    with np.load(args.landmarks, allow_pickle=False) as z:
        lm, labels, names, subjects = (
            z["landmarks"],
            z["labels"],
            [str(c) for c in z["class_names"]],
            z["subjects"],
        )

    def rows(cls: str, subj: tuple[int, ...], limit: int) -> np.ndarray:
        return lm[(labels == names.index(cls)) & np.isin(subjects, subj)][:limit]

    server = None if args.target else _Server(args.train_epochs, args.server_workers)
    target = args.target or server.target  # type: ignore[union-attr]
    model = f"bench-{os.getpid()}"
    results: dict[str, Any] = {"target": target, "cpus": os.cpu_count()}
    try:
        with HagilClient(target, timeout=600) as client:
            client.wait_until_serving(120)
            t0 = time.perf_counter()
            client.add_class({c: rows(c, (1, 2), 30) for c in CLASSES}, model_id=model)
            results["first_addclass_s"] = time.perf_counter() - t0
            if not args.skip_training:
                client.add_class({c: rows(c, (1, 2), 30) for c in CLASSES}, model_id=TRAINING_MODEL)
            channel = grpc.insecure_channel(target)
            stub = pb_grpc.GestureServiceStub(channel)
            probe = np.concatenate([rows(c, (3, 4, 5), 40) for c in CLASSES])
            single = _landmark_requests(pb, probe, model, 1)
            batched = _landmark_requests(pb, probe, model, args.batch)
            # the no-op answers with the real server's bytes, from as many processes as it has
            noop = _NoopServer([single[0], batched[0]], stub, args.server_workers)
            results["server_workers"] = args.server_workers
            noop_channel = grpc.insecure_channel(noop.target)
            noop_stub = pb_grpc.GestureServiceStub(noop_channel)
            results["noop_target"] = noop.target

            # 1. one client, one hand (and a batch) per call: hagil, then the no-op server, back to back
            for batch, reqs, n in ((1, single, args.requests), (args.batch, batched, args.requests // 3)):
                tag = "" if batch == 1 else f"_batch{batch}"
                for prefix, s in (("", stub), ("noop_", noop_stub)):
                    _latencies(s, reqs, 300)
                    lat = _percentiles(_latencies(s, reqs, n))
                    results.update({f"{prefix}predict_landmarks_1client{tag}_{k}": v for k, v in lat.items()})
                for q in ("p50", "p99"):
                    results[f"ratio_{q}{tag}_vs_noop"] = (
                        results[f"predict_landmarks_1client{tag}_{q}_ms"]
                        / results[f"noop_predict_landmarks_1client{tag}_{q}_ms"]
                    )

            # 2. many clients, against the no-op server in the same run (and, with several
            # workers, against one no-op process too: what one process of Python gRPC costs)
            ceilings = {"noop_": noop}
            if args.server_workers > 1:
                ceilings["noop1_"] = _NoopServer([single[0], batched[0]], stub)
            for batch in (1, args.batch):
                payloads = [r.SerializeToString() for r in _landmark_requests(pb, probe, model, batch)]
                key = f"throughput_{args.clients}clients_batch{batch}"
                targets = [("", target)] + [(prefix, c.target) for prefix, c in ceilings.items()]
                rounds: dict[str, list[dict[str, float]]] = {prefix: [] for prefix, _ in targets}
                for _ in range(args.rounds):  # alternating, so a slow spell of the machine hits all
                    for prefix, t in targets:
                        tp = _throughput(t, args.clients, args.processes, payloads, args.seconds)
                        rounds[prefix].append(tp)
                for prefix, runs in rounds.items():
                    for what in ("predictions_per_s", "calls_per_s"):
                        results[f"{prefix}{key}_{what}"] = float(np.median([r[what] for r in runs]))
                tag = "" if batch == 1 else f"_batch{batch}"
                for prefix in ceilings:  # the median of each round's own ratio
                    per_round = [
                        a["calls_per_s"] / b["calls_per_s"]
                        for a, b in zip(rounds[""], rounds[prefix], strict=True)
                    ]
                    results[f"ratio_throughput{tag}_vs_{prefix.rstrip('_')}"] = float(np.median(per_round))
                    if args.rounds > 1:
                        results[f"ratio_throughput{tag}_vs_{prefix.rstrip('_')}_rounds"] = [
                            round(r, 3) for r in per_round
                        ]
            noop_channel.close()
            for ceiling in ceilings.values():
                ceiling.close()

            # 3. batched scoring in this process: one matrix product per batch of hands
            results.update(batch_scoring(probe))

            # 4. JPEG: the service against the same backend in this process, on the same photos
            if args.jpeg_images:
                results.update(jpeg_predict(stub, pb, model, args.images, args.jpeg_images))

            # 5. p99 while AddClass trains, against idle p99 measured right before
            if not args.skip_training:
                idle = _percentiles(_latencies(stub, single, args.requests))
                stop = threading.Event()
                during: list[float] = []

                def probe_loop() -> None:
                    during.extend(_latencies(stub, single, 10**9, stop))

                training = threading.Event()
                t = threading.Thread(target=probe_loop)

                def seen(p: Any) -> None:
                    if p.stage == "training" and p.epoch and not training.is_set():
                        training.set()
                        t.start()

                t0 = time.perf_counter()
                client.add_class(
                    {"q": rows("q", (1, 2), 30), "k": rows("k", (1, 2), 30)},
                    model_id=TRAINING_MODEL,
                    on_progress=seen,
                )
                stop.set()
                t.join(60)
                busy = _percentiles(during)
                results.update(
                    {
                        "addclass_seconds": time.perf_counter() - t0,
                        "predict_idle_p99_ms": idle["p99_ms"],
                        "predict_idle_p50_ms": idle["p50_ms"],
                        "predict_during_addclass_p99_ms": busy["p99_ms"],
                        "predict_during_addclass_p50_ms": busy["p50_ms"],
                        "predict_during_addclass_n": busy["n"],
                        "addclass_p99_ratio": busy["p99_ms"] / idle["p99_ms"],
                    }
                )
            channel.close()
    finally:
        if server is not None:
            server.close()
    emit(results, args.json)
    return 0
