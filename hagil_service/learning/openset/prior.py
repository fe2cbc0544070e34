"""The open-set prior shipped with the package: a model-independent known-ness space and how far a
new person's hands fall in it.

A model taught from a handful of photos of one person cannot tell from those photos how different
everyone else's hands are: its own held-out hands score like its training hands. So known-ness is
measured in one fixed space for every model (the canonical hand's paper features, centred on an
average hand, cosine to the class means: SimpleShot's CL2N, Wang et al. 2019), and the threshold
for a target true-positive rate comes from how new people's hands scored there on the shipped data
(``scripts/openset_prior/fit.py``). The score lies in [-1, 1] whatever the class or sample count,
so one threshold means the same in every version of a model, and in every model.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from hagil_service.learning.features.canonical import Invariance, canonicalize
from hagil_service.learning.features.spec import DEFAULT_FEATURES, FeatureExtractor, FeatureSpec

PRIOR_PATH = Path(__file__).with_name("prior.json")
PRIOR_KIND = "prior-cosine"
PRIOR_SPEC = FeatureSpec.parse(DEFAULT_FEATURES, 2, "none", "all")


@dataclass
class PriorSpace:
    """Hands -> unit vectors of the fixed known-ness space."""

    average_hand: np.ndarray  # 21 x 2, canonical
    extractor: FeatureExtractor = field(default_factory=lambda: FeatureExtractor(PRIOR_SPEC))

    def __post_init__(self) -> None:
        avg = np.asarray(self.average_hand, np.float32)[None, :, :2]
        self.centre = self.extractor(canonicalize(avg, Invariance(True, True, True)))[0]

    def embed(self, landmarks: np.ndarray) -> np.ndarray:
        f = self.extractor(landmarks) - self.centre
        return f / np.maximum(np.linalg.norm(f, axis=1, keepdims=True), 1e-12)

    def class_means(self, landmarks_per_class: list[np.ndarray]) -> np.ndarray:
        """C x F unit means (a class with no hands gets a zero row: it never wins)."""
        rows = []
        for lm in landmarks_per_class:
            m = self.embed(lm).mean(axis=0) if len(lm) else np.zeros(self.centre.shape, np.float32)
            rows.append(m / max(float(np.linalg.norm(m)), 1e-12))
        return np.stack(rows).astype(np.float32)


@lru_cache(maxsize=1)
def _shipped() -> dict[str, object]:
    return json.loads(PRIOR_PATH.read_text())


@lru_cache(maxsize=1)
def prior_space() -> PriorSpace:
    return PriorSpace(np.asarray(_shipped()["average_hand"], np.float32))


def _interp(table: dict[str, float], target_tpr: float) -> float:
    rates = np.array(sorted(float(k) for k in table))
    values = np.array([table[f"{r:.2f}"] for r in rates], np.float64)
    return float(np.interp(target_tpr, rates, values))


def prior_threshold(target_tpr: float, shots: int | None = None) -> float:
    """The known-ness a new person's hand of a taught class reaches with probability ``target_tpr``
    (linear between the shipped rates; clipped to their range). ``shots``: the fewest photos any
    class was taught from; the table of the largest shipped count not above it (None: all pooled)."""
    if shots is not None:
        tables = _shipped().get("quantiles_by_shots", {})
        assert isinstance(tables, dict)
        fitted = sorted(int(k) for k in tables if int(k) <= shots)
        if fitted:
            return _interp(tables[str(fitted[-1])], target_tpr)
    table = _shipped()["quantiles"]
    assert isinstance(table, dict)
    return _interp(table, target_tpr)


def prior_temperature(strategy: str) -> float | None:
    """The temperature that calibrates ``strategy``'s probabilities on new people (None: no prior)."""
    table = _shipped().get("temperature", {})
    assert isinstance(table, dict)
    value = table.get(strategy)
    return None if value is None else float(value)
