"""What every reproduced experiment is made of: settings, variants (one protocol configuration
each), and the experiment interface the suite drives.

An experiment lists its variants; the suite runs every distinct variant once (the same
configuration shared by two experiments, e.g. HAGIL in the ablation and the 15-epoch curve, is
trained once), then hands each experiment its results to render as JSON, markdown and figures.
Experiments that time things instead (the execution-time table) implement ``measure``.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from hagil_service.learning.features import DEFAULT_FEATURES
from hagil_service.learning.learner import LearnerConfig
from hagil_service.learning.memory import MemoryConfig
from hagil_service.learning.nn import NetConfig
from hagil_tools.experiments import ExperimentConfig, SplitConfig
from hagil_tools.experiments.runner import ExperimentResult

MASSEY = "massey"
"""Role of the few-samples, multi-signer set that stands in for UniPd+HandGest."""
ASL = "asl"
"""Role of the many-samples-per-class set that stands in for the Kaggle ASL Alphabet."""
PHOTOS = "photos"
"""Role of the image folder used to time MediaPipe."""

DATASET_DIRS = {
    MASSEY: "massey_asl_mediapipe",
    ASL: "borisgraudt_asl_letters",
    PHOTOS: "massey_asl_photos",
}

Progress = Callable[[int], None]
EPOCHS_FIRST = 50
EPOCHS_INCREMENTAL = 15


@dataclass(frozen=True)
class Settings:
    """Knobs shared by all experiments; ``quick`` shrinks everything for smoke tests."""

    runs: int = 10
    sweep_runs: int = 5
    quick: bool = False
    workers: int = 0
    seed: int = 0

    @classmethod
    def make(
        cls,
        quick: bool = False,
        runs: int | None = None,
        sweep_runs: int | None = None,
        workers: int = 0,
        seed: int = 0,
    ) -> Settings:
        """Tables get ``runs`` (10, the paper's); the costliest sweeps get ``sweep_runs`` (5)."""
        runs = runs if runs is not None else (2 if quick else 10)
        sweep = sweep_runs if sweep_runs is not None else min(runs, 2 if quick else 5)
        return cls(runs=runs, sweep_runs=sweep, quick=quick, workers=workers, seed=seed)

    @property
    def epoch_scale(self) -> float:
        """Quick runs train for a quarter of the epochs (labels keep the full-run values)."""
        return 0.25 if self.quick else 1.0

    def epochs(self, full: int) -> int:
        return max(1, round(full * self.epoch_scale))

    def max_classes(self, role: str) -> int | None:
        """Quick runs learn a random subset of classes; full runs learn them all."""
        if not self.quick:
            return None
        return {MASSEY: 6, ASL: 4}.get(role)

    def describe(self) -> str:
        if not self.quick:
            return f"{self.runs} runs ({self.sweep_runs} for the costliest sweeps)"
        return f"quick: {self.runs} runs, a random subset of classes, epochs x{self.epoch_scale:g}"

    def strategy_params(self, params: dict[str, Any]) -> dict[str, Any]:
        """The paper's epochs (50 for the first task, 15 after) unless set, scaled for quick runs."""
        out = {"epochs_first": EPOCHS_FIRST, "epochs_incremental": EPOCHS_INCREMENTAL, **params}
        out["epochs_first"] = self.epochs(int(out["epochs_first"]))
        out["epochs_incremental"] = self.epochs(int(out["epochs_incremental"]))
        return out


@dataclass(frozen=True)
class DatasetInfo:
    """What variants need to know about a dataset before it is split."""

    role: str
    name: str
    num_classes: int


@dataclass(frozen=True)
class Variant:
    """One configuration of the protocol on one dataset, shown as one row or one curve."""

    label: str
    dataset: str  # a role: MASSEY or ASL
    config: ExperimentConfig
    paper: str | None = None  # the paper's figure for this row, as printed there
    note: str = ""

    @property
    def key(self) -> str:
        """Identity of the computation: same dataset and configuration, same key.

        Neither the label nor the number of runs counts: run r of a configuration is the same
        whatever the total (its seed is ``seed * 1000 + r``), so a 5-run variant reuses the first
        5 runs of a 10-run one.
        """
        config = self.config.model_dump(mode="json", exclude={"runs", "workers"})
        blob = json.dumps({"dataset": self.dataset, "config": config}, sort_keys=True)
        return hashlib.sha1(blob.encode()).hexdigest()[:16]


def learner(
    strategy: str,
    *,
    params: dict[str, Any] | None = None,
    features: str = DEFAULT_FEATURES,
    net: NetConfig | None = None,
    exemplars: int = 5,
) -> LearnerConfig:
    """A learner configured as HAGIL unless told otherwise (5 herding exemplars per class)."""
    return LearnerConfig(
        strategy=strategy,
        strategy_params=dict(params or {}),
        features=features,
        net=net or NetConfig(),
        memory=MemoryConfig(per_class=exemplars, selection="herding"),
    )


def incremental(s: Settings, role: str, lc: LearnerConfig, runs: int | None = None) -> ExperimentConfig:
    """The paper's class-incremental protocol: 2 classes, then one class per task, shuffled order."""
    params = s.strategy_params(lc.strategy_params)
    return ExperimentConfig(
        learner=lc.model_copy(update={"strategy_params": params}),
        split=SplitConfig(),
        first_classes=2,
        classes_per_task=1,
        runs=runs or s.runs,
        seed=s.seed,
        workers=s.workers,
        max_classes=s.max_classes(role),
    )


def non_incremental(
    s: Settings, info: DatasetInfo, lc: LearnerConfig, runs: int | None = None
) -> ExperimentConfig:
    """All classes in one task (plain supervised training), as the paper's feature and network tables."""
    params = s.strategy_params(lc.strategy_params)
    max_classes = s.max_classes(info.role)
    return ExperimentConfig(
        learner=lc.model_copy(update={"strategy_params": params}),
        split=SplitConfig(),
        first_classes=min(info.num_classes, max_classes or info.num_classes),
        classes_per_task=1,
        runs=runs or s.runs,
        seed=s.seed,
        workers=s.workers,
        max_classes=max_classes,
    )


@dataclass
class RenderContext:
    """What an experiment gets back to write its outputs."""

    settings: Settings
    out: Path
    results: dict[str, ExperimentResult]  # variant key -> every run made of that configuration
    measured: dict[str, Any] = field(default_factory=dict)
    command: str = ""
    date: str = ""
    machine: str = ""
    revision: str = ""
    _summaries: dict[tuple[str, int], dict[str, Any]] = field(default_factory=dict, repr=False)

    def result(self, v: Variant) -> dict[str, Any]:
        """Compact summary (see runner.compact_summary) of the variant's first ``config.runs`` runs."""
        from hagil_tools.reproduce.runner import compact_summary

        k = (v.key, v.config.runs)
        if k not in self._summaries:
            self._summaries[k] = compact_summary(self.results[v.key], v.config.runs)
        return self._summaries[k]

    def has(self, v: Variant) -> bool:
        return v.key in self.results


@dataclass
class ExperimentOutput:
    name: str
    title: str
    table_md: str
    files: list[Path]
    headline: str = ""


class Experiment:
    """One table or figure of the paper. Subclasses set the class attributes and override hooks."""

    name: ClassVar[str]
    title: ClassVar[str]
    paper_ref: ClassVar[str]
    roles: ClassVar[tuple[str, ...]] = (MASSEY,)

    def variants(self, s: Settings, info: dict[str, DatasetInfo]) -> list[Variant]:
        """Protocol configurations to run (the suite trains them in a shared process pool)."""
        return []

    def measure(
        self, s: Settings, paths: dict[str, Path], progress: Progress | None = None
    ) -> dict[str, Any]:
        """Direct measurements made in the main process (timings); runs before the pool starts."""
        return {}

    def steps(self, s: Settings) -> int:
        """Progress steps of ``measure``; 0 when the experiment measures nothing directly."""
        return 0

    def render(self, ctx: RenderContext, variants: list[Variant]) -> ExperimentOutput:
        raise NotImplementedError
