"""PostgreSQL sessions of their own: the LISTEN watcher and the per-model advisory lock.

Both need a connection outside the pool that lives as long as what it holds: a LISTEN hears only
while its session lasts, and PostgreSQL releases a session advisory lock when its session ends (a
replica killed mid-job frees its model at once). These talk to psycopg directly (``catalogue.connect``);
the catalogue's statements go through SQLAlchemy (registry/postgres.py, registry/sqlcatalogue.py).
"""

from __future__ import annotations

import logging
import select
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any

import psycopg
from psycopg_pool import PoolTimeout
from sqlalchemy import exc as sa_exc

from hagil_service.registry.faults import StorageUnavailableError
from hagil_service.registry.sqlcatalogue import CHANNEL, REWRITES_CHANNEL
from hagil_service.registry.watch import CatalogueWatcher, LockTimeoutError, OnChange, OnDelete

if TYPE_CHECKING:
    from hagil_service.registry.postgres import PostgresCatalogue

log = logging.getLogger("hagil.registry.postgres")
_UNAVAILABLE = (psycopg.OperationalError, PoolTimeout, sa_exc.OperationalError, sa_exc.TimeoutError)


@contextmanager
def db_errors(action: str) -> Iterator[None]:
    """A lost or refused connection becomes StorageUnavailableError: nothing was committed."""
    try:
        yield
    except _UNAVAILABLE as exc:
        cause = getattr(exc, "orig", None) or exc  # SQLAlchemy's wrapper: the driver's own message
        raise StorageUnavailableError(f"{action} failed, nothing was committed: database: {cause}") from exc


@contextmanager
def advisory_lock(catalogue: PostgresCatalogue, model_id: str, timeout: float | None) -> Iterator[int | None]:
    """``pg_advisory_lock`` on a connection of its own, held for the block; waiters queue in order."""
    key = "hagil-model:" + model_id
    with db_errors(f"locking model {model_id!r} for training"):
        conn = catalogue.connect()
    try:
        try:
            ms = 0 if timeout is None else max(1, int(timeout * 1000))
            conn.execute(f"SET lock_timeout = {ms}")
            conn.execute("SELECT pg_advisory_lock(hashtextextended(%s, 0))", (key,))
        except psycopg.errors.LockNotAvailable:
            raise LockTimeoutError(
                f"model {model_id!r} is being trained by another replica; gave up after {timeout:.0f} s"
            ) from None
        except psycopg.OperationalError as exc:
            raise StorageUnavailableError(f"cannot lock model {model_id!r}: database: {exc}") from exc
        yield conn.info.backend_pid
    finally:
        conn.close()  # ends the session: PostgreSQL releases the lock with it


class PostgresWatcher(CatalogueWatcher):
    """LISTEN hagil_versions on a dedicated connection, reconnecting (and re-checking) when it drops."""

    def __init__(
        self,
        catalogue: PostgresCatalogue,
        on_change: OnChange,
        interval: float,
        on_rewrite: OnChange | None = None,
        on_delete: OnDelete | None = None,
    ) -> None:
        self._catalogue = catalogue
        self._conn: psycopg.Connection[Any] | None = None
        self._rewrites = on_rewrite is not None
        self._listen()
        super().__init__(
            catalogue.current_versions,
            on_change,
            interval,
            rewrites=catalogue.rewrites,
            on_rewrite=on_rewrite,
            on_delete=on_delete,
        )

    def _listen(self) -> bool:
        try:
            conn = self._catalogue.connect()
            conn.execute(f"LISTEN {CHANNEL}")
            if self._rewrites:
                conn.execute(f"LISTEN {REWRITES_CHANNEL}")
        except psycopg.OperationalError as exc:
            log.warning("registry LISTEN failed (will retry): %s", exc)
            self._conn = None
            return False
        self._conn = conn
        return True

    def _wait(self, timeout: float) -> list[tuple[str, int]] | None:
        deadline = time.monotonic() + timeout
        if self._conn is None or self._conn.closed:
            if not self._listen():
                self._stop.wait(min(1.0, timeout))
                return None
            self.recheck()  # notifications may have been missed while disconnected
        conn = self._conn
        assert conn is not None
        changes: list[tuple[str, int]] = []
        while not changes and not self._stop.is_set():
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            try:
                # A short select slice, so close() is honoured within 0.2 s.
                ready, _, _ = select.select([conn.fileno()], [], [], min(left, 0.2))
                if not ready:
                    continue
                for n in conn.notifies(timeout=0, stop_after=1000):
                    model_id, _, number = n.payload.rpartition(" ")
                    if n.channel == REWRITES_CHANNEL:
                        self._report_rewrite(model_id, int(number))
                    else:
                        changes.append((model_id, int(number)))
            except (psycopg.OperationalError, OSError, ValueError) as exc:
                log.warning("registry notifications lost (reconnecting): %s", exc)
                conn.close()
                self._conn = None
                return None
        return changes

    def close(self) -> None:
        super().close()
        if self._conn is not None:
            self._conn.close()
