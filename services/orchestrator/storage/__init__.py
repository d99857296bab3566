"""The orchestrator's database: tables, states, the engine's StepStore, the gateway's ledger sink."""

from services.orchestrator.storage.database import Database, DatabaseURLError, normalize_url
from services.orchestrator.storage.ledger import DatabaseLedger, llm_totals
from services.orchestrator.storage.states import CandidateState, RoundPhase, RunState, TransitionError
from services.orchestrator.storage.step_store import DatabaseStepStore

__all__ = ["CandidateState", "Database", "DatabaseLedger", "DatabaseStepStore", "DatabaseURLError", "RoundPhase",
           "RunState", "TransitionError", "llm_totals", "normalize_url"]
