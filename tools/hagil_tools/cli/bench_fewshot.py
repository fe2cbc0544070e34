"""Few-shot benchmark: the user's regime, a handful of photos of 1-2 people, tested on everyone else.

For each data set and cell (teaching people x vocabulary size x photos per class), each run draws
the photos, teaches them to the service's learner exactly as AddClass does for a new model with the
default settings ("hagil"), to any ``--variant`` of those settings, and to two baselines (cosine to
the raw features' class means; Kazuhito00's keypoint MLP), then tests all of them on the same hands
of the other people: closed-set top-1, at the calibrated threshold the known hands accepted (and
accepted and right) and the unknown hands rejected, the known-ness AUROC, and the top-1 drop on the
same hands mirrored, rotated (+-45 deg) and scaled (0.5-2x).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm

from hagil_service.cli.argtypes import int_at_least, positive_int
from hagil_service.common.errors import InvalidInputError
from hagil_tools.bench.fewshot import (
    EMBEDDINGS,
    build_methods,
    embedding_for,
    grid,
    parse_variant,
    run_dataset,
    service_settings,
)
from hagil_tools.bench.fewshot_methods import KeypointMLPBaseline, NearestMeanBaseline, ServiceMethod
from hagil_tools.bench.fewshot_report import plot, table, target_lines
from hagil_tools.bench.fewshot_splits import load

DATASETS_DIR = Path(__file__).resolve().parents[3].parent / "shared/datasets"
CACHE = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "hagil" / "embeddings"
DATASETS = ("massey_asl_mediapipe", "borisgraudt_asl_letters", "kazuhito00_keypoints")
SHOTS, VOCAB, PEOPLE = (1, 3, 5, 10, 20), (2, 3, 5, 10, None), (1, 2)
BASELINES = (NearestMeanBaseline.name, KeypointMLPBaseline.name)
"""The baselines' method names; every other method is the service's learner (targets are checked for it)."""
QUICK_SHOTS, QUICK_VOCAB, QUICK_PEOPLE, QUICK_RUNS = (1, 5), (3, None), (1,), 2


def _ints(text: str) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers >= 1, got {text!r}")
    return values


def _vocab(text: str) -> tuple[int | None, ...]:
    out: list[int | None] = []
    for v in (v.strip() for v in text.split(",") if v.strip()):
        if v == "all":
            out.append(None)
        elif v.isdigit() and int(v) >= 2:
            out.append(int(v))
        else:
            raise argparse.ArgumentTypeError(f"expected sizes >= 2 or 'all', comma-separated, got {text!r}")
    if not out:
        raise argparse.ArgumentTypeError("expected at least one vocabulary size")
    return tuple(out)


def _variant(text: str) -> Any:
    try:
        variant = parse_variant(text)
        service_settings(variant.overrides)  # checked again with --config once all options are read
    except (ValueError, InvalidInputError) as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return variant


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--datasets",
        default=",".join(DATASETS),
        help=f"comma-separated names under {DATASETS_DIR} or paths to landmark .npz files",
    )
    p.add_argument("--shots", type=_ints, default=None, help="photos per class (default 1,3,5,10,20)")
    p.add_argument("--vocab", type=_vocab, default=None, help="vocabulary sizes (default 2,3,5,10,all)")
    p.add_argument("--people", type=_ints, default=None, help="teaching people (default 1,2)")
    p.add_argument("--runs", type=positive_int, default=None, help="runs per cell (default 5)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--quick", action="store_true", help="a small grid: shots 1,5, vocabulary 3,all, 1 person, 2 runs"
    )
    p.add_argument(
        "--variant",
        type=_variant,
        action="append",
        default=[],
        metavar="NAME:key=value,...",
        help="also the service's learner with these ModelSettings fields (dotted keys nest; "
        "holdout_fraction goes to training), e.g. noinv:feature_invariance=none; repeatable",
    )
    p.add_argument(
        "--mlp-epochs",
        type=int_at_least(1),
        default=1000,
        help="epochs of the keypoint MLP baseline (Kazuhito00: 1000, with early stopping)",
    )
    p.add_argument(
        "--plot", type=Path, default=None, metavar="FILE.png", help="top-1 and acceptance against shots"
    )
    p.add_argument("--plot-vocab", default="5", help="vocabulary size the plot shows (default 5)")
    p.add_argument("--markdown", action="store_true", help="print the tables as markdown")
    p.add_argument(
        "--config",
        type=Path,
        default=None,
        help="the service's config file whose model settings 'hagil' learns with (default: $HAGIL_CONFIG, "
        "the HAGIL_ environment, the defaults: what `hagil serve` reads)",
    )
    p.add_argument(
        "--embeddings",
        choices=EMBEDDINGS,
        default="held-out",
        help="hand-v1 on a data set it was pretrained on: 'held-out' (default) pretrains its recipe "
        "without that set first (about 20 s, then cached), 'shipped' uses the shipped weights "
        "(optimistic there)",
    )
    p.add_argument(
        "--embedding-cache", type=Path, default=CACHE, help=f"where held-out embeddings are kept ({CACHE})"
    )
    p.add_argument("--json", type=Path, default=None)
    p.add_argument(
        "--from-json",
        type=Path,
        nargs="+",
        default=None,
        metavar="FILE",
        help="run nothing: print the tables (and --plot) of earlier runs' --json files, data sets in order",
    )


def _dataset_path(name: str) -> Path:
    p = Path(name)
    return p if p.suffix == ".npz" or p.is_dir() else DATASETS_DIR / name


def _described(method: Any) -> dict[str, Any]:
    """What a method learns with: the service's learner config, hold-out share and open-set settings."""
    if isinstance(method, ServiceMethod):
        return {
            "learner": method.config,
            "holdout_fraction": method.settings.training.holdout_fraction,
            "open_set": method.open_set.model_dump(),
        }
    out: dict[str, Any] = {"holdout_fraction": method.fraction, "open_set": method.open_set.model_dump()}
    if isinstance(method, KeypointMLPBaseline):
        out["epochs"] = method.epochs
    return out


