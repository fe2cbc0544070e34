"""The shared registry on PostgreSQL (SQLAlchemy Core on psycopg 3): catalogue, blobs, watcher, lock.

Several ``hagil serve`` replicas point at one database (``registry.url: postgresql://...``). The
catalogue's statements are the shared ones (registry/sqlcatalogue.py); this module holds what only
PostgreSQL has:

- **No lost update.** ``insert_version`` locks the model's row (``SELECT ... FOR UPDATE``), checks the
  expected current version and moves the pointer in the same transaction; ``(model_id, version)`` is
  the primary key and ``next_version > current_version`` a CHECK, so two replicas can never commit
  the same number or move a model back.
- **Blobs in the database** (``bytea`` in ``hagil_blobs``, TOASTed by PostgreSQL). A version is one
  learner state (HagilNet weights plus the exemplar memory) and its held-out samples: measured
  0.95 MB at 6 classes to 1.3 MB at 24 (docs/DEPLOY.md). ``bytea`` holds up to 1 GB per value but a
  read moves the whole value through one connection, so an object store (another ``BlobStore``) is
  the better place once versions pass ~100 MB or the registry tens of GB (thousands of models times
  the retained versions); the blob store stays pluggable.
- **Migrations** (Alembic, registry/migrations/) run on start-up when the schema is behind, under an
  advisory lock so replicas starting together apply each one once; a newer schema is refused.
- **Watch**: every commit sends ``NOTIFY hagil_versions, '<model_id> <version>'`` inside its
  transaction (delivered on COMMIT, never for a rolled-back one); ``PostgresWatcher`` LISTENs on its
  own connection and re-checks every ``interval`` seconds as a safety net. Rewriting or deleting
  older versions (erasure, gc) counts up the model's ``rewrites`` and sends
  ``NOTIFY hagil_rewrites, '<model_id> <rewrites>'``, so replicas drop the older versions they hold.
  Deleting a model sends ``NOTIFY hagil_versions, '<model_id> 0'``: replicas forget it.
- **One trainer per model**: a session advisory lock per model, held on a dedicated connection while
  a job trains and commits (registry/pg_sessions.py). PostgreSQL releases it when that connection
  ends, so a replica killed mid-job frees the model at once, and its uncommitted version never
  existed. Advisory locks need no job table to clean up after a crash, and waiters queue in
  arrival order (cf. docs/DEPLOY.md).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import AbstractContextManager, contextmanager
from typing import Any

import psycopg
from sqlalchemy import Connection, Integer, Text, bindparam, column, create_engine, delete, func, select, text
from sqlalchemy.engine import make_url

from hagil_service.registry import migrations
from hagil_service.registry.faults import StorageUnavailableError, fault_point
from hagil_service.registry.jobs import GONE_BEFORE_START, SESSION_GONE, JobRecord, _died_suffix
from hagil_service.registry.pg_sessions import PostgresWatcher, advisory_lock, db_errors
from hagil_service.registry.schema import POSTGRES_PREFIX, SCHEMA_VERSION, tables
from hagil_service.registry.sqlcatalogue import CHANNEL, REWRITES_CHANNEL, SQLCatalogue
from hagil_service.registry.storage import BlobStore, IntegrityError, content_hash
from hagil_service.registry.watch import CatalogueWatcher, OnChange, OnDelete

__all__ = [
    "CHANNEL",
    "REWRITES_CHANNEL",
    "SCHEMA_VERSION",
    "PostgresBlobStore",
    "PostgresCatalogue",
    "PostgresWatcher",
    "db_errors",
    "is_postgres_url",
]
_MIGRATION_LOCK = 0x6861_6769_6C00  # "hagil\0": serialises schema migrations across replicas
_KEEPALIVE: dict[str, Any] = {
    "keepalives": 1,
    "keepalives_idle": 5,
    "keepalives_interval": 2,
    "keepalives_count": 3,
}


_NOTIFY = select(func.pg_notify(bindparam("c", type_=Text), bindparam("p", type_=Text)))


def is_postgres_url(url: str | None) -> bool:
    return bool(url) and str(url).startswith(("postgresql://", "postgres://"))


def _redact(url: str) -> str:
    """The URL without its password, for messages."""
    head, sep, tail = url.partition("@")
    if not sep or ":" not in head.split("//", 1)[-1]:
        return url
    scheme, _, creds = head.partition("//")
    return f"{scheme}//{creds.split(':', 1)[0]}:***@{tail}"


def _engine_url(url: str) -> Any:
    """``postgresql://`` (or ``postgres://``) for SQLAlchemy's psycopg 3 dialect."""
    return make_url("postgresql" + url[url.index("://") :]).set(drivername="postgresql+psycopg")


