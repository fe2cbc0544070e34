"""The reproduction suite: which experiments exist, and running a selection of them end to end."""

from __future__ import annotations

import json
import os
import platform
import resource
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm

from hagil_service.common.errors import InvalidInputError
from hagil_service.learning.data import LandmarkDataset, load_dataset
from hagil_tools.experiments.runner import ExperimentResult
from hagil_tools.reproduce.ablations import Ablation, Architecture, Features, Regularisation
from hagil_tools.reproduce.base import (
    DATASET_DIRS,
    PHOTOS,
    DatasetInfo,
    Experiment,
    ExperimentOutput,
    RenderContext,
    Settings,
)
from hagil_tools.reproduce.confusion import ConfusionAnalysis
from hagil_tools.reproduce.fingerprint import learning_code_fingerprint
from hagil_tools.reproduce.runner import (
    planned_runs,
    result_from_json,
    result_to_json,
    run_variants,
    total_tasks,
    write_json,
)
from hagil_tools.reproduce.sweeps import AslAlphabet, Epochs, Exemplars
from hagil_tools.reproduce.timing import ExecutionTimes

EXPERIMENTS: dict[str, type[Experiment]] = {
    cls.name: cls
    for cls in (
        Features,
        ConfusionAnalysis,
        Regularisation,
        Architecture,
        Exemplars,
        Epochs,
        Ablation,
        AslAlphabet,
        ExecutionTimes,
    )
}
DEFAULT_DATASETS_DIR = Path(__file__).resolve().parents[3].parent / "shared" / "datasets"
CACHE_DIR = ".cache"


def machine_description() -> str:
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{os.cpu_count()}-core CPU ({model}), torch {torch.__version__.split('+')[0]}"


def code_revision() -> str:
    """``git describe --always --dirty`` of the checkout, or 'unknown' outside git."""
    try:
        proc = subprocess.run(
            ["git", "describe", "--always", "--dirty"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return proc.stdout.strip() or "unknown"


def dataset_paths(datasets_dir: Path, overrides: dict[str, Path] | None = None) -> dict[str, Path]:
    paths = {role: datasets_dir / name for role, name in DATASET_DIRS.items()}
    paths.update(overrides or {})
    return paths


@dataclass
class SuiteResult:
    outputs: list[ExperimentOutput]
    wall_seconds: float
    out: Path
    summary: dict[str, Any] = field(default_factory=dict)


def run_suite(
    settings: Settings,
    only: list[str] | None = None,
    datasets_dir: Path = DEFAULT_DATASETS_DIR,
    overrides: dict[str, Path] | None = None,
    out: Path = Path("docs/results"),
    command: str = "hagil reproduce",
    resume: bool = False,
    show_progress: bool = True,
) -> SuiteResult:
    """Run the selected experiments (all by default) and write their JSON, markdown and figures to ``out``."""
    start = time.perf_counter()
    names = only or list(EXPERIMENTS)
    unknown = [n for n in names if n not in EXPERIMENTS]
    if unknown:
        raise InvalidInputError(
            f"unknown experiment(s) {', '.join(unknown)}; known: {', '.join(EXPERIMENTS)}"
        )
    experiments = [EXPERIMENTS[n]() for n in EXPERIMENTS if n in names]
    paths = dataset_paths(datasets_dir, overrides)
    out.mkdir(parents=True, exist_ok=True)

    roles = {r for e in experiments for r in e.roles if r != PHOTOS}
    datasets: dict[str, LandmarkDataset] = {}
    for role in sorted(roles):
        if not paths[role].exists():
            raise InvalidInputError(
                f"dataset for {role!r} not found at {paths[role]} (see --datasets-dir, --dataset)"
            )
        datasets[role] = load_dataset(paths[role])
    info = {r: DatasetInfo(r, d.name, len(d.class_names)) for r, d in datasets.items()}
    variants = {e.name: e.variants(settings, info) for e in experiments}

    measured: dict[str, dict[str, Any]] = {}
    for e in experiments:
        if e.steps(settings):
            with tqdm(total=e.steps(settings), desc=e.name, unit="step", disable=not show_progress) as bar:
                measured[e.name] = e.measure(settings, paths, bar.update)

    cache = out / CACHE_DIR / learning_code_fingerprint()  # runs of other code are never reused
    all_variants = [v for vs in variants.values() for v in vs]
    done: dict[str, ExperimentResult] = {}
    if resume:
        for key in {v.key for v in all_variants}:
            f = cache / f"{key}.json"
            if f.exists():
                done[key] = result_from_json(json.loads(f.read_text()))

    def save(key: str, result: ExperimentResult) -> None:
        write_json(cache / f"{key}.json", result_to_json(result))

    planned = planned_runs(all_variants, done)
    configs = sum(1 for runs in planned.values() if runs)
    jobs = sum(len(runs) for runs in planned.values())
    load_before = os.getloadavg()[1]
    cpu_before = resource.getrusage(resource.RUSAGE_CHILDREN)
    with tqdm(
        total=total_tasks(all_variants, datasets, done),
        desc=f"{configs} configurations, {jobs} runs",
        unit="task",
        disable=not show_progress or not jobs,
        smoothing=0.05,
    ) as bar:
        results = run_variants(all_variants, datasets, settings.workers, bar.update, done=done, on_run=save)
    cpu_after = resource.getrusage(resource.RUSAGE_CHILDREN)
    worker_cpu = (cpu_after.ru_utime + cpu_after.ru_stime) - (cpu_before.ru_utime + cpu_before.ru_stime)

    date = time.strftime("%Y-%m-%d %H:%M %Z")
    machine = machine_description()
    revision = code_revision()
    outputs = []
    for e in experiments:
        ctx = RenderContext(
            settings, out, results, measured.get(e.name, {}), command, date, machine, revision=revision
        )
        outputs.append(e.render(ctx, variants[e.name]))
    wall = time.perf_counter() - start
    summary = {
        "command": command,
        "date": date,
        "machine": machine,
        "code": revision,
        "quick": settings.quick,
        "runs": settings.runs,
        "wall_seconds": round(wall, 1),
        "sweep_runs": settings.sweep_runs,
        "distinct_configurations": len({v.key for v in all_variants}),
        "runs_made": jobs,
        "worker_cpu_seconds": round(worker_cpu, 1),
        "load_average_5min": {"start": round(load_before, 2), "end": round(os.getloadavg()[1], 2)},
        "experiments": {o.name: {"title": o.title, "headline": o.headline} for o in outputs},
    }
    if only:  # a partial run updates the suite's summary instead of replacing it
        summary = merged_summary(out / "suite.json", summary)
    write_json(out / "suite.json", summary)
    parts = [out / f"{name}.md" for name in EXPERIMENTS]
    (out / "tables.md").write_text("\n".join(p.read_text() for p in parts if p.exists()))
    return SuiteResult(outputs, wall, out, summary)


def merged_summary(path: Path, new: dict[str, Any]) -> dict[str, Any]:
    """The previous suite summary with the experiments just run replaced, and a log of partial runs."""
    if not path.exists():
        return new
    try:
        old = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return new
    experiments = {**old.get("experiments", {}), **new["experiments"]}
    order = [n for n in EXPERIMENTS if n in experiments]
    partial = [*old.get("partial_runs", []), {k: v for k, v in new.items() if k != "experiments"}]
    return {
        **old,
        "experiments": {n: experiments[n] for n in order},
        "partial_runs": partial,
    }
