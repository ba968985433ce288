"""Virtual gauges on measured fields: the scale from two marks, an extensometer, a line profile.

An *extensometer* (a virtual clip gauge) follows two material points ``P0`` and ``P1``
of the reference image through a sequence of results: their displacements are
interpolated bilinearly on each result's grid (:func:`dicpipe.correlate.sequence.sample_field`;
where a cell corner is invalid, the nearest valid node within half a subset gives the
value by its own first-order shape function), and the gauge's engineering strain is
``|P1 + d1 - P0 - d0| / |P1 - P0| - 1``, as a mechanical extensometer reads it (ISO 6892-1's
percentage extension; Sutton, Orteu & Schreier, *Image Correlation for Shape, Motion and
Deformation Measurements*, Springer 2009, sec. 8.4 on virtual extensometers). It is a
difference of two displacements over a long base, so it does not depend on a strain
window.

A *profile* samples ``u, v`` (and, given a strain file, its components) at evenly spaced
points of a line of the reference image, with the same interpolation.

Positions are in px (x = column, y = row, down, docs/conventions.md); with a scale
(:mod:`dicpipe.units`) lengths are also given in its unit.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dicpipe.drawing.figures import gray8, new_figure
from dicpipe.errors import InputFileError, ParameterError
from dicpipe.fields import DisplacementField, StrainField
from dicpipe.units import scale_from_pixel_size, scale_from_points

SEQUENCE_SUMMARY = "sequence.json"

# cv2, matplotlib and the correlation modules are imported inside the functions on purpose: they are
# heavy (matplotlib optional), and --help and usage errors must stay fast (tests/unit/test_startup.py)


def calibrate(image, points: tuple[float, float, float, float] | None, *, distance: str | None,
              pixel_size: str | None) -> dict:
    """The scale of ``image`` from two marks (``points`` and ``distance``) or a given pixel size.

    Parameters
    ----------
    image : dicpipe.io.images.Image
        The reference image; the marks must lie inside it.
    points : (x0, y0, x1, y1) or None
    distance, pixel_size : str or None
        Lengths with a unit (:func:`dicpipe.units.parse_length`).

    Returns
    -------
    dict
        A scale record (:mod:`dicpipe.units`) with the image's size.
    """
    height, width = image.shape
    if points is None:
        if pixel_size is None:
            raise ParameterError("Give --points with --distance, or --pixel-size.")
        scale = scale_from_pixel_size(pixel_size)
    else:
        for x, y in (points[:2], points[2:]):
            if not (0 <= x <= width - 1 and 0 <= y <= height - 1):
                msg = (f"--points ({x:g}, {y:g}) lies outside the image ({width} x {height} px: x 0..{width - 1}, "
                       f"y 0..{height - 1}).")
                raise ParameterError(msg)
        scale = scale_from_points(points, distance)
    scale["image_size"] = [width, height]
    return scale


def draw_calibration(image: np.ndarray, scale: dict) -> np.ndarray:
    """The reference image, dimmed, with the two marks, the line between them and the scale above (BGR uint8)."""
    import cv2

    gray = (0.5 * gray8(image) + 0.5 * 200).astype(np.uint8)  # dimmed, so that the marks stand out
    picture = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    x0, y0, x1, y1 = scale["points"]
    thickness = max(2, int(round(max(gray.shape) / 250)))
    ends = [(int(round(x0)), int(round(y0))), (int(round(x1)), int(round(y1)))]
    cv2.line(picture, ends[0], ends[1], (0, 0, 220), thickness, cv2.LINE_AA)
    for end in ends:
        cv2.circle(picture, end, 5 * thickness, (0, 110, 255), thickness, cv2.LINE_AA)
    text = (f"{scale['distance']:g} {scale['unit']} = {scale['distance_px']:.1f} px; "
            f"1 px = {scale['pixel_size']:.4g} {scale['unit']}")
    font = max(0.5, picture.shape[1] / 900)
    strip = int(40 * font)
    canvas = np.full((picture.shape[0] + strip, picture.shape[1], 3), 255, np.uint8)
    canvas[strip:] = picture
    cv2.putText(canvas, text, (8, int(28 * font)), 0, font, (0, 0, 200), max(1, int(font * 1.5)), cv2.LINE_AA)
    return canvas


# --- interpolation on a result's grid -------------------------------------------------------------------


def _reach(meta: dict) -> float:
    """Half the subset (px): how far a node's own shape function is trusted."""
    from dicpipe.strain import _meta_number

    subset = _meta_number(meta, "subset_size")
    return 0.5 * subset if subset else 0.0


