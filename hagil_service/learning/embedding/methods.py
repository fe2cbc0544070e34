"""The few-shot learners compared in the embedding's evaluation, all behind one small interface.

Each is fit on a support set (a handful of hands per class) and answers a class per hand and a
known-ness score (higher = more like the taught classes) for the AUROC.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from hagil_service.learning.embedding.base import Embedding
from hagil_service.learning.features import FeatureExtractor, FeatureSpec


class Fitted(Protocol):
    def predict(self, landmarks: np.ndarray) -> np.ndarray: ...
    def knownness(self, landmarks: np.ndarray) -> np.ndarray: ...


Method = Callable[[np.ndarray, np.ndarray, Embedding | None, int], Fitted]
"""(support landmarks, support labels 0..C-1, the run's embedding, seed) -> fitted."""


def _unit(x: np.ndarray) -> np.ndarray:
    return x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)


@dataclass
class CosineNCM:
    """Nearest class mean by cosine on some representation (``embed``), optionally centred first."""

    embed: Callable[[np.ndarray], np.ndarray]
    means: np.ndarray
    centre: np.ndarray | None = None

    @classmethod
    def fit(
        cls,
        embed: Callable[[np.ndarray], np.ndarray],
        lm: np.ndarray,
        y: np.ndarray,
        centre: np.ndarray | None,
    ) -> CosineNCM:
        out = cls(embed, np.zeros(0), centre)
        z = out._z(lm)
        out.means = _unit(np.stack([z[y == c].mean(axis=0) for c in range(int(y.max()) + 1)]))
        return out

    def _z(self, lm: np.ndarray) -> np.ndarray:
        z = self.embed(lm)
        if self.centre is not None:  # SimpleShot's CL2N: centre on the base mean, then L2-normalise
            z = _unit(z - self.centre)
        return z

    def cosines(self, lm: np.ndarray) -> np.ndarray:
        return _unit(self._z(lm)) @ self.means.T

    def predict(self, landmarks: np.ndarray) -> np.ndarray:
        return self.cosines(landmarks).argmax(axis=1)

    def knownness(self, landmarks: np.ndarray) -> np.ndarray:
        return self.cosines(landmarks).max(axis=1)


def ncm_raw(invariance: str) -> Method:
    """Cosine to the class means of the 670 paper features (the issue's raw-feature baseline)."""
    ext = FeatureExtractor(FeatureSpec.parse(invariance=invariance))

    def fit(lm: np.ndarray, y: np.ndarray, emb: Embedding | None, seed: int) -> Fitted:
        return CosineNCM.fit(ext, lm, y, None)

    return fit


def simpleshot(lm: np.ndarray, y: np.ndarray, emb: Embedding | None, seed: int) -> Fitted:
    """SimpleShot (Wang et al. 2019): embedding, centred on the pretraining mean, L2, nearest mean."""
    assert emb is not None
    return CosineNCM.fit(emb.embed, lm, y, emb.centre)


class _LearnerFit:
    def __init__(self, learner: Any) -> None:
        self.learner = learner

    def predict(self, landmarks: np.ndarray) -> np.ndarray:
        return np.asarray(self.learner.predict(landmarks).labels)

    def knownness(self, landmarks: np.ndarray) -> np.ndarray:
        return np.asarray(self.learner.knownness(landmarks))


def learner(**fields: Any) -> Method:
    """An IncrementalLearner taught the support set as one task (``fields``: LearnerConfig's)."""

    def fit(lm: np.ndarray, y: np.ndarray, emb: Embedding | None, seed: int) -> Fitted:
        from hagil_service.learning.learner import IncrementalLearner, LearnerConfig

        cfg = dict(fields)
        if cfg.get("embedding") == "*":  # the run's own embedding (leave-classes-out pretraining)
            assert emb is not None
            cfg["embedding"] = emb.name
        lrn = IncrementalLearner(LearnerConfig(seed=seed, **cfg))
        lrn.learn({f"c{c}": lm[y == c] for c in range(int(y.max()) + 1)})
        return _LearnerFit(lrn)

    return fit


METHODS: dict[str, Method] = {
    "ncm-raw": ncm_raw("none"),
    "ncm-raw-canonical": ncm_raw("all"),
    "hagilnet": learner(feature_invariance="none"),
    "hagilnet-canonical": learner(feature_invariance="all"),
    "emb-simpleshot": simpleshot,
    "emb-frozen-icarl": learner(embedding="*", embedding_mode="frozen"),
    "emb-init-icarl": learner(embedding="*", embedding_mode="init"),
}
NEEDS_EMBEDDING = {"emb-simpleshot", "emb-frozen-icarl", "emb-init-icarl"}
