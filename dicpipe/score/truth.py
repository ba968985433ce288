"""The true displacement at the measurement points: sidecars, named fields and tables.

A :class:`Truth` gives ``u, v`` (px) and, where known, the four displacement
gradients at any reference point ``(x, y)`` (x = column, y = row down, Lagrangian,
docs/conventions.md). It is evaluated at the *exact* positions of a result's points,
never at pixel centres of a resampled grid.

Where a truth comes from (the ``--truth`` option of ``dicpipe score``):

``PATH.json``
    A ground-truth sidecar written by ``dicpipe simulate`` (schema ``dicpipe.truth/1``):
    the analytic field of the simulator, with its exact gradients.
``NAME:key=value,...``
    Any displacement field of :mod:`dicpipe.simulate.fields` with its parameters, for
    images made elsewhere with a known imposed field: ``translation:u=0.5,v=0.5``,
    ``affine:exx=0.01,...``, ``"expression:u=0.1*sin(x/10),v=0"``.
``table:PATH.csv[,u=COLUMN][,v=COLUMN][,exx=COLUMN][,eyy=COLUMN]``
    A CSV table with a header row, as the DIC Challenge publishes its truth:

    * one-dimensional: u and/or v against ``x`` (a column named ``x``/``x_px``) or
      against ``y`` (``y``/``y_px``/``y_reference_px``), interpolated linearly
      between rows; a component absent from the table is zero (the Challenge's
      one-dimensional samples impose one component only). Optional gradient columns
      (``exx``/``dudx`` for a u(x) table, ``eyy``/``dvdy`` for v(y); a name ending in
      ``microstrain`` is read in 1e-6) give the truth's gradients; without them the
      truth has no gradients and strain is not scored. A table indexed by the
      deformed position (``y_deformed_px``: Eulerian) is refused.
    * per file: a ``file`` column matched to the deformed image's name in the
      result's meta, with a constant shift (``u_px, v_px``) or an affine map
      ``u = u0 + dudx (x - xa) + dudy (y - ya)``, ``v = v0 + dvdx (x - xa) + dvdy (y - ya)``
      (columns ``u0_px, v0_px, dudx, dudy, dvdx, dvdy`` or ``exx, eyy``, and anchors
      ``x_anchor_px, y_anchor_px``).

    When a table has several candidate columns (one per load step, e.g. ``u_L1_px,
    u_L3_px, u_L5_px``), the one whose tag (``L3``) occurs in the deformed image's
    file name is used; or name it, e.g. ``table:truth.csv,u=u_L3_px``.

Points outside the truth's range raise :class:`~dicpipe.errors.SidecarError`
("the truth does not cover the points"): extrapolation would invent the truth.
"""

from __future__ import annotations

import csv
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from dicpipe.errors import DicpipeError, InputFileError, ParameterError, SidecarError
from dicpipe.fields import GRADIENT_NAMES
from dicpipe.io.filekinds import describe_file
from dicpipe.io.images import sha256_file
from dicpipe.io.sidecar import field_from_sidecar, read_sidecar
from dicpipe.simulate.fields import make_field


@dataclass
class TruthValues:
    """The truth at a set of points: ``u, v`` (px) and gradients (None if unknown)."""

    u: np.ndarray
    v: np.ndarray
    gradients: dict[str, np.ndarray] | None


