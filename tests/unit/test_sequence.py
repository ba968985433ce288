"""Sequences: accumulation of increments, sampling of fields, reference modes, the feature seed."""

from __future__ import annotations

import numpy as np
import pytest

from dicpipe.correlate import CorrelateOptions, correlate_pair
from dicpipe.correlate.features import feature_affine
from dicpipe.correlate.sequence import (accumulate, correlate_sequence, extrapolate, parse_reference_mode,
                                        sample_field)
from dicpipe.errors import InputFileError, ParameterError
from dicpipe.fields import GRADIENT_NAMES, DisplacementField, Status
from tests.unit._blobs import blob_centres, render


def affine_field(matrix, offset, *, x0=0.0, y0=0.0, step=10.0, shape=(21, 21)) -> DisplacementField:
    """The exact field of x' = matrix @ X + offset on a regular grid."""
    matrix = np.asarray(matrix, float)
    cols = x0 + step * np.arange(shape[1])
    rows = y0 + step * np.arange(shape[0])
    x, y = np.meshgrid(cols, rows)
    u = (matrix[0, 0] - 1) * x + matrix[0, 1] * y + offset[0]
    v = matrix[1, 0] * x + (matrix[1, 1] - 1) * y + offset[1]
    gradient = matrix - np.eye(2)
    gradients = {name: np.full(x.shape, gradient.ravel()[k]) for k, name in enumerate(GRADIENT_NAMES)}
    return DisplacementField(x=x, y=y, u=u, v=v, valid=np.ones(x.shape, bool),
                             status=np.zeros(x.shape, np.int8), zncc=np.ones(x.shape),
                             iterations=np.zeros(x.shape, np.int16), gradients=gradients, meta={})


def test_two_affine_steps_compose_to_the_product():
    first_matrix, first_offset = np.array([[1.05, 0.02], [-0.03, 0.97]]), np.array([3.2, -1.7])
    second_matrix, second_offset = np.array([[0.98, -0.04], [0.01, 1.06]]), np.array([-2.1, 4.4])
    previous = affine_field(first_matrix, first_offset)
    # the increment on its own grid (other origin and step) in the displaced configuration
    increment = affine_field(second_matrix, second_offset, x0=-13.0, y0=-9.0, step=7.0, shape=(30, 30))
    total = accumulate(previous, increment)
    product = second_matrix @ first_matrix
    expected = affine_field(product, second_matrix @ first_offset + second_offset)
    inside = total.valid
    assert 300 < inside.sum() < 441
    # bilinear interpolation is exact for affine fields: measured max |error| 1.4e-14 px (gradients 1.4e-17)
    np.testing.assert_allclose(total.u[inside], expected.u[inside], rtol=0, atol=1e-9)
    np.testing.assert_allclose(total.v[inside], expected.v[inside], rtol=0, atol=1e-9)
    for name in GRADIENT_NAMES:
        np.testing.assert_allclose(total.gradients[name][inside], expected.gradients[name][inside],
                                   rtol=0, atol=1e-12)
    # points displaced beyond the increment's grid (x' > -13 + 7 * 29 = 190, y' > 194) are invalid
    displaced_x = previous.x + previous.u
    displaced_y = previous.y + previous.v
    outside = (displaced_x > 190) | (displaced_y > 194) | (displaced_x < -13) | (displaced_y < -9)
    assert outside.any()
    assert np.array_equal(total.valid, ~outside)
    assert np.all(total.status[outside] == Status.LEFT_IMAGE)
    assert np.isnan(total.u[outside]).all()


def test_accumulation_flags_points_next_to_an_invalid_increment():
    previous = affine_field(np.eye(2), [2.5, 2.5], shape=(5, 5))
    increment = affine_field(np.eye(2) * 1.01, [0.3, -0.2], shape=(6, 6))
    increment.valid[2, 2] = False
    increment.u[2, 2] = increment.v[2, 2] = np.nan
    increment.status[2, 2] = Status.LOW_CORRELATION
    total = accumulate(previous, increment, reach=0.0)
    # the points displaced to (22.5, 22.5), (12.5, 22.5), ... use node (20, 20): the four
    # cells around it
    bad = ~total.valid
    assert bad.sum() == 4 and np.all(total.status[bad] == Status.LOW_CORRELATION)
    # with reach = half a subset the first-order shape function of a neighbour fills them in (exact here)
    filled = accumulate(previous, increment, reach=15.0)
    assert filled.valid.all()
    np.testing.assert_allclose(filled.u, 0.01 * (previous.x + 2.5) + 2.5 + 0.3, rtol=0, atol=1e-12)


