"""The gateway's LedgerSink on the orchestrator database: every LLM try lands in `llm_calls`."""

from __future__ import annotations

from dataclasses import dataclass

import sqlalchemy as sa

from services.llm_gateway import LedgerEntry
from services.orchestrator.storage.database import Database
from services.orchestrator.storage.runs import touch
from services.orchestrator.storage.tables import LLMCall

# LedgerEntry field -> column (the ledger's `index` is `request_index` here).
_COLUMN_OF = {name: ("request_index" if name == "index" else name) for name in LedgerEntry.model_fields}
_FIELD_OF = {column: name for name, column in _COLUMN_OF.items()}


class DatabaseLedger:
    """services.llm_gateway.LedgerSink: `record(entry)` and `entries(run_id=None)`."""

    def __init__(self, db: Database):
        self.db = db

    def record(self, entry: LedgerEntry) -> None:
        row = entry.model_dump(mode="json")
        with self.db.write() as session:
            session.add(LLMCall(**{_COLUMN_OF[name]: value for name, value in row.items()}))
            touch(session, entry.run_id)

    def entries(self, run_id: str | None = None) -> list[LedgerEntry]:
        query = sa.select(LLMCall)
        if run_id is not None:
            query = query.where(LLMCall.run_id == run_id)
        with self.db.read() as session:
            rows = list(session.scalars(query.order_by(LLMCall.created_at, LLMCall.entry_id)))
        return [LedgerEntry.model_validate({_FIELD_OF[c]: getattr(r, c) for c in _FIELD_OF}) for r in rows]


@dataclass(frozen=True)
class LLMTotals:
    """A run's LLM use: answered calls (cache hits included), fresh calls, tokens, cost."""

    calls: int
    cache_hits: int
    failed_tries: int
    tokens_in: int
    tokens_out: int
    cost_usd: float


def llm_totals(db: Database, run_id: str) -> LLMTotals:
    answered = LLMCall.outcome.in_(["ok", "invalid"])
    with db.read() as session:
        row = session.execute(sa.select(
            sa.func.count().filter(answered),
            sa.func.count().filter(answered, LLMCall.cache_hit.is_(True)),
            sa.func.count().filter(sa.not_(answered)),
            sa.func.coalesce(sa.func.sum(LLMCall.tokens_in).filter(answered), 0),
            sa.func.coalesce(sa.func.sum(LLMCall.tokens_out).filter(answered), 0),
            sa.func.coalesce(sa.func.sum(LLMCall.cost_usd), 0.0),
        ).where(LLMCall.run_id == run_id)).one()
    return LLMTotals(calls=int(row[0]), cache_hits=int(row[1]), failed_tries=int(row[2]), tokens_in=int(row[3]),
                     tokens_out=int(row[4]), cost_usd=float(row[5]))
