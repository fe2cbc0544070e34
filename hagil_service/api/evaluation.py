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
    unknown: int = 0  # open set: samples of this class answered "unknown"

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
