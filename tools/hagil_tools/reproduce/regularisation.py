"""Regularisation ablation of HagilNet: dropout and batch norm, non-incremental, split by subject."""

from __future__ import annotations

from hagil_service.learning.nn import NetConfig
from hagil_tools.reproduce.base import (
    MASSEY,
    DatasetInfo,
    Experiment,
    RenderContext,
    Settings,
    Variant,
    learner,
    non_incremental,
)
from hagil_tools.reproduce.common import ExperimentOutput, render_static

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
