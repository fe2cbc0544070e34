"""`hagil experiment`: the paper's class-incremental protocol on any landmark `.npz`."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from tqdm import tqdm

from hagil_service.common.errors import InvalidInputError
from hagil_service.learning.data import load_dataset
from hagil_service.learning.learner import LearnerConfig
from hagil_service.learning.memory import MemoryConfig
from hagil_service.learning.nn import NetConfig
from hagil_service.learning.strategies.registry import strategy_class
from hagil_tools.experiments import ExperimentConfig, SplitConfig, run_experiment
from hagil_tools.experiments.runner import count_tasks


def parse_params(items: list[str]) -> dict[str, Any]:
    """``key=value`` pairs; values stay strings and the strategy's typed Params converts them."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise InvalidInputError(f"--param expects key=value, got {item!r}")
        out[key.strip().replace("-", "_")] = value.strip()
    return out


def int_list(text: str) -> list[int]:
    try:
        return [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None


def add_learner_arguments(p: argparse.ArgumentParser) -> None:
    """Options shared by every command that builds a learner (experiment, reproduce, bench)."""
    g = p.add_argument_group("learner")
    g.add_argument("--strategy", default="icarl", help="strategy plugin name (see `hagil strategies`)")
    g.add_argument("--param", action="append", default=[], metavar="KEY=VALUE", help="strategy parameter")
    g.add_argument("--features", default="AllEuclidean+WristDiff+AllDiff", help="'+'-joined representations")
    g.add_argument("--feature-dims", type=int, default=2, choices=(2, 3), help="2: x,y (paper); 3: x,y,z")
    g.add_argument("--normalization", default="none", choices=("none", "scale"), help="feature normalisation")
    g.add_argument("--hidden", type=int_list, default=None, help="hidden widths, e.g. 256,128")
    g.add_argument("--dropout", type=float, default=None, help="dropout probability (default 0.35)")
    g.add_argument("--no-batch-norm", action="store_true", help="disable batch norm")
    g.add_argument("--exemplars-per-class", type=int, default=5, help="exemplars kept per class")
    g.add_argument("--memory-total", type=int, default=None, help="fixed total exemplar budget instead")
    g.add_argument("--selection", default="herding", choices=("herding", "random"))
    g.add_argument("--epochs-first", type=int, default=None, help="epochs of the first task (default 50)")
    g.add_argument("--epochs-incremental", type=int, default=None, help="epochs of later tasks (default 15)")
    g.add_argument("--seed", type=int, default=0)


def learner_config(args: argparse.Namespace) -> LearnerConfig:
    params = parse_params(args.param)
    if args.epochs_first is not None:
        params["epochs_first"] = args.epochs_first
    if args.epochs_incremental is not None:
        params["epochs_incremental"] = args.epochs_incremental
    net: dict[str, Any] = {}
    if args.hidden:
        net["hidden"] = tuple(args.hidden)
    if args.dropout is not None:
        net["dropout"] = args.dropout
    if args.no_batch_norm:
        net["batch_norm"] = False
    memory = (
        MemoryConfig(per_class=None, total=args.memory_total, selection=args.selection)
        if args.memory_total
        else MemoryConfig(per_class=args.exemplars_per_class, selection=args.selection)
    )
    return LearnerConfig(
        strategy=args.strategy,
        strategy_params=params,
        features=args.features,
        feature_dims=args.feature_dims,
        feature_normalization=args.normalization,
        net=NetConfig(**net),
        memory=memory,
        seed=args.seed,
    )


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("experiment", help="run the class-incremental protocol on a landmark dataset")
    p.add_argument(
        "--dataset", required=True, type=Path, help="landmark .npz (or a folder holding landmarks.npz)"
    )
    add_learner_arguments(p)
    g = p.add_argument_group("protocol")
    g.add_argument("--first-classes", type=int, default=2)
    g.add_argument("--classes-per-task", type=int, default=1)
    g.add_argument(
        "--runs", type=int, default=10, help="runs, each with its own shuffled class order (default 10)"
    )
    g.add_argument("--workers", type=int, default=0, help="processes (0 = one per CPU)")
    g.add_argument("--max-classes", type=int, default=None, help="use a random subset of classes")
    g.add_argument("--test-subjects", type=int_list, default=None, help="subjects held out, e.g. 3,4")
    g.add_argument("--split", default=None, choices=("auto", "subjects", "frame-blocks", "random"))
    g.add_argument("--val-fraction", type=float, default=0.0, help="share of training kept for validation")
    p.add_argument("--json", type=Path, default=None, help="write the full report here")
    p.add_argument("--plot", type=Path, default=None, help="draw accuracy per task (mean, std band) to a PNG")
    p.add_argument(
        "--plot-with", type=Path, action="append", default=[], metavar="REPORT.json",
        help="earlier --json reports drawn on the same --plot axes and logged to the same --rerun file",
    )  # fmt: skip
    p.add_argument("--rerun", type=Path, default=None, help="log the runs to a Rerun recording (.rrd)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hagil_tools.plots import load_summaries

    others = load_summaries(args.plot_with)  # before the runs: a bad path fails fast
    data = load_dataset(args.dataset)
    split = SplitConfig(
        kind=args.split or ("subjects" if args.test_subjects else "auto"), val_fraction=args.val_fraction
    )
    if args.test_subjects:
        split = split.model_copy(update={"test_subjects": args.test_subjects})
    cfg = ExperimentConfig(
        learner=learner_config(args),
        split=split,
        first_classes=args.first_classes,
        classes_per_task=args.classes_per_task,
        runs=args.runs,
        seed=args.seed,
        workers=args.workers,
        max_classes=args.max_classes,
    )
    strategy_class(cfg.learner.strategy)  # fail fast on an unknown name
    total = cfg.runs * count_tasks(len(data.class_names), cfg)
    per_class = len(data) // max(1, len(data.class_names))
    noisy = f" ({per_class} per class: expect noisy figures)" if per_class < 50 else ""
    default = " (the default; --runs N to change)" if args.runs == 10 else ""
    print(  # said even with --quiet: how much work this is, and how far the figures can be trusted
        f"{cfg.runs} run(s){default}, each with its own shuffled class order, on {len(data)} samples "
        f"of {len(data.class_names)} classes{noisy}",
        file=sys.stderr,
    )
    with tqdm(
        total=total, desc=f"{cfg.learner.strategy} on {data.name}", unit="task", disable=args.quiet
    ) as bar:
        result = run_experiment(data, cfg, progress=bar.update)
    summary = result.summary()
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(summary, indent=2))
    fa, inc = summary["final_accuracy"], summary["incremental_train_seconds"]
    print(
        f"{summary['strategy']} on {summary['dataset']} ({summary['split']}, "
        f"{summary['num_classes']} classes, {summary['runs']} runs): "
        f"final accuracy {fa['mean']:.2f} +- {fa['std']:.2f} %, "
        f"forgetting {summary['final_forgetting']['mean']:.2f} points "
        f"({forgetting_words(summary['final_forgetting']['mean'])}), "
        f"median train time per incremental task {inc['median'] * 1000:.0f} ms, "
        f"wall {result.wall_seconds:.1f} s"
    )
    if args.plot:
        from hagil_tools.plots import accuracy_per_task_plot

        print(f"plot: {accuracy_per_task_plot([summary, *others], args.plot)}")
    if args.rerun:
        from hagil_service.observability.rerun_experiment import save_experiment

        path = save_experiment(args.rerun, [summary, *others])
        print(f"rerun recording: {path} (open with `rerun {path}`)")
    return 0


def forgetting_words(value: float) -> str:
    """Forgetting = an old task's best accuracy minus its final one, averaged over the old tasks."""
    if value < 0:
        return "negative: old classes ended more accurate than at their best before, no forgetting"
    return "mean drop of old classes from their best accuracy"
