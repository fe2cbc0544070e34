"""Confusability at teaching: which existing classes a new class's samples look like.

Before training, AddClass scores the new samples against the current version: a sample the
version accepts as known (open set) and labels ``k`` "looks like" ``k``. After training, the
held-out samples of the new class give the same shares for the new version (its confusion).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from hagil_service.common.errors import FailedPreconditionError
from hagil_service.learning.learner import IncrementalLearner

MIN_REPORTED = 0.1
"""Shares below this are not reported (noise of a few samples)."""


@dataclass(frozen=True)
class Confusable:
    new_class: str
    existing: str
    share: float  # of the new class's samples
    when: str = "before"  # "before" training (previous version) or "after" (held-out, new version)

    def message(self) -> str:
        return f"{self.new_class} looks like {self.existing} ({self.share:.0%} of its samples)"

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def confusable(
    learner: IncrementalLearner,
    samples: Mapping[str, np.ndarray],
    when: str = "before",
    exclude: bool = False,
) -> list[Confusable]:
    """Per new class, the existing classes that take at least ``MIN_REPORTED`` of its samples.

    ``exclude``: skip a class's own name (after training the new class is among the learner's).
    """
    out: list[Confusable] = []
    if learner.num_classes == 0:
        return out
    dims = learner.feature_spec.dims
    for name, arr in samples.items():
        if len(arr) == 0 or arr.shape[2] < dims:
            continue
        pred = learner.predict(arr[:, :, :dims], open_set=True)
        names = np.array(pred.names)[~pred.unknown]
        for existing in sorted(set(names.tolist())):
            if exclude and existing == name:
                continue
            share = float((names == existing).sum() / len(arr))
            if share >= MIN_REPORTED:
                out.append(Confusable(name, existing, share, when))
    return sorted(out, key=lambda c: -c.share)


def check_confusable(found: list[Confusable], share: float, on_confusable: str) -> list[str]:
    """Messages for the shares at or above ``share``; with ``reject``, raise FAILED_PRECONDITION."""
    over = [c for c in found if c.share >= share]
    if over and on_confusable == "reject":
        raise FailedPreconditionError(
            "teaching.on_confusable is 'reject': "
            + "; ".join(c.message() for c in over)
            + f" (threshold {share:.0%}); nothing was committed"
        )
    return [c.message() for c in over]