class PostgresCatalogue(SQLCatalogue):
    """Catalogue in PostgreSQL; thread-safe through its connection pool."""

    dialect_name = "postgresql"

    def __init__(self, url: str, *, pool_size: int = 8, connect_timeout: float = 10.0) -> None:
        self.url = url
        self.connect_timeout = connect_timeout
        self.t = tables(POSTGRES_PREFIX)
        self._prepare()
        timeout = int(max(1, connect_timeout))
        self.engine = create_engine(
            _engine_url(url),
            pool_size=max(1, pool_size),
            max_overflow=0,
            pool_timeout=connect_timeout,
            use_native_hstore=False,  # no hstore columns: spares the type look-up on connecting
            connect_args={"connect_timeout": timeout, **_KEEPALIVE},
        )
        self._reader = self.engine.execution_options(isolation_level="AUTOCOMMIT")  # reads: no BEGIN
        self._presence: psycopg.Connection[Any] | None = None
        self._batch = threading.local()  # .conn: the connection of this thread's ``batch``
        self._presence_lock = threading.Lock()
        with db_errors(f"opening the registry at {_redact(url)}"):
            with self._reader.connect() as conn:
                found = migrations.postgres_schema(conn)
            migrations.check(found, "the database")
            if found != migrations.current():
                with self.engine.begin() as conn:  # replicas starting together: one migrates
                    conn.execute(text("SELECT pg_advisory_xact_lock(:k)"), {"k": _MIGRATION_LOCK})
                    migrations.upgrade(conn, "the database")

    def connect(self) -> psycopg.Connection[Any]:
        """A dedicated connection (LISTEN, advisory locks) outside the pool."""
        return psycopg.connect(
            self.url, autocommit=True, connect_timeout=int(max(1, self.connect_timeout)), **_KEEPALIVE
        )

    @contextmanager
    def _conn(self) -> Iterator[Connection]:
        """This thread's ``batch`` connection if it has one, else one from the pool (autocommit:
        each statement its own transaction, no BEGIN round trip)."""
        conn = getattr(self._batch, "conn", None)
        if conn is not None:
            yield conn
            return
        with self._reader.connect() as conn:
            yield conn

    _read = _conn

    @contextmanager
    def _tx(self) -> Iterator[Connection]:
        conn = getattr(self._batch, "conn", None)
        if conn is not None:
            with conn.begin_nested():  # a savepoint inside a batch
                yield conn
            return
        with self.engine.begin() as conn:
            yield conn

    @contextmanager
    def batch(self) -> Iterator[None]:
        """One transaction for this thread's writes (and blob deletes) in the block."""
        if getattr(self._batch, "conn", None) is not None:
            yield
            return
        with db_errors("committing a registry transaction"), self.engine.begin() as conn:
            self._batch.conn = conn
            try:
                yield
            finally:
                self._batch.conn = None

    def _errors(self, action: str) -> AbstractContextManager[None]:
        return db_errors(action)

    def _notify(self, conn: Connection, channel: str, payload: str) -> None:
        conn.execute(_NOTIFY, {"c": channel, "p": payload})

    def _release_blobs(self, conn: Connection, orphaned: set[str]) -> set[str]:
        b = self.t.blobs
        gone = conn.execute(delete(b).where(b.c.digest.in_(sorted(orphaned))).returning(b.c.digest))
        return set(gone.scalars())

    # ----- jobs: what only PostgreSQL knows (sessions) ---------------------------------------------
    def presence(self) -> int | None:
        """The backend pid of a connection this catalogue keeps open, asked each time (one round
        trip), so a session lost with a database restart is replaced, not reported as alive."""
        with self._presence_lock:
            for attempt in (1, 2):
                conn = self._presence
                try:
                    if conn is None or conn.closed:
                        with db_errors("opening the replica's presence session"):
                            conn = self._presence = self.connect()
                    row = conn.execute("SELECT pg_backend_pid()").fetchone()
                    assert row is not None
                    return int(row[0])
                except psycopg.OperationalError:
                    if conn is not None:
                        conn.close()
                    if attempt == 2:
                        raise StorageUnavailableError("the replica's presence session is lost") from None
            return None

    def _before_add_job(self, conn: Connection, model_id: str) -> None:
        """A per-model transaction lock around the insert, so the jobs of one model become visible
        in the order of their ``seq``."""
        conn.execute(
            text("SELECT pg_advisory_xact_lock(hashtextextended(:k, 0))"), {"k": "hagil-jobs:" + model_id}
        )

    def sweep_jobs(self, stale_seconds: float) -> list[JobRecord]:
        """Also, at once: running jobs whose database session holding the model's lock is gone, and
        queued jobs whose replica's presence session is gone."""
        j = self.t.jobs
        live_pids = text("SELECT pid FROM pg_stat_activity WHERE pid IS NOT NULL").columns(
            column("pid", Integer)
        )
        gone = self._fail(
            self._replica_reason(_died_suffix(SESSION_GONE)),
            j.c.state == "running",
            j.c.lock_session.is_not(None),
            j.c.lock_session.not_in(live_pids),
        )
        before, after = GONE_BEFORE_START.split("{}")
        gone += self._fail(
            self._replica_reason(after, prefix=before),
            j.c.state == "queued",
            j.c.replica_session.is_not(None),
            j.c.replica_session.not_in(live_pids),
        )
        return gone + super().sweep_jobs(stale_seconds)

    # ----- replicas --------------------------------------------------------------------------------
    def _watcher(
        self, on_change: OnChange, interval: float, on_rewrite: OnChange | None, on_delete: OnDelete | None
    ) -> CatalogueWatcher:
        """LISTEN/NOTIFY: another replica's commit is reported at once (pg_sessions.PostgresWatcher)."""
        return PostgresWatcher(self, on_change, interval, on_rewrite, on_delete)

    def model_lock(self, model_id: str, timeout: float | None = None) -> AbstractContextManager[int | None]:
        """Yields the lock's database session (its backend pid), which the job table records."""
        return advisory_lock(self, model_id, timeout)

    def close(self) -> None:
        if self._presence is not None:
            self._presence.close()
        self.engine.dispose()


