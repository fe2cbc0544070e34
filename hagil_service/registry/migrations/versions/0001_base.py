"""Schema 1: models, versions, artifacts (and, on PostgreSQL, the blobs).

Revision ID: 0001_base
Revises:
Create Date: 2026-12-21

The baseline: exactly the tables the releases before Alembic created (their SQLite ``_SCHEMA`` and
PostgreSQL migration 1), so a registry they wrote is this revision, or a later one, as it stands
(``migrations.upgrade`` stamps it). Frozen: later changes are new revisions.
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects.postgresql import BYTEA, DOUBLE_PRECISION, JSONB

from hagil_service.registry.migrations import LEGACY_TABLE, mark, prefix_of

revision = "0001_base"
down_revision = None
branch_labels = None
depends_on = None

BIGINT = sa.BigInteger().with_variant(sa.Integer(), "sqlite")
SECONDS: sa.types.TypeEngine[float] = DOUBLE_PRECISION().with_variant(sa.REAL(), "sqlite")
JSON_TEXT = sa.Text().with_variant(JSONB(), "postgresql")


def pg_check(sqltext: str, name: str) -> sa.CheckConstraint:
    """A CHECK only PostgreSQL gets (SQLite's tables never had them), under PostgreSQL's own name."""
    return sa.CheckConstraint(sqltext, name=name).ddl_if(dialect="postgresql")


def upgrade() -> None:
    conn = op.get_bind()
    p = prefix_of(conn)
    pg = conn.dialect.name == "postgresql"
    if pg:  # the releases before Alembic created it first, in the same transaction
        op.execute(
            f"CREATE TABLE IF NOT EXISTS {LEGACY_TABLE} (version integer PRIMARY KEY,"
            " description text NOT NULL, applied_at timestamptz NOT NULL DEFAULT now())"
        )
    op.create_table(
        p + "models",
        sa.Column("model_id", sa.Text(), primary_key=True, nullable=True),  # SQLite: as it was
        sa.Column("current_version", BIGINT, nullable=False, server_default=sa.text("0")),
        sa.Column("next_version", BIGINT, nullable=False, server_default=sa.text("1")),
        sa.Column("created_at", SECONDS, nullable=False),
        sa.Column("updated_at", SECONDS, nullable=False),
        pg_check("current_version >= 0", f"{p}models_current_version_check"),
        pg_check("next_version > current_version", f"{p}models_check"),
    )
    op.create_table(
        p + "versions",
        sa.Column("model_id", sa.Text(), nullable=False),
        sa.Column("version", BIGINT, nullable=False),
        sa.Column("created_at", SECONDS, nullable=False),
        sa.Column("content_hash", sa.Text(), nullable=False),
        sa.Column("size_bytes", BIGINT, nullable=False),
        sa.Column("meta", JSON_TEXT, nullable=False),
        sa.PrimaryKeyConstraint("model_id", "version", name=f"{p}versions_pkey" if pg else None),
        sa.ForeignKeyConstraint(
            ["model_id"], [p + "models.model_id"], name=f"{p}versions_model_id_fkey" if pg else None
        ),
        pg_check("version >= 1", f"{p}versions_version_check"),
        pg_check("size_bytes >= 0", f"{p}versions_size_bytes_check"),
    )
    op.create_table(
        p + "artifacts",
        sa.Column("model_id", sa.Text(), nullable=False),
        sa.Column("version", BIGINT, nullable=False),
        sa.Column("name", sa.Text(), nullable=False),
        sa.Column("blob", sa.Text(), nullable=False),
        sa.PrimaryKeyConstraint("model_id", "version", "name", name=f"{p}artifacts_pkey" if pg else None),
        sa.ForeignKeyConstraint(
            ["model_id", "version"],
            [p + "versions.model_id", p + "versions.version"],
            ondelete="CASCADE",
            name=f"{p}artifacts_model_id_version_fkey" if pg else None,
        ),
    )
    op.create_index(p + "artifacts_blob", p + "artifacts", ["blob"])
    if pg:  # SQLite's blobs are files (storage.LocalBlobStore)
        op.create_table(
            p + "blobs",
            sa.Column("digest", sa.Text(), primary_key=True),
            sa.Column("data", BYTEA(), nullable=False),
            sa.Column("size_bytes", BIGINT, nullable=False),
            sa.Column("touched_at", SECONDS, nullable=False),
            pg_check("digest ~ '^sha256:[0-9a-f]{64}$'", f"{p}blobs_digest_check"),
        )
    mark(op, 1, "models, versions, artifacts, blobs")


def downgrade() -> None:
    p = prefix_of(op.get_bind())
    if op.get_bind().dialect.name == "postgresql":
        op.drop_table(p + "blobs")
        op.execute(f"DROP TABLE IF EXISTS {LEGACY_TABLE}")
    else:
        op.execute("PRAGMA user_version=0")
    op.drop_table(p + "artifacts")
    op.drop_table(p + "versions")
    op.drop_table(p + "models")
