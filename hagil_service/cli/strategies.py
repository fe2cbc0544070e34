"""`hagil strategies`: the installed strategy plugins and their parameters."""

from __future__ import annotations

import argparse
import sys
import types
import typing
from typing import Any, Literal

from hagil_service.learning.strategies import available_strategies
from hagil_service.learning.strategies.registry import strategy_class


def register(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser("strategies", help="list installed strategies and their parameters")
    s.set_defaults(func=list_strategies)


def type_words(annotation: Any) -> str:
    """``Literal['bce', 'kd']`` -> ``one of 'bce', 'kd'``; ``int | None`` -> ``int or None``."""
    args = typing.get_args(annotation)
    if typing.get_origin(annotation) is Literal:
        return "one of " + ", ".join(repr(a) for a in args)
    if args and typing.get_origin(annotation) in (typing.Union, types.UnionType):
        return " or ".join(type_words(a) for a in args)
    return "None" if annotation is type(None) else getattr(annotation, "__name__", str(annotation))


def list_strategies(args: argparse.Namespace) -> int:
    for name in available_strategies():
        cls = strategy_class(name)
        doc = (cls.__doc__ or "").strip().splitlines()[0] if cls.__doc__ else ""
        print(f"{name}: {doc}")
        fields = cls.Params.model_fields
        for p in cls.describe_params():
            kind = type_words(fields[p["name"]].annotation) if p["name"] in fields else p["type"]
            print(f"    {p['name']} ({kind}, default {p['default']!r}): {p['description']}")
    sys.stdout.flush()
    return 0