@dataclass
class Truth:
    """A ground truth that can be evaluated at any reference point.

    Attributes
    ----------
    kind : str
        ``"sidecar"``, ``"field"``, ``"table"`` or ``"file-table"``.
    description : str
        What it is, for the report (e.g. ``"translation u=0.5, v=0.5"``).
    function : callable
        ``function(x, y) -> TruthValues``.
    has_gradients : bool
        Whether the truth knows its gradients (strain can be scored).
    image_size : tuple of int or None
        ``(width, height)`` of the images the truth was made for, if known.
    noise_sigma : float or None
        Camera noise std in grey levels (a simulate sidecar's camera), if known.
    coverage : tuple of float or None
        ``(x_min, x_max, y_min, y_max)`` where the truth is defined (None: everywhere).
    notes : list of str
        Remarks for the report (assumptions made).
    info : dict
        Extra provenance (file, checksum, field name and parameters).
    """

    kind: str
    description: str
    function: Callable[[np.ndarray, np.ndarray], TruthValues]
    has_gradients: bool
    image_size: tuple[int, int] | None = None
    noise_sigma: float | None = None
    coverage: tuple[float, float, float, float] | None = None
    notes: list[str] = field(default_factory=list)
    info: dict[str, Any] = field(default_factory=dict)

    def evaluate(self, x: np.ndarray, y: np.ndarray) -> TruthValues:
        """The truth at the points ``(x, y)`` (any shape; NaN positions give NaN)."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        self.check_covers(x, y)
        return self.function(x, y)

    def check_covers(self, x: np.ndarray, y: np.ndarray) -> None:
        """Raise SidecarError if some finite point lies outside :attr:`coverage`."""
        if self.coverage is None:
            return
        x_min, x_max, y_min, y_max = self.coverage
        finite = np.isfinite(x) & np.isfinite(y)
        if not finite.any():
            return
        xs, ys = x[finite], y[finite]
        tol = 1e-9
        if xs.min() < x_min - tol or xs.max() > x_max + tol or ys.min() < y_min - tol or ys.max() > y_max + tol:
            msg = (f"The truth ({self.description}) does not cover the points: it is defined for "
                   f"x in [{x_min:g}, {x_max:g}], y in [{y_min:g}, {y_max:g}] px, the result has points at "
                   f"x in [{xs.min():g}, {xs.max():g}], y in [{ys.min():g}, {ys.max():g}] px "
                   f"(a result from other images, or a truth for another image size?).")
            raise SidecarError(msg)


def truth_from_model(model: Any, *, kind: str, description: str, image_size=None, noise_sigma=None,
                     coverage=None, info=None) -> Truth:
    """Wrap an analytic field (``model.evaluate(x, y)`` with u, v, dudx, ...) as a Truth."""

    def function(x: np.ndarray, y: np.ndarray) -> TruthValues:
        values = model.evaluate(x, y)
        grads = {name: np.broadcast_to(np.asarray(getattr(values, name), dtype=np.float64), x.shape).copy()
                 for name in GRADIENT_NAMES}
        return TruthValues(
            u=np.broadcast_to(np.asarray(values.u, dtype=np.float64), x.shape).copy(),
            v=np.broadcast_to(np.asarray(values.v, dtype=np.float64), x.shape).copy(),
            gradients=grads,
        )

    return Truth(kind=kind, description=description, function=function, has_gradients=True,
                 image_size=image_size, noise_sigma=noise_sigma, coverage=coverage, info=info or {})


def affine_truth(*, u0: float = 0.0, v0: float = 0.0, dudx: float = 0.0, dudy: float = 0.0,
                 dvdx: float = 0.0, dvdy: float = 0.0, x_anchor: float = 0.0, y_anchor: float = 0.0,
                 description: str | None = None, kind: str = "field") -> Truth:
    """A truth ``u = u0 + dudx (x - xa) + dudy (y - ya)``, likewise v (px); exact gradients."""
    params = dict(u0=u0, v0=v0, dudx=dudx, dudy=dudy, dvdx=dvdx, dvdy=dvdy, x_anchor=x_anchor,
                  y_anchor=y_anchor)

    def function(x: np.ndarray, y: np.ndarray) -> TruthValues:
        dx = x - x_anchor
        dy = y - y_anchor
        grads = {name: np.full(x.shape, float(params[name])) for name in GRADIENT_NAMES}
        return TruthValues(u=u0 + dudx * dx + dudy * dy, v=v0 + dvdx * dx + dvdy * dy, gradients=grads)

    if description is None:
        description = "affine " + ", ".join(f"{k}={v:g}" for k, v in params.items() if v)
    return Truth(kind=kind, description=description, function=function, has_gradients=True,
                 info={"params": params})


# --------------------------------------------------------------------------- parsing


def split_params(text: str) -> dict[str, str]:
    """Split ``a=1,b=sin(x, y),c=2`` at top-level commas into ``{key: text}``."""
    parts: list[str] = []
    depth = 0
    current = ""
    for char in text:
        if char in "([":
            depth += 1
        elif char in ")]":
            depth -= 1
        if char == "," and depth == 0:
            parts.append(current)
            current = ""
        else:
            current += char
    parts.append(current)
    params: dict[str, str] = {}
    for part in parts:
        part = part.strip()
        if not part:
            continue
        if "=" not in part:
            msg = f"Truth parameter {part!r} is not of the form name=value (e.g. u=0.5)."
            raise ParameterError(msg)
        key, value = part.split("=", 1)
        params[key.strip()] = value.strip()
    return params


def _tokens(name: str) -> set[str]:
    return {t.lower() for t in re.split(r"[^A-Za-z0-9.]+", Path(name).stem) if t}


def _number(text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        msg = f"{what} must be a number, not {text!r}."
        raise ParameterError(msg) from None
    if not math.isfinite(value):
        msg = f"{what} must be finite, not {text!r}."
        raise ParameterError(msg)
    return value


def read_truth(spec: str, *, result_meta: dict | None = None, image_size: tuple[int, int] | None = None) -> Truth:
    """Build a :class:`Truth` from a ``--truth`` description (see the module docstring).

    Parameters
    ----------
    spec : str
        A sidecar path, ``NAME:params`` or ``table:PATH[,options]``.
    result_meta : dict, optional
        The result's meta: the deformed image's name picks a row or column of a table.
    image_size : tuple of int, optional
        ``(width, height)`` of the images, passed to named fields that need it.

    Raises
    ------
    SidecarError, InputFileError, ParameterError
        One sentence naming the bad file, column or parameter.
    """
    result_meta = result_meta or {}
    spec = spec.strip()
    head, sep, rest = spec.partition(":")
    if sep and head.lower() == "table":
        return _read_table(rest, result_meta)
    if sep and re.fullmatch(r"[A-Za-z_][A-Za-z0-9_-]*", head) and len(head) > 1:
        return _named_field(head, rest, image_size=image_size, result_meta=result_meta)
    return _read_sidecar_truth(Path(spec))


def truth_input_paths(spec: str) -> list[Path]:
    """The files a ``--truth`` description reads (a sidecar or a table), for the output checks."""
    spec = spec.strip()
    head, sep, rest = spec.partition(":")
    if sep and head.lower() == "table":
        name = rest.partition(",")[0].strip()
        return [Path(name)] if name else []
    if (sep and re.fullmatch(r"[A-Za-z_][A-Za-z0-9_-]*", head) and len(head) > 1) or spec.lower() == "none":
        return []
    return [Path(spec)]


def _read_sidecar_truth(path: Path) -> Truth:
    if not path.is_file():
        shown = str(path) if str(path).isprintable() else repr(str(path))
        msg = (f"Truth {shown} is neither an existing sidecar file nor a description such as "
               f"translation:u=0.5,v=0.5 or table:truth.csv.")
        raise SidecarError(msg)
    _check_sidecar_kind(path)
    sidecar = read_sidecar(path)
    model = field_from_sidecar(sidecar)
    width, height = _sidecar_size(sidecar)
    field_info = sidecar.get("field", {}) if isinstance(sidecar.get("field"), dict) else {}
    name = field_info.get("name", "field")
    params = field_info.get("params", {})
    description = f"sidecar {path.name}: {name} " + ", ".join(
        f"{k}={v:.6g}" if isinstance(v, float) else f"{k}={v}" for k, v in params.items())
    coverage = None
    if width and height:
        coverage = (-0.5, width - 0.5, -0.5, height - 0.5)
    return truth_from_model(
        model, kind="sidecar", description=description.strip(), image_size=(width, height) if width else None,
        noise_sigma=_sidecar_noise(sidecar), coverage=coverage,
        info={"file": str(path), "sha256": sha256_file(path), "field": name, "params": params},
    )


TRUTH_FORMS = ("a sidecar of dicpipe simulate (truth.json), a field such as translation:u=0.5,v=0.5, "
               "or a table as table:FILE.csv")


def _check_sidecar_kind(path: Path) -> None:
    """Refuse, naming the truth forms, a file given as a sidecar that is not JSON (a table, image, result)."""
    kind = describe_file(path)
    if "JSON" in kind:  # read_sidecar says what is wrong inside
        return
    hint = f"; a table is given as table:{path}" if kind == "a CSV table" else ""
    msg = f"Truth {path} is {kind}, not a truth: give {TRUTH_FORMS}{hint}."
    raise SidecarError(msg)


def _sidecar_size(sidecar: dict) -> tuple[int | None, int | None]:
    for source in (sidecar.get("image"), sidecar.get("images"), sidecar):
        if isinstance(source, dict) and "width" in source and "height" in source:
            return int(source["width"]), int(source["height"])
    return None, None


def _sidecar_noise(sidecar: dict) -> float | None:
    camera = sidecar.get("camera")
    if not isinstance(camera, dict):
        return None
    for key in ("noise_sigma", "noise_std", "sigma", "noise"):
        value = camera.get(key)
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        if isinstance(value, dict):
            for sub in ("sigma", "std"):
                if isinstance(value.get(sub), (int, float)):
                    return float(value[sub])
    return None


def _named_field(name: str, text: str, *, image_size, result_meta) -> Truth:
    raw = split_params(text)
    params: dict[str, Any] = {}
    for key, value in raw.items():
        try:
            params[key] = float(value)
        except ValueError:
            params[key] = value
    width, height = image_size or _meta_size(result_meta) or (None, None)
    size_note = None
    size_keys = {"affine": ("x0", "y0"), "rotation": ("x0", "y0"), "sinusoid": ("period",),
                 "cantilever": ("px_per_mm", "axis_row", "max_displacement")}
    needs_size = any(key not in params for key in size_keys.get(name, ()))
    if not width or not height:
        width = height = 1
        size_note = None if not needs_size else (f"the image size is unknown (no --images, none in the result's meta): defaults of field "
                     f"{name} that depend on it (such as the centre) were taken for a 1 x 1 px image; give them "
                     f"explicitly")
    try:
        model = make_field(name, params, width=width, height=height)
    except DicpipeError as exc:
        shown = text if len(text) <= 80 else text[:77] + "..."
        msg = f"--truth {name}:{shown}: {exc}"
        raise SidecarError(msg) from None
    description = f"{name} " + ", ".join(f"{k}={v}" for k, v in raw.items())
    truth = truth_from_model(model, kind="field", description=description.strip(),
                             info={"field": name, "params": getattr(model, "params", params)})
    if size_note:
        truth.notes.append(size_note)
    return truth


def _meta_size(meta: dict) -> tuple[int, int] | None:
    """``(width, height)`` of the reference image from a result's meta, if recorded."""
    candidates = [meta]
    for key in ("image", "reference", "images", "inputs"):
        if isinstance(meta.get(key), dict):
            candidates.append(meta[key])
            if isinstance(meta[key].get("reference"), dict):
                candidates.append(meta[key]["reference"])
    for source in candidates:
        if "width" in source and "height" in source:
            try:
                return int(source["width"]), int(source["height"])
            except (TypeError, ValueError):
                continue
        if "image_width" in source and "image_height" in source:
            return int(source["image_width"]), int(source["image_height"])
        for key in ("image_shape", "shape"):
            shape = source.get(key)
            if isinstance(shape, (list, tuple)) and len(shape) == 2:
                return int(shape[1]), int(shape[0])
    return None


