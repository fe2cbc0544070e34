"""Entry point of the `hagil` console script.

Each command is a module of this package with ``register(subparsers)``; the module sets
``func`` on its parser, which receives the parsed arguments and returns an exit code. Only the
module of the command being run is imported (torch alone costs a second or two), except for
``--help`` without a command, which lists them all. Every (sub)command's parser records itself as
``args.parser``, so that a mistyped flag is answered with that command's usage.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from hagil_service import __version__
from hagil_service.common.errors import HagilError

COMMANDS = ("experiment", "bench", "extract", "serve", "registry", "client", "reproduce", "export")
ALIASES = {"strategies": "experiment"}  # commands registered by another command's module


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    from hagil_client.argparsing import HagilArgumentParser  # imports grpc: after quiet_native_libraries

    parser = HagilArgumentParser(prog="hagil", description="Continual learning of hand gestures (HAGIL).")
    parser.add_argument("--version", action="version", version=f"hagil-service {__version__}")
    parser.add_argument(
        "--verbose",
        action="store_true",
        help="show the native MediaPipe / LiteRT / XNNPACK log lines (hidden by default)",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    module = ALIASES.get(command or "", command)
    for name in [module] if module in COMMANDS else COMMANDS:
        importlib.import_module(f"hagil_service.cli.{name}").register(sub)
    _remember_parsers(parser)
    return parser


def _remember_parsers(parser: argparse.ArgumentParser) -> None:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in action.choices.values():
                child.set_defaults(parser=child)
                _remember_parsers(child)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    from hagil_service.landmarks.native_logs import quiet_native_libraries, wants_native_logs

    if not wants_native_logs(argv):
        quiet_native_libraries()  # before any command module imports grpc
    command = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(command)
    args, unknown = parser.parse_known_args(argv)
    args.argv = argv  # what a command that re-runs itself (serve --workers) passes on
    if unknown:  # a typo'd flag: answered by the command it was given to, not the top-level one
        command_parser = getattr(args, "parser", parser)
        if hasattr(command_parser, "unrecognized"):  # a HagilArgumentParser
            command_parser.unrecognized(unknown)
        command_parser.error(f"unrecognized arguments: {' '.join(unknown)}")
    if not args.verbose and str(getattr(args, "log_level", "") or "").upper() != "DEBUG":
        from hagil_service.landmarks.native_logs import filter_native_logs

        filter_native_logs()
    try:
        return int(args.func(args) or 0)
    except HagilError as exc:
        print(f"hagil {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
