"""${message}

Revision ID: ${up_revision}
Revises: ${down_revision | comma,n}
Create Date: ${create_date}
"""

from __future__ import annotations

from alembic import op

from hagil_service.registry.migrations import mark, prefix_of, unmark

revision = ${repr(up_revision)}
down_revision = ${repr(down_revision)}
branch_labels = ${repr(branch_labels)}
depends_on = ${repr(depends_on)}
NUMBER = 0  # the schema number this revision brings (schema.SCHEMA_VERSION, migrations.REVISIONS)


def upgrade() -> None:
    p = prefix_of(op.get_bind())
    ${upgrades if upgrades else "pass"}
    mark(op, NUMBER, ${repr(message)})


def downgrade() -> None:
    p = prefix_of(op.get_bind())
    ${downgrades if downgrades else "pass"}
    unmark(op, NUMBER)
