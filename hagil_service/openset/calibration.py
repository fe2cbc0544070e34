"""The threshold that turns a known-ness score into "unknown", fitted per version at commit time.

The threshold accepts a target share (``open_set.target_tpr``, default 0.95) of hands of known
classes. It is fitted on the held-out samples the service keeps per class: those come from the
same people as the training samples, so their scores are a little too good, and a plain quantile
is too strict for new people. ``spread`` widens the accepted range around the median:

    threshold = q50 - spread * (q50 - q_{1 - target_tpr})

``spread`` 1 is the plain quantile. The default 2 was chosen on a validation split that is not
the one the figures are reported on (Massey with subject 5 held out: spread 1 accepts 64 % of the
new person's known hands, 1.5 75 %, 2 84 %), for one-class detectors and multi-class models
alike; docs/RESULTS.md reports it on subjects 3,4 and on borisgraudt.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from hagil_service.openset.metrics import threshold_at_tpr

DEFAULT_SPREAD = 2.0
MIN_HELD_OUT = 10
"""Fewer held-out known hands than this, and the calibration falls back to the training samples."""


@dataclass
class OpenSetCalibration:
    kind: str  # the known-ness score (see hagil_service.openset.scores)
    threshold: float  # known-ness below this is "unknown"
    target_tpr: float
    accepted: float  # share of the calibration hands the threshold accepts
    samples: int  # how many hands it was fitted on
    source: str  # "held-out" or "training" (too few held-out hands)
    spread: float = 1.0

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
    thr = median - spread * (median - q)
    return OpenSetCalibration(kind, float(thr), target_tpr, float((s >= thr).mean()), len(s), source, spread)
