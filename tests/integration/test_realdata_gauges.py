"""Gauges, finite strain and field maps on external image sets (../shared/realdata; skipped if absent).

muDIC dog-bone (real tension test, its SOURCE.md: gauge strain about 1.6 % at frame 170 and
2.9 % at frame 190), OpenCorr tension (exact homogeneous 30 % and 45 % stretch) and DIC Challenge
Sample 14 (a 0.1 px sine sweep of known u(x)). Each set is correlated once per module, as
docs/commands/extensometer.md does it; the measured figures are in the comments (2026-12-17).
"""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from dicpipe.gauges import extensometer, profile
from dicpipe.io.fieldfiles import load_result, load_strain
from tests._cli import invoke

pytestmark = pytest.mark.realdata


def run(*args):
    res = invoke(*args, "-q")
    assert res.exit_code == 0, res.output
    return res


@pytest.fixture(scope="module")
def realdata_dir():
    from tests.conftest import REALDATA

    if REALDATA is None:
        pytest.skip("../shared/realdata is absent (a user's fresh clone); set DICPIPE_REALDATA to run")
    return REALDATA


@pytest.fixture(scope="module")
def mudic(realdata_dir, tmp_path_factory):
    folder = realdata_dir / "mudic_tensile_dogbone"
    out = tmp_path_factory.mktemp("mudic") / "seq"
    run("correlate", folder / "ut_151.tif", folder / "ut_170.tif", folder / "ut_190.tif", "-o", out,
        "--subset-size", "31", "--step", "10", "--roi", "316,209,524,1056", "--pixel-size", "0.05mm")
    return out


@pytest.fixture(scope="module")
def opencorr(realdata_dir, tmp_path_factory):
    folder = realdata_dir / "opencorr_boolean_tension_large_strain"
    out = tmp_path_factory.mktemp("opencorr") / "seq"
    run("correlate", folder / "utn_00.bmp", folder / "utn_30.bmp", folder / "utn_45.bmp", "-o", out,
        "--subset-size", "31", "--step", "40")
    return out


@pytest.fixture(scope="module")
def sample14(realdata_dir, tmp_path_factory):
    folder = realdata_dir / "dicchallenge1_sample14_sine_sweep"
    out = tmp_path_factory.mktemp("sample14") / "seq"
    run("correlate", folder / "Sample14 Reference.tif", *(folder / f"Sample14 L{k} Amp0.1b.tif" for k in (1, 3, 5)),
        "-o", out, "--subset-size", "21", "--step", "10", "--roi", "100,0,2048,589")
    truth = np.genfromtxt(folder / "ground_truth_u_vs_x.csv", delimiter=",", names=True)
    return out, truth


def test_mudic_extensometer_reproduces_the_gauge_strain(mudic, tmp_path):
    out = tmp_path / "ext.csv"
    run("extensometer", mudic, "--from", "420,300", "--to", "420,950", "-o", out, "--plot", tmp_path / "ext.png")
    rows = list(csv.DictReader(out.open()))
    strain = [float(row["strain_percent"]) for row in rows]
    # measured: 0, 1.616, 3.022 %; SOURCE.md (7 subsets, rough): about 1.6 and 2.9 %
    assert strain[0] == 0.0
    assert strain[1] == pytest.approx(1.6, abs=0.2)
    assert strain[2] == pytest.approx(2.95, abs=0.2)
    # the scale given to correlate reaches the table: 650 px gauge = 32.5 mm
    assert float(rows[0]["length_mm"]) == pytest.approx(32.5)
    assert float(rows[2]["elongation_mm"]) == pytest.approx(0.05 * 650 * strain[2] / 100, rel=1e-9)


def test_calibrate_on_the_dogbone_gives_the_scale_the_sequence_was_run_with(realdata_dir, mudic, tmp_path):
    # the gauge of the test above, 650 px, taken as 32.5 mm: the 0.05 mm/px the fixture gave correlate
    scale = tmp_path / "scale.json"
    run("calibrate", realdata_dir / "mudic_tensile_dogbone" / "ut_151.tif", "--points", "420,300,420,950",
        "--distance", "32.5mm", "-o", scale, "--plot", tmp_path / "marks.png")
    written = json.loads(scale.read_text())
    assert (written["pixel_size"], written["unit"], written["distance_px"]) == (0.05, "mm", 650.0)
    assert written["image_size"] == [871, 2050] and (tmp_path / "marks.png").stat().st_size > 0
    assert load_result(mudic / "ut_190.npz").meta["scale"]["pixel_size"] == pytest.approx(written["pixel_size"])
    table = tmp_path / "ext.csv"
    run("extensometer", mudic, "--from", "420,300", "--to", "420,950", "-o", table, "--scale", scale)
    assert float(list(csv.DictReader(table.open()))[0]["length_mm"]) == pytest.approx(32.5)


