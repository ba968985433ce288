"""Strain from a measured displacement field: five methods, definitions stated.

Every method gives the displacement gradients; by default (``measure="small"``) the
small-strain components in image coordinates (docs/conventions.md):
``exx = du/dx``, ``eyy = dv/dy``, ``gxy = du/dy + dv/dx`` (engineering shear, the
paper's gamma_xy) and ``exy = gxy / 2`` (tensor shear). ``x`` is the column, ``y`` the
row (down), displacements in pixels, so strains are dimensionless.

Methods
-------
``differentiate``
    Central differences of u and v on the grid, divided by the actual distance
    between the neighbouring points (the grid step, in px). Where a neighbour is
    missing (grid edge, or an invalid point) a one-sided difference with the other
    neighbour is used; a point with no valid neighbour along a direction is invalid.
``smooth-differentiate``
    The paper's second method (Hassan, Dyskin & MacNish, after Pan et al. 2009):
    a moving average of size (2n+1) x (2n+1) points (their eq. "filter"), then
    ``differentiate``.
``gradients``
    The displacement gradients of Extended DIC (first-order subsets), raw.
``gradients-smoothed``
    The same gradients through the same moving average.
``window``
    A local least-squares plane fitted to u and to v over a (2n+1) x (2n+1)-point
    strain window; the plane's slopes are the gradients (the "strain window"
    practice of Ncorr, OpenCorr and DICe).

Measures (``measure``)
----------------------
From the displacement gradient ``H = grad u`` (the four slopes above) and the deformation
gradient ``F = I + H`` (reference configuration, x = column, y = row):

``small``
    The infinitesimal strain ``(H + H^T) / 2`` (the default, as before).
``green-lagrange``
    ``E = (F^T F - I) / 2``: ``Exx = dudx + (dudx^2 + dvdx^2)/2``, ``Eyy = dvdy + (dudy^2 +
    dvdy^2)/2``, ``Exy = (dudy + dvdx + dudx dudy + dvdx dvdy)/2``.
``log``
    Hencky's logarithmic strain of the right stretch, ``ln U`` with ``U = sqrt(F^T F)`` from
    the polar decomposition ``F = R U``: ``ln U = sum_i ln(lambda_i) N_i N_i^T`` over the
    principal stretches ``lambda_i`` and directions ``N_i`` of ``C = F^T F``. The right
    (material) tensor is used, not the left ``ln V = R ln U R^T``, because the grid, its axes
    and the other two measures are all in the reference image: ``ln U`` has the principal
    directions of ``E``, free of the rigid rotation ``R``, so the three measures are
    comparable component by component; for a stretch without rotation ``ln U = ln V``.
    A point where ``det F <= 0`` (the material folds over itself) is invalid.

Every file stores ``exx, eyy`` and ``gxy = 2 exy`` (twice the tensor shear, the engineering
shear of small strain) of its measure, and ``meta["measure"]``. Principal strains
``e1 >= e2``, the direction of ``e1`` and the von Mises equivalent strain are derived from
those (:func:`principal_strains`). References: G. A. Holzapfel, *Nonlinear Solid Mechanics*,
Wiley 2000, sec. 2.5-2.6 (E, polar decomposition, Hencky strain); H. Xiao, O. T. Bruhns,
A. Meyers, "Logarithmic strain, logarithmic spin and logarithmic rate", Acta Mech. 124
(1997) 89-105.

Invalid points stay invalid and are never filled: the moving average and the
plane fit use only the valid points of a window, a window with fewer than half of
its points valid makes the point invalid, and an invalid centre point stays invalid.

Default window (``window=None``): the paper smooths with a filter "of size equal to
the half of the size of the subset", at a grid step of 1 px, where pixels and grid
points coincide. dicpipe keeps the filter's *physical* extent: ``2n+1`` is the odd
number of grid points nearest to ``subset_size / (2 * step)``, and at least 3 (a
window of one point does nothing). Without a subset size in the result's meta the
default is 5 points.

References
----------
G. M. Hassan, A. V. Dyskin, C. K. MacNish, "A Comparative Study of Techniques of
Distant Reconstruction of Displacement Fields by using DISTRESS Simulator" (the
moving-average filter and the three strain methods).
B. Pan, K. Qian, H. Xie, A. Asundi, "Two-dimensional digital image correlation for
in-plane displacement and strain measurement: a review", Meas. Sci. Technol. 20
(2009) 062001, doi:10.1088/0957-0233/20/6/062001.
B. Pan, A. Asundi, H. Xie, J. Gao, "Digital image correlation using iterative least
squares and pointwise least squares for displacement field and strain field
measurements", Opt. Lasers Eng. 47 (2009) 865-874, doi:10.1016/j.optlaseng.2008.10.014
(the local least-squares strain window).
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from dicpipe.choices import STRAIN_METHODS
from dicpipe.errors import ParameterError
from dicpipe.fields import DisplacementField, StrainField

WINDOWED_METHODS = ("smooth-differentiate", "gradients-smoothed", "window")
StrainMethod = Literal["differentiate", "smooth-differentiate", "gradients", "gradients-smoothed", "window"]

STRAIN_MEASURES = ("small", "green-lagrange", "log")
StrainMeasure = Literal["small", "green-lagrange", "log"]
MEASURE_DEFINITIONS = {
    "small": None,  # DEFINITION below
    "green-lagrange": ("Green-Lagrange strain E = (F^T F - I)/2, F = I + grad u, in image coordinates of the "
                       "reference (x = column, y = row down): exx = Exx, eyy = Eyy, gxy = 2 Exy, exy = Exy; "
                       "dimensionless"),
    "log": ("Hencky (logarithmic) strain ln U of the right stretch U = sqrt(F^T F), F = R U, F = I + grad u, in "
            "image coordinates of the reference (x = column, y = row down): exx, eyy, gxy = 2 exy of ln U; "
            "dimensionless"),
}
VON_MISES_DEFINITION = ("von Mises equivalent strain (2/sqrt(3)) sqrt(e1^2 + e1 e2 + e2^2) of the in-plane principal "
                        "strains, with e3 = -(e1 + e2) (incompressible, as ARAMIS/GOM and VIC report it)")

DEFINITION = ("small strain in image coordinates (x = column, y = row down): exx = du/dx, eyy = dv/dy, "
              "gxy = du/dy + dv/dx (engineering shear), exy = gxy/2 (tensor shear); dimensionless")

#: A window point is kept when at least this fraction of its (2n+1)^2 points is valid.
MIN_VALID_FRACTION = 0.5
_FALLBACK_WINDOW = 5


def default_window(meta: dict) -> int:
    """The default (2n+1) in grid points: odd nearest to subset/(2 step), at least 3.

    Parameters
    ----------
    meta : dict
        A result's meta; ``subset_size`` and ``step`` (px) are read if present.

    Returns
    -------
    int
        An odd window size >= 3 (5 when the meta lacks the subset size).
    """
    subset = _meta_number(meta, "subset_size")
    step = _meta_number(meta, "step") or 1.0
    if not subset or subset <= 0 or step <= 0:
        return _FALLBACK_WINDOW
    half_points = subset / (2.0 * step)
    odd = 2 * int(np.floor((half_points - 1.0) / 2.0 + 0.5)) + 1
    return max(3, odd)


def _meta_number(meta: dict, key: str) -> float | None:
    value = _meta_value(meta, key)
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    return None


def _meta_value(meta: dict, key: str):
    sources = [meta] + [meta[k] for k in ("options", "parameters") if isinstance(meta.get(k), dict)]
    for source in sources:
        if source.get(key) is not None:
            return source[key]
    return None


def _check_window(window: int, method: str) -> int:
    if isinstance(window, bool) or not isinstance(window, (int, np.integer)):
        msg = f"--window must be a whole number of grid points, not {window!r}."
        raise ParameterError(msg)
    window = int(window)
    if window < 3:
        msg = (f"--window {window} is smaller than the point spacing: method {method} needs a window of "
               f"at least 3 grid points (odd), or the result would not be a strain window at all.")
        raise ParameterError(msg)
    if window % 2 == 0:
        msg = f"--window {window} must be odd (2n+1 grid points centred on a point); use {window - 1} or {window + 1}."
        raise ParameterError(msg)
    return window


def _box_sum(values: np.ndarray, half: int) -> np.ndarray:
    """Sum over the (2 half + 1)^2 neighbourhood of every element (zeros beyond the edge)."""
    padded = np.pad(values, half + 1, mode="constant")
    cumulative = padded.cumsum(axis=0).cumsum(axis=1)
    size = 2 * half + 1
    rows, cols = values.shape
    top = cumulative[size:size + rows, size:size + cols]
    return (top - cumulative[:rows, size:size + cols] - cumulative[size:size + rows, :cols]
            + cumulative[:rows, :cols])


#: Rows of the grid processed at a time (with a halo of n rows), to bound memory.
_BLOCK_POINTS = 1 << 18


def _local_plane(values: np.ndarray, use: np.ndarray, x: np.ndarray, y: np.ndarray,
                 half: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares plane through the valid points of each (2 half + 1)^2 window.

    Returns the plane's value at the window's centre point, its slopes along x and
    y, and the mask of points where the fit is defined (centre valid, at least
    :data:`MIN_VALID_FRACTION` of the window valid, points not collinear). The grid
    is processed in blocks of rows (with a halo of ``half`` rows) to bound memory.
    """
    n_rows, n_cols = values.shape
    # centred coordinates for conditioning (the slopes do not depend on the origin)
    finite = use & np.isfinite(x) & np.isfinite(y)
    x_origin = float(np.mean(x[finite])) if finite.any() else 0.0
    y_origin = float(np.mean(y[finite])) if finite.any() else 0.0
    outputs = [np.full(values.shape, np.nan), np.full(values.shape, np.nan), np.full(values.shape, np.nan),
               np.zeros(values.shape, bool)]
    rows_per_block = max(1, _BLOCK_POINTS // max(n_cols, 1))
    for start in range(0, n_rows, rows_per_block):
        stop = min(n_rows, start + rows_per_block)
        lo, hi = max(0, start - half), min(n_rows, stop + half)
        block = _local_plane_block(values[lo:hi], use[lo:hi], x[lo:hi] - x_origin, y[lo:hi] - y_origin, half)
        for out, part in zip(outputs, block):
            out[start:stop] = part[start - lo:stop - lo]
    return outputs[0], outputs[1], outputs[2], outputs[3]


def _local_plane_block(values, use, xc, yc, half):
    size = 2 * half + 1
    weight = use.astype(np.float64)
    x0 = np.where(use, xc, 0.0)
    y0 = np.where(use, yc, 0.0)
    f = np.where(use, values, 0.0)
    n = _box_sum(weight, half)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_x = _box_sum(x0, half) / n
        mean_y = _box_sum(y0, half) / n
        mean_f = _box_sum(f, half) / n
        cxx = _box_sum(x0 * x0, half) - n * mean_x * mean_x
        cxy = _box_sum(x0 * y0, half) - n * mean_x * mean_y
        cyy = _box_sum(y0 * y0, half) - n * mean_y * mean_y
        cxf = _box_sum(x0 * f, half) - n * mean_x * mean_f
        cyf = _box_sum(y0 * f, half) - n * mean_y * mean_f
        det = cxx * cyy - cxy * cxy
        scale = np.maximum(cxx * cyy, np.finfo(float).tiny)
        keep = use & (n >= MIN_VALID_FRACTION * size * size) & (det > 1e-9 * scale)
        slope_x = np.where(keep, (cyy * cxf - cxy * cyf) / det, np.nan)
        slope_y = np.where(keep, (cxx * cyf - cxy * cxf) / det, np.nan)
        centre = np.where(keep, mean_f + slope_x * (xc - mean_x) + slope_y * (yc - mean_y), np.nan)
    return centre, slope_x, slope_y, keep


def moving_average(values: np.ndarray, valid: np.ndarray, *, x: np.ndarray, y: np.ndarray,
                   window: int) -> tuple[np.ndarray, np.ndarray]:
    """The paper's (2n+1) x (2n+1) moving average, made unbiased at edges and holes.

    Parameters
    ----------
    values : ndarray, shape (n_rows, n_cols)
    valid : ndarray of bool, same shape
        Points to use; NaN values are treated as invalid too.
    x, y : ndarray, same shape
        Positions of the points (px).
    window : int
        ``2n+1`` in grid points (odd, >= 3).

    Returns
    -------
    averaged : ndarray
        The smoothed values; NaN where invalid.
    averaged_valid : ndarray of bool
        True where the centre point is valid and at least half of the window's
        points are valid.

    Notes
    -----
    In a complete window on a regular grid this is exactly the moving average of
    Hassan, Dyskin & MacNish (eq. "filter"): the mean of the (2n+1)^2 values. Where
    the window is cut by the grid edge or by invalid points, a plain mean of the
    remaining points would be the value at their centroid, not at the point, and
    would bias any gradient taken from it; there the value of the least-squares
    plane through the remaining points, at the point itself, is used instead. For a
    complete symmetric window the two are identical.
    """
    use = np.asarray(valid, dtype=bool) & np.isfinite(values)
    centre, _, _, keep = _local_plane(values, use, x, y, (window - 1) // 2)
    return centre, keep


def _differentiate_along(values: np.ndarray, coords: np.ndarray, use: np.ndarray, axis: int) -> np.ndarray:
    """d values / d coords along ``axis``: central, else one-sided, else NaN."""
    f = np.moveaxis(np.where(use, values, np.nan), axis, 0)
    c = np.moveaxis(coords, axis, 0)
    ok = np.moveaxis(use, axis, 0)
    result = np.full(f.shape, np.nan)
    if f.shape[0] < 2:
        return np.moveaxis(result, 0, axis)
    prev_ok = np.zeros_like(ok)
    next_ok = np.zeros_like(ok)
    prev_ok[1:] = ok[:-1]
    next_ok[:-1] = ok[1:]
    f_prev = np.full(f.shape, np.nan)
    f_next = np.full(f.shape, np.nan)
    c_prev = np.full(c.shape, np.nan)
    c_next = np.full(c.shape, np.nan)
    f_prev[1:], c_prev[1:] = f[:-1], c[:-1]
    f_next[:-1], c_next[:-1] = f[1:], c[1:]
    central = ok & prev_ok & next_ok
    forward = ok & next_ok & ~prev_ok
    backward = ok & prev_ok & ~next_ok
    with np.errstate(invalid="ignore", divide="ignore"):
        result = np.where(central, (f_next - f_prev) / (c_next - c_prev), result)
        result = np.where(forward, (f_next - f) / (c_next - c), result)
        result = np.where(backward, (f - f_prev) / (c - c_prev), result)
    return np.moveaxis(result, 0, axis)


def _differentiate(field: DisplacementField, u: np.ndarray, v: np.ndarray,
                   valid: np.ndarray) -> dict[str, np.ndarray]:
    use_u = valid & np.isfinite(u)
    use_v = valid & np.isfinite(v)
    return {
        "dudx": _differentiate_along(u, field.x, use_u, axis=1),
        "dudy": _differentiate_along(u, field.y, use_u, axis=0),
        "dvdx": _differentiate_along(v, field.x, use_v, axis=1),
        "dvdy": _differentiate_along(v, field.y, use_v, axis=0),
    }


def _plane_fit(field: DisplacementField, valid: np.ndarray, window: int) -> dict[str, np.ndarray]:
    """Least-squares plane slopes of u and v over each window (valid points only)."""
    half = (window - 1) // 2
    use = valid & np.isfinite(field.u) & np.isfinite(field.v)
    out = {}
    for name, f in (("u", field.u), ("v", field.v)):
        _, slope_x, slope_y, _ = _local_plane(f, use, field.x, field.y, half)
        out[f"d{name}dx"] = slope_x
        out[f"d{name}dy"] = slope_y
    return out


def green_lagrange(dudx, dudy, dvdx, dvdy) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Green-Lagrange strain ``E = (F^T F - I) / 2`` from the displacement gradients.

    Returns
    -------
    exx, eyy, gxy : ndarray
        ``Exx, Eyy`` and ``2 Exy``.

    Examples
    --------
    >>> [round(float(a), 12) for a in green_lagrange(0.3, 0.0, 0.0, -0.09)]
    [0.345, -0.08595, 0.0]
    """
    dudx, dudy, dvdx, dvdy = (np.asarray(g, dtype=np.float64) for g in (dudx, dudy, dvdx, dvdy))
    exx = dudx + 0.5 * (dudx * dudx + dvdx * dvdx)
    eyy = dvdy + 0.5 * (dudy * dudy + dvdy * dvdy)
    gxy = dudy + dvdx + dudx * dudy + dvdx * dvdy
    return exx, eyy, gxy


def _symmetric_eigen(a, b, c):
    """Eigenvalues (larger first) and the angle of the first eigenvector of [[a, b], [b, c]] (radians)."""
    mean = 0.5 * (a + c)
    radius = np.hypot(0.5 * (a - c), b)
    angle = 0.5 * np.arctan2(2.0 * b, a - c)
    return mean + radius, mean - radius, angle


def hencky(dudx, dudy, dvdx, dvdy) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hencky strain ``ln U``, ``U = sqrt(F^T F)`` the right stretch of ``F = I + grad u`` (see the module).

    Returns
    -------
    exx, eyy, gxy : ndarray
        ``(ln U)_xx, (ln U)_yy`` and ``2 (ln U)_xy``; NaN where ``det F <= 0``.

    Examples
    --------
    >>> [round(float(a), 12) for a in hencky(0.3, 0.0, 0.0, -0.09)] == [round(np.log(1.3), 12), round(np.log(0.91), 12), 0.0]
    True
    """
    dudx, dudy, dvdx, dvdy = (np.asarray(g, dtype=np.float64) for g in (dudx, dudy, dvdx, dvdy))
    f11, f12, f21, f22 = 1.0 + dudx, dudy, dvdx, 1.0 + dvdy
    det = f11 * f22 - f12 * f21
    c11 = f11 * f11 + f21 * f21
    c12 = f11 * f12 + f21 * f22
    c22 = f12 * f12 + f22 * f22
    lam1, lam2, angle = _symmetric_eigen(c11, c12, c22)
    with np.errstate(invalid="ignore", divide="ignore"):
        ok = (det > 0) & (lam2 > 0)
        h1 = np.where(ok, 0.5 * np.log(np.where(ok, lam1, 1.0)), np.nan)
        h2 = np.where(ok, 0.5 * np.log(np.where(ok, lam2, 1.0)), np.nan)
    cos, sin = np.cos(angle), np.sin(angle)
    exx = h1 * cos * cos + h2 * sin * sin
    eyy = h1 * sin * sin + h2 * cos * cos
    gxy = 2.0 * (h1 - h2) * sin * cos
    return exx, eyy, gxy


def strain_of_measure(measure: str, dudx, dudy, dvdx, dvdy) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``exx, eyy, gxy`` of ``measure`` (small, green-lagrange or log) from displacement gradients.

    Examples
    --------
    >>> [round(float(a), 12) for a in strain_of_measure("small", 0.3, 0.0, 0.0, -0.09)]
    [0.3, -0.09, 0.0]
    """
    if measure == "green-lagrange":
        return green_lagrange(dudx, dudy, dvdx, dvdy)
    if measure == "log":
        return hencky(dudx, dudy, dvdx, dvdy)
    if measure != "small":
        msg = f"Unknown strain measure {measure!r}; choose one of {', '.join(STRAIN_MEASURES)}."
        raise ParameterError(msg)
    dudx, dudy, dvdx, dvdy = (np.asarray(g, dtype=np.float64) for g in (dudx, dudy, dvdx, dvdy))
    return dudx, dvdy, dudy + dvdx


def principal_strains(exx, eyy, gxy) -> dict[str, np.ndarray]:
    """Principal strains, the direction of the larger one, and the von Mises equivalent strain.

    Parameters
    ----------
    exx, eyy, gxy : ndarray
        A strain tensor's components (``gxy = 2 exy``), of any measure.

    Returns
    -------
    dict
        ``e1 >= e2``; ``angle1``, the angle of e1's direction from the +x axis in degrees,
        in (-90, 90], positive towards +y (down in the image, so clockwise on screen); and
        ``von_mises`` (:data:`VON_MISES_DEFINITION`).

    Examples
    --------
    >>> p = principal_strains(0.0, 0.0, 0.02)
    >>> round(float(p["e1"]), 12), round(float(p["e2"]), 12), round(float(p["angle1"]), 9)
    (0.01, -0.01, 45.0)
    """
    exx, eyy, exy = (np.asarray(a, dtype=np.float64) for a in (exx, eyy, 0.5 * np.asarray(gxy, np.float64)))
    e1, e2, angle = _symmetric_eigen(exx, exy, eyy)
    degrees = np.degrees(angle)
    degrees = np.where(degrees <= -90.0, degrees + 180.0, degrees)
    von_mises = (2.0 / np.sqrt(3.0)) * np.sqrt(np.maximum(e1 * e1 + e1 * e2 + e2 * e2, 0.0))
    return {"e1": e1, "e2": e2, "angle1": degrees, "von_mises": von_mises}


def _displacement_gradients(field: DisplacementField, method: str, window: int | None,
                            valid: np.ndarray) -> dict[str, np.ndarray]:
    """``dudx, dudy, dvdx, dvdy`` on the grid by ``method`` (see :func:`compute_strain`)."""
    if method in ("gradients", "gradients-smoothed"):
        if field.gradients is None:
            msg = (f"Method {method} needs the displacement gradients of Extended DIC, and this result has none "
                   f"(Basic DIC?); use --method differentiate, smooth-differentiate or window.")
            raise ParameterError(msg)
        grads = {name: np.asarray(field.gradients[name], dtype=np.float64) for name in field.gradients}
        grad_valid = valid & np.all([np.isfinite(g) for g in grads.values()], axis=0)
        if method == "gradients-smoothed":
            smoothed = {}
            for name, g in grads.items():
                smoothed[name], _ = moving_average(g, grad_valid, x=field.x, y=field.y, window=window)
            grads = smoothed
        return grads
    if method == "differentiate":
        return _differentiate(field, field.u, field.v, valid)
    elif method == "smooth-differentiate":
        u_s, ok_u = moving_average(field.u, valid, x=field.x, y=field.y, window=window)
        v_s, ok_v = moving_average(field.v, valid, x=field.x, y=field.y, window=window)
        return _differentiate(field, u_s, v_s, ok_u & ok_v)
    else:
        return _plane_fit(field, valid, window)


def _strain_meta(field: DisplacementField, method: str, window: int | None, measure: str) -> dict:
    """A strain file's ``meta``: how it was computed and the displacement result's provenance."""
    meta = {
        "method": method,
        "window": window,
        "measure": measure,
        "definition": MEASURE_DEFINITIONS[measure] or DEFINITION,
        "von_mises_definition": VON_MISES_DEFINITION,
        "min_valid_fraction": MIN_VALID_FRACTION if window else None,
        "source": {key: value for key in ("method", "subset_size", "step", "interpolation")
                   if (value := _meta_value(field.meta, key)) is not None},
    }
    for key in ("inputs", "reference", "deformed", "image_width", "image_height", "image_shape", "scale"):
        if key in field.meta:
            meta["source"][key] = field.meta[key]
    return meta


def compute_strain(field: DisplacementField, *, method: StrainMethod, window: int | None = None,
                   measure: StrainMeasure = "small") -> StrainField:
    """Compute strain (small, Green-Lagrange or Hencky) on the grid of a displacement field.

    Parameters
    ----------
    field : DisplacementField
        A correlation result.
    method : {"differentiate", "smooth-differentiate", "gradients", "gradients-smoothed", "window"}
        See the module docstring.
    window : int, optional
        ``2n+1``, the moving-average or plane-fit window in grid points (odd, >= 3).
        Default: :func:`default_window` of the result's meta. Ignored (and recorded
        as None) by ``differentiate`` and ``gradients``.
    measure : {"small", "green-lagrange", "log"}
        The strain measure computed from the gradients (see the module docstring).

    Returns
    -------
    StrainField
        ``exx, eyy, gxy`` (and ``exy = gxy/2``) on the grid; invalid points are NaN
        with ``valid = False``. ``meta`` holds the method, window, definition and the
        result's provenance.

    Raises
    ------
    ParameterError
        For an unknown method, a window smaller than 3 points or even, or
        ``gradients`` on a result without gradients (Basic DIC).

    References
    ----------
    Hassan, Dyskin & MacNish (DISTRESS); Pan et al., Meas. Sci. Technol. 20 (2009)
    062001, doi:10.1088/0957-0233/20/6/062001; Pan et al., Opt. Lasers Eng. 47 (2009)
    865, doi:10.1016/j.optlaseng.2008.10.014.

    Examples
    --------
    >>> import numpy as np
    >>> from dicpipe.fields import DisplacementField
    >>> y, x = np.mgrid[0:50:10, 0:50:10].astype(float)
    >>> f = DisplacementField(x=x, y=y, u=0.01 * x, v=-0.02 * y, valid=np.ones(x.shape, bool),
    ...                       status=np.zeros(x.shape, np.int8), zncc=np.ones(x.shape),
    ...                       iterations=np.zeros(x.shape, np.int16))
    >>> s = compute_strain(f, method="differentiate")
    >>> round(float(s.exx[2, 2]), 12), round(float(s.eyy[2, 2]), 12)
    (0.01, -0.02)
    """
    if method not in STRAIN_METHODS:
        msg = f"Unknown strain method {method!r}; choose one of {', '.join(STRAIN_METHODS)}."
        raise ParameterError(msg)
    if measure not in STRAIN_MEASURES:
        msg = f"Unknown strain measure {measure!r}; choose one of {', '.join(STRAIN_MEASURES)}."
        raise ParameterError(msg)
    if method in WINDOWED_METHODS:
        window = _check_window(default_window(field.meta) if window is None else window, method)
    else:
        window = None
    valid = np.asarray(field.valid, dtype=bool)
    grads = _displacement_gradients(field, method, window, valid)
    exx, eyy, gxy = strain_of_measure(measure, grads["dudx"], grads["dudy"], grads["dvdx"], grads["dvdy"])
    out_valid = valid & np.isfinite(exx) & np.isfinite(eyy) & np.isfinite(gxy)
    nan = np.nan
    meta = _strain_meta(field, method, window, measure)
    return StrainField(
        x=np.asarray(field.x, dtype=np.float64).copy(),
        y=np.asarray(field.y, dtype=np.float64).copy(),
        exx=np.where(out_valid, exx, nan),
        eyy=np.where(out_valid, eyy, nan),
        gxy=np.where(out_valid, gxy, nan),
        valid=out_valid,
        meta=meta,
    )
