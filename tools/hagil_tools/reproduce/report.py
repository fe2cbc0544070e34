"""Markdown tables and matplotlib figures (Agg backend: no display needed) for the experiments."""

from __future__ import annotations

import textwrap
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402


def pm(stat: dict[str, Any] | None, digits: int = 2) -> str:
    """``{"mean": m, "std": s}`` as ``m ± s``."""
    if not stat or stat.get("mean") is None:
        return "n/a"
    return f"{stat['mean']:.{digits}f} ± {stat['std']:.{digits}f}"


def table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A GitHub markdown table; numbers right-aligned."""

    def cell(v: Any) -> str:
        return "" if v is None else str(v)

    numeric = [all(_looks_numeric(cell(r[i])) for r in rows) for i in range(len(headers))]
    lines = ["| " + " | ".join(headers) + " |"]
    lines.append("|" + "|".join("---:" if n else ":---" for n in numeric) + "|")
    lines += ["| " + " | ".join(cell(v) for v in r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def _looks_numeric(text: str) -> bool:
    head = text.split(" ")[0].replace(".", "", 1).replace("-", "", 1).replace("+", "", 1)
    return bool(head) and head.isdigit()


def classes_axis(summary: dict[str, Any]) -> np.ndarray:
    """x values of an accuracy-per-task curve: number of classes learned after each task."""
    cfg = summary["config"]
    first, per = cfg["first_classes"], cfg["classes_per_task"]
    t = np.arange(summary["num_tasks"])
    return np.minimum(first + t * per, summary["num_classes"])


def accuracy_per_task_figure(
    path: Path,
    panels: Sequence[tuple[str, Sequence[tuple[str, dict[str, Any]]]]],
    title: str,
    bands: bool = False,
) -> Path:
    """One panel per (panel title, [(curve label, summary), ...]): A_t against classes learned."""
    fig, axes = plt.subplots(1, len(panels), figsize=(6.2 * len(panels), 4.2), squeeze=False, sharey=True)
    for ax, (panel_title, curves) in zip(axes[0], panels, strict=True):
        for label, summary in curves:
            x = classes_axis(summary)
            mean = np.array(summary["accuracy_per_task"]["mean"], dtype=float)
            style = {"color": "black", "linestyle": "--"} if label.lower().startswith("joint") else {}
            (line,) = ax.plot(x, mean, label=label, linewidth=1.6, **style)
            if bands:
                std = np.array(summary["accuracy_per_task"]["std"], dtype=float)
                ax.fill_between(
                    x, mean - std, np.minimum(mean + std, 100), color=line.get_color(), alpha=0.15
                )
        ax.set_title(panel_title)
        ax.set_xlabel("classes learned")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))  # a short run must not show 2.5 classes
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="lower left")
    axes[0][0].set_ylabel("average accuracy A_t (%)")
    fig.suptitle(textwrap.fill(title, 60 * len(panels)), fontsize=11)  # a long title must not run off
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def bar_figure(
    path: Path,
    labels: Sequence[str],
    ours: Sequence[dict[str, Any]],
    paper: Sequence[float | None],
    title: str,
    ylabel: str = "accuracy (%)",
) -> Path:
    """Our mean ± std beside the paper's number for each row of a table."""
    fig, ax = plt.subplots(figsize=(max(6.0, 1.1 * len(labels) + 2), 4.2))
    x = np.arange(len(labels))
    w = 0.38
    means = [o["mean"] for o in ours]
    stds = [o["std"] for o in ours]
    ax.bar(x - w / 2, means, w, yerr=stds, capsize=3, label="this machine")
    pv = [np.nan if p is None else p for p in paper]
    if not all(np.isnan(pv)):
        ax.bar(x + w / 2, pv, w, label="paper", color="tab:gray")
    ax.set_xticks(x, labels, rotation=20, ha="right", fontsize=8)
    finite = [m - s for m, s in zip(means, stds, strict=True)] + [p for p in pv if not np.isnan(p)]
    ax.set_ylim(max(0.0, min(finite) - 5), 100)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=11)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def paper_value(text: str | None) -> float | None:
    """The mean out of the paper's '93.04 ± 5.25'."""
    if not text:
        return None
    try:
        return float(text.split("±")[0].strip())
    except ValueError:
        return None
