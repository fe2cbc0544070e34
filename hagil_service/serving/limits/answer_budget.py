"""A server-wide bound on the answer bytes being built at once (Predict and StreamPredict frames).

Each call's answer is bounded up front (``response_size``), but forty near-limit answers built side
by side still take gigabytes and starve the health check. Every call reserves its estimated answer
size here before any work and gives it back when the answer is built; a reservation that would
take the total past ``limits.max_answer_bytes_in_flight`` is refused at once (RESOURCE_EXHAUSTED,
which clients retry with backoff) rather than queued, so a flood costs no memory. No grpc, no torch.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator

from hagil_service.common.errors import ResourceExhaustedError
from hagil_service.serving.limits.response_size import MiB


class AnswerBudget:
    def __init__(self, limit_bytes: int) -> None:
        self.limit = limit_bytes
        self.in_flight = 0
        self.refused = 0  # reservations refused (benchmarks and tests read it)
        self._lock = threading.Lock()

    @contextlib.contextmanager
    def hold(self, nbytes: int) -> Iterator[None]:
        """Reserve ``nbytes`` for the block; RESOURCE_EXHAUSTED when they do not fit now."""
        with self._lock:
            if nbytes > self.limit or self.in_flight + nbytes > self.limit:
                self.refused += 1
                busy = self.in_flight
                raise ResourceExhaustedError(
                    f"the answer would take about {nbytes / MiB:.1f} MiB while {busy / MiB:.1f} MiB of "
                    f"answers are being built, over the server's {self.limit / MiB:.0f} MiB "
                    "(limits.max_answer_bytes_in_flight): retry shortly with backoff, or send fewer hands "
                    "per request, or ask for a smaller top_k"
                )
            self.in_flight += nbytes
        try:
            yield
        finally:
            with self._lock:
                self.in_flight -= nbytes
