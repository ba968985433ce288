"""Physical units: lengths with a unit, and the scale (length per pixel) of a set of images.

A scale is stored as a small JSON object, in ``scale.json`` files written by
``dicpipe calibrate`` and in a result's ``meta["scale"]``::

    {"schema": "dicpipe.scale/1", "pixel_size": 0.0125, "unit": "mm", "how": "..."}

``pixel_size`` is the length of one pixel in ``unit``, the same along x and y (square
pixels, a camera looking square-on at a flat specimen: the usual 2-D DIC assumption,
Sutton, Orteu & Schreier, *Image Correlation for Shape, Motion and Deformation
Measurements*, Springer 2009, ch. 6). Strains are ratios of lengths, so a scale changes
displacements and coordinates only, never a strain.
"""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path

from dicpipe.errors import InputFileError, ParameterError

SCALE_SCHEMA = "dicpipe.scale/1"

#: Metres per unit, for the units dicpipe accepts.
METRES_PER_UNIT = {"m": 1.0, "mm": 1e-3, "um": 1e-6, "in": 0.0254}
_ALIASES = {"µm": "um", "μm": "um", "micron": "um", "microns": "um", "inch": "in", '"': "in"}
_LENGTH = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*([^\d\s.+-][^\s]*)?\s*$")


def parse_length(text: str, option: str = "length") -> tuple[float, str]:
    """Parse a positive length with its unit, e.g. ``"50mm"``, ``"0.0125 mm"``, ``"2in"``.

    Parameters
    ----------
    text : str
        A number followed by one of ``m, mm, um`` (also ``µm``, ``micron``) or ``in``.
    option : str
        The option's name, for the error message.

    Returns
    -------
    (float, str)
        The value and the unit's canonical name (``"mm"``, ``"um"``, ``"m"``, ``"in"``).

    Raises
    ------
    ParameterError
        No unit, an unknown unit, or a value that is not a positive finite number.

    Examples
    --------
    >>> parse_length("50mm")
    (50.0, 'mm')
    >>> parse_length("12.5 µm")
    (12.5, 'um')
    """
    match = _LENGTH.match(str(text))
    units = ", ".join(METRES_PER_UNIT)
    if match is None:
        msg = f"{option} must be a number with a unit ({units}), such as 50mm, not {text!r}."
        raise ParameterError(msg)
    value = float(match.group(1))
    unit = match.group(2)
    if unit is None:
        msg = f"{option} {text!r} has no unit; write it as {match.group(1)}mm (or {units})."
        raise ParameterError(msg)
    unit = _ALIASES.get(unit, unit)
    if unit not in METRES_PER_UNIT:
        msg = f"{option} {text!r}: unknown unit {match.group(2)!r}; use one of {units}."
        raise ParameterError(msg)
    if not (math.isfinite(value) and value > 0):
        msg = f"{option} must be a positive length, not {text!r}."
        raise ParameterError(msg)
    return value, unit


def convert(value: float, unit: str, to: str) -> float:
    """``value`` in ``unit`` expressed in ``to`` (both names of :data:`METRES_PER_UNIT`)."""
    return value * METRES_PER_UNIT[unit] / METRES_PER_UNIT[to]


def make_scale(pixel_size: float, unit: str, how: str) -> dict:
    """A scale record (see the module docstring)."""
    return {"schema": SCALE_SCHEMA, "pixel_size": float(pixel_size), "unit": unit, "how": how}


def scale_from_pixel_size(text: str) -> dict:
    """The scale given directly by ``--pixel-size 0.0125mm``."""
    value, unit = parse_length(text, "--pixel-size")
    return make_scale(value, unit, f"given: pixel size {text}")


def scale_from_points(points: tuple[float, float, float, float], distance: str) -> dict:
    """The scale from two image points a known distance apart (``calibrate --points --distance``).

    Parameters
    ----------
    points : (x0, y0, x1, y1)
        The two marks in the reference image (px; x = column, y = row).
    distance : str
        Their real distance with its unit, e.g. ``"50mm"``.

    Returns
    -------
    dict
        The scale record, with ``points``, ``distance_px`` and ``distance`` kept.

    Raises
    ------
    ParameterError
        Coincident points or a bad distance.

    Examples
    --------
    >>> s = scale_from_points((100, 50, 500, 350), "50mm")
    >>> s["pixel_size"], s["unit"]
    (0.1, 'mm')
    """
    x0, y0, x1, y1 = (float(p) for p in points)
    value, unit = parse_length(distance, "--distance")
    pixels = math.hypot(x1 - x0, y1 - y0)
    if not (math.isfinite(pixels) and pixels >= 1.0):
        msg = (f"--points {x0:g},{y0:g},{x1:g},{y1:g} are less than one pixel apart; give two marks "
               f"a known distance apart.")
        raise ParameterError(msg)
    scale = make_scale(value / pixels, unit, f"calibrated: {distance} between ({x0:g}, {y0:g}) and "
                                             f"({x1:g}, {y1:g}) px, {pixels:.3f} px apart")
    scale.update(points=[x0, y0, x1, y1], distance_px=pixels, distance=value)
    return scale


