"""Exemplar memory: a few stored samples per class, chosen by herding (iCaRL) or at random."""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator


def herding_select(features: np.ndarray, count: int) -> np.ndarray:
    """iCaRL's herding: greedily pick samples whose running mean best tracks the class mean.

    ``features`` should be L2-normalised penultimate features. Returns indices in selection order,
    so a prefix of the result is itself a valid (smaller) herding selection.
    """
    f = np.asarray(features, dtype=np.float64)
    n = f.shape[0]
    count = min(count, n)
    mu = f.mean(axis=0)
    chosen: list[int] = []
    running = np.zeros_like(mu)
    available = np.ones(n, dtype=bool)
    for k in range(count):
        candidate_means = (running[None, :] + f) / (k + 1)
        dist = np.linalg.norm(mu[None, :] - candidate_means, axis=1)
        dist[~available] = np.inf
        idx = int(np.argmin(dist))
        chosen.append(idx)
        available[idx] = False
        running += f[idx]
    return np.asarray(chosen, dtype=np.int64)


def random_select(count: int, n: int, rng: np.random.Generator) -> np.ndarray:
    """Uniform choice without replacement (the baseline selection)."""
    return rng.permutation(n)[: min(count, n)].astype(np.int64)


class MemoryConfig(BaseModel):
    """How many exemplars to keep and how to choose them."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    per_class: int | None = Field(5, ge=1, description="fixed exemplars per class (paper: 5)")
    total: int | None = Field(None, ge=1, description="fixed total budget shared by all classes")
    selection: Literal["herding", "random"] = Field("herding", description="how exemplars are chosen")

    @model_validator(mode="after")
    def _one_budget(self) -> MemoryConfig:
        if (self.per_class is None) == (self.total is None):
            raise ValueError("set exactly one of per_class and total")
        return self

    def budget(self, num_classes: int) -> int:
        if self.per_class is not None:
            return self.per_class
        assert self.total is not None
        return max(1, self.total // max(num_classes, 1))


class ExemplarMemory:
    """Input features (and the landmarks they came from) of the exemplars, per class index.

    Each exemplar also carries the subject (person) tag it was taught with ("" when untagged), so
    that one person's data can be erased on request.
    """

    def __init__(self, config: MemoryConfig | None = None) -> None:
        self.config = config or MemoryConfig()
        self.features: dict[int, np.ndarray] = {}
        self.landmarks: dict[int, np.ndarray] = {}
        self.subjects: dict[int, list[str]] = {}

    def __len__(self) -> int:
        return sum(len(v) for v in self.features.values())

    @property
    def classes(self) -> list[int]:
        return sorted(self.features)

    def add_class(
        self,
        label: int,
        features: np.ndarray,
        landmarks: np.ndarray,
        order: np.ndarray,
        subjects: np.ndarray | None = None,
    ) -> None:
        """Store the samples at ``order`` (selection order) for ``label``, with their subject tags."""
        self.features[label] = np.ascontiguousarray(features[order], dtype=np.float32)
        self.landmarks[label] = np.ascontiguousarray(landmarks[order], dtype=np.float32)
        tags = np.full(len(features), "", dtype=object) if subjects is None else np.asarray(subjects)
        self.subjects[label] = [str(t) for t in tags[order]]

    def subjects_of(self, label: int) -> list[str]:
        """The subject tag of each exemplar of ``label`` ("" for untagged ones)."""
        return self.subjects.get(label) or [""] * len(self.features.get(label, ()))

    def relabel(self, mapping: np.ndarray) -> None:
        """Move class ``i`` to ``mapping[i]``; ``-1`` drops it. Classes mapped to one label are joined."""
        old = (dict(self.features), dict(self.landmarks), {c: self.subjects_of(c) for c in self.features})
        self.features, self.landmarks, self.subjects = {}, {}, {}
        for c in sorted(old[0]):
            new = int(mapping[c])
            if new < 0:
                continue
            if new in self.features:
                self.features[new] = np.concatenate([self.features[new], old[0][c]])
                self.landmarks[new] = np.concatenate([self.landmarks[new], old[1][c]])
                self.subjects[new] = self.subjects[new] + old[2][c]
            else:
                self.features[new], self.landmarks[new], self.subjects[new] = old[0][c], old[1][c], old[2][c]

    def take(self, label: int, keep: np.ndarray) -> None:
        """Keep only the exemplars of ``label`` at ``keep`` (indices or a boolean mask), in that order."""
        tags = np.asarray(self.subjects_of(label), dtype=object)
        self.features[label] = np.ascontiguousarray(self.features[label][keep])
        self.landmarks[label] = np.ascontiguousarray(self.landmarks[label][keep])
        self.subjects[label] = [str(t) for t in tags[keep]]

    def pop_class(self, label: int) -> tuple[np.ndarray, np.ndarray, list[str]]:
        """Remove ``label``'s exemplars and return (features, landmarks, subjects)."""
        tags = self.subjects_of(label)
        self.subjects.pop(label, None)
        return self.features.pop(label), self.landmarks.pop(label), tags

    def shrink_to_budget(self) -> None:
        """Drop the tail of each class's selection when a total budget is shared by more classes."""
        m = self.config.budget(len(self.features))
        for label in self.features:
            self.features[label] = self.features[label][:m]
            self.landmarks[label] = self.landmarks[label][:m]
            self.subjects[label] = self.subjects_of(label)[:m]

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """All exemplars as (features, labels); empty arrays when the memory is empty."""
        if not self.features:
            return np.zeros((0, 0), np.float32), np.zeros(0, np.int64)
        xs = [self.features[c] for c in self.classes]
        ys = [np.full(len(self.features[c]), c, dtype=np.int64) for c in self.classes]
        return np.concatenate(xs), np.concatenate(ys)

    def state_dict(self) -> dict[str, object]:
        return {
            "config": self.config.model_dump(),
            "features": {int(k): v for k, v in self.features.items()},
            "landmarks": {int(k): v for k, v in self.landmarks.items()},
            "subjects": {int(k): self.subjects_of(k) for k in self.features},
        }

    @classmethod
    def from_state_dict(cls, state: dict[str, object]) -> ExemplarMemory:
        mem = cls(MemoryConfig(**state["config"]))  # type: ignore[arg-type]
        mem.features = {int(k): np.asarray(v) for k, v in state["features"].items()}  # type: ignore[attr-defined]
        mem.landmarks = {int(k): np.asarray(v) for k, v in state["landmarks"].items()}  # type: ignore[attr-defined]
        tags = state.get("subjects") or {}  # absent in versions saved before subject tags
        mem.subjects = {int(k): [str(t) for t in v] for k, v in tags.items()}  # type: ignore[attr-defined]
        return mem
