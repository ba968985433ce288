"""The virtual extensometer and the line profile on constructed fields with known displacements."""

from __future__ import annotations

import csv
import io
import json

import numpy as np
import pytest

from dicpipe.errors import InputFileError, ParameterError
from dicpipe.fields import DisplacementField
from dicpipe.gauges import displacement_at, extensometer, gauge_table, grid_values_at, profile, profile_table
from dicpipe.io.fieldfiles import save_result, save_strain
from dicpipe.strain import compute_strain
from tests._cli import invoke, one_sentence


def affine(stretch_x, stretch_y=0.0, *, shift=(3.0, -2.0), step=10.0, shape=(21, 31), invalid=(), scale=None):
    rows, cols = shape
    y, x = np.mgrid[0:rows, 0:cols].astype(np.float64) * step + 5.0
    u = shift[0] + stretch_x * x
    v = shift[1] + stretch_y * y
    valid = np.ones(shape, bool)
    for index in invalid:
        valid[index] = False
    grads = {"dudx": np.full(shape, stretch_x), "dudy": np.zeros(shape), "dvdx": np.zeros(shape),
             "dvdy": np.full(shape, stretch_y)}
    meta = {"subset_size": 21, "step": step}
    if scale:
        meta["scale"] = scale
    return DisplacementField(x=x, y=y, u=np.where(valid, u, np.nan), v=np.where(valid, v, np.nan), valid=valid,
                             status=np.where(valid, 0, 4).astype(np.int8), zncc=np.ones(shape),
                             iterations=np.zeros(shape, np.int16), gradients=grads, meta=meta)


def write_sequence(folder, stretches, **kwargs):
    folder.mkdir()
    rows = []
    for k, stretch in enumerate(stretches):
        path = folder / f"frame_{k + 1}.npz"
        save_result(path, affine(stretch, -0.3 * stretch, **kwargs))
        rows.append({"image": f"frames/frame_{k + 1}.tif", "file": str(path), "status": "ok"})
    (folder / "sequence.json").write_text(json.dumps({"reference": "frames/frame_0.tif", "images": rows}))
    return folder


