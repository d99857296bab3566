import numpy as np
import pytest
from scipy import stats

from services.orchestrator.analysis.critique_actions import (
    categorise_parameter,
    change_magnitude,
    changed_categories,
    chi_square,
    classify_critique,
    compare_change_magnitudes,
    cooccurrence,
    critique_criteria,
    merge_tables,
    parameter_categories,
    pool_magnitudes,
    uniform_cell_chi2,
)
from services.orchestrator.engine.records import (
    CandidateRecord,
    CandidateState,
    DesignProposal,
    JudgeCritique,
    RoundRecord,
)

ANT_DEFAULT = [0.25, 0.2, 0.2, 0.2, 0.2, 0.4, 0.4, 0.08, 0.08, 0.08]
# Ant ranges: p1 [0.05, 1.0] (torso), p4 [0.05, 0.8] (legs), p8 [0.01, 0.3] (size).


def moved(index: int, by: float, base=ANT_DEFAULT) -> list[float]:
    out = list(base)
    out[index] += by
    return out


LEGS = moved(3, 0.3)  # p4 by 0.4 of its range
TORSO = moved(0, 0.2)  # p1 by ~0.21 of its range


def round_record(k: int, designs: list[list[float]], judges: dict[str, str | None], winner=ANT_DEFAULT,
                 phase: str = "synthesis") -> RoundRecord:
    proposals = [DesignProposal(phase=phase, index=i, params=d) for i, d in enumerate(designs)]
    return RoundRecord(
        round=k,
        theses=proposals if phase == "thesis" else [],
        syntheses=proposals if phase == "synthesis" else [],
        candidates=[CandidateRecord(candidate_id=f"w{k}", round=k, design_index=0, reward_index=0, params=winner,
                                    state=CandidateState.SUCCEEDED, s=100.0)],
        winner_id=f"w{k}",
        judges=[JudgeCritique(persona=p, observation=o) for p, o in judges.items()],
    )


EXPECTED_CATEGORIES = {
    "ant": ["torso"] + ["legs"] * 6 + ["size"] * 3,
    "half_cheetah": ["torso"] * 4 + ["legs"] * 12 + ["size"] * 8,
    "hopper": ["torso"] + ["legs"] * 5 + ["size"] * 4,
    "swimmer": ["torso", "legs", "legs", "size", "size", "size"],
    "walker2d": ["torso"] + ["legs"] * 5 + ["size"] * 4,
}


@pytest.mark.parametrize("task", sorted(EXPECTED_CATEGORIES))
def test_every_parameter_of_every_task_gets_a_category(task):
    categories = parameter_categories(task)
    assert list(categories) == [f"p{i}" for i in range(1, len(categories) + 1)]
    assert list(categories.values()) == EXPECTED_CATEGORIES[task]


def test_category_rule_on_meanings():
    assert categorise_parameter("thigh capsule radius") == "size"
    assert categorise_parameter("leg attachment x-offset from the torso centre") == "legs"  # legs named first
    assert categorise_parameter("torso sphere radius") == "torso"  # a sphere, not a capsule
    assert categorise_parameter("front (torso) segment length") == "torso"
    assert categorise_parameter("tail fin angle") == "other"


def test_classify_critique_keywords():
    assert classify_critique("The morphology covers clearly more ground than the reference, showing a fast gait.") \
        == {"speed"}
    assert classify_critique("The morphology falls behind the reference in forward progress.") == {"speed"}
    assert classify_critique("The design terminates well before the episode limit, indicating falls.") \
        == {"stability"}
    assert classify_critique("It burns energy and torque for little distance.") == {"efficiency", "speed"}
    assert classify_critique("Nearly a copy of an existing archive design, a sign of collapse into repeats.") \
        == {"novelty"}
    assert classify_critique("[offline] A centre of mass high above a narrow support invites roll and pitch "
                             "tip-over.") == {"stability"}
    assert classify_critique(None) == frozenset() and classify_critique("Looks fine.") == frozenset()


