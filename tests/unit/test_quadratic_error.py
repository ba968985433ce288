"""The quadratic subset's model error on short waves (dicpipe.correlate.quadratic_error)."""

from __future__ import annotations

import numpy as np
import pytest

from dicpipe.correlate import CorrelateOptions, correlate_pair, quadratic_error
from dicpipe.correlate.quadratic_error import quadratic_model_error, quartic_response
from tests.unit._blobs import pair


def test_the_response_is_the_centre_of_the_quartic_terms_least_squares_projection():
    # the constant of the least-squares fit of x^4 / 24 and x^2 y^2 / 4 by the six quadratic
    # monomials over the subset's pixels, solved directly
    for size in (21, 31, 41):
        h = size // 2
        y, x = (a.ravel().astype(float) for a in np.mgrid[-h:h + 1, -h:h + 1])
        basis = np.stack([np.ones_like(x), x, y, x * x, x * y, y * y], axis=1)
        c4 = np.linalg.lstsq(basis, x**4 / 24, rcond=None)[0][0]
        c22 = np.linalg.lstsq(basis, x * x * y * y / 4, rcond=None)[0][0]
        np.testing.assert_allclose(quartic_response(size), (c4, c22), rtol=1e-9)
    assert quartic_response(31) == pytest.approx((-204.0, -1600.0))


def _grid(step=5.0, n=40):
    y, x = np.mgrid[0:n, 0:n].astype(float) * step
    return x - x.mean(), y - y.mean()


def test_the_fourth_derivatives_come_back_from_the_second_derivatives():
    # u = a y^4 / 24 and v = b x^2 y^2 / 4: u_yyyy = a, v_xxyy = b; their measured second
    # derivatives with a little noise. Inside the grid the estimate is c4 a and c22 b.
    x, y = _grid()
    a, b = 2e-6, 3e-7
    rng = np.random.default_rng(0)
    noise = lambda: 1e-6 * rng.standard_normal(x.shape)  # noqa: E731
    second = {"d2udx2": noise(), "d2udy2": a * y * y / 2 + noise(), "d2vdx2": b * y * y / 2 + noise(),
              "d2vdy2": b * x * x / 2 + noise()}
    usable = np.ones(x.shape, bool)
    estimate = quadratic_model_error(usable, second, steps=(5.0, 5.0), subset_size=31)
    c4, c22 = quartic_response(31)
    inside = (slice(8, -8), slice(8, -8))
    assert estimate.window_points == 6  # 62 px at step 5
    np.testing.assert_allclose(estimate.error_u[inside], c4 * a, rtol=0.02)
    np.testing.assert_allclose(estimate.error_v[inside], c22 * b, rtol=0.02)
    assert estimate.kept["u_yyyy"] == usable.sum() and estimate.kept["v_xxyy"] == usable.sum()


def test_on_pure_noise_few_terms_pass():
    # independent noise in every second derivative, no fourth derivative: each term passes
    # 3 of its stds at 0.27 % of the points if its std is right. Measured: 106 of 38,400
    # point-terms (0.28 %), at 106 of 6400 points (1.7 %)
    x, y = _grid(n=80)
    rng = np.random.default_rng(1)
    second = {name: 1e-4 * rng.standard_normal(x.shape) for name in ("d2udx2", "d2udy2", "d2vdx2", "d2vdy2")}
    estimate = quadratic_model_error(np.ones(x.shape, bool), second, steps=(5.0, 5.0), subset_size=31)
    assert sum(estimate.kept.values()) < 0.01 * 6 * x.size
    assert np.count_nonzero(np.isfinite(estimate.error_u)) < 0.025 * x.size


def test_a_grid_too_coarse_for_the_window_is_left_alone():
    x, y = _grid(step=20.0)
    second = {name: np.ones(x.shape) for name in ("d2udx2", "d2udy2", "d2vdx2", "d2vdy2")}
    estimate = quadratic_model_error(np.ones(x.shape, bool), second, steps=(20.0, 20.0), subset_size=31)
    assert estimate.window_points == 0 and not np.isfinite(estimate.error_u).any()


def _wave(Y, period=70.0):
    return 0.5 * np.cos(2 * np.pi * Y / period)


def test_defaults_correct_the_quadratic_points_of_a_short_wave(monkeypatch):
    # v = 0.5 cos(2 pi y / 70) on exact Gaussian-blob images (no interpolation in the truth),
    # noise-free, step 10. Measured: 289 of 289 points quadratic, 236 corrected; RMS error
    # vector 0.00822 px without the correction, 0.00698 with it (0.849)
    reference, deformed = pair((200, 200), lambda X, Y: (np.zeros_like(X), _wave(Y)), sigma=1.6, seed=1)
    reference, deformed = (200 * image.astype(np.float32) for image in (reference, deformed))

    def rms(field):
        return float(np.sqrt(np.mean(field.u[field.valid] ** 2 + (field.v - _wave(field.y))[field.valid] ** 2)))

    corrected = correlate_pair(reference, deformed, CorrelateOptions(step=10))
    monkeypatch.setattr(quadratic_error, "CONFIDENCE", np.inf)
    plain = correlate_pair(reference, deformed, CorrelateOptions(step=10))
    info = corrected.meta["curvature_correction"]["quadratic_points"]
    quadratic = np.isfinite(corrected.extras["d2vdy2"])
    assert info["n_quadratic"] == int(quadratic.sum()) > 0.9 * corrected.valid.sum()
    assert info["n_corrected"] == int(np.count_nonzero(np.isfinite(corrected.extras["model_error_v"]) & quadratic))
    assert info["n_corrected"] > 0.7 * info["n_quadratic"] and "fourth derivatives" in info["reason"]
    assert info["terms_kept"]["v_yyyy"] > info["terms_kept"]["u_yyyy"]
    assert rms(corrected) < 0.88 * rms(plain)
    assert plain.meta["curvature_correction"]["quadratic_points"]["n_corrected"] == 0
