"""Folder of photos -> landmark dataset (.npz), in parallel processes: the engine of `hagil extract`.

The folder follows MediaPipe Model Maker's convention, ``<class>/<image files>``, with an optional
``subjects.csv`` (columns ``file,subject``; ``file`` relative to the folder) beside the class
folders. The output has the arrays of the datasets in ``shared/datasets`` and loads with
``hagil_service.learning.data.load_dataset``. One row per image that shows a hand: when a backend finds
several, the largest (by bounding box) is kept, as the gesture is made by the prominent hand.

Processes rather than threads: MediaPipe holds the GIL while it converts results, and one
landmarker uses about one core, so N processes with one landmarker each scale with the cores.
"""

from __future__ import annotations

import csv
import multiprocessing
import os
import resource
import statistics
import time
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hagil_service.common.errors import FailedPreconditionError, HagilError, InvalidInputError
from hagil_service.landmarks.decode import IMAGE_SUFFIXES, read_image_file
from hagil_service.landmarks.registry import backend_params, load_backend
from hagil_service.landmarks.types import HandDetection

SUBJECTS_FILE = "subjects.csv"


@dataclass
class ImageSet:
    """The images of a Model Maker folder: paths relative to ``root``, labels, subjects (-1 unknown)."""

    root: Path
    files: list[str]
    labels: np.ndarray
    class_names: list[str]
    subjects: np.ndarray

    def __len__(self) -> int:
        return len(self.files)

    def subset(self, indices: np.ndarray | list[int]) -> ImageSet:
        idx = np.asarray(indices, dtype=np.int64)
        return ImageSet(
            self.root, [self.files[i] for i in idx], self.labels[idx], self.class_names, self.subjects[idx]
        )


def scan_image_dir(root: str | Path) -> ImageSet:
    """List ``root/<class>/<image>`` (sorted class names, sorted files); read subjects.csv if present."""
    base = Path(root)
    if not base.is_dir():
        raise InvalidInputError(f"images folder not found: {base}")
    class_dirs = sorted(d for d in base.iterdir() if d.is_dir() and not d.name.startswith("."))
    files: list[str] = []
    labels: list[int] = []
    class_names: list[str] = []
    for d in class_dirs:
        images = sorted(
            f.name
            for f in d.iterdir()
            if f.is_file() and not f.name.startswith(".") and f.suffix.lower() in IMAGE_SUFFIXES
        )
        if not images:
            continue
        label = len(class_names)
        class_names.append(d.name)
        files.extend(f"{d.name}/{name}" for name in images)
        labels.extend([label] * len(images))
    if not files:
        raise InvalidInputError(
            f"no images in {base}: expected <class>/<image> with suffixes {', '.join(IMAGE_SUFFIXES)}"
        )
    subjects = read_subjects(base / SUBJECTS_FILE, files)
    return ImageSet(base, files, np.asarray(labels, dtype=np.int64), class_names, subjects)


def read_subjects(csv_path: Path, files: list[str]) -> np.ndarray:
    """Subject id per file from ``file,subject`` rows (a bare file name matches too); -1 when absent."""
    out = np.full(len(files), -1, dtype=np.int64)
    if not csv_path.is_file():
        return out
    by_path: dict[str, int] = {}
    by_name: dict[str, int | None] = {}
    with csv_path.open(newline="", encoding="utf-8-sig") as fh:
        reader = csv.DictReader(fh)
        if reader.fieldnames is None or not {"file", "subject"} <= set(reader.fieldnames):
            raise InvalidInputError(
                f"{csv_path}: needs columns 'file' and 'subject', has {reader.fieldnames}"
            )
        for line, row in enumerate(reader, start=2):
            try:
                subject = int(str(row["subject"]).strip())
            except ValueError:
                raise InvalidInputError(
                    f"{csv_path}:{line}: subject must be an integer, got {row['subject']!r}"
                ) from None
            rel = Path(str(row["file"]).strip()).as_posix()
            by_path[rel] = subject
            name = rel.rsplit("/", 1)[-1]
            by_name[name] = subject if name not in by_name or by_name[name] == subject else None
    for i, f in enumerate(files):
        s = by_path.get(f)
        if s is None:
            s = by_name.get(f.rsplit("/", 1)[-1])
        if s is not None:
            out[i] = s
    return out


