"""Export a result (and strain) to CSV, MATLAB .mat or legacy VTK for other tools.

Formats:

``csv``
    A header row, then one row per point (row-major over the grid): ``x, y, u, v``
    (px), with a scale in the result's meta (``correlate --scale``) also
    ``x_mm, y_mm, u_mm, v_mm`` (in its unit), the gradients ``dudx, dudy, dvdx, dvdy`` when the result has them, then its extra
    arrays (the quadratic shape function's ``d2udx2 ... d2vdy2``, the curvature
    correction's ``model_error_u, model_error_v``), the strains
    ``exx, eyy, gxy, exy`` when a strain field is given (or derived from the
    gradients), ``zncc``, ``iterations``, ``valid`` (0/1) and ``status`` (the
    :class:`~dicpipe.fields.Status` name). Invalid values are written as ``nan``.
``mat``
    MATLAB file (``scipy.io.savemat``): the same quantities as grid-shaped arrays
    (``n_rows x n_cols``), ``status`` as int8 codes, ``status_names`` and ``meta``
    (the result's meta as a JSON string).
``vtk``
    Legacy ASCII VTK, ``DATASET STRUCTURED_POINTS`` and ``POINT_DATA``: a
    ``displacement`` VECTORS field and one SCALARS field per quantity; NaN for invalid
    points. ParaView and VisIt read it (VTK file formats,
    https://vtk.org/wp-content/uploads/2015/04/file-formats.pdf). **Orientation:**
    ParaView draws y up, an image has y down (docs/conventions.md), so the file's points
    are at ``(x, -y, 0)``: the image's rows are written bottom row first, the origin is
    the last row's first point ``(x0, -y_last, 0)`` and the spacing the grid step (px,
    positive), and the specimen appears the right way up, as in an image viewer. The
    ``displacement`` vectors are in the file's axes, ``(u, -v, 0)``, so that ParaView's
    *Warp By Vector* moves each point where the material went; the scalars keep the
    image's convention (``v`` and ``dvdy`` positive downwards, the shears as in the
    CSV), which on the upright picture still reads "positive = down". The header line
    says so (:data:`VTK_ORIENTATION`).
"""

from __future__ import annotations

import io
import json
from typing import BinaryIO, Literal, TextIO

import numpy as np

from dicpipe.errors import ParameterError
from dicpipe.fields import EXTRA_NAMES, GRADIENT_NAMES, DisplacementField, Status, StrainField

EXPORT_FORMATS = ("csv", "mat", "vtk")

# The VTK header's statement of the orientation (the module docstring explains it).
VTK_ORIENTATION = ("points (x, -y): image rows flipped, y up as ParaView draws; vectors (u, -v, 0); "
                   "scalars in image axes (y down)")
ExportFormat = Literal["csv", "mat", "vtk"]


def export_columns(result: DisplacementField, strain: StrainField | None = None) -> dict[str, np.ndarray]:
    """The quantities to export, grid-shaped, in column order (invalid -> NaN).

    Strains come from ``strain`` if given (it must be on the result's grid), else
    from the result's own gradients (``exx = dudx``, ``eyy = dvdy``,
    ``gxy = dudy + dvdx``, ``exy = gxy / 2``), else are left out.
    """
    valid = np.asarray(result.valid, bool)
    columns: dict[str, np.ndarray] = {
        "x": np.asarray(result.x, np.float64),
        "y": np.asarray(result.y, np.float64),
        "u": np.where(valid, result.u, np.nan),
        "v": np.where(valid, result.v, np.nan),
    }
    from dicpipe.units import scale_of

    scale = scale_of(result.meta)
    if scale is not None:  # beside the pixels: x, y, u, v in the scale's unit (correlate --scale)
        for name in ("x", "y", "u", "v"):
            columns[f"{name}_{scale['unit']}"] = columns[name] * scale["pixel_size"]
    if result.gradients is not None:
        for name in GRADIENT_NAMES:
            columns[name] = np.where(valid, result.gradients[name], np.nan)
    for name in EXTRA_NAMES:
        if name in result.extras:
            columns[name] = np.where(valid, result.extras[name], np.nan)
    if strain is not None:
        if strain.x.shape != result.x.shape or not np.allclose(strain.x, result.x, equal_nan=True) \
                or not np.allclose(strain.y, result.y, equal_nan=True):
            msg = (f"The strain field's grid ({strain.x.shape[1]} x {strain.x.shape[0]} points) is not the result's "
                   f"({result.x.shape[1]} x {result.x.shape[0]}); give the strain file computed from this result.")
            raise ParameterError(msg)
        ok = np.asarray(strain.valid, bool)
        columns["exx"] = np.where(ok, strain.exx, np.nan)
        columns["eyy"] = np.where(ok, strain.eyy, np.nan)
        columns["gxy"] = np.where(ok, strain.gxy, np.nan)
        columns["exy"] = columns["gxy"] / 2.0
    elif result.gradients is not None:
        columns["exx"] = columns["dudx"].copy()
        columns["eyy"] = columns["dvdy"].copy()
        columns["gxy"] = columns["dudy"] + columns["dvdx"]
        columns["exy"] = columns["gxy"] / 2.0
    columns["zncc"] = np.asarray(result.zncc, np.float64)
    columns["iterations"] = np.asarray(result.iterations, np.int64)
    columns["valid"] = valid.astype(np.int64)
    columns["status"] = np.asarray(result.status, np.int64)
    return columns


