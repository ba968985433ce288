"""The exact septic B-spline and ``--interpolation auto``'s last step with it (dicpipe.correlate.polish)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from dicpipe import threads
from dicpipe.correlate import CorrelateOptions, correlate_pair
from dicpipe.correlate import polish
from dicpipe.correlate.interp import SEPTIC_WINDOW_MARGIN, build_interpolant, septic_interpolant
from dicpipe.errors import ParameterError
from tests.unit._blobs import affine_field, pair


def beta7(x: np.ndarray) -> np.ndarray:
    """The centred septic B-spline from its truncated-power form (Unser 1999, eq. 5), independent of the kernel."""
    total = np.zeros_like(x)
    for k in range(9):
        total += (-1) ** k * math.comb(8, k) * np.clip(x + 4.0 - k, 0.0, None) ** 7
    return total / math.factorial(7)


def test_the_septic_kernel_is_the_septic_b_spline():
    rng = np.random.default_rng(1)
    coefficients = rng.standard_normal((30, 34))
    x = rng.uniform(8.0, 25.0, (3, 7)).astype(np.float32)
    y = rng.uniform(8.0, 21.0, (3, 7)).astype(np.float32)
    interpolant = septic_interpolant(np.zeros((30, 34)))
    object.__setattr__(interpolant, "_source", coefficients)
    values = interpolant.sample(x, y).astype(np.float64)
    rows, cols = np.arange(30.0), np.arange(34.0)
    expected = np.array([beta7(float(yy) - rows) @ coefficients @ beta7(float(xx) - cols)
                         for xx, yy in zip(x.ravel(), y.ravel())]).reshape(x.shape)
    np.testing.assert_allclose(values, expected, rtol=0, atol=1e-5)  # float32 output of values ~3


def test_the_septic_spline_interpolates_the_pixels_and_a_smooth_polynomial():
    rng = np.random.default_rng(2)
    image = rng.random((40, 45))
    yy, xx = np.mgrid[0:40, 0:45].astype(np.float32)
    exact = septic_interpolant(image)
    assert np.abs(exact.sample(xx, yy) - image).max() < 1e-6  # float32 output
    # a smooth polynomial between the pixels, beyond the reach of the mirror boundary (whose effect
    # on the coefficients decays as 0.535^distance): measured error 3.0e-6 (a tap offset by one
    # pixel would give about 0.1; the weights themselves are checked above)
    def poly(x, y):
        return ((x - 55.0) / 10.0) ** 7 + 0.5 * ((y - 50.0) / 5.0) ** 6 * (x / 110.0)

    image = poly(*np.meshgrid(np.arange(110.0), np.arange(100.0)))
    px = rng.uniform(45.0, 65.0, (1, 50)).astype(np.float32)
    py = rng.uniform(45.0, 55.0, (1, 50)).astype(np.float32)
    values = septic_interpolant(image).sample(px, py)
    np.testing.assert_allclose(values, poly(px.astype(float), py.astype(float)), rtol=0, atol=1e-5)  # values up to 1
    assert build_interpolant(image, "bspline7").method == "bspline7"


def test_a_window_of_the_septic_spline_is_the_whole_images_spline_inside_its_margin():
    rng = np.random.default_rng(3)
    image = rng.random((120, 140))
    window = (30, 20, 110, 100)
    inner = SEPTIC_WINDOW_MARGIN + 4
    x = rng.uniform(window[0] + inner, window[2] - inner, (4, 25)).astype(np.float32)
    y = rng.uniform(window[1] + inner, window[3] - inner, (4, 25)).astype(np.float32)
    whole, part = septic_interpolant(image), septic_interpolant(image, window)
    assert part.x_range == whole.x_range and part.y_range == whole.y_range
    np.testing.assert_allclose(part.sample(x, y), whole.sample(x, y), rtol=0, atol=1e-6)


def test_septic_sampling_does_not_depend_on_the_thread_count():
    rng = np.random.default_rng(4)
    interpolant = septic_interpolant(rng.random((200, 210)))
    x = rng.uniform(-0.5, 209.5, (300, 961)).astype(np.float32)
    y = rng.uniform(-0.5, 199.5, (300, 961)).astype(np.float32)
    with threads.thread_budget(1):
        one = interpolant.sample_grid(x, y)
    with threads.thread_budget(2):
        two = interpolant.sample_grid(x, y)
    np.testing.assert_array_equal(one, two)


def _blob_pair(forward, noise):
    reference, deformed = pair((200, 200), forward, sigma=1.5)
    rng = np.random.default_rng(3)
    return [(image + noise * rng.standard_normal(image.shape)).astype(np.float32) for image in (reference, deformed)]


def _inner_error(field, forward):
    u, v = forward(field.x, field.y)
    inner = field.valid & (field.x >= 40) & (field.x <= 160) & (field.y >= 40) & (field.y <= 160)
    return float(np.sqrt(np.mean(((field.u - u) ** 2 + (field.v - v) ** 2)[inner])))


FIELDS = {"translation": affine_field(0.37, -0.21, 0, 0, 0, 0, (100, 100)),
          "rotation and strain": affine_field(0.3, -0.2, 0.004, -0.006, 0.007, -0.003, (100, 100))}


@pytest.mark.parametrize("name", FIELDS)
def test_auto_takes_the_exact_spline_on_a_noise_free_smooth_pair(name):
    # measured 2026-12-18 (blobs of 1.5 px, 200 px, subset 31, step 10, points 40 px from the edge):
    # bspline5-up6 1.73e-4 / 1.29e-4 px, auto 9.0e-6 / 7.4e-6 (bspline7 throughout 8.5e-6 / 6.7e-6);
    # the trial's misfit floor falls 66 / 80 times
    forward = FIELDS[name]
    reference, deformed = _blob_pair(forward, 0.0)
    grid = correlate_pair(reference, deformed, CorrelateOptions(step=10, interpolation="bspline5-up6"))
    auto = correlate_pair(reference, deformed, CorrelateOptions(step=10))
    info = auto.meta["interpolant"]
    assert auto.meta["options"]["interpolation"] == "auto" and grid.meta["interpolant"] is None
    assert info["polished"] and info["floor_ratio"] > 3 * polish.MIN_FLOOR_RATIO
    near_edge = info["n_near_edge_kept_grid"]
    assert info["n_polished"] + near_edge == int(auto.valid.sum()) and info["n_failed_kept_grid"] == 0
    assert 0 < near_edge < 0.3 * auto.valid.sum()
    np.testing.assert_array_equal(auto.valid, grid.valid)
    assert _inner_error(auto, forward) < 2e-5 < 5e-5 < _inner_error(grid, forward)
    # the trial's sampling and the refinement are counted, in the result and in the work done: one
    # iteration at each of the trial's points, one (at one point two) at each point refined again
    added = auto.iterations[auto.valid] - grid.iterations[auto.valid]
    assert np.count_nonzero(added >= 1) >= info["n_polished"] and added.max() <= 3
    assert int(added.sum()) <= info["n_sampled"] + info["n_polished"] + 5
    assert auto.meta["work"]["iterations"] == grid.meta["work"]["iterations"] + int(added.sum())


@pytest.mark.parametrize("name", FIELDS)
def test_auto_keeps_the_grid_where_noise_sets_the_error(name):
    # measured: noise 1 % of the pattern's range, the trial's floor ratio 0.96 / 0.97; auto is
    # bspline5-up6 bit for bit (2.9e-3 px)
    reference, deformed = _blob_pair(FIELDS[name], 0.01)
    grid = correlate_pair(reference, deformed, CorrelateOptions(step=10, interpolation="bspline5-up6"))
    auto = correlate_pair(reference, deformed, CorrelateOptions(step=10))
    info = auto.meta["interpolant"]
    assert not info["polished"] and 0.5 < info["floor_ratio"] < 2.0
    assert info["n_sampled"] == min(polish.SAMPLE_POINTS, int(grid.valid.sum()))
    np.testing.assert_array_equal(auto.u, grid.u)
    np.testing.assert_array_equal(auto.v, grid.v)
    assert "not the interpolant" in info["reason"] and info["grid"] == "bspline5-up6"


def test_the_command_line_records_the_choice_and_the_exact_spline_halves_the_error(tmp_path):
    # measured 2026-12-18: simulate 200 px, discs blurred 1.5 px, 16-bit, noise-free, a translation;
    # the trial's floor falls 21.7 times; e2e mean 1.85e-4 px with bspline5-up6, 7.2e-5 with auto
    import json

    from dicpipe.io.fieldfiles import load_result
    from tests._cli import invoke

    pair = tmp_path / "pair"
    res = invoke("simulate", "-o", pair, "--size", "200", "--field", "translation", "--param", "u=0.37",
                 "--param", "v=-0.21", "--blur-sigma", "1.5", "--seed", "2", "--quiet")
    assert res.exit_code == 0, res.output
    errors = {}
    for name, extra in (("auto", []), ("grid", ["--interpolation", "bspline5-up6"])):
        result = tmp_path / f"{name}.npz"
        res = invoke("correlate", pair / "reference.tif", pair / "deformed.tif", "-o", result, "--step", "10",
                     "--quiet", *extra)
        assert res.exit_code == 0, res.output
        res = invoke("score", result, "--truth", pair / "truth.json", "--json", "--quiet")
        errors[name] = json.loads(res.output)["displacement"]["e2e"]["mean"]
    info = load_result(tmp_path / "auto.npz").meta["interpolant"]
    assert info["polished"] and info["floor_ratio"] > 15 and "not noise" in info["reason"]
    assert load_result(tmp_path / "grid.npz").meta["interpolant"] is None
    assert errors["auto"] < 0.5 * errors["grid"] and errors["auto"] < 1e-4


def test_auto_takes_the_exact_quintic_spline_where_the_grid_would_pass_opencvs_limit():
    # a 6x grid of a 5500 px wide image would be 33,019 px wide: beyond cv2.remap's 32,767
    rng = np.random.default_rng(6)
    wide = cv2.GaussianBlur(rng.random((100, 5520)), (0, 0), 1.5)
    with pytest.raises(ParameterError, match="beyond OpenCV's 32767 px limit"):
        build_interpolant(wide, "bspline5-up6")
    assert build_interpolant(wide).method == "bspline5"  # the default, auto
    reference, deformed = (np.ascontiguousarray(wide[:, 10:5510]), np.ascontiguousarray(wide[:, 12:5512]))
    # the deformed image's column x holds the reference's column x + 2: u = -2 px
    field = correlate_pair(reference.astype(np.float32), deformed.astype(np.float32), CorrelateOptions(step=25))
    assert field.meta["interpolant"]["grid"] == "bspline5" and field.valid.sum() >= 500
    np.testing.assert_allclose(field.u[field.valid], -2.0, rtol=0, atol=1e-3)
