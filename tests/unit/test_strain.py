"""Strain methods on constructed fields with known gradients."""

from __future__ import annotations

import numpy as np
import pytest

from dicpipe.errors import ParameterError
from dicpipe.fields import DisplacementField
from dicpipe.strain import STRAIN_METHODS, compute_strain, default_window, moving_average


def make_field(u_func, v_func, *, step=5.0, shape=(20, 24), invalid=(), gradients=None, meta=None):
    rows, cols = shape
    y, x = np.mgrid[0:rows, 0:cols].astype(np.float64) * step
    x += 12.0  # the first point is not at the origin
    y += 7.0
    u = u_func(x, y)
    v = v_func(x, y)
    valid = np.ones(shape, bool)
    for index in invalid:
        valid[index] = False
    grads = None
    if gradients is not None:
        grads = {name: np.where(valid, g(x, y), np.nan) for name, g in gradients.items()}
    return DisplacementField(
        x=x, y=y, u=np.where(valid, u, np.nan), v=np.where(valid, v, np.nan), valid=valid,
        status=np.where(valid, 0, 4).astype(np.int8), zncc=np.ones(shape), iterations=np.zeros(shape, np.int16),
        gradients=grads, meta=meta or {"subset_size": 21, "step": step},
    )


AFFINE = dict(
    u_func=lambda x, y: 0.3 + 0.004 * x + 0.002 * y,
    v_func=lambda x, y: -0.1 + 0.003 * x - 0.001 * y,
    gradients={"dudx": lambda x, y: 0.004 + 0 * x, "dudy": lambda x, y: 0.002 + 0 * x,
               "dvdx": lambda x, y: 0.003 + 0 * x, "dvdy": lambda x, y: -0.001 + 0 * x},
)


@pytest.mark.parametrize("method", STRAIN_METHODS)
def test_affine_field_is_exact_with_every_method(method):
    field = make_field(**AFFINE, invalid=[(5, 5), (10, 0), (11, 0), (0, 3)])
    strain = compute_strain(field, method=method, window=3)
    ok = strain.valid
    # measured: max error 3e-14 (window method, next to the holes); float64 rounding
    np.testing.assert_allclose(strain.exx[ok], 0.004, rtol=0, atol=1e-12)
    np.testing.assert_allclose(strain.eyy[ok], -0.001, rtol=0, atol=1e-12)
    np.testing.assert_allclose(strain.gxy[ok], 0.005, rtol=0, atol=1e-12)
    np.testing.assert_allclose(strain.exy[ok], 0.0025, rtol=0, atol=1e-12)
    # invalid input points stay invalid and NaN, never filled
    for index in [(5, 5), (10, 0), (11, 0), (0, 3)]:
        assert not strain.valid[index]
        assert np.isnan(strain.exx[index])
    assert np.all(np.isnan(strain.exx[~ok]))
    assert strain.meta["method"] == method
    assert "engineering" in strain.meta["definition"]


def test_differentiate_is_central_inside_and_one_sided_at_edges():
    step = 5.0
    field = make_field(lambda x, y: 1e-4 * x**2, lambda x, y: 0 * x, step=step)
    strain = compute_strain(field, method="differentiate")
    x = field.x
    # central differences are exact for a quadratic: d(1e-4 x^2)/dx = 2e-4 x
    np.testing.assert_allclose(strain.exx[:, 1:-1], 2e-4 * x[:, 1:-1], rtol=0, atol=1e-15)
    # one-sided at the left edge: (f(x+h) - f(x)) / h = 1e-4 (2x + h)
    np.testing.assert_allclose(strain.exx[:, 0], 1e-4 * (2 * x[:, 0] + step), rtol=0, atol=1e-15)
    np.testing.assert_allclose(strain.exx[:, -1], 1e-4 * (2 * x[:, -1] - step), rtol=0, atol=1e-15)
    assert strain.valid.all()


def test_isolated_point_without_neighbours_is_invalid():
    field = make_field(**AFFINE, shape=(3, 3), invalid=[(0, 1), (2, 1)])
    strain = compute_strain(field, method="differentiate")
    # (1, 1) has no valid neighbour along y, so dv/dy cannot be taken
    assert not strain.valid[1, 1]
    assert strain.valid[1, 0]


def test_smoothing_is_the_papers_moving_average_in_a_full_window():
    rng = np.random.default_rng(3)
    values = rng.normal(size=(9, 11))
    y, x = np.mgrid[0:9, 0:11].astype(float) * 4.0
    averaged, ok = moving_average(values, np.ones(values.shape, bool), x=x, y=y, window=5)
    expected = values[2:7, 3:8].mean()
    np.testing.assert_allclose(averaged[4, 5], expected, rtol=0, atol=1e-14)
    assert ok[2:-2, 2:-2].all()