def displacement_at(result: DisplacementField, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``u, v`` of ``result`` at reference positions ``(x, y)`` (px); NaN where not measured.

    Bilinear on the grid, with the nearest valid node's first-order extrapolation within
    half a subset (:func:`dicpipe.correlate.sequence.sample_field`).
    """
    from dicpipe.correlate.sequence import sample_field

    x = np.asarray(x, float)
    y = np.asarray(y, float)
    if result.x.shape[0] < 2 or result.x.shape[1] < 2:
        msg = "The result has a single row or column of points; a gauge needs a 2-D grid."
        raise InputFileError(msg)
    params, ok, _ = sample_field(result, x, y, reach=_reach(result.meta))
    u = np.where(ok, params[:, 0], np.nan).reshape(x.shape)
    v = np.where(ok, params[:, 1], np.nan).reshape(x.shape)
    return u, v


def grid_values_at(values: np.ndarray, valid: np.ndarray, grid_x: np.ndarray, grid_y: np.ndarray,
                   x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of one grid array at ``(x, y)``; NaN where a needed node is invalid."""
    xs = np.nanmedian(grid_x, axis=0)
    ys = np.nanmedian(grid_y, axis=1)
    fx = np.interp(x, xs, np.arange(xs.size), left=np.nan, right=np.nan)
    fy = np.interp(y, ys, np.arange(ys.size), left=np.nan, right=np.nan)
    inside = np.isfinite(fx) & np.isfinite(fy)
    fx = np.where(inside, fx, 0.0)
    fy = np.where(inside, fy, 0.0)
    c0 = np.minimum(np.floor(fx).astype(int), xs.size - 1)
    r0 = np.minimum(np.floor(fy).astype(int), ys.size - 1)
    tx, ty = fx - c0, fy - r0
    c1 = np.where(tx > 0, np.minimum(c0 + 1, xs.size - 1), c0)
    r1 = np.where(ty > 0, np.minimum(r0 + 1, ys.size - 1), r0)
    good = np.asarray(valid, bool) & np.isfinite(values)
    total = np.zeros(np.shape(x))
    ok = inside.copy()
    for r, c, w in ((r0, c0, (1 - tx) * (1 - ty)), (r0, c1, tx * (1 - ty)), (r1, c0, (1 - tx) * ty),
                    (r1, c1, tx * ty)):
        node_ok = good[r, c] | (w == 0)
        ok &= node_ok
        total += w * np.where(good[r, c], values[r, c], 0.0)
    return np.where(ok, total, np.nan)


# --- extensometer ---------------------------------------------------------------------------------------


@dataclass
class GaugeReading:
    """The extensometer's readings, one row per frame (the reference first, strain 0)."""

    start: tuple[float, float]
    end: tuple[float, float]
    frames: list[str]
    files: list[str]
    u0: np.ndarray
    v0: np.ndarray
    u1: np.ndarray
    v1: np.ndarray
    scale: dict | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def length0(self) -> float:
        """Gauge length in the reference image (px)."""
        return math.hypot(self.end[0] - self.start[0], self.end[1] - self.start[1])

    @property
    def length(self) -> np.ndarray:
        """Gauge length in each frame (px); NaN where an end was not measured."""
        dx = self.end[0] + self.u1 - self.start[0] - self.u0
        dy = self.end[1] + self.v1 - self.start[1] - self.v0
        return np.hypot(dx, dy)

    @property
    def strain(self) -> np.ndarray:
        """Engineering strain of the gauge, ``L / L0 - 1``."""
        return self.length / self.length0 - 1.0


def _load_frames(source: Path) -> tuple[list[str], list[Path], str | None]:
    """The frames of a sequence folder (sequence.json, in order) or of one result file."""
    if source.is_file():
        return [source.stem], [source], None
    summary_path = source / SEQUENCE_SUMMARY
    if not source.is_dir():
        msg = f"Sequence folder {source} does not exist."
        raise InputFileError(msg)
    if not summary_path.is_file():
        msg = (f"Folder {source} has no {SEQUENCE_SUMMARY}; give the -o folder of dicpipe correlate with several "
               f"deformed images (or one result file).")
        raise InputFileError(msg)
    try:
        summary = json.loads(summary_path.read_text(encoding="utf-8"))
        rows = summary["images"]
        reference = summary.get("reference")
        names, files = [], []
        for row in rows:
            file = Path(row["file"])
            if not file.is_file():  # the folder was moved: the file is next to sequence.json
                file = source / file.name
            names.append(Path(row["image"]).stem)
            files.append(file if row.get("status", "ok") == "ok" else None)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError) as exc:
        msg = f"{summary_path} is not a sequence summary written by dicpipe correlate ({type(exc).__name__})."
        raise InputFileError(msg) from None
    if not rows:
        msg = f"{summary_path} lists no image."
        raise InputFileError(msg)
    return names, files, reference


