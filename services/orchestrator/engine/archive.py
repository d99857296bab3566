"""The hall-of-fame archive: every evaluated candidate, ranked by the simulator score S.

A round's winner follows the run's selection (engine/selection.py): argmax S by default (the
paper's), S_p10 or the Pareto tie-break otherwise; the ranking, `best` and the best-so-far curve
stay by S."""

from __future__ import annotations

import json

from services.orchestrator.engine import selection as select
from services.orchestrator.engine.records import CandidateRecord, CandidateState


class Archive:
    def __init__(self, entries: list[CandidateRecord] | None = None,
                 selection: select.Selection | str = select.Selection.S):
        self._entries: list[CandidateRecord] = list(entries or [])
        self.selection = select.Selection(selection)

    def add(self, record: CandidateRecord) -> None:
        self._entries.append(record)

    @property
    def entries(self) -> list[CandidateRecord]:
        return list(self._entries)

    def scored(self) -> list[CandidateRecord]:
        return [e for e in self._entries if e.state is CandidateState.SUCCEEDED and e.s is not None]

    def ranked(self) -> list[CandidateRecord]:
        # Ties broken by candidate id so the order (and every prompt built from it) is reproducible.
        return sorted(self.scored(), key=lambda e: (-e.score, e.candidate_id))

    def best(self) -> CandidateRecord | None:
        ranked = self.ranked()
        return ranked[0] if ranked else None

    def round_winner(self, round_index: int) -> CandidateRecord | None:
        """The round's winner under the archive's selection (argmax S unless the run chose otherwise)."""
        return select.winner([e for e in self._entries if e.round == round_index], self.selection)

    def round_best(self, round_index: int) -> CandidateRecord | None:
        """The round's argmax S, whatever the selection."""
        return select.s_winner([e for e in self._entries if e.round == round_index])

    def top(self, k: int) -> list[CandidateRecord]:
        return self.ranked()[:k]

    def best_per_round(self) -> dict[int, float]:
        """Best-so-far S after each round (for the paper's figure)."""
        out: dict[int, float] = {}
        best = float("-inf")
        for r in sorted({e.round for e in self._entries}):
            winner = self.round_best(r)
            if winner is not None:
                best = max(best, winner.score)
            if best > float("-inf"):
                out[r] = best
        return out

    def digest(self, k: int, judges: list[tuple[str, str | None]] | None = None) -> str:
        """The top-k entries *with their scores* and the last judges' critiques, for the next round.

        (The published code's digest never showed scores; the paper's agents see them.)
        """
        lines = [f"## Hall-of-fame archive (top {k} of {len(self.scored())} evaluated design-reward pairs, by S)"]
        robust = self.selection is not select.Selection.S  # the paper's digest shows S alone
        for rank, e in enumerate(self.top(k), start=1):
            reward = _reward_summary(e.reward_source)
            figures = _robust_figures(e) if robust else ""
            lines.append(f"{rank}. round {e.round}, S = {e.s:.1f}{figures}: parameters {json.dumps(e.params)}; "
                         f"design rationale: {e.rationale or '-'}; reward: {reward}")
        if len(lines) == 1:
            lines.append("(no candidate has been evaluated yet)")
        rounds = sorted({e.round for e in self.scored()})
        if self.selection is select.Selection.PARETO and rounds:
            lines.append("")
            lines.append(select.front_digest([e for e in self._entries if e.round == rounds[-1]], rounds[-1]))
        if judges:
            lines.append("")
            lines.append("## Judge critiques of the last round's winner")
            for persona, text in judges:
                lines.append(f"- {persona}: {text if text else 'nothing notable'}")
        return "\n".join(lines)

    def as_context(self, k: int) -> list[dict]:
        """Top-k as the offline agents' *archive entries*."""
        return [{"parameters": e.params, "score": e.s, "round": e.round, "description": e.rationale}
                for e in self.top(k)]


def _robust_figures(e: CandidateRecord) -> str:
    p10, ratio = e.metrics.get("robust_s_p10"), e.metrics.get("robustness")
    if p10 is None:
        return " (no robustness evaluation)"
    return f" (S_p10 under perturbed physics = {p10:.1f}" + (f", robustness = {ratio:.2f})" if ratio is not None
                                                              else ")")


def _reward_summary(source: str | None) -> str:
    if source is None:
        return "the stock reward"
    doc = source.split('"""')
    first = doc[1].strip().splitlines()[0] if len(doc) >= 3 and doc[1].strip() else ""
    return first[:160] or f"{len(source.splitlines())}-line program"
