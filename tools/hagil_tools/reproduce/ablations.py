"""The paper's ablations, one experiment each: iCaRL's parts, the feature sets, the regularisation,
and the network's architecture.

Strategy ablation: Joint, HAGIL, iCaRL without distillation / NEM, with Raw features, and LwF.

Beside the paper's rows, the modes docs/RESULTS.md compares: Joint from scratch (the usual meaning
of retraining), HAGIL under the other lr schedule, IL2M on logits (FACIL) and on softmax, and LwF
as FACIL runs it.

Feature representations: each alone and the three best combined, non-incremental, split by subject.

Regularisation ablation of HagilNet: dropout and batch norm, non-incremental, split by subject.

Width and depth sweep of HagilNet (the paper doubled the width, then added layers).

Each shape is trained non-incrementally (all classes in one task, as the paper chose its network)
and, because the default serves a continual learner, also with HAGIL's incremental protocol.
"""

from __future__ import annotations

from hagil_service.learning.nn import NetConfig
from hagil_service.learning.strategies.base import SCHEDULE_DEFAULT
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
from hagil_tools.reproduce.common import render_incremental, render_static, write_outputs
from hagil_tools.reproduce.report import accuracy_per_task_figure, bar_figure, pm, table

OTHER_SCHEDULE = "plateau" if SCHEDULE_DEFAULT == "facil" else "facil"


class Ablation(Experiment):
    name = "ablation"
    title = "Strategy ablation (2 classes, then one class per task; 5 exemplars; 15 incremental epochs)"
    paper_ref = "Table 'HAGIL ablation study' (UniPd+HandGest, 38 classes, 10 runs)"

    def variants(self, s: Settings, info: dict[str, DatasetInfo]) -> list[Variant]:
        rows = [
            ("Joint", learner("joint"), "94.29 ± 4.48", "continues from the previous weights"),
            ("Joint (from scratch)", learner("joint", params={"from_scratch": True}), None, "retrained"),
            ("HAGIL", learner("icarl"), "93.04 ± 5.25", f"{SCHEDULE_DEFAULT} schedule"),
            (
                f"HAGIL ({OTHER_SCHEDULE} schedule)",
                learner("icarl", params={"schedule": OTHER_SCHEDULE}),
                None,
                "the other lr schedule",
            ),
            ("iCaRL -kdl", learner("icarl", params={"distillation": False}), "92.52 ± 4.85", ""),
            (
                "iCaRL -kdl-NEM",
                learner("icarl", params={"distillation": False, "nem": False}),
                "91.23 ± 5.87",
                "",
            ),
            ("iCaRL -NEM", learner("icarl", params={"nem": False}), None, "not in the paper"),
            ("iCaRL Raw", learner("icarl", features="Raw"), "86.05 ± 7.04", ""),
            ("IL2M (logits)", learner("il2m", params={"scores": "logits"}), None, "as FACIL"),
            ("IL2M (softmax)", learner("il2m", params={"scores": "softmax"}), None, ""),
            ("LwF", learner("lwf", params={"ce_scope": "all"}), "16.09 ± 19.59", "CE over all classes"),
            (
                "LwF (FACIL)",
                learner("lwf", params={"mode": "facil"}),
                "16.09 ± 19.59",
                "task-head CE, no T², old head rows frozen",
            ),
        ]
        return [
            Variant(label, MASSEY, incremental(s, MASSEY, lc), paper=p, note=n) for label, lc, p, n in rows
        ]

    def render(self, ctx: RenderContext, variants: list[Variant]) -> ExperimentOutput:
        return render_incremental(self, ctx, variants, with_paper=True)


PAPER = {
    "Raw": "94.4 ± 1.49",
    "WristDiff": "98.27 ± 0.41",
    "WristEuclidean": "84.87 ± 0.62",
    "AllEuclidean": "98.12 ± 0.49",
    "AllDiff": "98.31 ± 0.46",
    "AllEuclidean+WristDiff+AllDiff": "98.57 ± 0.48",
}


class Features(Experiment):
    name = "features"
    title = "Feature representations (all classes in one task, split by subject)"
    paper_ref = (
        "Table 'Classification accuracy for different feature representations' (UniPd, 17 classes, 10 runs)"
    )

    def variants(self, s: Settings, info: dict[str, DatasetInfo]) -> list[Variant]:
        return [
            Variant(f, MASSEY, non_incremental(s, info[MASSEY], learner("joint", features=f)), paper=p)
            for f, p in PAPER.items()
        ]

    def render(self, ctx: RenderContext, variants: list[Variant]) -> ExperimentOutput:
        return render_static(self, ctx, variants, "features (x, y)")


DROPOUT = NetConfig().dropout


class Regularisation(Experiment):
    name = "regularisation"
    title = "Regularisation ablation (dropout, batch norm; all classes in one task)"
    paper_ref = "Table 'Ablation study on the regularization methods applied' (UniPd, 10 runs)"

    def variants(self, s: Settings, info: dict[str, DatasetInfo]) -> list[Variant]:
        rows = [
            (f"dropout {DROPOUT} + batch norm", DROPOUT, True, "99.26 ± 0.26", ""),
            ("batch norm only", 0.0, True, "99.02 ± 0.39", ""),
            ("neither", 0.0, False, "97.12 ± 0.89", ""),
            (f"dropout {DROPOUT} only", DROPOUT, False, None, "not in the paper"),
        ]
        return [
            Variant(
                label,
                MASSEY,
                non_incremental(s, info[MASSEY], learner("joint", net=NetConfig(dropout=p, batch_norm=bn))),
                paper=paper,
                note=note,
            )
            for label, p, bn, paper, note in rows
        ]

    def render(self, ctx: RenderContext, variants: list[Variant]) -> ExperimentOutput:
        return render_static(self, ctx, variants, "regularisation")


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
