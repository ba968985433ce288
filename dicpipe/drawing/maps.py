"""Colour maps of a grid field over the reference image, and PNG writing.

Every map is a BGR ``uint8`` picture made with OpenCV only (no plotting library):
a title line saying what is shown, the reference image in grey with the field
blended over the measured area (each grid point paints the pixels nearest to it),
invalid points hatched in grey with a legend line, and a colour bar with its scale
and units. Fields use the perceptual VIRIDIS map; signed errors a diverging
blue-white-red map centred on zero (K. Moreland, "Diverging Color Maps for
Scientific Visualization", ISVC 2009, doi:10.1007/978-3-642-10520-3_9); the
end-to-end error, which is never negative, the sequential INFERNO map.

OpenCV is imported in each drawing function, not here: a usage error of ``dicpipe
score`` found after this module is imported then loads no OpenCV
(tests/unit/test_startup.py).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from dicpipe.errors import OutputError

_FONT = 0  # cv2.FONT_HERSHEY_SIMPLEX
COLOUR_OPACITY = 0.6  # opacity of the colours over the image
IMAGE_CONTRAST_UNDER_COLOURS = 0.5  # contrast of the image left under the colours
_INVALID_BGR = (150, 150, 150)
# layout of a map: title strip height, colour bar width, margin (px), text size
_TITLE_H, _BAR_W, _MARGIN = 64, 150, 10
_FONT_SCALE = 0.55


def _diverging_lut() -> np.ndarray:
    """A 256-entry blue-white-red LUT (BGR) for cv2.applyColorMap."""
    # control points (RGB) of a cool-warm diverging map: blue, light grey, red
    stops = np.array([[0.0, 59, 76, 192], [0.25, 141, 176, 254], [0.5, 235, 235, 235],
                      [0.75, 244, 154, 123], [1.0, 180, 4, 38]])
    t = np.linspace(0.0, 1.0, 256)
    rgb = np.stack([np.interp(t, stops[:, 0], stops[:, c]) for c in (1, 2, 3)], axis=1)
    return np.clip(np.rint(rgb[:, ::-1]), 0, 255).astype(np.uint8).reshape(256, 1, 3)


def _colourise(levels: np.ndarray, kind: str) -> np.ndarray:
    """Map uint8 levels to BGR colours."""
    import cv2  # deferred: see the module docstring

    if kind == "diverging":
        return cv2.applyColorMap(levels, _diverging_lut())
    if kind == "sequential":
        return cv2.applyColorMap(levels, cv2.COLORMAP_INFERNO)
    return cv2.applyColorMap(levels, cv2.COLORMAP_VIRIDIS)


def _axis_index(grid_coords: np.ndarray, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index of the nearest grid coordinate for each pixel, and whether it lies in the measured span."""
    coords = np.asarray(grid_coords, dtype=np.float64)
    if coords.size == 1:
        half = 0.5
        return np.zeros(pixels.shape, int), np.abs(pixels - coords[0]) <= half
    mids = (coords[1:] + coords[:-1]) / 2.0
    index = np.searchsorted(mids, pixels)
    first_half = (coords[1] - coords[0]) / 2.0
    last_half = (coords[-1] - coords[-2]) / 2.0
    inside = (pixels >= coords[0] - first_half) & (pixels <= coords[-1] + last_half)
    return index, inside


