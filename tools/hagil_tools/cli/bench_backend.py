"""Landmark backend: detection rate, latency vs a bare HandLandmarker.detect, extract scaling, agreement.

Run from the repository root (the defaults point at ../shared/datasets):

    hagil bench backend                      # everything, all 2515 Massey photos
    hagil bench backend --latency-images 200 --throughput-images 400   # a quicker look

Latency is measured per photo, interleaved, in one process and one run: (a) the backend from JPEG
bytes (decode + pad/scale + detect + mapping back), (b) a bare MediaPipe ``HandLandmarker.detect``
on the exact padded array the backend hands MediaPipe, (c) the same bare call on the photo as it is
(it misses ~28% of these tight crops, so it is cheaper but not the same work). The backend's own
overhead is (a) against (b). Throughput runs `extract` end to end (process start included) with 1
and with N workers on the same files.

    hagil bench backend --retry-sizes 0,100,64 --retry-only   # what the no-hand retries buy and cost
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from hagil_service.cli.argtypes import positive_int
from hagil_service.cli.extract import parse_backend_params
from hagil_service.common.errors import InvalidInputError
from hagil_service.landmarks import apply_transform, decode_image, load_backend
from hagil_service.landmarks.extract import ImageSet, extract_images, scan_image_dir
from hagil_tools.bench.detection_retry import retry_figures

DEFAULT_IMAGES = Path("../shared/datasets/massey_asl_photos")
DEFAULT_REFERENCE = Path("../shared/datasets/massey_asl_mediapipe/landmarks.npz")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--images", type=Path, default=DEFAULT_IMAGES, help="<class>/<image> folder")
    p.add_argument(
        "--reference",
        type=Path,
        default=DEFAULT_REFERENCE,
        help="landmark .npz with 'files' to compare against",
    )
    p.add_argument("--param", action="append", default=[], metavar="KEY=VALUE", help="mediapipe parameter")
    p.add_argument(
        "--latency-images", type=int, default=300, help="photos in the latency comparison (0: all)"
    )
    p.add_argument("--throughput-images", type=int, default=0, help="photos per extract run (0: all)")
    p.add_argument("--workers", type=positive_int, default=2, help="workers of the parallel extract run")
    p.add_argument("--skip-throughput", action="store_true", help="only detection rate, agreement, latency")
    p.add_argument(
        "--retry-sizes",
        default="",
        metavar="N,N",
        help="also measure the retries on the photos downscaled to NxN (0: as they are), e.g. 100,64",
    )
    p.add_argument("--retry-images", type=int, default=0, help="photos per retry size (0: all)")
    p.add_argument("--retry-only", action="store_true", help="only the --retry-sizes figures")
    p.add_argument("--json", type=Path, default=None, help="also write the figures here")


def _spread(n: int, k: int) -> np.ndarray:
    """k indices spread evenly over n (every class and subject represented, deterministic)."""
    if k <= 0 or k >= n:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, k).round().astype(np.int64))


def _latency(images: ImageSet, idx: np.ndarray, params: dict[str, Any]) -> dict[str, Any]:
    import mediapipe as mp
    from mediapipe.tasks.python import vision

    backend = load_backend("mediapipe", params)
    bare = backend.create_landmarker(vision.RunningMode.IMAGE)  # type: ignore[attr-defined]
    raw_bytes = [(images.root / images.files[i]).read_bytes() for i in idx]
    decoded = [decode_image(b) for b in raw_bytes]
    padded = [
        apply_transform(img, backend.plan_input(img, backend.params.padding))  # type: ignore[attr-defined]
        for img in decoded
    ]

    def run_backend(k: int) -> int:
        return len(backend.detect(decode_image(raw_bytes[k])))

    def run_bare(arr: np.ndarray) -> int:
        return len(bare.detect(mp.Image(image_format=mp.ImageFormat.SRGB, data=arr)).hand_landmarks)

    for k in range(min(5, len(idx))):  # warm-up: first calls allocate
        run_backend(k), run_bare(padded[k]), run_bare(decoded[k])
    t_backend: list[float] = []
    t_input: list[float] = []
    t_raw: list[float] = []
    hit_raw = 0
    for k in range(len(idx)):
        calls = [
            (t_backend, lambda k=k: run_backend(k)),
            (t_input, lambda k=k: run_bare(padded[k])),
            (t_raw, lambda k=k: run_bare(decoded[k])),
        ]
        shift = k % 3  # rotate the order so no variant always runs first after a cache-cold switch
        for store, fn in calls[shift:] + calls[:shift]:
            t0 = time.perf_counter_ns()
            found = fn()
            store.append((time.perf_counter_ns() - t0) / 1e6)
            if store is t_raw:
                hit_raw += found > 0
    bare.close()
    backend.close()
    med_b, med_i, med_r = (statistics.median(t) for t in (t_backend, t_input, t_raw))
    diffs = [b - i for b, i in zip(t_backend, t_input, strict=True)]
    return {
        "latency_images": len(idx),
        "latency_backend_ms_median": med_b,
        "latency_bare_padded_ms_median": med_i,
        "latency_bare_raw_ms_median": med_r,
        "overhead_vs_bare_padded_pct": 100 * (med_b / med_i - 1),
        "overhead_paired_median_ms": statistics.median(diffs),
        "overhead_paired_pct": 100 * statistics.median(diffs) / med_i,
        "overhead_vs_bare_raw_pct": 100 * (med_b / med_r - 1),
        "bare_raw_detection_rate": hit_raw / len(idx),
    }


def _agreement(result_arrays: dict[str, np.ndarray], reference: Path) -> dict[str, Any]:
    with np.load(reference, allow_pickle=False) as z:
        ref_files = [str(f) for f in z["files"]]
        ref_lm = z["landmarks"]
    where = {f: i for i, f in enumerate(ref_files)}
    pairs = [(i, where[str(f)]) for i, f in enumerate(result_arrays["files"]) if str(f) in where]
    if not pairs:
        return {"agreement_files": 0}
    ours = result_arrays["landmarks"][[a for a, _ in pairs], :, :2]
    theirs = ref_lm[[b for _, b in pairs], :, :2]
    err = np.abs(ours - theirs).max(axis=(1, 2))
    return {
        "agreement_files": len(pairs),
        "agreement_max_abs_dxdy_median": float(np.median(err)),
        "agreement_max_abs_dxdy_p90": float(np.percentile(err, 90)),
        "agreement_share_below_0.05": float((err < 0.05).mean()),
    }


def _retry_sizes(text: str) -> list[int]:
    try:
        sizes = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise InvalidInputError(f"--retry-sizes expects integers like 100,64, got {text!r}") from None
    if any(s < 0 for s in sizes):
        raise InvalidInputError(f"--retry-sizes must be >= 0, got {text!r}")
    return sizes


def run(args: argparse.Namespace) -> int:
    params = parse_backend_params(args.param)
    images = scan_image_dir(args.images)
    sizes = _retry_sizes(args.retry_sizes)
    out: dict[str, Any] = {
        "images": str(args.images),
        "cpus": os.cpu_count(),
        "load_avg_start": os.getloadavg()[0],
    }
    if sizes:
        files = [images.root / images.files[i] for i in _spread(len(images), args.retry_images)]
        for size in sizes:
            print(f"retries on {size or 'original'} px photos ...", file=sys.stderr, flush=True)
            out[f"retry_{size or 'original'}"] = retry_figures(files, size, params)
    if args.retry_only:
        return _report(args, out)
    sample = images.subset(_spread(len(images), args.throughput_images))
    print(f"extract, 1 worker, {len(sample)} photos ...", file=sys.stderr, flush=True)
    one = extract_images(sample, "mediapipe", params, workers=1)
    out["backend_version"] = one.summary["backend_version"]
    out["photos"] = one.summary["images_read"]
    out["detection_rate"] = one.summary["detection_rate"]
    out["images_without_hand"] = one.summary["images_without_hand"]
    out["images_with_several_hands"] = one.summary["images_with_several_hands"]
    out["extract_median_ms_per_image"] = one.summary["median_ms_per_image"]
    if args.reference and args.reference.is_file():
        out.update(_agreement(one.arrays, args.reference))
    if not args.skip_throughput:
        print(f"extract, {args.workers} workers ...", file=sys.stderr, flush=True)
        many = extract_images(sample, "mediapipe", params, workers=args.workers)
        out["throughput_1_worker_img_s"] = one.summary["images_per_s"]
        out[f"throughput_{args.workers}_workers_img_s"] = many.summary["images_per_s"]
        out["throughput_speedup"] = many.summary["images_per_s"] / one.summary["images_per_s"]
        # Cores actually obtained and CPU per image: on a shared machine the speedup is capped by the
        # cores other processes leave free, while equal CPU per image shows the workers do not contend.
        out["cores_used_1_worker"] = one.summary["cores_used"]
        out[f"cores_used_{args.workers}_workers"] = many.summary["cores_used"]
        out["cpu_ms_per_image_1_worker"] = one.summary["cpu_ms_per_image"]
        out[f"cpu_ms_per_image_{args.workers}_workers"] = many.summary["cpu_ms_per_image"]
        out["parallel_rows_identical"] = bool(
            np.array_equal(one.arrays["landmarks"], many.arrays["landmarks"])
        )
    print("latency ...", file=sys.stderr, flush=True)
    out.update(_latency(images, _spread(len(images), args.latency_images), params))
    return _report(args, out)


def _report(args: argparse.Namespace, out: dict[str, Any]) -> int:
    out["load_avg_end"] = os.getloadavg()[0]
    flat = {
        (f"{k}.{kk}" if isinstance(v, dict) else k): vv
        for k, v in out.items()
        for kk, vv in (v.items() if isinstance(v, dict) else [(k, v)])
    }
    width = max(len(k) for k in flat)
    for key, value in flat.items():
        shown = f"{value:.4g}" if isinstance(value, float) else value
        print(f"{key:<{width}}  {shown}")
    if args.json:
        args.json.write_text(json.dumps(out, indent=2))
    return 0
