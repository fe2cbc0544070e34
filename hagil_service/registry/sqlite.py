"""The embedded catalogue: one SQLite file (standard library), WAL mode, fully synchronous commits."""

from __future__ import annotations

import json
import sqlite3
import threading
from collections.abc import Iterator
from contextlib import AbstractContextManager, contextmanager
from pathlib import Path
from typing import Any

from hagil_service.common.errors import FailedPreconditionError, NotFoundError
from hagil_service.registry.deletion import ModelRemoval
from hagil_service.registry.faults import fault_point, storage_errors
from hagil_service.registry.jobs import SQLJobTable, job_lost
from hagil_service.registry.storage import Catalogue, VersionConflictError
from hagil_service.registry.types import ModelRecord, VersionMeta, VersionRecord
from hagil_service.registry.watch import CatalogueWatcher, CounterWatcher, FileModelLock, OnChange, OnDelete

SCHEMA_VERSION = 3  # 2: models.rewrites (erasure reaches other replicas); 3: the job table (registry/jobs.py)
MIN_READ_SCHEMA = 1  # read-only commands read the versions, which schemas 2 and 3 left as they were
_SCHEMA = """
CREATE TABLE IF NOT EXISTS models (
    model_id        TEXT PRIMARY KEY,
    current_version INTEGER NOT NULL DEFAULT 0,
    next_version    INTEGER NOT NULL DEFAULT 1,
    created_at      REAL NOT NULL,
    updated_at      REAL NOT NULL,
    rewrites        INTEGER NOT NULL DEFAULT 0
);
CREATE TABLE IF NOT EXISTS versions (
    model_id     TEXT NOT NULL REFERENCES models(model_id),
    version      INTEGER NOT NULL,
    created_at   REAL NOT NULL,
    content_hash TEXT NOT NULL,
    size_bytes   INTEGER NOT NULL,
    meta         TEXT NOT NULL,
    PRIMARY KEY (model_id, version)
);
CREATE TABLE IF NOT EXISTS artifacts (
    model_id TEXT NOT NULL,
    version  INTEGER NOT NULL,
    name     TEXT NOT NULL,
    blob     TEXT NOT NULL,
    PRIMARY KEY (model_id, version, name),
    FOREIGN KEY (model_id, version) REFERENCES versions(model_id, version) ON DELETE CASCADE
);
CREATE INDEX IF NOT EXISTS artifacts_blob ON artifacts(blob);
"""
_JOBS_SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    seq          INTEGER PRIMARY KEY AUTOINCREMENT,
    job_id       TEXT NOT NULL UNIQUE,
    model_id     TEXT NOT NULL,
    operation    TEXT NOT NULL,
    replica      TEXT NOT NULL,
    state        TEXT NOT NULL CHECK (state IN ('queued', 'running', 'committed', 'validated', 'failed',
                                                'cancelled')),
    reason       TEXT NOT NULL DEFAULT '',
    version      INTEGER NOT NULL DEFAULT 0,
    created_at   REAL NOT NULL,
    started_at   REAL,
    finished_at  REAL,
    heartbeat_at REAL NOT NULL,
    lock_session INTEGER,
    replica_session INTEGER
);
CREATE INDEX IF NOT EXISTS jobs_open ON jobs(model_id, state, seq);
"""
_SCHEMA += _JOBS_SCHEMA
_UPGRADES = {
    2: ("ALTER TABLE models ADD COLUMN rewrites INTEGER NOT NULL DEFAULT 0",),
    3: tuple(filter(str.strip, _JOBS_SCHEMA.split(";"))),
}
"""Schema version -> the statements that bring a file of the version before up to it."""


class SQLiteCatalogue(SQLJobTable, Catalogue):
    """Catalogue in ``path``. One connection guarded by a lock; other processes (the CLI) may open the
    same file, SQLite's own locking keeps them consistent."""

    def __init__(self, path: str | Path, timeout: float = 30.0, *, read_only: bool = False) -> None:
        """``read_only``: open without writing anything (``hagil registry list``, ``gc --dry-run``),
        so those still work on a full disk or while another process holds the write lock. A writer
        runs the schema transaction only when the file's schema is older than this code's."""
        self.path = Path(path)
        self.read_only = read_only
        self._lock = threading.RLock()
        self._batch_thread: int | None = None  # the thread whose ``batch`` holds the connection
        if read_only:
            if not self.path.is_file():
                raise FailedPreconditionError(f"no registry catalogue at {self.path}")
            self._db = sqlite3.connect(
                f"{self.path.resolve().as_uri()}?mode=ro",
                uri=True,
                timeout=timeout,
                isolation_level=None,
                check_same_thread=False,
            )
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._db = sqlite3.connect(
                self.path, timeout=timeout, isolation_level=None, check_same_thread=False
            )
        self._db.row_factory = sqlite3.Row
        found = self._db.execute("PRAGMA user_version").fetchone()[0]
        if found > SCHEMA_VERSION:
            raise FailedPreconditionError(
                f"{self.path} has registry schema {found}; this hagil-service reads up to {SCHEMA_VERSION}"
            )
        self._counts_rewrites = found >= 2  # schema 1 (read-only, not upgraded): no rewrite count
        if read_only:
            if found < MIN_READ_SCHEMA:
                raise FailedPreconditionError(
                    f"{self.path} has registry schema {found}; open it once read-write to upgrade it"
                )
            return
        if self._db.execute("PRAGMA journal_mode").fetchone()[0].lower() != "wal":
            self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")
        self._db.execute("PRAGMA foreign_keys=ON")
        if found < SCHEMA_VERSION:
            with self._tx():
                if found == 0:  # a new file: the whole schema
                    for stmt in filter(str.strip, _SCHEMA.split(";")):
                        self._db.execute(stmt)
                for version in range(found + 1, SCHEMA_VERSION + 1) if found else ():
                    for stmt in _UPGRADES[version]:
                        self._db.execute(stmt)
                self._db.execute(f"PRAGMA user_version={SCHEMA_VERSION}")
            self._counts_rewrites = True

    @contextmanager
    def _tx(self) -> Iterator[sqlite3.Connection]:
        """BEGIN IMMEDIATE ... COMMIT; any exception rolls the whole transaction back. Inside this
        thread's ``batch`` it joins the batch's transaction."""
        with self._lock:
            if self._batch_thread == threading.get_ident():
                yield self._db
                return
            self._db.execute("BEGIN IMMEDIATE")
            try:
                yield self._db
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
            self._db.execute("COMMIT")

    @contextmanager
    def batch(self) -> Iterator[None]:
        """One transaction for this thread's writes in the block (the connection is this thread's
        meanwhile: other threads' reads and writes wait)."""
        with self._lock:
            if self._batch_thread == threading.get_ident():
                yield
                return
            with storage_errors("starting a registry transaction"):
                self._db.execute("BEGIN IMMEDIATE")
            self._batch_thread = threading.get_ident()
            try:
                yield
            except BaseException:
                self._batch_thread = None
                self._db.execute("ROLLBACK")
                raise
            self._batch_thread = None
            with storage_errors("committing a registry transaction"):
                try:
                    self._db.execute("COMMIT")
                except BaseException:
                    if self._db.in_transaction:
                        self._db.execute("ROLLBACK")
                    raise

    def _query(self, sql: str, args: tuple[Any, ...] = ()) -> list[sqlite3.Row]:
        with self._lock:
            return self._db.execute(sql, args).fetchall()

    # ----- jobs (registry/jobs.py) -----------------------------------------------------------------
    _JOBS_TABLE = "jobs"
    _NOW = "((julianday('now') - 2440587.5) * 86400.0)"

    def _job_rows(self, sql: str, args: tuple[Any, ...] = (), *, write: bool = False) -> list[dict[str, Any]]:
        with storage_errors("writing the job table" if write else "reading the job table"):
            if not write:
                return [dict(r) for r in self._query(sql, args)]
            with self._tx() as db:
                return [dict(r) for r in db.execute(sql, args).fetchall()]

    def _commit_job(self, db: sqlite3.Connection, job_id: str, version: int) -> None:
        cur = db.execute(
            self._sql("UPDATE jobs SET state = 'committed', version = ?, finished_at = {now}"
                      " WHERE job_id = ? AND state = 'running'"),
            (version, job_id),
        )  # fmt: skip
        if cur.rowcount != 1:
            rows = db.execute("SELECT * FROM jobs WHERE job_id = ?", (job_id,)).fetchall()
            raise job_lost(job_id, self.job_of(dict(rows[0])) if rows else None)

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
        with self._tx() as db:
            row = db.execute(
                "SELECT current_version, next_version FROM models WHERE model_id = ?", (model_id,)
            ).fetchone()
            current = 0 if row is None else int(row["current_version"])
            if expect_current is not None and current != expect_current:
                raise VersionConflictError(
                    f"model {model_id!r} changed meanwhile: its current version is {current}, "
                    f"expected {expect_current}"
                )
            if row is None:
                db.execute(
                    "INSERT INTO models (model_id, created_at, updated_at) VALUES (?, ?, ?)",
                    (model_id, created_at, created_at),
                )
                number = 1
            else:
                number = int(row["next_version"])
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
                "INSERT INTO versions (model_id, version, created_at, content_hash, size_bytes, meta)"
                " VALUES (?, ?, ?, ?, ?, ?)",
                (model_id, number, created_at, content_hash, size_bytes, meta.model_dump_json()),
            )
            db.executemany(
                "INSERT INTO artifacts (model_id, version, name, blob) VALUES (?, ?, ?, ?)",
                [(model_id, number, name, blob) for name, blob in sorted(artifacts.items())],
            )
            db.execute(
                "UPDATE models SET current_version = ?, next_version = ?, updated_at = ? WHERE model_id = ?",
                (number, number + 1, created_at, model_id),
            )
            if job_id:
                self._commit_job(db, job_id, number)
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
        with self._tx() as db:
            cur = db.execute(
                "UPDATE versions SET content_hash = ?, size_bytes = ?, meta = ?"
                " WHERE model_id = ? AND version = ?",
                (content_hash, size_bytes, meta.model_dump_json(), model_id, version),
            )
            if cur.rowcount != 1:
                raise NotFoundError(f"model {model_id!r} has no version {version}")
            db.execute("UPDATE models SET rewrites = rewrites + 1 WHERE model_id = ?", (model_id,))
            db.execute("DELETE FROM artifacts WHERE model_id = ? AND version = ?", (model_id, version))
            db.executemany(
                "INSERT INTO artifacts (model_id, version, name, blob) VALUES (?, ?, ?, ?)",
                [(model_id, version, name, blob) for name, blob in sorted(artifacts.items())],
            )

    def delete_versions(self, model_id: str, versions: list[int]) -> None:
        if not versions:
            return
        with self._tx() as db:
            row = db.execute("SELECT current_version FROM models WHERE model_id = ?", (model_id,)).fetchone()
            if row is not None and int(row["current_version"]) in versions:
                raise FailedPreconditionError(f"version {row['current_version']} of {model_id!r} is current")
            db.executemany(
                "DELETE FROM versions WHERE model_id = ? AND version = ?", [(model_id, v) for v in versions]
            )
            db.execute("UPDATE models SET rewrites = rewrites + 1 WHERE model_id = ?", (model_id,))

    def delete_model(self, model_id: str) -> ModelRemoval:
        with self._tx() as db:
            if db.execute("SELECT 1 FROM models WHERE model_id = ?", (model_id,)).fetchone() is None:
                raise NotFoundError(f"model {model_id!r} does not exist")
            used = {
                r["blob"] for r in db.execute("SELECT blob FROM artifacts WHERE model_id = ?", (model_id,))
            }
            db.execute("DELETE FROM artifacts WHERE model_id = ?", (model_id,))
            versions = db.execute("DELETE FROM versions WHERE model_id = ?", (model_id,)).rowcount
            jobs = db.execute("DELETE FROM jobs WHERE model_id = ?", (model_id,)).rowcount
            db.execute("DELETE FROM models WHERE model_id = ?", (model_id,))
            fault_point("catalogue.commit")
            still = {r["blob"] for r in db.execute("SELECT DISTINCT blob FROM artifacts")}
            return ModelRemoval(versions, jobs, used - still)

    def copy_version(self, record: VersionRecord) -> None:
        meta = VersionMeta(**record.model_dump(include=set(VersionMeta.model_fields)))
        with self._tx() as db:
            db.execute(
                "INSERT OR IGNORE INTO models (model_id, created_at, updated_at) VALUES (?, ?, ?)",
                (record.model_id, record.created_at, record.created_at),
            )
            db.execute(
                "INSERT INTO versions (model_id, version, created_at, content_hash, size_bytes, meta)"
                " VALUES (?, ?, ?, ?, ?, ?)",
                (record.model_id, record.version, record.created_at, record.content_hash,
                 record.size_bytes, meta.model_dump_json()),
            )  # fmt: skip
            db.executemany(
                "INSERT INTO artifacts (model_id, version, name, blob) VALUES (?, ?, ?, ?)",
                [(record.model_id, record.version, n, b) for n, b in sorted(record.artifacts.items())],
            )
            db.execute(
                "UPDATE models SET next_version = max(next_version, ?) WHERE model_id = ?",
                (record.version + 1, record.model_id),
            )

    def set_current_pointer(self, model_id: str, version: int, created_at: float, updated_at: float) -> None:
        with self._tx() as db:
            found = db.execute(
                "SELECT 1 FROM versions WHERE model_id = ? AND version = ?", (model_id, version)
            ).fetchone()
            if found is None:
                raise FailedPreconditionError(f"model {model_id!r} has no version {version} to make current")
            db.execute(
                "UPDATE models SET current_version = ?, created_at = ?, updated_at = ? WHERE model_id = ?",
                (version, created_at, updated_at, model_id),
            )

    # ----- reads -----------------------------------------------------------------------------------
    def _record(self, row: sqlite3.Row, artifacts: dict[str, str]) -> VersionRecord:
        meta = json.loads(row["meta"])
        return VersionRecord(
            **meta,
            model_id=row["model_id"],
            version=int(row["version"]),
            created_at=float(row["created_at"]),
            content_hash=row["content_hash"],
            size_bytes=int(row["size_bytes"]),
            artifacts=artifacts,
        )

    def _artifacts(self, model_id: str) -> dict[int, dict[str, str]]:
        out: dict[int, dict[str, str]] = {}
        for r in self._query("SELECT version, name, blob FROM artifacts WHERE model_id = ?", (model_id,)):
            out.setdefault(int(r["version"]), {})[r["name"]] = r["blob"]
        return out

    def get_version(self, model_id: str, version: int) -> VersionRecord | None:
        rows = self._query("SELECT * FROM versions WHERE model_id = ? AND version = ?", (model_id, version))
        if not rows:
            return None
        arts = self._query(
            "SELECT name, blob FROM artifacts WHERE model_id = ? AND version = ?", (model_id, version)
        )
        return self._record(rows[0], {r["name"]: r["blob"] for r in arts})

    def _model(self, row: sqlite3.Row) -> ModelRecord:
        return ModelRecord(
            model_id=row["model_id"],
            current_version=int(row["current_version"]),
            num_versions=int(row["num_versions"]),
            created_at=float(row["created_at"]),
            updated_at=float(row["updated_at"]),
        )

    _MODELS = (
        "SELECT m.*, (SELECT COUNT(*) FROM versions v WHERE v.model_id = m.model_id) AS num_versions"
        " FROM models m"
    )

    def get_model(self, model_id: str) -> ModelRecord | None:
        rows = self._query(self._MODELS + " WHERE m.model_id = ?", (model_id,))
        return self._model(rows[0]) if rows else None

    def list_models(self) -> list[ModelRecord]:
        return [self._model(r) for r in self._query(self._MODELS + " ORDER BY m.model_id")]

    def list_versions(self, model_id: str) -> list[VersionRecord]:
        arts = self._artifacts(model_id)
        rows = self._query("SELECT * FROM versions WHERE model_id = ? ORDER BY version", (model_id,))
        return [self._record(r, arts.get(int(r["version"]), {})) for r in rows]

    def referenced_blobs(self) -> set[str]:
        return {r["blob"] for r in self._query("SELECT DISTINCT blob FROM artifacts")}

    def data_version(self) -> int:
        """Moves whenever another connection (another process) committed to the file."""
        with self._lock:
            return int(self._db.execute("PRAGMA data_version").fetchone()[0])

    def watch(
        self,
        on_change: OnChange,
        interval: float = 5.0,
        on_rewrite: OnChange | None = None,
        on_delete: OnDelete | None = None,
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
        ).start()

    def rewrites(self) -> dict[str, int]:
        if not self._counts_rewrites:
            return {}
        rows = self._query("SELECT model_id, rewrites FROM models WHERE rewrites > 0")
        return {r["model_id"]: int(r["rewrites"]) for r in rows}

    def model_lock(self, model_id: str, timeout: float | None = None) -> AbstractContextManager[int | None]:
        """An flock beside the file, so processes sharing it (replicas on one machine) agree."""
        return FileModelLock(self.path.parent / "locks").hold(model_id, timeout)

    def close(self) -> None:
        with self._lock:
            self._db.close()
