"""The service's one lock order, and locks that refuse to be taken against it.

A thread may only take a lock of a rank higher than (or, for model locks, equal to) every ranked
lock it already holds:

1. ``MODEL``: a model's lock (``ModelSlot.lock``, re-entrant): commit + swap, rollback, a job
   queue's changes, admission checks. A new model's lock may be held while its base model's is taken.
2. ``RUNNER``: ``JobRunner._lock``, the table of job queues and the server-wide job limits.
3. ``CACHE``: ``VersionCache._lock``, the table of model slots. A leaf: nothing is called under it.

So code holding the runner's lock may read the slot table, and code holding the slot table's lock
may call nothing that takes the runner's (round 3 of hardening: ``forget_if_empty`` did, while
``admit`` did the reverse, and one AddClass with a missing base model froze every model call).
Taking a lock against the order raises ``LockOrderError`` at once, on every path a test runs,
instead of deadlocking one day under load. Registry writes happen under at most a model lock.
"""

from __future__ import annotations

import threading
from types import TracebackType

MODEL, RUNNER, CACHE = 1, 2, 3

_held = threading.local()


class LockOrderError(RuntimeError):
    """A lock was taken against the order above: a bug, reported where it happens."""


def _stack() -> list[RankedLock]:
    stack: list[RankedLock] | None = getattr(_held, "stack", None)
    if stack is None:
        stack = _held.stack = []
    return stack


class RankedLock:
    """A ``threading.Lock`` (or ``RLock``) with a rank in the order above."""

    def __init__(self, rank: int, name: str, reentrant: bool = False) -> None:
        self.rank = rank
        self.name = name
        self._lock: threading.Lock | threading.RLock = threading.RLock() if reentrant else threading.Lock()
        self._reentrant = reentrant

    def _check(self, stack: list[RankedLock]) -> None:
        if self._reentrant and self in stack:
            return
        for held in stack:
            if held.rank > self.rank or held is self:
                raise LockOrderError(
                    f"lock {self.name!r} (rank {self.rank}) taken after {held.name!r} (rank {held.rank}): "
                    "against the order in hagil_service/serving/locks.py"
                )

    def acquire(self, blocking: bool = True, timeout: float = -1) -> bool:
        stack = _stack()
        self._check(stack)
        if not self._lock.acquire(blocking, timeout):
            return False
        stack.append(self)
        return True

    def release(self) -> None:
        stack = _stack()
        for i in range(len(stack) - 1, -1, -1):  # the innermost hold of this lock
            if stack[i] is self:
                del stack[i]
                break
        self._lock.release()

    def __enter__(self) -> bool:
        return self.acquire()

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.release()