def extensometer(source: str | os.PathLike, start: tuple[float, float], end: tuple[float, float], *,
                 scale: dict | None = None) -> GaugeReading:
    """Read a virtual extensometer from ``start`` to ``end`` over a sequence of results.

    Parameters
    ----------
    source : path
        The ``-o`` folder of ``dicpipe correlate`` with several deformed images (its
        ``sequence.json`` gives the frames in order and their result files), or one
        result file.
    start, end : (x, y)
        The gauge's two ends in the reference image (px).
    scale : dict, optional
        A scale (:mod:`dicpipe.units`) overriding the results' own ``meta["scale"]``.

    Returns
    -------
    GaugeReading
        The reference (strain 0) and one row per frame; a frame whose result is missing
        or whose end points were not measured has NaN readings and a note.

    Examples
    --------
    >>> import numpy as np
    >>> from dicpipe.fields import DisplacementField
    >>> from dicpipe.gauges import displacement_at
    >>> y, x = np.mgrid[0:101:10, 0:101:10].astype(float)
    >>> f = DisplacementField(x=x, y=y, u=0.02 * x, v=0 * y, valid=np.ones(x.shape, bool),
    ...                       status=np.zeros(x.shape, np.int8), zncc=np.ones(x.shape),
    ...                       iterations=np.zeros(x.shape, np.int16))
    >>> [round(float(a), 6) for a in displacement_at(f, np.array([15.0, 85.0]), np.array([50.0, 50.0]))[0]]
    [0.3, 1.7]
    """
    from dicpipe.io.fieldfiles import load_result
    from dicpipe.units import scale_of

    source = Path(source)
    start = (float(start[0]), float(start[1]))
    end = (float(end[0]), float(end[1]))
    if math.hypot(end[0] - start[0], end[1] - start[1]) < 1.0:
        msg = "--from and --to are less than one pixel apart; a gauge needs a length."
        raise ParameterError(msg)
    names, files, reference = _load_frames(source)
    readings = {key: [0.0] for key in ("u0", "v0", "u1", "v1")}
    frames = [Path(reference).stem if reference else "reference"]
    file_names = [""]
    notes: list[str] = []
    used_scale = scale
    points_x = np.array([start[0], end[0]])
    points_y = np.array([start[1], end[1]])
    for name, file in zip(names, files):
        frames.append(name)
        file_names.append("" if file is None else str(file))
        if file is None:
            notes.append(f"{name}: not measured by correlate")
            values = (np.full(2, np.nan), np.full(2, np.nan))
        else:
            result = load_result(file)
            _check_inside(result, start, end, file)
            if used_scale is None:
                used_scale = scale_of(result.meta)
            values = displacement_at(result, points_x, points_y)
            if not np.all(np.isfinite(values[0])):
                notes.append(f"{name}: an end of the gauge lies on an invalid point")
        readings["u0"].append(values[0][0])
        readings["v0"].append(values[1][0])
        readings["u1"].append(values[0][1])
        readings["v1"].append(values[1][1])
    arrays = {key: np.array(value, float) for key, value in readings.items()}
    return GaugeReading(start=start, end=end, frames=frames, files=file_names, scale=used_scale, notes=notes,
                        **arrays)


def _check_inside(result: DisplacementField, start, end, file) -> None:
    x_lo, x_hi = float(np.min(result.x)), float(np.max(result.x))
    y_lo, y_hi = float(np.min(result.y)), float(np.max(result.y))
    for x, y in (start, end):
        if not (x_lo <= x <= x_hi and y_lo <= y <= y_hi):
            msg = (f"The gauge end ({x:g}, {y:g}) lies outside the measured grid of {file} "
                   f"(x {x_lo:g}..{x_hi:g}, y {y_lo:g}..{y_hi:g} px).")
            raise ParameterError(msg)


