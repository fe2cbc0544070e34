"""Watching a shared catalogue for new current versions, and the per-model lock of trainers.

Several ``hagil serve`` replicas share one catalogue. Each one must learn when another commits
(``CatalogueWatcher``: calls ``on_change(model_id, current_version)`` whenever a model's current
version differs from what it last reported, ``on_rewrite(model_id, rewrites)`` when the model's
count of rewritten or deleted older versions moved: an erasure rewrote versions a replica may hold,
and ``on_delete(model_id)`` when the model is gone: DeleteModel)
and only one of them may train a given model at a time (``Catalogue.model_lock``). The polling
watcher here works on any catalogue (a re-check every ``interval`` seconds); the PostgreSQL
catalogue adds LISTEN/NOTIFY on top so a commit is seen in milliseconds, and keeps the re-check as
a safety net for a notification missed while reconnecting.
"""

from __future__ import annotations

import fcntl
import logging
import os
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from hagil_service.common.errors import FailedPreconditionError

log = logging.getLogger("hagil.registry.watch")
OnChange = Callable[[str, int], object]
OnDelete = Callable[[str], object]


class LockTimeoutError(FailedPreconditionError):
    """Another trainer held the model's lock for longer than the caller would wait."""


class CatalogueWatcher:
    """A daemon thread that reports current-version changes; ``close`` stops it.

    Subclasses override ``_wait`` to block on something faster than a timer (a notification);
    ``_current`` is the full re-check. Callbacks run on the watcher thread, one at a time, and an
    exception in one is logged and does not stop the watcher.
    """

    def __init__(
        self,
        current: Callable[[], dict[str, int]],
        on_change: OnChange,
        interval: float,
        *,
        rewrites: Callable[[], dict[str, int]] | None = None,
        on_rewrite: OnChange | None = None,
        on_delete: OnDelete | None = None,
    ) -> None:
        self._read_current = current
        self._on_delete = on_delete
        self._on_change = on_change
        self.interval = interval
        self._seen: dict[str, int] = {}
        self._stop = threading.Event()
        self.rechecks = 0
        self._seen.update(self._safe_current())
        self._read_rewrites = rewrites if on_rewrite is not None else None
        self._on_rewrite = on_rewrite
        self._seen_rewrites: dict[str, int] = self._safe_rewrites()
        self._thread = threading.Thread(target=self._loop, name="hagil-registry-watch", daemon=True)

    def start(self) -> CatalogueWatcher:
        self._thread.start()
        return self

    def _safe_current(self) -> dict[str, int]:
        try:
            return self._read_current()
        except Exception as exc:  # the database may be restarting: report nothing, try again later
            log.warning("registry re-check failed: %s", exc)
            return {}

    def _safe_rewrites(self) -> dict[str, int]:
        if self._read_rewrites is None:
            return {}
        try:
            return self._read_rewrites()
        except Exception as exc:
            log.warning("registry re-check of rewrites failed: %s", exc)
            return {}

    def _report_rewrite(self, model_id: str, count: int) -> None:
        if self._on_rewrite is None or self._seen_rewrites.get(model_id, 0) >= count:
            return
        self._seen_rewrites[model_id] = count
        try:
            self._on_rewrite(model_id, count)
        except Exception:
            log.exception("registry watcher rewrite callback failed for %s", model_id)

    def _wait(self, timeout: float) -> list[tuple[str, int]] | None:
        """Changes that arrived within ``timeout`` (None: nothing arrived, time for a re-check)."""
        self._stop.wait(timeout)
        return None

    def _report_deleted(self, model_id: str) -> None:
        """The model is gone from the catalogue (DeleteModel): forget it, tell ``on_delete``."""
        self._seen.pop(model_id, None)
        self._seen_rewrites.pop(model_id, None)
        if self._on_delete is None:
            return
        try:
            self._on_delete(model_id)
        except Exception:
            log.exception("registry watcher delete callback failed for %s", model_id)

    def _report(self, model_id: str, version: int) -> None:
        if version == 0:  # a notification of a deleted model (PostgreSQL sends '<model_id> 0')
            self._report_deleted(model_id)
            return
        if self._seen.get(model_id, 0) >= version:
            return  # already reported (a notification and a re-check may both see one commit)
        self._seen[model_id] = version
        try:
            self._on_change(model_id, version)
        except Exception:
            log.exception("registry watcher callback failed for %s version %d", model_id, version)

    def recheck(self) -> None:
        self.rechecks += 1
        try:
            current: dict[str, int] | None = self._read_current()
        except Exception as exc:  # unreachable: report nothing (and no deletion), try again later
            log.warning("registry re-check failed: %s", exc)
            current = None
        if current is not None:
            for model_id in sorted(set(self._seen) - set(current)):
                self._report_deleted(model_id)
        for model_id, version in sorted((current or {}).items()):
            self._report(model_id, version)
        for model_id, count in sorted(self._safe_rewrites().items()):
            self._report_rewrite(model_id, count)

    def _loop(self) -> None:
        while not self._stop.is_set():
            changes = self._wait(self.interval)
            if self._stop.is_set():
                return
            if changes is None:
                self.recheck()
                continue
            for model_id, version in changes:
                self._report(model_id, version)

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=5)


class CounterWatcher(CatalogueWatcher):
    """Re-checks as soon as a cheap change counter moves (SQLite's ``PRAGMA data_version``), polled
    every ``poll`` seconds, and every ``interval`` seconds regardless.

    Serving processes sharing one SQLite file (``hagil serve --workers N``) see each other's commits
    within ``poll`` seconds instead of ``interval``; the counter is one statement, no table read."""

    def __init__(
        self,
        counter: Callable[[], int],
        current: Callable[[], dict[str, int]],
        on_change: OnChange,
        interval: float,
        poll: float = 0.05,
        **kwargs: Any,
    ) -> None:
        self._counter = counter
        self.poll = poll
        self._last = self._safe_counter()
        super().__init__(current, on_change, interval, **kwargs)

    def _safe_counter(self) -> int | None:
        try:
            return self._counter()
        except Exception as exc:  # a locked or vanished file: fall back to the timed re-check
            log.debug("registry change counter unavailable: %s", exc)
            return None

    def _wait(self, timeout: float) -> list[tuple[str, int]] | None:
        deadline = time.monotonic() + timeout
        while not self._stop.wait(min(self.poll, max(0.0, deadline - time.monotonic()))):
            now = self._safe_counter()
            if now != self._last:
                self._last = now
                return None  # something was committed elsewhere: re-check now
            if time.monotonic() >= deadline:
                break
        return None


class FileModelLock:
    """``flock`` on ``<dir>/<model_id>.lock``: one trainer per model across processes on one machine.

    The kernel drops the lock when its holder dies, so a killed trainer never leaves a model locked.
    """

    def __init__(self, directory: str | Path) -> None:
        self.directory = Path(directory)

    @contextmanager
    def hold(self, model_id: str, timeout: float | None = None) -> Iterator[int | None]:
        self.directory.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.directory / f"{model_id}.lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            waited = 0.0
            while True:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    break
                except BlockingIOError:
                    if timeout is not None and waited >= timeout:
                        raise LockTimeoutError(
                            f"model {model_id!r} is being trained elsewhere; gave up after {timeout:.0f} s"
                        ) from None
                    threading.Event().wait(0.05)
                    waited += 0.05
            try:
                yield None
            finally:
                fcntl.flock(fd, fcntl.LOCK_UN)
        finally:
            os.close(fd)