def test_sample_field_returns_node_values_exactly_next_to_invalid_nodes():
    field = affine_field(np.eye(2), [1.0, 2.0], shape=(4, 4))
    field.valid[1, 1] = False
    field.u[1, 1] = np.nan
    values, ok, status = sample_field(field, field.x[0, :2], field.y[0, :2])
    assert ok.all()
    np.testing.assert_array_equal(values[:, 0], [1.0, 1.0])
    _, ok, status = sample_field(field, np.array([15.0, 100.0]), np.array([15.0, 5.0]))
    assert not ok.any() and status[1] == Status.LEFT_IMAGE


def test_extrapolation_at_a_constant_rate():
    older = affine_field(np.array([[1.01, 0.0], [0.0, 0.99]]), [0.5, -0.25], shape=(3, 4))
    newer = affine_field(np.array([[1.02, 0.0], [0.0, 0.98]]), [1.0, -0.5], shape=(3, 4))
    older.valid[0, 0] = False
    older.u[0, 0] = np.nan
    guess = extrapolate(older, newer)
    expected = affine_field(np.array([[1.03, 0.0], [0.0, 0.97]]), [1.5, -0.75], shape=(3, 4))
    np.testing.assert_allclose(guess.u.ravel()[1:], expected.u.ravel()[1:], rtol=0, atol=1e-12)
    np.testing.assert_allclose(guess.gradients["dvdy"].ravel()[1:], -0.03, rtol=0, atol=1e-12)
    assert guess.u[0, 0] == newer.u[0, 0]  # no older value: the newer one


@pytest.mark.parametrize("text, expected", [("fixed", None), ("incremental", 1), ("every:3", 3),
                                            ("EVERY:1", 1)])
def test_reference_modes(text, expected):
    assert parse_reference_mode(text) == expected


@pytest.mark.parametrize("text", ["every:0", "every:", "every:x", "previous", ""])
def test_bad_reference_mode(text):
    with pytest.raises(ParameterError, match="--reference-mode must be"):
        parse_reference_mode(text)


SHAPE = (150, 160)
BLOBS = blob_centres(SHAPE, density=0.05, seed=4, margin=40.0)


def stretched(strain: float, shift: tuple[float, float]):
    """Exact image of x' = X + strain (X - 80) + shift (uniaxial in x)."""
    def forward(x, y):
        return strain * (x - 80.0) + shift[0], np.full_like(y, shift[1])

    def inverse(xd, yd):
        return (xd - shift[0] + strain * 80.0) / (1.0 + strain), yd - shift[1]

    return render(SHAPE, BLOBS, inverse=inverse, forward=forward) * 1000.0


REFERENCE = render(SHAPE, BLOBS) * 1000.0
STEPS = [(0.01, (0.8, -0.5)), (0.02, (1.6, -1.0)), (0.03, (2.4, -1.5)), (0.04, (3.2, -2.0))]
FRAMES = [stretched(strain, shift) for strain, shift in STEPS]
OPTIONS = CorrelateOptions(subset_size=21, step=10)


def truth(field, strain, shift):
    return strain * (field.x - 80.0) + shift[0], np.full(field.x.shape, shift[1])


