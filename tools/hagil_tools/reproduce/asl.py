"""ASL alphabet with hundreds of samples per class: HAGIL at several incremental epochs against Joint."""

from __future__ import annotations

from hagil_tools.reproduce.base import (
    ASL,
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


class AslAlphabet(Experiment):
    name = "asl"
    title = "ASL alphabet, many samples per class (HAGIL, 5 exemplars, against Joint)"
    paper_ref = "Figure 'Experimental results for the ASL datasets' (Kaggle ASL Alphabet, 28 classes)"
    roles = (ASL,)

    def variants(self, s: Settings, info: dict[str, DatasetInfo]) -> list[Variant]:
        out = [
            Variant(
                f"HAGIL {e} epochs",
                ASL,
                incremental(s, ASL, learner("icarl", params={"epochs_incremental": e}), s.sweep_runs),
            )
            for e in EPOCHS
        ]
        out.append(
            Variant("Joint", ASL, incremental(s, ASL, learner("joint"), s.sweep_runs), note="15 epochs")
        )
        return out

    def render(self, ctx: RenderContext, variants: list[Variant]) -> ExperimentOutput:
        fig = accuracy_per_task_figure(
            ctx.out / "asl.png",
            [(str(ctx.result(variants[0])["dataset"]), [(v.label, ctx.result(v)) for v in variants])],
            self.title,
        )
        return write_outputs(
            self,
            ctx,
            variants,
            incremental_rows(ctx, variants, False),
            [fig],
            headline=final_headline(ctx, variants),
        )
