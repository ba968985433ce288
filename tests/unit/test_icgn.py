"""Tests of dicpipe.correlate.icgn (Extended DIC, IC-GN) on exact synthetic speckle pairs.

The pairs come from ``_blobs.py``: Gaussian blobs evaluated in closed form at the exact
reference position of every deformed pixel, so no interpolation enters the truth. Initial
guesses are the truth rounded to whole pixels with zero gradients, which isolates the
refinement. Tolerances are the measured errors (comments) with a margin.
"""

from __future__ import annotations

import numpy as np
import pytest
from _blobs import affine_field, pair

from dicpipe.correlate.icgn import (
    DEFAULT_TOLERANCE,
    IcgnOptions,
    IcgnResult,
    _params_from_matrices,
    _warp_matrices,
    refine_points,
)
from dicpipe.correlate.interp import build_interpolant
from dicpipe.errors import ParameterError
from dicpipe.fields import Status

SHAPE = (160, 160)
CENTRE = (80.0, 80.0)
ANGLE = np.radians(0.5)
FIELDS = {
    "translation": affine_field(0.37, -0.21, 0, 0, 0, 0, CENTRE),
    "affine": affine_field(0.3, 0.2, 0.01, 0.002, -0.003, -0.005, CENTRE),
    "rotation": affine_field(0, 0, np.cos(ANGLE) - 1, -np.sin(ANGLE), np.sin(ANGLE), np.cos(ANGLE) - 1, CENTRE),
}


def quadratic_field(X, Y):
    dx, dy = (X - CENTRE[0]) / 80.0, (Y - CENTRE[1]) / 80.0
    return 0.3 + 1.5 * dx**2 + 0.5 * dx * dy, -0.2 + 1.0 * dy**2 - 0.8 * dx * dy


def grid_points(step=10.0):
    g = np.arange(30.0, 131.0, step)
    X, Y = np.meshgrid(g, g)
    return X.ravel(), Y.ravel()


def rounded_guess(field, X, Y, n_params=6):
    u, v = field(X, Y)
    initial = np.zeros((X.size, n_params))
    initial[:, 0], initial[:, 1] = np.round(u), np.round(v)
    return initial


@pytest.fixture(scope="module")
def pairs():
    out = {}
    for name, field in {**FIELDS, "quadratic": quadratic_field}.items():
        reference, deformed = pair(SHAPE, field, seed=3)
        out[name] = (reference.astype(np.float32), build_interpolant(deformed.astype(np.float32)), field)
    return out


@pytest.mark.parametrize("name, bound", [("translation", 6e-4), ("affine", 5e-4), ("rotation", 5e-4)])
def test_affine_warps_are_recovered(pairs, name, bound):
    reference, deformed, field = pairs[name]
    X, Y = grid_points()
    result = refine_points(reference, deformed, X, Y, rounded_guess(field, X, Y), IcgnOptions(subset_size=31))
    assert isinstance(result, IcgnResult)
    assert np.all(result.status == Status.OK)
    u, v = field(X, Y)
    du = np.array(field(X + 1, Y)) - np.array(field(X, Y))  # (du/dx, dv/dx)
    dv = np.array(field(X, Y + 1)) - np.array(field(X, Y))  # (du/dy, dv/dy)
    # measured max |error| (default bspline5-up6): translation u 3.6e-4 v 4.1e-4; affine
    # 2.7e-4 / 3.2e-4; rotation 2.9e-4 / 3.0e-4 px; gradients at most 5.1e-5
    np.testing.assert_allclose(result.params[:, 0], u, rtol=0, atol=bound)
    np.testing.assert_allclose(result.params[:, 1], v, rtol=0, atol=bound)
    truth_gradients = np.stack([du[0], dv[0], du[1], dv[1]], axis=1)
    np.testing.assert_allclose(result.params[:, 2:6], truth_gradients, rtol=0, atol=1e-4)
    # measured: ZNCC >= 0.999999, 2-4 iterations
    assert np.all(result.zncc > 0.99999)
    assert np.all((result.iterations >= 2) & (result.iterations <= 8))


