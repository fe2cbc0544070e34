"""The registry as the hand-written SQL catalogues (before SQLAlchemy and Alembic) left it: "v-today".

The DDL below is copied verbatim from that code (SQLite's ``_SCHEMA``, written with ``PRAGMA
user_version=3``; PostgreSQL's migrations 1-3, recorded in ``hagil_schema``), and the rows are written
with its statements (metadata as ``model_dump_json`` text in SQLite, ``jsonb`` in PostgreSQL), so
tests/test_registry_schema.py can check that the new code opens such a registry in place.
``schema_of`` is what SQLAlchemy's inspector sees of a database's registry tables.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path
from typing import Any

import psycopg
from psycopg.types.json import Jsonb
from sqlalchemy import create_engine, inspect

from hagil_service.registry import VersionMeta
from hagil_service.registry.storage import LocalBlobStore, content_hash

# ----- v-today: the DDL of the code this replaced, verbatim ------------------------------------------
V_TODAY_SQLITE = """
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

V_TODAY_POSTGRES = [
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
V_TODAY_SCHEMA_TABLE = (
    "CREATE TABLE IF NOT EXISTS hagil_schema (version integer PRIMARY KEY, description text NOT NULL,"
    " applied_at timestamptz NOT NULL DEFAULT now())"
)

# ----- the rows: two models, three versions, a rewrite, jobs in every state that matters ----------
META = {
    1: VersionMeta(class_names=["a", "b"], new_classes=["a", "b"], strategy="icarl", epochs=3, note="first"),
    2: VersionMeta(
        class_names=["a", "b", "c"],
        new_classes=["c"],
        parent_version=1,
        strategy="icarl",
        strategy_params={"memory": 200, "lr": 0.01},
        accuracy={"overall": 0.9, "per_class": {"a": 1.0, "c": 0.8}, "samples": 30},
        extra={"nested": {"k": [1, 2]}},
    ),
}
BLOBS = {"w1": b"weights one", "h1": b"held out one", "w2": b"weights two", "z": b"other model"}
# (model, version, created_at, meta, {artifact: blob key})
VERSIONS = [
    ("m", 1, 1_700_000_001.5, META[1], {"learner": "w1", "holdout": "h1"}),
    ("m", 2, 1_700_000_002.25, META[2], {"learner": "w2", "holdout": "h1"}),
    ("z", 1, 1_700_000_003.0, META[1], {"learner": "z"}),
]
# (model, current, next, created, updated, rewrites)
MODELS = [("m", 2, 4, 1_700_000_001.5, 1_700_000_002.25, 1), ("z", 1, 2, 1_700_000_003.0, 1_700_000_003.0, 0)]
# (job_id, model, operation, replica, state, reason, version, created, started, finished, heartbeat)
JOBS = [
    ("j1", "m", "add", "r1", "committed", "", 2, 10.0, 11.0, 12.0, 12.0),
    ("j2", "m", "update", "r2", "failed", "replica r2 stopped", 0, 13.0, 14.0, 15.0, 14.5),
    ("j3", "z", "add", "r1", "queued", "", 0, 16.0, None, None, 9e9),
]


def _size(arts: dict[str, str]) -> int:
    return sum(len(BLOBS[k]) for k in arts.values())


def _hashes(arts: dict[str, str]) -> dict[str, str]:
    return {name: content_hash(BLOBS[k]) for name, k in arts.items()}


def write_v_today_sqlite(data: Path) -> None:
    """A data directory as the release before left it: its catalogue file and its blob files."""
    blobs = LocalBlobStore(data / "blobs")
    for value in BLOBS.values():
        blobs.put(value)
    db = sqlite3.connect(data / "registry.sqlite3", isolation_level=None)
    db.execute("PRAGMA journal_mode=WAL")
    db.execute("BEGIN IMMEDIATE")
    for stmt in filter(str.strip, V_TODAY_SQLITE.split(";")):
        db.execute(stmt)
    db.execute("PRAGMA user_version=3")
    db.executemany(
        "INSERT INTO models (model_id, current_version, next_version, created_at, updated_at, rewrites)"
        " VALUES (?, ?, ?, ?, ?, ?)",
        MODELS,
    )
    for model, number, created, meta, arts in VERSIONS:
        db.execute(
            "INSERT INTO versions (model_id, version, created_at, content_hash, size_bytes, meta)"
            " VALUES (?, ?, ?, ?, ?, ?)",
            (
                model,
                number,
                created,
                content_hash(BLOBS[arts["learner"]]),
                _size(arts),
                meta.model_dump_json(),
            ),
        )
        db.executemany(
            "INSERT INTO artifacts (model_id, version, name, blob) VALUES (?, ?, ?, ?)",
            [(model, number, n, b) for n, b in sorted(_hashes(arts).items())],
        )
    db.executemany(
        "INSERT INTO jobs (job_id, model_id, operation, replica, state, reason, version, created_at,"
        " started_at, finished_at, heartbeat_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
        JOBS,
    )
    db.execute("COMMIT")
    db.close()


def write_v_today_postgres(url: str) -> None:
    with psycopg.connect(url, autocommit=True) as conn, conn.transaction():
        conn.execute(V_TODAY_SCHEMA_TABLE)
        for number, description, sql in V_TODAY_POSTGRES:
            conn.execute(sql)  # type: ignore[arg-type]
            conn.execute(
                "INSERT INTO hagil_schema (version, description) VALUES (%s, %s)", (number, description)
            )
        for value in BLOBS.values():
            conn.execute(
                "INSERT INTO hagil_blobs (digest, data, size_bytes, touched_at) VALUES (%s, %s, %s, %s)",
                (content_hash(value), value, len(value), 1_700_000_000.0),
            )
        conn.cursor().executemany(
            "INSERT INTO hagil_models (model_id, current_version, next_version, created_at, updated_at,"
            " rewrites) VALUES (%s, %s, %s, %s, %s, %s)",
            MODELS,
        )
        for model, number, created, meta, arts in VERSIONS:
            conn.execute(
                "INSERT INTO hagil_versions (model_id, version, created_at, content_hash, size_bytes, meta)"
                " VALUES (%s, %s, %s, %s, %s, %s)",
                (model, number, created, content_hash(BLOBS[arts["learner"]]), _size(arts),
                 Jsonb(meta.model_dump(mode="json"))),
            )  # fmt: skip
            conn.cursor().executemany(
                "INSERT INTO hagil_artifacts (model_id, version, name, blob) VALUES (%s, %s, %s, %s)",
                [(model, number, n, b) for n, b in sorted(_hashes(arts).items())],
            )
        conn.cursor().executemany(
            "INSERT INTO hagil_jobs (job_id, model_id, operation, replica, state, reason, version,"
            " created_at, started_at, finished_at, heartbeat_at)"
            " VALUES (%s, %s, %s, %s, %s, %s, %s, %s, %s, %s, %s)",
            JOBS,
        )


def schema_of(url: str) -> dict[str, Any]:
    """Everything SQLAlchemy's inspector sees of the registry's tables (not Alembic's own)."""
    engine = create_engine(url)
    try:
        insp = inspect(engine)
        out: dict[str, Any] = {}
        for table in sorted(insp.get_table_names()):
            if table.endswith("alembic_version"):
                continue
            out[table] = {
                "columns": [{**c, "type": str(c["type"])} for c in insp.get_columns(table)],
                "pk": insp.get_pk_constraint(table),
                "fks": sorted(insp.get_foreign_keys(table), key=str),
                "indexes": sorted(insp.get_indexes(table), key=str),
                "unique": sorted(insp.get_unique_constraints(table), key=str),
                "checks": sorted(  # the SQL text as written, but for its line breaks
                    (
                        {**c, "sqltext": " ".join(c["sqltext"].split())}
                        for c in insp.get_check_constraints(table)
                    ),
                    key=str,
                ),
            }
        return out
    finally:
        engine.dispose()
