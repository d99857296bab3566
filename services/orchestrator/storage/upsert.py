"""INSERT ... ON CONFLICT DO UPDATE on SQLite and PostgreSQL (both spell it the same way)."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from sqlalchemy.orm import Session


def upsert(session: Session, model, values: Mapping[str, Any], keys: Iterable[str],
           update: Iterable[str] | None = None) -> None:
    """Insert `values` into `model`'s table, or update the row whose `keys` columns match."""
    keys = list(keys)
    dialect = session.get_bind().dialect.name
    if dialect == "postgresql":
        from sqlalchemy.dialects.postgresql import insert
    elif dialect == "sqlite":
        from sqlalchemy.dialects.sqlite import insert
    else:  # pragma: no cover - normalize_url refuses other backends
        raise ValueError(f"upsert is not implemented for the {dialect!r} dialect")
    statement = insert(model).values(**values)
    columns = [c for c in (update if update is not None else values) if c not in keys]
    if columns:
        statement = statement.on_conflict_do_update(index_elements=keys,
                                                    set_={c: statement.excluded[c] for c in columns})
    else:
        statement = statement.on_conflict_do_nothing(index_elements=keys)
    session.execute(statement)
