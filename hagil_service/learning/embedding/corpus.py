"""The pretraining corpus: Massey, borisgraudt and kazuhito00 landmarks under one label space.

Labels are hand shapes, not data-set classes: borisgraudt's letters are Massey's letters (``A`` is
``a``), and Massey's identical shapes (0/o, 2/v, 6/w) share one label. ``exclude`` removes every
sample whose shape is, or nearly is, one of the given Massey classes, from every data set, so a
leave-classes-out run never pretrains on a shape it then teaches (kazuhito00's Open, Close and
Pointer count as 5/b, s/a and 1/d).
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hagil_service.learning.data import load_dataset

DATASETS = ("massey_asl_mediapipe", "borisgraudt_asl_letters", "kazuhito00_keypoints")
DEFAULT_ROOT = Path(__file__).resolve().parents[3].parent / "shared" / "datasets"
SAME_SHAPE = {"0": "o", "2": "v", "6": "w"}
"""Massey classes photographed with the same hand shape as another: one pretraining label."""
NEAR_SHAPE = {"1": {"d"}, "d": {"1"}, "9": {"f"}, "f": {"9"}}
"""Near-identical shapes (README caveats): excluded together, but kept apart as labels."""
KAZUHITO_SHAPES = {"Open": {"5", "b"}, "Close": {"s", "a"}, "Pointer": {"1", "d"}}


def shape_label(dataset: str, class_name: str) -> str:
    """The pretraining label of a data set's class."""
    if dataset.startswith("kazuhito00"):
        return f"kazuhito00:{class_name}"
    name = class_name.lower()
    return SAME_SHAPE.get(name, name)


def shapes_of(massey_classes: Iterable[str]) -> set[str]:
    """Every Massey class name that shares or nearly shares a shape with the given ones."""
    out: set[str] = set()
    inverse = {v: k for k, v in SAME_SHAPE.items()}
    for c in massey_classes:
        c = c.lower()
        group = {c, SAME_SHAPE.get(c, c), inverse.get(c, c)}
        for g in list(group):
            group |= NEAR_SHAPE.get(g, set())
        out |= group
    return out


def excluded(dataset: str, class_name: str, held_out: set[str]) -> bool:
    if dataset.startswith("kazuhito00"):
        return bool(KAZUHITO_SHAPES.get(class_name, set()) & held_out)
    return class_name.lower() in held_out


@dataclass
class Corpus:
    """x, y, z landmarks (N x 21 x 3), shape labels (index into ``label_names``) and source data set."""

    landmarks: np.ndarray
    labels: np.ndarray
    label_names: list[str]
    source: np.ndarray  # N indices into ``datasets``
    datasets: list[str]
    fingerprint: dict[str, str]

    def __len__(self) -> int:
        return len(self.labels)


def dataset_fingerprint(path: Path) -> str:
    """sha256 of a data set's landmarks, labels and class names (not of the .npz's zip bytes)."""
    data = load_dataset(path)
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(data.landmarks).tobytes())
    h.update(np.ascontiguousarray(data.labels).tobytes())
    h.update("\n".join(data.class_names).encode())
    return h.hexdigest()


def load_corpus(
    root: Path = DEFAULT_ROOT,
    datasets: Sequence[str] = DATASETS,
    exclude_classes: Iterable[str] = (),
) -> Corpus:
    """The named data sets under ``root``, without the shapes of ``exclude_classes`` (Massey names)."""
    held = shapes_of(exclude_classes)
    lms, labels, sources, fp = [], [], [], {}
    names: list[str] = []
    for di, ds in enumerate(datasets):
        data = load_dataset(root / ds)
        fp[ds] = dataset_fingerprint(root / ds)
        keep = np.array([not excluded(ds, data.class_names[c], held) for c in data.labels], dtype=bool)
        for c in sorted(set(data.labels[keep].tolist())):
            label = shape_label(ds, data.class_names[c])
            if label not in names:
                names.append(label)
        lm = data.landmarks[keep]
        if lm.shape[2] == 2:  # kazuhito00 has no z: a flat hand for the out-of-plane augmentation
            lm = np.concatenate([lm, np.zeros_like(lm[:, :, :1])], axis=2)
        lms.append(lm)
        labels.append(
            np.array([names.index(shape_label(ds, data.class_names[c])) for c in data.labels[keep]], np.int64)
        )
        sources.append(np.full(int(keep.sum()), di, np.int64))
    return Corpus(
        np.concatenate(lms).astype(np.float32),
        np.concatenate(labels),
        names,
        np.concatenate(sources),
        list(datasets),
        fp,
    )
