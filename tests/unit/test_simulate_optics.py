"""Optics blur on the continuous pattern: quadrature against a finer one, translation, flux, plumbing."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.special import erf

from dicpipe.errors import ParameterError
from dicpipe.simulate import simulate_from_options
from dicpipe.simulate.camera import Camera, expose
from dicpipe.simulate.optics import (blur_halo, cell_weights, choose_oversample, pixel_kernel_integral,
                                     render_blurred)
from dicpipe.simulate.speckle import Speckles, make_speckles

SMALL = {"width": 96, "height": 80, "speckle_size": 0.05, "speckle_spacing": 0.05}


@pytest.fixture(scope="module")
def pattern():
    # 132 discs of 6 px (diameter and spacing) around a 48 x 40 px region.
    return make_speckles(width=48, height=40, speckle_size=0.125, speckle_spacing=0.125, size_jitter=0.0,
                         margin=10, seed=5)


def test_kernel_integral_is_the_antiderivative_of_the_pixel_integrated_gaussian():
    sigma = 0.8
    t = np.linspace(-4.0, 4.0, 161)
    k = 0.5 * (erf((t + 0.5) / (sigma * math.sqrt(2))) - erf((t - 0.5) / (sigma * math.sqrt(2))))
    step = 1e-5
    derivative = (pixel_kernel_integral(t + step, sigma) - pixel_kernel_integral(t - step, sigma)) / (2 * step)
    np.testing.assert_allclose(derivative, k, rtol=0, atol=1e-8)  # central difference: measured 1.2e-10
    np.testing.assert_allclose(pixel_kernel_integral(np.array([-20.0, 20.0]), sigma), [0.0, 1.0], rtol=0,
                               atol=1e-12)
    weights = cell_weights(sigma, 8)
    assert weights.size == (2 * blur_halo(sigma) + 1) * 8 and blur_halo(sigma) == 5
    np.testing.assert_allclose(weights.sum(), 1.0, rtol=0, atol=1e-15)
    # Symmetric about the pixel centre up to the cancellation in G's tails (measured 1.6e-15).
    np.testing.assert_allclose(weights, weights[::-1], rtol=0, atol=1e-14)


def test_oversampling_rule():
    assert [choose_oversample(s) for s in (0.05, 0.125, 0.3, 0.5, 0.8, 2.0)] == [32, 32, 14, 8, 8, 8]
    with pytest.raises(ParameterError, match="blur-sigma"):
        choose_oversample(0.0)


def test_default_quadrature_matches_a_four_times_finer_one(pattern):
    coarse = render_blurred(pattern, width=48, height=40, blur_sigma=0.8)  # f = 8
    fine = render_blurred(pattern, width=48, height=40, blur_sigma=0.8, oversample=32)
    # Measured: max 1.12e-3, RMS 3.2e-4 of the full speckle contrast (the README's figures).
    np.testing.assert_allclose(coarse, fine, rtol=0, atol=1.5e-3)
    assert np.sqrt(np.mean((coarse - fine) ** 2)) < 4.5e-4
    # The error falls as 1/f^2: f = 16 against 32, measured max 2.0e-4.
    np.testing.assert_allclose(render_blurred(pattern, width=48, height=40, blur_sigma=0.8, oversample=16), fine,
                               rtol=0, atol=3e-4)


def test_ellipses_quadrature_matches_a_finer_one(pattern):
    shape = np.array([[1.05, 0.02], [0.0, 0.97]]) * pattern.radius[:, None, None]
    ellipses = Speckles(x=pattern.x, y=pattern.y, radius=pattern.radius, shape=shape)
    coarse = render_blurred(ellipses, width=48, height=40, blur_sigma=0.8)
    fine = render_blurred(ellipses, width=48, height=40, blur_sigma=0.8, oversample=32)
    np.testing.assert_allclose(coarse, fine, rtol=0, atol=1.5e-3)  # measured 9.8e-4


def test_subpixel_translation_of_the_blurred_pattern_is_the_blurred_shifted_speckles(pattern):
    shifted = Speckles(x=pattern.x + 0.37, y=pattern.y - 0.21, radius=pattern.radius)
    moved = render_blurred(shifted, width=48, height=40, blur_sigma=1.0)
    # I'(n) = I(n - d): the unshifted pattern sampled at the pixel centres moved by -d.
    sampled = render_blurred(pattern, width=48, height=40, blur_sigma=1.0, x_start=-0.37, y_start=0.21)
    np.testing.assert_allclose(moved, sampled, rtol=0, atol=1e-13)  # measured 3e-15
    assert np.max(np.abs(moved - render_blurred(pattern, width=48, height=40, blur_sigma=1.0))) > 0.05
    # A whole-pixel shift of the region is a shift of the image.
    whole = render_blurred(pattern, width=48, height=40, blur_sigma=1.0, x_start=3, y_start=-2)
    base = render_blurred(pattern, width=60, height=50, blur_sigma=1.0, x_start=-5, y_start=-5)
    np.testing.assert_allclose(whole, base[3:43, 8:56], rtol=0, atol=1e-13)


def test_flux_and_uniform_pattern_are_preserved():
    disc = Speckles(x=np.array([15.3]), y=np.array([14.8]), radius=np.array([5.5]))
    image = render_blurred(disc, width=32, height=30, blur_sigma=1.2)
    # The area of the disc, up to the kernel's truncation at 6.5 px (measured 6.6e-9).
    np.testing.assert_allclose(image.sum(), math.pi * 5.5 ** 2, rtol=0, atol=1e-7)
    assert image.min() >= 0.0 and image.max() <= 1.0
    big = Speckles(x=np.array([20.3]), y=np.array([17.6]), radius=np.array([80.0]))
    np.testing.assert_allclose(render_blurred(big, width=30, height=24, blur_sigma=1.3), 1.0, rtol=0, atol=1e-12)


def test_strips_of_the_whole_fine_grid_give_the_same_image_as_one_piece(pattern, monkeypatch):
    import dicpipe.simulate.optics as optics

    whole = optics._render_blurred_fine_grid(pattern, width=48, height=40, blur_sigma=0.8)
    monkeypatch.setattr(optics, "_FINE_CELLS_PER_STRIP", (48 + 2 * 5) * 8 * 8 * 17)  # strips of 7 rows
    np.testing.assert_allclose(optics._render_blurred_fine_grid(pattern, width=48, height=40, blur_sigma=0.8),
                               whole, rtol=0, atol=1e-13)


def test_simulated_pair_uses_the_continuous_blur_and_records_it():
    pair = simulate_from_options(**SMALL, field="translation", field_params={"u": 0.37, "v": -0.21}, blur_sigma=0.9, seed=4)
    camera = pair.sidecar["camera"]
    assert camera["blur_method"] == "continuous" and camera["blur_oversample"] == 8
    assert "erf" in camera["blur_description"] and json.loads(json.dumps(camera)) == camera
    ref = pair.reference_speckles
    shifted = Speckles(x=ref.x + 0.37, y=ref.y - 0.21, radius=ref.radius)
    expected = expose(render_blurred(shifted, width=96, height=80, blur_sigma=0.9), Camera(blur_sigma=0.9),
                      rng=np.random.default_rng(0), deformed=True)
    np.testing.assert_array_equal(pair.deformed, expected)
    discrete = simulate_from_options(**SMALL, field="translation", field_params={"u": 0.37, "v": -0.21}, blur_sigma=0.9,
                             blur_method="discrete", seed=4)
    assert discrete.sidecar["camera"]["blur_method"] == "discrete"
    assert discrete.sidecar["camera"]["blur_oversample"] == 0
    # Same speckles, different blur: they differ by the aliasing the discrete filter keeps (measured 0.011 of
    # full scale at most here).
    gap = np.max(np.abs(pair.reference.astype(float) - discrete.reference)) / 65535
    assert 1e-3 < gap < 0.05
    no_blur = simulate_from_options(**SMALL, seed=4)
    assert no_blur.sidecar["camera"]["blur_oversample"] == 0 and "blur_description" not in no_blur.sidecar["camera"]


@pytest.mark.parametrize(("options", "match"), [
    ({"blur_sigma": 1.0, "blur_method": "fft"}, "blur-method"),
    ({"blur_sigma": 1.0, "blur_oversample": -1}, "blur-oversample"),
    ({"blur_sigma": 1.0, "blur_oversample": 2.5}, "blur-oversample"),
])
def test_bad_blur_options_raise_parameter_error(options, match):
    with pytest.raises(ParameterError, match=match):
        simulate_from_options(**SMALL, **options)


def test_row_interval_classification_gives_the_stencils_coverage():
    from dicpipe.simulate.render import render_coverage

    # Discs of 1-80 px (jittered), cut by all four region edges, at a sub-pixel offset.
    for width, size, scale in ((150, 0.04, 1.0), (60, 0.1, 8.0)):
        discs = make_speckles(width=width, height=width, speckle_size=size, speckle_spacing=0.8 * size,
                              size_jitter=0.3, margin=10, seed=2)
        discs = Speckles(x=discs.x * scale + 0.123, y=discs.y * scale - 0.37, radius=discs.radius * scale)
        size_px = int(width * scale)
        region = {"width": size_px, "height": size_px - 7, "x_start": -3, "y_start": 5}
        stencil = render_coverage(discs, **region)
        rows = render_coverage(discs, row_intervals=True, **region)
        np.testing.assert_allclose(rows, stencil, rtol=0, atol=1e-12)  # measured: identical


# --------------------------------------------------------------------------------------
# render_blurred (cells only in partly covered pixels) against the whole fine grid


def _fine_grid(speckles, **region):
    from dicpipe.simulate.optics import _render_blurred_fine_grid

    return _render_blurred_fine_grid(speckles, **region)


@pytest.fixture(scope="module")
def crowded():
    # Jittered 1-11 px discs at diameter / spacing 1.6: overlaps, touching pairs and pixels that only the union
    # covers; placed past the region's edges so that discs are cut by the border.
    return make_speckles(width=40, height=36, speckle_size=0.16, speckle_spacing=0.1, size_jitter=0.6, margin=9,
                         seed=11)


@pytest.mark.parametrize("blur_sigma", [0.3, 0.8, 1.0, 2.2])  # f = 14, 8, 8, 8
def test_partial_pixel_cells_give_the_whole_fine_grids_sum_on_discs(crowded, blur_sigma):
    region = {"width": 40, "height": 36, "blur_sigma": blur_sigma, "x_start": -1.3, "y_start": 0.45}
    new = render_blurred(crowded, **region)
    np.testing.assert_allclose(new, _fine_grid(crowded, **region), rtol=0, atol=1e-12)  # measured <= 3.5e-14
    assert 0.05 < new.std()  # a pattern, not a blank


@pytest.mark.parametrize("blur_sigma", [0.3, 1.0])
def test_partial_pixel_cells_give_the_whole_fine_grids_sum_on_ellipses(crowded, blur_sigma):
    from dicpipe.simulate import make_field
    from dicpipe.simulate.speckle import deformed_speckles

    # --speckle-motion deform under a strong affine map: sheared, rotated, overlapping ellipses.
    field = make_field("affine", {"exx": 0.3, "eyy": -0.15, "gxy": 0.4, "rotation": 25}, width=40, height=36)
    ellipses = deformed_speckles(crowded, field.evaluate(crowded.x, crowded.y), motion="deform")
    assert ellipses.shape is not None
    region = {"width": 40, "height": 36, "blur_sigma": blur_sigma, "x_start": 0.2, "y_start": -0.7}
    np.testing.assert_allclose(render_blurred(ellipses, **region), _fine_grid(ellipses, **region), rtol=0,
                               atol=1e-12)  # measured <= 6.2e-15


@pytest.mark.parametrize("oversample", [3, 33, 64])
def test_partial_pixel_cells_match_for_any_cell_count(crowded, oversample):
    # 33 and 64 cells per side need more than 32 bits per cell row.
    region = {"width": 22, "height": 18, "blur_sigma": 0.9, "oversample": oversample, "x_start": 8, "y_start": 9}
    np.testing.assert_allclose(render_blurred(crowded, **region), _fine_grid(crowded, **region), rtol=0,
                               atol=1e-12)  # measured <= 9.0e-15
    with pytest.raises(ParameterError, match="oversampling"):
        render_blurred(crowded, width=8, height=8, blur_sigma=1.0, oversample=65)


def test_pixels_that_only_the_union_covers_and_touching_discs():
    # Two discs overlapping over several whole pixels (covered by neither alone), a third touching the second at
    # one point, a fourth cutting only a corner of the region.
    discs = Speckles(x=np.array([10.2, 16.7, 23.7, -3.9]), y=np.array([11.1, 11.4, 11.4, 25.0]),
                     radius=np.array([5.0, 4.5, 2.5, 4.2]))
    region = {"width": 30, "height": 26, "blur_sigma": 0.7}
    new = render_blurred(discs, **region)
    np.testing.assert_allclose(new, _fine_grid(discs, **region), rtol=0, atol=1e-12)  # measured 5.6e-16
    # The case is there: pixels that the union covers and neither disc alone (and a boundary crosses).
    from dicpipe.simulate.render import render_coverage

    union = render_coverage(discs, width=30, height=26)
    alone = [render_coverage(Speckles(x=discs.x[[i]], y=discs.y[[i]], radius=discs.radius[[i]]), width=30,
                             height=26) for i in (0, 1)]
    assert np.sum((union == 1.0) & (alone[0] < 1.0) & (alone[1] < 1.0)) >= 4


def test_strips_and_chunks_of_partial_pixels_give_the_same_image(crowded, monkeypatch):
    import dicpipe.simulate.optics as optics

    region = {"width": 40, "height": 36, "blur_sigma": 0.8}
    whole = render_blurred(crowded, **region)
    calls = []
    monkeypatch.setattr(optics, "_PIXELS_PER_STRIP", (40 + 2 * 5) * 17)  # strips of 7 rows
    monkeypatch.setattr(optics, "_CELLS_PER_CHUNK", 64 * 13)  # a few partial pixels at a time
    pieces = render_blurred(crowded, **region, progress=lambda done, total: calls.append((done, total)))
    np.testing.assert_allclose(pieces, whole, rtol=0, atol=1e-13)  # measured 2.2e-16
    # Progress over the rows: strip ends at 7, 14, ... 36, and steps within strips as their chunks are done.
    done = [call[0] for call in calls]
    assert all(call[1] == 36 for call in calls) and done[-1] == 36 and done == sorted(done)
    assert {7, 14, 21, 28, 35} <= set(done) and len(calls) > 6


def test_unit_square_disc_area_with_shared_corner_terms_is_disc_square_area():
    from dicpipe.simulate.render import _disc_unit_square_area, disc_square_area

    rng = np.random.default_rng(0)
    radius = rng.uniform(0.05, 100.0, 20000)
    angle = rng.uniform(0, 2 * np.pi, radius.size)
    distance = radius + rng.uniform(-1.5, 1.5, radius.size)  # boundaries through and near the square
    cx, cy = distance * np.cos(angle), distance * np.sin(angle)
    shared = _disc_unit_square_area(cx, cy, radius)
    assert 0.3 < np.mean((shared > 1e-9) & (shared < 1 - 1e-9))  # measured 0.42 of the squares cut
    # Both carry the cancellation of r^2 arcsin terms, about 1e-16 r^2 (measured 3.6e-12 at r <= 100 over 2e5).
    np.testing.assert_allclose(shared, disc_square_area(cx, cy, radius, -0.5, 0.5, -0.5, 0.5), rtol=0, atol=1e-11)
