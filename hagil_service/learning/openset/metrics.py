"""Open-set figures: AUROC and the false-positive rate at 95 % true-positive rate.

"Positive" is a hand of a known class; a good known-ness score ranks them above unknown hands.
"""

from __future__ import annotations

import numpy as np


def _ranks(x: np.ndarray) -> np.ndarray:
    """Average ranks (1-based) with ties sharing their mean rank."""
    order = np.argsort(x, kind="mergesort")
    sorted_x = x[order]
    ranks = np.empty(len(x), dtype=np.float64)
    _, first, counts = np.unique(sorted_x, return_index=True, return_counts=True)
    mean_rank = first + (counts + 1) / 2.0
    ranks[order] = np.repeat(mean_rank, counts)
    return ranks


def auroc(known: np.ndarray, unknown: np.ndarray) -> float:
    """P(score of a known hand > score of an unknown hand), ties counted half (Mann-Whitney U)."""
    known, unknown = np.asarray(known, np.float64), np.asarray(unknown, np.float64)
    if len(known) == 0 or len(unknown) == 0:
        return float("nan")
    r = _ranks(np.concatenate([known, unknown]))
    u = r[: len(known)].sum() - len(known) * (len(known) + 1) / 2.0
    return float(u / (len(known) * len(unknown)))


def threshold_at_tpr(known: np.ndarray, tpr: float) -> float:
    """The largest threshold that accepts (score >= threshold) at least ``tpr`` of ``known``."""
    s = np.sort(np.asarray(known, np.float64))
    if len(s) == 0:
        return float("-inf")
    idx = int(np.floor((1.0 - tpr) * len(s) + 1e-9))
    return float(s[min(idx, len(s) - 1)])


def fpr_at_tpr(known: np.ndarray, unknown: np.ndarray, tpr: float = 0.95) -> float:
    """Share of unknown hands accepted at the threshold that accepts ``tpr`` of the known ones."""
    if len(unknown) == 0:
        return float("nan")
    return float((np.asarray(unknown) >= threshold_at_tpr(known, tpr)).mean())


def roc_curve(known: np.ndarray, unknown: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(false-positive rates, true-positive rates) over every threshold, for plotting."""
    thr = np.unique(np.concatenate([known, unknown]))[::-1]
    k, u = np.sort(known), np.sort(unknown)
    tpr = 1.0 - np.searchsorted(k, thr, side="left") / max(len(k), 1)
    fpr = 1.0 - np.searchsorted(u, thr, side="left") / max(len(u), 1)
    return np.concatenate([[0.0], fpr]), np.concatenate([[0.0], tpr])