def _fmt(value: float) -> str:
    return "" if not math.isfinite(value) else repr(float(value))


def gauge_table(reading: GaugeReading) -> str:
    """The extensometer's CSV: frame, file, end displacements (px), length (px), strain; then in the scale's unit."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    scale = reading.scale
    header = ["frame", "image", "file", "u_start_px", "v_start_px", "u_end_px", "v_end_px", "length_px",
              "strain", "strain_percent"]
    if scale:
        unit = scale["unit"]
        header += [f"u_start_{unit}", f"v_start_{unit}", f"u_end_{unit}", f"v_end_{unit}", f"length_{unit}",
                   f"elongation_{unit}"]
    writer.writerow(header)
    length = reading.length
    strain = reading.strain
    for k, name in enumerate(reading.frames):
        row = [k, name, reading.files[k], _fmt(reading.u0[k]), _fmt(reading.v0[k]), _fmt(reading.u1[k]),
               _fmt(reading.v1[k]), _fmt(length[k]), _fmt(strain[k]), _fmt(100.0 * strain[k])]
        if scale:
            size = scale["pixel_size"]
            row += [_fmt(value[k] * size) for value in (reading.u0, reading.v0, reading.u1, reading.v1)]
            row += [_fmt(length[k] * size), _fmt((length[k] - reading.length0) * size)]
        writer.writerow(row)
    return out.getvalue()


# --- profile ----------------------------------------------------------------------------------------------


@dataclass
class Profile:
    """Values along a line of the reference image."""

    line: tuple[float, float, float, float]
    distance: np.ndarray
    x: np.ndarray
    y: np.ndarray
    columns: dict[str, np.ndarray]
    scale: dict | None = None
    strain_measure: str | None = None


def _line_spacing(result: DisplacementField) -> float:
    from dicpipe.strain import _meta_number

    step = _meta_number(result.meta, "step")
    if step:
        return step / 2.0
    xs = np.unique(result.x)
    return float(np.median(np.diff(xs))) / 2.0 if xs.size > 1 else 1.0


def profile(result: DisplacementField, line: tuple[float, float, float, float], *,
            strain: StrainField | None = None, n_points: int | None = None,
            scale: dict | None = None) -> Profile:
    """Sample ``u, v`` (and strain) along the segment ``line = (x0, y0, x1, y1)`` of the reference image.

    Parameters
    ----------
    result : DisplacementField
    line : (x0, y0, x1, y1)
        Px; both ends inside the measured grid.
    strain : StrainField, optional
        Its ``exx, eyy, gxy`` and the normal strain along the line,
        ``e_line = exx c^2 + eyy s^2 + gxy c s`` (c, s: the line's direction cosines; the
        rotation of a small-strain tensor), are interpolated too (complete cells only).
    n_points : int, optional
        Samples along the line, ends included; default one every half grid step.
    scale : dict, optional
        Overrides the result's ``meta["scale"]``.

    Returns
    -------
    Profile
    """
    from dicpipe.units import scale_of

    x0, y0, x1, y1 = (float(value) for value in line)
    length = math.hypot(x1 - x0, y1 - y0)
    if length < 1.0:
        msg = "--line ends are less than one pixel apart; a profile needs a length."
        raise ParameterError(msg)
    _check_inside(result, (x0, y0), (x1, y1), "the result")
    if n_points is None:
        n_points = max(2, int(math.floor(length / _line_spacing(result))) + 1)
    if n_points < 2:
        msg = f"--points must be at least 2, not {n_points}."
        raise ParameterError(msg)
    t = np.linspace(0.0, 1.0, n_points)
    x = x0 + t * (x1 - x0)
    y = y0 + t * (y1 - y0)
    u, v = displacement_at(result, x, y)
    columns = {"u_px": u, "v_px": v}
    measure = None
    if strain is not None:
        c, s = (x1 - x0) / length, (y1 - y0) / length
        parts = {name: grid_values_at(getattr(strain, name), strain.valid, strain.x, strain.y, x, y)
                 for name in ("exx", "eyy", "gxy")}
        parts["e_line"] = parts["exx"] * c * c + parts["eyy"] * s * s + parts["gxy"] * c * s
        columns.update(parts)
        measure = strain.meta.get("measure", "small")
    return Profile(line=(x0, y0, x1, y1), distance=t * length, x=x, y=y, columns=columns,
                   scale=scale_of(result.meta, scale), strain_measure=measure)


def profile_table(prof: Profile) -> str:
    """The profile's CSV: distance, x, y (px), u, v (px), strains; lengths also in the scale's unit."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    names = ["distance_px", "x_px", "y_px"] + list(prof.columns)
    arrays = [prof.distance, prof.x, prof.y] + list(prof.columns.values())
    if prof.scale:
        unit, size = prof.scale["unit"], prof.scale["pixel_size"]
        for name, values in (("distance", prof.distance), ("x", prof.x), ("y", prof.y),
                             ("u", prof.columns["u_px"]), ("v", prof.columns["v_px"])):
            names.append(f"{name}_{unit}")
            arrays.append(values * size)
    writer.writerow(names)
    for k in range(prof.distance.size):
        writer.writerow([_fmt(a[k]) for a in arrays])
    return out.getvalue()