def deformed_name(meta: dict) -> str | None:
    """The deformed image's file name recorded in a result's meta, if any."""
    path = image_paths(meta)[1]
    return Path(path).name if path else None


def image_paths(meta: dict) -> tuple[str | None, str | None]:
    """``(reference, deformed)`` image paths recorded in a result's meta (None if absent)."""
    found = []
    for role in ("reference", "deformed"):
        value = None
        for source in (meta.get("inputs"), meta.get("images"), meta):
            if not isinstance(source, dict):
                continue
            item = source.get(role, source.get(f"{role}_image", source.get(f"{role}_path")))
            if isinstance(item, dict):
                item = item.get("path", item.get("file", item.get("name")))
            if isinstance(item, str):
                value = item
                break
        found.append(value)
    return found[0], found[1]


# --------------------------------------------------------------------------- tables


def _read_csv(path: Path) -> tuple[list[str], list[list[str]]]:
    if not path.is_file():
        msg = f"Truth table {path} does not exist."
        raise InputFileError(msg)
    try:
        with open(path, newline="", encoding="utf-8-sig") as handle:
            rows = [row for row in csv.reader(handle) if row and any(cell.strip() for cell in row)]
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        msg = f"Truth table {path} cannot be read as CSV ({exc})."
        raise InputFileError(msg) from None
    if len(rows) < 2:
        msg = f"Truth table {path} has no data rows under a header."
        raise SidecarError(msg)
    header = [cell.strip() for cell in rows[0]]
    if all(_is_number(cell) for cell in header):
        msg = (f"Truth table {path} has no header row; add one naming the columns "
               f"(e.g. x_px,u_px or file,u_px,v_px).")
        raise SidecarError(msg)
    return header, rows[1:]


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _read_table(text: str, result_meta: dict) -> Truth:
    path_text, _, options_text = text.partition(",")
    if not path_text.strip():
        msg = "--truth table: needs a CSV file after the colon, e.g. table:ground_truth.csv."
        raise SidecarError(msg)
    path = Path(path_text.strip())
    options = split_params(options_text) if options_text else {}
    header, rows = _read_csv(path)
    lower = [name.lower() for name in header]
    info = {"file": str(path), "sha256": sha256_file(path)}
    if "file" in lower:
        return _file_table(path, header, rows, result_meta, info)
    return _profile_table(path, header, rows, options, result_meta, info)


