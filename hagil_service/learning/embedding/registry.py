"""Finds embeddings by entry point (group ``hagil.embeddings``), plus the ones this package ships.

An entry point names a zero-argument callable that returns an ``Embedding``. The shipped ones are
also listed here directly, so a source checkout whose installed metadata predates them still finds
them; an installed entry point of the same name wins.
"""

from __future__ import annotations

import importlib
import threading
from collections.abc import Callable

from hagil_service.common.errors import InvalidInputError, NotFoundError
from hagil_service.common.plugins import group_entry_points
from hagil_service.learning.embedding.base import Embedding

EMBEDDING_GROUP = "hagil.embeddings"
SHIPPED = {"hand-v1": "hagil_service.learning.embedding.shipped:hand_v1"}
_cache: dict[str, Embedding] = {}
_lock = threading.Lock()


def _factories() -> dict[str, str | Callable[[], Embedding]]:
    found: dict[str, str | Callable[[], Embedding]] = dict(SHIPPED)
    for ep in group_entry_points(EMBEDDING_GROUP):
        found[ep.name] = ep.value
    return found


def available_embeddings() -> list[str]:
    return sorted(_factories())


def register_embedding(emb: Embedding) -> None:
    """Make an in-process embedding loadable by its name (benchmarks of embeddings trained on the fly)."""
    with _lock:
        _cache[emb.name] = emb


def load_embedding(name: str) -> Embedding:
    """The embedding called ``name`` (loaded once per process; the weights are read-only)."""
    with _lock:
        hit = _cache.get(name)
    if hit is not None:
        return hit
    factory = _factories().get(name)
    if factory is None:
        raise NotFoundError(f"unknown embedding {name!r}; installed: {', '.join(available_embeddings())}")
    if isinstance(factory, str):
        module, _, attr = factory.partition(":")
        factory = getattr(importlib.import_module(module), attr)
    emb = factory()
    if not isinstance(emb, Embedding):
        raise InvalidInputError(f"entry point {name!r} of {EMBEDDING_GROUP} did not return an Embedding")
    with _lock:
        _cache[name] = emb
    return emb
