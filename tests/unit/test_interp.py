"""Tests of dicpipe.correlate.interp: exact B-spline sampling through cv2.remap."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy import ndimage

from dicpipe.correlate import interp
from dicpipe.correlate.interp import (
    AUTO_GRID,
    DEFAULT_INTERPOLATION,
    INTERPOLATIONS,
    build_interpolant,
    reference_gradients,
)
from dicpipe.errors import ParameterError

PERIODS = (17.0, 23.0, 13.0)


def smooth(x, y):
    """A smooth analytic test image (periods 13-23 px) with a weak ramp."""
    return (
        np.sin(2 * np.pi * x / PERIODS[0] + 0.3) * np.cos(2 * np.pi * y / PERIODS[1])
        + 0.5 * np.sin(2 * np.pi * (x + y) / PERIODS[2])
        + 0.01 * x
    )


def smooth_dx(x, y):
    return (
        2 * np.pi / PERIODS[0] * np.cos(2 * np.pi * x / PERIODS[0] + 0.3) * np.cos(2 * np.pi * y / PERIODS[1])
        + 0.5 * 2 * np.pi / PERIODS[2] * np.cos(2 * np.pi * (x + y) / PERIODS[2])
        + 0.01
    )


def smooth_dy(x, y):
    return (
        -2 * np.pi / PERIODS[1] * np.sin(2 * np.pi * x / PERIODS[0] + 0.3) * np.sin(2 * np.pi * y / PERIODS[1])
        + 0.5 * 2 * np.pi / PERIODS[2] * np.cos(2 * np.pi * (x + y) / PERIODS[2])
    )


@pytest.fixture(scope="module")
def smooth_image():
    yy, xx = np.mgrid[0:96, 0:112].astype(np.float64)
    return smooth(xx, yy)


def sweep_positions(step=0.05):
    """Sub-pixel positions 0 .. 1 px in steps of `step` along x, y and the diagonal."""
    fractions = np.arange(0.0, 1.0 + 1e-9, step)
    base_x, base_y = np.meshgrid(np.arange(30.0, 70.0, 3.7), np.arange(30.0, 60.0, 4.1))
    xs, ys = [], []
    for fx, fy in [(1, 0), (0, 1), (1, 1)]:
        xs.append(base_x.ravel()[:, None] + fx * fractions[None, :])
        ys.append(base_y.ravel()[:, None] + fy * fractions[None, :])
    return np.concatenate(xs).astype(np.float32), np.concatenate(ys).astype(np.float32)


def test_default_interpolant_value_error_over_subpixel_sweep(smooth_image):
    # A change of OpenCV's remap (e.g. 4.x's snapping to 1/32 px) or of the up-sampling
    # would change these errors; the bound is the measured one with a margin.
    xs, ys = sweep_positions()
    truth = smooth(xs.astype(np.float64), ys.astype(np.float64))
    # the bounds below were measured for bspline5-up6, the grid that the default "auto" iterates on
    assert DEFAULT_INTERPOLATION == "auto" and AUTO_GRID == "bspline5-up6"
    interpolant = build_interpolant(smooth_image)
    assert interpolant.method == AUTO_GRID
    error = interpolant.sample(xs, ys) - truth
    # measured 2026-12-13 (bspline5-up6, OpenCV 5.1): max |error| 1.42e-3, RMS 4.7e-4
    # (image amplitude ~1.5), mean over the points at each fraction at most 1.6e-5
    assert np.abs(error).max() < 2.0e-3
    assert np.sqrt(np.mean(error**2)) < 7e-4
    assert np.abs(error.mean(axis=0)).max() < 5e-5
    # the exact quintic B-spline (nine bilinear remap fetches per value) is far more
    # sensitive to any snapping of the positions: measured max |error| 1.8e-6
    exact = build_interpolant(smooth_image, "bspline5").sample(xs, ys) - truth
    assert np.abs(exact).max() < 1e-5


def test_cv2_remap_linear_is_exact_at_float_positions():
    # OpenCV >= 5 evaluates INTER_LINEAR at the exact float position; 4.x snaps to 1/32 px,
    # which would give errors up to 1/64 px on this ramp.
    ramp = np.tile(np.arange(64, dtype=np.float32), (8, 1))
    xs = (10.0 + np.arange(0, 1.0001, 0.01)).astype(np.float32)[None, :]
    ys = np.full_like(xs, 3.0)
    values = build_interpolant(ramp, "linear").sample(xs, ys)
    # measured: max error 0.0 (float32 rounding could give ~1e-6)
    np.testing.assert_allclose(values, xs, rtol=0, atol=5e-6)


@pytest.mark.parametrize("method, order", [("bspline3", 3), ("bspline5", 5)])
def test_exact_bsplines_match_scipy(method, order, smooth_image):
    rng = np.random.default_rng(7)
    xs = rng.uniform(-0.5, smooth_image.shape[1] - 0.5, (40, 50)).astype(np.float32)
    ys = rng.uniform(-0.5, smooth_image.shape[0] - 0.5, (40, 50)).astype(np.float32)
    expected = ndimage.map_coordinates(
        smooth_image, [ys.astype(np.float64), xs.astype(np.float64)], order=order, mode="mirror"
    )
    values = build_interpolant(smooth_image, method).sample(xs, ys)
    # measured: max difference 2.4e-6 (bspline3) and 5.5e-6 (bspline5), float32 rounding
    np.testing.assert_allclose(values, expected, rtol=0, atol=1.5e-5)


@pytest.mark.parametrize("factor, bound", [(4, 1.5e-2), (6, 4e-3), (8, 2.7e-3)])
def test_upsampled_quintic_close_to_exact_quintic(factor, bound, smooth_image):
    rng = np.random.default_rng(8)
    xs = rng.uniform(0, smooth_image.shape[1] - 1, (30, 40)).astype(np.float32)
    ys = rng.uniform(0, smooth_image.shape[0] - 1, (30, 40)).astype(np.float32)
    exact = build_interpolant(smooth_image, "bspline5").sample(xs, ys)
    values = build_interpolant(smooth_image, f"bspline5-up{factor}").sample(xs, ys)
    # measured max |difference|: 9.9e-3 (4x), 2.6e-3 (6x), 1.8e-3 (8x): bilinear error on the fine grid
    assert np.abs(values - exact).max() < bound


def test_upsampled_grid_reproduces_knots(smooth_image):
    # At pixel centres the up-sampled grid holds the quintic spline's values = the pixels.
    yy, xx = np.mgrid[5:60, 5:70].astype(np.float32)
    values = build_interpolant(smooth_image, "bspline5-up4").sample(xx, yy)
    # measured: max difference 2.9e-7
    np.testing.assert_allclose(values, smooth_image[5:60, 5:70], rtol=0, atol=5e-6)


def test_cubic_keys_is_biased_compared_with_bsplines(smooth_image):
    xs, ys = sweep_positions(0.1)
    truth = smooth(xs.astype(np.float64), ys.astype(np.float64))
    errors = {
        method: np.abs(build_interpolant(smooth_image, method).sample(xs, ys) - truth).max()
        for method in ("cubic", "bspline3")
    }
    # measured: cubic (Keys a = -0.75) 3.8e-2, bspline3 1.8e-4
    assert errors["bspline3"] < 1e-3 < errors["cubic"]


def test_samples_near_the_border_use_mirror_extension(smooth_image):
    xs = np.array([[-0.5, -0.25, 0.0, 111.0, 111.5]], dtype=np.float32)
    ys = np.full_like(xs, 40.0)
    expected = ndimage.map_coordinates(smooth_image, [ys.astype(float), xs.astype(float)], order=5, mode="mirror")
    for method in ("bspline5", "bspline5-up4"):
        values = build_interpolant(smooth_image, method).sample(xs, ys)
        # measured: 1.5e-7 (bspline5), 3.3e-8 (up4: these positions are fine-grid nodes)
        np.testing.assert_allclose(values, expected, rtol=0, atol=1e-5)


def test_large_maps_are_tiled_below_the_opencv_limit(smooth_image, monkeypatch):
    rng = np.random.default_rng(9)
    xs = rng.uniform(0, 100, (3, 2000)).astype(np.float32)
    ys = rng.uniform(0, 90, (3, 2000)).astype(np.float32)
    interpolant = build_interpolant(smooth_image, "bspline3")
    direct = interpolant.sample(xs, ys)
    # force the tiled path with a tiny limit and tile width
    monkeypatch.setattr(interp, "_MAP_SIDE_LIMIT", 64)
    monkeypatch.setattr(interp, "_TILE_COLUMNS", 37)
    tiled = interpolant.sample(xs, ys)
    np.testing.assert_array_equal(tiled, direct)
    # and a 1-D map
    flat = interpolant.sample(xs[0], ys[0])
    np.testing.assert_array_equal(flat, direct[0])


def test_reference_gradients_are_the_spline_derivative(smooth_image):
    gx, gy = reference_gradients(smooth_image)
    yy, xx = np.mgrid[0:96, 0:112].astype(np.float64)
    inner = (slice(10, -10), slice(10, -10))
    # measured: max error 9.4e-5 (x) and 7.1e-5 (y) against the analytic derivative
    np.testing.assert_allclose(gx[inner], smooth_dx(xx, yy)[inner], rtol=0, atol=2e-4)
    np.testing.assert_allclose(gy[inner], smooth_dy(xx, yy)[inner], rtol=0, atol=2e-4)
    gx3, _ = reference_gradients(smooth_image, order=3)
    assert np.abs(gx3 - gx)[inner].max() > 0  # a different (less accurate) stencil


def test_every_listed_method_builds_and_samples(smooth_image):
    xs = np.array([[20.3, 40.7]], dtype=np.float32)
    ys = np.array([[30.1, 50.9]], dtype=np.float32)
    truth = smooth(xs.astype(float), ys.astype(float))
    assert DEFAULT_INTERPOLATION in INTERPOLATIONS
    for method in INTERPOLATIONS:
        interpolant = build_interpolant(smooth_image, method)
        assert interpolant.method == (AUTO_GRID if method == "auto" else method)
        assert interpolant.x_range == (-0.5, 111.5) and interpolant.y_range == (-0.5, 95.5)
        values = interpolant.sample(xs, ys)
        assert values.dtype == np.float32 and values.shape == xs.shape
        # measured worst: linear 1.8e-2, cubic 8.2e-3, bspline5-up4 1.5e-3
        np.testing.assert_allclose(values, truth, rtol=0, atol=3e-2)


@pytest.mark.parametrize(
    "image, method, text",
    [
        (np.zeros((10, 10)), "bicubic", "interpolation must be one of"),
        (np.zeros((10, 10, 3)), "bspline3", "must be 2-D"),
        (np.full((10, 10), np.nan), "bspline3", "NaN"),
    ],
)
def test_bad_input_raises_one_sentence(image, method, text):
    with pytest.raises(ParameterError, match=text):
        build_interpolant(image, method)


def test_map_shape_mismatch_and_too_large_upsampling():
    interpolant = build_interpolant(np.zeros((10, 10)), "linear")
    with pytest.raises(ParameterError, match="same shape"):
        interpolant.sample(np.zeros((2, 3)), np.zeros((3, 2)))
    with pytest.raises(ParameterError, match="32767"):
        build_interpolant(np.zeros((10, 4200), dtype=np.float32), "bspline5-up8")
    with pytest.raises(ParameterError, match="order"):
        reference_gradients(np.zeros((10, 10)), order=4)


def test_opencv_version_is_pinned_for_exact_remap():
    assert int(cv2.__version__.split(".")[0]) >= 5


@pytest.mark.parametrize("method", ["bspline5-up4", "bspline3", "linear"])
def test_sample_grid_takes_positions_on_the_sampled_grid(method, smooth_image):
    rng = np.random.default_rng(10)
    xs = rng.uniform(0, 100, (5, 30)).astype(np.float32)
    ys = rng.uniform(0, 90, (5, 30)).astype(np.float32)
    interpolant = build_interpolant(smooth_image, method)
    scale, offset = interpolant.grid_transform
    assert (scale, offset) == ((4.0, 8.0) if method == "bspline5-up4" else (1.0, 0.0))
    grid_values = interpolant.sample_grid(xs * np.float32(scale) + np.float32(offset),
                                          ys * np.float32(scale) + np.float32(offset))
    np.testing.assert_array_equal(grid_values, interpolant.sample(xs, ys))


@pytest.mark.parametrize("order", [3, 5])
@pytest.mark.parametrize("shape", [(97, 64), (7, 5), (40, 3), (1, 9), (2, 2)])
def test_bspline_coefficients_equal_scipys_mirror_spline_filter(order, shape):
    # the finite inverse filter over the symmetric extension is SciPy's recursive filter to
    # double precision (measured: at most 6e-15 of the largest coefficient), short sides included
    image = np.random.default_rng(3).random(shape) * 65535.0
    expected = ndimage.spline_filter(image, order=order, mode="mirror")
    got = interp.bspline_coefficients(image, order=order)
    assert got.dtype == np.float64 and got.shape == shape
    assert np.max(np.abs(got - expected)) <= 2e-14 * np.max(np.abs(expected))


@pytest.mark.parametrize("order", [3, 5])
def test_single_precision_coefficients_are_within_float32_resolution(order):
    # the shorter filter for float32 storage: measured at most 8.5e-10 of the largest value on
    # white noise (the worst case for the cut tail), against float32's 6e-8
    image = np.random.default_rng(5).uniform(0.0, 65535.0, (300, 257))
    exact = interp.bspline_coefficients(image, order=order)
    single = interp.bspline_coefficients(image, order=order, single=True)
    assert interp._inverse_bspline_filter(order, True).size < interp._inverse_bspline_filter(order).size
    assert np.max(np.abs(single - exact)) <= 2e-9 * np.max(np.abs(image))
