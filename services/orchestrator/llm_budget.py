"""A run's estimated LLM use, before it starts: requests × tokens per request × litellm's price.

- Requests: what the run's method asks per round (`requests_per_round`), first answers only (repairs
  and retries come on top): for D2C with N_m = N_r = 4, 4 theses + 4 antitheses + 4 syntheses +
  4 critiques + 16 rewards + 4 judges = 36, the paper's count (Appendix, "LLM requests and token budget").
- Tokens per request, per phase: the mean over this database's ledger of real (not offline, not
  cached) first answers of that phase; where the ledger has none, the paper's per-call figures
  (its Table "Approximate LLM request budget per debate round").
- Price: litellm's cost table (`cost_per_token`) for the run's model; None where the table does not
  know the model (local servers, new models).

Stored with the run when it is created (event `llm_estimate`), shown by `d2c run` and in the run's detail.
"""

from __future__ import annotations

from collections import Counter
from typing import Literal

import sqlalchemy as sa
from pydantic import BaseModel, Field

from services.orchestrator.engine.spec import Method, RunSpec
from services.orchestrator.storage.database import Database
from services.orchestrator.storage.tables import LLMCall

# Tokens per call (in, out) of the paper's Ant runs, by phase.
PAPER_TOKENS: dict[str, tuple[int, int]] = {
    "thesis": (2900, 200), "synthesis": (3200, 100), "antithesis": (4400, 100), "critique": (4400, 100),
    "reward": (5100, 1000), "judge": (300, 50),
}
JUDGES = 4
ROBOMORE_COARSE = (25, 5)  # engine/methods/robomore.py: COARSE_DESIGNS, COARSE_REWARDS


class PhaseEstimate(BaseModel):
    phase: str
    requests: int
    tokens_in_per_request: float
    tokens_out_per_request: float
    source: Literal["ledger", "paper"] = Field(description="ledger: means over `history_calls` stored calls")
    history_calls: int = 0


class LLMEstimate(BaseModel):
    """Estimated LLM use of one run (first answers; repairs and retries add to it)."""

    model: str
    offline: bool
    rounds: int
    requests: int
    requests_per_round: list[int]
    tokens_in: int
    tokens_out: int
    cost_usd: float | None = Field(description="None: litellm's cost table does not know the model")
    price_source: str
    phases: list[PhaseEstimate]

    def line(self) -> str:
        """One line for a terminal."""
        if not self.requests:
            return f"LLM: no requests ({self.model})"
        counts = self.requests_per_round
        shape = (f"{counts[0]} requests per round" if len(set(counts)) == 1
                 else f"{' + '.join(str(c) for c in counts)} requests" if len(counts) <= 6
                 else f"{counts[0]} requests in round 1, then {min(counts[1:])}–{max(counts[1:])} per round")
        tokens = f"≈ {self.tokens_in / 1e3:,.0f}k tokens in / {self.tokens_out / 1e3:,.0f}k out"
        if self.offline:
            cost = "no cost (offline agents)"
        elif self.cost_usd is None:
            cost = f"cost unknown ({self.price_source})"
        else:
            cost = f"≈ ${self.cost_usd:,.2f} ({self.price_source})"
        sources = sorted({p.source for p in self.phases})
        basis = "tokens per request from " + " and ".join(
            {"ledger": "this database's ledger", "paper": "the paper's per-round figures"}[s] for s in sources)
        rounds = f" × {self.rounds} round{'s' if self.rounds != 1 else ''}" if len(set(counts)) == 1 else ""
        if self.offline:  # the offline agents answer on this machine: tokens mean nothing there
            return f"LLM estimate: {shape}{rounds} = {self.requests:,} requests to the offline agents, {cost}"
        return f"LLM estimate: {shape}{rounds} = {self.requests:,} requests, {tokens}, {cost}; {basis}"


