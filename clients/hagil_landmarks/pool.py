"""A bounded pool of non-thread-safe objects (MediaPipe landmarkers): one per concurrent caller.

Instances are created lazily, so a backend used by one thread holds one instance; at most
``max_size`` exist, and a caller beyond that waits for one to come back (or gets
ResourceExhaustedError after ``timeout_s``). An instance whose use raised is closed rather than
returned, so a landmarker left in a bad state is never handed out again.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Generic, TypeVar

from hagil_landmarks.errors import FailedPreconditionError, ResourceExhaustedError

T = TypeVar("T")


class InstancePool(Generic[T]):
    def __init__(
        self,
        factory: Callable[[], T],
        max_size: int,
        closer: Callable[[T], None] | None = None,
        timeout_s: float | None = None,
        name: str = "pool",
    ) -> None:
        if max_size < 1:
            raise ValueError("max_size must be >= 1")
        self._factory = factory
        self._closer = closer
        self.max_size = max_size
        self.timeout_s = timeout_s
        self.name = name
        self._idle: list[T] = []
        self._created = 0
        self._closed = False
        self._cond = threading.Condition()

    @property
    def size(self) -> int:
        """Instances that exist now (idle + leased)."""
        with self._cond:
            return self._created

    @property
    def idle(self) -> int:
        with self._cond:
            return len(self._idle)

    def put_new(self, instance: T) -> None:
        """Adopt an instance made outside the pool (e.g. one created eagerly to check the model)."""
        with self._cond:
            if self._closed or self._created >= self.max_size:
                self._close_one(instance)
                return
            self._created += 1
            self._idle.append(instance)
            self._cond.notify()

    def _acquire(self) -> T:
        deadline = None if self.timeout_s is None else time.monotonic() + self.timeout_s
        with self._cond:
            while True:
                if self._closed:
                    raise FailedPreconditionError(f"{self.name} is closed")
                if self._idle:
                    return self._idle.pop()
                if self._created < self.max_size:
                    self._created += 1
                    break
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    raise ResourceExhaustedError(
                        f"{self.name}: all {self.max_size} instances busy for {self.timeout_s:g} s"
                    )
                self._cond.wait(remaining)
        try:  # create outside the lock: a landmarker takes ~50 ms to build
            return self._factory()
        except BaseException:
            with self._cond:
                self._created -= 1
                self._cond.notify()
            raise

    def _release(self, instance: T, broken: bool) -> None:
        with self._cond:
            if self._closed or broken:
                self._created -= 1
                self._cond.notify()
                drop = True
            else:
                self._idle.append(instance)
                self._cond.notify()
                drop = False
        if drop:
            self._close_one(instance)

    @contextmanager
    def lease(self) -> Iterator[T]:
        instance = self._acquire()
        try:
            yield instance
        except BaseException:
            self._release(instance, broken=True)
            raise
        self._release(instance, broken=False)

    def _close_one(self, instance: T) -> None:
        if self._closer is not None:
            self._closer(instance)

    def close(self) -> None:
        """Close idle instances now and leased ones as they come back; later leases fail."""
        with self._cond:
            self._closed = True
            idle, self._idle = self._idle, []
            self._created -= len(idle)
            self._cond.notify_all()
        for instance in idle:
            self._close_one(instance)
