from types import SimpleNamespace

import pytest

from services.orchestrator.analysis.degenerate import (
    degenerate_rate,
    dropped_from_stats,
    dropped_proposals,
)
from services.orchestrator.engine.records import (
    CandidateRecord,
    CandidateState,
    DesignProposal,
    ReliabilityStats,
    RewardProposal,
    RoundRecord,
)


def candidate(i: int, s: float | None, state: CandidateState = CandidateState.SUCCEEDED) -> CandidateRecord:
    return CandidateRecord(candidate_id=f"c{i}", round=1, design_index=i, reward_index=0, params=[0.1], s=s,
                           state=state)


def test_counts_failed_invalid_and_low_scores():
    cands = [candidate(0, 5000.0), candidate(1, 99.9), candidate(2, 100.0), candidate(3, None, CandidateState.FAILED),
             candidate(4, 3000.0, CandidateState.FAILED), candidate(5, float("nan")), candidate(6, 0.0)]
    summary = degenerate_rate(cands)
    # 99.9 and 0.0 are below 100 (100.0 itself is not); two failed; NaN is invalid.
    assert (summary.count, summary.total) == (5, 7)
    assert summary.rate == pytest.approx(5 / 7)
    assert (summary.failed, summary.below_threshold, summary.dropped) == (3, 2, 0)
    assert degenerate_rate(cands, threshold=1.0).count == 4


def test_dropped_proposals_count_as_invalid_and_pending_is_left_out():
    cands = [candidate(0, 500.0), candidate(1, 50.0), candidate(2, None, CandidateState.PENDING)]
    summary = degenerate_rate(cands, dropped=2)
    assert (summary.count, summary.total, summary.pending) == (3, 4, 1)
    assert summary.rate == pytest.approx(0.75)
    assert degenerate_rate([]).rate is None
    with pytest.raises(ValueError, match="dropped must be a non-negative integer"):
        degenerate_rate(cands, dropped=-1)


def test_anything_with_s_and_state_works():
    rows = [SimpleNamespace(s=150.0, state="succeeded"), SimpleNamespace(s=20.0, state="succeeded"),
            SimpleNamespace(s=None, state="failed")]
    assert degenerate_rate(rows).count == 2


def test_paper_rate_arithmetic():
    # 240 candidates (3 seeds x 80) with 38 degenerate is the paper's 15.8 % for GPT-5.2.
    cands = [candidate(i, 50.0 if i < 38 else 1000.0) for i in range(240)]
    assert degenerate_rate(cands).rate == pytest.approx(0.158, abs=5e-4)


def design(index: int, valid: bool, phase: str) -> DesignProposal:
    return DesignProposal(phase=phase, index=index, params=[0.1] if valid else None)


def test_dropped_slots_from_round_records_and_stats_agree():
    # 4 theses, one invalid (no synthesis); of 3 syntheses one invalid; 2 designs x 4 rewards, one reward dropped.
    record = RoundRecord(
        round=1,
        theses=[design(0, True, "thesis"), design(1, False, "thesis"), design(2, True, "thesis"),
                design(3, True, "thesis")],
        syntheses=[design(0, True, "synthesis"), design(2, False, "synthesis"), design(3, True, "synthesis")],
        rewards=[RewardProposal(design_index=d, index=j, source_code=None if (d, j) == (3, 1) else "src")
                 for d in (0, 3) for j in range(4)],
    )
    assert dropped_proposals([record], rewards_per_design=4) == 2 * 4 + 1
    stats = ReliabilityStats(design_discarded=2, reward_discarded=1)
    assert dropped_from_stats(stats, rewards_per_design=4) == 9
    thesis_only = RoundRecord(round=1, theses=[design(0, False, "thesis"), design(1, True, "thesis")])
    assert dropped_proposals([thesis_only, thesis_only], rewards_per_design=2) == 4
    with pytest.raises(ValueError, match="rewards_per_design"):
        dropped_proposals([record], rewards_per_design=0)