def _status_name(code: int) -> str:
    try:
        return Status(int(code)).name
    except ValueError:
        return f"code_{int(code)}"


_CHUNK_ROWS = 20000


def write_csv(handle: TextIO, result: DisplacementField, strain: StrainField | None = None) -> None:
    """Write the CSV (header row, one row per point; status as its name) to a text handle, in chunks."""
    columns = export_columns(result, strain)
    names = list(columns)
    flat = {name: np.asarray(columns[name]).ravel() for name in names}
    handle.write(",".join(names) + "\n")
    n = flat["x"].size
    for start in range(0, n, _CHUNK_ROWS):
        stop = min(n, start + _CHUNK_ROWS)
        cells = []
        for name in names:
            chunk = flat[name][start:stop]
            if name == "status":
                cells.append([_status_name(c) for c in chunk])
            elif name in ("iterations", "valid"):
                cells.append([str(int(c)) for c in chunk])
            else:
                cells.append([repr(float(c)) for c in chunk])
        handle.write("".join(",".join(row) + "\n" for row in zip(*cells)))


def to_csv_text(result: DisplacementField, strain: StrainField | None = None) -> str:
    """The CSV text of :func:`write_csv`."""
    out = io.StringIO()
    write_csv(out, result, strain)
    return out.getvalue()


def to_mat_dict(result: DisplacementField, strain: StrainField | None = None) -> dict[str, object]:
    """The variables of the .mat file (grid-shaped arrays, status names, meta JSON)."""
    columns = export_columns(result, strain)
    variables: dict[str, object] = {name: np.asarray(a, np.float64) for name, a in columns.items()
                                    if name not in ("status", "valid", "iterations")}
    variables["valid"] = np.asarray(columns["valid"], np.uint8)
    variables["iterations"] = np.asarray(columns["iterations"], np.int16)
    variables["status"] = np.asarray(columns["status"], np.int8)
    variables["status_names"] = np.array([f"{int(s)}={s.name}" for s in Status], dtype=object)
    meta = dict(result.meta)
    if strain is not None:
        meta["strain"] = strain.meta
    variables["meta"] = json.dumps(meta, sort_keys=True, default=str)
    return variables


# The MAT-file header's 116-byte text; scipy writes the time of day there, so the same
# result would give different bytes on each run (MAT-File Format, MathWorks, "Level 5 MAT-File Format").
MAT_HEADER_TEXT = b"MATLAB 5.0 MAT-file, Platform: dicpipe export"
_MAT_HEADER_TEXT_BYTES = 116


def write_mat(handle: BinaryIO, result: DisplacementField, strain: StrainField | None = None) -> None:
    """Write the .mat file of :func:`to_mat_dict` (compressed, level 5) to a binary handle.

    The header text is fixed (:data:`MAT_HEADER_TEXT`, no timestamp), so the same result
    gives the same bytes.
    """
    import scipy.io

    buffer = io.BytesIO()
    scipy.io.savemat(buffer, to_mat_dict(result, strain), do_compression=True)
    data = bytearray(buffer.getvalue())
    data[:_MAT_HEADER_TEXT_BYTES] = MAT_HEADER_TEXT.ljust(_MAT_HEADER_TEXT_BYTES, b" ")
    handle.write(bytes(data))


