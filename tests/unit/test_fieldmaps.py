"""dicpipe maps: robust colour range, round ticks, units by magnitude, the command's files and errors."""

from __future__ import annotations

import numpy as np
import pytest

from dicpipe.errors import ParameterError
from dicpipe.drawing.field_maps import field_maps, robust_range, round_ticks, strain_units
from dicpipe.io.fieldfiles import save_result, save_strain
from dicpipe.strain import compute_strain
from tests._cli import invoke, one_sentence
from tests.unit.test_gauges import affine


def test_robust_range_ignores_a_few_wild_points():
    values = np.linspace(0.0, 1.0, 1000)
    values[:3] = 1e6  # three edge points gone wild
    lo, hi = robust_range(values, np.ones(values.shape, bool))
    assert 0.0 <= lo < 0.01 and 0.99 < hi <= 1.0


@pytest.mark.parametrize("lo, hi", [(0.013, 0.287), (-3.7e-4, 2.2e-4), (1.75, 3.21), (-0.5, 0.5), (120.0, 121.0)])
def test_round_ticks_cover_the_range_with_round_steps(lo, hi):
    ticks = round_ticks(lo, hi)
    assert ticks[0] <= lo and ticks[-1] >= hi and 3 <= ticks.size <= 8
    step = ticks[1] - ticks[0]
    mantissa = step / 10 ** np.floor(np.log10(step))
    assert min(abs(mantissa - m) for m in (1, 2, 2.5, 5, 10)) < 1e-9
    np.testing.assert_allclose(np.diff(ticks), step, rtol=1e-9)
    assert np.allclose(ticks / step, np.round(ticks / step), atol=1e-9)  # every tick a multiple of the step


def test_strain_units_by_magnitude():
    assert strain_units(-0.002, 0.004) == (1e6, "microstrain")
    assert strain_units(0.0, 0.3) == (100.0, "%")
    assert strain_units(-0.01, 0.001)[1] == "%"


def test_field_maps_units_axes_and_deformed_positions():
    field = affine(0.2, -0.06, scale={"pixel_size": 0.1, "unit": "mm"}, invalid=[(3, 4)])
    small = compute_strain(affine(0.001), method="gradients")
    figures = field_maps(field, compute_strain(field, method="gradients", measure="log"), vectors=True)
    assert set(figures) == {"u", "v", "magnitude", "exx", "eyy", "gxy", "e1", "e2", "von_mises"}
    assert figures["u"].axes[1].get_ylabel() == "mm" and figures["exx"].axes[1].get_ylabel() == "%"
    assert figures["u"].axes[0].get_xlabel() == "x (mm)"
    assert "longest arrow" in figures["magnitude"].get_suptitle()
    assert "invalid point (1 of 651)" in figures["u"].axes[0].get_legend().get_texts()[0].get_text()
    assert field_maps(None, small)["exx"].axes[1].get_ylabel() == "microstrain"
    deformed = field_maps(field, None, on="deformed")
    # the mesh drawn at x + u: the last column of points sits at 305 * 1.2 + 3 px = 36.9 mm
    mesh = deformed["u"].axes[0].collections[0]
    assert mesh.get_coordinates()[..., 0].max() == pytest.approx(0.1 * (305 * 1.2 + 3 + 6), abs=0.7)
    with pytest.raises(ParameterError, match="needs the displacements"):
        field_maps(None, small, on="deformed")


def test_maps_command_writes_one_png_per_field(tmp_path):
    import cv2

    field = affine(0.02, -0.01)
    save_result(tmp_path / "r.npz", field)
    strain = compute_strain(field, method="gradients")
    strain.meta["input"] = {"path": str(tmp_path / "r.npz")}
    save_strain(tmp_path / "s.npz", strain)
    image = (np.random.default_rng(1).random((220, 320)) * 255).astype(np.uint8)
    cv2.imwrite(str(tmp_path / "ref.png"), image)
    res = invoke("maps", tmp_path / "s.npz", "-o", tmp_path / "maps", "--image", tmp_path / "ref.png",
                 "--pixel-size", "20um")
    assert res.exit_code == 0, res.output
    written = sorted(p.name for p in (tmp_path / "maps").iterdir())
    assert written == sorted(f"{n}.png" for n in ("u", "v", "magnitude", "exx", "eyy", "gxy", "e1", "e2",
                                                  "von_mises"))
    picture = cv2.imread(str(tmp_path / "maps" / "exx.png"))
    assert picture.shape[1] == 700 and picture.std() > 10
    one_sentence(invoke("maps", tmp_path / "s.npz", "-o", tmp_path / "maps"), "exists already")
    one_sentence(invoke("maps", tmp_path / "r.npz", "-o", tmp_path / "m2", "--on", "sideways"), "--on must be")
    one_sentence(invoke("maps", tmp_path / "r.npz", "-o", tmp_path / "m3.png"), "like a file")


def test_without_matplotlib_the_commands_say_how_to_install_it(tmp_path, monkeypatch):
    import sys

    save_result(tmp_path / "r.npz", affine(0.02))
    monkeypatch.setitem(sys.modules, "matplotlib.figure", None)  # import fails as if not installed
    one_sentence(invoke("maps", tmp_path / "r.npz", "-o", tmp_path / "maps"), "pip install 'dicpipe[plot]'")
    one_sentence(invoke("profile", tmp_path / "r.npz", "--line", "15,105,295,105", "-o", tmp_path / "p.csv",
                        "--plot", tmp_path / "p.png"), "matplotlib, which is not installed")
    assert not (tmp_path / "p.csv").exists() and not (tmp_path / "maps").exists()


def test_maps_refuses_a_file_that_is_no_result_in_one_sentence(tmp_path):
    (tmp_path / "notes.txt").write_text("not a result\n")
    one_sentence(invoke("maps", tmp_path / "notes.txt", "-o", tmp_path / "maps"), "Result file")
    one_sentence(invoke("maps", tmp_path / "none.npz", "-o", tmp_path / "maps"), "does not exist")
    assert not (tmp_path / "maps").exists()
