"""The forgetting gate of AddClass and UpdateClass, and their dry run's figures.

After training, the classes the model knew are scored on their held-out samples with the old and
the new model; if they lost more than ``max_forgetting_points`` (request, else the model's config;
off when neither is set) as the rule says (``forgetting_rule``: "class" by default, "mean"; see
``hagil_service.learning.learner.forgetting``), nothing is committed and the job fails FAILED_PRECONDITION
with the per-class figures in its message and, structured, in the last progress event.
"""

from __future__ import annotations

import numpy as np

from hagil_service.api.types import AddClassSpec
from hagil_service.common.errors import FailedPreconditionError
from hagil_service.config import HagilSettings
from hagil_service.learning.learner import IncrementalLearner
from hagil_service.learning.learner.forgetting import forgetting
from hagil_service.learning.openset.calibration import HoldoutSet
from hagil_service.training.jobs import Job


class GateRefusedError(FailedPreconditionError):
    """The forgetting gate refused a version (FAILED_PRECONDITION); ``rows`` has the figures."""

    def __init__(self, message: str, rows: tuple[tuple[str, float, float, int, int], ...]) -> None:
        super().__init__(message)
        self.rows = rows


def gate_points(settings: HagilSettings, spec: AddClassSpec) -> float | None:
    if spec.max_forgetting_points is not None:
        return spec.max_forgetting_points
    return settings.model_settings(spec.model_id).max_forgetting_points


def gate_rule(settings: HagilSettings, spec: AddClassSpec) -> str:
    return spec.forgetting_rule or settings.model_settings(spec.model_id).forgetting_rule


def check_gate(
    job: Job,
    settings: HagilSettings,
    base_bytes: bytes | None,
    learner: IncrementalLearner,
    holdout: HoldoutSet,
    exclude: set[str],
) -> tuple[tuple[str, float, float, int, int], ...]:
    """Old classes' held-out accuracy before and after (streamed); GateRefusedError past the gate.

    ``exclude``: the classes the change trained (new, or updated): not scored, and what the "class"
    rule looks for in the old classes' answers."""
    points = gate_points(settings, job.spec)
    if base_bytes is None or (points is None and not job.spec.validate_only):
        return ()
    base = IncrementalLearner.from_bytes(base_bytes)
    dims = base.feature_spec.dims
    old = [c for c in base.class_names if c in holdout and c not in exclude and len(holdout[c])]
    if not old:
        return ()
    lms = np.concatenate([holdout[c][:, :, :dims] for c in old])
    labels = [c for c in old for _ in range(len(holdout[c]))]
    report = forgetting(base, learner, lms, labels, points, sorted(exclude), gate_rule(settings, job.spec))
    rows = tuple(
        (c, report.before[c], report.after.get(c, 0.0), report.samples[c], report.taken[c])
        for c in sorted(report.before)
    )
    summary = f"old classes' held-out accuracy {report.mean_before:.1%} -> {report.mean_after:.1%}"
    job.emit("evaluating", message=summary, forgetting=rows)
    if not report.passed:
        raise GateRefusedError(report.message() + "; nothing was committed", rows)
    return rows