def requests_per_round(spec: RunSpec) -> list[Counter[str]]:
    """The requests the run's method asks in each round, by phase (first answers)."""
    n_m, n_r = spec.designs, spec.rewards
    rounds: list[Counter[str]] = []
    for k in range(1, spec.rounds + 1):
        c: Counter[str] = Counter()
        method = spec.method
        if method in (Method.D2C, Method.NO_JUDGES, Method.ZERO_SHOT):
            c.update(thesis=n_m, antithesis=n_m, synthesis=n_m, critique=n_m, reward=n_m * n_r)
            if method is Method.D2C:
                c["judge"] = JUDGES
        elif method is Method.THESIS_ONLY:
            c.update(thesis=n_m, critique=n_m, reward=n_m * n_r, judge=JUDGES)
        elif method is Method.SINGLE_AGENT:
            c.update(thesis=n_m, reward=n_m * n_r)
        elif method is Method.EUREKA:
            c.update(reward=n_m * n_r)
        elif method is Method.ROBOMORE:
            designs, rewards = ROBOMORE_COARSE
            if k == 1:
                c.update(thesis=designs, reward=designs * rewards)
            elif k % 2 == 0:
                c.update(synthesis=n_m)
            else:
                c.update(reward=n_m)
        # bo and default ask no LLM
        rounds.append(c)
    return rounds


def token_history(db: Database) -> dict[str, tuple[float, float, int]]:
    """phase -> (mean tokens in, mean tokens out, calls) over the ledger's real, uncached first answers."""
    with db.read() as session:
        rows = session.execute(
            sa.select(LLMCall.phase, sa.func.avg(LLMCall.tokens_in), sa.func.avg(LLMCall.tokens_out),
                      sa.func.count())
            .where(LLMCall.offline.is_(False), LLMCall.cache_hit.is_(False), LLMCall.attempt == 0,
                   LLMCall.outcome.in_(["ok", "invalid"]), LLMCall.tokens_in > 0)
            .group_by(LLMCall.phase)).all()
    return {phase: (float(t_in), float(t_out), int(n)) for phase, t_in, t_out, n in rows}


def price(model: str, tokens_in: int, tokens_out: int) -> tuple[float | None, str]:
    """(US dollars, where the price came from) from litellm's cost table; None when it lacks the model."""
    from services.llm_gateway.transport import load_litellm

    litellm = load_litellm()
    try:
        cost_in, cost_out = litellm.cost_per_token(model=model, prompt_tokens=tokens_in, completion_tokens=tokens_out)
    except Exception:  # litellm raises for models its table lacks
        return None, f"litellm's cost table has no price for {model!r}"
    return float(cost_in) + float(cost_out), f"litellm's cost table for {model}"


def estimate(spec: RunSpec, history: dict[str, tuple[float, float, int]] | None = None) -> LLMEstimate:
    """The run's estimated LLM use (history: token_history of the database the run is stored in)."""
    history = history or {}
    per_round = requests_per_round(spec)
    totals: Counter[str] = Counter()
    for c in per_round:
        totals.update(c)
    phases: list[PhaseEstimate] = []
    tokens_in = tokens_out = 0.0
    for phase, requests in sorted(totals.items()):
        if phase in history:
            t_in, t_out, calls = history[phase]
            phases.append(PhaseEstimate(phase=phase, requests=requests, tokens_in_per_request=round(t_in, 1),
                                        tokens_out_per_request=round(t_out, 1), source="ledger", history_calls=calls))
        else:
            t_in, t_out = PAPER_TOKENS.get(phase, PAPER_TOKENS["critique"])
            phases.append(PhaseEstimate(phase=phase, requests=requests, tokens_in_per_request=t_in,
                                        tokens_out_per_request=t_out, source="paper"))
        tokens_in += requests * t_in
        tokens_out += requests * t_out
    offline = spec.llm == "offline"
    total = sum(totals.values())
    if offline or total == 0:
        cost, source = 0.0, "offline agents" if offline else "no LLM requests"
    else:
        cost, source = price(spec.llm, int(tokens_in), int(tokens_out))
    return LLMEstimate(model=spec.llm, offline=offline, rounds=spec.rounds, requests=total,
                       requests_per_round=[sum(c.values()) for c in per_round], tokens_in=int(tokens_in),
                       tokens_out=int(tokens_out), cost_usd=cost, price_source=source, phases=phases)
