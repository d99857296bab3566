"""Alembic environment of the orchestrator's database (batch mode on SQLite, so ALTERs work there).

Used two ways: `Database.upgrade()` passes an open connection in `config.attributes["connection"]`;
the `alembic` command line (`alembic -c services/orchestrator/migrations/alembic.ini upgrade head`)
reads the URL from D2C_DATABASE_URL.
"""

from __future__ import annotations

import os

import sqlalchemy as sa
from alembic import context

from services.orchestrator.storage.database import normalize_url
from services.orchestrator.storage.tables import Base

config = context.config
target_metadata = Base.metadata


def _configure(connection) -> None:
    context.configure(connection=connection, target_metadata=target_metadata,
                      render_as_batch=connection.dialect.name == "sqlite", compare_type=True)
    with context.begin_transaction():
        context.run_migrations()


def _url() -> str:
    url = config.get_main_option("sqlalchemy.url") or os.environ.get("D2C_DATABASE_URL")
    if not url:
        raise RuntimeError("no database URL: set D2C_DATABASE_URL (sqlite:///PATH or postgresql+psycopg://...)")
    return normalize_url(url).render_as_string(hide_password=False)


def run_offline() -> None:
    url = _url()
    context.configure(url=url, target_metadata=target_metadata, literal_binds=True,
                      render_as_batch=url.startswith("sqlite"))
    with context.begin_transaction():
        context.run_migrations()


def run_online() -> None:
    connection = config.attributes.get("connection")
    if connection is not None:
        _configure(connection)
        return
    engine = sa.create_engine(_url(), poolclass=sa.pool.NullPool)
    with engine.begin() as conn:
        _configure(conn)
    engine.dispose()


if context.is_offline_mode():
    run_offline()
else:
    run_online()