class PostgresBlobStore(BlobStore):
    """Blobs as ``bytea`` rows of ``hagil_blobs``, sharing the catalogue's pool."""

    transactional = True  # a delete inside a catalogue batch commits (or rolls back) with it

    def __init__(self, catalogue: PostgresCatalogue) -> None:
        self.catalogue = catalogue
        self.blobs = b = catalogue.t.blobs
        put = catalogue._insert(b)
        self._put = put.on_conflict_do_update(  # type: ignore[attr-defined]
            index_elements=[b.c.digest],
            set_={"touched_at": put.excluded.touched_at},  # type: ignore[attr-defined]
        )

    def put(self, data: bytes) -> str:
        digest = content_hash(data)
        fault_point("blob.write")
        row = {"digest": digest, "data": data, "size_bytes": len(data), "touched_at": time.time()}
        with db_errors("storing a blob"), self.catalogue._conn() as conn:
            conn.execute(self._put, row)
        return digest

    def get(self, digest: str) -> bytes:
        b = self.blobs
        with db_errors("reading a blob"), self.catalogue._reader.connect() as conn:
            data = conn.execute(select(b.c.data).where(b.c.digest == digest)).scalar()
        if data is None:
            raise IntegrityError(f"blob {digest} is missing from the database")
        data = bytes(data)
        if content_hash(data) != digest:
            raise IntegrityError(f"blob {digest} is corrupt: its bytes no longer match the hash")
        return data

    def delete(self, digest: str) -> None:
        b = self.blobs
        with db_errors("removing a blob"), self.catalogue._conn() as conn:
            conn.execute(delete(b).where(b.c.digest == digest))

    def list_blobs(self) -> Iterator[tuple[str, float, int]]:
        b = self.blobs
        with db_errors("listing blobs"), self.catalogue._reader.connect() as conn:
            rows = list(conn.execute(select(b.c.digest, b.c.touched_at, b.c.size_bytes).order_by(b.c.digest)))
        for digest, touched, size in rows:
            yield digest, float(touched), int(size)
