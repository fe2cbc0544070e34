"""What Evaluate answers: overall, per-class and per-task accuracy and the confusion matrix."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class ClassMetrics:
    label: str
    samples: int
    correct: int
    precision: float
    recall: float
    unknown: int = 0  # open set: samples of this class answered "unknown" (not correct)
    closed_set_correct: int = 0  # correct by the closest class alone

    @property
    def accuracy(self) -> float:
        return self.recall


@dataclass
class TaskAccuracy:
    task_index: int
    classes: list[str]
    samples: int
    accuracy: float


@dataclass
class EvaluationResult:
    model_id: str
    model_version: int
    samples: int
    correct: int
    accuracy: float  # fraction
    per_class: list[ClassMetrics]
    labels: list[str]  # confusion matrix row / column order
    confusion: np.ndarray  # L x L, rows = true, cols = predicted
    per_task: list[TaskAccuracy] = field(default_factory=list)
    images_without_hand: int = 0
    unknown: int = 0  # open set: answered "unknown", never correct
    confusion_unknown: np.ndarray | None = None  # L: per true class, answered "unknown"
    closed_set_correct: int = 0  # correct by the closest class alone
    closed_set_accuracy: float = 0.0
    knownness: np.ndarray | None = None  # per sample (for the known-ness histogram)
    true: np.ndarray | None = None  # per sample, the true class index into labels
    unknown_threshold: float | None = None