def test_quadratic_shape_function_follows_a_quadratic_field(pairs):
    reference, deformed, field = pairs["quadratic"]
    X, Y = grid_points()
    u, v = field(X, Y)
    errors = {}
    for shape_function in ("affine", "quadratic"):
        options = IcgnOptions(subset_size=31, shape_function=shape_function)
        result = refine_points(reference, deformed, X, Y, rounded_guess(field, X, Y), options)
        assert np.all(result.status == Status.OK)
        errors[shape_function] = np.sqrt(np.mean((result.params[:, 0] - u) ** 2 + (result.params[:, 1] - v) ** 2))
        if shape_function == "quadratic":
            assert result.params.shape == (X.size, 12)
            # d2u/dx2 = 2 * 1.5 / 80^2, d2u/dxdy = 0.5 / 80^2, d2v/dy2 = 2 / 80^2, d2v/dxdy = -0.8 / 80^2
            # measured max errors 1.6e-5, 3.9e-6, 1.4e-5, 5.3e-6
            np.testing.assert_allclose(result.params[:, 6], 3 / 6400, rtol=0, atol=4e-5)
            np.testing.assert_allclose(result.params[:, 7], 0.5 / 6400, rtol=0, atol=1.5e-5)
            np.testing.assert_allclose(result.params[:, 11], 2 / 6400, rtol=0, atol=4e-5)
            np.testing.assert_allclose(result.params[:, 10], -0.8 / 6400, rtol=0, atol=1.5e-5)
    # measured RMS end-point error: affine 2.2e-2 px, quadratic 2.7e-4 px
    assert errors["quadratic"] < 6e-4
    assert errors["affine"] > 10 * errors["quadratic"]


def test_brightness_and_contrast_change_do_not_move_the_solution(pairs):
    reference, _, field = pairs["affine"]
    _, deformed = pair(SHAPE, field, seed=3)
    X, Y = grid_points()
    initial = rounded_guess(field, X, Y)
    options = IcgnOptions(subset_size=31)
    plain = refine_points(reference, build_interpolant(deformed.astype(np.float32)), X, Y, initial, options)
    changed_image = (1.7 * deformed + 0.3).astype(np.float32)
    changed = refine_points(reference, build_interpolant(changed_image), X, Y, initial, options)
    assert np.all(changed.status == Status.OK)
    # measured: max parameter difference 3.5e-7 px, ZNCC difference 2.7e-7 (float32 sums)
    np.testing.assert_allclose(changed.params, plain.params, rtol=0, atol=5e-6)
    np.testing.assert_allclose(changed.zncc, plain.zncc, rtol=0, atol=2e-6)


def _special_reference():
    """Speckle everywhere except a constant block and a block of vertical stripes."""
    reference, deformed = pair(SHAPE, FIELDS["translation"], seed=5)
    for image in (reference, deformed):
        image[10:70, 10:70] = 0.8  # no texture
        xs = np.arange(90, 150)
        image[10:70, 90:150] = 0.8 + 0.5 * np.sin(2 * np.pi * xs / 7.0)[None, :]  # texture along x only
    return reference.astype(np.float32), build_interpolant(deformed.astype(np.float32))


def test_textureless_and_one_dimensional_subsets_are_flagged():
    reference, deformed = _special_reference()
    X = np.array([40.0, 120.0, 60.0])
    Y = np.array([40.0, 40.0, 110.0])
    initial = np.zeros((3, 6))
    result = refine_points(reference, deformed, X, Y, initial, IcgnOptions(subset_size=21))
    assert result.status.dtype == np.int8
    assert result.status[0] == Status.NO_TEXTURE
    assert result.status[1] == Status.ILL_CONDITIONED
    assert result.status[2] == Status.OK
    assert np.all(np.isnan(result.params[:2])) and np.all(np.isnan(result.zncc[:2]))
    assert np.all(result.iterations[:2] == 0)


