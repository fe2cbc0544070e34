"""`hagil bench core|backend|service`: speed figures for this machine (run on demand, not in tests)."""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from pathlib import Path

SUITES = {
    "core": "hagil_tools.bench.core",
    "backend": "hagil_tools.cli.bench_backend",
    "service": "hagil_tools.cli.bench_service",
    "load": "hagil_tools.cli.bench_load",
    "lifecycle": "hagil_tools.bench.lifecycle",
    "openset": "hagil_tools.cli.bench_openset",
    "fewshot": "hagil_tools.cli.bench_fewshot",
    "export": "hagil_tools.cli.bench_export",
    "abuse": "hagil_tools.cli.bench_abuse",
    "cluster": "hagil_tools.cli.bench_cluster",
}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="benchmarks: medians and side-by-side ratios on this machine")
    suites = p.add_subparsers(dest="suite", required=True, metavar="SUITE")
    for name, module in SUITES.items():
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name != module:
                raise
            continue
        sp = suites.add_parser(name, help=(mod.__doc__ or "").strip().splitlines()[0])
        mod.add_arguments(sp)
        sp.set_defaults(func=mod.run)


def emit(results: dict, json_path: Path | None) -> None:
    """Print figures as aligned lines and optionally write them as JSON."""
    width = max(len(k) for k in results)
    for key, value in results.items():
        shown = f"{value:.4g}" if isinstance(value, float) else value
        print(f"{key:<{width}}  {shown}")
    if json_path:
        json_path.write_text(json.dumps(results, indent=2))
    sys.stdout.flush()
