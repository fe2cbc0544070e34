"""Width and depth sweep of HagilNet (the paper doubled the width, then added layers).

Each shape is trained non-incrementally (all classes in one task, as the paper chose its network)
and, because the default serves a continual learner, also with HAGIL's incremental protocol.
"""

from __future__ import annotations

from hagil_service.learning.nn import NetConfig
from hagil_tools.reproduce.base import (
    MASSEY,
    DatasetInfo,
    Experiment,
    ExperimentOutput,
    RenderContext,
    Settings,
    Variant,
    incremental,
    learner,
    non_incremental,
)
from hagil_tools.reproduce.common import write_outputs
from hagil_tools.reproduce.report import accuracy_per_task_figure, bar_figure, pm, table

HIDDEN: tuple[tuple[int, ...], ...] = ((128,), (256,), (512,), (256, 128), (512, 256), (512, 256, 128))
INCREMENTAL = "HAGIL "


def shape_label(hidden: tuple[int, ...]) -> str:
    return "-".join(map(str, hidden))


class Architecture(Experiment):
    name = "architecture"
    title = "HagilNet width and depth (split by subject)"
    paper_ref = "Section 'Network Architecture' (widths unpublished; no table)"

    def variants(self, s: Settings, info: dict[str, DatasetInfo]) -> list[Variant]:
        default = NetConfig().hidden
        out = []
        for h in HIDDEN:
            note = "current default" if h == default else ""
            net = NetConfig(hidden=h)
            out.append(
                Variant(
                    shape_label(h),
                    MASSEY,
                    non_incremental(s, info[MASSEY], learner("joint", net=net)),
                    note=note,
                )
            )
            out.append(
                Variant(
                    INCREMENTAL + shape_label(h),
                    MASSEY,
                    incremental(s, MASSEY, learner("icarl", net=net), s.sweep_runs),
                    note=note,
                )
            )
        return out

    def render(self, ctx: RenderContext, variants: list[Variant]) -> ExperimentOutput:
        static = [v for v in variants if not v.label.startswith(INCREMENTAL)]
        incr = {v.label[len(INCREMENTAL) :]: v for v in variants if v.label.startswith(INCREMENTAL)}
        rows = []
        for v in static:
            r, ri = ctx.result(v), ctx.result(incr[v.label])
            params = _parameters(ctx, v)
            rows.append(
                [
                    v.label + (f" ({v.note})" if v.note else ""),
                    f"{params:,}",
                    pm(r["final_accuracy"]),
                    pm(ri["final_accuracy"]),
                    pm(ri["average_incremental_accuracy"]),
                    f"{ri['incremental_train_seconds']['median']:.2f}",
                ]
            )
        body = table(
            [
                "hidden widths",
                "weights",
                "non-incremental accuracy (%)",
                "HAGIL final A_T (%)",
                "HAGIL mean of A_t (%)",
                "HAGIL train s / task",
            ],
            rows,
        )
        best = max(static, key=lambda v: ctx.result(v)["final_accuracy"]["mean"])
        best_inc = max(incr.values(), key=lambda v: ctx.result(v)["final_accuracy"]["mean"])
        figs = [
            bar_figure(
                ctx.out / "architecture.png",
                [v.label for v in static],
                [ctx.result(v)["final_accuracy"] for v in static],
                [None] * len(static),
                "HagilNet shapes, non-incremental",
            ),
            accuracy_per_task_figure(
                ctx.out / "architecture_incremental.png",
                [("HAGIL, 5 exemplars, 15 epochs", [(k, ctx.result(v)) for k, v in incr.items()])],
                "HagilNet shapes under the incremental protocol",
            ),
        ]
        headline = (
            f"non-incremental best {best.label} {pm(ctx.result(best)['final_accuracy'])}; "
            f"incremental best {best_inc.label[len(INCREMENTAL) :]} "
            f"{pm(ctx.result(best_inc)['final_accuracy'])}"
        )
        return write_outputs(self, ctx, variants, body, figs, headline=headline)


def _parameters(ctx: RenderContext, v: Variant) -> int:
    from hagil_service.learning.features import FeatureSpec
    from hagil_service.learning.nn import HagilNet

    lc = v.config.learner
    spec = FeatureSpec.parse(lc.features, lc.feature_dims, lc.feature_normalization)
    classes = ctx.result(v)["num_classes"]
    return sum(p.numel() for p in HagilNet(spec.size, classes, lc.net).parameters())
