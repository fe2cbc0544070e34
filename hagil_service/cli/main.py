"""Entry point of the `hagil` console script.

Each command is a module of this package with ``register(subparsers)``; the module sets
``func`` on its parser, which receives the parsed arguments and returns an exit code. Only the
module of the command being run is imported (torch alone costs a second or two), except for
``--help`` without a command, which lists them all. Every (sub)command's parser records itself as
``args.parser``, so that a mistyped flag is answered with that command's usage.

Other distributions add command groups through the ``hagil.cli_commands`` entry-point group: the
entry's name is the command, its value a module with ``register(subparsers)``. hagil-tools
(``tools/``: ``hagil bench``, ``hagil reproduce``, ``hagil experiment``) registers its commands this
way; the service never imports it. Without it those commands say how to install it (exit code 2).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.metadata
import sys
from collections.abc import Sequence

from hagil_service import __version__
from hagil_service.common.errors import HagilError

COMMANDS = ("strategies", "extract", "serve", "registry", "client", "export")
"""The service's own commands: modules of this package."""
ENTRY_POINTS = "hagil.cli_commands"
"""Entry-point group of the command groups other distributions add (name: command, value: module)."""
TOOLS_COMMANDS = ("experiment", "bench", "reproduce")
"""hagil-tools' commands (tools/pyproject.toml), named here only to say how to install them."""
TOOLS_INSTALL = "pip install -e tools/"
ORDER = ("experiment", "strategies", "bench", "extract", "serve", "registry", "client", "reproduce", "export")
"""The order `hagil --help` lists the commands in; commands of other plugins come after these."""


def plugin_commands() -> dict[str, importlib.metadata.EntryPoint]:
    """{command: entry point} of the installed ``hagil.cli_commands`` (the service's names win)."""
    found: dict[str, importlib.metadata.EntryPoint] = {}
    for ep in importlib.metadata.entry_points(group=ENTRY_POINTS):
        if ep.name not in COMMANDS:
            found.setdefault(ep.name, ep)
    return found


class MissingTools(Exception):
    """A hagil-tools command was asked for and hagil-tools is not installed."""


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
    plugins = plugin_commands()
    if command in COMMANDS or command in plugins:
        names = [command]
    elif command in TOOLS_COMMANDS:
        raise MissingTools(command)
    else:  # --help, or a mistyped command: list them all
        names = sorted([*COMMANDS, *plugins], key=lambda n: ORDER.index(n) if n in ORDER else len(ORDER))
        missing = [n for n in TOOLS_COMMANDS if n not in plugins]
        if missing:
            parser.epilog = (
                f"{', '.join(missing)}: in hagil-tools, which is not installed "
                f"(`{TOOLS_INSTALL}` from the repository root)"
            )
    loaded: set[str] = set()  # one module may register several commands
    for name in names:
        if name in COMMANDS:
            module = importlib.import_module(f"hagil_service.cli.{name}")
        else:
            module = plugins[name].load()
        if module.__name__ not in loaded:
            loaded.add(module.__name__)
            module.register(sub)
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
    try:
        parser = build_parser(command)
    except MissingTools:
        print(
            f"hagil {command}: this command is part of hagil-tools (the benchmarks and the paper's "
            f"reproduction), which is not installed.\nInstall it from the repository root with: "
            f"{TOOLS_INSTALL}  (bash scripts/install.sh installs it too)",
            file=sys.stderr,
        )
        return 2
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
