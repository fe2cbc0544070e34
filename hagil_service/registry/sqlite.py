"""The embedded catalogue: one SQLite file (standard library), WAL mode, fully synchronous commits.

The SQL is the shared one (registry/sqlcatalogue.py); this module holds what only SQLite has: one
connection guarded by a lock, ``BEGIN IMMEDIATE`` transactions (the file's write lock, taken up
front, so two processes never deadlock upgrading a read lock), the WAL and durability pragmas, the
read-only open, ``PRAGMA data_version`` for the watcher and an flock per model beside the file.
"""

from __future__ import annotations

import sqlite3
import threading
from collections.abc import Iterator
from contextlib import AbstractContextManager, contextmanager
from functools import lru_cache
from pathlib import Path

from sqlalchemy import Connection, Engine, NullPool, create_engine

from hagil_service.common.errors import FailedPreconditionError
from hagil_service.registry import migrations
from hagil_service.registry.faults import storage_errors
from hagil_service.registry.schema import SCHEMA_VERSION, tables
from hagil_service.registry.sqlcatalogue import SQLCatalogue
from hagil_service.registry.watch import CatalogueWatcher, CounterWatcher, FileModelLock, OnChange, OnDelete

__all__ = ["MIN_READ_SCHEMA", "SCHEMA_VERSION", "SQLiteCatalogue"]
MIN_READ_SCHEMA = 1  # read-only commands read the versions, which schemas 2 and 3 left as they were


@lru_cache(maxsize=64)
def _engine(target: str, uri: bool, timeout: float) -> Engine:
    """An engine per file (created once: its dialect set-up costs more than opening the file). No
    pool: each catalogue holds one connection of its own, in autocommit; its transactions are the
    ``BEGIN IMMEDIATE`` of ``_tx`` and ``batch``."""

    def connect() -> sqlite3.Connection:
        return sqlite3.connect(
            target, uri=uri, timeout=timeout, isolation_level=None, check_same_thread=False
        )

    return create_engine("sqlite://", creator=connect, poolclass=NullPool, isolation_level="AUTOCOMMIT")


class SQLiteCatalogue(SQLCatalogue):
    """Catalogue in ``path``. One connection guarded by a lock; other processes (the CLI) may open the
    same file, SQLite's own locking keeps them consistent."""

    dialect_name = "sqlite"

    def __init__(self, path: str | Path, timeout: float = 30.0, *, read_only: bool = False) -> None:
        """``read_only``: open without writing anything (``hagil registry list``, ``gc --dry-run``),
        so those still work on a full disk or while another process holds the write lock. A writer
        runs the schema transaction only when the file's schema is older than this code's."""
        self.path = Path(path)
        self.read_only = read_only
        self.t = tables("")
        self._prepare()
        self._lock = threading.RLock()
        self._batch_thread: int | None = None  # the thread whose ``batch`` holds the connection
        if read_only:
            if not self.path.is_file():
                raise FailedPreconditionError(f"no registry catalogue at {self.path}")
            uri, target = True, f"{self.path.resolve().as_uri()}?mode=ro"
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            uri, target = False, str(self.path)

        self.engine = _engine(target, uri, timeout)
        self._conn: Connection = self.engine.connect()  # this catalogue's own, until close
        state = migrations.sqlite_schema(self._conn)
        found = state[0]
        try:
            migrations.check(state, str(self.path))  # a newer schema than this code knows: refused
        except FailedPreconditionError:
            self.close()
            raise
        self._counts_rewrites = found >= 2  # schema 1 (read-only, not upgraded): no rewrite count
        if read_only:
            if found < MIN_READ_SCHEMA:
                self.close()
                raise FailedPreconditionError(
                    f"{self.path} has registry schema {found}; open it once read-write to upgrade it"
                )
            return
        db = self._db
        if db.execute("PRAGMA journal_mode").fetchone()[0].lower() != "wal":
            db.execute("PRAGMA journal_mode=WAL")
        db.execute("PRAGMA synchronous=FULL")
        db.execute("PRAGMA foreign_keys=ON")
        if state != migrations.current():
            with self._tx() as conn:  # the file's write lock: one process migrates, the others wait
                migrations.upgrade(conn, self.path)
            self._counts_rewrites = True

    @property
    def _db(self) -> sqlite3.Connection:
        """The sqlite3 connection under SQLAlchemy's (pragmas; raw SQL in tests)."""
        return self._conn.connection.driver_connection  # type: ignore[return-value]

    @contextmanager
    def _read(self) -> Iterator[Connection]:
        with self._lock:
            yield self._conn

    @contextmanager
    def _tx(self) -> Iterator[Connection]:
        """BEGIN IMMEDIATE ... COMMIT; any exception rolls the whole transaction back. Inside this
        thread's ``batch`` it joins the batch's transaction."""
        with self._lock:
            if self._batch_thread == threading.get_ident():
                yield self._conn
                return
            self._conn.exec_driver_sql("BEGIN IMMEDIATE")
            try:
                yield self._conn
            except BaseException:
                self._conn.exec_driver_sql("ROLLBACK")
                raise
            self._conn.exec_driver_sql("COMMIT")

    @contextmanager
    def batch(self) -> Iterator[None]:
        """One transaction for this thread's writes in the block (the connection is this thread's
        meanwhile: other threads' reads and writes wait)."""
        with self._lock:
            if self._batch_thread == threading.get_ident():
                yield
                return
            with storage_errors("starting a registry transaction"):
                self._conn.exec_driver_sql("BEGIN IMMEDIATE")
            self._batch_thread = threading.get_ident()
            try:
                yield
            except BaseException:
                self._batch_thread = None
                self._conn.exec_driver_sql("ROLLBACK")
                raise
            self._batch_thread = None
            with storage_errors("committing a registry transaction"):
                try:
                    self._conn.exec_driver_sql("COMMIT")
                except BaseException:
                    if self._db.in_transaction:
                        self._conn.exec_driver_sql("ROLLBACK")
                    raise

    def data_version(self) -> int:
        """Moves whenever another connection (another process) committed to the file."""
        with self._lock:
            return int(self._db.execute("PRAGMA data_version").fetchone()[0])

    def _watcher(
        self, on_change: OnChange, interval: float, on_rewrite: OnChange | None, on_delete: OnDelete | None
    ) -> CatalogueWatcher:
        """A re-check as soon as another process commits (``PRAGMA data_version``, polled), and
        every ``interval`` seconds."""
        return CounterWatcher(
            self.data_version,
            self.current_versions,
            on_change,
            interval,
            rewrites=self.rewrites,
            on_rewrite=on_rewrite,
            on_delete=on_delete,
        )

    def rewrites(self) -> dict[str, int]:
        return super().rewrites() if self._counts_rewrites else {}

    def model_lock(self, model_id: str, timeout: float | None = None) -> AbstractContextManager[int | None]:
        """An flock beside the file, so processes sharing it (replicas on one machine) agree."""
        return FileModelLock(self.path.parent / "locks").hold(model_id, timeout)

    def close(self) -> None:
        with self._lock:
            self._conn.close()
