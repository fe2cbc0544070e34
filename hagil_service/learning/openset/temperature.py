"""Temperature scaling of class probabilities (Guo et al. 2017, "On Calibration of Modern Neural
Networks", sec. 4.2): p_c ** (1 / T), renormalised, with T fitted for least negative log-likelihood.

A strategy's scores are sharp by design (iCaRL's NEM softmax at temperature 0.05 puts 1.00 on
nearly every hand); one scalar fitted on new people's hands makes "y, 0.62" mean 62 %. The ranking,
and so the label, never changes.
"""

from __future__ import annotations

import numpy as np

GRID = np.exp(np.linspace(0.0, np.log(100.0), 200))
"""Temperatures tried: 1 (as is) to 100; below 1 would sharpen what is already too sharp."""


def temper(p: np.ndarray, temperature: float) -> np.ndarray:
    """Rows of ``p`` raised to ``1 / temperature`` and renormalised (``p`` itself at 1)."""
    if temperature == 1.0 or p.shape[1] < 2:
        return p
    # p ** (1/T) / sum: the row's max is 1 after dividing by it, so no overflow and no log
    q = np.maximum(p, 1e-30)  # as the exported graph's Log(Max(p, 1e-30))
    e = (q / q.max(axis=1, keepdims=True)) ** (1.0 / temperature)
    return (e / e.sum(axis=1, keepdims=True)).astype(p.dtype, copy=False)


def nll(logp: np.ndarray, y: np.ndarray, temperature: float) -> float:
    """Summed negative log-likelihood of labels ``y`` under ``logp / temperature``."""
    z = logp / temperature
    z = z - z.max(axis=1, keepdims=True)
    lp = z - np.log(np.exp(z).sum(axis=1, keepdims=True))
    return float(-lp[np.arange(len(y)), y].sum())


def fit_temperature(logp: np.ndarray, y: np.ndarray) -> float:
    """The least-NLL temperature on the grid for log-probabilities ``logp`` (N x C) of labels ``y``."""
    if len(y) == 0 or logp.shape[1] < 2:
        return 1.0
    costs = [nll(logp, y, t) for t in GRID]
    return round(float(GRID[int(np.argmin(costs))]), 4)