def _file_table(path: Path, header, rows, result_meta, info) -> Truth:
    lower = [name.lower() for name in header]
    name = deformed_name(result_meta)
    if name is None:
        msg = (f"Truth table {path} lists one truth per file, but the result's meta does not name its deformed "
               f"image; pass --truth translation:u=...,v=... instead.")
        raise SidecarError(msg)
    file_col = lower.index("file")
    _check_row_lengths(path, header, rows)
    matches = [row for row in rows if Path(row[file_col].strip()).name == name]
    if not matches:
        names = ", ".join(Path(row[file_col]).name for row in rows[:6])
        msg = f"Truth table {path} has no row for the deformed image {name!r} (it lists {names}, ...)."
        raise SidecarError(msg)
    row = dict(zip(lower, (cell.strip() for cell in matches[0])))

    def get(*keys: str) -> float:
        for key in keys:
            if key in row and row[key] != "":
                return _number(row[key], f"Column {key} of {path}")
        return 0.0

    known = {"file", "role", "u_px", "v_px", "u", "v", "u0_px", "v0_px", "u0", "v0", "dudx", "dudy", "dvdx",
             "dvdy", "exx", "eyy", "x_anchor_px", "y_anchor_px", "x_anchor", "y_anchor"}
    displacement_cols = {"u_px", "v_px", "u", "v", "u0_px", "v0_px", "u0", "v0", "dudx", "dudy", "dvdx", "dvdy",
                         "exx", "eyy"}
    if not displacement_cols & set(row):
        msg = (f"Truth table {path} has the columns {', '.join(header)}; a per-file table needs u_px, v_px "
               f"(shift) or u0_px, v0_px, dudx, dudy, dvdx, dvdy (affine).")
        raise SidecarError(msg)
    unknown = sorted(set(row) - known)
    truth = affine_truth(
        u0=get("u_px", "u0_px", "u", "u0"), v0=get("v_px", "v0_px", "v", "v0"),
        dudx=get("dudx", "exx"), dudy=get("dudy"), dvdx=get("dvdx"), dvdy=get("dvdy", "eyy"),
        x_anchor=get("x_anchor_px", "x_anchor"), y_anchor=get("y_anchor_px", "y_anchor"), kind="file-table",
    )
    truth.description = f"table {path.name}, row {name}: " + truth.description.removeprefix("affine ")
    if truth.description.endswith(": "):
        truth.description += "no motion"
    truth.info.update(info, row=name)
    if unknown:
        truth.notes.append(f"columns ignored: {', '.join(unknown)}")
    return truth


