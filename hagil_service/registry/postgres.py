"""The shared registry on PostgreSQL (psycopg 3 + psycopg_pool): catalogue, blobs, watcher, model lock.

Several ``hagil serve`` replicas point at one database (``registry.url: postgresql://...``).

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
- **Migrations** run on start-up, under an advisory lock so replicas starting together apply each
  one once; ``hagil_schema`` records which are applied. A newer schema than this code knows is refused.
- **Watch**: every commit sends ``NOTIFY hagil_versions, '<model_id> <version>'`` inside its
  transaction (delivered on COMMIT, never for a rolled-back one); ``PostgresWatcher`` LISTENs on its
  own connection and re-checks every ``interval`` seconds as a safety net. Rewriting or deleting
  older versions (erasure, gc) counts up the model's ``rewrites`` and sends
  ``NOTIFY hagil_rewrites, '<model_id> <rewrites>'``, so replicas drop the older versions they hold.
  Deleting a model sends ``NOTIFY hagil_versions, '<model_id> 0'``: replicas forget it.
- **One trainer per model**: a session advisory lock per model, held on a dedicated connection while
  a job trains and commits. PostgreSQL releases it when that connection ends, so a replica killed
  mid-job frees the model at once, and its uncommitted version never existed. Advisory locks need no
  job table to clean up after a crash, and waiters queue in arrival order (cf. docs/DEPLOY.md).
"""

from __future__ import annotations

import logging
import select
import threading
import time
from collections.abc import Iterator
from contextlib import AbstractContextManager, contextmanager
from typing import Any

import psycopg
from psycopg.rows import dict_row
from psycopg.types.json import Jsonb
from psycopg_pool import ConnectionPool, PoolTimeout

from hagil_service.common.errors import FailedPreconditionError, NotFoundError
from hagil_service.registry.deletion import ModelRemoval
from hagil_service.registry.faults import StorageUnavailableError, fault_point
from hagil_service.registry.jobs import (
    GONE_BEFORE_START,
    SESSION_GONE,
    JobRecord,
    SQLJobTable,
    _died_suffix,
    job_lost,
)
from hagil_service.registry.storage import (
    BlobStore,
    Catalogue,
    IntegrityError,
    VersionConflictError,
    content_hash,
)
from hagil_service.registry.types import ModelRecord, VersionMeta, VersionRecord
from hagil_service.registry.watch import CatalogueWatcher, LockTimeoutError, OnChange, OnDelete

log = logging.getLogger("hagil.registry.postgres")
CHANNEL = "hagil_versions"
REWRITES_CHANNEL = "hagil_rewrites"
_MIGRATION_LOCK = 0x6861_6769_6C00  # "hagil\0": serialises schema migrations across replicas
_KEEPALIVE: dict[str, Any] = {
    "keepalives": 1,
    "keepalives_idle": 5,
    "keepalives_interval": 2,
    "keepalives_count": 3,
}

