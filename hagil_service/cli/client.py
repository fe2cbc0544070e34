"""`hagil client`: the command-line client, which lives in the ``hagil_client`` package."""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    from hagil_client.cli import register as register_client

    register_client(subparsers)
