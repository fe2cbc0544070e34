"""The registry's tables, described once for SQLite and PostgreSQL (SQLAlchemy Core, no ORM).

Both databases hold the same tables under different names: the SQLite file is the registry's own
(``models``, ``versions``, ...), a PostgreSQL database may be shared, so there every table starts
with ``hagil_`` (and the blobs live there too, ``hagil_blobs``). ``tables(prefix)`` gives the
``Table`` objects the catalogue's statements are built from (registry/sqlcatalogue.py).

These describe what the queries need (names and types); the DDL, constraints included, is the
migrations' (registry/migrations/), which create and change the schema revision by revision.
``SCHEMA_VERSION`` is the number of the newest revision: it is also written where the releases
before Alembic looked for it (SQLite's ``PRAGMA user_version``, PostgreSQL's ``hagil_schema``), so
an older hagil-service keeps refusing a schema newer than it knows.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cache
from typing import Any

from sqlalchemy import (
    BigInteger,
    Column,
    Dialect,
    Double,
    Integer,
    LargeBinary,
    MetaData,
    Table,
    Text,
    TypeDecorator,
)
from sqlalchemy.ext.compiler import compiles
from sqlalchemy.sql.compiler import SQLCompiler
from sqlalchemy.sql.functions import FunctionElement
from sqlalchemy.types import TypeEngine

SCHEMA_VERSION = 3  # 1: models, versions, artifacts (+ blobs); 2: models.rewrites; 3: the job table
POSTGRES_PREFIX = "hagil_"
BIGINT = BigInteger().with_variant(Integer(), "sqlite")  # SQLite: INTEGER is 64-bit already
SECONDS: TypeEngine[float] = (
    Double()
)  # seconds since the epoch (REAL in SQLite, double precision in PostgreSQL)


class MetaJSON(TypeDecorator[Any]):
    """A version's metadata: ``jsonb`` in PostgreSQL, JSON text in SQLite; binds a ``VersionMeta``
    (or a dict), reads back a dict."""

    impl = Text
    cache_ok = True

    def load_dialect_impl(self, dialect: Dialect) -> TypeEngine[Any]:
        if dialect.name != "postgresql":
            return dialect.type_descriptor(Text())
        from sqlalchemy.dialects.postgresql import JSONB  # not imported by SQLite-only processes

        return dialect.type_descriptor(JSONB())

    def process_bind_param(self, value: Any, dialect: Dialect) -> Any:
        if value is None:
            return None
        if dialect.name == "postgresql":
            return value.model_dump(mode="json") if hasattr(value, "model_dump") else value
        return value.model_dump_json() if hasattr(value, "model_dump_json") else json.dumps(value)

    def process_result_value(self, value: Any, dialect: Dialect) -> Any:
        return json.loads(value) if isinstance(value, str) else value


class db_now(FunctionElement[float]):  # noqa: N801 - reads as the SQL function it renders
    """The database's clock, seconds since the epoch (the job table's times)."""

    type = SECONDS
    inherit_cache = True


@compiles(db_now, "sqlite")
def _now_sqlite(element: db_now, compiler: SQLCompiler, **kw: Any) -> str:
    return "((julianday('now') - 2440587.5) * 86400.0)"


@compiles(db_now, "postgresql")
def _now_postgres(element: db_now, compiler: SQLCompiler, **kw: Any) -> str:
    return "extract(epoch from clock_timestamp())::double precision"


@dataclass(frozen=True)
class Tables:
    models: Table
    versions: Table
    artifacts: Table
    jobs: Table
    blobs: Table


@cache
def tables(prefix: str = "") -> Tables:
    """The registry's tables named ``<prefix><name>`` ("" for SQLite, "hagil_" for PostgreSQL);
    built once per prefix and shared by every catalogue (they are only read)."""
    md = MetaData()
    models = Table(
        prefix + "models",
        md,
        Column("model_id", Text, primary_key=True),
        Column("current_version", BIGINT, nullable=False),
        Column("next_version", BIGINT, nullable=False),
        Column("created_at", SECONDS, nullable=False),
        Column("updated_at", SECONDS, nullable=False),
        Column("rewrites", BIGINT, nullable=False),
    )
    versions = Table(
        prefix + "versions",
        md,
        Column("model_id", Text, primary_key=True),
        Column("version", BIGINT, primary_key=True),
        Column("created_at", SECONDS, nullable=False),
        Column("content_hash", Text, nullable=False),
        Column("size_bytes", BIGINT, nullable=False),
        Column("meta", MetaJSON, nullable=False),
    )
    artifacts = Table(
        prefix + "artifacts",
        md,
        Column("model_id", Text, primary_key=True),
        Column("version", BIGINT, primary_key=True),
        Column("name", Text, primary_key=True),
        Column("blob", Text, nullable=False),
    )
    jobs = Table(
        prefix + "jobs",
        md,
        Column("seq", BIGINT, primary_key=True, autoincrement=True),
        Column("job_id", Text, nullable=False, unique=True),
        Column("model_id", Text, nullable=False),
        Column("operation", Text, nullable=False),
        Column("replica", Text, nullable=False),
        Column("state", Text, nullable=False),
        Column("reason", Text, nullable=False),
        Column("version", BIGINT, nullable=False),
        Column("created_at", SECONDS, nullable=False),
        Column("started_at", SECONDS),
        Column("finished_at", SECONDS),
        Column("heartbeat_at", SECONDS, nullable=False),
        Column("lock_session", Integer),
        Column("replica_session", Integer),
    )
    blobs = Table(  # PostgreSQL only (SQLite's blobs are files: storage.LocalBlobStore)
        prefix + "blobs",
        md,
        Column("digest", Text, primary_key=True),
        Column("data", LargeBinary, nullable=False),
        Column("size_bytes", BIGINT, nullable=False),
        Column("touched_at", SECONDS, nullable=False),
    )
    return Tables(models, versions, artifacts, jobs, blobs)
