"""Winner selection (engine/selection.py) on a crafted archive: s, robust and pareto with its tie-break."""

from services.orchestrator.engine.archive import Archive
from services.orchestrator.engine.records import CandidateRecord, CandidateState
from services.orchestrator.engine.selection import balance, pareto_front, pareto_winner, winner


def rec(cid, s, robustness=None, per_metre=None, p10=None, round_index=1, state=CandidateState.SUCCEEDED):
    metrics = {}
    if robustness is not None:
        metrics["robustness"] = robustness
        metrics["robust_s_p10"] = p10 if p10 is not None else robustness * s
    if per_metre is not None:
        metrics["energy_per_metre"] = per_metre
    return CandidateRecord(candidate_id=cid, round=round_index, design_index=0, reward_index=0, params=[0.1],
                           state=state, s=s if state is CandidateState.SUCCEEDED else None, metrics=metrics)


# (S, robustness, efficiency = 1 / energy_per_metre):
#  a: (1000, 0.50, 0.10) fastest, fragile      b: (800, 0.90, 0.20) balanced
#  c: (600, 0.95, 0.50) robust and efficient   d: (500, 0.40, 0.05) dominated by b and c
#  e: failed (never on the front)
CRAFTED = [rec("a", 1000.0, 0.50, 10.0), rec("b", 800.0, 0.90, 5.0), rec("c", 600.0, 0.95, 2.0),
           rec("d", 500.0, 0.40, 20.0), rec("e", 0.0, state=CandidateState.FAILED)]


def test_the_front_is_the_non_dominated_set():
    assert [r.candidate_id for r in pareto_front(CRAFTED)] == ["a", "b", "c"]


def test_pareto_picks_the_documented_winner():
    # Normalised by the front's maxima (1000, 0.95, 0.5): a = 1 + 0.526 + 0.2 = 1.726,
    # b = 0.8 + 0.947 + 0.4 = 2.147, c = 0.6 + 1 + 1 = 2.6: c is the most balanced member.
    value = balance(pareto_front(CRAFTED))
    assert round(value["a"], 3) == 1.726 and round(value["b"], 3) == 2.147 and round(value["c"], 3) == 2.6
    assert pareto_winner(CRAFTED).candidate_id == "c"
    assert winner(CRAFTED, "s").candidate_id == "a"
    assert winner(CRAFTED, "robust").candidate_id == "b"  # S_p10: a 500, b 720, c 570


def test_equal_balance_goes_to_the_larger_s_then_the_smaller_id():
    x, y = rec("x", 100.0, 1.0, 2.0), rec("y", 50.0, 1.0, 1.0)  # x dominates y
    assert pareto_winner([y, x]).candidate_id == "x"
    # Mirror images: p (S 100, eff 0.5) and q (S 50, eff 1): both sum to 1 + 1 + 0.5 = 2.5.
    p, q = rec("p", 100.0, 1.0, 2.0), rec("q", 50.0, 1.0, 1.0 / 1.0)
    q.metrics["energy_per_metre"] = 1.0
    p.metrics["energy_per_metre"] = 2.0
    assert balance([p, q]) == {"p": 2.5, "q": 2.5}
    assert pareto_winner([q, p]).candidate_id == "p"
    twins = [rec("t2", 10.0, 0.5, 1.0), rec("t1", 10.0, 0.5, 1.0)]
    assert pareto_winner(twins).candidate_id == "t1"


def test_missing_robustness_counts_zero_and_robust_ranks_it_last():
    bare = rec("bare", 2000.0)  # no robustness evaluation, no efficiency
    assert winner([bare, rec("r", 10.0, 0.9, 1.0)], "robust").candidate_id == "r"
    assert [r.candidate_id for r in pareto_front([bare, rec("r", 10.0, 0.9, 1.0)])] == ["bare", "r"]
    assert winner([], "pareto") is None and winner([rec("f", 0, state=CandidateState.FAILED)], "robust") is None


def test_the_archive_uses_the_runs_selection_and_the_digest_shows_the_front():
    archive = Archive(CRAFTED, selection="pareto")
    assert archive.round_winner(1).candidate_id == "c"
    assert archive.round_best(1).candidate_id == "a" and archive.best_per_round() == {1: 1000.0}
    digest = archive.digest(3)
    assert "Pareto front of round 1" in digest and "3 non-dominated of 4 candidates" in digest
    assert "- c (selected): S = 600.0, robustness = 0.95, efficiency = 0.500" in digest
    assert "S_p10 under perturbed physics = 570.0, robustness = 0.95" in digest
    paper = Archive(CRAFTED).digest(3)  # select s: the paper's digest, no robustness figures
    assert "Pareto" not in paper and "S_p10" not in paper and Archive(CRAFTED).round_winner(1).candidate_id == "a"


def test_the_engine_selects_by_the_runs_rule_and_only_the_stability_judge_sees_robustness(harness):
    from engine_fakes import RobustFakeTrainer

    from services.orchestrator.engine import selection
    from services.orchestrator.engine.spec import RunSpec

    engine, _, _, trainer, _, transport, _ = harness(trainer=RobustFakeTrainer())
    out = engine.run(RunSpec(task="ant", rounds=2, designs=3, rewards=2, budget="smoke", select="pareto"), "run-p")
    assert {j.robustness for j in trainer.jobs} == {"default"}  # every candidate is evaluated
    for record in out.rounds:
        chosen = selection.pareto_winner(record.candidates)
        assert record.winner_id == chosen.candidate_id
    # Round 2's agents saw round 1's Pareto front in their digest.
    thesis = next(c for c in transport.calls if c.phase == "thesis" and "Pareto front of round 1" in
                  c.messages[-1].content)
    assert "(selected)" in thesis.messages[-1].content
    judges = {c.context["persona"]: c for c in transport.calls if c.phase == "judge"}
    assert "robust_s_p10" in judges["stability"].context["evaluation"]
    assert "robustness under perturbed physics" in judges["stability"].messages[0].content
    for persona in ("speed", "efficiency", "novelty"):
        assert not any(k.startswith("robust") for k in judges[persona].context["evaluation"])
        assert "perturbed physics" not in judges[persona].messages[0].content