def _grid_geometry(result: DisplacementField) -> tuple[tuple[float, float], tuple[float, float]]:
    x = np.asarray(result.x, np.float64)
    y = np.asarray(result.y, np.float64)
    n_rows, n_cols = x.shape
    step_x = float(np.median(np.diff(x, axis=1))) if n_cols > 1 else 1.0
    step_y = float(np.median(np.diff(y, axis=0))) if n_rows > 1 else 1.0
    expected_x = x[0, 0] + step_x * np.arange(n_cols)[None, :]
    expected_y = y[0, 0] + step_y * np.arange(n_rows)[:, None]
    if not (np.allclose(x, expected_x, atol=1e-6) and np.allclose(y, expected_y, atol=1e-6)):
        msg = "VTK STRUCTURED_POINTS needs a regular grid, and this result's points are not evenly spaced; use csv or mat."
        raise ParameterError(msg)
    return (float(x[0, 0]), float(y[0, 0])), (step_x, step_y)


def _vtk_number(value: float) -> str:
    if np.isnan(value):
        return "nan"
    return repr(float(value))


def write_vtk(handle: TextIO, result: DisplacementField, strain: StrainField | None = None, *,
              title: str = "dicpipe result") -> None:
    """Write legacy ASCII VTK STRUCTURED_POINTS, image rows flipped (see the module docstring), to a text handle."""
    (x0, y0), (sx, sy) = _grid_geometry(result)
    columns = export_columns(result, strain)
    n_rows, n_cols = result.x.shape
    n = n_rows * n_cols
    y_last = y0 + sy * (n_rows - 1)

    def upright(array) -> np.ndarray:  # bottom image row first: VTK's y = -image y increases
        return np.asarray(array)[::-1].ravel()

    header = f"{title} | {VTK_ORIENTATION}".replace("\n", " ")
    handle.write("# vtk DataFile Version 3.0\n")
    handle.write(header.encode("ascii", "replace").decode("ascii")[:255] + "\n")
    handle.write("ASCII\nDATASET STRUCTURED_POINTS\n")
    handle.write(f"DIMENSIONS {n_cols} {n_rows} 1\n")
    handle.write(f"ORIGIN {x0!r} {0.0 - y_last!r} 0.0\n")
    handle.write(f"SPACING {sx!r} {sy!r} 1.0\n")
    handle.write(f"POINT_DATA {n}\n")
    u = upright(columns["u"])
    v = 0.0 - upright(columns["v"])  # 0.0 - : no "-0.0" in the file
    handle.write("VECTORS displacement double\n")
    for start in range(0, n, _CHUNK_ROWS):
        stop = min(n, start + _CHUNK_ROWS)
        handle.write("".join(f"{_vtk_number(a)} {_vtk_number(b)} 0.0\n" for a, b in zip(u[start:stop], v[start:stop])))
    for name, array in columns.items():
        if name in ("x", "y"):
            continue
        kind = "int" if name in ("valid", "status", "iterations") else "double"
        handle.write(f"SCALARS {name} {kind} 1\nLOOKUP_TABLE default\n")
        flat = upright(array)
        for start in range(0, n, _CHUNK_ROWS):
            chunk = flat[start:start + _CHUNK_ROWS]
            if kind == "int":
                handle.write("".join(f"{int(value)}\n" for value in chunk))
            else:
                handle.write("".join(_vtk_number(value) + "\n" for value in chunk))


def to_vtk_text(result: DisplacementField, strain: StrainField | None = None, *, title: str = "dicpipe result") -> str:
    """The text of :func:`write_vtk`."""
    out = io.StringIO()
    write_vtk(out, result, strain, title=title)
    return out.getvalue()


def infer_format(suffix: str, fmt: str | None) -> ExportFormat:
    """The export format from ``--format`` or the output's suffix (``.csv``, ``.mat``, ``.vtk``)."""
    if fmt is not None:
        fmt = fmt.lower()
        if fmt not in EXPORT_FORMATS:
            msg = f"--format {fmt!r} is not one of {', '.join(EXPORT_FORMATS)}."
            raise ParameterError(msg)
        return fmt  # type: ignore[return-value]
    guess = suffix.lower().lstrip(".")
    if guess in EXPORT_FORMATS:
        return guess  # type: ignore[return-value]
    msg = f"Cannot tell the format from the suffix {suffix!r}; name the output .csv, .mat or .vtk, or pass --format."
    raise ParameterError(msg)