def test_window_with_too_few_valid_points_is_invalid():
    field = make_field(**AFFINE, shape=(9, 9))
    field.valid[:, :] = False
    field.valid[4, 4] = True
    field.valid[3, 4] = True
    strain = compute_strain(field, method="window", window=3)
    assert not strain.valid.any()


def test_gradient_methods_use_the_gradients_and_noise_is_reduced_by_smoothing():
    rng = np.random.default_rng(7)
    noise = {name: rng.normal(scale=1e-3, size=(20, 24)) for name in ("dudx", "dudy", "dvdx", "dvdy")}
    grads = {name: (lambda x, y, name=name: 0.002 + noise[name]) for name in noise}
    field = make_field(lambda x, y: 0.002 * (x + y), lambda x, y: 0.002 * (x + y), gradients=grads)
    raw = compute_strain(field, method="gradients")
    np.testing.assert_allclose(raw.exx, 0.002 + noise["dudx"], rtol=0, atol=1e-15)
    smoothed = compute_strain(field, method="gradients-smoothed", window=5)
    inner = (slice(2, -2), slice(2, -2))
    # a 5x5 mean divides the noise std by about 5: measured 0.93e-3 -> 0.14e-3
    assert np.nanstd(smoothed.exx[inner] - 0.002) < 0.3 * np.std(noise["dudx"])


def test_window_method_recovers_a_smooth_field_of_a_noisy_displacement():
    rng = np.random.default_rng(11)
    field = make_field(lambda x, y: 0.01 * x, lambda x, y: -0.005 * y, step=2.0, shape=(40, 40))
    field.u += rng.normal(scale=0.01, size=field.u.shape)
    raw = compute_strain(field, method="differentiate")
    fitted = compute_strain(field, method="window", window=9)
    err_raw = np.nanstd(raw.exx - 0.01)
    err_fit = np.nanstd(fitted.exx - 0.01)
    # measured: raw 3.8e-3, window-9 plane fit 0.28e-3
    assert err_fit < 0.15 * err_raw


def test_gradients_method_without_gradients_is_an_error():
    field = make_field(**{k: v for k, v in AFFINE.items() if k != "gradients"})
    with pytest.raises(ParameterError, match="gradients"):
        compute_strain(field, method="gradients")


@pytest.mark.parametrize("window", [0, 1, 2, 4, -3])
def test_window_smaller_than_point_spacing_or_even_is_an_error(window):
    field = make_field(**AFFINE)
    for method in ("window", "smooth-differentiate", "gradients-smoothed"):
        with pytest.raises(ParameterError, match="--window"):
            compute_strain(field, method=method, window=window)


def test_unknown_method_is_an_error():
    with pytest.raises(ParameterError, match="Unknown strain method"):
        compute_strain(make_field(**AFFINE), method="magic")


def test_default_window_keeps_half_the_subset_in_pixels():
    assert default_window({"subset_size": 31, "step": 1}) == 15  # the paper: half the subset at step 1
    assert default_window({"subset_size": 41, "step": 2}) == 11  # 10.25 points -> 11
    assert default_window({"subset_size": 31, "step": 8}) == 3  # never below 3
    assert default_window({}) == 5
    field = make_field(**AFFINE, meta={"subset_size": 41, "step": 2.0})
    assert compute_strain(field, method="window").meta["window"] == 11


@pytest.mark.parametrize("method", ["window", "smooth-differentiate"])
def test_blocks_of_rows_give_the_same_strain(monkeypatch, method):
    import dicpipe.strain as strain_module

    rng = np.random.default_rng(2)
    field = make_field(lambda x, y: 1e-4 * x * y, lambda x, y: 0.003 * x, shape=(37, 23), invalid=[(10, 4), (11, 4)])
    field.u = field.u + rng.normal(0, 0.01, field.u.shape)
    whole = compute_strain(field, method=method, window=5)
    monkeypatch.setattr(strain_module, "_BLOCK_POINTS", 23 * 3)  # 3 rows per block, halo of 2 rows
    blocked = compute_strain(field, method=method, window=5)
    np.testing.assert_array_equal(whole.valid, blocked.valid)
    # measured: differences up to 5e-14 (only the summation order changes)
    np.testing.assert_allclose(blocked.exx, whole.exx, rtol=0, atol=1e-12, equal_nan=True)
    np.testing.assert_allclose(blocked.gxy, whole.gxy, rtol=0, atol=1e-12, equal_nan=True)
