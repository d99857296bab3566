import numpy as np
import pytest

from shared.scoring import score_trajectory


def test_score_sums_2d_and_3d_distance_over_post_step_times():
    # A torso walking 1 m per step along x at height 1, then diagonally.
    pos = np.array([[1.0, 0.0, 1.0], [2.0, 0.0, 1.0], [3.0, 4.0, 1.0]])
    score = score_trajectory(pos)
    assert score.length == 3
    assert score.s == pytest.approx(1.0 + 2.0 + 5.0)
    assert score.s_3d == pytest.approx(np.sqrt(2) + np.sqrt(5) + np.sqrt(26))


def test_score_counts_the_terminating_step_and_nothing_after():
    pos = np.array([[3.0, 4.0, 0.5], [6.0, 8.0, 0.5], [100.0, 0.0, 0.5]])
    score = score_trajectory(pos, done=[0, 1, 1])
    assert score.length == 2
    assert score.s == pytest.approx(5.0 + 10.0)


def test_score_without_height_is_2d_for_both_variants():
    pos = np.array([[0.0, 1.0, 9.0], [0.0, 2.0, 9.0]])
    score = score_trajectory(pos, include_height=False)
    assert score.s == score.s_3d == pytest.approx(3.0)


def test_score_rejects_a_malformed_trajectory():
    with pytest.raises(ValueError, match=r"shape \(T, 3\)"):
        score_trajectory(np.zeros((4, 2)))