@dataclass
class ImageResult:
    """What one worker found in one image."""

    index: int
    hand: HandDetection | None = None
    hands: int = 0
    ms: float = 0.0
    error: str | None = None


def pick_hand(hands: list[HandDetection]) -> HandDetection | None:
    """The largest hand by bounding-box area (ties: the backend's order)."""
    if not hands:
        return None
    return max(hands, key=lambda d: (d.bbox[2] - d.bbox[0]) * (d.bbox[3] - d.bbox[1]))


class _Worker:
    """One backend per process; decoding and detection timed together, per image."""

    def __init__(self, backend: str, params: dict[str, Any]) -> None:
        import cv2

        cv2.setNumThreads(1)  # one core per worker process; OpenCV's own threads would oversubscribe
        self.backend = load_backend(backend, params)

    def run(self, root: str, batch: list[tuple[int, str]]) -> list[ImageResult]:
        out = []
        for index, rel in batch:
            t0 = time.perf_counter()
            try:
                image = read_image_file(Path(root) / rel)
                hands = self.backend.detect(image)
            except HagilError as exc:
                out.append(ImageResult(index, ms=(time.perf_counter() - t0) * 1e3, error=str(exc)))
                continue
            except (RuntimeError, ValueError) as exc:  # a backend failure on this image, not on all
                out.append(ImageResult(index, ms=(time.perf_counter() - t0) * 1e3, error=f"{rel}: {exc}"))
                continue
            ms = (time.perf_counter() - t0) * 1e3
            out.append(ImageResult(index, pick_hand(hands), len(hands), ms))
        return out

    def close(self) -> None:
        self.backend.close()


_WORKER: _Worker | None = None


def _init_process(backend: str, params: dict[str, Any]) -> None:
    global _WORKER
    _WORKER = _Worker(backend, params)


def _run_in_process(root: str, batch: list[tuple[int, str]]) -> tuple[str, dict[str, Any], list[ImageResult]]:
    assert _WORKER is not None, "worker process not initialised"
    return _WORKER.backend.version, _WORKER.backend.describe(), _WORKER.run(root, batch)


