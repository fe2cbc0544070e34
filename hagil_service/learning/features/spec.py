"""Feature specs ("AllEuclidean+WristDiff+AllDiff") and their batched computation.

Raw, WristDiff and AllDiff are linear maps of the flattened landmarks, and the two Euclidean
features are norms of groups of those linear outputs. So every spec compiles to one matrix
product plus one grouped norm: a single hand costs a few microseconds, a batch of 1024 about a
millisecond, with no Python loop over landmarks or pairs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from hagil_service.common.errors import InvalidInputError
from hagil_service.learning.features.canonical import Invariance, canonicalize

NUM_LANDMARKS = 21
MAX_ABS_COORDINATE = 1e6
"""Larger coordinates are refused: no camera or world frame needs them, and squared distances of
values near float32's range overflow to inf and turn every class score into NaN."""
WRIST = 0
DEFAULT_FEATURES = "AllEuclidean+WristDiff+AllDiff"
FEATURE_NAMES = ("Raw", "WristDiff", "WristEuclidean", "AllDiff", "AllEuclidean")
_PAIRS_I, _PAIRS_J = np.triu_indices(NUM_LANDMARKS, k=1)  # 210 unordered pairs i<j, row-major

Normalization = Literal["none", "scale"]


def validate_landmarks(landmarks: np.ndarray, dims: int | None = None) -> np.ndarray:
    """Return landmarks as float32 N x 21 x D, or raise InvalidInputError naming the problem."""
    arr = np.asarray(landmarks)
    if arr.dtype == object or not np.issubdtype(arr.dtype, np.number):
        raise InvalidInputError(f"landmarks must be numeric, got dtype {arr.dtype}")
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[1] != NUM_LANDMARKS or arr.shape[2] not in (2, 3):
        raise InvalidInputError(
            f"landmarks must have shape (N, 21, 2|3) or (21, 2|3), got {tuple(np.shape(landmarks))}"
        )
    if arr.shape[0] == 0:
        raise InvalidInputError("landmarks batch is empty")
    if dims is not None and arr.shape[2] < dims:
        raise InvalidInputError(f"features need {dims} coordinates per landmark, got {arr.shape[2]}")
    arr = arr.astype(np.float32, copy=False)
    if not np.isfinite(arr).all():
        bad = int((~np.isfinite(arr).reshape(arr.shape[0], -1).all(axis=1)).sum())
        raise InvalidInputError(f"landmarks contain NaN or infinite values ({bad} of {arr.shape[0]} hands)")
    if np.abs(arr).max() > MAX_ABS_COORDINATE:
        raise InvalidInputError(f"landmark coordinates must lie within +-{MAX_ABS_COORDINATE:g}")
    return arr


@dataclass(frozen=True)
class FeatureSpec:
    """Which representations to concatenate, on how many coordinates, with what normalisation.

    ``dims=2`` uses x, y only (the paper's choice); ``dims=3`` adds z. ``normalization="scale"``
    divides by the hand's size (mean wrist distance), which makes features independent of how far
    the hand is from the camera; the paper uses ``"none"``. ``invariance`` puts the landmarks in a
    canonical pose first (either hand, camera roll, distance: ``features.canonical``).
    """

    parts: tuple[str, ...] = ("AllEuclidean", "WristDiff", "AllDiff")
    dims: int = 2
    normalization: Normalization = "none"
    invariance: Invariance = field(default_factory=Invariance)

    @classmethod
    def parse(
        cls,
        spec: str = DEFAULT_FEATURES,
        dims: int = 2,
        normalization: str = "none",
        invariance: str = "none",
    ) -> FeatureSpec:
        lookup = {n.lower(): n for n in FEATURE_NAMES}
        parts = []
        for raw in spec.split("+"):
            name = lookup.get(raw.strip().lower())
            if name is None:
                raise InvalidInputError(f"unknown feature {raw.strip()!r}; known: {', '.join(FEATURE_NAMES)}")
            parts.append(name)
        if not parts or len(set(parts)) != len(parts):
            raise InvalidInputError(f"feature spec {spec!r} must name each representation at most once")
        if dims not in (2, 3):
            raise InvalidInputError(f"dims must be 2 or 3, got {dims}")
        if normalization not in ("none", "scale"):
            raise InvalidInputError(f"normalization must be 'none' or 'scale', got {normalization!r}")
        try:
            inv = Invariance.parse(invariance)
        except ValueError as exc:
            raise InvalidInputError(str(exc)) from None
        return cls(tuple(parts), dims, normalization, inv)  # type: ignore[arg-type]

    @property
    def name(self) -> str:
        return "+".join(self.parts)

    def part_size(self, part: str) -> int:
        d = self.dims
        return {
            "Raw": NUM_LANDMARKS * d,
            "WristDiff": (NUM_LANDMARKS - 1) * d,
            "WristEuclidean": NUM_LANDMARKS - 1,
            "AllDiff": len(_PAIRS_I) * d,
            "AllEuclidean": len(_PAIRS_I),
        }[part]

    @property
    def size(self) -> int:
        return sum(self.part_size(p) for p in self.parts)

    def to_dict(self) -> dict[str, object]:
        out: dict[str, object] = {
            "parts": list(self.parts),
            "dims": self.dims,
            "normalization": self.normalization,
        }
        if self.invariance.any:  # absent = none, as in specs written before invariance existed
            out["invariance"] = self.invariance.to_dict()
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FeatureSpec:
        inv = Invariance.from_dict(d.get("invariance"))
        return cls.parse("+".join(d["parts"]), int(d["dims"]), str(d["normalization"]), inv.name)


