"""A progress watchdog: health says NOT_SERVING while model calls cannot make progress.

Every model call takes the slot table's lock, and every teaching or lifecycle call the job runner's
(service/locks.py). Each is held for microseconds; one that cannot be taken for
``server.progress_stall_seconds`` means calls are stuck behind it (a deadlock, or a registry write
that hangs under it), so the watchdog reports the server as not serving (load balancers and
orchestrators then move traffic away or restart it), logs every thread's stack once, and reports
it serving again once the locks come free.
"""

from __future__ import annotations

import contextlib
import faulthandler
import logging
import sys
import threading
from collections.abc import Callable, Sequence

from hagil_service.serving.locks import RankedLock

log = logging.getLogger("hagil.server")


class ProgressWatchdog:
    def __init__(
        self,
        probes: Sequence[tuple[str, RankedLock]],
        stall_seconds: float,
        on_change: Callable[[bool], None],
    ) -> None:
        self.probes = list(probes)
        self.stall = stall_seconds
        self.on_change = on_change
        self.healthy = True
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._loop, name="hagil-progress", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(self.stall + 1)

    def stuck(self) -> str:
        """The first probed lock that cannot be taken within the stall time ('' when none)."""
        for name, lock in self.probes:
            if not lock.acquire(timeout=self.stall):
                return name
            lock.release()
        return ""

    def _loop(self) -> None:
        while not self._stop.wait(min(1.0, self.stall / 2)):
            stuck = self.stuck()
            if self._stop.is_set():
                return
            if stuck and self.healthy:
                self.healthy = False
                log.error(
                    "model calls cannot make progress: the %s lock has been held for over %.1f s; "
                    "health says NOT_SERVING (every thread's stack follows on stderr)",
                    stuck,
                    self.stall,
                )
                with contextlib.suppress(AttributeError, OSError, ValueError):  # stderr without an fd
                    faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
                self.on_change(False)
            elif not stuck and not self.healthy:
                self.healthy = True
                log.warning("model calls make progress again: health says SERVING")
                self.on_change(True)
