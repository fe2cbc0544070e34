"""Rendering shared by the experiments: the JSON layout, the markdown header, and the two table shapes
(one accuracy per row for non-incremental tables; final and average-over-tasks for incremental ones).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hagil_tools.reproduce.base import Experiment, ExperimentOutput, RenderContext, Variant
from hagil_tools.reproduce.report import accuracy_per_task_figure, bar_figure, paper_value, pm, table
from hagil_tools.reproduce.runner import write_json


def header(exp: Experiment, ctx: RenderContext, variants: list[Variant]) -> str:
    lines = [f"### {exp.title}", "", f"Paper: {exp.paper_ref}.  "]
    seen: list[str] = []
    for v in variants:
        if not ctx.has(v):
            continue
        r = ctx.result(v)
        desc = f"`{r['dataset']}` ({r['num_classes']} classes, {r['split']}, {r['runs']} runs)"
        if desc not in seen:
            seen.append(desc)
    if seen:
        lines.append("Data: " + "; ".join(seen) + ".  ")
    if ctx.settings.quick:
        lines.append(f"**{ctx.settings.describe()}: a smoke test, not a result.**  ")
    if ctx.date:
        lines.append(f"Made {ctx.date} on {ctx.machine}, code `{ctx.revision}`, by `{ctx.command}`.")
    return "\n".join(lines) + "\n\n"


def rows_json(ctx: RenderContext, variants: list[Variant]) -> list[dict[str, Any]]:
    return [{"label": v.label, "paper": v.paper, "note": v.note, "result": ctx.result(v)} for v in variants]


def final_headline(ctx: RenderContext, variants: list[Variant]) -> str:
    """One line for the suite's summary: each row's final A_T."""
    return "final A_T: " + ", ".join(
        f"{v.label} {ctx.result(v)['final_accuracy']['mean']:.2f}" for v in variants
    )


def write_outputs(
    exp: Experiment,
    ctx: RenderContext,
    variants: list[Variant],
    body_md: str,
    figures: list[Path],
    extra_json: dict[str, Any] | None = None,
    headline: str = "",
) -> ExperimentOutput:
    md = header(exp, ctx, variants) + body_md
    if figures:
        md += "\n" + "\n".join(f"![{f.stem}]({f.name})" for f in figures) + "\n"
    md_path = ctx.out / f"{exp.name}.md"
    md_path.write_text(md)
    json_path = ctx.out / f"{exp.name}.json"
    payload: dict[str, Any] = {
        "experiment": exp.name,
        "title": exp.title,
        "paper": exp.paper_ref,
        "command": ctx.command,
        "date": ctx.date,
        "machine": ctx.machine,
        "code": ctx.revision,
        "quick": ctx.settings.quick,
        "rows": rows_json(ctx, variants),
    }
    payload.update(extra_json or {})
    write_json(json_path, payload)
    return ExperimentOutput(exp.name, exp.title, body_md, [json_path, md_path, *figures], headline)


def gap(ours: dict[str, Any], paper: str | None) -> str:
    p = paper_value(paper)
    if p is None or ours.get("mean") is None:
        return ""
    return f"{ours['mean'] - p:+.2f}"


def render_static(
    exp: Experiment, ctx: RenderContext, variants: list[Variant], label_header: str
) -> ExperimentOutput:
    """Non-incremental tables: one accuracy (mean ± std over runs) per row, beside the paper's."""
    rows = []
    for v in variants:
        r = ctx.result(v)
        acc = r["final_accuracy"]
        rows.append(
            [v.label + (f" ({v.note})" if v.note else ""), pm(acc), v.paper or "—", gap(acc, v.paper)]
        )
    body = table([label_header, "accuracy here (%)", "paper (%)", "difference"], rows)
    fig = bar_figure(
        ctx.out / f"{exp.name}.png",
        [v.label for v in variants],
        [ctx.result(v)["final_accuracy"] for v in variants],
        [paper_value(v.paper) for v in variants],
        exp.title,
    )
    best = max(variants, key=lambda v: ctx.result(v)["final_accuracy"]["mean"])
    headline = f"best: {best.label} {pm(ctx.result(best)['final_accuracy'])}"
    return write_outputs(exp, ctx, variants, body, [fig], headline=headline)


Panels = Sequence[tuple[str, Sequence[tuple[str, dict[str, Any]]]]]
"""Figure panels: (panel title, [(curve label, summary), ...]) as accuracy_per_task_figure takes."""


def render_incremental(
    exp: Experiment,
    ctx: RenderContext,
    variants: list[Variant],
    panels: Panels | None = None,
    with_paper: bool = False,
    bands: bool = False,
    headline: str | None = None,
) -> ExperimentOutput:
    """How an incremental experiment reports: A_t against classes learned (``panels``; by default
    one panel of every variant, named after the dataset), the table of final and mean A_t, and each
    row's final A_T as the headline unless one is given."""
    if panels is None:
        panels = [(str(ctx.result(variants[0])["dataset"]), [(v.label, ctx.result(v)) for v in variants])]
    fig = accuracy_per_task_figure(ctx.out / f"{exp.name}.png", panels, exp.title, bands=bands)
    body = incremental_rows(ctx, variants, with_paper)
    if headline is None:
        headline = final_headline(ctx, variants)
    return write_outputs(exp, ctx, variants, body, [fig], headline=headline)


def incremental_rows(ctx: RenderContext, variants: list[Variant], with_paper: bool) -> str:
    """Final accuracy A_T and the mean of A_t over tasks, both mean ± std over runs."""
    headers = [
        "method",
        "final A_T (%)",
        "mean over tasks of A_t (%)",
        "spread of A_t over tasks",
        "forgetting",
    ]
    if with_paper:
        headers.insert(1, "paper (%)")
    headers.append("train s / incremental task")
    rows = []
    for v in variants:
        r = ctx.result(v)
        row = [
            v.label + (f" ({v.note})" if v.note else ""),
            pm(r["final_accuracy"]),
            pm(r["average_incremental_accuracy"]),
            f"{r['std_over_tasks']:.2f}",
            f"{r['final_forgetting']['mean']:.2f}",
        ]
        if with_paper:
            row.insert(1, v.paper or "—")
        row.append(f"{r['incremental_train_seconds']['median']:.2f}")
        rows.append(row)
    return table(headers, rows)
