"""Accuracy figures from predictions: overall, per class (precision and recall), confusion, per task.

Pure numpy, shared by Evaluate and by the held-out check at the end of AddClass.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hagil_service.api.evaluation import ClassMetrics, TaskAccuracy
from hagil_service.common.confusion import confusion_matrix
from hagil_service.registry.types import AccuracyFigures

UNKNOWN_LABEL = "<unknown>"
"""The confusion column of hands answered "unknown" (a name no class can take: see naming)."""


def score_predictions(
    true: np.ndarray,
    pred: np.ndarray,
    class_names: Sequence[str],
    tasks: Sequence[Sequence[str]],
    order: Sequence[str] | None = None,
) -> tuple[int, list[ClassMetrics], np.ndarray, list[TaskAccuracy]]:
    """Correct count, per-class metrics (for ``order`` or every class present), the confusion matrix
    over ``class_names``, and per-task accuracy when the true labels span two or more tasks."""
    cm = confusion_matrix(true, pred, len(class_names))
    index = {c: i for i, c in enumerate(class_names)}
    present = order if order is not None else [class_names[i] for i in sorted(set(true.tolist()))]
    # an answer column beyond the classes (UNKNOWN_LABEL) is never a true label: it only lowers recall
    per_class = []
    for name in present:
        i = index[name]
        support = int(cm[i].sum())
        predicted = int(cm[:, i].sum())
        correct = int(cm[i, i])
        per_class.append(
            ClassMetrics(
                label=name,
                samples=support,
                correct=correct,
                precision=correct / predicted if predicted else 0.0,
                recall=correct / support if support else 0.0,
            )
        )
    per_task = []
    covered = [t for t, classes in enumerate(tasks) if np.isin(true, [index[c] for c in classes]).any()]
    if len(covered) >= 2:
        for t in covered:
            mask = np.isin(true, [index[c] for c in tasks[t]])
            per_task.append(
                TaskAccuracy(t, list(tasks[t]), int(mask.sum()), float((pred[mask] == true[mask]).mean()))
            )
    return int(np.trace(cm)), per_class, cm, per_task


def holdout_figures(
    true: np.ndarray, pred: np.ndarray, class_names: Sequence[str], new_classes: Sequence[str]
) -> AccuracyFigures:
    """The figures stored with a version: overall, new classes, old classes and per class."""
    if len(true) == 0:
        return AccuracyFigures()
    hit = pred == true
    index = {c: i for i, c in enumerate(class_names)}
    new_mask = np.isin(true, [index[c] for c in new_classes])
    per_class = {class_names[c]: float(hit[true == c].mean()) for c in sorted(set(true.tolist()))}
    return AccuracyFigures(
        overall=float(hit.mean()),
        new_classes=float(hit[new_mask].mean()) if new_mask.any() else None,
        old_classes=float(hit[~new_mask].mean()) if (~new_mask).any() else None,
        per_class=per_class,
        samples=int(len(true)),
    )
