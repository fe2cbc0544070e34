"""Finds strategies by entry point (group ``hagil.strategies``); the core knows no names."""

from __future__ import annotations

from typing import Any

from pydantic import ValidationError

from hagil_service.common.errors import InvalidInputError, NotFoundError
from hagil_service.common.plugins import group_entry_points
from hagil_service.learning.strategies.base import Strategy

STRATEGY_GROUP = "hagil.strategies"


def available_strategies() -> list[str]:
    return sorted({ep.name for ep in group_entry_points(STRATEGY_GROUP)})


def strategy_class(name: str) -> type[Strategy]:
    matches = [ep for ep in group_entry_points(STRATEGY_GROUP) if ep.name == name]
    if not matches:
        raise NotFoundError(
            f"unknown strategy {name!r}; installed: {', '.join(available_strategies()) or 'none'}"
        )
    cls = matches[0].load()
    if not (isinstance(cls, type) and issubclass(cls, Strategy)):
        raise NotFoundError(f"entry point {name!r} of {STRATEGY_GROUP} is not a Strategy subclass")
    return cls


def load_strategy(name: str, params: dict[str, Any] | None = None) -> Strategy:
    """Instantiate strategy ``name``; ``params`` values may be strings ("15", "true")."""
    cls = strategy_class(name)
    try:
        parsed = cls.Params(**(params or {}))
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in e['loc']) or 'params'}: {e['msg']}" for e in exc.errors()
        )
        raise InvalidInputError(f"bad parameters for strategy {name!r}: {problems}") from None
    return cls(parsed)