_X_NAMES = ("x", "x_px", "x_reference_px", "x_ref_px")
_Y_NAMES = ("y", "y_px", "y_reference_px", "y_ref_px")


def _profile_table(path: Path, header, rows, options, result_meta, info) -> Truth:
    """A one-dimensional table: u and/or v (and a gradient) against x or y, interpolated linearly."""
    lower = [name.lower() for name in header]
    axis, axis_col = _profile_axis(path, header, lower)
    data = _numeric_rows(path, header, rows)
    position = data[:, axis_col]
    order = np.argsort(position, kind="stable")
    data, position = data[order], position[order]
    if np.any(np.diff(position) <= 0):
        msg = f"Truth table {path}: column {header[axis_col]} repeats a value; one row per position is needed."
        raise SidecarError(msg)
    tag_tokens = _tokens(deformed_name(result_meta) or "")
    u_col = _pick_column(path, header, options, "u", axis_col, tag_tokens)
    v_col = _pick_column(path, header, options, "v", axis_col, tag_tokens)
    if u_col is None and v_col is None:
        msg = (f"Truth table {path} has the columns {', '.join(header)}; it needs a u or v column "
               f"(named u, u_px, u_<tag>_px, ...).")
        raise SidecarError(msg)
    unknown = [k for k in options if k not in ("u", "v", "exx", "eyy", "dudx", "dvdy")]
    if unknown:
        msg = f"Unknown table option {unknown[0]!r}; use u=, v=, exx= or eyy= with a column name."
        raise ParameterError(msg)
    grad_col = _gradient_column(path, header, options, axis, u_col, v_col)
    scale = 1e-6 if grad_col is not None and "microstrain" in lower[grad_col] else 1.0
    u_values = data[:, u_col] if u_col is not None else None
    v_values = data[:, v_col] if v_col is not None else None
    g_values = data[:, grad_col] * scale if grad_col is not None else None
    notes = []
    if u_col is None:
        notes.append("u is not in the table: taken as 0")
    if v_col is None:
        notes.append("v is not in the table: taken as 0")
    if g_values is None:
        notes.append("the table gives no gradients: strain is not scored")
    lo, hi = float(position[0]), float(position[-1])
    function = _profile_function(axis, position, u_values, v_values, g_values)
    used = [header[i] for i in (u_col, v_col, grad_col) if i is not None]
    description = f"table {path.name}: {', '.join(used)} against {header[axis_col]}"
    coverage = (lo, hi, -np.inf, np.inf) if axis == "x" else (-np.inf, np.inf, lo, hi)
    info.update(columns=used, axis=header[axis_col])
    return Truth(kind="table", description=description, function=function, has_gradients=g_values is not None,
                 coverage=coverage, notes=notes, info=info)


