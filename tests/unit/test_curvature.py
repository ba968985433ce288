"""The affine shape function's model error and its correction (dicpipe.correlate.curvature)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from dicpipe.correlate import CorrelateOptions, correlate_pair
from dicpipe.correlate.curvature import (affine_model_error, default_window, plane_slopes, quadratic_slopes,
                                        subset_model_sensitivity, subset_second_moment)
from dicpipe.errors import ParameterError
from tests.unit._blobs import pair


def grid(step=10, n=15, start=20.0):
    y, x = np.mgrid[0:n, 0:n].astype(float) * step + start
    return x, y


def test_plane_slopes_are_exact_on_a_plane_with_holes():
    x, y = grid(step=1)
    values = 3.0 + 0.25 * x - 0.5 * y
    usable = np.ones(x.shape, bool)
    usable[4:7, 3:9] = False
    usable[0, :] = False
    slope_x, slope_y, fitted = plane_slopes(values, usable, half=2)
    assert fitted.sum() > 0.8 * usable.sum()
    assert not fitted[~usable].any()
    assert_allclose(slope_x[fitted], 0.25, rtol=0, atol=1e-12)
    assert_allclose(slope_y[fitted], -0.5, rtol=0, atol=1e-12)


def test_quadratic_slopes_are_exact_at_the_point_also_where_the_window_is_one_sided():
    x, y = grid(step=1)
    values = 1.0 + 0.2 * x - 0.3 * y + 0.01 * x * x - 0.02 * x * y + 0.005 * y * y
    usable = np.ones(x.shape, bool)
    usable[:, :2] = False
    slope_x, slope_y, fitted = quadratic_slopes(values, usable, half=3)
    assert fitted[:, 2].all()  # the first usable column: its window is one-sided
    assert_allclose(slope_x[fitted], (0.2 + 0.02 * x - 0.02 * y)[fitted], rtol=0, atol=1e-9)
    assert_allclose(slope_y[fitted], (-0.3 - 0.02 * x + 0.01 * y)[fitted], rtol=0, atol=1e-9)
    # narrow windows (half < 3) use the plane, whose slope there is that of the window's centroid
    narrow_x, _, _ = quadratic_slopes(values, usable, half=2)
    plane_2, _, _ = plane_slopes(values, usable, half=2)
    assert_allclose(narrow_x, plane_2, rtol=0, atol=0, equal_nan=True)
    plane_x, _, _ = plane_slopes(values, usable, half=3)
    assert abs(plane_x[7, 2] - (0.2 + 0.02 * x[7, 2] - 0.02 * y[7, 2])) > 0.01


def test_quadratic_slopes_are_each_points_own_least_squares_fit():
    # the fits share one inverse among points with the same window moments (most of a grid): each
    # point's slope must still be its own window's least-squares quadratic, on noise, with holes
    rng = np.random.default_rng(4)
    values = rng.standard_normal((40, 50))
    usable = rng.random(values.shape) > 0.05
    usable[15:22, 20:30] = False
    half = 3
    slope_x, slope_y, fitted = quadratic_slopes(values, usable, half)
    rows, cols = np.nonzero(fitted)
    for k in rng.choice(rows.size, 60, replace=False):
        r, c = rows[k], cols[k]
        j, i = np.mgrid[-half:half + 1, -half:half + 1]
        inside = (r + j >= 0) & (r + j < values.shape[0]) & (c + i >= 0) & (c + i < values.shape[1])
        take = inside.copy()
        take[inside] = usable[(r + j)[inside], (c + i)[inside]]
        i, j = i[take].astype(float), j[take].astype(float)
        design = np.stack([np.ones_like(i), i, j, i * i, i * j, j * j], axis=1)
        coefficients = np.linalg.lstsq(design, values[r + j.astype(int), c + i.astype(int)], rcond=None)[0]
        assert_allclose([slope_x[r, c], slope_y[r, c]], coefficients[1:3], rtol=0, atol=1e-10)


def test_plane_slopes_refuse_windows_without_spread():
    x, _ = grid(step=1)
    usable = np.zeros(x.shape, bool)
    usable[7, :] = True  # one row: no slope along y can be fitted
    _, slope_y, fitted = plane_slopes(x, usable, half=2)
    assert not fitted.any() and np.isnan(slope_y).all()


def test_model_error_of_a_cubic_field_is_the_schreier_sutton_term():
    # u = a X^3 / 6 + b Y^2 / 2: u_xx = a X, u_yy = b; gradients are what an ideal affine
    # subset would report (quadratic in X: the plane fit is exact at symmetric windows).
    x, y = grid(step=10, n=21)
    a, b = 2e-7, -3e-5
    gradients = {"dudx": a * x**2 / 2, "dudy": b * y, "dvdx": np.zeros_like(x), "dvdy": 1e-5 * y}
    moment = subset_second_moment(41)
    # the quadratic fit is exact everywhere, the plane fit where the window is symmetric
    everywhere = affine_model_error(x, y, np.ones(x.shape, bool), gradients, subset_size=41, window=82)
    assert_allclose(everywhere.error_u, 0.5 * (a * x + b) * moment, rtol=1e-7, atol=1e-12)
    correction = affine_model_error(x, y, np.ones(x.shape, bool), gradients, subset_size=41, window=82, fit="plane")
    interior = (slice(4, -4), slice(4, -4))
    assert_allclose(correction.second_derivatives["d2udx2"][interior], (a * x)[interior], rtol=1e-9, atol=1e-15)
    assert_allclose(correction.second_derivatives["d2udy2"][interior], b, rtol=1e-9)
    assert_allclose(correction.error_u[interior], (0.5 * (a * x + b) * moment)[interior], rtol=1e-9, atol=1e-15)
    assert_allclose(correction.error_v[interior], 0.5 * 1e-5 * moment, rtol=1e-9)
    assert correction.window_points == 4
    assert moment == pytest.approx(140.0)


def test_invalid_points_get_no_correction_and_window_is_checked():
    x, y = grid()
    valid = np.ones(x.shape, bool)
    valid[3, 3] = False
    gradients = {name: np.full(x.shape, 1e-3) for name in ("dudx", "dudy", "dvdx", "dvdy")}
    gradients["dudx"][3, 3] = np.nan
    correction = affine_model_error(x, y, valid, gradients, subset_size=31)
    assert np.isnan(correction.error_u[3, 3])
    assert_allclose(correction.error_u[valid], 0.0, atol=1e-15)
    assert default_window(31) == 93
    with pytest.raises(ParameterError, match="narrower than two grid steps"):
        affine_model_error(x, y, valid, gradients, subset_size=31, window=19)
    irregular = x.copy()
    irregular[:, 5] += 3.0
    with pytest.raises(ParameterError, match="regular grid"):
        affine_model_error(irregular, y, valid, gradients, subset_size=31)


def test_a_grid_one_point_wide_is_left_uncorrected_with_a_warning():
    from tests._patterns import blob_pattern

    reference = blob_pattern((120, 130), seed=2).astype(np.float32)
    deformed = blob_pattern((120, 130), shift=(0.4, -0.7), seed=2).astype(np.float32)
    options = CorrelateOptions(subset_size=21, step=10, roi=(0, 40, 130, 61), curvature_correction=True)
    with pytest.warns(UserWarning, match="left 11 of 11 valid points uncorrected"):
        result = correlate_pair(reference, deformed, options)
    assert result.meta["curvature_correction"]["n_corrected"] == 0
    assert np.all(np.isnan(result.extras["model_error_u"]))
    assert np.all(np.isfinite(result.u[result.valid]))


def test_options_refuse_the_correction_where_it_does_not_apply():
    with pytest.raises(ParameterError, match="--method basic"):
        CorrelateOptions(method="basic", curvature_correction=True)
    with pytest.raises(ParameterError, match="quadratic"):
        CorrelateOptions(shape_function="quadratic", curvature_correction=True)
    with pytest.raises(ParameterError, match="curvature-window"):
        CorrelateOptions(curvature_correction=True, curvature_window=0)
    assert CorrelateOptions(curvature_correction=True, subset_size=41).resolved()["curvature_window"] == 123


@pytest.fixture(scope="module")
def curved_pair():
    # A parabolic bending field on a band-limited blob pattern (no aliasing): the affine
    # subset of 41 px reports u_xx <dx^2> / 2 = 0.021 px too much everywhere.
    centre = 130.0

    def forward(X, Y):
        return 1.5e-4 * (X - centre) ** 2 + 0.3, -1e-4 * (Y - centre) ** 2 - 0.2

    reference, deformed = pair((260, 260), forward, sigma=1.6, seed=4)
    return reference.astype(np.float32), deformed.astype(np.float32), forward


def test_correction_removes_the_model_error_on_a_parabolic_field(curved_pair):
    reference, deformed, forward = curved_pair
    errors = {}
    for corrected in (False, True):
        options = CorrelateOptions(subset_size=41, step=8, curvature_correction=corrected, shape_function="affine")
        result = correlate_pair(reference, deformed, options)
        u, v = forward(result.x, result.y)
        ok = result.valid
        errors[corrected] = (result.u - u)[ok], (result.v - v)[ok]
        if corrected:
            info = result.meta["curvature_correction"]
            assert info["n_corrected"] == ok.sum() == 729 and info["n_uncorrected"] == 0
            assert info["window_px"] == 123
            # the subsets' own weighting spreads the error around the average 0.021 / -0.014 px
            assert result.extras["model_error_u"][ok].mean() == pytest.approx(1.5e-4 * 140.0, rel=0.05)
            assert result.extras["model_error_v"][ok].mean() == pytest.approx(-1e-4 * 140.0, rel=0.05)
    raw_u, raw_v = errors[False]
    new_u, new_v = errors[True]
    # Measured: bias u 0.0207 / v -0.0138 px, max 0.027 px without the correction; with it
    # bias -6e-5 / -7e-5 px, max 1.4e-3 px (quadratic fits; planes, exact for this field's linear
    # gradients: 4e-5 / 2e-5, 8e-4; the average Schreier & Sutton term alone leaves 7.7e-3).
    assert raw_u.mean() == pytest.approx(0.021, abs=0.001)
    assert raw_v.mean() == pytest.approx(-0.014, abs=0.001)
    assert np.abs(raw_u).max() > 0.025
    assert np.abs(new_u).max() < 2e-3 and np.abs(new_v).max() < 2e-3
    assert abs(new_u.mean()) < 2e-4 and abs(new_v.mean()) < 2e-4


def test_subset_sensitivity_is_the_least_squares_projection():
    rng = np.random.default_rng(3)
    grad_x, grad_y = rng.normal(size=(2, 40, 40))
    x, y = np.array([10, 25, 30]), np.array([12, 20, 29])
    sensitivity = subset_model_sensitivity(grad_x, grad_y, x, y, subset_size=9, chunk_points=2)
    offsets = np.arange(-4, 5, dtype=float)
    dy, dx = (a.ravel() for a in np.meshgrid(offsets, offsets, indexing="ij"))
    for k in range(3):
        gx = grad_x[y[k] - 4:y[k] + 5, x[k] - 4:x[k] + 5].ravel()
        gy = grad_y[y[k] - 4:y[k] + 5, x[k] - 4:x[k] + 5].ravel()
        jac = np.stack([gx, gy, gx * dx, gx * dy, gy * dx, gy * dy], axis=1)
        quad = np.stack([gx * dx * dx / 2, gx * dx * dy, gx * dy * dy / 2, gy * dx * dx / 2, gy * dx * dy,
                         gy * dy * dy / 2], axis=1)
        expected = np.linalg.lstsq(jac, quad, rcond=None)[0][:2]
        assert_allclose(sensitivity[k], expected, rtol=1e-5, atol=1e-6)
    # averaged over many subsets of an isotropic texture: the Schreier & Sutton moment
    grad_x, grad_y = rng.normal(size=(2, 300, 300))
    yy, xx = np.mgrid[20:280:4, 20:280:4]
    mean = subset_model_sensitivity(grad_x, grad_y, xx.ravel(), yy.ravel(), subset_size=21).mean(axis=0)
    moment = subset_second_moment(21) / 2
    assert_allclose(mean, [[moment, 0, moment, 0, 0, 0], [0, 0, 0, moment, 0, moment]], rtol=0, atol=0.03 * moment)
