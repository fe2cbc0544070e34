"""Schema 2: per-model count of rewritten or deleted older versions (erasure reaches other replicas).

Revision ID: 0002_rewrites
Revises: 0001_base
Create Date: 2026-12-21
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

from hagil_service.registry.migrations import mark, prefix_of, unmark

revision = "0002_rewrites"
down_revision = "0001_base"
branch_labels = None
depends_on = None

BIGINT = sa.BigInteger().with_variant(sa.Integer(), "sqlite")


def upgrade() -> None:
    p = prefix_of(op.get_bind())
    op.add_column(p + "models", sa.Column("rewrites", BIGINT, nullable=False, server_default=sa.text("0")))
    mark(op, 2, "per-model count of rewritten or deleted older versions")


def downgrade() -> None:
    p = prefix_of(op.get_bind())
    # both databases drop a column in place (SQLite 3.35+): no batch copy of a table others reference
    op.execute(f"ALTER TABLE {p}models DROP COLUMN rewrites")
    unmark(op, 2)
