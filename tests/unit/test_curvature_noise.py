"""The curvature test's own noise and the misfit its curvature explains (dicpipe.correlate.curvature_noise)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dicpipe.correlate.curvature import affine_model_error
from dicpipe.correlate.curvature_noise import (curvature_residual, gradient_covariance, model_error_noise_factor,
                                               slope_weights)
from dicpipe.correlate.interp import reference_gradients


def test_the_gradient_covariance_at_zero_offset_is_the_familiar_variance():
    for size in (21, 31):
        cov = gradient_covariance(size, np.array([0, 3, -3, size]), np.array([0, 0, 0, 0]))
        moment = (size * size - 1) / 12.0
        assert cov["xx"][0] == pytest.approx(1.0 / moment) and cov["yy"][0] == pytest.approx(1.0 / moment)
        assert cov["xy"][0] == pytest.approx(0.0, abs=1e-15)
        assert cov["xx"][1] == pytest.approx(cov["xx"][2])  # symmetric in the offset
        assert cov["xx"][3] == cov["yy"][3] == cov["xy"][3] == 0.0  # subsets that share no pixel


def test_slope_weights_give_the_exact_slope_of_a_quadratic_surface_also_one_sided():
    half = 4
    j, i = np.mgrid[-half:half + 1, -half:half + 1].astype(float)
    surface = 0.3 + 0.7 * i - 0.2 * j + 0.05 * i * i - 0.03 * i * j + 0.02 * j * j
    one_sided = np.zeros((9, 9), bool)
    one_sided[:, 4:] = True  # the edge of the measured area: only the right half
    full = np.ones((9, 9), bool)
    wx, wy = slope_weights(np.stack([full, one_sided]), np.array([2, 2]), half)
    np.testing.assert_allclose(wx @ surface.ravel(), [0.7, 0.7], atol=1e-12)
    np.testing.assert_allclose(wy @ surface.ravel(), [-0.2, -0.2], atol=1e-12)
    assert np.all(wx[1][~one_sided.ravel()] == 0.0)
    plane_x, _ = slope_weights(full[None], np.array([1]), half)
    np.testing.assert_allclose(plane_x @ (0.3 + 0.7 * i).ravel(), [0.7], atol=1e-12)


def _model_gradient_errors(noise: np.ndarray, subset: int) -> tuple[np.ndarray, np.ndarray]:
    """du/dx and du/dy errors of affine subsets under the module's model: the noise weighted by dx, dy."""
    half = subset // 2
    offsets = np.arange(-half, half + 1, dtype=np.float64)
    along = offsets / np.dot(offsets, offsets)
    flat = np.full(subset, 1.0 / subset)
    dudx = cv2.sepFilter2D(noise, cv2.CV_64F, along, flat, borderType=cv2.BORDER_REFLECT)
    dudy = cv2.sepFilter2D(noise, cv2.CV_64F, flat, along, borderType=cv2.BORDER_REFLECT)
    return dudx, dudy


def test_the_noise_factor_matches_a_monte_carlo_of_its_model_inside_and_at_the_border():
    # measured: empirical / predicted std 0.985 inside, 1.005 on the first column (60 realisations)
    subset, step, rng = 31, 5, np.random.default_rng(7)
    y, x = np.mgrid[20:281:step, 20:281:step].astype(float)
    valid = np.ones(x.shape, bool)
    errors = []
    for _ in range(60):
        noise = rng.standard_normal((300, 300))
        dudx, dudy = _model_gradient_errors(noise, subset)
        cols, rows = x.astype(int), y.astype(int)
        gradients = {"dudx": dudx[rows, cols], "dudy": dudy[rows, cols], "dvdx": 0 * x, "dvdy": 0 * x}
        estimate = affine_model_error(x, y, valid, gradients, subset_size=subset, window=subset + step)
        errors.append(estimate.error_u * subset)  # in units of sigma_u = sigma_noise / S
    errors = np.array(errors)
    factor = model_error_noise_factor(valid, estimate.fit_models, estimate.window_points, steps=(step, step),
                                      subset_size=subset)
    inside = np.s_[10:-10, 10:-10]
    border = np.s_[10:-10, 0]
    for zone in (inside, border):
        ratio = np.sqrt(np.mean(errors[(slice(None), *zone)] ** 2)) / np.mean(factor[zone])
        assert 0.9 < ratio < 1.1, ratio
    assert np.mean(factor[border]) > 3 * np.mean(factor[inside])  # the one-sided fit is noisier


def test_curvature_residual_is_the_least_squares_remainder():
    rng = np.random.default_rng(1)
    image = cv2.GaussianBlur(rng.random((120, 120)), (0, 0), 2.0) * 1000.0
    grad_x, grad_y = reference_gradients(image)
    x, y = np.array([40, 70]), np.array([50, 60])
    second = rng.normal(0.0, 1e-3, (2, 6))
    residual, variance = curvature_residual(image, grad_x, grad_y, x, y, second, subset_size=21)
    half = 10
    dy, dx = (a.ravel() for a in np.mgrid[-half:half + 1, -half:half + 1].astype(float))
    for k in range(2):
        window = np.s_[y[k] - half:y[k] + half + 1, x[k] - half:x[k] + half + 1]
        gx, gy, f = (a[window].astype(np.float32).astype(float).ravel() for a in (grad_x, grad_y, image))
        uxx, uxy, uyy, vxx, vxy, vyy = second[k]
        change = gx * (uxx * dx * dx / 2 + uxy * dx * dy + uyy * dy * dy / 2) \
            + gy * (vxx * dx * dx / 2 + vxy * dx * dy + vyy * dy * dy / 2)
        design = np.stack([gx, gx * dx, gx * dy, gy, gy * dx, gy * dy, np.ones_like(gx)], axis=1)
        remainder = change - design @ np.linalg.lstsq(design, change, rcond=None)[0]
        centred = f.astype(np.float32).astype(float) - f.mean()
        assert residual[k] == pytest.approx(remainder @ remainder / (2 * centred @ centred), rel=1e-6)
        assert variance[k] == pytest.approx(centred @ centred / f.size, rel=1e-6)
