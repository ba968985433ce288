"""Export round trips: CSV (numpy), .mat (scipy), VTK (parsed here)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.io
from typer.testing import CliRunner

from dicpipe.cli.main import app
from dicpipe.errors import ParameterError
from dicpipe.export import export_columns, infer_format, to_csv_text, to_mat_dict, to_vtk_text
from dicpipe.fields import DisplacementField, Status
from dicpipe.io.fieldfiles import save_result
from dicpipe.strain import compute_strain


def make_result(gradients=True):
    y, x = np.mgrid[0:3, 0:4].astype(float)
    x = 15.0 + 8.0 * x
    y = 11.0 + 8.0 * y
    valid = np.ones(x.shape, bool)
    valid[1, 2] = False
    u = np.where(valid, 0.01 * x + 0.25, np.nan)
    v = np.where(valid, -0.02 * y, np.nan)
    grads = None
    if gradients:
        grads = {"dudx": np.where(valid, 0.01, np.nan), "dudy": np.where(valid, 0.001, np.nan),
                 "dvdx": np.where(valid, 0.002, np.nan), "dvdy": np.where(valid, -0.02, np.nan)}
    status = np.where(valid, 0, Status.NOT_CONVERGED).astype(np.int8)
    return DisplacementField(x=x, y=y, u=u, v=v, valid=valid, status=status, zncc=np.where(valid, 0.99, np.nan),
                             iterations=np.full(x.shape, 5, np.int16), gradients=grads,
                             meta={"method": "extended", "subset_size": 21, "step": 8})


def test_csv_round_trip():
    result = make_result()
    text = to_csv_text(result)
    header = text.splitlines()[0].split(",")
    assert header[:8] == ["x", "y", "u", "v", "dudx", "dudy", "dvdx", "dvdy"]
    assert header[-1] == "status" and "gxy" in header
    data = np.genfromtxt(text.splitlines(), delimiter=",", names=True, dtype=None, encoding="utf-8")
    np.testing.assert_allclose(data["x"], result.x.ravel(), rtol=0, atol=0)
    np.testing.assert_allclose(data["u"], result.u.ravel(), rtol=0, atol=0, equal_nan=True)
    np.testing.assert_allclose(data["gxy"][0], 0.003, rtol=0, atol=1e-15)
    assert data["status"][6] == "NOT_CONVERGED" and data["status"][0] == "OK"
    assert np.isnan(data["v"][6]) and data["valid"][6] == 0


def test_csv_takes_strain_from_a_strain_file():
    result = make_result(gradients=False)
    strain = compute_strain(result, method="differentiate")
    data = np.genfromtxt(to_csv_text(result, strain).splitlines(), delimiter=",", names=True, dtype=None,
                         encoding="utf-8")
    assert "dudx" not in data.dtype.names
    np.testing.assert_allclose(data["exx"][0], 0.01, rtol=0, atol=1e-12)
    other = compute_strain(make_result(), method="differentiate")
    other.x = other.x + 1.0
    with pytest.raises(ParameterError, match="grid"):
        export_columns(result, other)


def test_mat_round_trip(tmp_path):
    result = make_result()
    path = tmp_path / "r.mat"
    scipy.io.savemat(path, to_mat_dict(result))
    back = scipy.io.loadmat(path)
    assert back["u"].shape == (3, 4)
    np.testing.assert_allclose(back["u"], result.u, rtol=0, atol=0, equal_nan=True)
    np.testing.assert_allclose(back["exx"], np.where(result.valid, 0.01, np.nan), rtol=0, atol=0, equal_nan=True)
    assert back["status"][1, 2] == Status.NOT_CONVERGED
    assert '"subset_size": 21' in str(back["meta"][0])


def parse_vtk(text):
    lines = text.splitlines()
    assert lines[0].startswith("# vtk DataFile Version")
    assert lines[2] == "ASCII" and lines[3] == "DATASET STRUCTURED_POINTS"
    dims = [int(t) for t in lines[4].split()[1:]]
    origin = [float(t) for t in lines[5].split()[1:]]
    spacing = [float(t) for t in lines[6].split()[1:]]
    n = int(lines[7].split()[1])
    fields = {}
    i = 8
    while i < len(lines):
        parts = lines[i].split()
        if parts[0] == "VECTORS":
            fields[parts[1]] = np.array([[float(t) for t in lines[i + 1 + k].split()] for k in range(n)])
            i += 1 + n
        elif parts[0] == "SCALARS":
            assert lines[i + 1] == "LOOKUP_TABLE default"
            fields[parts[1]] = np.array([float(lines[i + 2 + k]) for k in range(n)])
            i += 2 + n
        else:
            raise AssertionError(f"unexpected line {lines[i]!r}")
    return dims, origin, spacing, fields


def test_vtk_structure_and_values():
    result = make_result()
    dims, origin, spacing, fields = parse_vtk(to_vtk_text(result))
    assert dims == [4, 3, 1]
    # rows flipped: the first VTK point is the image's bottom-left point (15, 27), at VTK y = -27
    assert origin == [15.0, -27.0, 0.0] and spacing == [8.0, 8.0, 1.0]
    disp = fields["displacement"]
    np.testing.assert_allclose(disp[:, 0], result.u[::-1].ravel(), rtol=0, atol=0, equal_nan=True)
    np.testing.assert_allclose(disp[:, 1], -result.v[::-1].ravel(), rtol=0, atol=0, equal_nan=True)
    invalid = 4 * (2 - 1) + 2  # image row 1, column 2, in VTK row 1 (of 0..2, bottom first)
    assert np.isnan(disp[invalid, 0]) and disp[invalid, 2] == 0.0
    assert fields["status"][invalid] == Status.NOT_CONVERGED
    np.testing.assert_allclose(fields["v"], result.v[::-1].ravel(), rtol=0, atol=0, equal_nan=True)  # image axes
    np.testing.assert_allclose(fields["exx"][0], 0.01, rtol=0, atol=0)


def vtk_points(dims, origin, spacing):
    """The (x, y) of each VTK point in file order: x fastest, then y (VTK's STRUCTURED_POINTS order)."""
    n_cols, n_rows = dims[0], dims[1]
    y, x = np.mgrid[0:n_rows, 0:n_cols].astype(float)
    return origin[0] + spacing[0] * x.ravel(), origin[1] + spacing[1] * y.ravel()


def test_vtk_shows_the_specimen_the_right_way_up():
    """A field that differs top/bottom: the image's top row is the VTK's top row (largest y)."""
    result = make_result()
    result.v[...] = np.where(result.y < 12, 1.0, 0.0)  # 1 on the image's top row (y = 11), else 0
    result.valid[...] = True
    dims, origin, spacing, fields = parse_vtk(to_vtk_text(result))
    x, y = vtk_points(dims, origin, spacing)
    top = y == y.max()
    assert top.sum() == 4 and (fields["v"][top] == 1.0).all() and (fields["v"][~top] == 0.0).all()
    # the image's point (x, y) is the VTK's (x, -y), and its motion down (v > 0) is down in VTK too
    np.testing.assert_array_equal(np.sort(-y[top]), np.full(4, 11.0))
    assert (fields["displacement"][top, 1] == -1.0).all()
    # a point moved by its displacement lands where the image says the material went: (x + u, -(y + v))
    image_y = -y
    moved = y + fields["displacement"][:, 1]
    np.testing.assert_allclose(moved, -(image_y + fields["v"]), rtol=0, atol=0)
    assert "image rows flipped" in to_vtk_text(result).splitlines()[1]


def test_vtk_refuses_an_irregular_grid():
    result = make_result()
    result.x[0, 1] += 0.3
    with pytest.raises(ParameterError, match="regular grid"):
        to_vtk_text(result)


def test_format_from_suffix():
    assert infer_format(".VTK", None) == "vtk"
    assert infer_format(".txt", "csv") == "csv"
    with pytest.raises(ParameterError, match="suffix"):
        infer_format(".txt", None)


def test_export_command(tmp_path):
    save_result(tmp_path / "r.npz", make_result())
    runner = CliRunner()
    for name in ("out.csv", "out.mat", "out.vtk"):
        res = runner.invoke(app, ["export", str(tmp_path / "r.npz"), "-o", str(tmp_path / name), "-q"])
        assert res.exit_code == 0, res.output
        assert (tmp_path / name).stat().st_size > 0
    res = runner.invoke(app, ["export", str(tmp_path / "r.npz"), "-o", str(tmp_path / "out.txt")])
    assert res.exit_code == 2
    assert "Error: Cannot tell the format" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "out.txt").exists()


