"""LandmarkDataset: the arrays of a `.npz` (landmarks, labels, class_names, subjects, ...)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hagil_service.common.errors import InvalidInputError
from hagil_service.learning.features import validate_landmarks


@dataclass
class LandmarkDataset:
    landmarks: np.ndarray  # N x 21 x 2|3 float32
    labels: np.ndarray  # N int64, index into class_names
    class_names: list[str]
    subjects: np.ndarray  # N int64, -1 when unknown
    extra: dict[str, np.ndarray] = field(default_factory=dict)  # frame_index, files, handedness, ...
    name: str = ""

    def __len__(self) -> int:
        return len(self.labels)

    @property
    def has_subjects(self) -> bool:
        return bool((self.subjects >= 0).any())

    def subset(self, mask: np.ndarray) -> LandmarkDataset:
        extra = {k: v[mask] for k, v in self.extra.items() if len(v) == len(self.labels)}
        return LandmarkDataset(
            self.landmarks[mask], self.labels[mask], self.class_names, self.subjects[mask], extra, self.name
        )

    def by_class(self, classes: list[int] | np.ndarray) -> dict[str, np.ndarray]:
        """{class name: landmarks} for the given class indices, in that order."""
        return {self.class_names[c]: self.landmarks[self.labels == c] for c in classes}


def load_dataset(path: str | Path) -> LandmarkDataset:
    """Load and check a landmark `.npz`; raise InvalidInputError naming what is missing or wrong."""
    p = Path(path)
    if p.is_dir():
        p = p / "landmarks.npz"
    if not p.exists():
        raise InvalidInputError(f"dataset not found: {p}")
    with np.load(p, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    for key in ("landmarks", "labels", "class_names"):
        if key not in arrays:
            raise InvalidInputError(f"{p}: missing array {key!r}")
    lm = validate_landmarks(arrays.pop("landmarks"))
    labels = arrays.pop("labels").astype(np.int64)
    names = [str(c) for c in arrays.pop("class_names")]
    if labels.shape != (len(lm),):
        raise InvalidInputError(f"{p}: labels has shape {labels.shape}, expected ({len(lm)},)")
    if len(labels) and (labels.min() < 0 or labels.max() >= len(names)):
        raise InvalidInputError(f"{p}: labels out of range for {len(names)} class names")
    subjects = arrays.pop("subjects", np.full(len(lm), -1)).astype(np.int64)
    name = p.parent.name if p.name == "landmarks.npz" else p.stem
    return LandmarkDataset(lm, labels, names, subjects, arrays, name)
