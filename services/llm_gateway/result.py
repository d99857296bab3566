"""What the gateway returns for one request."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from services.llm_gateway.errors import InvalidOutputError


class AttemptRecord(BaseModel):
    """One answered attempt: attempt 0 is the first answer, 1.. are repairs."""

    model_config = ConfigDict(frozen=True)

    attempt: int
    model: str = Field(description="the model that produced this answer (a fallback model when one was used)")
    text: str
    errors: list[str]
    cache_hit: bool
    cache_key: str
    tokens_in: int
    tokens_out: int
    cost_usd: float
    latency_s: float


class LLMResult(BaseModel):
    model_config = ConfigDict(arbitrary_types_allowed=True)

    ok: bool
    value: Any = Field(default=None, description="schema instance (json), code (python) or str; None unless ok")
    text: str = Field(description="the last raw answer")
    errors: list[str] = Field(description="errors of the last attempt; empty when ok")
    attempts: list[AttemptRecord]
    request_id: str
    role: str
    phase: str
    run_id: str
    round: int
    index: int
    sample: int
    requested_model: str
    model: str = Field(description="the model that produced the last answer ('offline' for offline agents)")
    offline: bool

    @property
    def tokens_in(self) -> int:
        return sum(a.tokens_in for a in self.attempts)

    @property
    def tokens_out(self) -> int:
        return sum(a.tokens_out for a in self.attempts)

    @property
    def cost_usd(self) -> float:
        return sum(a.cost_usd for a in self.attempts)

    @property
    def cache_hit(self) -> bool:
        """True when every attempt was replayed from the cache (nothing was spent)."""
        return all(a.cache_hit for a in self.attempts)

    @property
    def repairs(self) -> int:
        return len(self.attempts) - 1

    def unwrap(self) -> Any:
        """The validated value, or InvalidOutputError naming the role and the last errors."""
        if not self.ok:
            raise InvalidOutputError(self.role, len(self.attempts), self.errors)
        return self.value
