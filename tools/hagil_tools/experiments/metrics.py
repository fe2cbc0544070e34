"""Class-incremental metrics: a[t,k], A_t, old/new accuracy, forgetting, confusion matrix.

Averages over tasks are unweighted (as FACIL): the 2-class first task counts like a 1-class one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from hagil_service.common.confusion import confusion_matrix as confusion_matrix  # re-exported


@dataclass
class TaskMetrics:
    """Accuracies (in %) after one task."""

    per_task: list[float]  # a[t, k] for k <= t
    average: float  # A_t
    old: float  # pooled accuracy on samples of classes from earlier tasks (nan at t = 0)
    new: float  # pooled accuracy on samples of the task's new classes


def task_metrics(true: np.ndarray, pred: np.ndarray, tasks: list[list[int]]) -> TaskMetrics:
    """Metrics after the last of ``tasks``; ``true``/``pred`` are global class indices."""
    per_task = []
    for classes in tasks:
        mask = np.isin(true, classes)
        per_task.append(float((pred[mask] == true[mask]).mean() * 100) if mask.any() else float("nan"))
    old_mask = np.isin(true, [c for t in tasks[:-1] for c in t])
    new_mask = np.isin(true, tasks[-1])
    old = float((pred[old_mask] == true[old_mask]).mean() * 100) if old_mask.any() else float("nan")
    new = float((pred[new_mask] == true[new_mask]).mean() * 100) if new_mask.any() else float("nan")
    return TaskMetrics(per_task, float(np.nanmean(per_task)), old, new)


def summarize_matrix(acc: np.ndarray) -> dict[str, Any]:
    """From a T x T matrix a[t,k] (nan above the diagonal): A_t per t and final forgetting."""
    t_count = acc.shape[0]
    average = [float(np.nanmean(acc[t, : t + 1])) for t in range(t_count)]
    forgetting = []
    for k in range(t_count - 1):
        best = np.nanmax(acc[k : t_count - 1, k])
        forgetting.append(float(best - acc[t_count - 1, k]))
    return {
        "accuracy_per_task": average,
        "final_accuracy": average[-1],
        "final_forgetting": float(np.mean(forgetting)) if forgetting else 0.0,
    }
