"""Lifecycle benchmark: remove, update, merge classes and the forgetting gate, on real Massey data.

One protocol for all figures (the issue's): teach from people 1-3, update from person 4, test on
person 5. Each run learns the 36 classes incrementally with iCaRL (2 first, then 1 a task, in a
shuffled order) and then measures, on that model:
- remove: time of RemoveClass of one class (learner op and serialising the new version), and
  after removing 5 random classes, accuracy on the other 31 vs a model taught those 31 from
  scratch in the same order;
- update: for a few random classes, UpdateClass with person 4's samples of it; that class's
  accuracy on person 5 before/after, and how much the other classes' accuracy moved;
- merge: final accuracy before and after merging the identical ASL pairs 0/o, 2/v, 6/w;
- gate: every ordinary increment of the run and three harmful ones (an old class's samples
  taught under a new name) scored by the forgetting gate at ``--gate`` points, on held-out
  samples as the service keeps them (20% of each class's taught samples, not trained on), with
  both rules (``hagil_service.training.gate``: ``mean`` and ``class``). Ordinary increments
  that teach the identical twin of a class the model knows (0/o, 2/v, 6/w: the same hand shape)
  are counted apart too: for the model they are the harmful case.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hagil_service.learning.data import LandmarkDataset, load_dataset
from hagil_service.learning.learner import IncrementalLearner, LearnerConfig
from hagil_service.learning.openset.calibration import split_holdout
from hagil_service.lifecycle.operations import merge_classes, remove_class, update_class
from hagil_service.training.gate import ForgettingReport, forgetting

DEFAULT_DATASET = Path(__file__).resolve().parents[3].parent / "shared/datasets/massey_asl_mediapipe"
PAIRS = (("0", "o"), ("2", "v"), ("6", "w"))
HOLDOUT = 0.2  # the service's default holdout_fraction


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--dataset", type=Path, default=DEFAULT_DATASET)
    p.add_argument("--runs", type=int, default=10, help="runs, each with its own class order (issue: 10)")
    p.add_argument("--first-run", type=int, default=0, help="seed of the first run (others: fresh runs)")
    p.add_argument("--workers", type=int, default=1, help="processes (the machine may be shared)")
    p.add_argument("--updates", type=int, default=4, help="classes updated per run")
    p.add_argument("--gate", type=float, default=5.0, help="max_forgetting_points of the gate")
    p.add_argument("--epochs-scale", type=float, default=1.0, help="<1 for a quick look (not for figures)")
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--plot", type=Path, default=None, help="PNG of the per-run figures")


def _accuracy(learner: IncrementalLearner, lms: np.ndarray, names: list[str]) -> float:
    if not len(names):
        return float("nan")
    return float((np.asarray(learner.predict(lms).names) == np.asarray(names)).mean() * 100)


def _subset(data: LandmarkDataset, subjects: list[int]) -> tuple[np.ndarray, list[str]]:
    mask = np.isin(data.subjects, subjects)
    return data.landmarks[mask], [data.class_names[c] for c in data.labels[mask]]


def _teach(
    cfg: LearnerConfig, train: dict[str, np.ndarray], order: list[str], seed: int
) -> IncrementalLearner:
    learner = IncrementalLearner(cfg.model_copy(update={"seed": seed}))
    learner.learn({c: train[c] for c in order[:2]})
    for c in order[2:]:
        learner.learn({c: train[c]})
    return learner


def _gate_record(rep: ForgettingReport) -> dict[str, Any]:
    """An increment's gate figures: per old class [name, held-out samples, right before, right after,
    taken by the new class], enough to apply either rule at any points later (``_report``)."""
    rows = [
        [c, n, round(rep.before[c] * n), round(rep.after[c] * n), rep.taken[c]]
        for c, n in rep.samples.items()
    ]
    return {
        "drop": rep.drop_points,
        "worst": rep.worst_drop_points,
        "increment": list(rep.increment),
        "classes": rows,
    }


def _report(record: dict[str, Any]) -> ForgettingReport:
    rows = record["classes"]
    return ForgettingReport(
        {c: kb / n for c, n, kb, _, _ in rows},
        {c: ka / n for c, n, _, ka, _ in rows},
        None,
        {c: n for c, n, *_ in rows},
        {c: k for c, *_, k in rows},
        tuple(record["increment"]),
    )


def one_run(data: LandmarkDataset, cfg: LearnerConfig, run: int, updates: int, gate: float) -> dict[str, Any]:
    torch.set_num_threads(1)
    rng = np.random.default_rng(1000 + run)
    names = list(data.class_names)
    train_lm, train_y = _subset(data, [1, 2, 3])
    # As the service does: a share of each class's taught samples is held out for the gate.
    train, held = split_holdout(
        {c: train_lm[np.asarray(train_y) == c] for c in names}, HOLDOUT, np.random.default_rng(run)
    )
    held_lm = np.concatenate([held[c] for c in names])
    held_y = [c for c in names for _ in range(len(held[c]))]
    upd_lm, upd_y = _subset(data, [4])
    test_lm, test_y = _subset(data, [5])
    test_arr = np.asarray(test_y)
    order = [names[i] for i in rng.permutation(len(names))]

    # learn the 36 classes, gating every ordinary increment; three harmful increments on the way
    learner = IncrementalLearner(cfg.model_copy(update={"seed": run}))
    learner.learn({c: train[c] for c in order[:2]})
    ordinary, harmful = [], []
    harm_at = set(rng.choice(np.arange(4, len(order)), 3, replace=False).tolist())
    partner = {a: b for a, b in PAIRS} | {b: a for a, b in PAIRS}
    for t, c in enumerate(order[2:], start=2):
        if t in harm_at:
            victim = order[int(rng.integers(t))]
            bad = learner.clone()
            bad.learn({f"{victim}-again": train[victim]})
            harmful.append(_gate_record(forgetting(learner, bad, held_lm, held_y, gate)))
        before = learner.clone()
        learner.learn({c: train[c]})
        record = _gate_record(forgetting(before, learner, held_lm, held_y, gate))
        record["pair"] = partner.get(c) in order[:t]  # the identical twin of a class it knows
        ordinary.append(record)
    full_acc = _accuracy(learner, test_lm, test_y)

    # remove: timing of one class, then 5 random classes vs taught from scratch
    victim = order[int(rng.integers(len(order)))]
    remove_times = []
    for _ in range(5):
        twin = learner.clone()
        t0 = time.perf_counter()
        remove_class(twin, victim)
        t1 = time.perf_counter()
        twin.to_bytes()
        remove_times.append((t1 - t0, time.perf_counter() - t0))
    gone = rng.choice(order, 5, replace=False).tolist()
    removed = learner.clone()
    for c in gone:
        remove_class(removed, c)
    kept = [c for c in order if c not in gone]
    mask = ~np.isin(test_arr, gone)
    kept_lm, kept_y = test_lm[mask], list(test_arr[mask])
    acc_removed = _accuracy(removed, kept_lm, kept_y)
    scratch = _teach(cfg, train, kept, run)
    acc_scratch = _accuracy(scratch, kept_lm, kept_y)

    # update: person 4's samples of a class; person 5's accuracy on it and on the others
    upd_arr = np.asarray(upd_y)
    upd = []
    # the use case: a class the model gets wrong for a new person (here: below 100% on person 5)
    called = np.asarray(learner.predict(test_lm).names)
    wrong = [c for c in order if (called[test_arr == c] != c).any()]
    right = [c for c in order if c not in wrong]
    picks = rng.permutation(wrong).tolist()[:updates]
    picks += rng.permutation(right).tolist()[: updates - len(picks)]
    for c in picks:
        twin = learner.clone()
        own, rest = test_arr == c, test_arr != c
        b_own, b_rest = (
            _accuracy(twin, test_lm[own], list(test_arr[own])),
            _accuracy(twin, test_lm[rest], list(test_arr[rest])),
        )
        update_class(twin, c, upd_lm[upd_arr == c], subjects=["4"] * int((upd_arr == c).sum()))
        a_own, a_rest = (
            _accuracy(twin, test_lm[own], list(test_arr[own])),
            _accuracy(twin, test_lm[rest], list(test_arr[rest])),
        )
        upd.append(
            {"class": c, "own_before": b_own, "own_after": a_own, "rest_before": b_rest, "rest_after": a_rest}
        )

    # merge the identical pairs: accuracy with the pair's labels joined, before and after
    merged_names = {a: f"{a}/{b}" for a, b in PAIRS} | {b: f"{a}/{b}" for a, b in PAIRS}
    joined_truth = [merged_names.get(y, y) for y in test_y]
    before_pred = [merged_names.get(p, p) for p in learner.predict(test_lm).names]
    acc_before_merge = float((np.asarray(test_y) == np.asarray(learner.predict(test_lm).names)).mean() * 100)
    acc_joined_labels = float((np.asarray(before_pred) == np.asarray(joined_truth)).mean() * 100)
    merged = learner.clone()
    merge_times = []
    for a, b in PAIRS:
        t0 = time.perf_counter()
        merge_classes(merged, [a, b], f"{a}/{b}")
        merge_times.append(time.perf_counter() - t0)
    acc_merged = _accuracy(merged, test_lm, joined_truth)
    return {
        "run": run,
        "full_accuracy": full_acc,
        "remove_seconds": [r[0] for r in remove_times],
        "remove_with_serialise_seconds": [r[1] for r in remove_times],
        "removed_classes": gone,
        "accuracy_after_removing_5": acc_removed,
        "accuracy_scratch_31": acc_scratch,
        "updates": upd,
        "update_picks_wrong_on_person_5": len([c for c in picks if c in wrong]),
        "merge_seconds": merge_times,
        "accuracy_before_merge": acc_before_merge,
        "accuracy_before_merge_pairs_counted_right": acc_joined_labels,
        "accuracy_after_merge": acc_merged,
        "gate_ordinary": ordinary,
        "gate_harmful": harmful,
    }


def summarize(runs: list[dict[str, Any]], points: float) -> dict[str, Any]:
    def mean(xs: list[float]) -> float:
        return float(np.mean(xs)) if xs else float("nan")

    upd = [u for r in runs for u in r["updates"]]
    ordinary_rec = [g for r in runs for g in r["gate_ordinary"]]
    harmful_rec = [g for r in runs for g in r["gate_harmful"]]
    ordinary = [g["drop"] for g in ordinary_rec]
    harmful = [g["drop"] for g in harmful_rec]
    ordinary_worst = [g["worst"] for g in ordinary_rec]
    harmful_worst = [g["worst"] for g in harmful_rec]
    ordinary_rep = [(_report(g), g["pair"]) for g in ordinary_rec]
    harmful_rep = [_report(g) for g in harmful_rec]

    def gate(rule: str, points: float) -> dict[str, float]:
        """Shares refused (harmful) and passed (ordinary; apart: the identical-pair increments)."""
        return {
            "harmful_refused_share": mean([float(not r.passes(rule, points)) for r in harmful_rep]),
            "ordinary_passed_share": mean([float(r.passes(rule, points)) for r, _ in ordinary_rep]),
            "ordinary_passed_share_without_pairs": mean(
                [float(r.passes(rule, points)) for r, pair in ordinary_rep if not pair]
            ),
            "pair_increments_refused_share": mean(
                [float(not r.passes(rule, points)) for r, pair in ordinary_rep if pair]
            ),
        }

    remove_ms = [1000 * s for r in runs for s in r["remove_seconds"]]
    return {
        "runs": len(runs),
        "full_36_accuracy": mean([r["full_accuracy"] for r in runs]),
        "remove_one_ms_median": float(np.median(remove_ms)),
        "remove_one_ms_max": float(np.max(remove_ms)),
        "remove_one_with_serialise_ms_median": float(
            np.median([1000 * s for r in runs for s in r["remove_with_serialise_seconds"]])
        ),
        "accuracy_31_after_removing_5": mean([r["accuracy_after_removing_5"] for r in runs]),
        "accuracy_31_taught_from_scratch": mean([r["accuracy_scratch_31"] for r in runs]),
        "remove_minus_scratch_points": mean(
            [r["accuracy_after_removing_5"] - r["accuracy_scratch_31"] for r in runs]
        ),
        "update_classes": len(upd),
        "update_own_before": mean([u["own_before"] for u in upd]),
        "update_own_after": mean([u["own_after"] for u in upd]),
        "update_others_moved_points": mean([u["rest_after"] - u["rest_before"] for u in upd]),
        "update_others_moved_abs_points": mean([abs(u["rest_after"] - u["rest_before"]) for u in upd]),
        "merge_ms_median": float(np.median([1000 * s for r in runs for s in r["merge_seconds"]])),
        "accuracy_before_merge": mean([r["accuracy_before_merge"] for r in runs]),
        "accuracy_after_merge": mean([r["accuracy_after_merge"] for r in runs]),
        "merge_lift_points": mean([r["accuracy_after_merge"] - r["accuracy_before_merge"] for r in runs]),
        "accuracy_before_merge_pairs_counted_right": mean(
            [r["accuracy_before_merge_pairs_counted_right"] for r in runs]
        ),
        "gate_points": points,
        "gate_harmful_increments": len(harmful),
        "gate_ordinary_increments": len(ordinary),
        "gate_pair_increments": sum(pair for _, pair in ordinary_rep),
        **{f"gate_class_rule_{k}": v for k, v in gate("class", points).items()},
        **{f"gate_mean_rule_{k}": v for k, v in gate("mean", points).items()},
        **{f"gate_class_rule_at_{p:g}_{k}": v for p in (3, 10) for k, v in gate("class", p).items()},
        "gate_harmful_drop_points_mean": mean(harmful),
        "gate_ordinary_drop_points_mean": mean(ordinary),
        "gate_harmful_taken_share_of_victim_mean": mean(
            [max(r.taken[c] / r.samples[c] for c in r.samples) for r in harmful_rep]
        ),
        "gate_ordinary_taken_share_worst_mean": mean(
            [max((r.taken[c] / r.samples[c] for c in r.samples), default=0.0) for r, _ in ordinary_rep]
        ),
        "worst_class_gate_harmful_refused_share": mean([float(w > points) for w in harmful_worst]),
        "worst_class_gate_ordinary_passed_share": mean([float(w <= points) for w in ordinary_worst]),
        "worst_class_drop_harmful_mean": mean(harmful_worst),
        "worst_class_drop_ordinary_mean": mean(ordinary_worst),
        **{
            f"worst_class_gate_{w}_harmful_refused_share": mean([float(x > w) for x in harmful_worst])
            for w in (20, 30, 40)
        },
        **{
            f"worst_class_gate_{w}_ordinary_passed_share": mean([float(x <= w) for x in ordinary_worst])
            for w in (20, 30, 40)
        },
    }


def _plot(runs: list[dict[str, Any]], path: Path, points: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(13, 3.8))
    r = np.arange(len(runs))
    ax[0].bar(r - 0.2, [x["accuracy_after_removing_5"] for x in runs], 0.4, label="36 taught, 5 removed")
    ax[0].bar(r + 0.2, [x["accuracy_scratch_31"] for x in runs], 0.4, label="31 taught from scratch")
    ax[0].set(title="accuracy on the remaining 31 (person 5)", xlabel="run", ylabel="%")
    ax[0].legend(fontsize=7)
    ax[1].bar(r - 0.2, [x["accuracy_before_merge"] for x in runs], 0.4, label="36 classes")
    ax[1].bar(r + 0.2, [x["accuracy_after_merge"] for x in runs], 0.4, label="0/o, 2/v, 6/w merged")
    ax[1].set(title="merge: final accuracy (person 5)", xlabel="run", ylabel="%")
    ax[1].legend(fontsize=7)

    def bound(g: dict[str, Any]) -> float:  # what the class rule compares with the gate
        rep = _report(g)
        return 100 * max((rep.taken_bound(c) for c in rep.samples), default=0.0)

    groups = {
        "ordinary": [bound(g) for x in runs for g in x["gate_ordinary"] if not g["pair"]],
        "twin of a known class (0/o, 2/v, 6/w)": [
            bound(g) for x in runs for g in x["gate_ordinary"] if g["pair"]
        ],
        "harmful": [bound(g) for x in runs for g in x["gate_harmful"]],
    }
    ax[2].hist(list(groups.values()), bins=np.linspace(0, 60, 31), label=list(groups), log=True)
    ax[2].axvline(points, color="k", linestyle="--", linewidth=1, label=f"gate {points:g} points")
    ax[2].set(
        title="gate (class rule): most-taken old class",
        xlabel="share taken by the new class, lower bound (%)",
        ylabel="increments",
    )
    ax[2].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def run(args: argparse.Namespace) -> None:
    from hagil_tools.cli.bench import emit

    data = load_dataset(args.dataset)
    params = {
        "epochs_first": max(1, round(50 * args.epochs_scale)),
        "epochs_incremental": max(1, round(15 * args.epochs_scale)),
    }
    cfg = LearnerConfig(strategy="icarl", strategy_params=params)
    start = time.perf_counter()
    if args.workers <= 1:
        runs = []
        for r in range(args.first_run, args.first_run + args.runs):
            runs.append(one_run(data, cfg, r, args.updates, args.gate))
            done = f"run {r + 1 - args.first_run}/{args.runs} done"
            print(f"{done} ({time.perf_counter() - start:.0f} s)", flush=True)
    else:
        ctx = mp.get_context("spawn")
        with ProcessPoolExecutor(args.workers, mp_context=ctx) as pool:
            futures = [
                pool.submit(one_run, data, cfg, r, args.updates, args.gate)
                for r in range(args.first_run, args.first_run + args.runs)
            ]
            runs = [f.result() for f in futures]
    results = summarize(runs, args.gate)
    results["wall_seconds"] = time.perf_counter() - start
    results["note"] = "iCaRL, Massey: taught from people 1-3, update from 4, test on 5; shared machine"
    if args.json:
        import json

        # the summary readable, the per-run records (every increment's per-class counts) compact
        summary = json.dumps(results, indent=2)
        args.json.write_text(
            f'{{\n"summary": {summary},\n"runs": {json.dumps(runs, separators=(",", ":"))}\n}}\n'
        )
    emit(results, None)
    if args.plot:
        _plot(runs, args.plot, args.gate)
        print(f"plot: {args.plot}")


__all__ = ["add_arguments", "one_run", "run", "summarize"]
