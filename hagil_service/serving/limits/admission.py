"""Admission of long-lived streams: caps per caller and per server, first-message and idle timeouts.

Each open StreamPredict holds one of gRPC's handler threads while it waits for frames, so streams
that send nothing can take every thread, and then Predict and the health check stop answering.
``StreamAdmission`` caps open streams per caller (token, or connection without auth) and in total,
always below the thread count so unary calls and health checks keep threads; past a cap the call
ends RESOURCE_EXHAUSTED at once. ``watch`` wraps a stream's request iterator: a stream whose first
message takes longer than ``stream_first_message_seconds``, or whose next one takes longer than
``stream_idle_seconds``, is ended through the ``on_idle`` callback (the servicer ends the call),
which frees its thread. One watchdog thread serves every stream. No grpc, no torch.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from typing import TYPE_CHECKING, TypeVar

from hagil_service.common.errors import ResourceExhaustedError

if TYPE_CHECKING:
    from hagil_service.config import HagilSettings

log = logging.getLogger("hagil.admission")
T = TypeVar("T")


def stream_cap(settings: HagilSettings) -> int:
    """Streams one server admits: ``limits.max_streams``, leaving a quarter of the handler threads
    (at least 2) to unary calls and health checks."""
    threads = settings.server.grpc_threads
    return max(1, min(settings.limits.max_streams, threads - max(2, threads // 4)))


class StreamAdmission:
    def __init__(self, settings: HagilSettings) -> None:
        lim = settings.limits
        self.total_cap = stream_cap(settings)
        self.per_caller = lim.max_streams_per_token
        self.first_message_s = lim.stream_first_message_seconds
        self.idle_s = lim.stream_idle_seconds
        self._lock = threading.Lock()
        self._open: Counter[str] = Counter()
        self._total = 0
        self._wake = threading.Condition()
        self._armed: dict[int, tuple[float, Callable[[str], None], str]] = {}
        self._watchdog: threading.Thread | None = None
        self.timed_out = 0  # streams ended for silence (benchmarks and tests read it)

    @property
    def open_streams(self) -> int:
        return self._total

    @contextlib.contextmanager
    def admit(self, caller: str, what: str = "StreamPredict") -> Iterator[None]:
        """Hold one stream place for ``caller`` while the block runs (RESOURCE_EXHAUSTED past a cap)."""
        with self._lock:
            if self._total >= self.total_cap:
                raise ResourceExhaustedError(
                    f"{self._total} {what} streams are open on this server (limit {self.total_cap}, "
                    "limits.max_streams); close one or try again later"
                )
            if self._open[caller] >= self.per_caller:
                raise ResourceExhaustedError(
                    f"this caller already has {self._open[caller]} {what} streams open (limit "
                    f"{self.per_caller}, limits.max_streams_per_token); close one first"
                )
            self._open[caller] += 1
            self._total += 1
        try:
            yield
        finally:
            with self._lock:
                self._total -= 1
                self._open[caller] -= 1
                if self._open[caller] <= 0:
                    del self._open[caller]

    def watch(self, requests: Iterable[T], on_idle: Callable[[str], None]) -> Iterator[T]:
        """``requests``, with ``on_idle(message)`` called when the caller is silent too long.

        Only the time spent waiting for the caller counts: the clock stops while a frame is worked on.
        """
        it = iter(requests)
        key = id(it)
        limit, setting = self.first_message_s, "limits.stream_first_message_seconds"
        what = "no first message"
        try:
            while True:
                message = f"{what} within {limit:g} s ({setting}); the server closed the stream"
                self._arm(key, time.monotonic() + limit, on_idle, message)
                try:
                    request = next(it)
                except StopIteration:
                    return
                finally:
                    self._disarm(key)
                limit, setting = self.idle_s, "limits.stream_idle_seconds"
                what = "no next message"
                yield request
        finally:
            self._disarm(key)

    # ----- the watchdog ------------------------------------------------------------------------------
    def _arm(self, key: int, when: float, on_idle: Callable[[str], None], message: str) -> None:
        with self._wake:
            self._armed[key] = (when, on_idle, message)
            if self._watchdog is None:
                self._watchdog = threading.Thread(target=self._run, name="hagil-stream-watchdog", daemon=True)
                self._watchdog.start()
            self._wake.notify()

    def _disarm(self, key: int) -> None:
        with self._wake:
            self._armed.pop(key, None)

    def _run(self) -> None:
        while True:
            with self._wake:
                now = time.monotonic()
                due = [k for k, (when, _, _) in self._armed.items() if when <= now]
                fired = [self._armed.pop(k) for k in due]
                if not fired:
                    nearest = min((w for w, _, _ in self._armed.values()), default=now + 1.0)
                    self._wake.wait(max(0.01, min(1.0, nearest - now)))
                    continue
            for _, on_idle, message in fired:
                self.timed_out += 1
                log.info("stream ended: %s", message)
                try:
                    on_idle(message)
                except Exception:  # the call may have ended meanwhile
                    log.debug("ending an idle stream failed", exc_info=True)
