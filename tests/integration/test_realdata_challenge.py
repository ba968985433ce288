"""DIC Challenge 2.0 Star metrics on the real Star images (spatial resolution, noise floor, MEI).

Uses ../shared/realdata through the ``realdata`` fixture (skipped in a fresh clone). Each case
correlates a band of rows around the centre row (ROI 0,190,2000,311: rows 200-300 of points),
Extended DIC with dicpipe's defaults, subset 21, step 5, as examples/real_data.sh does; about
1.5 s per correlation here. Measured values are in the comments.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from dicpipe.cli.main import app
from dicpipe.correlate.pipeline import CorrelateOptions, correlate_pair
from dicpipe.io.fieldfiles import save_result
from dicpipe.io.images import read_image
from dicpipe.score.challenge import parse_challenge, star_challenge

pytestmark = pytest.mark.realdata
BAND = (0, 190, 2000, 311)
runner = CliRunner()


def correlate(folder, reference, deformed, *, subset_size=21, shape_function="auto"):
    ref = read_image(folder / reference)
    de = read_image(folder / deformed)
    return correlate_pair(ref.data, de.data, CorrelateOptions(subset_size=subset_size, step=5, roi=BAND,
                                                              shape_function=shape_function))


def _star1_curve(realdata, shape_function):
    folder = realdata / "dicchallenge2_star1_disp_nonoise"
    field = correlate(folder, "DIC_Challenge_Wave_Reference_NoiseFree.tif", "DIC_Challenge_Wave_Deformed_NoiseFree.tif",
                      shape_function=shape_function)
    _, star = parse_challenge("star-displacement", image_width=2000)
    block = star_challenge(field, star)
    ratios = np.array([np.nan if r is None else r for r in block["curve"]["ratio"]])
    return block, ratios, np.array(block["curve"]["period"])


def test_star1_noise_free_resolution_close_to_a_box_of_the_subset(realdata):
    block, ratios, periods = _star1_curve(realdata, "affine")
    # measured: 84.9 px (a moving average of 21 px would give 83.8 px); amplitude ratio 0.96 at p > 140 px
    np.testing.assert_allclose(block["spatial_resolution_px"], 84.9, rtol=0, atol=2.0)
    assert np.nanmin(ratios[periods > 140]) > 0.95
    assert np.nanmax(np.abs(ratios[periods < 20])) < 0.5  # periods below the subset are not resolved


def test_star1_the_default_auto_shape_function_halves_the_resolution_length(realdata):
    block, ratios, periods = _star1_curve(realdata, "auto")
    # measured: 46.0 px against the affine subset's 84.9 (4465 of 8316 points quadratic); amplitude
    # ratio at least 0.970 for p > 60 px (affine: 0.81)
    np.testing.assert_allclose(block["spatial_resolution_px"], 46.0, rtol=0, atol=2.0)
    assert np.nanmin(ratios[periods > 60]) > 0.95
    assert np.nanmax(np.abs(ratios[periods < 20])) < 0.5


def test_star2_noise_floor_pair_and_mei_through_the_command_line(realdata, tmp_path):
    folder = realdata / "dicchallenge2_star2_disp_noisy"
    star = correlate(folder, "DIC_Challenge_Wave_Reference_Noisy.tif", "DIC_Challenge_Wave_Deformed_Noisy.tif")
    noise = correlate(folder, "DIC_Challenge_Wave_Reference_Noisy.tif", "DIC_Challenge_Wave_Noisy2.tif")
    star.meta["image_shape"] = noise.meta["image_shape"] = [501, 2000]
    save_result(tmp_path / "star.npz", star)
    save_result(tmp_path / "noise.npz", noise)
    res = runner.invoke(app, ["score", str(tmp_path / "star.npz"), "--truth",
                              "expression:u=0,v=0.5*cos(2*pi*(y-250)/(10+0.07*x))", "--challenge",
                              "star-displacement", "--noise-floor", str(tmp_path / "noise.npz"), "--json", "-q"])
    assert res.exit_code == 0, res.output
    block = json.loads(res.stdout)["challenge"]
    # measured (the default auto shape function): spatial resolution 44.1 px (affine: 89.7), noise floor
    # (std of v on the static pair, where no point takes the quadratic) 0.00741 px (u: 0.00750 px, bias
    # of v -2e-6 px), MEI 0.33 px^2 (affine 0.664); the residual estimate without the pair: 0.00649 px
    np.testing.assert_allclose(block["spatial_resolution_px"], 44.1, rtol=0, atol=4.0)
    np.testing.assert_allclose(block["noise_floor"], 0.00741, rtol=0, atol=0.0015)
    assert block["mei"] == pytest.approx(block["noise_floor"] * block["spatial_resolution_px"], rel=1e-9)
    assert "noise-floor pair" in block["noise_floor_source"]


def test_star3_strain_resolution_from_raw_gradients(realdata):
    folder = realdata / "dicchallenge2_star3_strain_nonoise"
    field = correlate(folder, "DIC_Challenge_Wave_Reference_Strain.tif", "DIC_Challenge_Wave_Deformed_Strain.tif")
    _, star = parse_challenge("star-strain", image_width=2000)
    block = star_challenge(field, star)
    # measured: dv/dy of the raw Extended DIC gradients, spatial resolution 64.8 px (ratio 0.93 at
    # p = 80 px, 0.97 at 141 px), residual "noise floor" 0.00079 (model error: no noise), MEI 3.32 px^2
    assert block["quantity"].startswith("dv/dy")
    np.testing.assert_allclose(block["spatial_resolution_px"], 64.8, rtol=0, atol=4.0)
    assert block["mei"] == pytest.approx(block["noise_floor"] * block["spatial_resolution_px"] ** 2, rel=1e-9)
