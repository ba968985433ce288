"""Sequences and the feature seed on external image sets (../shared/realdata; skipped if absent).

Measured values (this machine, dicpipe defaults unless stated) are in the comments; the
bounds leave a margin. See README, section correlate.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from dicpipe.cli.main import app
from dicpipe.correlate import CorrelateOptions, correlate_pair
from dicpipe.correlate.sequence import correlate_sequence
from dicpipe.io.fieldfiles import load_result
from dicpipe.io.images import read_image

pytestmark = pytest.mark.realdata


def test_sample3_sequence_in_fixed_mode_through_the_command_line(realdata, tmp_path):
    folder = realdata / "dicchallenge1_sample3_translation"
    result = CliRunner().invoke(app, ["correlate", str(folder / "Sample3 Reference.tif"),
                                      str(folder / "Sample3-0*.tif"), "-o", str(tmp_path / "out"),
                                      "--step", "25", "--quiet"])
    assert result.exit_code == 0, result.output
    summary = json.loads((tmp_path / "out" / "sequence.json").read_text())
    assert summary["n_images"] == 11 and summary["n_failed"] == 0
    assert [row["status"] for row in summary["images"]] == ["ok"] * 11
    for k, row in enumerate(summary["images"]):
        assert row["image"].endswith(f"Sample3-{k:03d} X{0.1 * k:.2f} Y{0.1 * k:.2f} N2 C0 R0.tif")
        field = load_result(row["file"])
        assert field.valid.sum() == row["n_valid"] == 361
        # frames 1..10 are offered the previous frames' solution, but the search around zero holds
        # (shifts up to 1 px): its sub-pixel guesses are closer, so the seeds are not used
        assert field.meta["initial_guess_strategy"] == "search"
        assert field.meta["sequence"]["seeded_from_previous"] == (k > 0) and not field.meta["sequence"]["seed_used"]
        # measured |mean error| <= 0.0029 px over the 11 frames (u and v)
        np.testing.assert_allclose([np.nanmean(field.u), np.nanmean(field.v)], 0.1 * k, rtol=0, atol=0.005)


def rotation_truth(x, y):
    angle = np.deg2rad(190.0)  # SOURCE.md: 190 degrees in y-down coordinates about (256, 256)
    c, s = np.cos(angle), np.sin(angle)
    return 256 + c * (x - 256) - s * (y - 256) - x, 256 + s * (x - 256) + c * (y - 256) - y, c - 1, s


@pytest.mark.parametrize("initial_guess", ["features", "auto"])
def test_opencorr_170_degree_rotation_with_the_feature_seed(realdata, initial_guess):
    folder = realdata / "opencorr_rotation_170deg"
    reference = read_image(folder / "rotation_000.tif").data
    deformed = read_image(folder / "rotation_170.tif").data
    # the central 241 x 241 px (the rotated image's black corners stay out), step 20: 121 points
    options = CorrelateOptions(step=20, roi=(136, 136, 377, 377), initial_guess=initial_guess)
    field = correlate_pair(reference, deformed, options)
    # auto: the search around zero and the whole-image seed search fail (the subsets are
    # turned by 170 degrees), so the feature seed takes over
    assert field.meta["initial_guess_strategy"] == "features"
    assert field.meta["features"]["ok"] and field.meta["features"]["n_inliers"] > 100
    assert field.valid.sum() == field.meta["n_measurable"] == 121
    true_u, true_v, dudx, dvdx = rotation_truth(field.x, field.y)
    error = np.hypot(field.u - true_u, field.v - true_v)[field.valid]
    # measured (displacements up to 240 px): mean 0.0028 px, max 0.0081 px; dudx within 0.0011
    assert error.mean() < 0.006 and error.max() < 0.02
    np.testing.assert_allclose(field.gradients["dudx"][field.valid], dudx, rtol=0, atol=0.004)
    np.testing.assert_allclose(field.gradients["dvdx"][field.valid], dvdx, rtol=0, atol=0.004)


def plane_fit_strain(field):
    valid = field.valid
    design = np.c_[np.ones(valid.sum()), field.x[valid], field.y[valid]]
    u_coefficients = np.linalg.lstsq(design, field.u[valid], rcond=None)[0]
    v_coefficients = np.linalg.lstsq(design, field.v[valid], rcond=None)[0]
    return u_coefficients[1], v_coefficients[2]


def test_opencorr_30_and_45_percent_tension_in_incremental_mode(realdata):
    folder = realdata / "opencorr_boolean_tension_large_strain"
    reference = read_image(folder / "utn_00.bmp").data
    frames = [lambda name=name: read_image(folder / name).data for name in ("utn_30.bmp", "utn_45.bmp")]
    # the left 1200 columns of the strip (u up to 540 px at 45 %), step 40: 348 measurable points
    options = CorrelateOptions(step=40, roi=(0, 0, 1200, 501))
    results = correlate_sequence(reference, frames, options, reference_mode="incremental")
    assert [r.reference for r in results] == [-1, 0]
    for result, (exx, eyy) in zip(results, [(0.30, -0.090), (0.45, -0.135)]):
        field = result.field
        valid = field.valid
        # measured: 348 and 330 of 348 valid (at 45 % the grid's last row is displaced next to
        # the strip's edge, outside the increment's measured area)
        assert valid.sum() >= 320
        # mean strain from the gradients: measured |error| <= 6.7e-5 (45 %: exx -6.4e-5, eyy -1.9e-5)
        np.testing.assert_allclose([np.mean(field.gradients["dudx"][valid]), np.mean(field.gradients["dvdy"][valid])],
                                   [exx, eyy], rtol=0, atol=1e-3)
        # plane fit of u, v over the valid points: measured |error| <= 3.4e-6
        np.testing.assert_allclose(plane_fit_strain(field), [exx, eyy], rtol=0, atol=1e-3)
        error = np.hypot(field.u - exx * field.x, field.v - eyy * (field.y - 250))[valid]
        # measured max |u error| 0.020 / 0.039 px, |v error| 0.011 / 0.027 px (30 % / 45 %, accumulated)
        assert error.max() < 0.08


def test_sample5_brightness_and_contrast_change_gives_the_same_result(realdata):
    folder = realdata / "dicchallenge1_sample5_contrast"
    reference = read_image(folder / "Sample5 Reference.tif").data
    options = CorrelateOptions(step=25)
    for name, shift in (("Sample5-000 X0.00 Y0.00 N2 C75 R10.tif", 0.0),
                        ("Sample5-001 X0.10 Y0.10 N2 C100 R20.tif", 0.1)):
        deformed = read_image(folder / name).data
        # the same image with its brightness and contrast mapped back to the reference's
        # (grey-level mean and standard deviation), in floating point
        restored = (deformed - deformed.mean()) / deformed.std() * reference.std() + reference.mean()
        changed = correlate_pair(reference, deformed, options)
        unchanged = correlate_pair(reference, restored.astype(np.float32), options)
        assert changed.valid.sum() == unchanged.valid.sum() == 361
        # ZNSSD is invariant to a change of gain and offset: measured max difference 1.9e-6 px
        np.testing.assert_allclose(changed.u, unchanged.u, rtol=0, atol=1e-4)
        np.testing.assert_allclose(changed.v, unchanged.v, rtol=0, atol=1e-4)
        # against the truth: measured |mean error| <= 0.0002 (frame 000), 0.0016 px (frame 001)
        np.testing.assert_allclose([np.nanmean(changed.u), np.nanmean(changed.v)], shift, rtol=0, atol=0.005)
