"""Real Massey photos for the landmark tests: a fixed sample, image encoding, a Model Maker folder."""

from __future__ import annotations

import csv
import io
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np
import pytest

SHARED = Path(__file__).resolve().parents[2].parent / "shared" / "datasets"
PHOTOS = SHARED / "massey_asl_photos"
REFERENCE = SHARED / "massey_asl_mediapipe" / "landmarks.npz"

requires_massey = pytest.mark.skipif(
    not (PHOTOS / "subjects.csv").is_file() or not REFERENCE.is_file(),
    reason="needs ../shared/datasets/massey_asl_photos and massey_asl_mediapipe",
)


@lru_cache(maxsize=1)
def photo_rows() -> tuple[dict[str, str], ...]:
    with (PHOTOS / "subjects.csv").open(newline="") as fh:
        return tuple(sorted(csv.DictReader(fh), key=lambda r: r["file"]))


def sample_files(per_class: int = 4) -> list[str]:
    """``per_class`` photos of every class, each from a different subject (rotating over the 5).

    Fixed: the same 144 files every run, covering all 36 classes and all 5 subjects, with the
    lighting varying too (the photo taken is the one in the middle of that subject's files).
    """
    by_class: dict[str, dict[int, list[str]]] = {}
    for row in photo_rows():
        cls = row["file"].split("/")[0]
        by_class.setdefault(cls, {}).setdefault(int(row["subject"]), []).append(row["file"])
    out = []
    for k, subjects in enumerate(by_class.values()):
        order = sorted(subjects)
        chosen = [order[(k + j) % len(order)] for j in range(min(per_class, len(order)))]
        for j, s in enumerate(chosen):
            files = subjects[s]
            out.append(files[(len(files) * (2 * j + 1)) // (2 * per_class)])
    return out


def subject_of() -> dict[str, int]:
    return {r["file"]: int(r["subject"]) for r in photo_rows()}


def load_rgb(rel: str) -> np.ndarray:
    img = cv2.imread(str(PHOTOS / rel), cv2.IMREAD_COLOR)
    assert img is not None, rel
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


@lru_cache(maxsize=1)
def reference() -> dict[str, np.ndarray]:
    """file -> 21 x 3 landmarks of the legacy MediaPipe extraction (padded photos, mapped back)."""
    with np.load(REFERENCE, allow_pickle=False) as z:
        return {str(f): lm for f, lm in zip(z["files"], z["landmarks"], strict=True)}


def max_xy_error(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(np.asarray(a)[:, :2] - np.asarray(b)[:, :2]).max())


def make_image_dir(root: Path, files: list[str], subjects_csv: bool = True) -> Path:
    """A Model Maker folder of symlinks to the photos (never copies), with subjects.csv."""
    subjects = subject_of()
    root.mkdir(parents=True, exist_ok=True)
    for rel in files:
        dst = root / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        dst.symlink_to(PHOTOS / rel)
    if subjects_csv:
        with (root / "subjects.csv").open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["file", "subject"])
            w.writerows([rel, subjects[rel]] for rel in files)
    return root


def encode(rgb: np.ndarray, fmt: str, exif_orientation: int | None = None, **save: object) -> bytes:
    """Encode an RGB array with Pillow (an encoder independent of the OpenCV decoder under test)."""
    from PIL import Image

    im = Image.fromarray(rgb)
    kwargs: dict[str, object] = dict(save)
    if exif_orientation is not None:
        exif = im.getexif()
        exif[0x0112] = exif_orientation
        kwargs["exif"] = exif.tobytes()
    buf = io.BytesIO()
    im.save(buf, fmt, **kwargs)
    return buf.getvalue()
