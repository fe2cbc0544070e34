"""What defines a learner before it has seen data, what learning and predicting report, and how
its state is made storable (torch tensors only, so it loads with ``weights_only=True``)."""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field

from hagil_service.common.errors import InvalidInputError
from hagil_service.learning.features import (
    DEFAULT_FEATURES,
)
from hagil_service.learning.memory import MemoryConfig
from hagil_service.learning.nn import NetConfig

if TYPE_CHECKING:
    from hagil_service.learning.strategies.base import TrainStats


class LearnerConfig(BaseModel):
    """Everything that defines a learner before it has seen data."""

    model_config = ConfigDict(extra="forbid")

    strategy: str = Field("icarl", description="entry-point name in the hagil.strategies group")
    strategy_params: dict[str, Any] = Field(default_factory=dict)
    features: str = Field(DEFAULT_FEATURES, description="'+'-joined feature representations")
    feature_dims: int = Field(2, description="2: x, y (paper); 3: x, y, z")
    feature_normalization: str = Field("none", description="'none' (paper) or 'scale'")
    feature_invariance: str = Field(
        "none", description="'none' (paper), 'all' or '+'-joined mirror, rotation, scale (features.canonical)"
    )
    open_set_score: Literal["strategy", "prior"] = Field(
        "strategy",
        description="known-ness: 'prior' (a fixed space whose threshold holds for new people, "
        "openset.prior) or 'strategy' (its own score; versions saved before 'prior' existed)",
    )
    open_set_space: str = Field(
        "features",
        description="with open_set_score 'prior': the space known-ness is measured in, 'features' (the "
        "canonical hand's paper features) or an embedding the shipped prior has a table for ('hand-v1')",
    )
    embedding: str | None = Field(
        None, description="a pretrained embedding of the hagil.embeddings group (e.g. 'hand-v1'); None: none"
    )
    embedding_mode: Literal["frozen", "init"] = Field(
        "frozen",
        description="'frozen': the embedding is the feature extractor; 'init': HagilNet's body "
        "starts from its weights and is fine-tuned",
    )
    net: NetConfig = Field(default_factory=NetConfig)
    memory: MemoryConfig = Field(default_factory=MemoryConfig)
    seed: int = 0


@dataclass
class TaskReport:
    task_index: int
    new_classes: list[str]
    samples: int
    epochs: int
    train_seconds: float
    total_seconds: float
    final_loss: float

    @classmethod
    def of_training(
        cls, task_index: int, new_classes: list[str], stats: TrainStats, start: float
    ) -> TaskReport:
        """What a strategy's training loop reports, with the time since ``start`` (perf_counter)."""
        return cls(
            task_index=task_index,
            new_classes=new_classes,
            samples=stats.samples,
            epochs=stats.epochs,
            train_seconds=stats.seconds,
            total_seconds=time.perf_counter() - start,
            final_loss=stats.final_loss,
        )


@dataclass
class Prediction:
    labels: np.ndarray  # N class indices
    names: list[str]
    scores: np.ndarray  # N x C, rows sum to 1
    knownness: np.ndarray | None = None  # N, higher = more like the taught classes
    threshold: float | None = None  # knownness below it is "unknown"; None = open set off

    @property
    def unknown(self) -> np.ndarray:
        if self.knownness is None or self.threshold is None:
            return np.zeros(len(self.labels), dtype=bool)
        return self.knownness < self.threshold


def subject_tags(
    names: Sequence[str], arrays: Mapping[str, np.ndarray], subjects: Mapping[str, Sequence[str]] | None
) -> np.ndarray | None:
    """One subject tag per sample, in the order of ``names`` ("" where none was given)."""
    if not subjects:
        return None
    out: list[str] = []
    for n in names:
        tags = list(subjects.get(n, ())) or [""] * len(arrays[n])
        if len(tags) != len(arrays[n]):
            raise InvalidInputError(f"class {n!r} has {len(arrays[n])} samples but {len(tags)} subject tags")
        out.extend(str(t) for t in tags)
    return np.asarray(out, dtype=object)


def _to_storable(obj: Any) -> Any:
    """numpy -> torch so the state loads with torch.load(weights_only=True)."""
    if isinstance(obj, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(obj))
    if isinstance(obj, dict):
        return {k: _to_storable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_to_storable(v) for v in obj]
    return obj


def _to_numpy(obj: Any) -> Any:
    if isinstance(obj, torch.Tensor):
        return obj.numpy()
    if isinstance(obj, dict):
        return {k: _to_numpy(v) for k, v in obj.items()}
    return obj


@dataclass
class OperationReport:
    """What one lifecycle operation did (the service stores ``operation`` and ``arguments`` as lineage)."""

    operation: str
    arguments: dict[str, Any]
    classes_before: int
    classes_after: int
    seconds: float
    exemplars_removed: int = 0
    removed_classes: list[str] = field(default_factory=list)
    train: TaskReport | None = None
    rehearsed: bool = False
