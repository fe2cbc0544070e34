"""Entry point of the `hagil` console script.

Each command is a module of this package with ``register(subparsers)``; the module sets
``func`` on its parser, which receives the parsed arguments and returns an exit code.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from hagil_service import __version__
from hagil_service.errors import HagilError

COMMANDS = ("experiment", "bench", "extract", "serve", "registry", "client", "reproduce")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hagil", description="Continual learning of hand gestures (HAGIL).")
    parser.add_argument("--version", action="version", version=f"hagil-service {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"hagil_service.cli.{name}").register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except HagilError as exc:
        print(f"hagil {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
