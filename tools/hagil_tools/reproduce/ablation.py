"""Strategy ablation: Joint, HAGIL, iCaRL without distillation / NEM, with Raw features, and LwF.

Beside the paper's rows, the modes docs/RESULTS.md compares: Joint from scratch (the usual meaning
of retraining), HAGIL under the other lr schedule, IL2M on logits (FACIL) and on softmax, and LwF
as FACIL runs it.
"""

from __future__ import annotations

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
)
from hagil_tools.reproduce.common import final_headline, incremental_rows, write_outputs
from hagil_tools.reproduce.report import accuracy_per_task_figure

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
        fig = accuracy_per_task_figure(
            ctx.out / "ablation.png",
            [(str(ctx.result(variants[0])["dataset"]), [(v.label, ctx.result(v)) for v in variants])],
            self.title,
        )
        return write_outputs(
            self,
            ctx,
            variants,
            incremental_rows(ctx, variants, True),
            [fig],
            headline=final_headline(ctx, variants),
        )
