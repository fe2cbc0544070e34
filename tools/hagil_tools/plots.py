"""Accuracy per task over increments, several strategies on one panel (``hagil experiment --plot``).

The figure is the one ``hagil reproduce`` draws (``reproduce.report``), so the paper's figures,
``hagil experiment --plot`` and anything else share one look; this module adds the single-panel,
several-strategies entry point and reads ``hagil experiment --json`` reports. The confusion matrix
and known-ness histograms of Evaluate are the client's (``hagil_client.plots``).
Matplotlib runs on the Agg backend: no display needed.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from hagil_service.common.errors import InvalidInputError


def load_summaries(paths: Sequence[str | Path]) -> list[dict[str, Any]]:
    """``hagil experiment --json`` reports, checked to hold an accuracy-per-task curve."""
    out = []
    for p in paths:
        try:
            summary = json.loads(Path(p).read_text())
        except (OSError, ValueError) as exc:
            raise InvalidInputError(f"cannot read experiment report {p}: {exc}") from None
        if not isinstance(summary, dict) or "accuracy_per_task" not in summary:
            raise InvalidInputError(f"{p} is not a `hagil experiment --json` report")
        out.append(summary)
    return out


def accuracy_per_task_plot(
    summaries: Sequence[Mapping[str, Any]],
    out: str | Path,
    title: str | None = None,
    labels: Sequence[str] | None = None,
) -> Path:
    """A_t against classes learned, mean and std band over runs, one curve per summary.

    ``summaries`` are ``hagil experiment`` reports (``ExperimentResult.summary()``); ``labels``
    default to their strategy names (with the dataset when the summaries mix datasets).
    """
    from hagil_tools.reproduce.report import accuracy_per_task_figure

    if not summaries:
        raise ValueError("no summaries to plot")
    datasets = {s.get("dataset") for s in summaries}
    if labels is None:
        labels = [
            str(s["strategy"]) if len(datasets) == 1 else f"{s['strategy']} ({s.get('dataset')})"
            for s in summaries
        ]
    if len(labels) != len(summaries):
        raise ValueError(f"{len(labels)} labels for {len(summaries)} summaries")
    if title is None:
        first = summaries[0]
        runs = sorted({int(s.get("runs", 0)) for s in summaries})
        title = (
            f"Accuracy per task on {', '.join(sorted(map(str, datasets)))}\n"
            f"mean ± std over {'/'.join(map(str, runs))} runs, {first.get('split', '')}"
        )
    curves = [(label, dict(s)) for label, s in zip(labels, summaries, strict=True)]
    return accuracy_per_task_figure(Path(out), [("", curves)], title, bands=True)
