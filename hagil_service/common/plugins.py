"""Entry points of a plugin group, read once per ``sys.path``.

``importlib.metadata.entry_points`` scans every installed distribution (about 11 ms here), and the
service asks for a strategy on every version it loads: a replica following another's commits, a
cache miss. Distributions only change with ``sys.path`` (or an install, after which the service is
restarted), so the answer is kept per path.

``plugin_class`` and ``plugin_params`` are what the strategy and the landmark-backend registries
share: one plugin found by name and checked, its parameters validated into one INVALID_ARGUMENT.
"""

from __future__ import annotations

import sys
import threading
from importlib.metadata import EntryPoint, entry_points
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

from hagil_service.common.errors import InvalidInputError, NotFoundError

M = TypeVar("M", bound=BaseModel)

_cache: dict[tuple[str, tuple[str, ...]], tuple[EntryPoint, ...]] = {}
_lock = threading.Lock()


def group_entry_points(group: str) -> tuple[EntryPoint, ...]:
    key = (group, tuple(sys.path))
    with _lock:
        hit = _cache.get(key)
    if hit is None:
        hit = tuple(entry_points(group=group))
        with _lock:
            if len(_cache) > 64:  # sys.path changed many times (tests): start over
                _cache.clear()
            _cache[key] = hit
    return hit


def plugin_names(group: str) -> list[str]:
    return sorted({ep.name for ep in group_entry_points(group)})


def plugin_class(
    group: str,
    name: str,
    base: type,
    what: str,
    load_errors: tuple[type[Exception], ...] = (),
) -> type[Any]:
    """The ``base`` subclass entry point ``name`` of ``group`` names; NOT_FOUND (saying ``what``
    was asked for) where none is installed, where it is no such class, or where loading it raises
    one of ``load_errors``."""
    matches = [ep for ep in group_entry_points(group) if ep.name == name]
    if not matches:
        raise NotFoundError(f"unknown {what} {name!r}; installed: {', '.join(plugin_names(group)) or 'none'}")
    try:
        cls = matches[0].load()
    except load_errors as exc:
        raise NotFoundError(f"{what} {name!r} cannot be loaded ({matches[0].value}): {exc}") from None
    if not (isinstance(cls, type) and issubclass(cls, base)):
        raise NotFoundError(f"entry point {name!r} of {group} is not a {base.__name__} subclass")
    return cls


def plugin_params(model: type[M], params: dict[str, Any] | None, what: str, name: str) -> M:
    """``params`` validated into the plugin's ``model``; one INVALID_ARGUMENT naming every problem."""
    try:
        return model(**(params or {}))
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in e['loc']) or 'params'}: {e['msg']}" for e in exc.errors()
        )
        raise InvalidInputError(f"bad parameters for {what} {name!r}: {problems}") from None
