"""Runs the class-incremental protocol over several shuffled class orders, in parallel processes."""

from __future__ import annotations

import multiprocessing as mp
import os
import queue as queue_mod
import time
import warnings
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field

from hagil_service.learning.data import LandmarkDataset
from hagil_service.learning.learner import IncrementalLearner, LearnerConfig
from hagil_tools.experiments.metrics import summarize_matrix, task_metrics
from hagil_tools.experiments.protocol import Split, SplitConfig, make_split, make_tasks


class ExperimentConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    learner: LearnerConfig = Field(default_factory=LearnerConfig)
    split: SplitConfig = Field(default_factory=SplitConfig)
    first_classes: int = Field(2, ge=1, description="classes in the first task (paper: 2)")
    classes_per_task: int = Field(1, ge=1, description="classes in each later task (paper: 1)")
    runs: int = Field(10, ge=1, description="runs, each with its own shuffled class order (paper: 10)")
    seed: int = 0
    workers: int = Field(0, ge=0, description="processes; 0 = one per CPU, capped at runs")
    max_classes: int | None = Field(None, ge=2, description="use only this many classes (quick runs)")


@dataclass
class RunResult:
    run: int
    class_order: list[str]
    acc_matrix: list[list[float]]  # a[t][k], nan above the diagonal
    old_accuracy: list[float]
    new_accuracy: list[float]
    train_seconds: list[float]
    val_accuracy: float | None = None  # pooled accuracy on the validation split after the last task


@dataclass
class ExperimentResult:
    config: dict[str, Any]
    dataset: str
    split: str
    num_classes: int
    runs: list[RunResult] = field(default_factory=list)
    wall_seconds: float = 0.0

    def summary(self) -> dict[str, Any]:
        """The JSON report: means and stds over runs, as the paper's tables and figures give."""
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # nan cells above the diagonal
            return json_safe(self._summary())

    def _summary(self) -> dict[str, Any]:
        mats = np.array([r.acc_matrix for r in self.runs], dtype=float)
        per_run = [summarize_matrix(m) for m in mats]
        avg = np.array([s["accuracy_per_task"] for s in per_run])
        final = avg[:, -1]
        train = np.array([r.train_seconds for r in self.runs])

        def stats(a: np.ndarray) -> dict[str, Any]:
            return {"mean": np.nanmean(a, axis=0).tolist(), "std": np.nanstd(a, axis=0).tolist()}

        return {
            "strategy": self.config["learner"]["strategy"],
            "strategy_params": self.config["learner"]["strategy_params"],
            "features": self.config["learner"]["features"],
            "dataset": self.dataset,
            "split": self.split,
            "runs": len(self.runs),
            "num_classes": self.num_classes,
            "num_tasks": mats.shape[1],
            "final_accuracy": {"mean": float(final.mean()), "std": float(final.std())},
            "accuracy_per_task": stats(avg),
            "old_class_accuracy": stats(np.array([r.old_accuracy for r in self.runs])),
            "new_class_accuracy": stats(np.array([r.new_accuracy for r in self.runs])),
            "final_forgetting": {
                "mean": float(np.mean([s["final_forgetting"] for s in per_run])),
                "std": float(np.std([s["final_forgetting"] for s in per_run])),
            },
            "acc_matrix": np.nanmean(mats, axis=0).tolist() if len(self.runs) else [],
            "final_val_accuracy": (
                {"mean": float(np.mean(vals)), "std": float(np.std(vals))}
                if (vals := [r.val_accuracy for r in self.runs if r.val_accuracy is not None])
                else None
            ),
            "first_task_train_seconds": {"median": float(np.median(train[:, 0]))},
            "incremental_train_seconds": {
                "median": float(np.median(train[:, 1:])) if train.shape[1] > 1 else 0.0,
                "mean": float(np.mean(train[:, 1:])) if train.shape[1] > 1 else 0.0,
            },
            "wall_seconds": self.wall_seconds,
            "config": self.config,
            "per_run": [asdict(r) for r in self.runs],
        }