def test_subset_pushed_off_the_deformed_image_is_left_image(pairs):
    reference, deformed, field = pairs["translation"]
    X = np.array([15.0, 80.0, 144.0])
    Y = np.array([80.0, 80.0, 80.0])
    initial = np.zeros((3, 6))
    initial[0, 0] = -3.0  # the subset's left column would sit at x = -3
    initial[2, 0] = +3.0  # right column at x = 162 > 159.5
    result = refine_points(reference, deformed, X, Y, initial, IcgnOptions(subset_size=31))
    np.testing.assert_array_equal(result.status, [Status.LEFT_IMAGE, Status.OK, Status.LEFT_IMAGE])
    assert np.isnan(result.params[0]).all() and np.isnan(result.params[2]).all()
    assert result.iterations[0] == 0


def test_paper_tolerance_is_selectable_and_iterates_at_least_as_long(pairs):
    reference, deformed, field = pairs["affine"]
    X, Y = grid_points()
    initial = rounded_guess(field, X, Y)
    default = refine_points(reference, deformed, X, Y, initial, IcgnOptions(subset_size=31))
    paper = refine_points(reference, deformed, X, Y, initial, IcgnOptions(subset_size=31, tolerance="paper"))
    assert np.all(paper.status == Status.OK)
    assert np.all(paper.iterations >= default.iterations)
    # measured mean iterations: default 3.0, paper 5.5; solutions within 3.4e-5 px
    assert paper.iterations.mean() > default.iterations.mean() + 1
    np.testing.assert_allclose(paper.params[:, :2], default.params[:, :2], rtol=0, atol=1e-4)
    loose = refine_points(reference, deformed, X, Y, initial, IcgnOptions(subset_size=31, tolerance=0.5))
    assert np.all(loose.iterations <= default.iterations)


