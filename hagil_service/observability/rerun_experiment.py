"""``hagil experiment --rerun``: each run's accuracy per task and matrix, one entity tree per strategy."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import rerun as rr


from hagil_service.observability.rerun_log import _entity, experiment_blueprint, log_matrix, open_recording

PALETTE = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75))
"""matplotlib's tab10 (as the accuracy-per-task plot of hagil_tools): strategy i has one colour in both."""


def log_experiment(rec: rr.RecordingStream, summary: Mapping[str, Any], index: int = 0) -> None:
    """An experiment's runs: A_t per run and its mean +- std, old/new accuracy, the mean a[t, k].

    Logged under ``experiment/{strategy}``, so recordings of several strategies can be opened
    together and compared on one plot, as the paper's accuracy-per-task figures.
    """
    import rerun as rr

    name = str(summary.get("strategy", "strategy"))
    base = _entity("experiment", name)
    colour = PALETTE[index % len(PALETTE)]
    styles = {
        "accuracy_per_task/mean": rr.SeriesLines(colors=colour, widths=3.0, names=f"{name} mean"),
        "accuracy_per_task/mean_plus_std": rr.SeriesLines(colors=colour, widths=1.0, names=f"{name} +std"),
        "accuracy_per_task/mean_minus_std": rr.SeriesLines(colors=colour, widths=1.0, names=f"{name} -std"),
        "old_accuracy": rr.SeriesLines(colors=colour, widths=2.0, names=f"{name} old classes"),
        "new_accuracy": rr.SeriesLines(colors=colour, widths=1.0, names=f"{name} new classes"),
    }
    for path, style in styles.items():
        rec.log(f"{base}/{path}", style, static=True)
    mean = summary["accuracy_per_task"]["mean"]
    std = summary["accuracy_per_task"]["std"]
    old = summary.get("old_class_accuracy", {}).get("mean", [])
    new = summary.get("new_class_accuracy", {}).get("mean", [])
    for t, (m, s) in enumerate(zip(mean, std, strict=True)):
        rec.set_time("increment", sequence=t + 1)
        if m is None:
            continue
        rec.log(f"{base}/accuracy_per_task/mean", rr.Scalars(m))
        rec.log(f"{base}/accuracy_per_task/mean_plus_std", rr.Scalars(m + (s or 0.0)))
        rec.log(f"{base}/accuracy_per_task/mean_minus_std", rr.Scalars(m - (s or 0.0)))
        if t < len(old) and old[t] is not None:
            rec.log(f"{base}/old_accuracy", rr.Scalars(old[t]))
        if t < len(new) and new[t] is not None:
            rec.log(f"{base}/new_accuracy", rr.Scalars(new[t]))
    for run in summary.get("per_run", []):
        mat = np.array(run["acc_matrix"], dtype=float)
        for t in range(len(mat)):
            vals = mat[t, : t + 1]
            vals = vals[np.isfinite(vals)]
            if len(vals):
                rec.set_time("increment", sequence=t + 1)
                rec.log(f"{base}/runs/{run['run']}/accuracy_per_task", rr.Scalars(float(vals.mean())))
    rec.set_time("increment", sequence=len(mean))
    if summary.get("acc_matrix"):
        mat = np.array([[np.nan if v is None else v for v in row] for row in summary["acc_matrix"]], float)
        log_matrix(rec, f"{base}/acc_matrix", mat, ("task_learned", "task_tested"))
    rec.log(
        f"{base}/summary",
        rr.TextDocument(
            f"{summary.get('strategy')} on {summary.get('dataset')}: {summary.get('runs')} runs, "
            f"{summary.get('num_classes')} classes, final accuracy "
            f"{summary['final_accuracy']['mean']:.2f} +- {summary['final_accuracy']['std']:.2f} %"
        ),
        static=True,
    )


def save_experiment(path: str | Path, summaries: Sequence[Mapping[str, Any]]) -> Path:
    """Write the summaries of one or more experiments to an ``.rrd`` file."""
    rec = open_recording("save", path=path, application_id="hagil_experiment")
    try:
        strategies = list(dict.fromkeys(str(x.get("strategy", "strategy")) for x in summaries))
        rec.send_blueprint(experiment_blueprint(strategies), make_active=True, make_default=True)
        for i, s in enumerate(summaries):
            log_experiment(rec, s, i)
    finally:
        rec.flush()
        rec.disconnect()
    return Path(path)


# ----- reading recordings back -----------------------------------------------------------------------