def test_critique_criteria_sources():
    text = "The body wobbles and tips over at speed."
    assert critique_criteria("efficiency", text, by="persona") == {"efficiency"}
    assert critique_criteria("efficiency", text, by="text") == {"stability", "speed"}
    assert critique_criteria("efficiency", text, by="both") == {"efficiency", "stability", "speed"}
    assert critique_criteria("speed", None) == frozenset()  # a judge with nothing to say raises nothing
    with pytest.raises(ValueError, match="by must be"):
        critique_criteria("speed", text, by="judge")


def test_changed_categories_relative_to_range():
    assert changed_categories(ANT_DEFAULT, ANT_DEFAULT, "ant") == set()
    assert changed_categories(ANT_DEFAULT, LEGS, "ant") == {"legs"}
    # p8 range 0.29: a 0.005 move is 1.7 % (unchanged at 2 %), 0.01 is 3.4 %.
    assert changed_categories(ANT_DEFAULT, moved(7, 0.005), "ant") == set()
    assert changed_categories(ANT_DEFAULT, moved(7, 0.01), "ant") == {"size"}
    assert changed_categories(ANT_DEFAULT, moved(0, 0.2, LEGS), "ant") == {"legs", "torso"}
    with pytest.raises(ValueError, match="9 values but the ant design space has 10"):
        changed_categories(ANT_DEFAULT, ANT_DEFAULT[:9], "ant")


def test_cooccurrence_counts_and_chi_square_by_hand():
    # t1, t2: the speed judge spoke and both next designs changed the legs;
    # t3, t4: only the novelty judge spoke and both next designs changed the torso.
    spoke = {"speed": "short strides", "novelty": "similar to the archive"}
    quiet = {"speed": None, "novelty": "similar to the archive"}
    rounds = [round_record(1, [], spoke), round_record(2, [LEGS, LEGS], spoke),
              round_record(3, [LEGS, LEGS], quiet), round_record(4, [TORSO, TORSO], quiet),
              round_record(5, [TORSO, TORSO], {})]
    table = cooccurrence(rounds, "ant", by="persona")
    # Pairs: 2 critiques x 2 designs (t1, t2) + 1 x 2 (t3, t4) = 12.
    assert (table.pairs, table.transitions, table.critiques, table.design_changes) == (12, 4, 6, 8)
    assert table.critique_totals["speed"] == 4 and table.critique_totals["novelty"] == 8
    assert table.change_totals == {"legs": 8, "torso": 4, "size": 0}
    assert table.observed["speed"] == {"legs": 4, "torso": 0, "size": 0}
    assert table.contingency("speed", "legs").tolist() == [[4, 0], [4, 4]]
    cells = {(c.criterion, c.category): c for c in chi_square(table)}
    speed_legs = cells[("speed", "legs")]
    # expected 4 * 8 / 12; chi2 = n (ad - bc)^2 / (r1 r2 c1 c2) = 12 * 16^2 / (4 * 8 * 8 * 4) = 3.
    assert speed_legs.expected == pytest.approx(8 / 3)
    assert speed_legs.chi2 == pytest.approx(3.0) and speed_legs.p == pytest.approx(stats.chi2.sf(3.0, 1))
    assert cells[("speed", "size")].chi2 is None and cells[("speed", "size")].p is None  # empty column
    assert cells[("efficiency", "legs")].chi2 is None  # no efficiency critique at all
    assert len(cells) == 4 * 3
    q_values = [c.q for c in chi_square(table) if c.q is not None]
    assert all(q >= c.p for q, c in zip(q_values, [c for c in chi_square(table) if c.p is not None], strict=True))