def test_mudic_maps_in_mm_and_percent(mudic, tmp_path):
    strain = tmp_path / "s.npz"
    run("strain", mudic / "ut_190.npz", "-o", strain, "--method", "window", "--measure", "log")
    maps = tmp_path / "maps"
    run("maps", strain, "-o", maps, "--vectors")
    names = sorted(p.stem for p in maps.glob("*.png"))
    assert names == sorted(["u", "v", "magnitude", "exx", "eyy", "gxy", "e1", "e2", "von_mises"])
    from dicpipe.drawing.field_maps import field_maps

    figures = field_maps(load_result(mudic / "ut_190.npz"), load_strain(strain))
    bar = {name: figure.axes[1].get_ylabel() for name, figure in figures.items()}
    axis = figures["eyy"].axes[0].get_xlabel()
    assert bar["u"] == "mm" and bar["eyy"] == "%" and axis == "x (mm)"
    # tension along y: the median of eyy (log) is about 3 %, e1 follows it, the von Mises strain is positive
    s = load_strain(strain)
    ok = s.valid
    assert 2.5 < 100 * np.median(s.eyy[ok]) < 3.5 and -2.5 < 100 * np.median(s.exx[ok]) < -0.5


def test_opencorr_extensometer_and_finite_strain(opencorr, tmp_path):
    reading = extensometer(opencorr, (200.0, 250.0), (2300.0, 250.0))
    # measured: 29.9994 % and 44.9998 % (exact 30 and 45)
    np.testing.assert_allclose(reading.strain, [0.0, 0.30, 0.45], rtol=0, atol=5e-4)
    lateral = extensometer(opencorr, (1200.0, 60.0), (1200.0, 440.0))
    # measured: -0.089998, -0.134979
    np.testing.assert_allclose(lateral.strain, [0.0, -0.09, -0.135], rtol=0, atol=5e-4)
    for name, stretch in (("utn_30", 0.30), ("utn_45", 0.45)):
        expected = {"green-lagrange": (stretch + stretch ** 2 / 2, -0.3 * stretch + (0.3 * stretch) ** 2 / 2),
                    "log": (np.log(1 + stretch), np.log(1 - 0.3 * stretch))}
        for measure, (exx, eyy) in expected.items():
            out = tmp_path / f"{name}-{measure}.npz"
            run("strain", opencorr / f"{name}.npz", "-o", out, "--method", "window", "--measure", measure)
            s = load_strain(out)
            ok = s.valid
            # measured median errors 4e-7 to 6e-6 (window method, 740 points; small strain would be off
            # by 0.04-0.10 in exx)
            assert np.median(s.exx[ok]) == pytest.approx(exx, abs=1e-4), measure
            assert np.median(s.eyy[ok]) == pytest.approx(eyy, abs=1e-4), measure


def test_sample14_profile_follows_the_sine_and_the_extensometer_its_difference(sample14, tmp_path):
    folder, truth = sample14
    summary = json.loads((folder / "sequence.json").read_text())
    for k, row in zip((1, 3, 5), summary["images"]):
        result = load_result(row["file"])
        prof = profile(result, (150.0, 295.0, 1850.0, 295.0))
        u = prof.columns["u_px"]
        true_u = np.interp(prof.x, truth["x_px"], truth[f"u_L{k}_px"])
        error = u - true_u
        # measured RMS 0.0165 / 0.0132 / 0.0153 px along one row (L1 / L3 / L5), every sample measured;
        # correlation with the truth 0.967 / 0.982 / 0.976
        assert np.isfinite(u).all()
        assert np.sqrt(np.mean(error ** 2)) < 0.025
        assert np.corrcoef(u, true_u)[0, 1] > 0.93
    reading = extensometer(folder, (300.0, 295.0), (1800.0, 295.0))
    expected = [0.0] + [(truth[f"u_L{k}_px"][1800] - truth[f"u_L{k}_px"][300]) / 1500 for k in (1, 3, 5)]
    # measured differences to the truth 0.8e-5, 0.9e-5, 1.6e-5 (0.01 px noise over 1500 px)
    np.testing.assert_allclose(reading.strain, expected, rtol=0, atol=3e-5)
