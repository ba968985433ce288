"""Scoring dicpipe's own measurements of external image sets with published ground truth.

Uses ../shared/realdata through the ``realdata`` fixture (skipped in a fresh clone).
Each case correlates a central window of the images (Extended DIC, subset 21 px,
step 10 px) and scores it with the truth as a user would give it.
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
from dicpipe.errors import SidecarError
from dicpipe.score import read_truth, score_field

pytestmark = pytest.mark.realdata


def correlate(folder, reference, deformed, roi):
    ref = read_image(folder / reference)
    de = read_image(folder / deformed)
    field = correlate_pair(ref.data, de.data, CorrelateOptions(subset_size=21, step=10, roi=roi))
    field.meta["inputs"] = {"reference": {"path": str(folder / reference)},
                            "deformed": {"path": str(folder / deformed)}}
    return field, ref, de


def test_sample3_translation_by_description_and_by_table(realdata, tmp_path):
    folder = realdata / "dicchallenge1_sample3_translation"
    field, ref, de = correlate(folder, "Sample3 Reference.tif", "Sample3-005 X0.50 Y0.50 N2 C0 R0.tif",
                               (150, 150, 360, 360))
    path = tmp_path / "r.npz"
    save_result(path, field)
    runner = CliRunner()
    reports = []
    for truth in ("translation:u=0.5,v=0.5", f"table:{folder / 'ground_truth.csv'}"):
        res = runner.invoke(app, ["score", str(path), "--truth", truth, "--json", "-q"])
        assert res.exit_code == 0, res.output
        reports.append(json.loads(res.stdout))
    by_description, by_table = reports
    assert by_table["truth"]["kind"] == "file-table"
    assert by_description["displacement"] == by_table["displacement"]
    # measured (400 points): e2e mean 0.0077 px, u/v mae 0.0049 px, |bias| < 0.001 px
    assert by_table["n_scored"] > 300
    assert by_table["displacement"]["e2e"]["mean"] < 0.015
    assert abs(by_table["displacement"]["u"]["bias"]) < 0.003
    assert abs(by_table["displacement"]["v"]["bias"]) < 0.003
    # images found through the result's meta: the noise bound is computed and estimated (N2 noise)
    noise = by_table["noise"]
    assert noise["sigma_source"].startswith("estimated")
    # measured: sigma 1.18 grey levels from the registered pair (the zero-shift frame gives 1.08),
    # predicted std 0.0059 px, measured / predicted 1.02 (u) and 1.07 (v)
    assert "registered pair" in noise["sigma_source"]
    assert 0.9 < noise["sigma"] < 1.5
    assert 0.7 < noise["ratio_u"] < 1.5 and 0.7 < noise["ratio_v"] < 1.5


def test_dice_integer_shift_table(realdata):
    folder = realdata / "dice_integer_pixel_shift"
    field, ref, de = correlate(folder, "ref.tif", "def_5.tif", (150, 150, 360, 360))
    truth = read_truth(f"table:{folder / 'ground_truth.csv'}", result_meta=field.meta)
    assert "5" in truth.description
    report = score_field(field, truth)
    # measured: e2e mean 7e-6 px, max 6e-5 px (the images are whole-pixel shifts)
    assert report["displacement"]["e2e"]["mean"] < 1e-3
    assert report["displacement"]["e2e"]["max"] < 1e-2


def test_sample14_sine_table_picks_the_load_step_column(realdata):
    folder = realdata / "dicchallenge1_sample14_sine_sweep"
    field, ref, de = correlate(folder, "Sample14 Reference.tif", "Sample14 L5 Amp0.1b.tif", (1500, 220, 1900, 370))
    truth = read_truth(f"table:{folder / 'ground_truth_u_vs_x.csv'}", result_meta=field.meta)
    assert truth.info["columns"] == ["u_L5_px", "exx_L5_microstrain"]
    assert truth.has_gradients
    report = score_field(field, truth)
    # measured (ROI 1400..2000): u mae 0.019 px, std 0.024 px (noise-limited, amplitude 0.1 px)
    assert report["displacement"]["u"]["mae"] < 0.03
    assert abs(report["displacement"]["u"]["bias"]) < 0.01
    assert "gradients" in report["strain"]
    # the score must beat a measurement of zero everywhere (the table's amplitude is 0.1 px)
    zero = field.u.copy()
    field.u = np.where(field.valid, 0.0, np.nan)
    assert score_field(field, truth)["displacement"]["u"]["mae"] > 2 * report["displacement"]["u"]["mae"]
    field.u = zero


def test_sample15_lagrangian_v_of_y_table(realdata):
    folder = realdata / "dicchallenge1_sample15_vertical_steps"
    field, ref, de = correlate(folder, "Reference.tif", "P200_K200_N2.tif", (960, 60, 1040, 940))
    lagrangian = read_truth(f"table:{folder / 'ground_truth_v_vs_y_lagrangian.csv'}", result_meta=field.meta)
    assert lagrangian.info["columns"] == ["v_K200_px"]
    assert not lagrangian.has_gradients
    report = score_field(field, lagrangian)
    assert report["strain"] == {}
    assert any("gives no gradients" in note for note in report["notes"])
    # measured: v mae 0.018 px, std 0.027 px (516 points; the steps are sharp), u mae 0.013 px
    assert report["n_scored"] > 400
    assert report["displacement"]["v"]["mae"] < 0.035
    with pytest.raises(SidecarError, match="Eulerian"):
        read_truth(f"table:{folder / 'ground_truth_v_vs_y_eulerian.csv'}", result_meta=field.meta)


def test_star3_strain_with_an_expression_truth(realdata):
    folder = realdata / "dicchallenge2_star3_strain_nonoise"
    field, ref, de = correlate(folder, "DIC_Challenge_Wave_Reference_Strain.tif",
                               "DIC_Challenge_Wave_Deformed_Strain.tif", (1700, 100, 1990, 400))
    # the Star's truth (SOURCE.md), evaluated analytically with its exact dv/dy
    truth = read_truth("expression:u=0,v=(0.05*(10+0.07*x)/(2*pi))*sin(2*pi*(y-250)/(10+0.07*x))",
                       image_size=(2000, 501))
    report = score_field(field, truth)
    # measured (756 points, periods 129-149 px, amplitude about 1.1 px): v mae 0.025 px; raw Extended DIC
    # gradients eyy mae 943 microstrain against a peak of 50 000 (subset attenuation)
    assert report["n_scored"] > 600
    assert report["displacement"]["v"]["mae"] < 0.05
    assert report["strain"]["gradients"]["eyy"]["mae_microstrain"] < 2000
    field.v = np.where(field.valid, 0.0, np.nan)
    # measured: 0.70 px for a measurement of zero
    assert score_field(field, truth)["displacement"]["v"]["mae"] > 0.5
