"""Figures: the data preparation has known answers; every figure is a PNG of its declared size."""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from services.orchestrator.reports import figures as f


def _size(png: bytes) -> tuple[int, int]:
    with Image.open(io.BytesIO(png)) as image:
        image.load()  # decodes the whole image, not only the header
        assert image.format == "PNG"
        return image.size


def test_best_so_far_is_the_running_maximum_over_rounds_skipping_rounds_before_any_score():
    scores = [(2, 5.0), (1, None), (3, 30.0), (2, None), (3, 1.0), (4, None), (5, 12.0)]
    assert f.best_so_far(scores) == [(2, 5.0), (3, 30.0), (4, 30.0), (5, 30.0)]
    assert f.best_so_far([(1, None)]) == []
    assert f.best_so_far([]) == []


def test_normalisation_by_the_default_score_and_its_refusals():
    assert f.normalise(45.0, 15.0) == pytest.approx(3.0)
    assert f.normalise(None, 15.0) is None and f.normalise(3.0, None) is None
    assert f.normalise(3.0, 0.0) is None and f.normalise(3.0, -2.0) is None


def test_mean_std_is_the_sample_std_as_in_the_papers_per_seed_table():
    mean, std, n = f.mean_std([3.08, 3.42, 3.03])  # D2C on Ant: printed as 3.18 ± 0.21
    assert (round(mean, 2), round(std, 2), n) == (3.18, 0.21, 3)
    assert f.mean_std([2.0, None]) == (2.0, 0.0, 1)
    assert f.mean_std([None]) == (None, None, 0)


def test_band_over_seeds_carries_a_curve_forward_and_counts_only_seeds_that_started():
    band = f.band_over_seeds([{1: 1.0, 2: 2.0}, {2: 1.0, 4: 3.0}])
    assert band.rounds == [1, 2, 4]
    assert band.n == [1, 2, 2]
    assert band.mean == pytest.approx([1.0, 1.5, 2.5])  # round 4: seed 1 carried at 2.0, seed 2 at 3.0
    assert band.std == pytest.approx([0.0, np.std([2.0, 1.0], ddof=1), np.std([2.0, 3.0], ddof=1)])


def test_broken_scale_when_one_task_dwarfs_the_rest_and_not_otherwise():
    # The paper's bars (mean + std): Swimmer's D2C towers over everything else.
    tops = [3.39, 0.97, 2.85, 0.94, 1.54, 0.9, 0.0, 0.07, 9.46, 1.03, 0.71, 1.14, 1.65, 0.77, 0.0]
    low, high = f.broken_scale(tops)
    assert low == (0.0, pytest.approx(3.39 * 1.15))
    assert high[0] == pytest.approx(9.46 * 0.8) and high[1] == pytest.approx(9.46 * 1.08)
    assert high[0] > low[1]
    assert f.broken_scale([1.0, 1.2, 0.9, 1.4, 1.1, 0.8]) is None  # nothing dwarfs anything
    assert f.broken_scale([10.0, 9.0, 8.0, 1.0, 1.0, 1.0]) is None  # half the bars are tall: not "a few"
    assert f.broken_scale([5.0, 1.0]) is None  # too few bars to break


def test_each_figure_is_a_png_of_its_declared_size():
    band = f.Band(rounds=[1, 2, 3], mean=[1.0, 1.5, 2.0], std=[0.1, 0.2, 0.1], n=[3, 3, 3])
    mean = {("ant", "d2c"): 3.18, ("ant", "bo"): 2.54, ("swimmer", "d2c"): 9.35, ("swimmer", "bo"): 0.62,
            ("hopper", "d2c"): 1.51, ("hopper", "bo"): 0.0}
    std = dict.fromkeys(mean, 0.1)
    image = np.zeros((30, 40, 3), dtype=np.uint8)
    cases = [
        (f.best_so_far_figure([(1, 10.0), (2, 40.0)], [(1, 10.0), (2, 40.0)], default=12.0, zero_shot=30.0,
                              failed=[2]), f.size_px("wide")),
        (f.grouped_bars_figure(["ant", "hopper", "swimmer"], ["d2c", "bo"], mean, std, "S / Default", "bars",
                               reference=1.0), f.size_px("wide")),  # broken scale
        (f.grouped_bars_figure(["ant"], ["d2c", "bo"], mean, std, "S / Default", "bars"), f.size_px("wide")),
        (f.normalised_rounds_figure([("ant", {"d2c": band}), ("swimmer", {"d2c": band})], {"ant": 1.2}),
         f.size_px("square", columns=2)),
        (f.similarity_figure([("ant", ["d2c", "bo"], np.eye(2)), ("mean", ["d2c", "bo", "x"], np.full((3, 3), np.nan)),
                              ("swimmer", ["d2c"], np.eye(1)), ("hopper", ["d2c"], np.eye(1))], columns=3),
         f.size_px("square", rows=2, columns=3)),
        (f.gallery_figure([(image, "a"), (None, "b"), (image, "c")], columns=2), f.size_px("gallery_cell", 2, 2)),
        (f.training_curve_figure({"c1": [(0, 0.0), (100, 5.0)]}), f.size_px("wide")),
        (f.cooccurrence_figure(np.array([[3, 1], [0, 2]]), np.array([[2.0, 2.0], [1.0, 1.0]]), ["speed", "stability"],
                               ["legs", "torso"]), f.size_px("wide")),
    ]
    for png, size in cases:
        assert _size(png) == size


def test_figures_refuse_data_that_does_not_fit():
    with pytest.raises(ValueError, match="at least one image"):
        f.gallery_figure([])
    with pytest.raises(ValueError, match=r"matrix shape \(2, 2\) does not match 3 labels"):
        f.similarity_figure([("ant", ["a", "b", "c"], np.eye(2))])
    with pytest.raises(ValueError, match="must be 2 x 2"):
        f.cooccurrence_figure(np.zeros((2, 3)), np.zeros((2, 3)), ["a", "b"], ["x", "y"])
    with pytest.raises(ValueError, match="at least one task"):
        f.normalised_rounds_figure([])


def test_methods_keep_their_colour_across_figures_and_unknown_ones_get_distinct_ones():
    assert f.method_colour("d2c") == f.METHOD_COLOURS["d2c"]
    order = ["d2c", "gpt-mini", "gpt-nano"]
    assert f.method_colour("gpt-mini", order) != f.method_colour("gpt-nano", order)
    assert f.method_label("zero_shot") == "zero-shot" and f.task_label("walker2d") == "Walker2D"
