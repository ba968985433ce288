"""Maps of measured fields without a truth: u, v, magnitude and strain, with axes and units.

Each map draws one field over the reference image (or, ``on="deformed"``, at the
points' deformed positions ``x + u, y + v`` over the deformed image): every grid point
paints the cell of the points nearest to it (matplotlib's ``pcolormesh`` with nearest
shading), in the VIRIDIS map at the opacity of ``dicpipe score --maps``
(:mod:`dicpipe.score.maps`), invalid points in grey with a legend line, a title saying
what is shown and a second line with the point count and the colour range. Under the
colours the image keeps half its contrast, as in ``score --maps``.

Choices, stated on every map:

* Colour range: the 0.5th to 99.5th percentile of the valid points, so that a few edge
  points with wild values do not wash the map out, widened to round colour-bar ticks
  (matplotlib's ``MaxNLocator``); points beyond it take the end colours.
* Strain units by magnitude: percent when that range reaches 1 % (large strain),
  microstrain below.
* Lengths in px, or with a scale (:mod:`dicpipe.units`) in its unit: the axes and the
  displacement maps; strains are ratios and keep their units.
* ``vectors``: the magnitude map gets a quiver of the displacement at about 20 points
  per side, with a key of a round length.

matplotlib is the optional ``plot`` extra; :func:`dicpipe.drawing.figures.new_figure` says how to
install it when it is missing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dicpipe.errors import ParameterError
from dicpipe.fields import DisplacementField, StrainField
from dicpipe.drawing.maps import COLOUR_OPACITY, IMAGE_CONTRAST_UNDER_COLOURS

# matplotlib and scipy are imported inside the functions on purpose: matplotlib is optional, and both
# are heavy, so that --help and usage errors stay fast (tests/unit/test_startup.py)

#: Percentiles of the valid points that bound the colour range.
ROBUST_PERCENTILES = (0.5, 99.5)
#: Strains whose colour range reaches this are shown in percent, others in microstrain.
PERCENT_FROM = 0.01
_ARROWS_PER_SIDE = 20
_STRAIN_TITLES = {
    "exx": "exx (normal strain along x)", "eyy": "eyy (normal strain along y, down)",
    "gxy": "gxy = 2 exy (shear)", "e1": "e1 (larger principal strain)", "e2": "e2 (smaller principal strain)",
    "von_mises": "von Mises equivalent strain",
}


@dataclass
class MapLayer:
    """One field to draw: its values on the grid, what it is, and its units' kind."""

    name: str
    values: np.ndarray
    valid: np.ndarray
    title: str
    kind: str  # "length" or "strain"


def robust_range(values: np.ndarray, valid: np.ndarray) -> tuple[float, float]:
    """The 0.5-99.5 percentile range of the valid, finite values (0, 1 when there are none)."""
    ok = np.asarray(valid, bool) & np.isfinite(values)
    if not ok.any():
        return 0.0, 1.0
    lo, hi = np.percentile(values[ok], ROBUST_PERCENTILES)
    if not hi > lo:
        pad = abs(lo) * 0.05 if lo else 1e-9
        lo, hi = lo - pad, hi + pad
    return float(lo), float(hi)


def round_ticks(lo: float, hi: float, bins: int = 6) -> np.ndarray:
    """Round tick values covering ``[lo, hi]`` (MaxNLocator's 1-2-2.5-5-10 steps).

    Examples
    --------
    >>> [round(float(t), 9) for t in round_ticks(0.013, 0.287)]
    [0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3]
    """
    from matplotlib.ticker import MaxNLocator

    ticks = MaxNLocator(nbins=bins, steps=[1, 2, 2.5, 5, 10]).tick_values(lo, hi)
    ticks = ticks[(ticks >= lo - (ticks[1] - ticks[0])) & (ticks <= hi + (ticks[1] - ticks[0]))]
    while ticks.size > 2 and ticks[1] <= lo:
        ticks = ticks[1:]
    while ticks.size > 2 and ticks[-2] >= hi:
        ticks = ticks[:-1]
    return ticks


def strain_units(lo: float, hi: float) -> tuple[float, str]:
    """Factor and name of the unit strains are shown in: percent at or above 1 %, else microstrain."""
    return (100.0, "%") if max(abs(lo), abs(hi)) >= PERCENT_FROM else (1e6, "microstrain")


