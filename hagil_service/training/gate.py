"""The forgetting gate of AddClass and UpdateClass: how much a new version forgets (per class,
with Wilson bounds), and the rule that refuses it.

The forgetting gate's figures and rule: old classes' held-out accuracy before and after a change.

Two rules, both at the user's ``max_points`` (``max_forgetting_points``):

- ``mean``: refuse when the old classes' mean held-out accuracy falls by more than ``max_points``.
  One ruined class among 10-36 moves the mean by 1-5 points, so this misses most harmful increments.
- ``class`` (default): the ``mean`` rule, and also refuse when the classes this change trained
  (its new classes, or the updated one) took more than ``max_points`` percent of one old class's
  held-out samples, i.e. samples the old model called right and the new one calls by the new name.
  That is how a harmful increment (an old class's samples taught under a new name) shows. Each class
  has few held-out samples (about 10: one sample is 9 points), so the share taken is judged by its
  Wilson score lower bound (Wilson 1927): a class counts as taken only when even the bound is above
  ``max_points``. The k old classes are k tests of one increment, so each is made at 5 % / k
  one-sided (Bonferroni): a false refusal of the whole increment stays near 5 %. At 5 points and
  11 held-out samples that needs 3 samples taken (k = 4 to 35 old classes); with 40, 6 to 7.

Accuracy dropping elsewhere (samples moving between old classes) is retraining noise of a few
samples per class and is left to the mean.

The forgetting gate of AddClass and UpdateClass, and their dry run's figures.

After training, the classes the model knew are scored on their held-out samples with the old and
the new model; if they lost more than ``max_forgetting_points`` (request, else the model's config;
off when neither is set) as the rule says (``forgetting_rule``: "class" by default, "mean"; see
``hagil_service.training.gate``), nothing is committed and the job fails FAILED_PRECONDITION
with the per-class figures in its message and, structured, in the last progress event.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from statistics import NormalDist
from typing import TYPE_CHECKING

import numpy as np

from hagil_service.api.types import AddClassSpec
from hagil_service.common.errors import FailedPreconditionError
from hagil_service.config import HagilSettings
from hagil_service.learning.learner import IncrementalLearner
from hagil_service.learning.openset.calibration import HoldoutSet
from hagil_service.training.jobs import Job

if TYPE_CHECKING:
    from hagil_service.learning.learner.incremental import IncrementalLearner


GATE_RULES = ("class", "mean")
DEFAULT_RULE = "class"
FAMILY_ALPHA = 0.05
"""Chance of refusing an increment whose classes took no more than the gate allows, all classes
together (each of the k old classes is tested at ``FAMILY_ALPHA / k``)."""
Z_ONE_SIDED_95 = 1.6448536269514722


def family_z(classes: int, alpha: float = FAMILY_ALPHA) -> float:
    """The one-sided z of each of ``classes`` tests that together err with chance ``alpha``."""
    return NormalDist().inv_cdf(1 - alpha / max(1, classes))


def wilson_lower(k: int, n: int, z: float = Z_ONE_SIDED_95) -> float:
    """Wilson score interval's lower bound of a share k/n (0 for k = 0 or n = 0)."""
    if n <= 0 or k <= 0:
        return 0.0
    p = k / n
    z2 = z * z
    centre = p + z2 / (2 * n)
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    return max(0.0, (centre - half) / (1 + z2 / n))