def test_displacement_at_is_exact_for_an_affine_field_and_uses_the_shape_function_near_holes():
    field = affine(0.02, -0.01, invalid=[(10, 10)])
    x = np.array([12.3, 101.0, 104.0, 250.0])
    y = np.array([17.9, 104.0, 101.0, 33.3])
    u, v = displacement_at(field, x, y)
    # (101, 104) and (104, 101) lie in cells next to the invalid node (105, 105): its neighbours'
    # first-order shape functions give the value, exact for an affine field
    np.testing.assert_allclose(u, 3.0 + 0.02 * x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(v, -2.0 - 0.01 * y, rtol=0, atol=1e-12)


def test_extensometer_reads_the_engineering_strain_of_each_frame(tmp_path):
    stretches = [0.01, 0.1, 0.3, 0.5]
    folder = write_sequence(tmp_path / "out", stretches, scale={"pixel_size": 0.02, "unit": "mm"})
    reading = extensometer(folder, (25.0, 50.0), (285.0, 150.0))
    # along a diagonal gauge the engineering strain is |F d| / |d| - 1 with F = diag(1 + a, 1 - 0.3 a)
    d = np.array([260.0, 100.0])
    expected = [0.0] + [np.hypot((1 + a) * d[0], (1 - 0.3 * a) * d[1]) / np.hypot(*d) - 1 for a in stretches]
    np.testing.assert_allclose(reading.strain, expected, rtol=0, atol=1e-12)
    assert reading.frames == ["frame_0", "frame_1", "frame_2", "frame_3", "frame_4"]
    table = list(csv.DictReader(io.StringIO(gauge_table(reading))))
    assert float(table[3]["strain_percent"]) == pytest.approx(100 * expected[3], abs=1e-9)
    assert float(table[0]["length_mm"]) == pytest.approx(np.hypot(*d) * 0.02)
    assert float(table[2]["u_end_mm"]) == pytest.approx(0.02 * float(table[2]["u_end_px"]), rel=1e-14)
    assert float(table[4]["elongation_mm"]) == pytest.approx((expected[4]) * np.hypot(*d) * 0.02)
    # the folder moved: result files are found next to sequence.json
    moved = tmp_path / "moved"
    folder.rename(moved)
    assert extensometer(moved, (25.0, 50.0), (285.0, 150.0)).strain[-1] == pytest.approx(expected[-1], abs=1e-12)


def test_extensometer_command_writes_table_and_plot(tmp_path):
    folder = write_sequence(tmp_path / "out", [0.02, 0.04])
    out, png = tmp_path / "ext.csv", tmp_path / "ext.png"
    res = invoke("extensometer", folder, "--from", "25,105", "--to", "285,105", "-o", out, "--plot", png,
                 "--pixel-size", "0.05mm")
    assert res.exit_code == 0, res.output
    rows = list(csv.DictReader(out.open()))
    assert [round(float(r["strain"]), 12) for r in rows] == [0.0, 0.02, 0.04]
    assert "length_mm" in rows[0] and float(rows[0]["length_mm"]) == pytest.approx(13.0)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000


@pytest.mark.parametrize("args, fragment", [
    (["--from", "25,105", "--to", "2850,105"], "outside the measured grid"),
    (["--from", "25", "--to", "285,105"], "--from must be 2 numbers"),
    (["--from", "25,105", "--to", "25.5,105"], "less than one pixel"),
    (["--from", "25,105", "--to", "285,105", "--pixel-size", "3"], "has no unit"),
])
def test_extensometer_bad_input_is_one_sentence(tmp_path, args, fragment):
    folder = write_sequence(tmp_path / "out", [0.02])
    out = tmp_path / "ext.csv"
    one_sentence(invoke("extensometer", folder, *args, "-o", out), fragment)
    assert not out.exists()


def test_extensometer_refuses_a_folder_without_summary(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputFileError, match="has no sequence.json"):
        extensometer(tmp_path / "empty", (0, 0), (10, 0))
    one_sentence(invoke("extensometer", tmp_path / "empty", "--from", "0,0", "--to", "10,0", "-o",
                        tmp_path / "e.csv"), "has no sequence.json")


def test_extensometer_marks_an_end_on_an_invalid_region(tmp_path):
    field = affine(0.1, invalid=[(r, c) for r in range(8, 13) for c in range(0, 5)])
    save_result(tmp_path / "one.npz", field)
    reading = extensometer(tmp_path / "one.npz", (15.0, 105.0), (205.0, 105.0))
    assert np.isnan(reading.strain[1]) and "invalid point" in reading.notes[0]


def test_profile_samples_u_v_and_strain_along_a_line(tmp_path):
    field = affine(0.03, -0.01, scale={"pixel_size": 0.5, "unit": "um"})
    strain = compute_strain(field, method="gradients")
    prof = profile(field, (15.0, 25.0, 255.0, 205.0), strain=strain, n_points=31)
    np.testing.assert_allclose(prof.columns["u_px"], 3.0 + 0.03 * prof.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(prof.columns["v_px"], -2.0 - 0.01 * prof.y, rtol=0, atol=1e-12)
    c, s = 240 / 300, 180 / 300
    np.testing.assert_allclose(prof.columns["e_line"], 0.03 * c * c - 0.01 * s * s, rtol=0, atol=1e-14)
    assert prof.distance[-1] == pytest.approx(300.0)
    rows = list(csv.DictReader(io.StringIO(profile_table(prof))))
    assert len(rows) == 31 and float(rows[-1]["distance_um"]) == pytest.approx(150.0)
    assert float(rows[10]["u_um"]) == pytest.approx(0.5 * float(rows[10]["u_px"]))
    # default spacing: half a grid step
    assert profile(field, (15.0, 25.0, 255.0, 25.0)).distance.size == 49


def test_profile_command(tmp_path):
    field = affine(0.03, -0.01)
    save_result(tmp_path / "r.npz", field)
    save_strain(tmp_path / "s.npz", compute_strain(field, method="gradients", measure="green-lagrange"))
    out, png = tmp_path / "p.csv", tmp_path / "p.png"
    res = invoke("profile", tmp_path / "r.npz", "--line", "15,105,295,105", "--strain", tmp_path / "s.npz",
                 "-o", out, "--plot", png)
    assert res.exit_code == 0, res.output
    rows = list(csv.DictReader(out.open()))
    assert float(rows[0]["exx"]) == pytest.approx(0.03 + 0.5 * 0.03 ** 2, abs=1e-14)
    assert png.stat().st_size > 5000
    one_sentence(invoke("profile", tmp_path / "r.npz", "--line", "15,105,295", "-o", tmp_path / "q.csv"),
                 "--line must be 4 numbers")
    one_sentence(invoke("profile", tmp_path / "r.npz", "--line", "-50,105,295,105", "-o", tmp_path / "q.csv"),
                 "outside the measured grid")


def test_grid_values_at_leaves_incomplete_cells_out():
    field = affine(0.03, invalid=[(5, 5)])
    values = grid_values_at(field.u, field.valid, field.x, field.y, np.array([51.0, 58.0, 71.0]),
                            np.array([51.0, 51.0, 71.0]))
    assert np.isnan(values[0]) and np.isnan(values[1])  # cells touching the invalid node (55, 55)
    assert values[2] == pytest.approx(3.0 + 0.03 * 71.0)
    with pytest.raises(ParameterError, match="less than one pixel"):
        profile(field, (15.0, 25.0, 15.5, 25.0))
