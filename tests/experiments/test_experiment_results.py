"""The read side's numbers on hand-made results with known answers: Δ_int from the paper's cross-over
table, tests from its per-seed table, Benjamini–Hochberg over every (task, method) pair."""

from __future__ import annotations

import math
import statistics

import pytest
from scipy import stats

from services.orchestrator.experiments.results import ExperimentResults, Retraining, SearchResult
from services.orchestrator.experiments.spec import ExperimentSpec

# The paper's cross-over table (mean S of 5 retrainings): (D2C, D2C), (D2C, Def), (Def, D2C), (Def, Def).
CROSSOVER = {"ant": (47084, 42773, 17402, 14886), "hopper": (6257, 3677, 5383, 4183), "swimmer": (8639, 9379, 904, 926)}
PRINTED_DELTA = {"ant": 1795, "hopper": 1380, "swimmer": -718}
# The paper's per-seed normalised scores (Appendix, per-seed table).
PER_SEED = {"ant": {"d2c": [3.08, 3.42, 3.03], "eureka": [0.91, 0.95, 0.96], "bo": [2.71, 2.18, 2.72]},
            "swimmer": {"d2c": [9.28, 9.47, 9.29], "eureka": [1.02, 0.97, 1.00], "bo": [0.55, 0.72, 0.60]}}


def _cell(task: str, morphology: str, reward: str, mean: float | None) -> Retraining:
    return Retraining(task=task, kind="crossover", method=None, morphology=morphology, reward=reward, params=[1.0],
                      reward_source=None, seeds=[1], scores=[mean], scores_3d=[None], mean=mean, std=None,
                      search_seed=0)


def _results(tasks, per_seed=None, crossover=None) -> ExperimentResults:
    spec = ExperimentSpec(name="t", tasks=tasks, methods=["d2c", "eureka", "bo"], seeds=[0, 1, 2])
    searches = []
    for task, methods in (per_seed or {}).items():
        for method, values in methods.items():
            for seed, value in enumerate(values):
                searches.append(SearchResult(task=task, method=method, seed=seed, run_id=f"r-{task}-{method}-{seed}",
                                             state="succeeded", best_s=1000 * value, normalised=value))
            searches += [SearchResult(task=task, method="default", seed=s, run_id=f"d-{task}-{s}", state="succeeded",
                                      best_s=1000.0, normalised=1.0) for s in range(3) if method == "d2c"]
    cells = []
    for task, means in (crossover or {}).items():
        for (m, r), mean in zip((("d2c", "d2c"), ("d2c", "default"), ("default", "d2c"), ("default", "default")),
                                means, strict=True):
            cells.append(_cell(task, m, r, mean))
    return ExperimentResults(experiment_id="e", spec=spec, searches=searches, final=[], crossover=cells)


def test_delta_int_reproduces_the_papers_interaction_terms():
    results = _results(list(CROSSOVER), crossover=CROSSOVER)
    for task, printed in PRINTED_DELTA.items():
        assert results.delta_int(task) == printed


def test_delta_int_is_undefined_without_all_four_means():
    results = _results(["ant"], crossover={"ant": (47084, 42773, None, 14886)})
    assert results.delta_int("ant") is None
    assert _results(["ant"]).delta_int("ant") is None


def test_normalised_scores_and_their_summary():
    results = _results(["ant"], per_seed={"ant": PER_SEED["ant"]})
    assert results.normalised_scores("ant", "d2c") == [3.08, 3.42, 3.03]
    mean, std, n = results.normalised_summary("ant", "d2c")
    assert n == 3 and mean == pytest.approx(3.1767, abs=1e-4) and std == pytest.approx(0.2122, abs=1e-4)
    assert results.normalised_summary("ant", "robomore") == (None, None, 0)


def test_comparisons_are_welch_and_hedges_g_on_per_seed_scores_with_bh_over_all_pairs():
    results = _results(["ant", "swimmer"], per_seed=PER_SEED)
    rows = results.comparisons("ant") + results.comparisons("swimmer")
    assert [(r["task"], r["method"]) for r in rows] == [("ant", "eureka"), ("ant", "bo"), ("swimmer", "eureka"),
                                                        ("swimmer", "bo")]  # Default is never tested
    for r in rows:
        a, b = PER_SEED[r["task"]]["d2c"], PER_SEED[r["task"]][r["method"]]
        assert r["p"] == pytest.approx(stats.ttest_ind(a, b, equal_var=False).pvalue, rel=1e-9)
        pooled = math.sqrt((statistics.variance(a) + statistics.variance(b)) / 2)  # n_a = n_b = 3
        g = (statistics.fmean(a) - statistics.fmean(b)) / pooled * (1 - 3 / (4 * 6 - 9))
        assert r["hedges_g"] == pytest.approx(g, rel=1e-9)
        assert r["mean_a"] == pytest.approx(statistics.fmean(a)) and (r["n_a"], r["n_b"]) == (3, 3)
    ant_eureka = rows[0]
    assert ant_eureka["p"] == pytest.approx(0.0026, abs=1e-4) and ant_eureka["hedges_g"] == pytest.approx(11.8, abs=0.1)
    adjusted = stats.false_discovery_control([r["p"] for r in rows], method="bh")
    assert [r["p_adjusted"] for r in rows] == pytest.approx(list(adjusted), rel=1e-9)
    assert [r["significant"] for r in rows] == [bool(q <= 0.05) for q in adjusted]


def test_comparisons_with_too_few_seeds_are_undefined_but_still_counted():
    per_seed = {"ant": {"d2c": [3.0, 3.2, 3.1], "eureka": [1.0], "bo": [2.0, 2.4, 2.1]}}
    results = _results(["ant"], per_seed=per_seed)
    eureka, bo = results.comparisons("ant")
    assert eureka["p"] is None and eureka["hedges_g"] is None and eureka["p_adjusted"] is None
    assert not eureka["significant"]
    assert bo["p_adjusted"] == pytest.approx(min(1.0, bo["p"] * 2))  # m = 2: the undefined test counts
    with pytest.raises(ValueError, match="against='robomore' is not a method of this experiment"):
        results.comparisons("ant", against="robomore")
