"""The registry's schema migrations (Alembic), run programmatically when a catalogue opens.

Revisions live in ``versions/``, one per schema number: ``0001_base`` (models, versions, artifacts;
PostgreSQL's blobs), ``0002_rewrites`` (the per-model rewrite count), ``0003_jobs`` (the job table).
Alembic records the revision in ``alembic_version`` (SQLite) / ``hagil_alembic_version``
(PostgreSQL). Every revision also writes its schema number where the releases before Alembic kept
it, ``PRAGMA user_version`` and ``hagil_schema``: so those releases still refuse a newer schema,
and a registry written by one of them is recognised here. Such a registry has the number but no
Alembic revision: ``upgrade`` stamps the revision of that number (the schema is the one the number
says, exactly: tests/test_registry_schema.py), then upgrades from there.

Adding a revision: copy the newest file in ``versions/`` (``script.py.mako`` is the template), point
its ``down_revision`` at that one, end its ``upgrade`` with ``mark(op, N, ...)``; add it to
``REVISIONS``; raise ``schema.SCHEMA_VERSION`` to N and change ``schema.tables`` to match; the DDL
is in the revision only (SQLite ALTERs: ``op.batch_alter_table``, which copies the table).

A catalogue calls ``upgrade`` in a transaction that serialises its openers (SQLite: ``BEGIN
IMMEDIATE``; PostgreSQL: an advisory lock); when its schema is current (``current()``), it skips
Alembic altogether (not even imported), so opening a registry stays a few statements.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sqlalchemy import Connection, text

from hagil_service.common.errors import FailedPreconditionError
from hagil_service.registry.schema import POSTGRES_PREFIX, SCHEMA_VERSION

# Alembic logs at INFO what it sets up (on import) and runs: the server's log would show a dozen
# lines at every new registry; its warnings and errors still show
logging.getLogger("alembic").setLevel(logging.WARNING)

if TYPE_CHECKING:
    from alembic.config import Config

HERE = Path(__file__).resolve().parent
REVISIONS = {1: "0001_base", 2: "0002_rewrites", 3: "0003_jobs"}
"""Schema number -> the Alembic revision that brings a registry to it."""
HEAD = REVISIONS[SCHEMA_VERSION]
LEGACY_TABLE = POSTGRES_PREFIX + "schema"  # PostgreSQL's schema numbers before Alembic


def prefix_of(conn: Connection) -> str:
    return POSTGRES_PREFIX if conn.dialect.name == "postgresql" else ""


def version_table(conn: Connection) -> str:
    return prefix_of(conn) + "alembic_version"


def current() -> tuple[int, str]:
    """(schema number, Alembic revision) of a registry that needs no migration."""
    return SCHEMA_VERSION, HEAD


def sqlite_schema(conn: Connection) -> tuple[int, str | None]:
    """(``PRAGMA user_version``, Alembic revision or None) of a SQLite catalogue; reads only."""
    number, has = conn.exec_driver_sql(
        "SELECT (SELECT user_version FROM pragma_user_version),"
        " (SELECT count(*) FROM sqlite_master WHERE type = 'table' AND name = 'alembic_version')"
    ).one()
    number = int(number or 0)
    if not has:
        return number, None
    return number, conn.exec_driver_sql("SELECT version_num FROM alembic_version").scalar()


def postgres_schema(conn: Connection) -> tuple[int, str | None]:
    """(newest number in ``hagil_schema``, Alembic revision or None) of a PostgreSQL registry."""
    legacy, alembic = conn.execute(
        text("SELECT to_regclass(:a) IS NOT NULL, to_regclass(:b) IS NOT NULL"),
        {"a": LEGACY_TABLE, "b": version_table(conn)},
    ).one()
    number = f"(SELECT coalesce(max(version), 0) FROM {LEGACY_TABLE})" if legacy else "0"
    revision = f"(SELECT version_num FROM {version_table(conn)})" if alembic else "NULL"
    found, current = conn.exec_driver_sql(f"SELECT {number}, {revision}").one()
    return int(found or 0), current


def schema_of(conn: Connection) -> tuple[int, str | None]:
    return postgres_schema(conn) if conn.dialect.name == "postgresql" else sqlite_schema(conn)


def check(found: tuple[int, str | None], where: str) -> None:
    """Refuse a schema newer than this code knows (FailedPreconditionError)."""
    number, revision = found
    if number > SCHEMA_VERSION:
        raise FailedPreconditionError(
            f"{where} has registry schema {number}; this hagil-service reads up to {SCHEMA_VERSION}"
        )
    if revision is not None and revision not in REVISIONS.values():
        raise FailedPreconditionError(
            f"{where} has registry schema revision {revision!r}, which this hagil-service does not know "
            f"(it reads up to {HEAD}, schema {SCHEMA_VERSION})"
        )


def _config(conn: Connection) -> Config:
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(HERE))
    cfg.attributes["connection"] = conn
    cfg.attributes["version_table"] = version_table(conn)
    return cfg


def upgrade(conn: Connection, where: str | Path) -> tuple[int, str]:
    """Bring the registry on ``conn`` to the newest schema, inside the caller's transaction (which
    serialises openers); returns ``current()``. A registry from before Alembic is stamped first."""
    from alembic import command

    found = schema_of(conn)
    check(found, str(where))
    number, revision = found
    if found == current():
        return current()
    cfg = _config(conn)
    if number > 0 and revision != REVISIONS[number]:
        # written (or last changed) by a release before Alembic: its number says which revision the
        # schema is (the number is authoritative: those releases never wrote a revision)
        command.stamp(cfg, REVISIONS[number], purge=True)
    command.upgrade(cfg, "head")
    return current()


def mark(op: Any, number: int, description: str) -> None:
    """A revision's last step: its schema number where the releases before Alembic read it."""
    conn = op.get_bind()
    if conn.dialect.name == "postgresql":
        conn.execute(
            text(f"INSERT INTO {LEGACY_TABLE} (version, description) VALUES (:n, :d)"),
            {"n": number, "d": description},
        )
    else:
        conn.exec_driver_sql(f"PRAGMA user_version={int(number)}")


def unmark(op: Any, number: int) -> None:
    """A downgrade's last step: the schema number back to the one before ``number``."""
    conn = op.get_bind()
    if conn.dialect.name == "postgresql":
        conn.execute(text(f"DELETE FROM {LEGACY_TABLE} WHERE version >= :n"), {"n": number})
    else:
        conn.exec_driver_sql(f"PRAGMA user_version={int(number) - 1}")
