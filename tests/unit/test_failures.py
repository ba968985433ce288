"""Cheap failures: a background flagged before any refinement, seeds checked before they are refined."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from dicpipe.correlate import CorrelateOptions, correlate_pair
from dicpipe.correlate.sequence import correlate_sequence
from dicpipe.correlate.zncc import image_noise_sigma, warp_zncc
from dicpipe.fields import Status
from tests._patterns import blob_pattern
from tests.unit._blobs import blob_centres, render

# A speckled strip (columns 70..129) on a flat, noisy, static background.
PAIR_SHAPE = (150, 200)
STRIP = (70, 130)
NOISE = 0.01


def strip_pair(shift, *, seed=3):
    """Reference and deformed image: the strip moved by ``shift`` (exact), the background still."""
    rng = np.random.default_rng(seed)
    images = []
    for move in ((0.0, 0.0), shift):
        speckle = blob_pattern(PAIR_SHAPE, shift=move, seed=seed)
        image = np.full(PAIR_SHAPE, 0.5)
        left, right = STRIP[0] + int(round(move[0])), STRIP[1] + int(round(move[0]))
        image[:, left:right] = 0.2 + 0.6 * speckle[:, left:right] / speckle.max()
        images.append((image + NOISE * rng.standard_normal(PAIR_SHAPE)).astype(np.float32))
    return images


OPTIONS = CorrelateOptions(subset_size=21, step=6)


def on_strip(field, shift):
    """Points whose whole subset lies on the strip, inside the image before and after the shift."""
    height = PAIR_SHAPE[0]
    inside = field.status != Status.SUBSET_OUTSIDE_IMAGE
    moved_y = field.y + shift[1]
    on = (field.x - 10 >= STRIP[0]) & (field.x + 10 < STRIP[1])
    return inside & on & (moved_y - 10 >= 0) & (moved_y + 10 < height)


def off_strip(field):
    """Points whose subset lies inside the image and on the background alone."""
    away = (field.x + 10 < STRIP[0]) | (field.x - 10 >= STRIP[1])
    return away & (field.status != Status.SUBSET_OUTSIDE_IMAGE)


def test_noise_estimate_on_the_strip_pair():
    reference, _ = strip_pair((1.3, -0.6))
    # the background is two thirds of the image: the median response is its noise (measured 0.0099)
    assert abs(image_noise_sigma(reference) - NOISE) < 0.001


@pytest.mark.parametrize("shift", [(1.3, -0.6), (23.0, -14.0)])
def test_a_noisy_background_is_flagged_once_and_the_strip_is_measured(shift):
    reference, deformed = strip_pair(shift)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        field = correlate_pair(reference, deformed, OPTIONS)
    background = field.meta["background"]
    messages = [str(w.message) for w in caught if "background" in str(w.message)]
    assert len(messages) == 1 and "--roi" in messages[0] and "--mask" in messages[0]
    # every point whose subset is on the background alone is flagged, none on the strip
    assert np.all(field.status[off_strip(field)] == Status.NO_TEXTURE)
    assert background["n_flagged"] >= np.count_nonzero(off_strip(field))
    strip = on_strip(field, shift)
    assert field.valid[strip].all()
    # the strip moves exactly by the shift (blobs moved in closed form); the noise, 1/8 of the
    # strip's grey-level spread as on the muDIC dog-bone, limits the accuracy: measured mean
    # error 0.031 / 0.033 px, max 0.12 / 0.11 px (small / large shift)
    error = np.hypot(field.u - shift[0], field.v - shift[1])[strip]
    assert error.mean() < 0.05 and error.max() < 0.2
    # no refinement was spent on the background: the point solves are the strip's and the mixed
    # points' next to it (measured 374 / 383 solves for 308 measurable points, 352 flagged)
    assert field.meta["work"]["point_solves"] <= 1.5 * field.meta["n_measurable"]
    assert field.meta["features"] is None
    # the ROI hint is the box around the measured points
    x0, _, x1, _ = background["measured_box"]
    assert STRIP[0] - 20 <= x0 and x1 <= STRIP[1] + 20 + abs(shift[0])
    # the same strip points as with an ROI on the strip (same grid; measured max difference
    # 0 / 6e-8 px)
    roi_options = CorrelateOptions(subset_size=21, step=6, roi=(STRIP[0] - 4, 0, STRIP[1] + 4, 150))
    roi = correlate_pair(reference, deformed, roi_options)
    assert roi.meta["background"]["n_flagged"] == 0
    rows = np.searchsorted(roi.y[:, 0], field.y[strip])
    cols = np.searchsorted(roi.x[0], field.x[strip])
    assert np.array_equal(roi.x[rows, cols], field.x[strip]) and roi.valid[rows, cols].all()
    np.testing.assert_allclose(field.u[strip], roi.u[rows, cols], rtol=0, atol=1e-6)
    np.testing.assert_allclose(field.v[strip], roi.v[rows, cols], rtol=0, atol=1e-6)


def test_a_sequence_reports_its_background_once():
    reference, deformed = strip_pair((23.0, -14.0))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        results = correlate_sequence(reference, [lambda: deformed, lambda: deformed], OPTIONS)
    messages = [str(w.message) for w in caught if "background" in str(w.message)]
    assert len(messages) == 1 and messages[0].startswith("Image 0: ")
    assert all(r.field.meta["background"]["n_flagged"] > 0 for r in results)
    # the second image (the same, beyond the search radius) is seeded from the first's solution
    assert results[1].field.meta["initial_guess_strategy"] == "initial_field"
    strip = on_strip(results[1].field, (23.0, -14.0))
    np.testing.assert_allclose(results[1].field.u[strip], 23.0, rtol=0, atol=0.2)


def test_texture_that_looks_like_noise_but_matches_is_not_flagged():
    # white-noise texture: the noise estimate is the texture itself (every point weak), but the
    # probes find their match, so nothing is flagged and every point is measured
    rng = np.random.default_rng(5)
    base = rng.random((140, 150)).astype(np.float32)
    reference, deformed = base[5:125, 5:135], base[3:123, 6:136]   # u = -1, v = 2
    field = correlate_pair(reference, deformed, CorrelateOptions(subset_size=21, step=10))
    background = field.meta["background"]
    assert background["n_weak"] == field.meta["n_measurable"] and background["n_flagged"] == 0
    # the first probe's match leaves the image, the second is exact (measured ZNCC 1.0, next 0.20)
    assert max(probe["zncc"] for probe in background["probes"]) > 0.99
    # measured 100 of 110 valid: the first column's match leaves the image
    inside = field.status != Status.SUBSET_OUTSIDE_IMAGE
    assert field.valid.sum() >= 100 and field.valid[inside & (field.x > 10)].all()
    np.testing.assert_allclose(field.u[field.valid], -1.0, rtol=0, atol=1e-3)
    np.testing.assert_allclose(field.v[field.valid], 2.0, rtol=0, atol=1e-3)


def test_pure_noise_everywhere_is_one_sentence():
    from dicpipe.errors import ParameterError

    rng = np.random.default_rng(2)
    reference = (0.5 + 0.01 * rng.standard_normal((100, 100))).astype(np.float32)
    deformed = (0.5 + 0.01 * rng.standard_normal((100, 100))).astype(np.float32)
    with pytest.raises(ParameterError, match="noise level"):
        correlate_pair(reference, deformed, CorrelateOptions(subset_size=21, step=10))


def test_warp_zncc_falls_with_the_distance_to_the_solution():
    reference, deformed = strip_pair((1.3, -0.6))
    x, y = np.full(3, 100), np.full(3, 75)
    guesses = np.array([[1.3, -0.6], [1.8, -0.6], [4.3, -0.6]])
    scores = warp_zncc(reference, deformed, x, y, guesses, subset_size=21)
    # measured 0.994, 0.976 and 0.49 (blobs of 2 px sigma: half a pixel off costs 0.02)
    assert scores[0] > 0.98 and 0.9 < scores[1] < scores[0] - 0.01 and scores[2] < 0.7
    # a warp that leaves the image is no guess
    assert np.isnan(warp_zncc(reference, deformed, np.array([100]), np.array([75]),
                              np.array([[0.0, 80.0]]), subset_size=21))[0]


# Sequences: three load cases of the same specimen.
SHAPE = (150, 160)
BLOBS = blob_centres(SHAPE, density=0.05, seed=4, margin=40.0)
REFERENCE = render(SHAPE, BLOBS) * 1000.0
SEQUENCE_OPTIONS = CorrelateOptions(subset_size=21, step=10)


def deformed_image(forward, inverse):
    return render(SHAPE, BLOBS, inverse=inverse, forward=forward) * 1000.0


# Every image also moves 15 px to the right: beyond the search radius, so that a pair takes the
# seeded path and the previous solution can stand in for its global seed search.
def tension(strain=0.02, shift=(16.6, -1.0)):
    return (lambda x, y: (strain * (x - 80.0) + shift[0], np.full_like(y, shift[1])),
            lambda xd, yd: ((xd - shift[0] + strain * 80.0) / (1.0 + strain), yd - shift[1]))


def shear(gamma, shift=(15.5, 0.3)):
    # u = gamma (Y - 75) + shift_x, v = shift_y
    return (lambda x, y: (gamma * (y - 75.0) + shift[0], np.full_like(y, shift[1])),
            lambda xd, yd: (xd - gamma * (yd - shift[1] - 75.0) - shift[0], yd - shift[1]))


def kink(slope=0.05, shift=(15.8, -0.5)):
    # a uniform shift left of x = 80, a stretch to its right: u = shift + slope max(X - 80, 0)
    def forward(x, y):
        return shift[0] + slope * np.maximum(x - 80.0, 0.0), np.full_like(y, shift[1])

    def inverse(xd, yd):
        left = xd - shift[0]
        return np.where(left < 80.0, left, (left + slope * 80.0) / (1.0 + slope)), yd - shift[1]

    return forward, inverse


def true_displacement(forward, field):
    return forward(field.x, field.y)


def test_a_seed_from_another_load_case_is_rejected_and_the_image_measured_as_a_pair():
    cases = [tension(), shear(0.03), shear(0.032)]
    frames = [deformed_image(*case) for case in cases]
    results = correlate_sequence(REFERENCE, [lambda f=f: f for f in frames], SEQUENCE_OPTIONS)
    pairs = [correlate_pair(REFERENCE, frame, SEQUENCE_OPTIONS) for frame in frames]
    seeded, after = results[1].field, results[2].field
    # image 1 (shear after tension): the search around zero fails (as for the pair); the
    # tension's solution is 1-4 px off and the check rejects most guesses (measured 0 of 156
    # confirmed): nothing is refined from them and the image is measured exactly as the pair on
    # its own (global seed, propagation), with the same work
    info = seeded.meta["initial_field"]
    assert not info["used"] and info["n_confirmed"] < 0.5 * info["n_guessed"]
    assert seeded.meta["initial_guess_strategy"] == pairs[1].meta["initial_guess_strategy"] == "seeded"
    np.testing.assert_array_equal(seeded.u, pairs[1].u)
    np.testing.assert_array_equal(seeded.status, pairs[1].status)
    work, pair_work = seeded.meta["work"], pairs[1].meta["work"]
    assert work["points_seeded"] == 0 and work["guesses_checked"] == info["n_guessed"]
    assert work["guesses_rejected"] == info["n_guessed"] - info["n_confirmed"]
    for key in ("iterations", "point_solves", "points_searched", "points_propagated", "whole_image_searches"):
        assert work[key] == pair_work[key], key
    # image 2 (more shear): the constant-rate guess across the load cases is rejected, the last
    # solution confirmed (measured 13 and 156 of 169); refined from it instead of the pair's
    # global seed search and propagation
    info = after.meta["initial_field"]
    assert info["used"] and after.meta["initial_guess_strategy"] == "initial_field"
    first, second = info["confirmed_by_field"]
    assert first < 0.1 * info["n_guessed"] and second > 0.8 * info["n_guessed"]
    work, pair_work = after.meta["work"], pairs[2].meta["work"]
    assert work["points_seeded"] == first + second
    assert work["whole_image_searches"] == 0 < pair_work["whole_image_searches"]
    assert work["points_searched"] <= pair_work["points_searched"]
    assert work["iterations"] < pair_work["iterations"]
    # iterations include every attempt: at least those of the points finally solved
    assert work["iterations"] >= int(after.iterations.sum())
    both = after.valid & pairs[2].valid
    assert both.sum() >= 160
    # the same solution as the pair: measured max difference 1.8e-4 px
    np.testing.assert_allclose(after.u[both], pairs[2].u[both], rtol=0, atol=1e-3)
    np.testing.assert_allclose(after.v[both], pairs[2].v[both], rtol=0, atol=1e-3)
    true_u, true_v = true_displacement(cases[2][0], after)
    assert np.hypot(after.u - true_u, after.v - true_v)[after.valid].mean() < 0.003


def test_where_the_seed_is_wrong_the_points_are_reached_from_the_confirmed_ones():
    previous = correlate_pair(REFERENCE, deformed_image(*kink(slope=0.0)), SEQUENCE_OPTIONS)
    forward, inverse = kink()
    image = deformed_image(forward, inverse)
    field = correlate_pair(REFERENCE, image, SEQUENCE_OPTIONS, initial_field=previous)
    pair = correlate_pair(REFERENCE, image, SEQUENCE_OPTIONS)
    info, work = field.meta["initial_field"], field.meta["work"]
    # the search around zero failed (15 px); left of the kink the previous solution is right
    # (confirmed), to its right it is up to 3.5 px off (rejected): those points are reached by
    # propagation from the confirmed ones (measured 116 of 169 confirmed, 81 propagated)
    assert info["used"] and 0.5 * info["n_guessed"] <= info["n_confirmed"] < 0.8 * info["n_guessed"]
    assert work["points_seeded"] == info["n_confirmed"]
    assert work["points_propagated"] >= field.meta["n_measurable"] - info["n_confirmed"]
    assert work["whole_image_searches"] == 0 < pair.meta["work"]["whole_image_searches"]
    both = field.valid & pair.valid
    assert both.sum() >= 0.9 * field.meta["n_measurable"]
    # measured max difference to the pair 1.7e-4 px
    np.testing.assert_allclose(field.u[both], pair.u[both], rtol=0, atol=1e-3)
    np.testing.assert_allclose(field.v[both], pair.v[both], rtol=0, atol=1e-3)