def test_chunked_writing_gives_the_same_text(monkeypatch):
    import dicpipe.export as export_module

    result = make_result()
    whole_csv, whole_vtk = to_csv_text(result), to_vtk_text(result, title="r\u00e9sultat")
    monkeypatch.setattr(export_module, "_CHUNK_ROWS", 5)  # 12 points: chunks of 5, 5, 2
    assert to_csv_text(result) == whole_csv
    chunked_vtk = to_vtk_text(result, title="r\u00e9sultat")
    assert chunked_vtk == whole_vtk
    assert chunked_vtk.splitlines()[1].startswith("r?sultat | points (x, -y)")  # the header stays ASCII


def test_vtk_file_reads_back_with_vtk(tmp_path):
    vtk = pytest.importorskip("vtk")  # not a dependency; run where VTK is installed (ParaView's reader)
    from vtk.util.numpy_support import vtk_to_numpy

    result = make_result()
    result.v[0] = 1.0  # the image's top row differs from the others
    path = tmp_path / "r.vtk"
    path.write_text(to_vtk_text(result), encoding="ascii")
    reader = vtk.vtkStructuredPointsReader()
    reader.SetFileName(str(path))
    reader.ReadAllScalarsOn()
    reader.ReadAllVectorsOn()
    reader.Update()
    data = reader.GetOutput()
    assert data.GetDimensions() == (4, 3, 1)
    # VTK point 5 (x fastest, bottom row first) is the image's row 1, column 1, at (x, -y)
    assert data.GetPoint(5) == (result.x[1, 1], -result.y[1, 1], 0.0)
    point_data = data.GetPointData()
    points = np.array([data.GetPoint(k) for k in range(data.GetNumberOfPoints())])
    v = vtk_to_numpy(point_data.GetArray("v"))
    top = points[:, 1] == points[:, 1].max()
    assert (v[top] == 1.0).all() and not (v[~top] == 1.0).any()  # the top of the image is the top in ParaView
    u = vtk_to_numpy(point_data.GetArray("u"))
    np.testing.assert_allclose(u, result.u[::-1].ravel(), rtol=0, atol=0, equal_nan=True)
    displacement = vtk_to_numpy(point_data.GetArray("displacement"))
    np.testing.assert_allclose(displacement[:, 1], -result.v[::-1].ravel(), rtol=0, atol=0, equal_nan=True)
    assert vtk_to_numpy(point_data.GetArray("status"))[6] == Status.NOT_CONVERGED  # image (1, 2)


def test_mat_export_is_byte_reproducible(tmp_path, monkeypatch):
    """The MAT header holds no timestamp: the same result gives the same bytes at another time."""
    import time

    from dicpipe.export import MAT_HEADER_TEXT, write_mat

    result = make_result()
    for name, clock in (("a.mat", "Mon Jan  1 00:00:00 2001"), ("b.mat", "Tue Dec 17 18:00:00 2026")):
        monkeypatch.setattr(time, "asctime", lambda *args, clock=clock: clock)  # scipy's header timestamp
        with open(tmp_path / name, "wb") as handle:
            write_mat(handle, result)
    assert (tmp_path / "a.mat").read_bytes() == (tmp_path / "b.mat").read_bytes()
    assert (tmp_path / "a.mat").read_bytes().startswith(MAT_HEADER_TEXT)
    back = scipy.io.loadmat(tmp_path / "a.mat")
    np.testing.assert_array_equal(back["status"], np.asarray(result.status, np.int8))