MIGRATIONS: list[tuple[int, str, str]] = [
    (
        1,
        "models, versions, artifacts, blobs",
        """
        CREATE TABLE hagil_models (
            model_id        text PRIMARY KEY,
            current_version bigint NOT NULL DEFAULT 0 CHECK (current_version >= 0),
            next_version    bigint NOT NULL DEFAULT 1,
            created_at      double precision NOT NULL,
            updated_at      double precision NOT NULL,
            CHECK (next_version > current_version)
        );
        CREATE TABLE hagil_versions (
            model_id     text NOT NULL REFERENCES hagil_models(model_id),
            version      bigint NOT NULL CHECK (version >= 1),
            created_at   double precision NOT NULL,
            content_hash text NOT NULL,
            size_bytes   bigint NOT NULL CHECK (size_bytes >= 0),
            meta         jsonb NOT NULL,
            PRIMARY KEY (model_id, version)
        );
        CREATE TABLE hagil_artifacts (
            model_id text NOT NULL,
            version  bigint NOT NULL,
            name     text NOT NULL,
            blob     text NOT NULL,
            PRIMARY KEY (model_id, version, name),
            FOREIGN KEY (model_id, version) REFERENCES hagil_versions(model_id, version) ON DELETE CASCADE
        );
        CREATE INDEX hagil_artifacts_blob ON hagil_artifacts(blob);
        CREATE TABLE hagil_blobs (
            digest     text PRIMARY KEY CHECK (digest ~ '^sha256:[0-9a-f]{64}$'),
            data       bytea NOT NULL,
            size_bytes bigint NOT NULL,
            touched_at double precision NOT NULL
        );
        """,
    ),
    (
        2,
        "per-model count of rewritten or deleted older versions",
        "ALTER TABLE hagil_models ADD COLUMN rewrites bigint NOT NULL DEFAULT 0",
    ),
    (
        3,
        "job table",
        """
        CREATE TABLE hagil_jobs (
            seq          bigint GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
            job_id       text NOT NULL UNIQUE,
            model_id     text NOT NULL,
            operation    text NOT NULL,
            replica      text NOT NULL,
            state        text NOT NULL CHECK (state IN ('queued', 'running', 'committed', 'validated',
                                                        'failed', 'cancelled')),
            reason       text NOT NULL DEFAULT '',
            version      bigint NOT NULL DEFAULT 0,
            created_at   double precision NOT NULL,
            started_at   double precision,
            finished_at  double precision,
            heartbeat_at double precision NOT NULL,
            lock_session integer,
            replica_session integer
        );
        CREATE INDEX hagil_jobs_open ON hagil_jobs(model_id, state, seq);
        """,
    ),
]
SCHEMA_VERSION = MIGRATIONS[-1][0]


def is_postgres_url(url: str | None) -> bool:
    return bool(url) and str(url).startswith(("postgresql://", "postgres://"))


def _redact(url: str) -> str:
    """The URL without its password, for messages."""
    head, sep, tail = url.partition("@")
    if not sep or ":" not in head.split("//", 1)[-1]:
        return url
    scheme, _, creds = head.partition("//")
    return f"{scheme}//{creds.split(':', 1)[0]}:***@{tail}"


@contextmanager
def db_errors(action: str) -> Iterator[None]:
    """A lost or refused connection becomes StorageUnavailableError: nothing was committed."""
    try:
        yield
    except (psycopg.OperationalError, PoolTimeout) as exc:
        raise StorageUnavailableError(f"{action} failed, nothing was committed: database: {exc}") from exc


def migrate(conn: psycopg.Connection[Any]) -> int:
    """Apply the migrations this database lacks; returns the schema version now in place."""
    with conn.transaction():
        conn.execute("SELECT pg_advisory_xact_lock(%s)", (_MIGRATION_LOCK,))
        conn.execute(
            "CREATE TABLE IF NOT EXISTS hagil_schema (version integer PRIMARY KEY, description text NOT NULL,"
            " applied_at timestamptz NOT NULL DEFAULT now())"
        )
        row = conn.execute("SELECT coalesce(max(version), 0) FROM hagil_schema").fetchone()
        found = int(row[0]) if row else 0
        if found > SCHEMA_VERSION:
            raise FailedPreconditionError(
                f"the database has registry schema {found}; this hagil-service reads up to {SCHEMA_VERSION}"
            )
        for number, description, sql in MIGRATIONS:
            if number > found:
                conn.execute(sql)  # type: ignore[arg-type]
                conn.execute(
                    "INSERT INTO hagil_schema (version, description) VALUES (%s, %s)", (number, description)
                )
                log.info("registry schema migrated to %d (%s)", number, description)
    return SCHEMA_VERSION


