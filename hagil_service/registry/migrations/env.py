"""Alembic's environment for the registry: always online, on the connection the catalogue passes
(``config.attributes["connection"]``, already in the transaction that serialises openers)."""

from __future__ import annotations

from alembic import context

config = context.config
connection = config.attributes.get("connection")
if connection is None:
    raise RuntimeError(
        "the registry's migrations run when a catalogue opens (hagil_service.registry.migrations.upgrade), "
        "on its connection; there is no offline mode"
    )
context.configure(
    connection=connection,
    target_metadata=None,
    version_table=config.attributes["version_table"],
    render_as_batch=connection.dialect.name == "sqlite",  # SQLite's ALTER TABLE: move and copy
)
with context.begin_transaction():  # the caller's transaction: nothing is committed here
    context.run_migrations()
