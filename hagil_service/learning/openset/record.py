"""The open-set calibration stored with every version: fitted on its held-out samples at commit.

AddClass and every lifecycle operation (update, remove, rename, merge, erase; older versions
rewritten by an erasure too) change what the model keeps or scores, so each fits the "unknown"
threshold again on the new version's held-out samples, the same way, and records it in the
version's ``extra["open_set"]`` (what ``VersionInfo.open_set`` shows).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol

import numpy as np

from hagil_service.learning.learner import IncrementalLearner


class OpenSetPolicy(Protocol):
    """What calibration reads of the ``open_set`` settings (``config.OpenSetSettings``)."""

    @property
    def enabled(self) -> bool: ...
    @property
    def target_tpr(self) -> float: ...
    @property
    def spread(self) -> float: ...


def calibrate_version(
    learner: IncrementalLearner, holdout: Mapping[str, np.ndarray], settings: OpenSetPolicy
) -> dict[str, Any]:
    """Fit ``learner``'s threshold on ``holdout`` (kept in the learner) and return the record's entry."""
    calibration = learner.calibrate_open_set(holdout, settings.target_tpr, settings.spread)
    return {**calibration.to_dict(), "enabled": settings.enabled}