def _grid_axes(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    xs = np.nanmedian(x, axis=0)
    ys = np.nanmedian(y, axis=1)
    return xs, ys


def _nice(value: float) -> str:
    if value == 0 or not math.isfinite(value):
        return "0"
    if 1e3 <= abs(value) < 1e6:
        return f"{value:.0f}"
    return f"{value:.3g}"


def _text(canvas, text, origin, scale, colour=(20, 20, 20), thickness=1):
    import cv2  # deferred: see the module docstring

    cv2.putText(canvas, text, origin, _FONT, scale, colour, thickness, cv2.LINE_AA)


def _fit(text: str, width: int, scale: float) -> str:
    """Shorten ``text`` with an ellipsis so that it fits in ``width`` pixels."""
    import cv2  # deferred: see the module docstring

    if cv2.getTextSize(text, _FONT, scale, 1)[0][0] <= width:
        return text
    while len(text) > 4 and cv2.getTextSize(text + "...", _FONT, scale, 1)[0][0] > width:
        text = text[:-1]
    return text + "..."


def _hatch(shape: tuple[int, int], spacing: int) -> np.ndarray:
    rows, cols = np.indices(shape)
    return ((rows + cols) % spacing) < max(1, spacing // 3)


def render_map(values: np.ndarray, valid: np.ndarray, x: np.ndarray, y: np.ndarray, *, title: str, units: str,
               kind: str = "field", reference_image: np.ndarray | None = None, subtitle: str = "",
               value_range: tuple[float, float] | None = None) -> np.ndarray:
    """Draw one grid field over the reference image, with title, legend and colour bar.

    Parameters
    ----------
    values, valid : ndarray, shape (n_rows, n_cols)
        The field and its validity (NaN values count as invalid).
    x, y : ndarray, same shape
        Point positions (px) on a rectilinear grid.
    title : str
        What the map shows (first line).
    units : str
        Units of the colour bar, e.g. ``"px"`` or ``"microstrain"``.
    kind : {"field", "diverging", "sequential"}
        VIRIDIS for fields, blue-white-red centred on 0 for signed errors,
        INFERNO for non-negative errors.
    reference_image : ndarray, optional
        Drawn in grey under the colours; without it a plain grey background of the
        measured area's size is used.
    subtitle : str
        A second line (e.g. statistics).
    value_range : (float, float), optional
        Colour scale limits; default the 1st-99th percentile of the valid values
        (symmetric about 0 for ``diverging``).

    Returns
    -------
    ndarray of uint8, shape (H, W, 3)
        The picture (BGR).
    """
    values = np.asarray(values, dtype=np.float64)
    ok = np.asarray(valid, bool) & np.isfinite(values)
    xs, ys = _grid_axes(x, y)
    gray = _background(reference_image, xs, ys)
    pixel_values, pixel_ok, pixel_bad = _pixels_of_points(values, ok, xs, ys, gray.shape)
    lo, hi = _colour_range(values, ok, kind, value_range)
    picture = _blend(gray, pixel_values, pixel_ok, lo, hi, kind)
    picture = _shown_size(picture, pixel_bad)
    canvas = _layout(picture, title=title, subtitle=subtitle, n_bad=int((~ok).sum()), n_points=values.size)
    _colour_bar(canvas, picture.shape, lo, hi, kind=kind, units=units, percentile_scale=value_range is None)
    return canvas


def _background(reference_image: np.ndarray | None, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """The grey picture under the colours: the reference image stretched to its 0.5-99.5 %ile, or plain grey."""
    if reference_image is None:
        width = int(math.ceil(np.nanmax(xs) + (xs[-1] - xs[-2] if xs.size > 1 else 1))) + 1
        height = int(math.ceil(np.nanmax(ys) + (ys[-1] - ys[-2] if ys.size > 1 else 1))) + 1
        return np.full((height, width), 200, np.uint8)
    base = np.asarray(reference_image, dtype=np.float64)
    lo, hi = np.percentile(base, [0.5, 99.5])
    if hi - lo > 1e-9 * max(abs(hi), 1.0):
        return np.clip((base - lo) / (hi - lo) * 255.0, 0, 255).astype(np.uint8)
    return np.full(base.shape, 128, np.uint8)  # a flat image: mid grey


def _pixels_of_points(values: np.ndarray, ok: np.ndarray, xs: np.ndarray, ys: np.ndarray,
                      shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each pixel's value from its nearest grid point; whether it is valid; whether it is an invalid point's."""
    height, width = shape
    col_index, col_in = _axis_index(xs, np.arange(width, dtype=np.float64))
    row_index, row_in = _axis_index(ys, np.arange(height, dtype=np.float64))
    col_index = np.clip(col_index, 0, xs.size - 1)
    row_index = np.clip(row_index, 0, ys.size - 1)
    covered = row_in[:, None] & col_in[None, :]
    pixel_values = values[row_index[:, None], col_index[None, :]]
    pixel_ok = ok[row_index[:, None], col_index[None, :]] & covered
    return pixel_values, pixel_ok, covered & ~pixel_ok


def _colour_range(values: np.ndarray, ok: np.ndarray, kind: str,
                  value_range: tuple[float, float] | None) -> tuple[float, float]:
    """The colour scale's limits: given, else the 1-99 %ile (symmetric for diverging, from 0 for sequential)."""
    if value_range is None:
        if ok.any():
            lo, hi = np.percentile(values[ok], [1, 99])
        else:
            lo, hi = 0.0, 1.0
        if kind == "diverging":
            top = max(abs(lo), abs(hi))
            lo, hi = -top, top
        elif kind == "sequential":
            lo = 0.0
    else:
        lo, hi = value_range
    if not hi > lo:
        pad = abs(lo) * 0.1 if lo else 1e-12
        lo, hi = lo - pad, hi + pad
    return lo, hi


def _blend(gray: np.ndarray, pixel_values: np.ndarray, pixel_ok: np.ndarray, lo: float, hi: float,
           kind: str) -> np.ndarray:
    """The colours blended over the grey image where the field is valid (float BGR)."""
    import cv2  # deferred: see the module docstring

    levels = np.clip((pixel_values - lo) / (hi - lo) * 255.0, 0, 255)
    levels = np.nan_to_num(levels).astype(np.uint8)
    colours = _colourise(levels, kind)
    picture = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR).astype(np.float64)
    mask = pixel_ok[..., None]
    # under the colours the image keeps half its contrast: visible, without drowning the colours
    under = IMAGE_CONTRAST_UNDER_COLOURS * picture + (1 - IMAGE_CONTRAST_UNDER_COLOURS) * 128.0
    return np.where(mask, COLOUR_OPACITY * colours + (1 - COLOUR_OPACITY) * under, picture)


def _shown_size(picture: np.ndarray, pixel_bad: np.ndarray) -> np.ndarray:
    """The picture scaled so that text is legible and big images stay reasonable; invalid points hatched."""
    import cv2  # deferred: see the module docstring

    height, width = pixel_bad.shape
    long_side = max(width, height)
    if long_side < 512:
        scale = float(math.ceil(512 / long_side))
    elif long_side > 1600:
        scale = 1600.0 / long_side
    else:
        scale = 1.0
    out_w, out_h = max(1, int(round(width * scale))), max(1, int(round(height * scale)))
    interp = cv2.INTER_NEAREST if scale >= 1 else cv2.INTER_AREA
    picture = cv2.resize(picture.astype(np.uint8), (out_w, out_h), interpolation=interp)
    bad = cv2.resize(pixel_bad.astype(np.uint8), (out_w, out_h), interpolation=cv2.INTER_NEAREST).astype(bool)
    hatch = _hatch((out_h, out_w), 8) & bad
    picture[bad] = (0.5 * picture[bad] + 0.5 * np.array(_INVALID_BGR)).astype(np.uint8)
    picture[hatch] = (70, 70, 70)
    return picture


def _layout(picture: np.ndarray, *, title: str, subtitle: str, n_bad: int, n_points: int) -> np.ndarray:
    """The canvas: title strip on top, the picture, the invalid-point legend below, room for the colour bar."""
    out_h, out_w = picture.shape[:2]
    canvas = np.full((out_h + _TITLE_H + 30, out_w + _BAR_W + 2 * _MARGIN, 3), 255, np.uint8)
    canvas[_TITLE_H:_TITLE_H + out_h, _MARGIN:_MARGIN + out_w] = picture
    text_width = canvas.shape[1] - 2 * _MARGIN
    _text(canvas, _fit(title, text_width, _FONT_SCALE + 0.05), (_MARGIN, 24), _FONT_SCALE + 0.05, thickness=1)
    if subtitle:
        _text(canvas, _fit(subtitle, text_width, _FONT_SCALE - 0.1), (_MARGIN, 48), _FONT_SCALE - 0.1,
              colour=(60, 60, 60))
    legend_y = _TITLE_H + out_h + 20
    box = canvas[legend_y - 12:legend_y + 4, _MARGIN:_MARGIN + 24]
    box[:] = _INVALID_BGR
    box[_hatch(box.shape[:2], 8)] = (70, 70, 70)
    _text(canvas, f"invalid point ({n_bad} of {n_points})", (_MARGIN + 30, legend_y), _FONT_SCALE - 0.1)
    return canvas


def _colour_bar(canvas: np.ndarray, picture_shape: tuple[int, ...], lo: float, hi: float, *, kind: str, units: str,
                percentile_scale: bool) -> None:
    """Draw the colour bar right of the picture: the ramp, five ticks with values, the units."""
    import cv2  # deferred: see the module docstring

    out_h, out_w = picture_shape[:2]
    bar_x0 = _MARGIN + out_w + 16
    bar_top, bar_bottom = _TITLE_H + 22, _TITLE_H + max(out_h - 10, 72)
    ramp = np.linspace(255, 0, bar_bottom - bar_top).astype(np.uint8)[:, None]
    ramp_colours = _colourise(np.repeat(ramp, 20, axis=1), kind)
    canvas[bar_top:bar_bottom, bar_x0:bar_x0 + 20] = ramp_colours
    cv2.rectangle(canvas, (bar_x0, bar_top), (bar_x0 + 20, bar_bottom - 1), (40, 40, 40), 1)
    for k in range(5):
        frac = k / 4
        value = hi - frac * (hi - lo)
        ty = int(bar_top + frac * (bar_bottom - bar_top - 1))
        cv2.line(canvas, (bar_x0 + 20, ty), (bar_x0 + 25, ty), (40, 40, 40), 1)
        _text(canvas, _nice(value), (bar_x0 + 28, ty + 5), _FONT_SCALE - 0.12)
    _text(canvas, units, (bar_x0, bar_top - 4 if bar_top > 14 else bar_top + 12), _FONT_SCALE - 0.12,
          colour=(60, 60, 60))
    if percentile_scale:
        _text(canvas, "scale: 1-99 %ile", (bar_x0 - 6, bar_bottom + 18), _FONT_SCALE - 0.17, colour=(90, 90, 90))


def write_png(path: str | os.PathLike, picture: np.ndarray) -> None:
    """Write a BGR uint8 picture as PNG.

    The picture is encoded in memory and written by Python, so that a failed write (a
    full disk) raises ``OSError`` for :func:`dicpipe.io.atomic.atomic_outputs` to report,
    instead of OpenCV's bare ``False``.
    """
    import cv2  # deferred: see the module docstring

    ok, encoded = cv2.imencode(".png", picture, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    if not ok:
        msg = f"Cannot encode the map {Path(path).name} as PNG."
        raise OutputError(msg)
    with open(path, "wb") as handle:
        handle.write(encoded.tobytes())


__all__ = ["render_map", "write_png"]
