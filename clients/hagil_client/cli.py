"""`hagil client ...`: teach, query and manage a hagil server from the command line.

    hagil client [--target HOST:PORT] predict --image F [--image F2] | --landmarks F.npz
    hagil client add-class --name N --images DIR [--name N2 --images DIR2] | --images ROOT | --landmarks F.npz
    hagil client teach --name N --camera 0 | --video FILE
    hagil client evaluate --images ROOT | --landmarks F.npz
    hagil client models | versions | show | classes | rollback --version V | jobs | job ID
    hagil client update-class NAME --images DIR | remove-class NAME | rename-class OLD NEW
    hagil client merge-classes A B --into A/B | erase-subject S | delete-model MODEL --yes

Every command takes --model ID (default "default") and --json. With --json, accuracy figures are
percentages. ``ROOT`` folders hold one sub-folder of images per class (named after the class).
A mistake on the command line prints one line and exits 2; an error of the server prints its gRPC
status code and message and exits 1.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import socket
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path

import grpc

from hagil_client.argparsing import HagilArgumentParser
from hagil_client.auth import TOKEN_ENV, bearer, tls_credentials, token_from
from hagil_client.client import DEFAULT_MODEL, HagilClient
from hagil_client.commands.inputs import UsageError, positive_float
from hagil_client.errors import HagilRpcError, UnavailableError

# one module per group of subcommands in hagil_client.commands, each with register(command)
COMMAND_MODULES = ("predict", "train", "teach", "catalogue", "lifecycle")
CONNECT_SECONDS = 3.0
# protocol field names in server messages -> the flag the user typed
FLAGS = {
    "model_id": "--model",
    "base_model_id": "--base-model",
    "base_version": "--base-version",
    "holdout_fraction": "--holdout",
    "top_k": "--top-k",
    "version": "--version",
    "note": "--note",
    "classes": "--name",
    "images": "--image(s)",
    "max_forgetting_points": "--max-forgetting",
    "forgetting_rule": "--forgetting-rule",
    "validate_only": "--validate-only",
    "skip_unreadable": "--skip-unreadable",
    "confirm": "--yes",
}


# ----- parser ---------------------------------------------------------------------------------------
def _common(p: argparse.ArgumentParser, suppress: bool) -> None:
    d = argparse.SUPPRESS
    p.add_argument(
        "--target",
        default=d if suppress else None,
        help="HOST:PORT (default $HAGIL_TARGET or 127.0.0.1:50051)",
    )
    p.add_argument("--model", default=d if suppress else DEFAULT_MODEL, help="model id (default 'default')")
    p.add_argument(
        "--json", action="store_true", default=d if suppress else False, help="machine-readable output"
    )
    p.add_argument("--timeout", type=positive_float, default=d if suppress else None, help="seconds per call")
    p.add_argument(
        "--token-file",
        type=Path,
        default=d if suppress else None,
        help="file holding the bearer token (default: $HAGIL_TOKEN; never pass a token as an argument)",
    )
    p.add_argument(
        "--tls-ca", type=Path, default=d if suppress else None, help="use TLS, trusting this CA (PEM)"
    )
    p.add_argument("--tls-cert", type=Path, default=d if suppress else None, help="client cert (mTLS)")
    p.add_argument("--tls-key", type=Path, default=d if suppress else None, help="client key (mTLS)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    _common(parser, suppress=False)
    sub = parser.add_subparsers(dest="client_command", required=True, metavar="COMMAND")

    def command(
        name: str, fn: Callable[[HagilClient, argparse.Namespace], int], help: str
    ) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help.split(":")[0], description=help)
        _common(p, suppress=True)
        p.set_defaults(client_func=fn, parser=p)
        return p

    for name in COMMAND_MODULES:
        importlib.import_module(f"hagil_client.commands.{name}").register(command)
    parser.set_defaults(func=run)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "client", help="call a running hagil server", description=(__doc__ or "").split("\n\n")[0]
    )
    add_arguments(p)


# ----- running --------------------------------------------------------------------------------------
def reachable(channel: grpc.Channel, timeout: float) -> bool:
    """Whether the channel connects; False as soon as the first attempt fails (refused, no route)."""
    done = threading.Event()
    state: list[grpc.ChannelConnectivity] = []

    def seen(s: grpc.ChannelConnectivity) -> None:
        if s in (grpc.ChannelConnectivity.READY, grpc.ChannelConnectivity.TRANSIENT_FAILURE):
            state.append(s)
            done.set()

    channel.subscribe(seen, try_to_connect=True)
    try:
        done.wait(timeout)
    finally:
        channel.unsubscribe(seen)
    return bool(state) and state[0] == grpc.ChannelConnectivity.READY


def user_words(message: str) -> str:
    """``RollbackRequest.version must ...`` -> ``--version must ...``: the flag, not the proto field."""
    return re.sub(
        r"\b[A-Z]\w*(?:Request|Sample|Input)\.(\w+)",
        lambda m: FLAGS.get(m.group(1), "--" + m.group(1).replace("_", "-")),
        message,
    )


def unresolvable_host(target: str) -> str | None:
    """The host name of ``target`` ("HOST:PORT", "dns:///HOST:PORT") when it does not resolve."""
    if target.startswith(("ipv4:", "ipv6:", "unix:")):
        return None
    address = target.removeprefix("dns:///").removeprefix("dns:")
    host, _, port = address.rpartition(":")
    host = host.strip("[]")
    if not host:
        return None
    try:
        socket.getaddrinfo(host, port or None, type=socket.SOCK_STREAM)
    except socket.gaierror:
        return host
    except (UnicodeError, ValueError):
        return host
    return None


def unauthenticated_hint(args: argparse.Namespace) -> str:
    """What to do about UNAUTHENTICATED: where the token comes from, or where it came from."""
    if args.token_file is not None:
        return f"the token in {args.token_file} was refused: check the file, or use $HAGIL_TOKEN"
    if os.environ.get(TOKEN_ENV, "").strip():
        return f"the token in ${TOKEN_ENV} was refused: check it, or name a file with --token-file FILE"
    return f"this server needs a token: set ${TOKEN_ENV}, or name a file holding it with --token-file FILE"


def _client(args: argparse.Namespace) -> HagilClient:
    token = token_from(args.token_file)
    credentials = None
    if args.tls_ca or args.tls_cert:
        try:
            credentials = tls_credentials(args.tls_ca, args.tls_cert, args.tls_key)
        except (OSError, ValueError) as exc:
            raise UsageError(f"TLS: {exc}") from None
    return HagilClient(
        args.target,
        timeout=args.timeout or 30.0,
        credentials=credentials,
        metadata=bearer(token) if token else (),
    )


def run(args: argparse.Namespace) -> int:
    name = f"hagil client {args.client_command}"
    try:
        with _client(args) as client:
            if not reachable(client.channel, min(CONNECT_SECONDS, args.timeout or CONNECT_SECONDS)):
                host = unresolvable_host(client.target)
                if host is not None:
                    where = (
                        "--target"
                        if args.target
                        else "$HAGIL_TARGET"
                        if os.environ.get("HAGIL_TARGET")
                        else ""
                    )
                    raise UsageError(
                        f"{where or 'the target'} {client.target}: the name {host!r} does not resolve "
                        "(a typo? e.g. localhost or 127.0.0.1)"
                    )
                tls = " (and --tls-ca if it uses TLS)" if not args.tls_ca else ""
                raise UnavailableError(
                    f"cannot connect to {client.target}: start the server there with `hagil serve`, "
                    f"or point --target (or $HAGIL_TARGET) at it{tls}"
                )
            return int(args.client_func(client, args))
    except HagilRpcError as exc:
        hint = f"; {unauthenticated_hint(args)}" if exc.code == grpc.StatusCode.UNAUTHENTICATED else ""
        print(f"{name}: {exc.code.name}: {user_words(exc.details)}{hint}", file=sys.stderr)
        return 1
    except UsageError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        if isinstance(exc, BrokenPipeError):  # `... | head` closed the pipe: stop quietly, like cat
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            return 141
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"{name}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except ValueError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 2


def main(argv: Sequence[str] | None = None) -> int:
    parser = HagilArgumentParser(prog="hagil-client", description=(__doc__ or "").split("\n\n")[0])
    add_arguments(parser)
    args, unknown = parser.parse_known_args(argv)
    if unknown:
        getattr(args, "parser", parser).unrecognized(unknown)
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