# --- plots (matplotlib, the optional ``plot`` extra) ----------------------------------------------------


def plot_gauge(reading: GaugeReading, path: str | os.PathLike, *, fmt: str = "png") -> None:
    """Draw the gauge's engineering strain (%) per frame and write it to ``path``."""
    figure = new_figure(figsize=(6.4, 3.6), dpi=100, layout="constrained")
    axes = figure.subplots()
    frames = np.arange(len(reading.frames))
    axes.plot(frames, 100.0 * reading.strain, "o-", color="tab:blue")
    axes.set_xticks(frames, reading.frames, rotation=30 if len(frames) > 6 else 0, ha="right" if len(frames) > 6 else "center")
    axes.set_xlabel("frame")
    axes.set_ylabel("gauge strain (%)")
    length = f"{reading.length0:.1f} px"
    if reading.scale:
        length += f" = {reading.length0 * reading.scale['pixel_size']:.4g} {reading.scale['unit']}"
    axes.set_title(f"virtual extensometer ({reading.start[0]:g}, {reading.start[1]:g}) to "
                   f"({reading.end[0]:g}, {reading.end[1]:g}) px, L0 {length}", fontsize=10)
    axes.grid(True, alpha=0.3)
    figure.savefig(path, format=fmt)


def plot_profile(prof: Profile, path: str | os.PathLike, *, fmt: str = "png") -> None:
    """Draw u, v (and the strain along the line) against the distance along the line."""
    rows = 2 if "e_line" in prof.columns else 1
    figure = new_figure(figsize=(6.4, 2.6 * rows + 0.6), dpi=100, layout="constrained")
    panels = figure.subplots(rows, 1, sharex=True, squeeze=False)
    size, unit = (prof.scale["pixel_size"], prof.scale["unit"]) if prof.scale else (1.0, "px")
    top = panels[0, 0]
    top.plot(prof.distance * size, prof.columns["u_px"] * size, label="u (along x)")
    top.plot(prof.distance * size, prof.columns["v_px"] * size, label="v (along y, down)")
    top.set_ylabel(f"displacement ({unit})")
    top.legend(fontsize=8)
    top.grid(True, alpha=0.3)
    x0, y0, x1, y1 = prof.line
    top.set_title(f"profile ({x0:g}, {y0:g}) to ({x1:g}, {y1:g}) px", fontsize=10)
    if rows == 2:
        from dicpipe.drawing.field_maps import strain_units

        bottom = panels[1, 0]
        names = ("exx", "eyy", "gxy", "e_line")
        finite = np.concatenate([prof.columns[name][np.isfinite(prof.columns[name])] for name in names])
        factor, units = strain_units(*(np.percentile(finite, [0.5, 99.5]) if finite.size else (0.0, 0.0)))
        for name in names:
            bottom.plot(prof.distance * size, factor * prof.columns[name], label=name,
                        linewidth=2.0 if name == "e_line" else 1.0)
        bottom.set_ylabel(f"{prof.strain_measure} strain ({units})")
        bottom.legend(fontsize=8, ncol=4)
        bottom.grid(True, alpha=0.3)
    panels[-1, 0].set_xlabel(f"distance along the line ({unit})")
    figure.savefig(path, format=fmt)
