"""The client's figures of an Evaluate answer: the confusion matrix and the known-ness per class.

``hagil client evaluate --plot / --histogram`` draws them. Matplotlib is optional (the ``plot``
extra: ``pip install 'hagil-client[plot]'``); without it only these figures are missing, with a
message that says how to get them. It runs on the Agg backend: no display needed. The tools'
reproduction draws its confusion matrices with the same function.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np


class PlotUnavailableError(RuntimeError):
    """Matplotlib is not installed; the message says how to install it."""


def require_matplotlib() -> None:
    """Raise ``PlotUnavailableError`` now, before any work, when the figures could not be drawn."""
    _pyplot()


def _pyplot() -> Any:
    try:
        import matplotlib
    except ImportError:
        raise PlotUnavailableError(
            "drawing figures needs matplotlib, which is not installed: "
            "pip install 'hagil-client[plot]' (or pip install matplotlib)"
        ) from None
    if "matplotlib.pyplot" not in sys.modules:  # a program that already draws keeps its backend
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, out: str | Path, dpi: int) -> Path:
    """Lay out ``fig``, write it to ``out`` (its folder made if missing) and free it; the path."""
    fig.tight_layout()
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    _pyplot().close(fig)
    return path


def confusion_matrix_plot(
    matrix: Sequence[Sequence[float]] | np.ndarray,
    labels: Sequence[str],
    out: str | Path,
    title: str | None = None,
    normalize: bool = True,
    unknown: Sequence[int] | None = None,
) -> Path:
    """Rows = true class, columns = predicted; cells in percent of the row when ``normalize``.

    ``unknown`` (per row: hands answered "unknown") adds a last column, so each row sums to its
    class's hands and the diagonal is the honest accuracy. Counts are written in the cells when
    there are few enough classes to read them (<= 30).
    """
    plt = _pyplot()
    cm = np.asarray(matrix, dtype=float)
    n = len(labels)
    if cm.shape != (n, n):
        raise ValueError(f"confusion matrix is {cm.shape}, expected {n} x {n} for {n} labels")
    columns = list(labels)
    if unknown is not None:
        if len(unknown) != n:
            raise ValueError(f"{len(unknown)} unknown counts for {n} labels")
        cm = np.concatenate([cm, np.asarray(unknown, float)[:, None]], axis=1)
        columns.append("unknown")
    rows = cm.sum(axis=1, keepdims=True)
    shown = np.divide(cm * 100, rows, out=np.zeros_like(cm), where=rows > 0) if normalize else cm
    total = cm.sum()
    accuracy = float(np.trace(cm[:, :n]) / total * 100) if total else float("nan")
    side = float(min(max(4.5, 0.42 * n + 2.5), 22.0))
    fig, ax = plt.subplots(figsize=(side + 1.2 + 0.4 * (unknown is not None), side))
    im = ax.imshow(shown, cmap="Blues", vmin=0, vmax=100 if normalize else None)
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04, label="% of the true class" if normalize else "samples")
    ax.set_xticks(np.arange(len(columns)), columns, rotation=90 if n > 8 else 0, fontsize=8)
    ax.set_yticks(np.arange(n), labels, fontsize=8)
    ax.set_xlabel("answer" if unknown is not None else "predicted class")
    ax.set_ylabel("true class")
    if n <= 30:
        threshold = (100 if normalize else shown.max() or 1) / 2
        for i in range(n):
            for j in range(len(columns)):
                if cm[i, j]:
                    ax.text(
                        j, i, f"{int(cm[i, j])}", ha="center", va="center", fontsize=7,
                        color="white" if shown[i, j] > threshold else "black",
                    )  # fmt: skip
    ax.set_title(title or f"Confusion matrix: accuracy {accuracy:.1f} % on {int(total)} samples", fontsize=10)
    return _save(fig, out, 110)


def knownness_histogram_plot(
    knownness: Sequence[float],
    sample_labels: Sequence[int],
    labels: Sequence[str],
    out: str | Path,
    threshold: float | None,
    title: str | None = None,
) -> Path:
    """Per class, a histogram of its hands' known-ness with the "unknown" threshold drawn across:
    a person sees which classes fall below it, and by how much."""
    plt = _pyplot()
    k = np.asarray(knownness, float)
    y = np.asarray(sample_labels, int)
    present = [i for i in range(len(labels)) if (y == i).any()]
    if not present:
        raise ValueError("no samples to draw")
    lo = min(float(k.min()), threshold if threshold is not None else float(k.min()))
    hi = max(float(k.max()), threshold if threshold is not None else float(k.max()))
    bins = np.linspace(lo, hi if hi > lo else lo + 1e-3, 31)
    cols = min(4, len(present))
    nrows = (len(present) + cols - 1) // cols
    fig, axes = plt.subplots(nrows, cols, figsize=(3.2 * cols, 2.4 * nrows), squeeze=False, sharex=True)
    for ax, i in zip(axes.ravel(), present, strict=False):
        mine = k[y == i]
        ax.hist(mine, bins=bins, color="tab:blue")
        if threshold is not None:
            ax.axvline(threshold, color="tab:red", linestyle="--")
            below = int((mine < threshold).sum())
            ax.set_title(f"{labels[i]}: {below}/{len(mine)} unknown", fontsize=9)
        else:
            ax.set_title(f"{labels[i]}: {len(mine)} hands", fontsize=9)
        ax.tick_params(labelsize=7)
    for ax in axes.ravel()[len(present) :]:
        ax.axis("off")
    line = "no threshold" if threshold is None else f"threshold {threshold:.3g} (dashed)"
    fig.suptitle(title or f"Known-ness per class, {line}", fontsize=10)
    fig.supxlabel("known-ness (higher = more like a taught class)", fontsize=9)
    return _save(fig, out, 100)
