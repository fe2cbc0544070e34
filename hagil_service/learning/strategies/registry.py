"""Finds strategies by entry point (group ``hagil.strategies``); the core knows no names."""

from __future__ import annotations

from typing import Any

from hagil_service.common.plugins import plugin_class, plugin_names, plugin_params
from hagil_service.learning.strategies.base import Strategy

STRATEGY_GROUP = "hagil.strategies"


def available_strategies() -> list[str]:
    return plugin_names(STRATEGY_GROUP)


def strategy_class(name: str) -> type[Strategy]:
    return plugin_class(STRATEGY_GROUP, name, Strategy, "strategy")


def load_strategy(name: str, params: dict[str, Any] | None = None) -> Strategy:
    """Instantiate strategy ``name``; ``params`` values may be strings ("15", "true")."""
    cls = strategy_class(name)
    return cls(plugin_params(cls.Params, params, "strategy", name))
