"""Alembic environment of the map schema: programmatic only (no alembic.ini).

``storage.migrate`` runs it with the connection to migrate in ``config.attributes["connection"]``, inside the
transaction that holds the map's write lock (SQLite ``BEGIN IMMEDIATE``, PostgreSQL advisory lock), so every
revision of one upgrade commits or rolls back together.
"""

from __future__ import annotations

from alembic import context

from storage.schema import Base

connection = context.config.attributes.get("connection")
if connection is None or context.is_offline_mode():
    raise RuntimeError("the map migrations run through storage.migrate (open_map_store, `semslam migrate` or "
                       "`python -m storage.migrate`), with a connection; not from the alembic command line")

context.configure(
    connection=connection,
    target_metadata=Base.metadata,
    render_as_batch=connection.dialect.name == "sqlite",  # autogenerate drafts ALTERs SQLite can run
    compare_type=True,
)
with context.begin_transaction():  # a no-op: the caller's transaction is already open
    context.run_migrations()