def _batches(n: int, workers: int) -> Iterator[list[int]]:
    size = max(1, min(32, n // (workers * 8) or 1))
    for start in range(0, n, size):
        yield list(range(start, min(n, start + size)))


@dataclass
class ExtractOutput:
    arrays: dict[str, np.ndarray]
    summary: dict[str, Any]
    results: list[ImageResult] = field(repr=False, default_factory=list)


def extract_images(
    images: ImageSet,
    backend: str = "mediapipe",
    params: dict[str, Any] | None = None,
    workers: int = 1,
    progress: Callable[[int], None] | None = None,
) -> ExtractOutput:
    """Run ``backend`` over every image; ``progress(k)`` is called as k more images finish.

    ``workers=1`` runs in this process; more start that many processes (spawned, each with its own
    backend). Rows come out in file order whatever the number of workers.
    """
    if workers < 1:
        raise InvalidInputError(f"workers must be >= 1, got {workers}")
    params = dict(params or {})
    n = len(images)
    results: list[ImageResult | None] = [None] * n
    root = str(images.root)
    t_start, cpu_start = time.perf_counter(), _cpu_seconds()
    if workers == 1:
        worker = _Worker(backend, params)
        version, described = worker.backend.version, worker.backend.describe()
        try:
            for idx in _batches(n, 1):
                for r in worker.run(root, [(i, images.files[i]) for i in idx]):
                    results[r.index] = r
                if progress:
                    progress(len(idx))
        finally:
            worker.close()
    else:
        # Parameters are checked here (cheap) but models are built only in the workers, so the
        # processes start at once instead of after a model load in this one.
        backend_params(backend, params)
        version, described = "", {}
        ctx = multiprocessing.get_context("spawn")  # fork would copy MediaPipe's threads and locks
        with ProcessPoolExecutor(
            workers, mp_context=ctx, initializer=_init_process, initargs=(backend, params)
        ) as ex:
            pending: dict[Future[tuple[str, dict[str, Any], list[ImageResult]]], int] = {}
            for idx in _batches(n, workers):
                fut = ex.submit(_run_in_process, root, [(i, images.files[i]) for i in idx])
                pending[fut] = len(idx)
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    count = pending.pop(fut)
                    try:
                        version, described, batch_results = fut.result()
                    except BrokenProcessPool as exc:
                        raise FailedPreconditionError(
                            f"an extract worker process died ({exc}); run with --workers 1 to see why"
                        ) from None
                    for r in batch_results:
                        results[r.index] = r
                    if progress:
                        progress(count)
    wall, cpu = time.perf_counter() - t_start, _cpu_seconds() - cpu_start
    final = [r for r in results if r is not None]
    return ExtractOutput(
        _arrays(images, final),
        _summary(images, final, wall, cpu, workers, backend, version, described),
        final,
    )


def _cpu_seconds() -> float:
    """CPU time of this process and of its reaped children (the worker processes, once joined)."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _arrays(images: ImageSet, results: list[ImageResult]) -> dict[str, np.ndarray]:
    kept = [r for r in results if r.hand is not None]
    idx = np.asarray([r.index for r in kept], dtype=np.int64)
    lm = np.stack([r.hand.landmarks for r in kept]) if kept else np.zeros((0, 21, 3), np.float32)  # type: ignore[union-attr]
    return {
        "landmarks": lm.astype(np.float32),
        "labels": images.labels[idx].astype(np.int64),
        "class_names": np.asarray(images.class_names, dtype=str),
        "subjects": images.subjects[idx].astype(np.int64),
        "files": np.asarray([images.files[i] for i in idx], dtype=str),
        "handedness": np.asarray([r.hand.handedness for r in kept], dtype=str),  # type: ignore[union-attr]
        "handedness_score": np.asarray([r.hand.handedness_score for r in kept], dtype=np.float32),  # type: ignore[union-attr]
    }


def _summary(
    images: ImageSet,
    results: list[ImageResult],
    wall: float,
    cpu: float,
    workers: int,
    backend: str,
    version: str,
    described: dict[str, Any],
) -> dict[str, Any]:
    errors = [r for r in results if r.error is not None]
    read = [r for r in results if r.error is None]
    no_hand = [images.files[r.index] for r in read if r.hand is None]
    found = [r for r in read if r.hand is not None]
    ms = [r.ms for r in read]
    rows_per_class = np.bincount(images.labels[[r.index for r in found]], minlength=len(images.class_names))
    return {
        "images_dir": str(images.root),
        "backend": backend,
        "backend_version": version,
        "backend_params": described.get("params", {}),
        "workers": workers,
        "images_found": len(images),
        "images_read": len(read),
        "images_unreadable": len(errors),
        "unreadable": [{"file": images.files[r.index], "error": r.error} for r in errors],
        "hands_found": len(found),
        "hands_detected_total": int(sum(r.hands for r in read)),
        "images_with_several_hands": sum(1 for r in read if r.hands > 1),
        "images_without_hand": len(no_hand),
        "no_hand_files": no_hand,
        "detection_rate": len(found) / len(read) if read else 0.0,
        "median_ms_per_image": statistics.median(ms) if ms else None,
        "p90_ms_per_image": float(np.percentile(ms, 90)) if ms else None,
        "wall_s": wall,
        "cpu_s": cpu,
        "cores_used": cpu / wall if wall > 0 else None,
        "cpu_ms_per_image": 1e3 * cpu / len(results) if results else None,
        "images_per_s": len(results) / wall if wall > 0 else None,
        "classes": len(images.class_names),
        "classes_without_rows": [
            c for c, k in zip(images.class_names, rows_per_class, strict=True) if k == 0
        ],
        "subjects_known": int((images.subjects >= 0).sum()),
    }


def save_dataset(path: str | Path, arrays: dict[str, np.ndarray]) -> Path:
    """Write the arrays as a compressed .npz, atomically (a partial file never appears under ``path``)."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")
    with tmp.open("wb") as fh:
        np.savez_compressed(fh, **arrays)  # type: ignore[arg-type]
    os.replace(tmp, out)
    return out
