"""Number of incremental epochs (5, 10, 15, 40) for iCaRL and IL2M, 5 exemplars: accuracy at each task."""

from __future__ import annotations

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
)
from hagil_tools.reproduce.common import final_headline, incremental_rows, write_outputs
from hagil_tools.reproduce.report import accuracy_per_task_figure

EPOCHS = (5, 10, 15, 40)


class Epochs(Experiment):
    name = "epochs"
    title = "Number of incremental epochs (first task 50 epochs, 5 exemplars by herding)"
    paper_ref = "Figure 'Experimental results for different number of incremental epochs' (UniPd+HandGest)"

    def variants(self, s: Settings, info: dict[str, DatasetInfo]) -> list[Variant]:
        return [
            Variant(
                f"{name} {e} epochs",
                MASSEY,
                incremental(s, MASSEY, learner(strategy, params={"epochs_incremental": e})),
            )
            for strategy, name in (("icarl", "iCaRL"), ("il2m", "IL2M"))
            for e in EPOCHS
        ]

    def render(self, ctx: RenderContext, variants: list[Variant]) -> ExperimentOutput:
        panels = [
            (name, [(v.label, ctx.result(v)) for v in variants if v.label.startswith(name)])
            for name in ("iCaRL", "IL2M")
        ]
        fig = accuracy_per_task_figure(ctx.out / "epochs.png", panels, self.title, bands=True)
        return write_outputs(
            self,
            ctx,
            variants,
            incremental_rows(ctx, variants, False),
            [fig],
            headline=final_headline(ctx, variants),
        )