@pytest.mark.parametrize("mode", ["fixed", "incremental", "every:2"])
def test_sequence_modes_follow_a_growing_stretch(mode):
    results = correlate_sequence(REFERENCE, [lambda f=f: f for f in FRAMES], OPTIONS, reference_mode=mode)
    assert [r.index for r in results] == [0, 1, 2, 3]
    expected_reference = {"fixed": [-1, -1, -1, -1], "incremental": [-1, 0, 1, 2], "every:2": [-1, -1, 1, 1]}
    assert [r.reference for r in results] == expected_reference[mode]
    for result, (strain, shift) in zip(results, STEPS):
        field = result.field
        assert field.shape == (15, 16)
        true_u, true_v = truth(field, strain, shift)
        error = np.hypot(field.u - true_u, field.v - true_v)
        interior = field.valid & (field.x > 10) & (field.x < 140) & (field.y > 10) & (field.y < 130)
        # measured (exact blob images, 168-173 of 182 measurable points valid): mean end-to-end
        # error <= 0.0012 px; max 0.0014 px away from the image border (incremental, frame 3,
        # growing by about 0.0003 px per increment), 0.038 px in the columns whose subsets
        # touch the image's first column (the interpolant's boundary)
        assert field.valid.sum() >= 160, (mode, result.index)
        assert error[field.valid].mean() < 0.003 and error[field.valid].max() < 0.08, (mode, result.index)
        assert error[interior].max() < 0.004, (mode, result.index)
        np.testing.assert_allclose(np.nanmedian(field.gradients["dudx"]), strain, rtol=0, atol=5e-4)
    # every image after the first starts from the previous image's solution, except with
    # every:N right after a refresh (no measurement against the new reference yet: normal strategy)
    seeded = [r.field.meta["sequence"]["seeded_from_previous"] for r in results[1:]]
    assert seeded == ([True, False, True] if mode == "every:2" else [True, True, True])
    if mode == "fixed":
        # the motions are within the search radius: the search around zero holds, as for a pair
        # (its sub-pixel guesses are closer than the seeds), and the seeds are not needed
        strategies = [r.field.meta["initial_guess_strategy"] for r in results[1:]]
        assert strategies == ["search", "search", "search"]
        assert not any(r.field.meta["sequence"]["seed_used"] for r in results[1:])


def test_a_bad_frame_is_reported_and_the_sequence_goes_on():
    def unreadable():
        raise InputFileError("Image broken.tif cannot be read as an image.")

    small = lambda: np.zeros((100, 100))  # noqa: E731
    loaders = [lambda: FRAMES[0], unreadable, small, lambda: FRAMES[2]]
    seen = []
    results = correlate_sequence(REFERENCE, loaders, OPTIONS, reference_mode="incremental",
                                 on_result=seen.append)
    assert seen == results
    assert results[1].field is None and "cannot be read" in results[1].error
    assert results[2].field is None and "all images of a sequence must be the same size" in results[2].error
    # the last frame is measured against the last good one (frame 0)
    assert results[3].reference == 0 and results[3].error is None
    field = results[3].field
    true_u, true_v = truth(field, *STEPS[2])
    error = np.hypot(field.u - true_u, field.v - true_v)[field.valid]
    assert field.valid.sum() >= 160 and error.mean() < 0.003


def test_sequence_rejects_bad_options():
    with pytest.raises(ParameterError, match="no deformed image"):
        correlate_sequence(REFERENCE, [], OPTIONS)
    with pytest.raises(ParameterError, match="--jobs"):
        correlate_sequence(REFERENCE, [lambda: FRAMES[0]], OPTIONS, jobs=0)


