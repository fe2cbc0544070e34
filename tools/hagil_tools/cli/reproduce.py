"""`hagil reproduce`: run the paper's experiments on the shipped data and write tables and figures."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from hagil_service.common.errors import InvalidInputError
from hagil_tools.reproduce import DEFAULT_DATASETS_DIR, EXPERIMENTS, Settings, run_suite
from hagil_tools.reproduce.base import DATASET_DIRS

QUICK_OUT = Path("build/reproduce-quick")
FULL_OUT = Path("docs/results")


def _dataset_override(text: str) -> tuple[str, Path]:
    role, sep, path = text.partition("=")
    if not sep or role not in DATASET_DIRS:
        raise argparse.ArgumentTypeError(
            f"expected ROLE=PATH with ROLE one of {', '.join(DATASET_DIRS)}, got {text!r}"
        )
    return role, Path(path)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "reproduce",
        help="reproduce the paper's tables and figures (JSON, markdown, PNG)",
        description="Runs the paper's experiments on the shipped real data. Roles: "
        + ", ".join(f"{r} = {d}" for r, d in DATASET_DIRS.items())
        + ". Experiments: "
        + ", ".join(EXPERIMENTS)
        + ".",
    )
    p.add_argument(
        "--only", nargs="+", choices=list(EXPERIMENTS), metavar="NAME", help="run only these experiments"
    )
    p.add_argument(
        "--runs",
        type=int,
        default=None,
        help="runs (shuffled class orders) per table configuration; 10, or 2 with --quick",
    )
    p.add_argument(
        "--sweep-runs",
        type=int,
        default=None,
        help="runs of the costliest sweeps (exemplars, asl, incremental architecture); 5, at most --runs",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="smoke test: 2 runs, 6 Massey / 4 ASL classes, a quarter of the epochs",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help=f"output folder (default {FULL_OUT}, or {QUICK_OUT} with --quick)",
    )
    p.add_argument(
        "--datasets-dir", type=Path, default=DEFAULT_DATASETS_DIR, help="folder holding the datasets"
    )
    p.add_argument(
        "--dataset",
        action="append",
        type=_dataset_override,
        default=[],
        metavar="ROLE=PATH",
        help="use another dataset for a role",
    )
    p.add_argument("--workers", type=int, default=0, help="processes (0 = one per CPU)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--resume", action="store_true", help="reuse runs already made, kept in OUT/.cache")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    for name in ("runs", "sweep_runs"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            raise InvalidInputError(f"--{name.replace('_', '-')} must be at least 1")
    settings = Settings.make(
        quick=args.quick, runs=args.runs, sweep_runs=args.sweep_runs, workers=args.workers, seed=args.seed
    )
    out = args.out or (QUICK_OUT if args.quick else FULL_OUT)
    command = (
        "hagil " + " ".join(shlex.quote(a) for a in sys.argv[1:])
        if sys.argv[1:2] == ["reproduce"]
        else "hagil reproduce"
    )
    result = run_suite(
        settings,
        only=args.only,
        datasets_dir=args.datasets_dir,
        overrides=dict(args.dataset),
        out=out,
        command=command,
        resume=args.resume,
        show_progress=not args.quiet,
    )
    for o in result.outputs:
        print(f"{o.name}: {o.headline}" if o.headline else o.name)
    print(f"wrote {out}/ in {result.wall_seconds / 60:.1f} min")
    return 0
