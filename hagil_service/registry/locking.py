"""The model's write lock: one writer of a model's versions at a time, across processes.

Two cross-process locks guard a model (both ``Catalogue.model_lock``: an flock beside the SQLite file,
a PostgreSQL advisory lock):

- the **job lock** (key: the model id), held by a job for its whole run (service/journal.py), so one
  trainer per model; a rollback does not wait for it (a rollback during training aborts that
  training's commit instead, by the commit's expected current version);
- the **write lock** (key: ``<model id>@write``; ``@`` is not allowed in model ids), held by every
  writer of the model's versions while it reads what it changes and writes: commit, rollback,
  import, erasure (for its whole run), gc's removal of versions. So a rollback can never copy a
  version that an erasure is about to rewrite, or commit between its steps.

Lock order: the service's in-process model lock (``ModelSlot.lock``) before the write lock; the job
lock before both. The write lock is re-entrant per thread (``write_lock``): an erasure holds it and
commits, a job's commit takes it again inside its own hold.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from hagil_service.registry.storage import Catalogue

WRITE_SUFFIX = "@write"
_held = threading.local()


def write_key(model_id: str) -> str:
    return model_id + WRITE_SUFFIX


@contextmanager
def write_lock(catalogue: Catalogue, model_id: str, timeout: float | None = None) -> Iterator[None]:
    """Hold ``model_id``'s write lock (LockTimeoutError after ``timeout`` s; 0: only if free now).

    Re-entrant: a thread that holds it already goes on at once."""
    table: dict[tuple[int, str], int] = _held.__dict__.setdefault("locks", {})
    key = (id(catalogue), model_id)
    if key in table:
        table[key] += 1
        try:
            yield
        finally:
            table[key] -= 1
        return
    with catalogue.model_lock(write_key(model_id), timeout):
        table[key] = 1
        try:
            yield
        finally:
            del table[key]


def holds_write_lock(catalogue: Catalogue, model_id: str) -> bool:
    """Whether this thread holds ``model_id``'s write lock."""
    return (id(catalogue), model_id) in _held.__dict__.get("locks", {})