def test_chunking_gives_identical_results(pairs):
    reference, deformed, field = pairs["rotation"]
    X, Y = grid_points(step=7.0)
    initial = rounded_guess(field, X, Y)
    initial[5, 0] = -60.0  # one point leaves the image, to exercise the active-set bookkeeping
    calls = []
    small = refine_points(
        reference, deformed, X, Y, initial, IcgnOptions(subset_size=31, chunk_points=7),
        progress=lambda done, total: calls.append((done, total)),
    )
    big = refine_points(reference, deformed, X, Y, initial, IcgnOptions(subset_size=31, chunk_points=10_000))
    for name in ("params", "zncc", "iterations", "status"):
        np.testing.assert_array_equal(getattr(small, name), getattr(big, name))
    assert small.status[5] == Status.LEFT_IMAGE
    assert calls[-1] == (X.size, X.size) and len(calls) == -(-X.size // 7)
    assert all(a[0] < b[0] for a, b in zip(calls, calls[1:]))


@pytest.mark.parametrize("shape_function, tolerance", [("affine", DEFAULT_TOLERANCE), ("quadratic", "paper")])
def test_numba_thread_count_does_not_change_results(pairs, shape_function, tolerance):
    numba = pytest.importorskip("numba")
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba has a single thread on this machine")
    reference, deformed, field = pairs["rotation"]
    X, Y = grid_points(step=7.0)
    initial = rounded_guess(field, X, Y)
    options = IcgnOptions(subset_size=31, shape_function=shape_function, tolerance=tolerance)
    before = numba.get_num_threads()
    results = []
    try:
        for threads in (1, 2):
            numba.set_num_threads(threads)
            results.append(refine_points(reference, deformed, X, Y, initial, options))
    finally:
        numba.set_num_threads(before)
    for name in ("params", "zncc", "iterations", "status"):
        np.testing.assert_array_equal(getattr(results[0], name), getattr(results[1], name))


@pytest.mark.parametrize("shape_function", ["affine", "quadratic"])
@pytest.mark.parametrize("name", ["translation", "affine", "rotation", "quadratic"])
def test_kernels_agree_with_the_numpy_path(pairs, name, shape_function):
    from dicpipe.correlate.icgn import _refine_points_numpy

    reference, deformed, field = pairs[name]
    X, Y = grid_points()
    initial = rounded_guess(field, X, Y)
    options = IcgnOptions(subset_size=31, shape_function=shape_function)
    new = refine_points(reference, deformed, X, Y, initial, options)
    old = _refine_points_numpy(reference, deformed, X, Y, initial, options)
    np.testing.assert_array_equal(new.status, old.status)
    # measured on these pairs: |u, v| differences at most 2.0e-5 px (a point that stopped one
    # iteration apart, both within the 1e-3 px tolerance; 1.7e-6 otherwise), gradients 8.9e-7,
    # second derivatives 4.6e-7, ZNCC 2.9e-7 (float64 sums against float32 BLAS products)
    np.testing.assert_allclose(new.params[:, :2], old.params[:, :2], rtol=0, atol=5e-5)
    np.testing.assert_allclose(new.params[:, 2:6], old.params[:, 2:6], rtol=0, atol=3e-6)
    np.testing.assert_allclose(new.params[:, 6:], old.params[:, 6:], rtol=0, atol=1.5e-6)
    np.testing.assert_allclose(new.zncc, old.zncc, rtol=0, atol=1e-6)


def test_non_converging_points_are_flagged(pairs):
    reference, deformed, field = pairs["affine"]
    X, Y = grid_points()
    result = refine_points(
        reference, deformed, X, Y, rounded_guess(field, X, Y), IcgnOptions(subset_size=31, max_iterations=1)
    )
    # one iteration from a whole-pixel guess leaves increments far above 1e-3 px
    assert np.all(result.status == Status.NOT_CONVERGED)
    assert np.all(np.isnan(result.params)) and np.all(result.iterations == 1)


def test_points_that_do_not_converge_stop_early(pairs, monkeypatch):
    from dicpipe.correlate import icgn

    reference, _, _ = pairs["translation"]
    _, unrelated = pair(SHAPE, FIELDS["translation"], seed=4)  # another speckle pattern: no match
    deformed = build_interpolant(unrelated.astype(np.float32))
    X, Y = grid_points()
    options = IcgnOptions(subset_size=31)
    early = refine_points(reference, deformed, X, Y, np.zeros((X.size, 6)), options)
    stop_iteration = icgn.EARLY_STOP_ITERATION
    monkeypatch.setattr(icgn, "EARLY_STOP_ITERATION", 10**9)
    full = refine_points(reference, deformed, X, Y, np.zeros((X.size, 6)), options)
    stopped = (early.status == Status.NOT_CONVERGED) & (early.iterations == stop_iteration)
    # measured: 101 of 121 points stop at iteration 10 (the true count); run to the end, none of
    # them converges (107 reach max_iterations, 11 leave the image); 2.7 times fewer iterations
    assert stopped.sum() >= 0.75 * X.size
    assert not np.any(full.status[stopped] == Status.OK)
    assert np.all(full.iterations[stopped] >= stop_iteration)
    assert full.iterations.sum() > 2 * early.iterations.sum()
    converged = full.status == Status.OK  # (3 spurious matches) are not lost
    np.testing.assert_array_equal(early.params[converged], full.params[converged])


def test_non_finite_initial_guess_is_no_initial_guess(pairs):
    reference, deformed, field = pairs["translation"]
    X, Y = grid_points()
    initial = rounded_guess(field, X, Y)
    initial[3, 1] = np.nan
    result = refine_points(reference, deformed, X, Y, initial, IcgnOptions(subset_size=31))
    assert result.status[3] == Status.NO_INITIAL_GUESS
    assert np.sum(result.status == Status.OK) == X.size - 1


def test_empty_point_list(pairs):
    reference, deformed, _ = pairs["translation"]
    result = refine_points(reference, deformed, np.array([]), np.array([]), np.zeros((0, 6)), IcgnOptions(subset_size=31))
    assert result.params.shape == (0, 6) and result.status.shape == (0,)


def test_quadratic_warp_matrix_round_trip_and_inverse_composition():
    rng = np.random.default_rng(11)
    params = rng.normal(0, 1, (20, 12)) * np.array([1, 1] + [0.01] * 4 + [1e-4] * 6)
    for quadratic, n in ((False, 6), (True, 12)):
        m = _warp_matrices(params[:, :n], quadratic)
        np.testing.assert_allclose(_params_from_matrices(m, quadratic), params[:, :n], rtol=0, atol=1e-15)
    # the affine 3x3 composition is exact: W(p) o W(p)^-1 is the identity warp
    m = _warp_matrices(params[:, :6], False)
    identity = _params_from_matrices(m @ np.linalg.inv(m), False)
    np.testing.assert_allclose(identity, 0.0, rtol=0, atol=1e-14)
    # the quadratic 6x6 rows for dx', dy' act exactly on the monomials [dx^2, dx dy, dy^2, dx, dy, 1]
    dx, dy = 7.0, -4.0
    monomials = np.array([dx * dx, dx * dy, dy * dy, dx, dy, 1.0])
    m = _warp_matrices(params, True)
    p = params
    expected_x = dx + p[:, 0] + p[:, 2] * dx + p[:, 3] * dy + 0.5 * p[:, 6] * dx**2 + p[:, 7] * dx * dy + 0.5 * p[:, 8] * dy**2
    np.testing.assert_allclose(m[:, 3] @ monomials, expected_x, rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    "kwargs, text",
    [
        ({"subset_size": 30}, "odd integer"),
        ({"subset_size": 3}, "odd integer"),
        ({"subset_size": 21, "shape_function": "cubic"}, "shape_function"),
        ({"subset_size": 21, "max_iterations": 0}, "max_iterations"),
        ({"subset_size": 21, "tolerance": -1.0}, "tolerance"),
        ({"subset_size": 21, "tolerance": "strict"}, "tolerance"),
        ({"subset_size": 21, "chunk_points": 0}, "chunk_points"),
    ],
)
def test_bad_options_raise(kwargs, text):
    with pytest.raises(ParameterError, match=text):
        IcgnOptions(**kwargs)


def test_bad_inputs_raise(pairs):
    reference, deformed, _ = pairs["translation"]
    options = IcgnOptions(subset_size=31)
    X, Y = np.array([80.0]), np.array([80.0])
    with pytest.raises(ParameterError, match="inside the"):
        refine_points(reference, deformed, np.array([10.0]), Y, np.zeros((1, 6)), options)
    with pytest.raises(ParameterError, match="integer pixel"):
        refine_points(reference, deformed, np.array([80.5]), Y, np.zeros((1, 6)), options)
    with pytest.raises(ParameterError, match="initial must have shape"):
        refine_points(reference, deformed, X, Y, np.zeros((1, 12)), options)
    with pytest.raises(ParameterError, match="Interpolant"):
        refine_points(reference, reference, X, Y, np.zeros((1, 6)), options)
    # an (N, 6) guess is accepted for the quadratic shape function
    quadratic = IcgnOptions(subset_size=31, shape_function="quadratic")
    assert refine_points(reference, deformed, X, Y, np.zeros((1, 6)), quadratic).params.shape == (1, 12)
    assert DEFAULT_TOLERANCE == 1e-3


def test_collapsed_or_diverging_warps_are_not_converged(pairs):
    reference, deformed, _ = pairs["translation"]
    X, Y = np.array([80.0, 60.0]), np.array([80.0, 100.0])
    initial = np.zeros((2, 6))
    initial[0, 2] = initial[0, 5] = -1.0  # the warped subset collapses onto one point
    result = refine_points(reference, deformed, X, Y, initial, IcgnOptions(subset_size=31))
    assert result.status[0] == Status.NOT_CONVERGED and np.isnan(result.params[0]).all()
    assert result.status[1] == Status.OK


def test_invert_warps_flags_singular_and_non_finite():
    from dicpipe.correlate.icgn import _invert_warps

    m = np.stack([np.eye(3), np.zeros((3, 3)), np.full((3, 3), np.nan), np.diag([2.0, 4.0, 1.0])])
    inverse, ok = _invert_warps(m)
    np.testing.assert_array_equal(ok, [True, False, False, True])
    np.testing.assert_allclose(inverse[3], np.diag([0.5, 0.25, 1.0]), rtol=0, atol=1e-15)
    assert np.isnan(inverse[1]).all()


def test_prepared_reference_gives_the_same_solution(pairs):
    from dicpipe.correlate.icgn import prepare_reference

    reference, deformed, field = pairs["affine"]
    X, Y = grid_points()
    initial = rounded_guess(field, X, Y)
    options = IcgnOptions(subset_size=31)
    plain = refine_points(reference, deformed, X, Y, initial, options)
    prepared = prepare_reference(reference)
    first = refine_points(prepared, deformed, X[:50], Y[:50], initial[:50], options)
    second = refine_points(prepared, deformed, X[50:], Y[50:], initial[50:], options)
    both = np.concatenate([first.params, second.params])
    # measured: max difference 0.0 (the windowed gradients differ by ~1e-9 at most)
    np.testing.assert_allclose(both, plain.params, rtol=0, atol=1e-7)
    np.testing.assert_array_equal(np.concatenate([first.status, second.status]), plain.status)
    with pytest.raises(ParameterError, match="NaN"):
        prepare_reference(np.full((10, 10), np.nan))


def test_blocked_product_equals_the_plain_product(monkeypatch):
    from dicpipe.correlate import icgn

    rng = np.random.default_rng(12)
    left = rng.normal(size=(50, 6)).astype(np.float32)
    right = rng.normal(size=(6, 40)).astype(np.float32)
    monkeypatch.setattr(icgn, "_BLAS_BLOCK", 6 * 40 * 7)  # blocks of 7 rows
    np.testing.assert_allclose(icgn._product_in_blocks(left, right), left @ right, rtol=0, atol=1e-5)


@pytest.mark.parametrize("shape_function, n_params", [("affine", 6), ("quadratic", 12)])
def test_absurd_finite_guesses_leave_the_image_without_warnings(pairs, shape_function, n_params):
    import warnings

    reference, deformed, _ = pairs["translation"]
    initial = np.zeros((4, n_params))
    initial[0, 0], initial[1, 0], initial[2, 2], initial[3, n_params - 1] = 1e40, 5e5, -1e300, 1e20
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        result = refine_points(reference, deformed, np.full(4, 80.0), np.full(4, 80.0), initial,
                               IcgnOptions(subset_size=31, shape_function=shape_function))
    np.testing.assert_array_equal(result.status, [Status.LEFT_IMAGE] * 4)


def test_kernel_linear_algebra_matches_lapack():
    from dicpipe.correlate import icgn_kernels

    rng = np.random.default_rng(13)
    for n in (6, 12):
        a = rng.normal(size=(n, 3 * n)) * np.logspace(0, 2, n)[:, None]  # scales like px-scaled Hessians
        spd = a @ a.T
        inverse = np.empty((n, n))
        assert icgn_kernels._cholesky_inverse(spd, inverse)
        np.testing.assert_allclose(inverse, np.linalg.inv(spd), rtol=1e-12, atol=1e-14)
        low, high = icgn_kernels._eigen_extremes(spd)
        eig = np.linalg.eigvalsh(spd)
        np.testing.assert_allclose([low, high], [eig[0], eig[-1]], rtol=1e-12)
        general = rng.normal(size=(n, n))
        out = np.empty((n, n))
        det = icgn_kernels._invert_in_place(general.copy(), out)
        np.testing.assert_allclose(det, np.linalg.det(general), rtol=1e-10)
        np.testing.assert_allclose(out, np.linalg.inv(general), rtol=1e-9, atol=1e-12)
    # not positive definite: refused
    assert not icgn_kernels._cholesky_inverse(np.diag([1.0, -1.0, 2.0]), np.empty((3, 3)))