def _profile_axis(path: Path, header: list[str], lower: list[str]) -> tuple[str, int]:
    """``("x" or "y", column)`` of the position column; SidecarError without one (or for an Eulerian table)."""
    for candidate, names in (("x", _X_NAMES), ("y", _Y_NAMES)):
        for name in names:
            if name in lower:
                return candidate, lower.index(name)
    eulerian = [h for h in header if "deformed" in h.lower() or "eulerian" in h.lower()]
    if eulerian:
        msg = (f"Truth table {path} is indexed by the deformed position ({eulerian[0]}: Eulerian); dicpipe "
               f"scores at reference positions, so give a Lagrangian table (indexed by x_px or y_px).")
    else:
        msg = (f"Truth table {path} has the columns {', '.join(header)}; it needs a header with x_px (or y_px) "
               f"and u and/or v columns, or a file column with u_px, v_px.")
    raise SidecarError(msg)


def _pick_column(path: Path, header: list[str], options: dict, component: str, axis_col: int,
                 tag_tokens: set[str]) -> int | None:
    """The column of ``component`` (u or v): named by the option, the only one, or the one whose tag
    occurs in the deformed image's name; None if the table has none."""
    if component in options:
        wanted = options[component]
        if wanted not in header:
            msg = f"Truth table {path} has no column {wanted!r} (it has {', '.join(header)})."
            raise SidecarError(msg)
        return header.index(wanted)
    lower = [name.lower() for name in header]
    candidates = [i for i, name in enumerate(lower) if i != axis_col and
                  (name == component or name.startswith(component + "_"))]
    if not candidates:
        return None
    if len(candidates) == 1:
        return candidates[0]
    tagged = [i for i in candidates if _column_tags(lower[i]) & tag_tokens]
    if len(tagged) == 1:
        return tagged[0]
    msg = (f"Truth table {path} has several {component} columns ({', '.join(header[i] for i in candidates)}) "
           f"and the deformed image's name does not pick one; name it, e.g. "
           f"--truth table:{path},{component}={header[candidates[0]]}.")
    raise SidecarError(msg)


