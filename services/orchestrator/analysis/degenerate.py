"""Degenerate-candidate rate (the paper's LLM-backbone table, appendix "LLM Backbone Sensitivity").

The paper: "Degenerate counts candidates producing failed design–reward pairs (score < 100 or invalid)".
A candidate is degenerate when it failed (training crashed or was rejected, or no S), when S is not a
finite number, or when S < threshold. Proposals that never became candidates (a design that failed
validation, a reward program that failed its checks) are invalid pairs too: pass how many candidate
slots they cost as `dropped`. Definitions in docs/analysis.md. Pure: no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

from pydantic import BaseModel

from services.orchestrator.engine.records import ReliabilityStats, RoundRecord

PAPER_THRESHOLD = 100.0


class DegenerateSummary(BaseModel):
    """count / total degenerate, with the reasons counted separately (they sum to count)."""

    count: int
    total: int
    rate: float | None  # None when there is nothing to count
    failed: int = 0  # trained candidates that failed or have no (finite) S
    below_threshold: int = 0  # trained with S < threshold
    dropped: int = 0  # candidate slots lost to proposals that never became candidates
    pending: int = 0  # not trained yet: left out of count and total
    threshold: float = PAPER_THRESHOLD


def _state(candidate: Any) -> str | None:
    state = getattr(candidate, "state", None)
    if state is None:
        return None
    return str(getattr(state, "value", state)).lower()


def degenerate_rate(candidates: Iterable[Any], threshold: float = PAPER_THRESHOLD, dropped: int = 0
                    ) -> DegenerateSummary:
    """Share of degenerate candidates among `candidates` (anything with `.s` and `.state`, e.g.
    CandidateRecord) plus `dropped` candidate slots, which count as invalid.

    Pending candidates (not trained yet) are left out and reported as `pending`.
    """
    if not math.isfinite(threshold):
        raise ValueError(f"threshold must be a finite number, got {threshold}")
    if isinstance(dropped, bool) or not isinstance(dropped, int) or dropped < 0:
        raise ValueError(f"dropped must be a non-negative integer count of candidate slots, got {dropped!r}")
    failed = below = pending = trained = 0
    for c in candidates:
        state = _state(c)
        if state == "pending":
            pending += 1
            continue
        trained += 1
        s = getattr(c, "s", None)
        if state == "failed" or s is None or not math.isfinite(float(s)):
            failed += 1
        elif float(s) < threshold:
            below += 1
    count = failed + below + dropped
    total = trained + dropped
    return DegenerateSummary(count=count, total=total, rate=count / total if total else None, failed=failed,
                             below_threshold=below, dropped=dropped, pending=pending, threshold=threshold)


def dropped_proposals(rounds: Sequence[RoundRecord], rewards_per_design: int) -> int:
    """Candidate slots lost in these rounds to proposals that never became candidates.

    Per round: each design that did not reach reward generation (an invalid thesis, which gets no
    synthesis, or an invalid synthesis; for methods without synthesis an invalid thesis) loses
    `rewards_per_design` slots, and each reward program dropped after its repairs loses one.
    """
    if rewards_per_design < 1:
        raise ValueError(f"rewards_per_design must be >= 1, got {rewards_per_design}")
    lost = 0
    for record in rounds:
        designs = record.syntheses or record.theses
        lost += (len(record.theses) - sum(1 for d in designs if d.valid)) * rewards_per_design
        lost += sum(1 for r in record.rewards if r.source_code is None)
    return lost


def dropped_from_stats(stats: ReliabilityStats, rewards_per_design: int) -> int:
    """The same count from a run's ReliabilityStats, for debate-style runs.

    `design_discarded` counts proposals, and a discarded design costs `rewards_per_design` slots; a
    discarded reward program costs one.
    """
    if rewards_per_design < 1:
        raise ValueError(f"rewards_per_design must be >= 1, got {rewards_per_design}")
    return stats.design_discarded * rewards_per_design + stats.reward_discarded
