"""Truth descriptions: named fields, profile tables, per-file tables, bad tables."""

from __future__ import annotations

import numpy as np
import pytest

from dicpipe.errors import ParameterError, SidecarError
from dicpipe.score.truth import read_truth, split_params


def test_split_params_keeps_commas_inside_parentheses():
    assert split_params("u=atan2(y, x),v=0") == {"u": "atan2(y, x)", "v": "0"}
    with pytest.raises(ParameterError, match="name=value"):
        split_params("u=1,oops")


def test_translation_truth_from_a_description():
    truth = read_truth("translation:u=0.5,v=-0.25", image_size=(100, 80))
    values = truth.evaluate(np.array([1.5, 30.2]), np.array([2.0, 70.1]))
    np.testing.assert_allclose(values.u, 0.5, rtol=0, atol=0)
    np.testing.assert_allclose(values.v, -0.25, rtol=0, atol=0)
    assert truth.has_gradients
    np.testing.assert_allclose(values.gradients["dudx"], 0.0, rtol=0, atol=0)


def test_expression_truth_at_non_integer_points():
    truth = read_truth("expression:u=0.1*sin(x/10),v=0.001*x*y", image_size=(200, 100))
    x = np.array([10.37, 55.5])
    y = np.array([3.25, 80.75])
    values = truth.evaluate(x, y)
    np.testing.assert_allclose(values.u, 0.1 * np.sin(x / 10), rtol=0, atol=1e-15)
    np.testing.assert_allclose(values.gradients["dudx"], 0.01 * np.cos(x / 10), rtol=0, atol=1e-12)
    np.testing.assert_allclose(values.gradients["dvdy"], 0.001 * x, rtol=0, atol=1e-12)


def test_unknown_field_is_one_sentence():
    with pytest.raises(SidecarError, match="wobble"):
        read_truth("wobble:a=1", image_size=(10, 10))


def test_missing_sidecar_file_is_an_error(tmp_path):
    with pytest.raises(SidecarError, match="neither an existing sidecar"):
        read_truth(str(tmp_path / "nothing.json"))


def _write(path, text):
    path.write_text(text)
    return path


def test_u_of_x_table_picks_the_column_named_in_the_deformed_file(tmp_path):
    # like DIC Challenge Sample 14: one u and one exx (microstrain) column per load step
    lines = ["x_px,u_L1_px,exx_L1_microstrain,u_L3_px,exx_L3_microstrain"]
    for x in range(0, 11):
        lines.append(f"{x},{0.01 * x},{10000},{0.03 * x},{30000}")
    table = _write(tmp_path / "truth.csv", "\n".join(lines) + "\n")
    meta = {"inputs": {"reference": {"path": "ref.tif"}, "deformed": {"path": "Sample14 L3 Amp0.1b.tif"}}}
    truth = read_truth(f"table:{table}", result_meta=meta)
    values = truth.evaluate(np.array([2.5, 7.75]), np.array([100.0, 3.0]))
    np.testing.assert_allclose(values.u, [0.075, 0.2325], rtol=0, atol=1e-15)  # linear between rows
    np.testing.assert_allclose(values.v, 0.0, rtol=0, atol=0)
    np.testing.assert_allclose(values.gradients["dudx"], 0.03, rtol=0, atol=1e-15)
    assert "v is not in the table: taken as 0" in truth.notes
    # explicit choice overrides the file name
    truth = read_truth(f"table:{table},u=u_L1_px", result_meta=meta)
    np.testing.assert_allclose(truth.evaluate(np.array([5.0]), np.array([0.0])).u, [0.05], rtol=0, atol=1e-15)


def test_ambiguous_columns_without_a_matching_name_is_an_error(tmp_path):
    table = _write(tmp_path / "t.csv", "x_px,u_L1_px,u_L3_px\n0,0,0\n1,1,1\n")
    with pytest.raises(SidecarError, match="several u columns"):
        read_truth(f"table:{table}", result_meta={})


def test_v_of_y_table_without_gradients_and_out_of_range(tmp_path):
    table = _write(tmp_path / "v.csv", "y_reference_px,v_K50_px,v_K200_px\n0,-1,-2\n10,0,0\n")
    meta = {"deformed": "P200_K200_N2.tif"}
    truth = read_truth(f"table:{table}", result_meta=meta)
    assert not truth.has_gradients
    values = truth.evaluate(np.array([3.0]), np.array([2.5]))
    np.testing.assert_allclose(values.v, [-1.5], rtol=0, atol=1e-15)
    assert values.gradients is None
    with pytest.raises(SidecarError, match="does not cover the points"):
        truth.evaluate(np.array([3.0]), np.array([10.5]))


