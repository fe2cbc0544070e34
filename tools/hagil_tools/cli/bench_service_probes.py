"""`hagil bench service`'s side probes: the in-process batch scoring path and Predict with JPEG images."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

CLASSES = ("a", "b", "c", "d", "l", "o", "v", "w", "y", "5")
"""The bench model's classes (letters and digits of Massey)."""


def batch_scoring(probe: np.ndarray) -> dict[str, float]:
    """µs per call and per hand of ``LoadedVersion.scores`` at batch 1, 8, 64 and 1024, for a
    learner like the served one (same network, 10 classes; BLAS at one thread, as served)."""
    from threadpoolctl import threadpool_limits

    from hagil_service.learning.learner import IncrementalLearner
    from hagil_service.registry.types import VersionRecord
    from hagil_service.serving.models import LoadedVersion

    learner = IncrementalLearner.from_bytes(_bench_learner_bytes(probe))
    record = VersionRecord(model_id="bench", version=1, created_at=0.0, content_hash="", size_bytes=0)
    loaded = LoadedVersion(record, learner)
    out: dict[str, float] = {}
    with threadpool_limits(limits=1, user_api="blas"):
        for batch in (1, 8, 64, 1024):
            x = np.ascontiguousarray(np.resize(probe, (batch, 21, 3)).astype(np.float32))
            for _ in range(10):
                loaded.scores(x)
            n = max(20, 4000 // batch)
            t0 = time.perf_counter()
            for _ in range(n):
                loaded.scores(x)
            per_call = (time.perf_counter() - t0) / n
            out[f"scoring_batch{batch}_us_per_call"] = per_call * 1e6
            out[f"scoring_batch{batch}_us_per_hand"] = per_call * 1e6 / batch
    return out


def _bench_learner_bytes(probe: np.ndarray) -> bytes:
    from hagil_service.learning.learner import IncrementalLearner, LearnerConfig

    learner = IncrementalLearner(LearnerConfig(strategy_params={"epochs_first": 3}))
    per = len(probe) // len(CLASSES)
    learner.learn({c: probe[i * per : (i + 1) * per].astype(np.float32) for i, c in enumerate(CLASSES)})
    return learner.to_bytes()


def jpeg_predict(stub: Any, pb: Any, model: str, images: Path, count: int) -> dict[str, float]:
    from hagil_service.config import BackendSettings
    from hagil_service.landmarks import decode_image, load_backend

    files = sorted(p for p in images.glob("*/*.jpeg"))
    files = [files[i] for i in np.linspace(0, len(files) - 1, min(count, len(files))).round().astype(int)]
    blobs = [f.read_bytes() for f in files]
    settings = BackendSettings()  # the server's default backend and parameters
    backend = load_backend(settings.name, settings.params)
    requests = [
        pb.PredictRequest(model_id=model, images=[pb.ImageInput(data=b, name=f.name)])
        for b, f in zip(blobs, files, strict=True)
    ]
    local, remote = [], []
    for r in requests[:5]:
        stub.Predict(r, timeout=30)
        backend.detect(decode_image(r.images[0].data))
    for _round in range(2):  # interleaved rounds, so drift in machine load hits both alike
        for blob in blobs:
            t0 = time.perf_counter()
            backend.detect(decode_image(blob))
            local.append(time.perf_counter() - t0)
        for r in requests:
            t0 = time.perf_counter()
            stub.Predict(r, timeout=30)
            remote.append(time.perf_counter() - t0)
    backend.close()
    lp, rp = float(np.median(local)) * 1000, float(np.median(remote)) * 1000
    return {
        "jpeg_backend_inprocess_p50_ms": lp,
        "jpeg_predict_p50_ms": rp,
        "jpeg_ratio": rp / lp,
        "jpeg_images": len(blobs),
    }
