import itertools

import numpy as np
import pytest

from services.orchestrator.analysis.hypervolume import (
    Bounds,
    dimensions,
    hypervolume,
    normalisation_bounds,
    objectives,
    pareto_front,
    run_hypervolume,
)
from services.orchestrator.engine.records import CandidateRecord, CandidateState


def grid_volume(points: np.ndarray, reference: np.ndarray, upper: np.ndarray, cells: int = 40) -> float:
    """Brute force: the fraction of a lattice of cell centres in [reference, upper] dominated by some point."""
    points = np.asarray(points, dtype=float)
    axes = [lo + (np.arange(cells) + 0.5) * (hi - lo) / cells for lo, hi in zip(reference, upper, strict=True)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(reference))
    covered = np.any(np.all(grid[:, None, :] <= points[None, :, :], axis=2), axis=1)
    return float(covered.mean() * np.prod(upper - reference))


def test_unit_boxes_and_staircases_by_hand():
    assert hypervolume([[1.0, 1.0]], [0.0, 0.0]) == pytest.approx(1.0)
    assert hypervolume([[1.0, 1.0, 1.0]], [0.0, 0.0, 0.0]) == pytest.approx(1.0)
    # Staircase (1,3), (2,2), (3,1): 3 + 2 + 1 unit columns.
    assert hypervolume([[1, 3], [2, 2], [3, 1]], [0, 0]) == pytest.approx(6.0)
    # 3-D: boxes 2x1x1 and 1x2x1 overlap in a unit cube -> 3; a third box 1x1x2 adds 1 more.
    assert hypervolume([[2, 1, 1], [1, 2, 1]], [0, 0, 0]) == pytest.approx(3.0)
    assert hypervolume([[2, 1, 1], [1, 2, 1], [1, 1, 2]], [0, 0, 0]) == pytest.approx(4.0)
    # A reference point other than the origin shifts every box.
    assert hypervolume([[3, 3]], [1, 2]) == pytest.approx(2.0)


def test_points_not_beating_the_reference_add_nothing():
    assert hypervolume([[1.0, 0.0], [0.5, 2.0]], [0.0, 0.0]) == pytest.approx(1.0)
    assert hypervolume(np.zeros((0, 3)), [0, 0, 0]) == 0.0
    assert hypervolume([[-1.0, 5.0, 5.0]], [0, 0, 0]) == 0.0


def test_pareto_front_drops_dominated_points_and_duplicates():
    front = pareto_front([[1, 3], [2, 2], [1, 1], [2, 2], [3, 1], [2, 1.5]])
    assert front.tolist() == [[1, 3], [2, 2], [3, 1]]
    assert pareto_front([[1, 1, 1], [1, 1, 2]]).tolist() == [[1, 1, 2]]
    # Incomparable points stay, equal in one objective but better in another do not.
    assert pareto_front([[1, 2, 0], [2, 1, 0], [1, 1, 0]]).tolist() == [[1, 2, 0], [2, 1, 0]]


def test_dominated_points_order_and_monotonicity():
    rng = np.random.default_rng(1)
    for d in (2, 3):
        pts = rng.uniform(0.05, 1.0, size=(12, d))
        hv = hypervolume(pts, np.zeros(d))
        dominated = pts * rng.uniform(0.2, 0.99, size=pts.shape)  # each below some existing point
        assert hypervolume(np.vstack([pts, dominated]), np.zeros(d)) == pytest.approx(hv)
        assert hypervolume(pts[rng.permutation(12)], np.zeros(d)) == pytest.approx(hv)
        prefix = [hypervolume(pts[:k], np.zeros(d)) for k in range(1, 13)]
        assert all(b >= a - 1e-12 for a, b in itertools.pairwise(prefix))
        assert hypervolume(np.vstack([pts, [np.ones(d) * 1.5]]), np.zeros(d)) == pytest.approx(1.5**d)


@pytest.mark.parametrize("d", [2, 3])
def test_matches_a_brute_force_grid_on_random_sets(d):
    rng = np.random.default_rng(7 + d)
    for _ in range(5):
        # Coordinates on a 1/8 lattice, so the 40-cell grid (a multiple of 8) counts the volume exactly.
        pts = rng.integers(1, 9, size=(rng.integers(2, 8), d)) / 8.0
        exact = hypervolume(pts, np.zeros(d))
        assert exact == pytest.approx(grid_volume(pts, np.zeros(d), np.ones(d)), abs=1e-9)
        assert len(pareto_front(pts)) >= 1