def check_scale(scale: object, where: str) -> dict:
    """A scale record read from ``where``, checked: positive finite pixel size, known unit."""
    if not isinstance(scale, dict):
        msg = f"{where} does not hold a scale (a JSON object with pixel_size and unit)."
        raise InputFileError(msg)
    size, unit = scale.get("pixel_size"), scale.get("unit")
    if isinstance(size, bool) or not isinstance(size, (int, float)) or not (math.isfinite(size) and size > 0):
        msg = f"{where} has no positive pixel_size (the length of one pixel)."
        raise InputFileError(msg)
    if unit not in METRES_PER_UNIT:
        msg = f"{where} has the unit {unit!r}; dicpipe knows {', '.join(METRES_PER_UNIT)}."
        raise InputFileError(msg)
    return scale


def read_scale(path: str | os.PathLike) -> dict:
    """Read a ``scale.json`` written by ``dicpipe calibrate``."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        msg = f"Scale file {path} does not exist (make one with dicpipe calibrate)."
        raise InputFileError(msg) from None
    except (OSError, UnicodeDecodeError) as exc:
        msg = f"Scale file {path} cannot be read ({getattr(exc, 'strerror', None) or exc})."
        raise InputFileError(msg) from None
    try:
        scale = json.loads(text)
    except json.JSONDecodeError:
        msg = f"Scale file {path} is not JSON (make one with dicpipe calibrate)."
        raise InputFileError(msg) from None
    return check_scale(scale, f"Scale file {path}")


def resolve_scale(scale_path: str | os.PathLike | None, pixel_size: str | None) -> dict | None:
    """The scale given by ``--scale FILE`` or ``--pixel-size LENGTH`` (not both), or None."""
    if scale_path is not None and pixel_size is not None:
        msg = "Give --scale or --pixel-size, not both."
        raise ParameterError(msg)
    if scale_path is not None:
        return read_scale(scale_path)
    if pixel_size is not None:
        return scale_from_pixel_size(pixel_size)
    return None


def scale_of(meta: dict, override: dict | None = None) -> dict | None:
    """The scale to use for a result: ``override`` (a command's ``--scale``), else its meta's, else None."""
    if override is not None:
        return override
    scale = meta.get("scale") if isinstance(meta, dict) else None
    if scale is None:
        source = meta.get("source") if isinstance(meta, dict) else None
        scale = source.get("scale") if isinstance(source, dict) else None
    if scale is None:
        return None
    return check_scale(scale, "The result's meta")


def _scaled(value, factor: float):
    """Every number in a nest of dicts and lists multiplied by ``factor`` (None and booleans kept)."""
    if isinstance(value, dict):
        return {key: _scaled(item, factor) for key, item in value.items()}
    if isinstance(value, list):
        return [_scaled(item, factor) for item in value]
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return value * factor
    return value


def add_lengths_in_unit(report: dict, scale: dict | None) -> dict:
    """Give a score report's displacement figures (px) in the scale's unit too, beside the pixels.

    Adds ``report["scale"]`` and ``report["in_unit"]``: the ``displacement`` section (errors of
    u, v and the end-to-end error, scored against a truth) and the ``u``, ``v`` statistics of
    ``fields`` (``--truth none``), every figure multiplied by the pixel size. Strains are
    ratios and are left alone. Without a scale the report is returned unchanged.
    """
    if scale is None:
        return report
    size = scale["pixel_size"]
    in_unit = {"unit": scale["unit"], "pixel_size": size}
    if isinstance(report.get("displacement"), dict):
        in_unit["displacement"] = _scaled(report["displacement"], size)
    fields = report.get("fields")
    if isinstance(fields, dict):
        in_unit["fields"] = {name: _scaled(fields[name], size) for name in ("u", "v") if name in fields}
    report["scale"] = scale
    report["in_unit"] = in_unit
    return report
