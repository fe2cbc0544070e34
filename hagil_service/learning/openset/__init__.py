"""Open-set recognition: known-ness scores, their calibration, and the figures that judge them."""

from hagil_service.learning.openset.calibration import OpenSetCalibration, calibrate
from hagil_service.learning.openset.scores import (
    SCORE_KINDS,
    OpenState,
    auroc,
    fit_score,
    fpr_at_tpr,
    knownness,
    roc_curve,
    threshold_at_tpr,
)

__all__ = [
    "SCORE_KINDS",
    "OpenSetCalibration",
    "OpenState",
    "auroc",
    "calibrate",
    "fit_score",
    "fpr_at_tpr",
    "knownness",
    "roc_curve",
    "threshold_at_tpr",
]