def _difference_matrix(first: np.ndarray, second: np.ndarray, dims: int) -> np.ndarray:
    """Matrix M (21*dims x len*dims) with flat @ M = (lm[first] - lm[second]) flattened per pair."""
    k = len(first)
    m = np.zeros((NUM_LANDMARKS * dims, k * dims), dtype=np.float32)
    cols = np.arange(k)
    for c in range(dims):
        m[first * dims + c, cols * dims + c] += 1.0
        m[second * dims + c, cols * dims + c] -= 1.0
    return m


@dataclass(frozen=True)
class LinearPlan:
    """A spec as one matrix product and, per output part, where it comes from (used by ONNX export).

    Each slice is (offset in the product, width there, offset in the features); a norm slice's
    width covers ``width // dims`` groups of ``dims`` consecutive columns.
    """

    matrix: np.ndarray
    linear_slices: tuple[tuple[int, int, int], ...]
    norm_slices: tuple[tuple[int, int, int], ...]


@dataclass
class FeatureExtractor:
    """Compiled form of a FeatureSpec: ``extractor(landmarks N x 21 x D) -> N x spec.size``."""

    spec: FeatureSpec = field(default_factory=FeatureSpec)

    def __post_init__(self) -> None:
        d = self.spec.dims
        wrist = np.full(NUM_LANDMARKS - 1, WRIST)
        others = np.arange(1, NUM_LANDMARKS)
        blocks = {
            "Raw": np.eye(NUM_LANDMARKS * d, dtype=np.float32),
            "WristDiff": _difference_matrix(others, wrist, d),
            "AllDiff": _difference_matrix(_PAIRS_J, _PAIRS_I, d),
        }
        blocks["WristEuclidean"] = blocks["WristDiff"]
        blocks["AllEuclidean"] = blocks["AllDiff"]
        # Linear outputs needed, and for each part where it lands in the output.
        mats, self._linear_slices, self._norm_slices = [], [], []
        offset = out = 0
        for part in self.spec.parts:
            mat = blocks[part]
            mats.append(mat)
            width = mat.shape[1]
            if part.endswith("Euclidean"):
                self._norm_slices.append((offset, width, out))
                out += width // d
            else:
                self._linear_slices.append((offset, width, out))
                out += width
            offset += width
        self._matrix = np.ascontiguousarray(np.concatenate(mats, axis=1))
        self.size = out

    def plan(self) -> LinearPlan:
        return LinearPlan(self._matrix.copy(), tuple(self._linear_slices), tuple(self._norm_slices))

    def __call__(self, landmarks: np.ndarray) -> np.ndarray:
        return self.of_valid(validate_landmarks(landmarks, self.spec.dims))

    def of_valid(self, lm: np.ndarray) -> np.ndarray:
        """Features of landmarks already through ``validate_landmarks`` (no second check)."""
        lm = canonicalize(lm[:, :, : self.spec.dims], self.spec.invariance)
        if self.spec.normalization == "scale":
            centred = lm - lm[:, WRIST : WRIST + 1]
            scale = np.linalg.norm(centred[:, 1:], axis=2).mean(axis=1)
            lm = lm / np.maximum(scale, 1e-6)[:, None, None]
        flat = lm.reshape(lm.shape[0], -1)
        lin = flat @ self._matrix
        n, d = lin.shape[0], self.spec.dims
        feats = np.empty((n, self.size), dtype=np.float32)
        for offset, width, out in self._linear_slices:
            feats[:, out : out + width] = lin[:, offset : offset + width]
        for offset, width, out in self._norm_slices:
            block = lin[:, offset : offset + width].reshape(n, width // d, d)
            feats[:, out : out + width // d] = np.sqrt(np.einsum("npc,npc->np", block, block))
        return feats