class PostgresCatalogue(SQLJobTable, Catalogue):
    """Catalogue in PostgreSQL; thread-safe through its connection pool."""

    def __init__(self, url: str, *, pool_size: int = 8, connect_timeout: float = 10.0) -> None:
        self.url = url
        self.connect_timeout = connect_timeout
        self.pool: ConnectionPool[Any] = ConnectionPool(
            url,
            min_size=1,
            max_size=max(1, pool_size),
            kwargs={"autocommit": True, "connect_timeout": int(max(1, connect_timeout)), **_KEEPALIVE},
            timeout=connect_timeout,
            name="hagil-registry",
            open=False,
        )
        self._presence: psycopg.Connection[Any] | None = None
        self._batch = threading.local()  # .conn: the connection of this thread's ``batch``
        self._presence_lock = threading.Lock()
        with db_errors(f"opening the registry at {_redact(url)}"):
            self.pool.open(wait=True, timeout=connect_timeout)
            with self.pool.connection() as conn:
                migrate(conn)

    def connect(self) -> psycopg.Connection[Any]:
        """A dedicated connection (LISTEN, advisory locks) outside the pool."""
        return psycopg.connect(
            self.url, autocommit=True, connect_timeout=int(max(1, self.connect_timeout)), **_KEEPALIVE
        )

    @contextmanager
    def _conn(self) -> Iterator[psycopg.Connection[Any]]:
        """This thread's ``batch`` connection if it has one, else one from the pool."""
        conn = getattr(self._batch, "conn", None)
        if conn is not None:
            yield conn
            return
        with self.pool.connection() as conn:
            yield conn

    @contextmanager
    def _tx(self) -> Iterator[psycopg.Connection[Any]]:
        with self._conn() as conn, conn.transaction():  # a savepoint inside a batch
            yield conn

    @contextmanager
    def batch(self) -> Iterator[None]:
        """One transaction for this thread's writes (and blob deletes) in the block."""
        if getattr(self._batch, "conn", None) is not None:
            yield
            return
        with (
            db_errors("committing a registry transaction"),
            self.pool.connection() as conn,
            conn.transaction(),
        ):
            self._batch.conn = conn
            try:
                yield
            finally:
                self._batch.conn = None

    def _rows(self, sql: str, args: tuple[Any, ...] = ()) -> list[dict[str, Any]]:
        with (
            db_errors("reading the registry"),
            self._conn() as conn,
            conn.cursor(row_factory=dict_row) as cur,
        ):
            cur.execute(sql, args)  # type: ignore[arg-type]
            return cur.fetchall()

    # ----- jobs (registry/jobs.py) -----------------------------------------------------------------
    _JOBS_TABLE = "hagil_jobs"
    _NOW = "extract(epoch from clock_timestamp())::double precision"

    def _job_rows(self, sql: str, args: tuple[Any, ...] = (), *, write: bool = False) -> list[dict[str, Any]]:
        sql = sql.replace("?", "%s")
        if not write:
            return self._rows(sql, args)
        with db_errors("writing the job table"), self._tx() as db, db.cursor(row_factory=dict_row) as cur:
            cur.execute(sql, args)  # type: ignore[arg-type]
            return cur.fetchall() if cur.description else []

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

    def add_job(
        self, job_id: str, model_id: str, operation: str, replica: str, session: int | None = None
    ) -> JobRecord:
        """As ``SQLJobTable.add_job``, with a per-model transaction lock around the insert, so the
        jobs of one model become visible in the order of their ``seq``."""
        with db_errors("recording a job"), self._tx() as db, db.cursor(row_factory=dict_row) as cur:
            cur.execute("SELECT pg_advisory_xact_lock(hashtextextended(%s, 0))", ("hagil-jobs:" + model_id,))
            cur.execute(
                self._sql(
                    "INSERT INTO {t} (job_id, model_id, operation, replica, state, created_at, heartbeat_at,"
                    " replica_session) VALUES (%s, %s, %s, %s, 'queued', {now}, {now}, %s) RETURNING *"
                ),
                (job_id, model_id, operation, replica, session),
            )
            row = cur.fetchone()
        assert row is not None
        return self.job_of(row)

    def sweep_jobs(self, stale_seconds: float) -> list[JobRecord]:
        """Also, at once: running jobs whose database session holding the model's lock is gone, and
        queued jobs whose replica's presence session is gone."""
        live = "(SELECT pid FROM pg_stat_activity WHERE pid IS NOT NULL)"
        gone = self._jobs(
            "UPDATE {t} SET state = 'failed', finished_at = {now}, reason = 'replica ' || replica || ?"
            f" WHERE state = 'running' AND lock_session IS NOT NULL AND lock_session NOT IN {live}"
            " RETURNING *",
            (_died_suffix(SESSION_GONE),),
            write=True,
        )
        before, after = GONE_BEFORE_START.split("{}")
        gone += self._jobs(
            "UPDATE {t} SET state = 'failed', finished_at = {now}, reason = ? || replica || ?"
            f" WHERE state = 'queued' AND replica_session IS NOT NULL AND replica_session NOT IN {live}"
            " RETURNING *",
            (before, after),
            write=True,
        )
        return gone + super().sweep_jobs(stale_seconds)

    def _commit_job(self, db: psycopg.Connection[Any], job_id: str, version: int) -> None:
        cur = db.execute(
            self._sql("UPDATE hagil_jobs SET state = 'committed', version = %s, finished_at = {now}"
                      " WHERE job_id = %s AND state = 'running'"),
            (version, job_id),
        )  # fmt: skip
        if cur.rowcount != 1:
            with db.cursor(row_factory=dict_row) as c:
                row = c.execute("SELECT * FROM hagil_jobs WHERE job_id = %s", (job_id,)).fetchone()
            raise job_lost(job_id, self.job_of(row) if row else None)

    # ----- writes ----------------------------------------------------------------------------------
    def insert_version(
        self,
        model_id: str,
        meta: VersionMeta,
        *,
        content_hash: str,
        size_bytes: int,
        artifacts: dict[str, str],
        created_at: float,
        expect_current: int | None,
        job_id: str | None = None,
    ) -> VersionRecord:
        with db_errors(f"committing a version of {model_id!r}"), self._tx() as db:
            db.execute(
                "INSERT INTO hagil_models (model_id, created_at, updated_at) VALUES (%s, %s, %s)"
                " ON CONFLICT (model_id) DO NOTHING",
                (model_id, created_at, created_at),
            )
            row = db.execute(
                "SELECT current_version, next_version FROM hagil_models WHERE model_id = %s FOR UPDATE",
                (model_id,),
            ).fetchone()
            assert row is not None
            current, number = int(row[0]), int(row[1])
            if expect_current is not None and current != expect_current:
                raise VersionConflictError(
                    f"model {model_id!r} changed meanwhile: its current version is {current}, "
                    f"expected {expect_current}"
                )
            record = VersionRecord(
                **meta.model_dump(),
                model_id=model_id,
                version=number,
                created_at=created_at,
                content_hash=content_hash,
                size_bytes=size_bytes,
                artifacts=dict(artifacts),
            )
            db.execute(
                "INSERT INTO hagil_versions (model_id, version, created_at, content_hash, size_bytes, meta)"
                " VALUES (%s, %s, %s, %s, %s, %s)",
                (model_id, number, created_at, content_hash, size_bytes, Jsonb(meta.model_dump(mode="json"))),
            )
            with db.cursor() as cur:
                cur.executemany(
                    "INSERT INTO hagil_artifacts (model_id, version, name, blob) VALUES (%s, %s, %s, %s)",
                    [(model_id, number, name, blob) for name, blob in sorted(artifacts.items())],
                )
            db.execute(
                "UPDATE hagil_models SET current_version = %s, next_version = %s, updated_at = %s"
                " WHERE model_id = %s",
                (number, number + 1, created_at, model_id),
            )
            if job_id:
                self._commit_job(db, job_id, number)
            db.execute("SELECT pg_notify(%s, %s)", (CHANNEL, f"{model_id} {number}"))
            fault_point("catalogue.commit")
            return record

    def replace_version(
        self,
        model_id: str,
        version: int,
        meta: VersionMeta,
        *,
        content_hash: str,
        size_bytes: int,
        artifacts: dict[str, str],
    ) -> None:
        with db_errors(f"rewriting version {version} of {model_id!r}"), self._tx() as db:
            cur = db.execute(
                "UPDATE hagil_versions SET content_hash = %s, size_bytes = %s, meta = %s"
                " WHERE model_id = %s AND version = %s",
                (content_hash, size_bytes, Jsonb(meta.model_dump(mode="json")), model_id, version),
            )
            if cur.rowcount != 1:
                raise NotFoundError(f"model {model_id!r} has no version {version}")
            _count_rewrite(db, model_id)
            db.execute(
                "DELETE FROM hagil_artifacts WHERE model_id = %s AND version = %s", (model_id, version)
            )
            with db.cursor() as c:
                c.executemany(
                    "INSERT INTO hagil_artifacts (model_id, version, name, blob) VALUES (%s, %s, %s, %s)",
                    [(model_id, version, name, blob) for name, blob in sorted(artifacts.items())],
                )

    def delete_versions(self, model_id: str, versions: list[int]) -> None:
        if not versions:
            return
        with db_errors(f"removing versions of {model_id!r}"), self._tx() as db:
            row = db.execute(
                "SELECT current_version FROM hagil_models WHERE model_id = %s FOR UPDATE", (model_id,)
            ).fetchone()
            if row is not None and int(row[0]) in versions:
                raise FailedPreconditionError(f"version {row[0]} of {model_id!r} is current")
            db.execute(
                "DELETE FROM hagil_versions WHERE model_id = %s AND version = ANY(%s)",
                (model_id, list(versions)),
            )
            _count_rewrite(db, model_id)

    def delete_model(self, model_id: str) -> ModelRemoval:
        with db_errors(f"deleting model {model_id!r}"), self._tx() as db:
            row = db.execute(
                "SELECT 1 FROM hagil_models WHERE model_id = %s FOR UPDATE", (model_id,)
            ).fetchone()
            if row is None:
                raise NotFoundError(f"model {model_id!r} does not exist")
            used = {
                r[0] for r in db.execute("SELECT blob FROM hagil_artifacts WHERE model_id = %s", (model_id,))
            }
            versions = db.execute("DELETE FROM hagil_versions WHERE model_id = %s", (model_id,)).rowcount
            db.execute("DELETE FROM hagil_artifacts WHERE model_id = %s", (model_id,))
            jobs = db.execute("DELETE FROM hagil_jobs WHERE model_id = %s", (model_id,)).rowcount
            db.execute("DELETE FROM hagil_models WHERE model_id = %s", (model_id,))
            gone = db.execute(
                "DELETE FROM hagil_blobs b WHERE b.digest = ANY(%s) AND NOT EXISTS"
                " (SELECT 1 FROM hagil_artifacts a WHERE a.blob = b.digest) RETURNING b.digest",
                (sorted(used),),
            ).fetchall()
            db.execute("SELECT pg_notify(%s, %s)", (CHANNEL, f"{model_id} 0"))  # 0: deleted (watchers)
            fault_point("catalogue.commit")
            return ModelRemoval(versions, jobs, {r[0] for r in gone})

    def copy_version(self, record: VersionRecord) -> None:
        meta = VersionMeta(**record.model_dump(include=set(VersionMeta.model_fields)))
        with db_errors(f"copying version {record.version} of {record.model_id!r}"), self._tx() as db:
            db.execute(
                "INSERT INTO hagil_models (model_id, created_at, updated_at) VALUES (%s, %s, %s)"
                " ON CONFLICT (model_id) DO NOTHING",
                (record.model_id, record.created_at, record.created_at),
            )
            db.execute(
                "INSERT INTO hagil_versions (model_id, version, created_at, content_hash, size_bytes, meta)"
                " VALUES (%s, %s, %s, %s, %s, %s)",
                (record.model_id, record.version, record.created_at, record.content_hash,
                 record.size_bytes, Jsonb(meta.model_dump(mode="json"))),
            )  # fmt: skip
            with db.cursor() as cur:
                cur.executemany(
                    "INSERT INTO hagil_artifacts (model_id, version, name, blob) VALUES (%s, %s, %s, %s)",
                    [(record.model_id, record.version, n, b) for n, b in sorted(record.artifacts.items())],
                )
            db.execute(
                "UPDATE hagil_models SET next_version = greatest(next_version, %s) WHERE model_id = %s",
                (record.version + 1, record.model_id),
            )

    def set_current_pointer(self, model_id: str, version: int, created_at: float, updated_at: float) -> None:
        with db_errors(f"moving the current version of {model_id!r}"), self._tx() as db:
            found = db.execute(
                "SELECT 1 FROM hagil_versions WHERE model_id = %s AND version = %s", (model_id, version)
            ).fetchone()
            if found is None:
                raise FailedPreconditionError(f"model {model_id!r} has no version {version} to make current")
            db.execute(
                "UPDATE hagil_models SET current_version = %s, created_at = %s, updated_at = %s"
                " WHERE model_id = %s",
                (version, created_at, updated_at, model_id),
            )
            db.execute("SELECT pg_notify(%s, %s)", (CHANNEL, f"{model_id} {version}"))

    # ----- reads -----------------------------------------------------------------------------------
    @staticmethod
    def _record(row: dict[str, Any], artifacts: dict[str, str]) -> VersionRecord:
        return VersionRecord(
            **row["meta"],
            model_id=row["model_id"],
            version=int(row["version"]),
            created_at=float(row["created_at"]),
            content_hash=row["content_hash"],
            size_bytes=int(row["size_bytes"]),
            artifacts=artifacts,
        )

    def get_version(self, model_id: str, version: int) -> VersionRecord | None:
        """One round trip (a replica following a commit waits on it): the row and its artifacts."""
        rows = self._rows(
            "SELECT v.*, (SELECT coalesce(json_object_agg(a.name, a.blob), '{}'::json) FROM hagil_artifacts a"
            " WHERE a.model_id = v.model_id AND a.version = v.version) AS artifact_blobs"
            " FROM hagil_versions v WHERE v.model_id = %s AND v.version = %s",
            (model_id, version),
        )
        if not rows:
            return None
        return self._record(rows[0], dict(rows[0]["artifact_blobs"]))

    _MODELS = (
        "SELECT m.*, (SELECT count(*) FROM hagil_versions v WHERE v.model_id = m.model_id) AS num_versions"
        " FROM hagil_models m"
    )

    @staticmethod
    def _model(row: dict[str, Any]) -> ModelRecord:
        return ModelRecord(
            model_id=row["model_id"],
            current_version=int(row["current_version"]),
            num_versions=int(row["num_versions"]),
            created_at=float(row["created_at"]),
            updated_at=float(row["updated_at"]),
        )

    def get_model(self, model_id: str) -> ModelRecord | None:
        rows = self._rows(self._MODELS + " WHERE m.model_id = %s", (model_id,))
        return self._model(rows[0]) if rows else None

    def list_models(self) -> list[ModelRecord]:
        return [self._model(r) for r in self._rows(self._MODELS + " ORDER BY m.model_id")]

    def list_versions(self, model_id: str) -> list[VersionRecord]:
        arts: dict[int, dict[str, str]] = {}
        for r in self._rows(
            "SELECT version, name, blob FROM hagil_artifacts WHERE model_id = %s", (model_id,)
        ):
            arts.setdefault(int(r["version"]), {})[r["name"]] = r["blob"]
        rows = self._rows("SELECT * FROM hagil_versions WHERE model_id = %s ORDER BY version", (model_id,))
        return [self._record(r, arts.get(int(r["version"]), {})) for r in rows]

    def referenced_blobs(self) -> set[str]:
        return {r["blob"] for r in self._rows("SELECT DISTINCT blob FROM hagil_artifacts")}

    def current_versions(self) -> dict[str, int]:
        rows = self._rows("SELECT model_id, current_version FROM hagil_models")
        return {r["model_id"]: int(r["current_version"]) for r in rows}

    def rewrites(self) -> dict[str, int]:
        rows = self._rows("SELECT model_id, rewrites FROM hagil_models WHERE rewrites > 0")
        return {r["model_id"]: int(r["rewrites"]) for r in rows}

    # ----- replicas --------------------------------------------------------------------------------
    def watch(
        self,
        on_change: OnChange,
        interval: float = 5.0,
        on_rewrite: OnChange | None = None,
        on_delete: OnDelete | None = None,
    ) -> CatalogueWatcher:
        return PostgresWatcher(self, on_change, interval, on_rewrite, on_delete).start()

    def model_lock(self, model_id: str, timeout: float | None = None) -> AbstractContextManager[int | None]:
        """Yields the lock's database session (its backend pid), which the job table records."""
        return _advisory_lock(self, model_id, timeout)

    def close(self) -> None:
        if self._presence is not None:
            self._presence.close()
        self.pool.close()


