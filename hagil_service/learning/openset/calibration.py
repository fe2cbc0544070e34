"""The threshold that turns a known-ness score into "unknown", fitted per version at commit time.

The threshold accepts a target share (``open_set.target_tpr``, default 0.95) of hands of known
classes. It is fitted on the held-out samples the service keeps per class: those come from the
same people as the training samples, so their scores are a little too good, and a plain quantile
is too strict for new people. ``spread`` widens the accepted range around the median:

    threshold = q50 - spread * (q50 - q_{1 - target_tpr})

``spread`` 1 is the plain quantile. It only ever widens (lowers) the threshold: below a target of
0.5 the quantile lies above the median, and widening "around the median" would raise it instead.
The default 2 was chosen on a validation split that is not
the one the figures are reported on (Massey with subject 5 held out: spread 1 accepts 64 % of the
new person's known hands, 1.5 75 %, 2 84 %), for one-class detectors and multi-class models
alike; docs/RESULTS.md reports it on subjects 3,4 and on borisgraudt.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from hagil_service.learning.openset.metrics import threshold_at_tpr
from hagil_service.learning.openset.prior import PRIOR_KIND, prior_threshold

DEFAULT_SPREAD = 2.0
MIN_HELD_OUT = 10
"""Fewer held-out known hands than this, and the calibration falls back to the training samples."""


@dataclass
class OpenSetCalibration:
    kind: str  # the known-ness score (see hagil_service.learning.openset.scores)
    threshold: float  # known-ness below this is "unknown"
    target_tpr: float
    accepted: float  # share of the calibration hands the threshold accepts
    samples: int  # how many hands it was fitted on
    source: str  # "prior", "prior+held-out", "held-out" or "training" (too few held-out hands)
    spread: float = 1.0
    own_rejected: float | None = None  # share of the teaching people's own held-out hands rejected
    prior: float | None = None  # the shipped prior's threshold for target_tpr (openset.prior)
    temperature: float = 1.0  # of the class probabilities (openset.temperature)

    def describe(self) -> str:
        """One line for a person: how the threshold was fit, on how many hands, what it rejects."""
        how = {
            "prior": "the shipped prior for new people (this version has no held-out hands)",
            "prior+held-out": f"the shipped prior for new people, checked on {self.samples} held-out hand(s)",
            "held-out": f"fitted on {self.samples} held-out hand(s)",
            "training": f"fitted on {self.samples} kept training hand(s) (too few held-out hands)",
        }.get(self.source, self.source)
        if self.own_rejected is not None:
            how += f"; rejects {self.own_rejected:.0%} of the teaching people's own held-out hands"
        return f"unknown below {self.threshold:.3g} ({self.kind}, target {self.target_tpr:.0%}): {how}"

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> OpenSetCalibration:
        return cls(**{k: d[k] for k in cls.__dataclass_fields__ if k in d})


def calibrate(
    kind: str, known: np.ndarray, target_tpr: float = 0.95, spread: float = 1.0, source: str = "held-out"
) -> OpenSetCalibration:
    """Threshold on known-ness scores of known hands (see the module doc for ``spread``)."""
    if not 0.0 < target_tpr < 1.0:
        raise ValueError(f"target_tpr must be in (0, 1), got {target_tpr}")
    s = np.asarray(known, dtype=np.float64)
    if len(s) == 0:
        return OpenSetCalibration(kind, float("-inf"), target_tpr, 1.0, 0, source, spread)
    q = threshold_at_tpr(s, target_tpr)
    median = float(np.median(s))
    thr = q - (spread - 1.0) * max(0.0, median - q)
    return OpenSetCalibration(kind, float(thr), target_tpr, float((s >= thr).mean()), len(s), source, spread)


def calibrate_prior(
    own: np.ndarray, target_tpr: float = 0.95, spread: float = 1.0, shots: int | None = None
) -> OpenSetCalibration:
    """The threshold of the prior space (``openset.prior``) for ``target_tpr``.

    ``own`` are the version's held-out hands (its teaching people's). They cannot say how far a new
    person falls, so they never raise the threshold; with ``MIN_HELD_OUT`` or more of them, a
    threshold that would reject more than ``1 - target_tpr`` of the teachers' own hands (a class
    shown in many ways) comes down to their widened quantile. ``shots``: the fewest photos a class
    was taught from (``openset.prior.prior_threshold``)."""
    if not 0.0 < target_tpr < 1.0:
        raise ValueError(f"target_tpr must be in (0, 1), got {target_tpr}")
    prior = prior_threshold(target_tpr, shots)
    s = np.asarray(own, dtype=np.float64)
    thr, source = prior, "prior"
    if len(s):
        source = "prior+held-out"
        if len(s) >= MIN_HELD_OUT:
            thr = min(prior, calibrate(PRIOR_KIND, s, target_tpr, spread).threshold)
    accepted = float((s >= thr).mean()) if len(s) else 1.0
    own_rejected = None if not len(s) else 1.0 - accepted
    return OpenSetCalibration(
        PRIOR_KIND, float(thr), target_tpr, accepted, len(s), source, spread, own_rejected, prior
    )
