"""simulate_pair: hard-particle translation, truth from the sidecar, seeds, camera, sidecar files."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from dicpipe.errors import ParameterError, SidecarError
from dicpipe.io.sidecar import SIDECAR_SCHEMA, field_from_sidecar, read_sidecar, write_sidecar, write_simulation
from dicpipe.simulate import minimum_subset_size, simulate_from_options, simulate_pair
from dicpipe.simulate.camera import Camera, expose
from dicpipe.simulate.render import render_coverage
from dicpipe.simulate.speckle import Speckles

SMALL = {"width": 96, "height": 80, "speckle_size": 0.05, "speckle_spacing": 0.05}


def test_subpixel_translation_is_the_reference_rendered_with_shifted_centres():
    pair = simulate_from_options(**SMALL, field="translation", field_params={"u": 0.37, "v": -0.21}, seed=4,
                         with_dense_truth=True)
    ref = pair.reference_speckles
    shifted = Speckles(x=ref.x + 0.37, y=ref.y - 0.21, radius=ref.radius)
    expected = expose(render_coverage(shifted, width=96, height=80), Camera(), rng=np.random.default_rng(0),
                      deformed=True)
    np.testing.assert_array_equal(pair.deformed, expected)
    assert not np.array_equal(pair.deformed, pair.reference)
    # The truth rebuilt from the sidecar equals the field at every pixel centre.
    model = field_from_sidecar(json.loads(json.dumps(pair.sidecar)))
    columns, rows = np.meshgrid(np.arange(96.0), np.arange(80.0))
    values = model.evaluate(columns, rows)
    np.testing.assert_array_equal(values.u, 0.37)
    np.testing.assert_array_equal(values.v, -0.21)
    for key in ("u", "v", "dudx", "dudy", "dvdx", "dvdy"):
        np.testing.assert_array_equal(pair.truth[key], getattr(values, key))


def test_integer_translation_moves_speckles_in_from_outside_the_frame():
    pair = simulate_from_options(**SMALL, field="translation", field_params={"u": 9.0, "v": -4.0}, seed=1)
    # deformed(x + 9, y - 4) = reference(x, y): the rendering of the same geometry shifted by whole pixels.
    # Coverage is computed from coordinates that differ by whole pixels, so it agrees to rounding
    # (1e-15); a value that falls on a rounding tie may differ by one grey level (measured: 1 of 6612).
    difference = pair.deformed[:-4, 9:].astype(int) - pair.reference[4:, :-9]
    assert np.max(np.abs(difference)) <= 1 and np.count_nonzero(difference) <= 7
    # The 9 columns entering from the left hold speckles that are not in the reference image.
    strip = pair.deformed[:, :9].astype(float)
    assert strip.max() > 0.8 * 65535 and strip.min() < 0.2 * 65535


def test_same_seed_same_bytes_different_seed_different_pattern(tmp_path):
    options = dict(**SMALL, field="cantilever", blur_sigma=0.7, noise_sigma=2.0, shot_noise=5000.0)
    first = simulate_from_options(**options, seed=3)
    second = simulate_from_options(**options, seed=3)
    write_simulation(tmp_path / "a", first)
    write_simulation(tmp_path / "b", second)
    for name in ("reference.tif", "deformed.tif", "truth.json"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    other = simulate_from_options(**options, seed=4)
    assert not np.array_equal(other.reference, first.reference)
    assert not np.allclose(other.reference_speckles.x[:50], first.reference_speckles.x[:50])


def test_the_pattern_does_not_depend_on_the_field():
    still = simulate_from_options(**SMALL, field="translation", seed=8)
    moving = simulate_from_options(**SMALL, field="translation", field_params={"u": 30.0}, seed=8)
    np.testing.assert_array_equal(still.reference, moving.reference)


def test_sidecar_content_and_round_trip(tmp_path):
    pair = simulate_from_options(preset="paper-500", seed=2, blur_sigma=0.5)
    sidecar = pair.sidecar
    assert sidecar["schema"] == SIDECAR_SCHEMA and sidecar["field"]["name"] == "cantilever"
    assert sidecar["image"] == {"width": 500, "height": 500, "bit_depth": 16}
    np.testing.assert_allclose(sidecar["ss_min"], 5.0, rtol=0, atol=1e-12)
    assert sidecar["ss_min_odd"] == 5
    paper = sidecar["field"]["paper_strain"]
    np.testing.assert_allclose(paper["paper_over_truth"], 3 * 175 / (2 * 25.0**3), rtol=1e-15, atol=0)
    assert sidecar["camera"]["blur_sigma"] == 0.5 and sidecar["camera"]["blur_margin_px"] == 3
    assert sidecar["camera"]["blur_method"] == "continuous" and sidecar["camera"]["blur_oversample"] == 8
    written = write_simulation(tmp_path, pair)
    assert [p.name for p in written] == ["reference.tif", "deformed.tif", "truth.json"]
    back = read_sidecar(tmp_path / "truth.json")
    from dicpipe.io.images import read_image

    assert back["files"]["reference"]["sha256"] == read_image(tmp_path / "reference.tif").sha256
    model = field_from_sidecar(back)
    assert model.params == pair.field.params
    write_sidecar(tmp_path / "copy.json", back)
    assert read_sidecar(tmp_path / "copy.json") == back


def test_preset_values_are_overridden_by_explicit_options():
    assert minimum_subset_size(width=2000, height=2000, speckle_size=0.01, speckle_spacing=0.01) == 20.0
    from dicpipe.simulate.pair import smallest_odd_subset

    assert [smallest_odd_subset(s) for s in (20.0, 21.0, 5.0, 1.0, 10.2)] == [21, 21, 5, 3, 11]
    pair = simulate_from_options(preset="paper-500", width=120, speckle_size=0.05, speckle_spacing=0.05)
    assert pair.reference.shape == (120, 120) and pair.sidecar["field"]["name"] == "cantilever"
    with pytest.raises(ParameterError, match="Unknown preset"):
        simulate_pair(preset="paper-3000")


def test_bad_sidecars_raise_one_sentence(tmp_path):
    with pytest.raises(SidecarError, match="does not exist"):
        read_sidecar(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(SidecarError, match="not valid JSON"):
        read_sidecar(tmp_path / "bad.json")
    (tmp_path / "old.json").write_text(json.dumps({"schema": "dicpipe.truth/0"}))
    with pytest.raises(SidecarError, match="schema"):
        read_sidecar(tmp_path / "old.json")
    pair = simulate_from_options(**SMALL)
    broken = json.loads(json.dumps(pair.sidecar))
    del broken["field"]["params"]
    with pytest.raises(SidecarError, match="field.params"):
        write_sidecar(tmp_path / "x.json", broken)
    assert not (tmp_path / "x.json").exists()
    broken = json.loads(json.dumps(pair.sidecar))
    broken["field"]["params"]["w"] = 1
    with pytest.raises(SidecarError, match="cannot be rebuilt"):
        field_from_sidecar(broken)


def test_eight_bit_lighting_change_and_levels():
    pair = simulate_from_options(**SMALL, bit_depth=8, brightness=0.05, contrast=1.1, seed=5)
    assert pair.reference.dtype == np.uint8
    expected = np.clip(np.rint((0.05 + 1.1 * (pair.reference.astype(float) / 255)) * 255), 0, 255)
    # Rounding twice (reference, then deformed) differs by at most one grey level.
    assert np.max(np.abs(pair.deformed - expected)) <= 1
    levels = simulate_from_options(**SMALL, background=0.2, speckle_grey=0.6)
    assert levels.reference.min() == round(0.2 * 65535) and levels.reference.max() == round(0.6 * 65535)


def test_read_and_shot_noise_have_the_stated_size():
    clean = simulate_from_options(**SMALL, seed=6)
    noisy = simulate_from_options(**SMALL, seed=6, noise_sigma=40.0)
    difference = noisy.reference.astype(float) - clean.reference
    # 7680 pixels: the sample std of N(0, 40) is within 40 +- 1.3 (4 sigma).
    assert abs(difference.std() - 40.0) < 1.3
    assert not np.array_equal(noisy.reference - clean.reference, noisy.deformed - clean.deformed)
    shot = simulate_from_options(**SMALL, seed=6, shot_noise=1000.0, background=0.5, speckle_grey=0.5)
    fraction = shot.reference / 65535.0
    # Variance intensity / full_well = 0.5 / 1000: std 0.02236; 4-sigma band of the estimate.
    assert abs(fraction.std() - math.sqrt(0.5 / 1000)) < 4 * math.sqrt(0.5 / 1000) / math.sqrt(2 * 7680)
    assert abs(fraction.mean() - 0.5) < 4 * math.sqrt(0.5 / 1000 / 7680)


def test_discrete_blur_is_the_gaussian_filter_of_the_unbounded_rendering():
    from scipy.ndimage import gaussian_filter

    pair = simulate_from_options(**SMALL, blur_sigma=1.2, blur_method="discrete", seed=9)
    wide = render_coverage(pair.reference_speckles, width=96 + 40, height=80 + 40, x_start=-20, y_start=-20)
    blurred = gaussian_filter(wide, 1.2, mode="constant", truncate=4.0)[20:100, 20:116]
    expected = np.clip(np.rint((0.1 + 0.8 * blurred) * 65535), 0, 65535)
    assert np.max(np.abs(pair.reference - expected)) <= 1  # the same up to rounding ties


def test_deform_motion_turns_discs_into_the_ellipses_of_the_local_map():
    pair = simulate_from_options(**SMALL, field="affine", field_params={"exx": 0.05, "eyy": -0.02, "gxy": 0.03},
                         speckle_motion="deform", seed=3)
    shapes = pair.deformed_speckles.shape
    expected = np.array([[1.05, 0.015], [0.015, 0.98]])
    np.testing.assert_allclose(shapes / pair.reference_speckles.radius[:, None, None], np.broadcast_to(
        expected, shapes.shape), rtol=0, atol=1e-15)
    # Area of one ellipse rendered = det(F) pi r^2.
    one = type(pair.deformed_speckles)(x=np.array([20.3]), y=np.array([20.6]), radius=np.array([6.0]),
                                       shape=shapes[:1] / pair.reference_speckles.radius[0] * 6.0)
    area = render_coverage(one, width=40, height=40).sum()
    np.testing.assert_allclose(area, np.linalg.det(expected) * math.pi * 36, rtol=0, atol=1e-10)
    rigid = simulate_from_options(**SMALL, field="affine", field_params={"exx": 0.05}, seed=3)
    assert rigid.deformed_speckles.shape is None


@pytest.mark.parametrize(("options", "match"), [
    ({"width": 0}, "width"), ({"width": -5}, "width"), ({"seed": -1}, "seed"),
    ({"speckle_size": 0.2, "speckle_spacing": 0.05}, "more than 2 times"), ({"speckle_spacing": 0.001}, "1 px"),
    ({"speckle_motion": "melt"}, "speckle-motion"), ({"bit_depth": 12}, "bit-depth"),
    ({"background": 1.5}, "background"), ({"contrast": 0}, "contrast"), ({"noise_sigma": -1}, "noise"),
    ({"field": "cantilever", "field_params": {"nu": "x"}}, "number"),
])
def test_bad_options_raise_parameter_error(options, match):
    base = dict(SMALL)
    base.update(options)
    with pytest.raises(ParameterError, match=match):
        simulate_from_options(**base)


def test_sample_data_is_what_its_readme_command_makes():
    from pathlib import Path

    from dicpipe.io.images import read_image

    folder = Path(__file__).resolve().parents[2] / "sample_data"
    if not (folder / "truth.json").exists():
        pytest.skip("sample_data is absent")
    pair = simulate_from_options(width=256, field="cantilever", speckle_size=0.02, speckle_spacing=0.02, blur_sigma=0.8,
                         seed=1)
    sidecar = read_sidecar(folder / "truth.json")
    assert sidecar["field"] == json.loads(json.dumps(pair.sidecar["field"]))
    # The camera block names the blur method and its oversampling (continuous, f = 8 at sigma 0.8).
    assert sidecar["camera"] == json.loads(json.dumps(pair.sidecar["camera"]))
    assert sidecar["camera"]["blur_method"] == "continuous" and sidecar["camera"]["blur_oversample"] == 8
    for name, image in (("reference.tif", pair.reference), ("deformed.tif", pair.deformed)):
        stored = read_image(folder / name).data
        # Identical on the machine that made them; another libm may round a tie differently.
        assert np.max(np.abs(stored - image)) <= 1
