"""Runs the distinct variants of all selected experiments in one shared process pool.

One pool for the whole suite instead of one per configuration: processes start once, and runs
of every configuration are scheduled longest-first so neither core idles while the other
finishes a slow Joint run. Each job is one run (one shuffled class order) of one variant.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import queue as queue_mod
import time
import warnings
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hagil_service.learning.data import LandmarkDataset
from hagil_tools.experiments import Split, make_split, run_single, summarize_matrix
from hagil_tools.experiments.runner import ExperimentResult, RunResult, count_tasks, json_safe
from hagil_tools.reproduce.base import Progress, Variant

_queue: Any = None


def _init_worker(q: Any) -> None:
    global _queue
    _queue = q
    torch.set_num_threads(1)


def _job(key: str, split: Split, variant: Variant, run: int) -> tuple[str, RunResult, float]:
    start = time.perf_counter()
    result = run_single(split, variant.config, run, on_task=lambda: _queue.put(1))
    return key, result, time.perf_counter() - start


def estimated_cost(v: Variant, split: Split) -> float:
    """Rough sample-epochs of one run, to start the slowest runs first."""
    n = len(split.train)
    classes = len(np.unique(split.train.labels))
    cfg = v.config
    per_class = n / classes
    total = min(classes, cfg.max_classes or classes)
    params = cfg.learner.strategy_params
    e_first, e_inc = float(params.get("epochs_first", 50)), float(params.get("epochs_incremental", 15))
    cost = cfg.first_classes * per_class * e_first
    exemplars = cfg.learner.memory.per_class or 5
    if params.get("from_scratch") in (True, "true", "True", "1"):
        e_inc = e_first  # Joint from scratch trains each task like the first
    for seen in range(cfg.first_classes + cfg.classes_per_task, total + 1, cfg.classes_per_task):
        if cfg.learner.strategy == "joint":
            cost += seen * per_class * e_inc
        else:
            cost += (cfg.classes_per_task * per_class + (seen - cfg.classes_per_task) * exemplars) * e_inc
    return cost


def _split_key(v: Variant) -> str:
    return f"{v.dataset}:{v.config.split.model_dump_json()}:{v.config.seed}"


def planned_runs(
    variants: list[Variant], done: dict[str, ExperimentResult] | None = None
) -> dict[str, list[int]]:
    """Per distinct configuration, the run indices still to make (the most any variant asks for)."""
    need: dict[str, int] = {}
    for v in variants:
        need[v.key] = max(need.get(v.key, 0), v.config.runs)
    have = {k: {r.run for r in res.runs} for k, res in (done or {}).items()}
    return {k: [r for r in range(n) if r not in have.get(k, set())] for k, n in need.items()}


def total_tasks(
    variants: list[Variant],
    datasets: dict[str, LandmarkDataset],
    done: dict[str, ExperimentResult] | None = None,
) -> int:
    first = {v.key: v for v in variants}
    todo = planned_runs(variants, done)
    return sum(
        len(runs) * count_tasks(len(datasets[first[k].dataset].class_names), first[k].config)
        for k, runs in todo.items()
    )


def run_variants(
    variants: list[Variant],
    datasets: dict[str, LandmarkDataset],
    workers: int = 0,
    progress: Progress | None = None,
    done: dict[str, ExperimentResult] | None = None,
    on_run: Callable[[str, ExperimentResult], None] | None = None,
) -> dict[str, ExperimentResult]:
    """Every run each distinct configuration needs, by variant key; ``done`` holds runs made before.

    ``on_run(key, result)`` is called after each run with the configuration's runs so far.
    """
    unique: dict[str, Variant] = {}
    for v in variants:
        unique.setdefault(v.key, v)
    todo = planned_runs(variants, done)
    splits: dict[str, Split] = {}
    results: dict[str, ExperimentResult] = {}
    jobs: list[tuple[float, str, int]] = []
    for key, v in unique.items():
        sk = _split_key(v)
        if sk not in splits:
            splits[sk] = make_split(datasets[v.dataset], v.config.split, v.config.seed)
        split = splits[sk]
        num_classes = len(np.unique(split.train.labels))
        prior = (done or {}).get(key)
        results[key] = ExperimentResult(
            v.config.model_dump(mode="json"),
            datasets[v.dataset].name,
            split.description,
            min(num_classes, v.config.max_classes or num_classes),
            runs=list(prior.runs) if prior else [],
            wall_seconds=prior.wall_seconds if prior else 0.0,
        )
        cost = estimated_cost(v, split)
        jobs += [(cost, key, run) for run in todo[key]]
    jobs.sort(key=lambda j: -j[0])

    def finish(key: str, run: RunResult, took: float) -> None:
        res = results[key]
        res.runs.append(run)
        res.runs.sort(key=lambda r: r.run)
        res.wall_seconds += took
        if on_run is not None:  # after every run, so an interrupted suite loses at most the runs in flight
            on_run(key, res)

    workers = workers or (os.cpu_count() or 1)
    workers = max(1, min(workers, len(jobs)))
    if not jobs:
        return results
    if workers == 1:
        torch_threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            for _, key, run in jobs:
                start = time.perf_counter()
                tick = (lambda: progress(1)) if progress else None
                r = run_single(splits[_split_key(unique[key])], unique[key].config, run, on_task=tick)
                finish(key, r, time.perf_counter() - start)
        finally:
            torch.set_num_threads(torch_threads)
        return results

    ctx = mp.get_context("spawn")
    with ctx.Manager() as manager:
        q = manager.Queue()
        with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker, initargs=(q,)) as pool:
            futures: list[Future[tuple[str, RunResult, float]]] = [
                pool.submit(_job, key, splits[_split_key(unique[key])], unique[key], run)
                for _, key, run in jobs
            ]
            remaining = set(futures)
            while remaining:
                _drain(q, progress, timeout=0.2)
                for f in [f for f in remaining if f.done()]:
                    remaining.discard(f)
                    finish(*f.result())
            _drain(q, progress, timeout=0.0)
    return results


def _drain(q: Any, progress: Progress | None, timeout: float) -> None:
    try:
        q.get(timeout=timeout) if timeout else q.get_nowait()
        if progress:
            progress(1)
        while True:
            q.get_nowait()
            if progress:
                progress(1)
    except queue_mod.Empty:
        pass


def _round(obj: Any, digits: int = 3) -> Any:
    if isinstance(obj, float):
        return round(obj, digits)
    if isinstance(obj, dict):
        return {k: _round(v, digits) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_round(v, digits) for v in obj]
    return obj


def first_runs(result: ExperimentResult, runs: int) -> ExperimentResult:
    """The same configuration as if it had been run ``runs`` times (runs 0 .. runs-1)."""
    chosen = [r for r in result.runs if r.run < runs]
    if len(chosen) < runs:
        raise ValueError(f"{runs} runs asked, {len(chosen)} made")
    config = {**result.config, "runs": runs}
    share = len(chosen) / max(1, len(result.runs))
    return ExperimentResult(
        config, result.dataset, result.split, result.num_classes, chosen, result.wall_seconds * share
    )


def compact_summary(result: ExperimentResult, runs: int | None = None) -> dict[str, Any]:
    """The runner's summary without per-run matrices, plus per-run figures and the average over tasks.

    ``average_incremental_accuracy`` is the mean over tasks of A_t (the area under the curve),
    computed per run; the paper's ablation table most likely reports this quantity.
    """
    if runs is not None:
        result = first_runs(result, runs)
    summary = result.summary()
    per_run = summary.pop("per_run")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        curves = [
            summarize_matrix(np.array(r["acc_matrix"], dtype=float))["accuracy_per_task"] for r in per_run
        ]
    curves_arr = np.array(curves, dtype=float)
    avg_inc = curves_arr.mean(axis=1)
    mean_curve = curves_arr.mean(axis=0)
    summary["average_incremental_accuracy"] = {"mean": float(avg_inc.mean()), "std": float(avg_inc.std())}
    summary["std_over_tasks"] = float(mean_curve.std())
    summary["per_run_final_accuracy"] = [float(c[-1]) for c in curves]
    summary["per_run_average_incremental_accuracy"] = [float(a) for a in avg_inc]
    summary["class_orders"] = [r["class_order"] for r in per_run]
    summary["per_run_seconds"] = [float(sum(r["train_seconds"])) for r in per_run]
    summary["compute_seconds"] = summary.pop("wall_seconds")
    return _round(summary)


def result_to_json(result: ExperimentResult) -> dict[str, Any]:
    """Everything, per-run matrices included, for the resume cache (NaN as null)."""
    return json_safe(asdict(result))


def result_from_json(data: dict[str, Any]) -> ExperimentResult:
    """Inverse of :func:`result_to_json` (null cells of the matrices become NaN again)."""
    runs = []
    for r in data["runs"]:
        acc = np.array(r["acc_matrix"], dtype=float).tolist()
        old = np.array(r["old_accuracy"], dtype=float).tolist()
        runs.append(RunResult(**{**r, "acc_matrix": acc, "old_accuracy": old}))
    return ExperimentResult(**{**data, "runs": runs})


def write_json(path: Path, obj: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj, indent=1, allow_nan=False) + "\n")
