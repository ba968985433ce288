"""Grid geometry: positions, ROI rules, subset-inside flags, mask fractions, box sums."""

from __future__ import annotations

import numpy as np
import pytest

from dicpipe.correlate.grid import box_sums, integral_image, make_grid, mask_fraction, resolve_roi
from dicpipe.errors import ParameterError


def test_grid_positions_follow_roi_origin_and_step():
    grid = make_grid((100, 120), subset_size=11, step=7, roi=(3, 4, 50, 40))
    np.testing.assert_array_equal(grid.x[0], np.arange(3, 50, 7))
    np.testing.assert_array_equal(grid.y[:, 0], np.arange(4, 40, 7))
    assert grid.roi == (3, 4, 50, 40)
    assert grid.half == 5


def test_points_whose_subset_leaves_the_roi_keep_their_place_flagged():
    grid = make_grid((60, 60), subset_size=11, step=5, roi=(10, 10, 40, 40))
    # Column/row 10 and 15 are closer than 5 px to the ROI's first pixel; 35 too close to its end (39).
    inside_columns = grid.x[0][grid.inside[2]]
    np.testing.assert_array_equal(inside_columns, [15, 20, 25, 30])
    assert grid.shape == (6, 6)
    half = grid.half
    xs, ys = grid.x[grid.inside], grid.y[grid.inside]
    assert xs.min() - half >= 10 and xs.max() + half <= 39
    assert ys.min() - half >= 10 and ys.max() + half <= 39


def test_roi_is_inclusive_exclusive():
    assert resolve_roi((50, 80), None) == (0, 0, 80, 50)
    assert resolve_roi((50, 80), (0, 0, 80, 50)) == (0, 0, 80, 50)
    grid = make_grid((50, 80), subset_size=5, step=1, roi=(0, 0, 80, 50))
    assert grid.x.max() == 79 and grid.y.max() == 49
    assert grid.inside[2, 2] and grid.inside[47, 77] and not grid.inside[48, 78]


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        ({"subset_size": 20, "step": 5}, "odd"),
        ({"subset_size": 3, "step": 5}, "at least 5"),
        ({"subset_size": 61, "step": 5}, "larger than the image"),
        ({"subset_size": 21, "step": 0}, "--step"),
        ({"subset_size": 21, "step": 2.5}, "--step"),
        ({"subset_size": 21, "step": 5, "roi": (0, 0, 100, 40)}, "not a non-empty region"),
        ({"subset_size": 21, "step": 5, "roi": (30, 0, 30, 40)}, "not a non-empty region"),
        ({"subset_size": 21, "step": 5, "roi": (0, 0, 15, 40)}, "larger than the ROI"),
        ({"subset_size": 21, "step": 5, "roi": (0, 0, 15)}, "four integers"),
    ],
)
def test_bad_geometry_raises_one_sentence(kwargs, words):
    with pytest.raises(ParameterError, match=words) as info:
        make_grid((50, 60), **kwargs)
    assert str(info.value).endswith(".") and "\n" not in str(info.value)


def test_box_sums_equal_direct_sums():
    rng = np.random.default_rng(3)
    image = rng.normal(size=(40, 50))
    integral = integral_image(image)
    x = np.array([3, 10, 46]); y = np.array([3, 20, 36])
    expected = [image[r - 3:r + 4, c - 3:c + 4].sum() for c, r in zip(x, y)]
    # float64 integral image, values O(1): differences agree to ~1e-13 (measured 3e-14)
    np.testing.assert_allclose(box_sums(integral, x, y, 3), expected, rtol=0, atol=1e-11)


def test_mask_fraction_counts_subset_pixels_in_the_mask():
    mask = np.zeros((30, 30), np.uint8)
    mask[:, :15] = 255  # columns 0..14 are in the mask
    x = np.array([10, 14, 15, 20]); y = np.array([10, 10, 10, 10])
    # subset 5 (columns x-2..x+2): 5/5, 3/5, 2/5, 0/5 of its columns are in the mask
    np.testing.assert_allclose(mask_fraction(mask, x, y, 5), [1.0, 0.6, 0.4, 0.0], rtol=0, atol=1e-12)
