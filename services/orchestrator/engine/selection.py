"""How the engine picks a round's winner: by S (the paper's), by S_p10 (robust) or over a Pareto front.

Pure functions over CandidateRecords (no I/O), so each rule is tested on a crafted archive
(tests/engine/test_selection.py). The objectives of `pareto` are all maximised:

- S, the simulator score (`record.s`);
- robustness = S_p10 / S_nominal (`metrics["robustness"]`, services/trainer_worker/robustness.py);
  0 where it is missing (the evaluation was off, or S_nominal <= 0);
- efficiency = net displacement per unit of control energy, 1 / `metrics["energy_per_metre"]`
  (analysis/hypervolume.py's definition); 0 where it is missing (a body that moved < 1 cm).

Tie-break of `pareto` (docs/evaluation.md "Selection"): among the round's non-dominated candidates,
each objective is divided by its largest value on the front (an objective whose largest value is 0
counts 0 for everyone), and the candidate with the largest sum of the three ratios wins, "the
most balanced front member"; equal sums go to the larger S, then to the smaller candidate id.
`robust` ranks by S_p10 (`metrics["robust_s_p10"]`; candidates without it rank below every one
with it), ties to the larger S, then the smaller candidate id.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from enum import StrEnum

from services.orchestrator.engine.records import CandidateRecord, CandidateState

OBJECTIVES = ("s", "robustness", "efficiency")


class Selection(StrEnum):
    S = "s"
    ROBUST = "robust"
    PARETO = "pareto"


def _metric(record: CandidateRecord, key: str) -> float | None:
    value = record.metrics.get(key)
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def efficiency(record: CandidateRecord) -> float:
    per_metre = _metric(record, "energy_per_metre")
    return 1.0 / per_metre if per_metre is not None and per_metre > 0 else 0.0


def objectives(record: CandidateRecord) -> tuple[float, float, float]:
    """(S, robustness, efficiency) of a scored candidate, missing values as 0."""
    robustness = _metric(record, "robustness")
    return (float(record.s or 0.0), robustness if robustness is not None else 0.0, efficiency(record))


def _scored(records: Sequence[CandidateRecord]) -> list[CandidateRecord]:
    return [r for r in records if r.state is CandidateState.SUCCEEDED and r.s is not None]


def dominates(a: Sequence[float], b: Sequence[float]) -> bool:
    return all(x >= y for x, y in zip(a, b, strict=True)) and any(x > y for x, y in zip(a, b, strict=True))


def pareto_front(records: Sequence[CandidateRecord]) -> list[CandidateRecord]:
    """The scored candidates no other scored candidate dominates, by candidate id."""
    scored = _scored(records)
    points = {r.candidate_id: objectives(r) for r in scored}
    front = [r for r in scored if not any(dominates(points[o.candidate_id], points[r.candidate_id])
                                          for o in scored if o.candidate_id != r.candidate_id)]
    return sorted(front, key=lambda r: r.candidate_id)


def balance(front: Sequence[CandidateRecord]) -> dict[str, float]:
    """Each front member's tie-break value: the sum of its objectives over the front's largest ones."""
    points = {r.candidate_id: objectives(r) for r in front}
    tops = [max((p[i] for p in points.values()), default=0.0) for i in range(len(OBJECTIVES))]
    return {cid: sum(p[i] / tops[i] if tops[i] > 0 else 0.0 for i in range(len(OBJECTIVES)))
            for cid, p in points.items()}


def pareto_winner(records: Sequence[CandidateRecord]) -> CandidateRecord | None:
    front = pareto_front(records)
    if not front:
        return None
    value = balance(front)
    return min(front, key=lambda r: (-value[r.candidate_id], -float(r.s or 0.0), r.candidate_id))


def robust_winner(records: Sequence[CandidateRecord]) -> CandidateRecord | None:
    scored = _scored(records)
    if not scored:
        return None

    def key(r: CandidateRecord):
        p10 = _metric(r, "robust_s_p10")
        return (p10 is None, -(p10 or 0.0), -float(r.s or 0.0), r.candidate_id)

    return min(scored, key=key)


def s_winner(records: Sequence[CandidateRecord]) -> CandidateRecord | None:
    scored = _scored(records)
    return min(scored, key=lambda r: (-r.score, r.candidate_id)) if scored else None


def winner(records: Sequence[CandidateRecord], selection: Selection | str = Selection.S) -> CandidateRecord | None:
    """The winner among `records` (one round's candidates) under `selection`."""
    rule = {Selection.S: s_winner, Selection.ROBUST: robust_winner, Selection.PARETO: pareto_winner}
    return rule[Selection(selection)](records)


def front_digest(records: Sequence[CandidateRecord], round_index: int) -> str:
    """The round's Pareto front for the agents' digest: each member's S, robustness and efficiency."""
    front = pareto_front(records)
    lines = [f"## Pareto front of round {round_index} over (S, robustness = S_p10 / S, efficiency = metres per "
             f"unit control energy): {len(front)} non-dominated of {len(_scored(records))} candidates"]
    chosen = pareto_winner(records)
    for r in sorted(front, key=lambda r: -float(r.s or 0.0)):
        s, robust, eff = objectives(r)
        mark = " (selected)" if chosen is not None and r.candidate_id == chosen.candidate_id else ""
        lines.append(f"- {r.candidate_id}{mark}: S = {s:.1f}, robustness = {robust:.2f}, efficiency = {eff:.3f}; "
                     f"parameters {[round(p, 4) for p in r.params]}")
    return "\n".join(lines)