def layers(result: DisplacementField | None, strain: StrainField | None) -> list[MapLayer]:
    """The fields to draw: u, v, magnitude (from a result) and each strain component (from a strain)."""
    out = []
    if result is not None:
        valid = np.asarray(result.valid, bool)
        out += [MapLayer("u", result.u, valid, "u: displacement along x", "length"),
                MapLayer("v", result.v, valid, "v: displacement along y (down)", "length"),
                MapLayer("magnitude", np.hypot(result.u, result.v), valid, "displacement magnitude sqrt(u^2 + v^2)",
                         "length")]
    if strain is not None:
        from dicpipe.strain import principal_strains

        measure = strain.meta.get("measure", "small")
        parts = {"exx": strain.exx, "eyy": strain.eyy, "gxy": strain.gxy}
        parts.update({k: v for k, v in principal_strains(strain.exx, strain.eyy, strain.gxy).items()
                      if k != "angle1"})
        for name, values in parts.items():
            out.append(MapLayer(name, values, np.asarray(strain.valid, bool),
                                f"{_STRAIN_TITLES[name]}, {measure} strain ({strain.meta.get('method', '?')})",
                                "strain"))
    return out


def _fill_invalid(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Values with every invalid point given its nearest valid point's value (for positions only)."""
    from scipy import ndimage

    ok = valid & np.isfinite(values)
    if ok.all() or not ok.any():
        return np.where(ok, values, 0.0)
    _, (rows, cols) = ndimage.distance_transform_edt(~ok, return_indices=True)
    return values[rows, cols]


def draw_map(layer: MapLayer, x: np.ndarray, y: np.ndarray, *, image: np.ndarray | None = None,
             scale: dict | None = None, displacement: tuple[np.ndarray, np.ndarray] | None = None,
             on: str = "reference", vectors: bool = False):
    """Draw one layer; returns a matplotlib Figure.

    Parameters
    ----------
    layer : MapLayer
    x, y : ndarray
        Reference positions of the grid points (px).
    image : ndarray, optional
        Drawn in grey under the field (the reference, or the deformed image for ``on="deformed"``).
    scale : dict, optional
        Lengths (axes and displacements) in its unit.
    displacement : (u, v), optional
        Needed for ``on="deformed"`` and ``vectors``.
    on : {"reference", "deformed"}
    vectors : bool
        Add a quiver of the displacement.
    """
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    from dicpipe.drawing.figures import new_figure

    size, unit = (scale["pixel_size"], scale["unit"]) if scale else (1.0, "px")
    valid = np.asarray(layer.valid, bool) & np.isfinite(layer.values)
    px, py = np.asarray(x, float), np.asarray(y, float)
    if on == "deformed":
        u, v = displacement
        ok = np.asarray(np.isfinite(u) & np.isfinite(v))
        px = px + _fill_invalid(u, ok)
        py = py + _fill_invalid(v, ok)
    factor, units = (size, unit) if layer.kind == "length" else (1.0, "")
    lo, hi = robust_range(layer.values * factor, valid)
    if layer.kind == "strain":
        factor, units = strain_units(lo, hi)
        lo, hi = lo * factor, hi * factor
    ticks = round_ticks(lo, hi)
    values = np.ma.masked_where(~valid, np.where(valid, layer.values * factor, 0.0))
    height, width = (image.shape if image is not None else
                     (int(np.nanmax(py)) + 1, int(np.nanmax(px)) + 1))
    aspect = height / max(width, 1)
    fig_w = 7.0
    figure = new_figure(figsize=(fig_w, min(9.0, max(2.4, fig_w * aspect * 0.85 + 1.1))), dpi=100,
                        layout="constrained")
    axes = figure.subplots()
    if image is not None:
        from dicpipe.drawing.figures import gray8

        axes.imshow(gray8(image), cmap="gray", vmin=0, vmax=255, extent=(-0.5 * size, (width - 0.5) * size,
                                                                          (height - 0.5) * size, -0.5 * size),
                    interpolation="nearest")
    if image is not None:  # under the colours the image keeps part of its contrast, as in score --maps
        under = np.ma.masked_where(~valid, np.ones(valid.shape))
        axes.pcolormesh(px * size, py * size, under, shading="nearest", cmap=ListedColormap(["#808080"]),
                        alpha=1 - IMAGE_CONTRAST_UNDER_COLOURS, rasterized=True)
    mesh = axes.pcolormesh(px * size, py * size, values, shading="nearest", cmap="viridis", vmin=ticks[0],
                           vmax=ticks[-1], alpha=COLOUR_OPACITY, rasterized=True)
    n_bad = int((~valid).sum())
    if n_bad:
        bad = np.ma.masked_where(valid, np.ones(valid.shape))
        axes.pcolormesh(px * size, py * size, bad, shading="nearest", cmap=ListedColormap(["#969696"]),
                        alpha=0.85, rasterized=True)
    colourbar = figure.colorbar(mesh, ax=axes, ticks=ticks, shrink=0.9, pad=0.02,
                                aspect=max(8, 20 * min(1.0, aspect * 2)))
    colourbar.solids.set_alpha(1.0)
    colourbar.set_label(units or "-")
    arrows = _quiver(axes, x, y, displacement, size, unit) if vectors and displacement is not None else None
    axes.set_xlim(-0.5 * size, (width - 0.5) * size)
    axes.set_ylim((height - 0.5) * size, -0.5 * size)
    axes.set_aspect("equal")
    axes.set_xlabel(f"x ({unit})")
    axes.set_ylabel(f"y ({unit}, down)")
    where = "at the deformed positions" if on == "deformed" else "on the reference"
    lines = [f"{layer.title} ({units or '-'}), {where}",
             f"{int(valid.sum())} valid of {valid.size} points; colour range {ROBUST_PERCENTILES[0]:g}-"
             f"{ROBUST_PERCENTILES[1]:g} percentiles, rounded"]
    notes = ([f"1 px = {size:g} {unit}"] if scale else []) + (
        [f"longest arrow {arrows:.3g} {unit} (drawn one arrow spacing long)"] if arrows else [])
    if notes:
        lines.append("; ".join(notes))
    figure.suptitle("\n".join(lines), fontsize=8)
    if n_bad:
        axes.legend(handles=[Patch(color="#969696", label=f"invalid point ({n_bad} of {valid.size})")],
                    loc="lower right", fontsize=7, framealpha=0.8)
    return figure


def _quiver(axes, x, y, displacement, size: float, unit: str) -> float | None:
    """Arrows at about 20 points per side, the longest one arrow spacing long; returns that length."""
    u, v = displacement
    rows, cols = x.shape
    stride_r = max(1, int(math.ceil(rows / _ARROWS_PER_SIDE)))
    stride_c = max(1, int(math.ceil(cols / _ARROWS_PER_SIDE)))
    pick = (slice(stride_r // 2, None, stride_r), slice(stride_c // 2, None, stride_c))
    xs, ys, us, vs = x[pick] * size, y[pick] * size, u[pick] * size, v[pick] * size
    ok = np.isfinite(us) & np.isfinite(vs)
    if not ok.any():
        return None
    spacing = size * max(stride_c * _step(x, 1), stride_r * _step(y, 0))
    longest = float(np.max(np.hypot(us[ok], vs[ok])))
    if longest <= 0:
        return None
    arrow_scale = longest / (0.9 * spacing)  # the longest arrow about one arrow spacing long
    axes.quiver(xs[ok], ys[ok], us[ok], vs[ok], angles="xy", scale_units="xy",
                         scale=arrow_scale, color="white", edgecolor="black", linewidth=0.4, width=0.004)
    return longest


def _step(coords: np.ndarray, axis: int) -> float:
    line = np.nanmedian(coords, axis=1 - axis) if axis == 0 else np.nanmedian(coords, axis=0)
    return float(np.median(np.diff(line))) if line.size > 1 else 1.0


def field_maps(result: DisplacementField | None, strain: StrainField | None, *, on: str = "reference",
               vectors: bool = False, image: np.ndarray | None = None, scale: dict | None = None) -> dict:
    """Draw every map of a result and/or a strain field; returns ``{name: Figure}``.

    Parameters
    ----------
    result : DisplacementField, optional
        Gives u, v, magnitude (and the positions for ``on="deformed"`` and ``vectors``).
    strain : StrainField, optional
        Gives exx, eyy, gxy, e1, e2 and the von Mises strain.
    on : {"reference", "deformed"}
    vectors : bool
    image : ndarray, optional
    scale : dict, optional
        Overrides the result's ``meta["scale"]``.

    Raises
    ------
    ParameterError
        ``on="deformed"`` or ``vectors`` without displacements, or an unknown ``on``.
    """
    from dicpipe.units import scale_of

    if on not in ("reference", "deformed"):
        msg = f"--on must be reference or deformed, not {on!r}."
        raise ParameterError(msg)
    if result is None and (on == "deformed" or vectors):
        what = "--on deformed" if on == "deformed" else "--vectors"
        msg = (f"{what} needs the displacements: give the result file, or keep the strain file's result at the "
               f"path recorded in it.")
        raise ParameterError(msg)
    if result is not None and strain is not None and result.x.shape != strain.x.shape:
        msg = "The strain file's grid differs from the result's; give the strain of this result."
        raise ParameterError(msg)
    base = result if result is not None else strain
    scale = scale_of(base.meta, scale) if result is not None else scale_of(strain.meta, scale)
    displacement = None if result is None else (np.where(result.valid, result.u, np.nan),
                                                np.where(result.valid, result.v, np.nan))
    figures = {}
    for layer in layers(result, strain):
        figures[layer.name] = draw_map(layer, base.x, base.y, image=image, scale=scale, displacement=displacement,
                                       on=on, vectors=vectors and layer.name == "magnitude")
    return figures
