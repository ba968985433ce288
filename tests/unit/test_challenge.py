"""DIC Challenge metrics: star amplitude curve, spatial resolution, noise floor, MEI, CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.optimize import brentq
from typer.testing import CliRunner

from dicpipe.cli.main import app
from dicpipe.errors import ParameterError
from dicpipe.fields import DisplacementField, StrainField
from dicpipe.io.fieldfiles import save_result
from dicpipe.drawing.star_curve import render_star_curve
from dicpipe.score.challenge import (StarSpec, noise_floor_block, parse_challenge, score_challenge,
                                     spatial_resolution, star_amplitude_curve, star_challenge)

runner = CliRunner()
STAR = StarSpec(kind="displacement", amplitude=0.5, period_offset=10.0, period_slope=0.07)


def box_factor(period, width):
    """Gain of a moving average of ``width`` samples (spacing 1 px) on a cosine of ``period`` px."""
    return np.sin(np.pi * width / period) / (width * np.sin(np.pi / period))


def star_grid(step_x=5, rows=np.arange(230.0, 271.0, 1.0)):
    y, x = np.meshgrid(rows, np.arange(0.0, 2000.0, step_x), indexing="ij")
    return x, y


def moving_average_of_truth(star, x, y, width):
    """The truth averaged over ``width`` samples along y: a field with known attenuation."""
    half = width // 2
    offsets = np.arange(-half, half + 1, dtype=float)
    return np.mean([star.truth(x, y + k) for k in offsets], axis=0)


def make_field(x, y, v, *, u=None, valid=None, gradients=None, width=2000, height=501):
    valid = np.isfinite(v) if valid is None else valid
    return DisplacementField(
        x=x, y=y, u=np.zeros_like(v) if u is None else u, v=v, valid=valid,
        status=np.where(valid, 0, 7).astype(np.int8), zncc=np.ones(x.shape), iterations=np.zeros(x.shape, np.int16),
        gradients=gradients, meta={"method": "extended", "options": {"subset_size": 21, "step": 5},
                                   "image_shape": [height, width]})


@pytest.mark.parametrize("width", [11, 21, 31])
def test_moving_average_star_gives_the_closed_form_resolution(width):
    x, y = star_grid()
    measured = moving_average_of_truth(STAR, x, y, width)
    curve = star_amplitude_curve(x, y, measured, np.ones(x.shape, bool), STAR)
    # where the fit has a point on the centre row, the amplitude is the box gain exactly
    np.testing.assert_allclose(curve["ratio"], box_factor(curve["period"], width), rtol=0, atol=1e-12)
    expected = brentq(lambda p: box_factor(p, width) - 0.9, width * 1.5, 400.0)  # 43.75, 83.77, 123.74 px
    resolution = spatial_resolution(curve["period"], curve["ratio"])
    # linear interpolation between columns 0.35 px of period apart: measured error 1.0e-3, 3.6e-4, 5.6e-5 px
    np.testing.assert_allclose(resolution, expected, rtol=0, atol=2e-3)


def test_resolution_edge_cases_and_interpolation():
    period = np.array([10.0, 20.0, 30.0, 40.0])
    assert spatial_resolution(period, np.array([0.5, 0.8, 1.0, 1.0])) == pytest.approx(25.0, abs=1e-12)
    assert spatial_resolution(period, np.array([0.95, 0.97, 0.99, 1.0])) is None  # never below
    assert spatial_resolution(period, np.array([0.5, 0.6, 0.7, 0.8])) is None  # below at the largest
    # first crossing from large periods: the dip at 30 counts, the one at 10 is not reached
    assert spatial_resolution(period, np.array([0.5, 0.95, 0.85, 0.95])) == pytest.approx(35.0, abs=1e-12)
    assert spatial_resolution(period, np.array([np.nan, 0.8, np.nan, 1.0])) == pytest.approx(
        40.0 - 20.0 * 0.1 / 0.2, abs=1e-12)


def test_star_challenge_with_noise_pair_gives_noise_floor_and_mei():
    x, y = star_grid(step_x=10, rows=np.arange(200.0, 301.0, 5.0))
    v = moving_average_of_truth(STAR, x, y, 21)
    rng = np.random.default_rng(3)
    noise_v = rng.normal(0.0, 0.01, x.shape)
    noise_u = rng.normal(0.002, 0.02, x.shape)
    noise = make_field(x, y, noise_v, u=noise_u)
    block = star_challenge(make_field(x, y, v), STAR, noise_result=noise)
    expected = brentq(lambda p: box_factor(p, 21) - 0.9, 30.0, 400.0)
    # grid rows every 5 px, one on the centre row: the fit still recovers the box gain; column step 0.7 px
    # of period: measured error 2.0e-3 px
    np.testing.assert_allclose(block["spatial_resolution_px"], expected, rtol=0, atol=5e-3)
    assert block["noise_floor"] == pytest.approx(float(np.std(noise_v, ddof=1)), abs=1e-15)
    assert block["noise_floor_u"] == pytest.approx(float(np.std(noise_u, ddof=1)), abs=1e-15)
    assert block["mei"] == pytest.approx(block["noise_floor"] * block["spatial_resolution_px"], rel=1e-12)
    assert "noise-floor pair" in block["noise_floor_source"]
    assert len(block["curve"]["period"]) == x.shape[1] and block["curve"]["n_points"][0] >= 1
    json.dumps(block, allow_nan=False)


def test_star_noise_floor_from_residual_without_pair():
    x, y = star_grid(step_x=10, rows=np.arange(200.0, 301.0, 1.0))
    rng = np.random.default_rng(5)
    v = STAR.truth(x, y) + rng.normal(0.0, 0.004, x.shape)
    block = star_challenge(make_field(x, y, v), STAR)
    # residual std over columns with p >= 0.8 p_max, corrected for one fitted amplitude per column;
    # measured 0.00395 for a true std 0.004
    np.testing.assert_allclose(block["noise_floor"], 0.004, rtol=0, atol=2.5e-4)
    assert block["spatial_resolution_px"] is None
    assert any("never falls below" in note for note in block["notes"])


def test_strain_star_uses_strain_field_and_squares_the_resolution():
    star = StarSpec(kind="strain", amplitude=0.05, period_offset=10.0, period_slope=0.0725)
    x, y = star_grid(step_x=10, rows=np.arange(220.0, 281.0, 1.0))
    eyy = moving_average_of_truth(star, x, y, 31)
    rng = np.random.default_rng(7)
    eyy_noisy = eyy + rng.normal(0.0, 1e-4, x.shape)
    valid = np.ones(x.shape, bool)
    strain = StrainField(x=x, y=y, exx=np.zeros_like(eyy), eyy=eyy_noisy, gxy=np.zeros_like(eyy), valid=valid,
                         meta={"method": "gradients", "window": None})
    block = star_challenge(make_field(x, y, np.zeros_like(eyy), width=4000), star, strain=strain)
    expected = brentq(lambda p: box_factor(p, 31) - 0.9, 50.0, 400.0)  # 123.74 px
    # noise 1e-4 on a 0.05 amplitude, 61 rows: measured SR error 0.27 px
    np.testing.assert_allclose(block["spatial_resolution_px"], expected, rtol=0, atol=1.5)
    assert block["mei"] == pytest.approx(block["noise_floor"] * block["spatial_resolution_px"] ** 2, rel=1e-12)
    assert block["quantity"].startswith("eyy")


def test_strain_star_without_dvdy_is_one_sentence():
    x, y = star_grid(step_x=50)
    star = StarSpec(kind="strain", amplitude=0.05)
    with pytest.raises(ParameterError, match="needs dv/dy"):
        star_challenge(make_field(x, y, np.zeros(x.shape)), star)


def test_no_point_near_the_centre_row_is_an_error():
    x, y = star_grid(step_x=50, rows=np.arange(0.0, 100.0, 5.0))
    with pytest.raises(ParameterError, match="centre row"):
        star_challenge(make_field(x, y, np.zeros(x.shape)), STAR)


def test_parse_challenge():
    name, star = parse_challenge("star-displacement", image_width=4000)
    assert name == "star-displacement" and (star.period_offset, star.period_slope, star.amplitude) == (10, 0.0725, 0.5)
    name, star = parse_challenge("star-strain,p0=12,slope=0.1,smooth=3", image_width=None)
    assert (star.kind, star.period_offset, star.period_slope, star.smooth, star.amplitude) == (
        "strain", 12, 0.1, 3, 0.05)
    assert parse_challenge("noise-floor") == ("noise-floor", None)
    for bad, fragment in [("star", "Unknown --challenge"), ("star-displacement,foo=1", "Bad --challenge setting"),
                          ("star-displacement,p0=x,slope=1", "not a number"), ("noise-floor,p0=1", "no settings"),
                          ("star-strain,smooth=1.5,p0=1,slope=1", "whole number")]:
        with pytest.raises(ParameterError, match=fragment):
            parse_challenge(bad, image_width=2000)
    with pytest.raises(ParameterError, match="period law"):
        parse_challenge("star-displacement", image_width=1234)


def test_noise_floor_block():
    rng = np.random.default_rng(11)
    eu = rng.normal(0.01, 0.02, 500)
    ev = rng.normal(-0.005, 0.03, 500)
    block = noise_floor_block(eu, ev)
    assert block["bias_u"] == pytest.approx(eu.mean(), abs=1e-15)
    assert block["noise_floor_v"] == pytest.approx(ev.std(ddof=1), abs=1e-15)
    assert block["noise_floor"] == pytest.approx(np.sqrt((eu.std(ddof=1) ** 2 + ev.std(ddof=1) ** 2) / 2), abs=1e-15)


def test_render_star_curve_draws_truth_measurement_and_resolution():
    x, y = star_grid(step_x=10)
    block = star_challenge(make_field(x, y, moving_average_of_truth(STAR, x, y, 21)), STAR)
    picture = render_star_curve(block)
    assert picture.shape == (520, 900, 3) and picture.dtype == np.uint8
    blue, green, red = (picture[..., 0].astype(int), picture[..., 1].astype(int), picture[..., 2].astype(int))
    assert np.sum((green > 140) & (red < 80) & (blue < 80)) > 500  # the truth line
    assert np.sum((blue > 150) & (red < 80)) > 500  # the measured curve
    assert np.sum((red > 180) & (blue < 60) & (green < 60)) > 100  # the resolution marker


def test_score_challenge_noise_floor_needs_truth_and_no_pair():
    x, y = star_grid(step_x=50)
    field = make_field(x, y, np.zeros(x.shape))
    with pytest.raises(ParameterError, match="needs a --truth"):
        score_challenge("noise-floor", field)
    with pytest.raises(ParameterError, match="goes with --challenge star"):
        score_challenge("noise-floor", field, noise_result=field)


# --------------------------------------------------------------------------- command line


def test_cli_star_challenge_report_and_curve_map(tmp_path):
    x, y = star_grid(step_x=10, rows=np.arange(220.0, 281.0, 5.0))
    save_result(tmp_path / "star.npz", make_field(x, y, moving_average_of_truth(STAR, x, y, 21)))
    rng = np.random.default_rng(1)
    save_result(tmp_path / "noise.npz", make_field(x, y, rng.normal(0, 0.01, x.shape)))
    truth = "expression:u=0,v=0.5*cos(2*pi*(y-250)/(10+0.07*x))"
    res = runner.invoke(app, ["score", str(tmp_path / "star.npz"), "--truth", truth, "--challenge",
                              "star-displacement", "--noise-floor", str(tmp_path / "noise.npz"),
                              "-o", str(tmp_path / "r.json"), "--maps", str(tmp_path / "maps")])
    assert res.exit_code == 0, res.output
    report = json.loads((tmp_path / "r.json").read_text())
    challenge = report["challenge"]
    assert challenge["spatial_resolution_px"] == pytest.approx(83.77, abs=0.01)  # closed form 83.772, measured 83.774
    assert challenge["mei"] == pytest.approx(challenge["noise_floor"] * challenge["spatial_resolution_px"])
    assert challenge["noise_floor_result"]["path"].endswith("noise.npz")
    assert (tmp_path / "maps" / "challenge_star.png").is_file()
    assert "spatial resolution" in res.output


def test_cli_truth_none_writes_field_maps_and_statistics(tmp_path):
    x, y = star_grid(step_x=50, rows=np.arange(200.0, 301.0, 10.0))
    save_result(tmp_path / "r.npz", make_field(x, y, np.full(x.shape, 0.25)))
    res = runner.invoke(app, ["score", str(tmp_path / "r.npz"), "--truth", "none", "--maps", str(tmp_path / "m"),
                              "--json", "-q"])
    assert res.exit_code == 0, res.output
    report = json.loads(res.stdout)
    assert report["truth"] is None and report["fields"]["v"]["mean"] == pytest.approx(0.25)
    assert sorted(p.name for p in (tmp_path / "m").iterdir()) == ["u.png", "v.png"]


def test_cli_challenge_errors_are_one_sentence(tmp_path):
    x, y = star_grid(step_x=50)
    save_result(tmp_path / "r.npz", make_field(x, y, np.zeros(x.shape), width=1234))
    cases = [
        (["--truth", "translation:u=0,v=0", "--challenge", "star-displacement"], "period law"),
        (["--truth", "none", "--challenge", "noise-floor"], "needs a truth"),
        (["--truth", "translation:u=0,v=0", "--noise-floor", str(tmp_path / "r.npz")], "only with --challenge"),
        (["--truth", "none", "--append", str(tmp_path / "rows.csv")], "need a truth"),
    ]
    for args, fragment in cases:
        out = tmp_path / "out.json"
        res = runner.invoke(app, ["score", str(tmp_path / "r.npz"), *args, "-o", str(out), "-q"])
        assert res.exit_code == 2, res.output
        lines = [line for line in res.output.splitlines() if line.strip()]
        assert len(lines) == 1 and lines[0].startswith("Error: ") and fragment in res.output, res.output
        assert not out.exists()


def test_score_challenge_checks_the_truth_against_the_star_law():
    from dicpipe.score.truth import read_truth

    x, y = star_grid(step_x=20, rows=np.arange(230.0, 271.0, 5.0))
    field = make_field(x, y, moving_average_of_truth(STAR, x, y, 21))
    right = read_truth("expression:u=0,v=0.5*cos(2*pi*(y-250)/(10+0.07*x))", image_size=(2000, 501))
    block = score_challenge("star-displacement", field, truth=right)
    assert block["truth_difference"] < 1e-9 and not block["notes"]
    wrong = read_truth("expression:u=0,v=0.5*cos(2*pi*(y-250)/(10+0.0725*x))", image_size=(2000, 501))
    block = score_challenge("star-displacement", field, truth=wrong)
    # measured 0.0515 px (periods 150 vs 155 px at x = 2000, rows 230-270)
    assert block["truth_difference"] > 0.02 and "differs from the star's law" in block["notes"][0]
    strain_truth = read_truth("expression:u=0,v=(0.05*(10+0.07*x)/(2*pi))*sin(2*pi*(y-250)/(10+0.07*x))",
                              image_size=(2000, 501))
    gradients = {k: np.zeros(x.shape) for k in ("dudx", "dudy", "dvdx")}
    gradients["dvdy"] = moving_average_of_truth(StarSpec(kind="strain", amplitude=0.05), x, y, 21)
    strain_field = make_field(x, y, np.zeros(x.shape), gradients=gradients)
    block = score_challenge("star-strain", strain_field, truth=strain_truth)
    # the expression truth's dv/dy against the law: measured 4.5e-17
    assert block["truth_difference"] < 1e-9 and not block["notes"]
