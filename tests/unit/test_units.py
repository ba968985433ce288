"""Lengths with units, scale records, dicpipe calibrate and correlate --scale / --pixel-size."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dicpipe.errors import InputFileError, ParameterError
from dicpipe.units import (convert, parse_length, read_scale, resolve_scale, scale_from_pixel_size,
                           scale_from_points, scale_of)
from tests._cli import invoke, one_sentence
from tests.conftest import SAMPLE_DATA


@pytest.mark.parametrize("text, expected", [("50mm", (50.0, "mm")), ("0.0125 mm", (0.0125, "mm")),
                                            ("12.5um", (12.5, "um")), ("12.5 µm", (12.5, "um")),
                                            ("2in", (2.0, "in")), ("1.5e-3m", (1.5e-3, "m"))])
def test_parse_length(text, expected):
    assert parse_length(text) == expected


@pytest.mark.parametrize("text, fragment", [("50", "has no unit"), ("50 furlong", "unknown unit"),
                                            ("-3mm", "positive"), ("0mm", "positive"), ("mm", "number with a unit"),
                                            ("inf mm", "number with a unit")])
def test_parse_length_refuses(text, fragment):
    with pytest.raises(ParameterError, match=fragment):
        parse_length(text, "--distance")


def test_convert_and_scales():
    assert convert(1.0, "in", "mm") == pytest.approx(25.4, rel=1e-15)
    assert convert(1000.0, "um", "mm") == pytest.approx(1.0, rel=1e-15)
    scale = scale_from_points((10, 20, 10 + 300, 20 + 400), "25mm")  # 500 px apart
    assert scale["pixel_size"] == pytest.approx(0.05, rel=1e-14) and scale["unit"] == "mm"
    assert scale["distance_px"] == pytest.approx(500.0)
    assert scale_from_pixel_size("12.5um")["pixel_size"] == 12.5
    with pytest.raises(ParameterError, match="less than one pixel"):
        scale_from_points((5, 5, 5.2, 5), "1mm")
    with pytest.raises(ParameterError, match="not both"):
        resolve_scale("a.json", "1mm")
    assert resolve_scale(None, None) is None
    meta = {"scale": scale_from_pixel_size("0.1mm")}
    assert scale_of(meta)["pixel_size"] == 0.1
    assert scale_of(meta, scale_from_pixel_size("2um"))["unit"] == "um"  # a command's --scale wins
    assert scale_of({"source": meta})["pixel_size"] == 0.1  # a strain file's meta keeps it in source


def test_read_scale_refuses_what_is_not_a_scale(tmp_path):
    with pytest.raises(InputFileError, match="does not exist"):
        read_scale(tmp_path / "none.json")
    (tmp_path / "bad.json").write_text("{nope")
    with pytest.raises(InputFileError, match="not JSON"):
        read_scale(tmp_path / "bad.json")
    (tmp_path / "neg.json").write_text(json.dumps({"pixel_size": -1, "unit": "mm"}))
    with pytest.raises(InputFileError, match="positive pixel_size"):
        read_scale(tmp_path / "neg.json")
    (tmp_path / "unit.json").write_text(json.dumps({"pixel_size": 1, "unit": "ft"}))
    with pytest.raises(InputFileError, match="unit 'ft'"):
        read_scale(tmp_path / "unit.json")


@pytest.fixture
def speckle_image(tmp_path):
    import cv2

    rng = np.random.default_rng(3)
    image = cv2.GaussianBlur((rng.random((120, 160)) * 255).astype(np.uint8), (0, 0), 1.5)
    path = tmp_path / "ref.png"
    cv2.imwrite(str(path), image)
    return path


def test_calibrate_writes_the_scale_and_a_picture(tmp_path, speckle_image):
    out, picture = tmp_path / "scale.json", tmp_path / "marks.png"
    res = invoke("calibrate", speckle_image, "--points", "10,20,130,70", "--distance", "6.5mm", "-o", out,
                 "--plot", picture)
    assert res.exit_code == 0, res.output
    scale = json.loads(out.read_text())
    assert scale["pixel_size"] == pytest.approx(6.5 / 130.0, rel=1e-14)  # 120 x 50 px: 130 px apart
    assert scale["unit"] == "mm" and scale["image_size"] == [160, 120] and len(scale["reference"]["sha256"]) == 64
    assert read_scale(out) == scale
    import cv2

    drawn = cv2.imread(str(picture))
    strip = drawn.shape[0] - 120  # the scale written on a strip above the image
    assert drawn.shape[1:] == (160, 3) and strip > 0
    b, g, r = (int(c) for c in drawn[strip + 45, 70])
    assert r > 150 and b < 80 and g < 80  # the red line between the marks
    res = invoke("calibrate", speckle_image, "--pixel-size", "12um", "-o", tmp_path / "s2.json")
    assert res.exit_code == 0 and json.loads((tmp_path / "s2.json").read_text())["unit"] == "um"


@pytest.mark.parametrize("args, fragment", [
    (["--points", "10,20,130,70"], "--distance"),
    (["--points", "10,20,130", "--distance", "5mm"], "4 numbers"),
    (["--points", "10,20,500,70", "--distance", "5mm"], "outside the image"),
    (["--points", "10,20,130,70", "--distance", "5"], "has no unit"),
    (["--pixel-size", "1mm", "--points", "1,2,3,4"], "not both"),
])
def test_calibrate_bad_input_is_one_sentence(tmp_path, speckle_image, args, fragment):
    out = tmp_path / "scale.json"
    one_sentence(invoke("calibrate", speckle_image, *args, "-o", out), fragment)
    assert not out.exists()


def test_correlate_records_the_scale_in_meta(tmp_path):
    from dicpipe.io.fieldfiles import load_result

    sample = SAMPLE_DATA
    out = tmp_path / "r.npz"
    res = invoke("correlate", sample / "reference.tif", sample / "deformed.tif", "-o", out, "--step", "40",
                 "--pixel-size", "0.02mm", "-q")
    assert res.exit_code == 0, res.output
    scale = load_result(out).meta["scale"]
    assert scale["pixel_size"] == 0.02 and scale["unit"] == "mm" and "given" in scale["how"]
    one_sentence(invoke("correlate", sample / "reference.tif", sample / "deformed.tif", "-o", tmp_path / "x.npz",
                        "--pixel-size", "3"), "has no unit")


def test_export_and_score_give_lengths_in_the_unit_beside_pixels(tmp_path):
    import csv

    from dicpipe.export import export_columns
    from dicpipe.io.fieldfiles import load_result

    result = tmp_path / "r.npz"
    assert invoke("correlate", SAMPLE_DATA / "reference.tif", SAMPLE_DATA / "deformed.tif", "-o", result,
                  "--step", "40", "-q").exit_code == 0
    field = load_result(result)
    assert "u_mm" not in export_columns(field)  # no scale: pixels only
    out = tmp_path / "r.csv"
    res = invoke("export", result, "-o", out, "--pixel-size", "0.5mm", "-q")
    assert res.exit_code == 0, res.output
    rows = list(csv.DictReader(out.open()))
    ok = [row for row in rows if row["valid"] == "1"]
    assert {"x_mm", "y_mm", "u_mm", "v_mm"} <= set(rows[0])
    assert float(ok[0]["u_mm"]) == pytest.approx(0.5 * float(ok[0]["u"]), rel=1e-14)
    assert float(rows[3]["x_mm"]) == pytest.approx(0.5 * float(rows[3]["x"]), rel=1e-14)
    report_path = tmp_path / "score.json"
    res = invoke("score", result, "--truth", SAMPLE_DATA / "truth.json", "-o", report_path, "--pixel-size", "20um",
                 "-q")
    assert res.exit_code == 0, res.output
    report = json.loads(report_path.read_text())
    assert report["in_unit"]["unit"] == "um"
    assert report["in_unit"]["displacement"]["e2e"]["rms"] == pytest.approx(20 * report["displacement"]["e2e"]["rms"])
    res = invoke("score", result, "--truth", "none", "--json", "--pixel-size", "2mm", "-q")
    report = json.loads(res.stdout)
    assert report["in_unit"]["fields"]["v"]["mean"] == pytest.approx(2 * report["fields"]["v"]["mean"])