def test_four_objectives_by_slicing():
    assert hypervolume([[1, 1, 1, 2], [2, 1, 1, 1]], [0, 0, 0, 0]) == pytest.approx(3.0)


def test_bad_points_are_refused():
    with pytest.raises(ValueError, match="2 objectives but the reference has 3"):
        hypervolume([[1, 1]], [0, 0, 0])
    with pytest.raises(ValueError, match="non-finite"):
        hypervolume([[1, np.nan]], [0, 0])


def metrics(score, upright=1.0, fall=0.0, epm=2.0):
    m = {"score": score, "uprightness": upright, "fall_rate": fall}
    if epm is not None:
        m["energy_per_metre"] = epm
    return m


def test_objectives_per_task():
    for task in ("ant", "hopper", "walker2d"):  # the paper's 3-D tasks; the others' stability is uninformative
        assert dimensions(task) == ("distance", "stability", "efficiency")
    for task in ("half_cheetah", "swimmer"):
        assert dimensions(task) == ("distance", "efficiency")
    with pytest.raises(ValueError, match="'crab' has no hypervolume objectives"):
        dimensions("crab")
    assert objectives(metrics(100.0, upright=0.8, fall=0.25, epm=4.0), "hopper") == pytest.approx((100.0, 0.6, 0.25))
    assert objectives(metrics(100.0, epm=4.0), "half_cheetah") == pytest.approx((100.0, 0.25))
    # No energy_per_metre: the body barely moved -> efficiency 0. Upside down clips to 0 stability.
    assert objectives(metrics(5.0, upright=-0.5, epm=None), "ant") == (5.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="uprightness"):
        objectives({"score": 1.0, "energy_per_metre": 1.0}, "walker2d")
    with pytest.raises(ValueError, match="no hypervolume objectives"):
        objectives(metrics(1.0), "humanoid")
    with pytest.raises(ValueError, match="fall_rate"):
        objectives(metrics(1.0, fall=1.5), "ant")


def test_run_hypervolume_normalises_with_shared_bounds():
    run_a = [metrics(100.0, upright=1.0, epm=1.0), None, {}]  # efficiency 1
    run_b = [metrics(200.0, upright=0.5, epm=4.0)]  # efficiency 0.25
    bounds = normalisation_bounds([run_a, run_b], "ant")
    assert bounds.lower == (0.0, 0.0, 0.0) and bounds.upper == pytest.approx((200.0, 1.0, 1.0))
    # run_a: (0.5, 1, 1) -> 0.5; run_b: (1, 0.5, 0.25) -> 0.125; both together 0.5 + 0.125 - overlap 0.0625.
    assert run_hypervolume(run_a, "ant", bounds) == pytest.approx(0.5)
    assert run_hypervolume(run_b, "ant", bounds) == pytest.approx(0.125)
    assert run_hypervolume(run_a + run_b, "ant", bounds) == pytest.approx(0.5625)
    assert run_hypervolume([None], "ant", bounds) == 0.0
    observed = normalisation_bounds([run_a, run_b], "ant", lower="observed")
    assert observed.lower == pytest.approx((100.0, 0.5, 0.25))
    with pytest.raises(ValueError, match="outside the bounds"):
        run_hypervolume([metrics(400.0)], "ant", bounds)
    with pytest.raises(ValueError, match="computed for task 'ant'"):
        run_hypervolume(run_a, "hopper", bounds)


def test_constant_axis_gets_full_width():
    bounds = Bounds(task="swimmer", lower=(0.0, 0.0), upper=(10.0, 0.0))
    assert bounds.normalise((5.0, 0.0)) == (0.5, 1.0)


def test_candidate_records_are_read_and_failed_ones_skipped():
    ok = CandidateRecord(candidate_id="a", round=1, design_index=0, reward_index=0, params=[0.1],
                         state=CandidateState.SUCCEEDED, s=50.0, metrics=metrics(50.0, epm=2.0))
    failed = CandidateRecord(candidate_id="b", round=1, design_index=1, reward_index=0, params=[0.1],
                             state=CandidateState.FAILED, metrics=metrics(500.0))
    bounds = normalisation_bounds([[ok, failed]], "swimmer")
    assert bounds.upper == pytest.approx((50.0, 0.5))
    assert run_hypervolume([ok, failed], "swimmer", bounds) == pytest.approx(1.0)
