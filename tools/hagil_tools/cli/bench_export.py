"""Export: onnxruntime (one hand, batch 64) beside the in-process NumPy path and gRPC Predict, one run.

    hagil bench export                       # starts its own server, teaches a model, exports it
    hagil bench export --cpp clients/cpp/build/hagil_example   # also the C++ client's Predict

Figures (medians in µs, measured back to back in one process on this machine):
- ``numpy_*``: ``IncrementalLearner.scores`` (the server's scoring path, features included);
- ``onnx_*``: the exported model in onnxruntime with ``hagil_service.learning.export.runtime`` session
  options (1 intra-op thread, sequential, all graph optimisations), and with onnxruntime's
  defaults beside it; target ``onnx_one_vs_numpy_one`` <= 1;
- ``grpc_python_p50_us``: one-hand Predict over loopback from the Python client (prepared request);
  ``grpc_cpp_p50_us`` the C++ example's, against the same server in the same run (target ratio <= 1).
"""

from __future__ import annotations

import argparse
import re
import subprocess
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from hagil_tools.bench.server import BenchServer

DEFAULT_LANDMARKS = Path("../shared/datasets/massey_asl_mediapipe/landmarks.npz")
DEFAULT_CPP = Path("clients/cpp/build/hagil_example")
CLASSES = ("a", "b", "c", "d", "l", "o", "v", "w", "y", "5")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--landmarks", type=Path, default=DEFAULT_LANDMARKS, help="landmark dataset .npz")
    p.add_argument("--strategy", default="icarl", help="strategy of the model taught and exported")
    p.add_argument("--calls", type=int, default=3000, help="calls per one-hand figure")
    p.add_argument("--batch", type=int, default=64, help="hands per batched call")
    p.add_argument("--cpp", type=Path, default=DEFAULT_CPP, help="C++ hagil_example (skipped if missing)")
    p.add_argument("--json", type=Path, default=None, help="also write the figures here")


def _p50_us(fn: Callable[[], object], n: int) -> float:
    from hagil_tools.bench.timer import median_us

    return median_us(fn, n)


def _Server(strategy: str) -> BenchServer:  # noqa: N802
    """`hagil serve` in a child process on a free loopback port, with a temporary registry."""
    defaults = {"strategy": strategy, "strategy_params": {"epochs_first": 30}}
    return BenchServer({"model_defaults": defaults}, prefix="hagil-bench-export-")


def _cpp_p50_us(example: Path, target: str, model: str, one: np.ndarray, n: int) -> float:
    with tempfile.NamedTemporaryFile("w", suffix=".txt") as fh:
        np.savetxt(fh, one.reshape(1, -1), fmt="%.9g")
        fh.flush()
        command = [str(example), "--target", target, "--model", model, "bench", fh.name, str(n)]
        done = subprocess.run(command, capture_output=True, text=True, timeout=600, check=True)
    found = re.search(r"predict_p50_us (\S+)", done.stdout)
    if found is None:
        raise RuntimeError(f"no predict_p50_us in the C++ example's output: {done.stdout!r}")
    return float(found.group(1))


def run(args: argparse.Namespace) -> int:
    import onnxruntime as ort
    from tqdm import tqdm

    from hagil_client import HagilClient
    from hagil_service._proto.hagil.v1 import gesture_service_pb2 as pb
    from hagil_service.learning.export.onnx_export import export_version
    from hagil_service.learning.export.runtime import session_options
    from hagil_service.learning.learner import IncrementalLearner
    from hagil_service.registry import ModelRegistry
    from hagil_tools.cli.bench import emit

    with np.load(args.landmarks, allow_pickle=False) as z:
        lm, labels, names, subjects = z["landmarks"], z["labels"], list(z["class_names"]), z["subjects"]
    teach = {c: lm[(labels == names.index(c)) & (subjects <= 2)][:40] for c in CLASSES}
    queries = lm[subjects >= 3]
    one, batch = np.ascontiguousarray(queries[:1]), np.ascontiguousarray(queries[: args.batch])
    n, nb, b = args.calls, max(args.calls // 10, 50), args.batch
    us: dict[str, float] = {}
    info: dict[str, object] = {"strategy": args.strategy, "batch": b, "calls": n}
    steps = tqdm(total=5, desc="bench export", unit="step")
    server = _Server(args.strategy)
    try:
        model = "bench-export"
        with HagilClient(server.target, timeout=600) as client:
            client.add_class(teach, model_id=model)
            steps.update()
            registry = ModelRegistry.open(server.data_dir)
            try:
                blob, record = export_version(registry, model)
                learner = IncrementalLearner.from_bytes(registry.read_artifact(record))
            finally:
                registry.close()
            info["onnx_bytes"] = len(blob)
            tuned = ort.InferenceSession(blob, session_options(), providers=["CPUExecutionProvider"])
            default = ort.InferenceSession(blob, providers=["CPUExecutionProvider"])
            steps.update()
            us["numpy_one_us"] = _p50_us(lambda: learner.scores(one), n)
            us["onnx_one_us"] = _p50_us(lambda: tuned.run(None, {"landmarks": one}), n)
            us["onnx_default_options_one_us"] = _p50_us(lambda: default.run(None, {"landmarks": one}), n)
            us[f"numpy_batch{b}_us"] = _p50_us(lambda: learner.scores(batch), nb)
            us[f"onnx_batch{b}_us"] = _p50_us(lambda: tuned.run(None, {"landmarks": batch}), nb)
            us[f"onnx_default_options_batch{b}_us"] = _p50_us(
                lambda: default.run(None, {"landmarks": batch}), nb
            )
            steps.update()
            hand = pb.LandmarkArray(dims=3, values=one.ravel().tolist())
            request = pb.PredictRequest(model_id=model, landmarks=hand)
            us["grpc_python_p50_us"] = _p50_us(lambda: client.predict_raw(request), n)
            steps.update()
            if args.cpp.is_file():
                us["grpc_cpp_p50_us"] = _cpp_p50_us(args.cpp, server.target, model, one, n)
                # The Python figure again right after, so a drift of the shared machine shows.
                us["grpc_python_p50_again_us"] = _p50_us(lambda: client.predict_raw(request), n)
            else:
                info["grpc_cpp_p50_us"] = f"skipped: {args.cpp} not built (see clients/cpp)"
            steps.update()
    finally:
        steps.close()
        server.close()
    ratios = {
        "onnx_one_vs_numpy_one": us["onnx_one_us"] / us["numpy_one_us"],
        f"onnx_vs_numpy_batch{b}": us[f"onnx_batch{b}_us"] / us[f"numpy_batch{b}_us"],
    }
    if "grpc_cpp_p50_us" in us:
        python = min(us["grpc_python_p50_us"], us["grpc_python_p50_again_us"])
        ratios["grpc_cpp_vs_python_p50"] = us["grpc_cpp_p50_us"] / python
    info["measured_at"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    emit({**info, **us, **ratios}, args.json)
    return 0