@dataclass
class ForgettingReport:
    """Per old class: held-out accuracy before and after, sample counts, and what the gate decided.

    ``samples[c]``: held-out samples of c; ``taken[c]``: of them, called right before and by one of
    the change's trained classes (``increment``) after."""

    before: dict[str, float]
    after: dict[str, float]
    max_points: float | None
    samples: dict[str, int] = field(default_factory=dict)
    taken: dict[str, int] = field(default_factory=dict)
    increment: tuple[str, ...] = ()
    rule: str = DEFAULT_RULE

    @property
    def mean_before(self) -> float:
        return float(np.mean(list(self.before.values()))) if self.before else float("nan")

    @property
    def mean_after(self) -> float:
        return float(np.mean([self.after.get(c, 0.0) for c in self.before])) if self.before else float("nan")

    @property
    def drop_points(self) -> float:
        return 100.0 * (self.mean_before - self.mean_after) if self.before else 0.0

    @property
    def worst_drop_points(self) -> float:
        """The largest drop of any one old class (the mean can hide one class ruined among many)."""
        drops = [100.0 * (b - self.after.get(c, 0.0)) for c, b in self.before.items()]
        return max(drops) if drops else 0.0

    def taken_bound(self, c: str) -> float:
        """Lower confidence bound (family-wise 95 % over the old classes) of the share of c's
        held-out samples the change's classes took."""
        return wilson_lower(self.taken.get(c, 0), self.samples.get(c, 0), family_z(len(self.before)))

    def taken_classes(self, points: float | None = None) -> list[str]:
        """Old classes the change's classes took more than ``points`` (default: the gate's) percent of."""
        limit = self.max_points if points is None else points
        if limit is None:
            return []
        return [c for c in sorted(self.before) if self.taken_bound(c) > limit / 100.0]

    def passes(self, rule: str, points: float | None) -> bool:
        """Whether the change passes ``rule`` at ``points`` (None: no gate)."""
        if points is None or not self.before:
            return True
        if self.drop_points > points:
            return False
        return rule == "mean" or not self.taken_classes(points)

    @property
    def passed(self) -> bool:
        return self.passes(self.rule, self.max_points)

    def message(self) -> str:
        rows = ", ".join(
            f"{c} {100 * b:.0f}->{100 * self.after.get(c, 0.0):.0f}" for c, b in sorted(self.before.items())
        )
        mean = (
            f"old classes' held-out accuracy fell {self.drop_points:.1f} points "
            f"({100 * self.mean_before:.1f}% -> {100 * self.mean_after:.1f}%)"
        )
        if self.drop_points > (self.max_points or 0.0) or self.rule == "mean":
            why = f"{mean}, more than the gate's {self.max_points} points"
        else:
            names = "/".join(self.increment) or "the changed class"
            taken = "; ".join(
                f"{self.taken.get(c, 0)} of {self.samples.get(c, 0)} held-out samples of {c} are now called "
                f"{names} (at least {100 * self.taken_bound(c):.0f}% with 95% confidence over the classes)"
                for c in self.taken_classes()
            )
            why = (
                f"{taken}: more than the gate's {self.max_points} points of an old class went to the "
                f"new name ({mean}; rule 'class', 'mean' would pass)"
            )
        return f"{why}; per class: {rows}"


def _per_class(
    learner: IncrementalLearner, landmarks: np.ndarray, lab: np.ndarray, classes: Sequence[str]
) -> tuple[dict[str, float], np.ndarray]:
    pred = np.asarray(learner.predict(landmarks).names) if len(lab) else np.asarray([], dtype=object)
    return {c: float((pred[lab == c] == c).mean()) for c in classes if (lab == c).any()}, pred


def per_class_accuracy(
    learner: IncrementalLearner, landmarks: np.ndarray, labels: Sequence[str], classes: Sequence[str]
) -> dict[str, float]:
    """Accuracy of ``learner`` on the held-out samples of each of ``classes`` (by name)."""
    return _per_class(learner, landmarks, np.asarray(labels), classes)[0]


def forgetting(
    before: IncrementalLearner,
    after: IncrementalLearner,
    landmarks: np.ndarray,
    labels: Sequence[str],
    max_points: float | None,
    increment: Sequence[str] = (),
    rule: str = DEFAULT_RULE,
) -> ForgettingReport:
    """Score the classes ``before`` knew on their held-out samples with both models.

    ``increment``: the classes the change trained besides the new ones (UpdateClass: the updated
    class, which is then not scored); classes ``after`` has and ``before`` had not are added."""
    if rule not in GATE_RULES:
        raise ValueError(f"unknown forgetting rule {rule!r}; one of {GATE_RULES}")
    added = [c for c in after.class_names if c not in before.class_names]
    trained = tuple(dict.fromkeys([*increment, *added]))
    if before.num_classes == 0:
        return ForgettingReport({}, {}, max_points, increment=trained, rule=rule)
    old = [c for c in before.class_names if c in after.class_names and c not in trained]
    lab = np.asarray(labels)
    acc_before, pred_before = _per_class(before, landmarks, lab, old)
    acc_after, pred_after = _per_class(after, landmarks, lab, old)
    samples = {c: int((lab == c).sum()) for c in acc_before}
    to_trained = np.isin(pred_after, list(trained))
    taken = {c: int(((lab == c) & (pred_before == c) & to_trained).sum()) for c in acc_before}
    return ForgettingReport(acc_before, acc_after, max_points, samples, taken, trained, rule)


__all__ = [
    "DEFAULT_RULE",
    "GATE_RULES",
    "ForgettingReport",
    "family_z",
    "forgetting",
    "per_class_accuracy",
    "wilson_lower",
]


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
