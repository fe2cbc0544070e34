"""Schema 3: the job table (registry/jobs.py).

Revision ID: 0003_jobs
Revises: 0002_rewrites
Create Date: 2026-12-21
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects.postgresql import DOUBLE_PRECISION

from hagil_service.registry.migrations import mark, prefix_of, unmark

revision = "0003_jobs"
down_revision = "0002_rewrites"
branch_labels = None
depends_on = None

BIGINT = sa.BigInteger().with_variant(sa.Integer(), "sqlite")
SECONDS: sa.types.TypeEngine[float] = DOUBLE_PRECISION().with_variant(sa.REAL(), "sqlite")
STATES = "'queued', 'running', 'committed', 'validated', 'failed', 'cancelled'"


def upgrade() -> None:
    conn = op.get_bind()
    p = prefix_of(conn)
    pg = conn.dialect.name == "postgresql"
    op.create_table(
        p + "jobs",
        # SQLite's INTEGER PRIMARY KEY (the rowid) was declared without NOT NULL; an identity is NOT NULL
        sa.Column("seq", BIGINT, sa.Identity(always=True), primary_key=True, nullable=not pg),
        sa.Column("job_id", sa.Text(), nullable=False, unique=True),
        sa.Column("model_id", sa.Text(), nullable=False),
        sa.Column("operation", sa.Text(), nullable=False),
        sa.Column("replica", sa.Text(), nullable=False),
        sa.Column("state", sa.Text(), nullable=False),
        sa.Column("reason", sa.Text(), nullable=False, server_default=sa.text("''")),
        sa.Column("version", BIGINT, nullable=False, server_default=sa.text("0")),
        sa.Column("created_at", SECONDS, nullable=False),
        sa.Column("started_at", SECONDS),
        sa.Column("finished_at", SECONDS),
        sa.Column("heartbeat_at", SECONDS, nullable=False),
        sa.Column("lock_session", sa.Integer()),
        sa.Column("replica_session", sa.Integer()),
        sa.CheckConstraint(f"state IN ({STATES})", name=f"{p}jobs_state_check" if pg else None),
        sqlite_autoincrement=True,
    )
    op.create_index(p + "jobs_open", p + "jobs", ["model_id", "state", "seq"])
    mark(op, 3, "job table")


def downgrade() -> None:
    p = prefix_of(op.get_bind())
    op.drop_index(p + "jobs_open", p + "jobs")
    op.drop_table(p + "jobs")
    unmark(op, 3)