def _count_rewrite(db: psycopg.Connection[Any], model_id: str) -> None:
    """Older versions of the model changed (same transaction): count it, tell the replicas on COMMIT."""
    row = db.execute(
        "UPDATE hagil_models SET rewrites = rewrites + 1 WHERE model_id = %s RETURNING rewrites", (model_id,)
    ).fetchone()
    if row is not None:
        db.execute("SELECT pg_notify(%s, %s)", (REWRITES_CHANNEL, f"{model_id} {int(row[0])}"))


@contextmanager
def _advisory_lock(
    catalogue: PostgresCatalogue, model_id: str, timeout: float | None
) -> Iterator[int | None]:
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


class PostgresBlobStore(BlobStore):
    """Blobs as ``bytea`` rows of ``hagil_blobs``, sharing the catalogue's pool."""

    transactional = True  # a delete inside a catalogue batch commits (or rolls back) with it

    def __init__(self, catalogue: PostgresCatalogue) -> None:
        self.catalogue = catalogue
        self.pool = catalogue.pool

    def put(self, data: bytes) -> str:
        digest = content_hash(data)
        fault_point("blob.write")
        with db_errors("storing a blob"), self.catalogue._conn() as conn:
            conn.execute(
                "INSERT INTO hagil_blobs (digest, data, size_bytes, touched_at) VALUES (%s, %s, %s, %s)"
                " ON CONFLICT (digest) DO UPDATE SET touched_at = EXCLUDED.touched_at",
                (digest, data, len(data), time.time()),
            )
        return digest

    def get(self, digest: str) -> bytes:
        with db_errors("reading a blob"), self.pool.connection() as conn:
            row = conn.execute("SELECT data FROM hagil_blobs WHERE digest = %s", (digest,)).fetchone()
        if row is None:
            raise IntegrityError(f"blob {digest} is missing from the database")
        data = bytes(row[0])
        if content_hash(data) != digest:
            raise IntegrityError(f"blob {digest} is corrupt: its bytes no longer match the hash")
        return data

    def delete(self, digest: str) -> None:
        with db_errors("removing a blob"), self.catalogue._conn() as conn:
            conn.execute("DELETE FROM hagil_blobs WHERE digest = %s", (digest,))

    def list_blobs(self) -> Iterator[tuple[str, float, int]]:
        with db_errors("listing blobs"), self.pool.connection() as conn:
            rows = conn.execute(
                "SELECT digest, touched_at, size_bytes FROM hagil_blobs ORDER BY digest"
            ).fetchall()
        for digest, touched, size in rows:
            yield digest, float(touched), int(size)