def _replay(args: argparse.Namespace) -> int:
    results: list[dict[str, Any]] = []
    names: list[str] = []
    for path in args.from_json:
        try:
            saved = json.loads(path.read_text())
            results += saved["datasets"]
            names = names or saved["methods"]
        except (OSError, ValueError, KeyError) as exc:
            raise InvalidInputError(f"--from-json {path}: not a bench fewshot report ({exc})") from None
        if saved["methods"] != names:
            raise InvalidInputError(
                f"--from-json {path}: methods {saved['methods']}, the first file's {names}"
            )
        print(f"{saved.get('command', '')} ({saved.get('seconds', 0):.0f} s)")
    _print(results, names, args.markdown)
    if args.plot:
        plot(results, names, args.plot, _plot_vocab(args.plot_vocab))
    return 0


def _print(results: list[dict[str, Any]], names: list[str], markdown: bool) -> None:
    """The tables, then issue 21's targets for the service's learner and each variant."""
    baselines = [n for n in BASELINES if n in names]
    for res in results:
        print(table(res, names, markdown=markdown) + "\n")
    for res in results:
        for name in (n for n in names if n not in BASELINES):
            print("\n".join(target_lines(res, name, baselines)))


def _plot_vocab(text: str) -> int | str:
    return int(text) if text.isdigit() else text


def run(args: argparse.Namespace) -> int:
    if args.from_json:
        return _replay(args)
    torch.set_num_threads(1)  # the service's training.torch_threads
    q = args.quick
    shots: tuple[int, ...] = args.shots or (QUICK_SHOTS if q else SHOTS)
    vocab: tuple[int | None, ...] = args.vocab or (QUICK_VOCAB if q else VOCAB)
    people: tuple[int, ...] = args.people or (QUICK_PEOPLE if q else PEOPLE)
    runs: int = args.runs or (QUICK_RUNS if q else 5)
    cells = grid(shots, vocab, people)
    sets = [load(_dataset_path(n.strip())) for n in args.datasets.split(",") if n.strip()]
    methods = build_methods(args.variant, args.mlp_epochs, args.config)
    names = [m.name for m in methods]
    settings = {m.name: _described(m) for m in methods}
    for name, desc in settings.items():
        print(f"{name}: {json.dumps(desc)}", file=sys.stderr)
    t0 = time.perf_counter()
    results: list[dict[str, Any]] = []
    out: dict[str, Any] = {
        "command": "hagil " + " ".join(getattr(args, "argv", []) or sys.argv[1:]),
        "seed": args.seed,
        "runs": runs,
        "shots": list(shots),
        "vocab": [v or "all" for v in vocab],
        "people": list(people),
        "methods": names,
        "variants": {v.name: v.overrides for v in args.variant},
        "settings": settings,
        "mlp_epochs": args.mlp_epochs,
        "units": "shares of hands in %, drops in points of top-1, AUROC in 0-1",
        "machine": f"{platform.machine()}, {torch.get_num_threads()} torch thread(s)",
        "datasets": results,
    }
    with tqdm(total=len(sets) * len(cells) * runs, desc="few-shot", unit="run", file=sys.stderr) as bar:
        for fd in sets:
            bar.set_postfix_str(fd.name)
            t1 = time.perf_counter()
            with embedding_for(fd.name, args.embeddings, DATASETS_DIR, args.embedding_cache) as embedding:
                results.append(run_dataset(fd, cells, methods, runs, args.seed, bar.update))
            results[-1]["embedding"] = embedding
            results[-1]["seconds"] = time.perf_counter() - t1
            out["seconds"] = time.perf_counter() - t0
            out["complete"] = len(results) == len(sets)
            if args.json:  # after each data set: a long run stopped midway keeps what it measured
                args.json.parent.mkdir(parents=True, exist_ok=True)
                args.json.write_text(json.dumps(out, indent=1))
    _print(results, names, args.markdown)
    print(
        f"{len(results)} data set(s), {len(cells)} cells, {runs} runs, {len(names)} methods: "
        f"{out['seconds']:.0f} s"
    )
    if args.plot:
        out["plot"] = str(plot(results, names, args.plot, _plot_vocab(args.plot_vocab)))
        if args.json:
            args.json.write_text(json.dumps(out, indent=1))
    return 0
