"""Feature representations: each alone and the three best combined, non-incremental, split by subject."""

from __future__ import annotations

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