def json_safe(obj: Any) -> Any:
    """NaN (cells not defined yet, e.g. old-class accuracy at t = 0) becomes null in JSON."""
    if isinstance(obj, float):
        return None if obj != obj else obj
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    return obj


def run_single(
    split: Split, cfg: ExperimentConfig, run: int, on_task: Callable[[], None] | None = None
) -> RunResult:
    """One run: shuffle the class order, learn task after task, test on all classes seen."""
    rng = np.random.default_rng(cfg.seed * 1000 + run)
    classes = sorted(np.unique(split.train.labels).tolist())
    if cfg.max_classes is not None:
        classes = sorted(rng.permutation(classes)[: cfg.max_classes].tolist())
    tasks = [
        [classes[i] for i in t]
        for t in make_tasks(len(classes), cfg.first_classes, cfg.classes_per_task, rng)
    ]
    learner = IncrementalLearner(cfg.learner.model_copy(update={"seed": cfg.seed * 1000 + run}))
    name_to_idx = {n: i for i, n in enumerate(split.train.class_names)}
    t_count = len(tasks)
    acc = np.full((t_count, t_count), np.nan)
    old, new, seconds = [], [], []
    test = split.test
    for t, task in enumerate(tasks):
        report = learner.learn(split.train.by_class(task))
        seconds.append(report.train_seconds)
        seen = [c for tt in tasks[: t + 1] for c in tt]
        mask = np.isin(test.labels, seen)
        pred_names = learner.predict(test.landmarks[mask]).names
        pred = np.array([name_to_idx[n] for n in pred_names])
        m = task_metrics(test.labels[mask], pred, tasks[: t + 1])
        acc[t, : t + 1] = m.per_task
        old.append(m.old)
        new.append(m.new)
        if on_task is not None:
            on_task()
    order = [split.train.class_names[c] for t in tasks for c in t]
    val_acc = None
    if split.val is not None and len(split.val):
        vmask = np.isin(split.val.labels, classes)
        vpred = np.array([name_to_idx[n] for n in learner.predict(split.val.landmarks[vmask]).names])
        val_acc = float((vpred == split.val.labels[vmask]).mean() * 100)
    return RunResult(run, order, acc.tolist(), old, new, seconds, val_acc)


_progress_queue: Any = None


def _init_worker(q: Any) -> None:
    global _progress_queue
    _progress_queue = q
    torch.set_num_threads(1)


def _worker(split: Split, cfg: ExperimentConfig, run: int) -> RunResult:
    return run_single(split, cfg, run, on_task=lambda: _progress_queue.put(1))


def count_tasks(num_classes: int, cfg: ExperimentConfig) -> int:
    n = min(num_classes, cfg.max_classes or num_classes)
    return 1 + -(-(n - cfg.first_classes) // cfg.classes_per_task)


def run_experiment(
    data: LandmarkDataset, cfg: ExperimentConfig, progress: Callable[[int], None] | None = None
) -> ExperimentResult:
    """All runs of one configuration; ``progress(n)`` is called as n more tasks finish."""
    start = time.perf_counter()
    split = make_split(data, cfg.split, cfg.seed)
    num_classes = len(np.unique(split.train.labels))
    result = ExperimentResult(
        cfg.model_dump(mode="json"),
        data.name,
        split.description,
        min(num_classes, cfg.max_classes or num_classes),
    )
    workers = cfg.workers or (os.cpu_count() or 1)
    workers = max(1, min(workers, cfg.runs))
    if workers == 1:
        for run in range(cfg.runs):
            result.runs.append(
                run_single(split, cfg, run, on_task=(lambda: progress(1)) if progress else None)
            )
    else:
        ctx = mp.get_context("spawn")
        q = ctx.Manager().Queue()
        with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker, initargs=(q,)) as pool:
            futures = [pool.submit(_worker, split, cfg, run) for run in range(cfg.runs)]
            while not all(f.done() for f in futures):
                try:
                    q.get(timeout=0.2)
                    if progress:
                        progress(1)
                except queue_mod.Empty:
                    pass
            while not q.empty():
                q.get()
                if progress:
                    progress(1)
            result.runs = [f.result() for f in futures]
    result.wall_seconds = time.perf_counter() - start
    return result
