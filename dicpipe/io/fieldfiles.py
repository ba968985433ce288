"""Result (``.npz``) files of ``correlate`` and ``strain``.

A result file holds the arrays ``x, y, u, v, valid, status, zncc, iterations`` and,
for Extended DIC, ``dudx, dudy, dvdx, dvdy`` (with the quadratic shape function also
``d2udx2, d2udxdy, d2udy2, d2vdx2, d2vdxdy, d2vdy2``; with ``--curvature-correction``
``model_error_u, model_error_v``), all of the grid's shape, plus ``meta``:
a JSON string (docs/conventions.md). A strain file holds ``x, y, exx, eyy, gxy, exy,
valid``, ``meta`` (with ``measure``: small, green-lagrange or log; absent in older files,
which hold small strain) and, since measures were added, ``e1, e2, angle1, von_mises``. Both are written atomically.
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path

import numpy as np

from dicpipe.errors import InputFileError
from dicpipe.fields import EXTRA_NAMES, GRADIENT_NAMES, DisplacementField, StrainField
from dicpipe.io.atomic import atomic_outputs
from dicpipe.io.filekinds import describe_file, npz_kind

RESULT_SCHEMA = "dicpipe.result/1"
STRAIN_SCHEMA = "dicpipe.strain/1"


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    msg = f"cannot store {type(value).__name__} in meta"
    raise TypeError(msg)


def meta_to_json(meta: dict) -> str:
    """Serialise a meta dict (NumPy scalars allowed) to a JSON string."""
    return json.dumps(meta, default=_json_default, sort_keys=True)


# zlib level 1: a result is written a few times faster than at np.savez_compressed's
# default level, for a file a few per cent larger (docs/performance.md has the figures)
COMPRESS_LEVEL = 1


def _write_npz(path: str | os.PathLike, arrays: dict[str, np.ndarray]) -> None:
    """An ``.npz`` that ``np.load`` reads, as ``np.savez_compressed`` writes it but at :data:`COMPRESS_LEVEL`."""
    with atomic_outputs([path]) as (tmp,):
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED, compresslevel=COMPRESS_LEVEL) as archive:
            for name, values in arrays.items():
                with archive.open(f"{name}.npy", "w", force_zip64=True) as member:
                    np.lib.format.write_array(member, np.asanyarray(values), allow_pickle=False)


_RESULT_REQUIRED = ("x", "y", "u", "v", "valid")
_RESULT_OPTIONAL = ("status", "zncc", "iterations", "meta") + GRADIENT_NAMES + EXTRA_NAMES
_STRAIN_REQUIRED = ("x", "y", "exx", "eyy", "gxy", "valid")
# e1, e2, angle1, von_mises: principal strains, e1's direction (degrees) and the von Mises
# equivalent, derived from exx, eyy, gxy when written (dicpipe.strain.principal_strains); files
# without them (older ones) load the same
PRINCIPAL_NAMES = ("e1", "e2", "angle1", "von_mises")
_STRAIN_OPTIONAL = ("exy", "meta") + PRINCIPAL_NAMES
# meta keys whose JSON type is fixed by the writers (correlate, strain); others are free
_META_TYPES = {"schema": (str,), "method": (str,), "options": (dict,), "timings": (dict,),
               "inputs": (dict, type(None)), "input": (dict, type(None)), "image_shape": (list,)}
_JSON_NAMES = {dict: "an object", list: "a list", str: "a string", type(None): "null"}


def _refuse(path, kind: str, problem: str) -> InputFileError:
    return InputFileError(f"{kind.capitalize()} file {path} {problem}.")


def _expected(kind: str) -> str:
    return ("the .npz result of dicpipe correlate" if kind == "result" else
            "the .npz strain file of dicpipe strain")


def _read_npz(path: str | os.PathLike, kind: str) -> dict[str, np.ndarray]:
    """All arrays of an .npz archive (no pickles), or one sentence saying what the file is instead."""
    path = Path(path)
    if not path.exists():
        raise _refuse(path, kind, "does not exist")
    if not path.is_file():
        raise _refuse(path, kind, f"is a folder, not {_expected(kind)}")
    if not zipfile.is_zipfile(path):
        raise _refuse(path, kind, f"is {describe_file(path)}, not {_expected(kind)}")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except ValueError as exc:
        problem = ("holds an object (pickled) array, which dicpipe never loads" if "pickle" in str(exc)
                   else f"is a damaged .npz archive ({exc})")
        raise _refuse(path, kind, problem) from None
    except (OSError, zipfile.BadZipFile, EOFError, KeyError, NotImplementedError, RuntimeError) as exc:
        raise _refuse(path, kind, f"is a damaged .npz archive ({type(exc).__name__}: {exc})") from None
    return arrays


def _check_names(arrays: dict, path, kind: str, required: tuple[str, ...], optional: tuple[str, ...]) -> None:
    names = set(arrays)
    missing = [name for name in required if name not in names]
    if missing:
        what = npz_kind(names)
        if what.startswith("a result") or what.startswith("a strain") or what.startswith("a dense"):
            if kind not in what:
                raise _refuse(path, kind, f"is {what}, not {_expected(kind)}")
        raise _refuse(path, kind, f"lacks the arrays {', '.join(missing)} (it has "
                                  f"{', '.join(sorted(names)) or 'none'})")
    unknown = sorted(names - set(required) - set(optional))
    if unknown:
        raise _refuse(path, kind, f"holds arrays that a {kind} file does not have ({', '.join(unknown)})")


def _check_grid_array(arrays: dict, name: str, shape: tuple, path, kind: str, *, dtype_kinds: str) -> None:
    array = arrays[name]
    if array.shape != shape:
        raise _refuse(path, kind, f"has an array {name} of shape {array.shape}, but x has {shape}")
    if array.dtype.kind not in dtype_kinds:
        wanted = {"f": "real numbers", "b": "booleans", "i": "whole numbers", "u": "whole numbers"}
        expected = " or ".join(dict.fromkeys(wanted[k] for k in dtype_kinds))
        raise _refuse(path, kind, f"has an array {name} of type {array.dtype}, where {expected} are needed")


def _check_grid(arrays: dict, path, kind: str, float_names, *, integer_names=()) -> tuple[int, int]:
    """x, y of a 2-D grid, finite; every other array of that shape and of its type."""
    shape = arrays["x"].shape
    if len(shape) != 2:
        raise _refuse(path, kind, f"has x of shape {shape}; a grid of points (2-D: rows x columns) is needed")
    for name in float_names:
        if name in arrays:
            _check_grid_array(arrays, name, shape, path, kind, dtype_kinds="fiu")
    _check_grid_array(arrays, "valid", shape, path, kind, dtype_kinds="biu")
    for name in integer_names:
        if name in arrays:
            _check_grid_array(arrays, name, shape, path, kind, dtype_kinds="iu")
    if not np.isin(arrays["valid"], (0, 1)).all():
        raise _refuse(path, kind, "has a valid array with values other than 0 and 1 (true, false)")
    for name in ("x", "y"):
        if not np.all(np.isfinite(arrays[name])):
            raise _refuse(path, kind, f"has NaN or infinite point positions in {name}")
    return shape


def _check_range(arrays: dict, name: str, dtype, path, kind: str) -> None:
    if name not in arrays:
        return
    info = np.iinfo(dtype)
    values = arrays[name]
    if values.size and (values.min() < info.min or values.max() > info.max):
        raise _refuse(path, kind, f"has {name} codes outside {info.min}..{info.max}")


def _parse_meta(arrays: dict[str, np.ndarray], path, kind: str) -> dict:
    """The ``meta`` JSON object; its keys of fixed type checked (and the schema, naming the file's kind)."""
    if "meta" not in arrays:
        return {}
    raw = arrays["meta"]
    if raw.shape != () or raw.dtype.kind not in "US":
        raise _refuse(path, kind, f"has a meta of type {raw.dtype} and shape {raw.shape}, where one JSON "
                                  f"string is needed")
    text = raw.item()
    if isinstance(text, bytes):
        text = text.decode("utf-8", errors="replace")
    try:
        meta = json.loads(text)
    except (json.JSONDecodeError, RecursionError):
        raise _refuse(path, kind, "has a meta string that is not valid JSON") from None
    if not isinstance(meta, dict):
        raise _refuse(path, kind, "has a meta that is not a JSON object")
    for key, types in _META_TYPES.items():
        if key in meta and not isinstance(meta[key], types):
            expected = " or ".join(_JSON_NAMES[t] for t in types)
            raise _refuse(path, kind, f"has a meta whose {key!r} is not {expected}")
    expected_schema = RESULT_SCHEMA if kind == "result" else STRAIN_SCHEMA
    if "schema" in meta and meta["schema"] != expected_schema:
        raise _refuse(path, kind, f"has the schema {meta['schema']!r}; dicpipe reads {expected_schema!r} here")
    shape = meta.get("image_shape")
    if shape is not None and not (len(shape) == 2 and all(isinstance(n, int) and not isinstance(n, bool)
                                                          and n > 0 for n in shape)):
        raise _refuse(path, kind, "has a meta whose image_shape is not two positive whole numbers")
    return meta


def save_result(path: str | os.PathLike, result: DisplacementField) -> None:
    """Write a :class:`DisplacementField` to ``path`` (``.npz``), atomically."""
    meta = dict(result.meta)
    meta.setdefault("schema", RESULT_SCHEMA)
    arrays = {
        "x": np.asarray(result.x, dtype=np.float64),
        "y": np.asarray(result.y, dtype=np.float64),
        "u": np.asarray(result.u, dtype=np.float64),
        "v": np.asarray(result.v, dtype=np.float64),
        "valid": np.asarray(result.valid, dtype=bool),
        "status": np.asarray(result.status, dtype=np.int8),
        "zncc": np.asarray(result.zncc, dtype=np.float64),
        "iterations": np.asarray(result.iterations, dtype=np.int16),
        "meta": np.array(meta_to_json(meta)),
    }
    if result.gradients is not None:
        for name in GRADIENT_NAMES:
            arrays[name] = np.asarray(result.gradients[name], dtype=np.float64)
    for name, values in result.extras.items():
        if name not in EXTRA_NAMES:
            msg = f"Unknown extra result array {name!r}; known: {', '.join(EXTRA_NAMES)}."
            raise ValueError(msg)
        arrays[name] = np.asarray(values, dtype=np.float64)
    _write_npz(path, arrays)


def load_result(path: str | os.PathLike) -> DisplacementField:
    """Read and check a result file written by :func:`save_result` (or by another tool, same keys).

    The one reader of result files for every command: it checks the whole schema (array
    names, types and shapes, ``meta`` a JSON object) before anything is computed.

    Raises
    ------
    InputFileError
        One sentence: the file is missing, is another kind of file (named, e.g. a truth
        sidecar, an image or a strain file), or breaks the schema (which array, and how).
    """
    arrays = _read_npz(path, "result")
    _check_names(arrays, path, "result", _RESULT_REQUIRED, _RESULT_OPTIONAL)
    float_names = ("y", "u", "v", "zncc") + GRADIENT_NAMES + EXTRA_NAMES
    shape = _check_grid(arrays, path, "result", float_names, integer_names=("status", "iterations"))
    _check_range(arrays, "status", np.int8, path, "result")
    _check_range(arrays, "iterations", np.int16, path, "result")
    present = [name for name in GRADIENT_NAMES if name in arrays]
    if present and len(present) != len(GRADIENT_NAMES):
        absent = [name for name in GRADIENT_NAMES if name not in arrays]
        raise _refuse(path, "result", f"has the gradients {', '.join(present)} but not {', '.join(absent)}")
    meta = _parse_meta(arrays, path, "result")
    valid = arrays["valid"].astype(bool)
    for name in ("u", "v"):
        if not np.all(np.isfinite(arrays[name][valid])):
            raise _refuse(path, "result", f"has NaN or infinite {name} values at points marked valid")
    gradients = None
    if present:
        gradients = {name: arrays[name].astype(np.float64) for name in GRADIENT_NAMES}
    extras = {name: arrays[name].astype(np.float64) for name in EXTRA_NAMES if name in arrays}
    return DisplacementField(
        x=arrays["x"].astype(np.float64),
        y=arrays["y"].astype(np.float64),
        u=arrays["u"].astype(np.float64),
        v=arrays["v"].astype(np.float64),
        valid=valid,
        status=arrays.get("status", np.where(valid, 0, 4)).astype(np.int8),
        zncc=arrays.get("zncc", np.full(shape, np.nan)).astype(np.float64),
        iterations=arrays.get("iterations", np.zeros(shape)).astype(np.int16),
        gradients=gradients,
        meta=meta,
        extras=extras,
    )


def save_strain(path: str | os.PathLike, strain: StrainField) -> None:
    """Write a :class:`StrainField` to ``path`` (``.npz``), atomically."""
    meta = dict(strain.meta)
    meta.setdefault("schema", STRAIN_SCHEMA)
    arrays = {
        "x": np.asarray(strain.x, dtype=np.float64),
        "y": np.asarray(strain.y, dtype=np.float64),
        "exx": np.asarray(strain.exx, dtype=np.float64),
        "eyy": np.asarray(strain.eyy, dtype=np.float64),
        "gxy": np.asarray(strain.gxy, dtype=np.float64),
        "exy": np.asarray(strain.exy, dtype=np.float64),
        "valid": np.asarray(strain.valid, dtype=bool),
        "meta": np.array(meta_to_json(meta)),
    }
    from dicpipe.strain import principal_strains

    for name, values in principal_strains(strain.exx, strain.eyy, strain.gxy).items():
        arrays[name] = np.where(arrays["valid"], values, np.nan)
    _write_npz(path, arrays)


def load_strain(path: str | os.PathLike) -> StrainField:
    """Read and check a strain file written by :func:`save_strain` (same checks as :func:`load_result`)."""
    arrays = _read_npz(path, "strain")
    _check_names(arrays, path, "strain", _STRAIN_REQUIRED, _STRAIN_OPTIONAL)
    _check_grid(arrays, path, "strain", ("y", "exx", "eyy", "gxy", "exy") + PRINCIPAL_NAMES)
    meta = _parse_meta(arrays, path, "strain")
    meta.setdefault("measure", "small")  # files written before measures were recorded hold small strain
    return StrainField(
        x=arrays["x"].astype(np.float64),
        y=arrays["y"].astype(np.float64),
        exx=arrays["exx"].astype(np.float64),
        eyy=arrays["eyy"].astype(np.float64),
        gxy=arrays["gxy"].astype(np.float64),
        valid=arrays["valid"].astype(bool),
        meta=meta,
    )