def _gradient_column(path: Path, header: list[str], options: dict, axis: str, u_col: int | None,
                     v_col: int | None) -> int | None:
    """The gradient column (du/dx of a u(x) table, dv/dy of a v(y) table), or None.

    A table with the other component too would need the cross derivative, so it gives none.
    """
    # a u(x) table knows du/dx; a v(y) table knows dv/dy; the cross terms are zero
    if (axis == "x" and v_col is not None) or (axis == "y" and u_col is not None):
        return None  # the cross derivative (dv/dx or du/dy) would be needed too
    grad_name = "dudx" if axis == "x" else "dvdy"
    strain_alias = "exx" if axis == "x" else "eyy"
    opt = options.get(strain_alias, options.get(grad_name))
    if opt is not None:
        if opt not in header:
            msg = f"Truth table {path} has no column {opt!r} (it has {', '.join(header)})."
            raise SidecarError(msg)
        return header.index(opt)
    lower = [name.lower() for name in header]
    cands = [i for i, name in enumerate(lower)
             if name == grad_name or name == strain_alias or name.startswith(strain_alias + "_")
             or name.startswith(grad_name + "_")]
    main_col = u_col if u_col is not None else v_col
    main_tags = _column_tags(lower[main_col])
    if len(cands) == 1:
        return cands[0]
    same = [i for i in cands if _column_tags(lower[i]) & main_tags]
    return same[0] if len(same) == 1 else None


def _profile_function(axis: str, position: np.ndarray, u_values, v_values, g_values) -> Callable:
    """The truth of a profile table at points: linear interpolation along ``axis`` (zero where a column is absent)."""
    grad_name = "dudx" if axis == "x" else "dvdy"

    def function(x: np.ndarray, y: np.ndarray) -> TruthValues:
        at = x if axis == "x" else y
        zeros = np.zeros(at.shape)
        u = np.interp(at, position, u_values) if u_values is not None else zeros.copy()
        v = np.interp(at, position, v_values) if v_values is not None else zeros.copy()
        u = np.where(np.isfinite(at), u, np.nan)
        v = np.where(np.isfinite(at), v, np.nan)
        grads = None
        if g_values is not None:
            grads = {name: zeros.copy() for name in GRADIENT_NAMES}
            grads[grad_name] = np.where(np.isfinite(at), np.interp(at, position, g_values), np.nan)
        return TruthValues(u=u, v=v, gradients=grads)

    return function


def _check_row_lengths(path: Path, header: list[str], rows: list[list[str]]) -> None:
    """Refuse a data row with fewer or more cells than the header, naming it."""
    for number, row in enumerate(rows, start=1):
        if len(row) != len(header):
            length = "short" if len(row) < len(header) else "long"
            msg = (f"Truth table {path} has a {length} row: data row {number} has {len(row)} cells under a "
                   f"header of {len(header)}.")
            raise SidecarError(msg)


def _numeric_rows(path: Path, header: list[str], rows: list[list[str]]) -> np.ndarray:
    """The table's cells as numbers, one row per data row; a short or long row, or a word, named."""
    values = np.empty((len(rows), len(header)), dtype=np.float64)
    _check_row_lengths(path, header, rows)
    for number, row in enumerate(rows, start=1):
        for column, cell in enumerate(row):
            try:
                values[number - 1, column] = float(cell)
            except ValueError:
                msg = (f"Truth table {path}: data row {number}, column {header[column]} holds {cell.strip()!r}, "
                       f"which is not a number.")
                raise SidecarError(msg) from None
    return values


def _column_tags(name: str) -> set[str]:
    """The distinguishing tags of a column name: ``u_l3_px`` -> {"l3"}."""
    generic = {"u", "v", "px", "exx", "eyy", "dudx", "dvdy", "microstrain", "strain"}
    return {t for t in re.split(r"[^a-z0-9.]+", name.lower()) if t and t not in generic}


def truth_summary(truth: Truth) -> dict[str, Any]:
    """A JSON-ready description of a truth for the report."""
    return {
        "kind": truth.kind,
        "description": truth.description,
        "has_gradients": truth.has_gradients,
        "image_size": list(truth.image_size) if truth.image_size else None,
        "noise_sigma": truth.noise_sigma,
        "notes": list(truth.notes),
        **json.loads(json.dumps(truth.info, default=str)),
    }