def test_initial_field_seeds_the_pair_and_bad_guesses_fall_back():
    # the stretch moved 15 px further: beyond the search radius, so a pair takes the seeded path
    far_frames = [stretched(strain, (shift[0] + 15.0, shift[1])) for strain, shift in STEPS[:3]]
    first = correlate_pair(REFERENCE, far_frames[0], OPTIONS)
    second = correlate_pair(REFERENCE, far_frames[1], OPTIONS)
    # the constant-rate guess for image 2 is exact: every point's guess is confirmed and refined
    seeded = correlate_pair(REFERENCE, far_frames[2], OPTIONS, initial_field=extrapolate(first, second))
    assert seeded.meta["initial_guess_strategy"] == "initial_field"
    info = seeded.meta["initial_field"]
    assert info["used"] and info["n_confirmed"] == info["n_guessed"] == seeded.meta["work"]["points_seeded"]
    plain = correlate_pair(REFERENCE, far_frames[2], OPTIONS)
    assert plain.meta["initial_guess_strategy"] == "seeded"
    both = seeded.valid & plain.valid
    assert both.sum() >= 0.9 * plain.valid.sum()
    # the same solution from either start (measured max difference 6.6e-5 px), and less work:
    # no whole-image seed search, fewer iterations
    np.testing.assert_allclose(seeded.u[both], plain.u[both], rtol=0, atol=1e-3)
    assert seeded.meta["work"]["whole_image_searches"] == 0 < plain.meta["work"]["whole_image_searches"]
    assert seeded.meta["work"]["iterations"] < plain.meta["work"]["iterations"]
    # a guess 40 px off fails the check everywhere: nothing is refined from it, and the image is
    # measured exactly as a pair
    far = affine_field(np.eye(2), [40.0, 40.0], shape=(20, 20))
    fallback = correlate_pair(REFERENCE, far_frames[2], OPTIONS, initial_field=far)
    assert not fallback.meta["initial_field"]["used"] and fallback.meta["initial_field"]["n_confirmed"] == 0
    assert fallback.meta["initial_guess_strategy"] == "seeded"
    np.testing.assert_array_equal(fallback.u, plain.u)
    np.testing.assert_array_equal(fallback.status, plain.status)
    assert fallback.meta["work"]["iterations"] == plain.meta["work"]["iterations"]
    assert fallback.meta["work"]["guesses_rejected"] == fallback.meta["work"]["guesses_checked"] > 0
    # several fields: the second is tried where the first is rejected
    both_fields = correlate_pair(REFERENCE, far_frames[2], OPTIONS, initial_field=[far, extrapolate(first, second)])
    assert both_fields.meta["initial_field"]["confirmed_by_field"] == [0, info["n_confirmed"]]
    np.testing.assert_array_equal(both_fields.u, seeded.u)
    # within the search radius the search holds and the seeds are not used (the pair's path)
    near = correlate_pair(REFERENCE, FRAMES[2], OPTIONS, initial_field=extrapolate(first, second))
    assert near.meta["initial_guess_strategy"] == "search" and not near.meta["initial_field"]["used"]
    np.testing.assert_array_equal(near.u, correlate_pair(REFERENCE, FRAMES[2], OPTIONS).u)


def rotated(angle_degrees: float, centre=(80.0, 75.0)):
    angle = np.deg2rad(angle_degrees)
    c, s = np.cos(angle), np.sin(angle)
    matrix = np.array([[c, -s], [s, c]])

    def forward(x, y):
        dx, dy = x - centre[0], y - centre[1]
        return centre[0] + c * dx - s * dy - x, centre[1] + s * dx + c * dy - y

    def inverse(xd, yd):
        dx, dy = xd - centre[0], yd - centre[1]
        return centre[0] + c * dx + s * dy, centre[1] - s * dx + c * dy

    image = render(SHAPE, BLOBS, inverse=inverse, forward=forward) * 1000.0
    return image, matrix, forward


def test_feature_seed_follows_a_large_rotation():
    image, matrix, forward = rotated(120.0)
    affine = feature_affine(REFERENCE, image)
    assert affine.ok and affine.n_inliers >= 12
    # measured max |matrix error| 0.0016 (439 inliers)
    np.testing.assert_allclose(affine.matrix, matrix, rtol=0, atol=0.03)
    options = CorrelateOptions(subset_size=21, step=10, roi=(40, 35, 121, 116))
    field = correlate_pair(REFERENCE, image, options)
    # auto: the search and the seeded path fail at a 120 degree rotation; the features take over
    assert field.meta["initial_guess_strategy"] == "features"
    true_u, true_v = forward(field.x, field.y)
    error = np.hypot(field.u - true_u, field.v - true_v)[field.valid]
    assert field.valid.sum() == field.meta["n_measurable"]
    # measured mean 0.00023 px, max 0.00049 px (49 of 49 points); dudx within 6.1e-5
    assert error.mean() < 0.005 and error.max() < 0.02
    np.testing.assert_allclose(field.gradients["dudx"][field.valid], matrix[0, 0] - 1, rtol=0, atol=2e-3)
