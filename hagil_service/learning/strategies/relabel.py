"""Helpers for the class-lifecycle hooks: how a relabelling mapping reads."""

from __future__ import annotations

import numpy as np


def first_sources(mapping: np.ndarray, num_classes: int) -> np.ndarray:
    """For each new class ``j < num_classes``, the first old class ``i`` with ``mapping[i] == j``."""
    src = np.full(num_classes, -1, dtype=np.int64)
    for i in range(len(mapping) - 1, -1, -1):
        if mapping[i] >= 0:
            src[mapping[i]] = i
    if (src < 0).any():
        raise ValueError(f"mapping {mapping.tolist()} leaves new classes without a source")
    return src