def test_planted_association_is_significant_and_independence_gives_zero():
    rng = np.random.default_rng(3)
    rounds = [round_record(1, [], {"speed": "slow gait", "stability": "steady"})]
    for k in range(2, 40):
        speed_spoke = rounds[-1].judges[0].observation is not None
        designs = [LEGS if speed_spoke else TORSO for _ in range(2)]
        judges = {"speed": "slow gait" if rng.random() < 0.5 else None, "stability": "steady"}
        rounds.append(round_record(k, designs, judges))
    cells = {(c.criterion, c.category): c for c in chi_square(cooccurrence(rounds, "ant", by="persona"))}
    assert cells[("speed", "legs")].chi2 > 20 and cells[("speed", "legs")].q < 1e-4
    assert cells[("speed", "legs")].significant and cells[("speed", "legs")].observed > cells[("speed", "legs")].expected

    # Exactly independent: every transition has one legs and one torso design, whoever spoke.
    spoke, quiet = {"speed": "fast", "novelty": "new"}, {"speed": None, "novelty": "new"}
    rounds = [round_record(1, [], spoke), round_record(2, [LEGS, TORSO], quiet), round_record(3, [LEGS, TORSO], spoke),
              round_record(4, [LEGS, TORSO], quiet), round_record(5, [LEGS, TORSO], {})]
    table = cooccurrence(rounds, "ant", by="persona")
    cell = next(c for c in chi_square(table) if (c.criterion, c.category) == ("speed", "legs"))
    assert (cell.observed, cell.expected) == (2, pytest.approx(2.0))
    assert cell.chi2 == pytest.approx(0.0, abs=1e-12) and cell.p == pytest.approx(1.0)


def test_text_classification_and_thesis_only_rounds():
    rounds = [round_record(1, [], {"novelty": "It tips over and falls."}, phase="thesis"),
              round_record(2, [TORSO], {}, phase="thesis")]
    assert cooccurrence(rounds, "ant", by="persona").observed["stability"]["torso"] == 0
    both = cooccurrence(rounds, "ant")
    assert both.observed["stability"]["torso"] == 1 and both.observed["novelty"]["torso"] == 1
    assert cooccurrence(rounds, "ant", by="text").observed["novelty"]["torso"] == 0


def test_merge_tables_adds_counts():
    rounds = [round_record(1, [], {"speed": "fast"}), round_record(2, [LEGS], {})]
    one = cooccurrence(rounds, "ant")
    merged = merge_tables([one, one])
    assert merged.pairs == 2 and merged.observed["speed"]["legs"] == 2 and merged.change_totals["legs"] == 2


def test_paper_table_is_the_uniform_cell_statistic():
    # The paper's co-occurrence table: expected 50 in every cell, chi2 162.0, 52.0, 27.4, 16.8.
    assert [round(uniform_cell_chi2(o, 50), 1) for o in (140, 101, 87, 21)] == [162.0, 52.0, 27.4, 16.8]
    with pytest.raises(ValueError, match="expected must be > 0"):
        uniform_cell_chi2(3, 0)


def test_change_magnitude_between_consecutive_winners():
    w2 = moved(0, 0.19)  # p1 by 0.2 of its 0.95 range -> mean over 10 parameters 0.02
    w3 = moved(3, 0.375, w2)  # p4 by 0.5 of its 0.75 range -> 0.05
    rounds = [round_record(1, [], {}), round_record(2, [], {}, winner=w2), round_record(3, [], {}, winner=w3)]
    m = change_magnitude(rounds, "ant")
    assert m.values == pytest.approx([0.02, 0.05])
    assert (m.mean, m.std) == (pytest.approx(0.035), pytest.approx(0.015))
    assert m.by_category["torso"] == pytest.approx([0.2, 0.0])
    assert m.by_category["legs"] == pytest.approx([0.0, 0.5 / 6])
    assert m.category_summary("size") == (0.0, 0.0)
    # A round with no winner breaks the chain.
    gap = round_record(2, [], {}, winner=w2).model_copy(update={"winner_id": None})
    assert change_magnitude([rounds[0], gap, rounds[2]], "ant").values == []
    pooled = pool_magnitudes([m, m])
    assert pooled.values == pytest.approx([0.02, 0.05, 0.02, 0.05]) and pooled.mean == pytest.approx(0.035)


def test_compare_change_magnitudes_mann_whitney():
    r = compare_change_magnitudes([0.1, 0.2, 0.3], [0.4, 0.5, 0.6])
    assert r.u == 0.0 and r.p == pytest.approx(0.1)  # exact: 2 of the 20 orderings are as extreme
    assert compare_change_magnitudes([], [0.1]).p is None
