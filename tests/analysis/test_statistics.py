import json

import numpy as np
import pytest
from scipy import stats

from cli.main import main
from services.orchestrator.analysis.statistics import benjamini_hochberg, compare, hedges_g, welch

D2C_ANT = [3.08, 3.42, 3.03]
EUREKA_ANT = [0.91, 0.95, 0.96]


def test_welch_matches_scipy_on_random_samples():
    rng = np.random.default_rng(0)
    for _ in range(20):
        a, b = rng.normal(1, 2, size=rng.integers(2, 9)), rng.normal(0, 1, size=rng.integers(2, 9))
        t, df, p = welch(a, b)
        ref = stats.ttest_ind(a, b, equal_var=False)
        assert t == pytest.approx(ref.statistic) and p == pytest.approx(ref.pvalue) and df == pytest.approx(ref.df)


def test_hedges_g_textbook_case():
    # d = (2 - 5) / 1 = -3; J = 1 - 3 / (4 * 6 - 9) = 0.8
    assert hedges_g([1, 2, 3], [4, 5, 6]) == pytest.approx(-2.4)


def test_paper_per_seed_table_gives_other_numbers_than_its_test_table():
    # The paper prints p = 0.0014, g = 6.12 for this comparison; its own per-seed values give:
    r = compare(D2C_ANT, EUREKA_ANT)
    assert r.p == pytest.approx(0.00264, abs=5e-5)
    assert r.hedges_g == pytest.approx(11.83, abs=0.01)
    assert r.mean_a == pytest.approx(3.1767, abs=1e-4) and r.mean_b == pytest.approx(0.94)


def test_zero_variance_tests_are_undefined_not_errors():
    r = compare([0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    assert r.p is None and r.hedges_g is None
    with pytest.raises(ValueError, match="at least 2 values"):
        compare([1.0], [1.0, 2.0])


def test_benjamini_hochberg_textbook_case():
    # Worked example: p = 0.01, 0.04, 0.03, 0.005 (m = 4) -> adjusted 0.02, 0.04, 0.04, 0.02.
    adjusted = benjamini_hochberg([0.01, 0.04, 0.03, 0.005], alpha=0.05)
    assert [q for q, _ in adjusted] == pytest.approx([0.02, 0.04, 0.04, 0.02])
    assert all(sig for _, sig in adjusted)
    assert benjamini_hochberg([0.02, None, 0.04], alpha=0.05) == [(pytest.approx(0.06), False), (None, False),
                                                                  (pytest.approx(0.06), False)]


def test_cli_stats_compare_json(capsys):
    assert main(["stats", "compare", "--a", "3.08,3.42,3.03", "--b", "0.91,0.95,0.96", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) >= {"p", "hedges_g", "mean_a", "mean_b"}
    assert out["p"] == pytest.approx(0.00264, abs=5e-5)
    assert main(["stats", "compare", "--a", "1,x", "--b", "1,2"]) == 1
