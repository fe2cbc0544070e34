"""What the MediaPipe backend's retries buy on small photos, and what they cost.

Each photo is downscaled to ``size`` x ``size`` into a temporary folder (never kept), read back
as bytes and decoded as the service would, then detected by two backends in alternating order:
one with the configured ``retries`` and one without. A photo the second finds at once must cost
the first nothing more (the paired median difference is the figure); on a photo it misses, the
retries are the extra cost, and the rescued photos are the gain.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from hagil_service.landmarks import decode_image, load_backend


def _median(xs: list[float]) -> float | None:
    return statistics.median(xs) if xs else None


def retry_figures(files: list[Path], size: int, params: dict[str, Any]) -> dict[str, Any]:
    """Detection rate and per-photo cost with and without retries on ``size``-pixel crops (0: as is)."""
    with_retry = load_backend("mediapipe", params)
    without = load_backend("mediapipe", {**params, "retries": ""})
    t_on: list[float] = []
    t_off: list[float] = []
    hit_on: list[bool] = []
    hit_off: list[bool] = []
    with tempfile.TemporaryDirectory(prefix="hagil-crops-") as tmp:
        data = []
        for i, f in enumerate(files):
            img = cv2.imread(str(f), cv2.IMREAD_COLOR)
            if img is None:
                continue
            if size:
                img = cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA)
            out = Path(tmp) / f"{i}.png"  # lossless: the crop is the downscale, nothing more
            cv2.imwrite(str(out), img)
            data.append(out.read_bytes())
        for k in range(min(3, len(data))):  # warm-up
            with_retry.detect(decode_image(data[k]))
            without.detect(decode_image(data[k]))
        for k, raw in enumerate(data):
            order = [(with_retry, t_on, hit_on), (without, t_off, hit_off)]
            for backend, times, hits in order if k % 2 else order[::-1]:
                t0 = time.perf_counter_ns()
                found = bool(backend.detect(decode_image(raw)))
                times.append((time.perf_counter_ns() - t0) / 1e6)
                hits.append(found)
    with_retry.close()
    without.close()
    first = np.array(hit_off)
    on, off = np.array(t_on), np.array(t_off)
    n = len(first)
    return {
        "size": size or "original",
        "photos": n,
        "detection_rate_first_attempt": float(first.mean()) if n else None,
        "detection_rate_with_retries": float(np.mean(hit_on)) if n else None,
        "rescued_by_retries": int(np.sum(np.array(hit_on) & ~first)),
        "found_at_once_ms_median_with_retries": _median(on[first].tolist()),
        "found_at_once_ms_median_without": _median(off[first].tolist()),
        "found_at_once_extra_ms_paired_median": _median((on[first] - off[first]).tolist()),
        "missed_at_once_photos": int((~first).sum()),
        "missed_at_once_ms_median_with_retries": _median(on[~first].tolist()),
        "missed_at_once_ms_median_without": _median(off[~first].tolist()),
        "retries": [a.model_dump() for a in with_retry.params.retries],  # type: ignore[attr-defined]
    }
