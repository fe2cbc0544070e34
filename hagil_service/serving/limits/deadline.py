"""A call's deadline and cancellation, as the core sees them: no grpc, no torch.

The servicer builds one per call from the gRPC context (``time_remaining`` and ``is_active``) and
hands it to the core, which calls ``check`` between images and before each expensive step (decode,
detect, train). So a caller that gave up or ran out of time stops costing CPU at the next step
rather than after the whole request. ``NO_DEADLINE`` is for callers without one (tests, CLI).
"""

from __future__ import annotations

import time
from collections.abc import Callable

from hagil_service.serving.errors import CancelledError, DeadlineExceededError


class CallDeadline:
    """``remaining()``: seconds left (None: no deadline); ``cancelled()``: the caller left."""

    def __init__(
        self,
        remaining: Callable[[], float | None] | None = None,
        cancelled: Callable[[], bool] | None = None,
    ) -> None:
        self._remaining = remaining or (lambda: None)
        self._cancelled = cancelled or (lambda: False)

    @classmethod
    def after(cls, seconds: float) -> CallDeadline:
        """A deadline ``seconds`` from now (benchmarks, tests, in-process callers)."""
        end = time.monotonic() + seconds
        return cls(lambda: end - time.monotonic())

    def remaining(self) -> float | None:
        return self._remaining()

    def expired(self) -> bool:
        left = self._remaining()
        return left is not None and left <= 0

    def check(self, step: str) -> None:
        """Raise CancelledError or DeadlineExceededError instead of starting ``step``."""
        if self._cancelled():
            raise CancelledError(f"the call was cancelled before {step}")
        if self.expired():
            raise DeadlineExceededError(f"the call's deadline passed before {step}")


NO_DEADLINE = CallDeadline()