def test_eulerian_table_is_refused(tmp_path):
    table = _write(tmp_path / "e.csv", "y_deformed_px,v_px\n0,1\n1,1\n")
    with pytest.raises(SidecarError, match="Eulerian"):
        read_truth(f"table:{table}")


@pytest.mark.parametrize("text, match", [
    ("a,b\n1,2\n", "needs a header with x_px"),
    ("0,1\n1,2\n", "no header row"),
    ("x_px,w\n0,1\n1,2\n", "needs a u or v column"),
    ("x_px,u_px\n0,1\n0,2\n", "repeats a value"),
    ("x_px,u_px\n0,abc\n", "not a number"),
    ("x_px,u_L1_px,u_L3_px\n0,1,2\n1,1,2\n", "several u columns"),
])
def test_tables_with_the_wrong_columns_are_errors(tmp_path, text, match):
    table = _write(tmp_path / "bad.csv", text)
    with pytest.raises(SidecarError, match=match):
        read_truth(f"table:{table}")


def test_per_file_table_shift_and_affine(tmp_path):
    table = _write(tmp_path / "gt.csv", "file,role,u_px,v_px\nref.tif,reference,0,0\n"
                                        '"Sample3-005 X0.50 Y0.50.tif",deformed,0.50,0.45\n')
    meta = {"inputs": {"deformed": {"path": "/data/Sample3-005 X0.50 Y0.50.tif"}}}
    truth = read_truth(f"table:{table}", result_meta=meta)
    values = truth.evaluate(np.array([3.3]), np.array([4.4]))
    np.testing.assert_allclose([values.u[0], values.v[0]], [0.5, 0.45], rtol=0, atol=0)
    affine = _write(tmp_path / "aff.csv", "file,role,u0_px,v0_px,dudx,dudy,dvdx,dvdy,x_anchor_px,y_anchor_px\n"
                                          "P_Shear.bmp,deformed,0,0,0,0.01,0.01,0,250,250\n")
    truth = read_truth(f"table:{affine}", result_meta={"deformed": "P_Shear.bmp"})
    values = truth.evaluate(np.array([260.0]), np.array([230.0]))
    np.testing.assert_allclose([values.u[0], values.v[0]], [-0.2, 0.1], rtol=0, atol=1e-15)
    np.testing.assert_allclose(values.gradients["dudy"], 0.01, rtol=0, atol=0)
    with pytest.raises(SidecarError, match="no row for the deformed image"):
        read_truth(f"table:{affine}", result_meta={"deformed": "other.bmp"})
    with pytest.raises(SidecarError, match="does not name its deformed image"):
        read_truth(f"table:{affine}", result_meta={})


def test_table_without_a_file_name_is_an_error():
    with pytest.raises(SidecarError, match="needs a CSV file"):
        read_truth("table:")


def test_sidecar_truth_is_the_simulators_field_at_exact_points(tmp_path):
    from dicpipe.io.sidecar import write_simulation
    from dicpipe.simulate import simulate_from_options

    pair = simulate_from_options(width=64, field="cantilever", speckle_size=0.08, speckle_spacing=0.08, noise_sigma=3.0,
                         seed=2)
    write_simulation(tmp_path, pair)
    truth = read_truth(str(tmp_path / "truth.json"))
    assert truth.kind == "sidecar" and truth.image_size == (64, 64) and truth.noise_sigma == 3.0
    x = np.array([10.37, 40.5, 63.2])
    y = np.array([0.25, 31.75, 50.1])
    got = truth.evaluate(x, y)
    expected = pair.field.evaluate(x, y)
    np.testing.assert_allclose(got.u, expected.u, rtol=0, atol=0)
    np.testing.assert_allclose(got.v, expected.v, rtol=0, atol=0)
    np.testing.assert_allclose(got.gradients["dudy"], expected.dudy, rtol=0, atol=0)
    # the sidecar's image covers x, y in [-0.5, 63.5]
    with pytest.raises(SidecarError, match="does not cover the points"):
        truth.evaluate(np.array([70.0]), np.array([3.0]))
