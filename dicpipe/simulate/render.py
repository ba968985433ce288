"""Area-coverage rendering: the fraction of each pixel covered by the union of speckles.

A pixel with centre ``(x, y)`` is the square ``[x - 0.5, x + 0.5] x [y - 0.5, y + 0.5]``
(docs/conventions.md). Its coverage is the area of the square covered by the *union* of
the speckles (overlaps counted once). No image is interpolated: both images of a
pair are rendered from the speckle geometry.

How the coverage is computed, exactly up to floating-point rounding (the error is measured by
``benchmarks/bench_simulate.py --accuracy``):

1. Each speckle's pixel bounding box is classified analytically. A pixel whose four
   corners are inside a speckle is *full* (coverage 1). A pixel whose nearest point is
   outside a speckle's circumscribed circle does not touch it. The rest are *edge*
   pixels of that speckle: its boundary may cross them.
2. A pixel that is not full and is an edge pixel of no speckle has coverage 0.
3. A pixel that is an edge pixel of exactly one disc (and not full) has the exact
   disc/square intersection area, by inclusion-exclusion over the four corners of
   the antiderivative ``F(x, y)`` = area of the disc in ``[0, x] x [0, y]`` (closed
   form with ``arcsin``).
4. A pixel cut by several boundaries (or by an ellipse) is integrated exactly along
   ``y``: the covered length ``l(y)`` of the row segment at height ``y`` is a union of
   chords. Between breakpoints (the pixel's top and bottom, the speckles' tops and
   bottoms, where their boundaries cross the pixel's left and right sides, and where
   two boundaries cross each other) the order of all chord ends is fixed, so
   ``l(y)`` is a fixed sum of chord ends, each ``m(y) +- kappa sqrt(rho^2 - (y - y_c)^2)``
   with ``m`` linear, whose integral is closed form. The structure is read at each
   piece's midpoint. Circle-circle crossings are closed form; ellipse-ellipse
   crossings are the real roots of a quartic (eigenvalues of its companion matrix).

Only edge pixels get any work beyond step 1; with the paper's pattern they are about
a fifth of the image, and those cut by several boundaries a few per cent.
"""

from __future__ import annotations

from typing import Callable, Optional

import numpy as np

from dicpipe.simulate.speckle import Speckles

ProgressCallback = Callable[[int, int], None]

_PAIRS_PER_CHUNK = 1_500_000  # (speckle, pixel) pairs classified at once
_ELEMENTS_PER_CHUNK = 2_000_000  # sub-interval x slot x slot elements integrated at once
_ROWS_PER_CHUNK = 1_000_000  # (disc, pixel row) intervals classified at once (row_intervals)


# --------------------------------------------------------------------------------------
# One disc and one square


def _quadrant_area(x: np.ndarray, y: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Signed area of the disc (centre 0, ``radius``) inside ``[0, x] x [0, y]``."""
    sign = np.sign(x) * np.sign(y)
    ax = np.minimum(np.abs(x), radius)
    ay = np.minimum(np.abs(y), radius)
    r2 = radius * radius
    corner_inside = ax * ax + ay * ay <= r2
    # Where the corner is outside: the boundary meets y = ay at x = xs < ax.
    xs = np.sqrt(np.maximum(r2 - ay * ay, 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        def primitive(t):
            return 0.5 * (t * np.sqrt(np.maximum(r2 - t * t, 0.0)) + r2 * np.arcsin(np.clip(t / radius, -1, 1)))

        outside = ay * xs + primitive(ax) - primitive(xs)
    area = np.where(corner_inside, ax * ay, outside)
    return sign * np.where(radius > 0, area, 0.0)


def disc_square_area(centre_x, centre_y, radius, x0, x1, y0, y1) -> np.ndarray:
    """Exact area of disc ``(centre, radius)`` inside the rectangle ``[x0, x1] x [y0, y1]``.

    Inclusion-exclusion of the signed quadrant antiderivative over the four corners;
    exact to rounding (about ``1e-16 * radius^2``). All arguments broadcast.
    """
    cx, cy, r = (np.asarray(a, dtype=np.float64) for a in (centre_x, centre_y, radius))
    X0, X1 = np.asarray(x0, dtype=np.float64) - cx, np.asarray(x1, dtype=np.float64) - cx
    Y0, Y1 = np.asarray(y0, dtype=np.float64) - cy, np.asarray(y1, dtype=np.float64) - cy
    return (_quadrant_area(X1, Y1, r) - _quadrant_area(X0, Y1, r)
            - _quadrant_area(X1, Y0, r) + _quadrant_area(X0, Y0, r))


# --------------------------------------------------------------------------------------
# Chord description of ellipses


def _chord_parameters(shape: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """For ellipses ``c + A w`` (|w| <= 1): the chord at height y is
    ``m(y) +- kappa sqrt(rho^2 - (y - c_y)^2)`` with ``m(y) = c_x + slope (y - c_y)``.

    Returns slope, kappa, rho and the quadratic-form matrix ``Q = (A A^T)^-1`` as
    (a, b, d) stacked in the last axis.
    """
    a_at = shape @ np.swapaxes(shape, -1, -2)
    det_aat = a_at[..., 0, 0] * a_at[..., 1, 1] - a_at[..., 0, 1] ** 2
    qa = a_at[..., 1, 1] / det_aat
    qb = -a_at[..., 0, 1] / det_aat
    qd = a_at[..., 0, 0] / det_aat
    det_q = qa * qd - qb * qb
    slope = -qb / qa
    kappa = np.sqrt(det_q) / qa
    rho = np.sqrt(qa / det_q)
    return slope, kappa, rho, np.stack([qa, qb, qd], axis=-1)


def _circle_crossings_y(cx1, cy1, r1, cx2, cy2, r2) -> np.ndarray:
    """The y of the (up to two) crossing points of two circles; NaN where none."""
    dx, dy = cx2 - cx1, cy2 - cy1
    dist2 = dx * dx + dy * dy
    dist = np.sqrt(dist2)
    with np.errstate(invalid="ignore", divide="ignore"):
        along = (r1 * r1 - r2 * r2 + dist2) / (2 * dist)
        half = np.sqrt(r1 * r1 - along * along)
        base_y = cy1 + along * dy / dist
        offset = half * dx / dist
    crossing = (dist > 0) & (dist < r1 + r2) & (dist > np.abs(r1 - r2))
    ys = np.stack([base_y + offset, base_y - offset], axis=-1)
    return np.where(crossing[..., None], ys, np.nan)


def _ellipse_crossings_y(c1, shape1, c2, q2) -> np.ndarray:
    """The y of the (up to four) crossing points of ellipse 1 (``c1 + A1 w``) with the
    boundary ``(p - c2)^T Q2 (p - c2) = 1`` of ellipse 2; NaN where none.

    The boundary of ellipse 1 is parametrised by ``w = ((1 - z^2), 2 z) / (1 + z^2)``
    over each half (z in [-1, 1], and the same with ``-w``); substitution gives a
    quartic in z whose real roots are found as companion-matrix eigenvalues.
    """
    n = c1.shape[0]
    q2m = np.empty((n, 2, 2))
    q2m[:, 0, 0], q2m[:, 0, 1], q2m[:, 1, 0], q2m[:, 1, 1] = q2[:, 0], q2[:, 1], q2[:, 1], q2[:, 2]
    results = []
    for flip in (1.0, -1.0):
        a1 = shape1 * flip
        delta = c1 - c2
        m = np.swapaxes(a1, 1, 2) @ q2m @ a1
        g = np.einsum("nji,njk,nk->ni", a1, q2m, delta)
        h0 = np.einsum("ni,nij,nj->n", delta, q2m, delta) - 1.0
        m11, m12, m22, g1, g2 = m[:, 0, 0], m[:, 0, 1], m[:, 1, 1], g[:, 0], g[:, 1]
        coeffs = np.stack([m11 - 2 * g1 + h0, -4 * m12 + 4 * g2, -2 * m11 + 4 * m22 + 2 * h0,
                           4 * m12 + 4 * g2, m11 + 2 * g1 + h0], axis=1)
        scale = np.max(np.abs(coeffs), axis=1, keepdims=True)
        scale = np.where(scale > 0, scale, 1.0)
        coeffs = coeffs / scale
        lead = coeffs[:, 0]
        lead = np.where(np.abs(lead) < 1e-14, 1e-14, lead)
        companion = np.zeros((n, 4, 4))
        companion[:, 0, :] = -coeffs[:, 1:] / lead[:, None]
        companion[:, 1, 0] = companion[:, 2, 1] = companion[:, 3, 2] = 1.0
        roots = np.linalg.eigvals(companion) if n else np.zeros((0, 4), dtype=complex)
        z = roots.real
        real = (np.abs(roots.imag) <= 1e-6 * (1 + np.abs(z))) & (np.abs(z) <= 1.0 + 1e-9)
        denominator = 1 + z * z
        wx, wy = (1 - z * z) / denominator, 2 * z / denominator
        y = c1[:, 1:2] + a1[:, 1, 0:1] * wx + a1[:, 1, 1:2] * wy
        results.append(np.where(real, y, np.nan))
    return np.concatenate(results, axis=1)


# --------------------------------------------------------------------------------------
# Union of several speckles inside one pixel, integrated exactly along y


def _integral_sqrt(t0, t1, rho):
    """Integral of sqrt(rho^2 - t^2) from t0 to t1 (both clipped to [-rho, rho])."""
    def primitive(t):
        t = np.clip(t, -rho, rho)
        with np.errstate(invalid="ignore", divide="ignore"):
            return 0.5 * (t * np.sqrt(np.maximum(rho * rho - t * t, 0.0))
                          + rho * rho * np.arcsin(np.clip(np.where(rho > 0, t / rho, 0.0), -1, 1)))

    return primitive(t1) - primitive(t0)


def _union_coverage(cx, cy, slope, kappa, rho, crossings) -> np.ndarray:
    """Exact area of the union of k chord-described shapes inside ``[-0.5, 0.5]^2``.

    Parameters
    ----------
    cx, cy, slope, kappa, rho : ndarray, shape (m, k)
        Shapes in coordinates relative to the pixel centre.
    crossings : ndarray, shape (m, p)
        y of the boundary crossings between the shapes (NaN entries ignored).
    """
    m, k = cx.shape
    x0, x1, y0, y1 = -0.5, 0.5, -0.5, 0.5
    # Where each boundary crosses the vertical sides x = x0, x1: from
    # (s^2 + kappa^2) t^2 - 2 s X t + X^2 - kappa^2 rho^2 = 0 with X = side - cx, t = y - cy.
    side_ys = []
    for side in (x0, x1):
        X = side - cx
        quad_a = slope * slope + kappa * kappa
        disc = (slope * X) ** 2 - quad_a * (X * X - kappa * kappa * rho * rho)
        root = np.sqrt(np.where(disc >= 0, disc, np.nan))
        side_ys.append(cy + (slope * X + root) / quad_a)
        side_ys.append(cy + (slope * X - root) / quad_a)
    breaks = np.concatenate([np.full((m, 1), y0), np.full((m, 1), y1), cy - rho, cy + rho, *side_ys, crossings],
                            axis=1)
    breaks = np.where(np.isfinite(breaks), breaks, y0)
    breaks = np.sort(np.clip(breaks, y0, y1), axis=1)
    # Keep only the pieces of non-zero height (most candidate breakpoints lie outside the pixel).
    piece_width = breaks[:, 1:] - breaks[:, :-1]
    owner, column = np.nonzero(piece_width > 0)
    lower = breaks[owner, column]
    upper = breaks[owner, column + 1]
    width_y = upper - lower
    cx, cy, slope, kappa, rho = (a[owner] for a in (cx, cy, slope, kappa, rho))  # (n, k)
    mid = 0.5 * (lower + upper)
    # Chords at the midpoints: (n, k)
    t_mid = mid[:, None] - cy
    active = np.abs(t_mid) < rho
    half = kappa * np.sqrt(np.maximum(rho * rho - t_mid * t_mid, 0.0))
    centre = cx + slope * t_mid
    lo, hi = centre - half, centre + half
    nonempty = active & (np.maximum(lo, x0) < np.minimum(hi, x1))
    # Union ends: a chord end counts unless another chord covers it (ties go to the lower index).
    lo_j, hi_j, ne_j = lo[:, None, :], hi[:, None, :], nonempty[:, None, :]
    lo_i, hi_i = lo[:, :, None], hi[:, :, None]
    lower_index = np.tril(np.ones((k, k), dtype=bool), -1)  # [i, j] True where j < i
    not_self = ~np.eye(k, dtype=bool)
    hi_covered = np.any(ne_j & not_self & (lo_j < hi_i) & ((hi_i < hi_j) | ((hi_i == hi_j) & lower_index)),
                        axis=2)
    lo_covered = np.any(ne_j & not_self & (lo_i < hi_j) & ((lo_j < lo_i) | ((lo_j == lo_i) & lower_index)),
                        axis=2)
    right_end = nonempty & (hi < x1) & ~hi_covered
    left_end = nonempty & (lo > x0) & ~lo_covered
    right_side = np.any(nonempty & (hi >= x1), axis=1)
    left_side = np.any(nonempty & (lo <= x0), axis=1)
    # Integrals over each piece of the chord ends m(y) +- kappa sqrt(rho^2 - t^2).
    t_lo = lower[:, None] - cy
    t_hi = upper[:, None] - cy
    integral_centre = cx * width_y[:, None] + slope * 0.5 * (t_hi - t_lo) * (t_hi + t_lo)
    ends = right_end | left_end
    integral_half = np.zeros_like(t_lo)
    integral_half[ends] = kappa[ends] * _integral_sqrt(t_lo[ends], t_hi[ends], rho[ends])
    total = (np.sum(np.where(right_end, integral_centre + integral_half, 0.0), axis=1)
             - np.sum(np.where(left_end, integral_centre - integral_half, 0.0), axis=1)
             + (right_side * x1 - left_side * x0) * width_y)
    return np.bincount(owner, weights=total, minlength=m)


# --------------------------------------------------------------------------------------
# The image


def _spans(starts: np.ndarray, stops: np.ndarray) -> np.ndarray:
    """Concatenated ``arange(start, stop)`` of every interval (empty where stop <= start)."""
    lengths = np.maximum(stops - starts, 0)
    total = int(lengths.sum())
    offsets = np.repeat(starts - np.cumsum(lengths) + lengths, lengths)
    return offsets + np.arange(total)


def _classify_discs_by_rows(px, py, radius, index, *, width, height, progress):
    """Full and edge pixels of discs from their row intervals (no dense bounding-box stencil).

    In pixel row ``r`` (``dy0 = r - 1/2 - c_y``, ``dy1 = dy0 + 1``) the pixels with all four corners
    inside the disc are the columns with ``|x - c_x| +- 1/2 <= a``, ``a = sqrt(rho^2 - max(dy0^2, dy1^2))``;
    those whose nearest point is inside are ``|x - c_x| - 1/2 < b`` with ``b = sqrt(rho^2 - d^2)``, ``d``
    the row's nearest distance to ``c_y``. The same classes as the stencil, up to rounding at
    the interval ends (where the exact area is computed anyway, or differs from 0 or 1 by rounding).
    Full pixels are marked by a difference array along each row; cost grows with the perimeter.
    """
    full_count = np.zeros(height * (width + 1), dtype=np.int64)
    edge_pixels: list[np.ndarray] = []
    edge_speckles: list[np.ndarray] = []
    done = 0
    rows_total = np.cumsum(np.floor(2 * radius[index] + 2))
    start = 0
    while start < index.size:
        before = rows_total[start - 1] if start else 0.0
        count = max(1, int(np.searchsorted(rows_total, before + _ROWS_PER_CHUNK)) - start)
        chunk = index[start:start + count]
        start += count
        cx, cy, r = px[chunk], py[chunk], radius[chunk]
        row_first = np.maximum(np.floor(cy - r + 0.5).astype(np.int64), 0)
        row_last = np.minimum(np.floor(cy + r + 0.5).astype(np.int64), height - 1)
        n_rows = np.maximum(row_last - row_first + 1, 0)
        owner = np.repeat(np.arange(chunk.size), n_rows)
        rows = _spans(row_first, row_last + 1)
        cx, cy, r2 = cx[owner], cy[owner], (r * r)[owner]
        dy0 = rows - 0.5 - cy
        dy1 = dy0 + 1.0
        far_y2 = np.maximum(dy0 * dy0, dy1 * dy1)
        near_y = np.maximum(np.maximum(dy0, -dy1), 0.0)
        with np.errstate(invalid="ignore"):
            a = np.sqrt(np.where(r2 >= far_y2, r2 - far_y2, np.nan))
            b = np.sqrt(np.where(r2 > near_y * near_y, r2 - near_y * near_y, np.nan))
        touch_lo = np.where(np.isfinite(b), np.floor(cx - b - 0.5) + 1, 0).astype(np.int64)
        touch_hi = np.where(np.isfinite(b), np.ceil(cx + b + 0.5) - 1, -1).astype(np.int64)
        touch_lo = np.maximum(touch_lo, 0)
        touch_hi = np.minimum(touch_hi, width - 1)
        full_lo = np.where(np.isfinite(a), np.ceil(cx - a + 0.5), 1).astype(np.int64)
        full_hi = np.where(np.isfinite(a), np.floor(cx + a - 0.5), 0).astype(np.int64)
        full_lo = np.maximum(full_lo, touch_lo)
        full_hi = np.minimum(full_hi, touch_hi)
        has_full = full_hi >= full_lo
        base = rows * (width + 1)
        full_count += np.bincount(base[has_full] + full_lo[has_full], minlength=full_count.size)
        full_count -= np.bincount(base[has_full] + full_hi[has_full] + 1, minlength=full_count.size)
        # Edge intervals: left of the full span and right of it (or the whole touching span).
        left_hi = np.where(has_full, full_lo - 1, touch_hi)
        right_lo = np.where(has_full, full_hi + 1, touch_hi + 1)
        for lo, hi in ((touch_lo, left_hi), (right_lo, touch_hi)):
            lengths = np.maximum(hi - lo + 1, 0)
            columns = _spans(lo, hi + 1)
            edge_pixels.append(np.repeat(rows, lengths) * width + columns)
            edge_speckles.append(np.repeat(chunk[owner], lengths))
        done += chunk.size
        if progress is not None:
            progress(done, index.size)
    full = np.cumsum(full_count.reshape(height, width + 1), axis=1)[:, :width] > 0
    return full.ravel(), edge_pixels, edge_speckles


def _squares_per_chunk(k: int, is_ellipse: bool) -> int:
    """Squares of ``k`` speckles each integrated at once (about ``_ELEMENTS_PER_CHUNK`` elements)."""
    pieces_estimate = 2 + 6 * k + 2 * k * (k - 1) * (2 if is_ellipse else 1)
    return max(1, _ELEMENTS_PER_CHUNK // (pieces_estimate * k * k))


def _union_in_unit_squares(speckles: Speckles, members: np.ndarray, cx: np.ndarray, cy: np.ndarray,
                           chords: tuple | None) -> np.ndarray:
    """Covered area of unit squares ``[-1/2, 1/2]^2`` holding ``k`` speckles each.

    ``members`` (m, k) are the speckles of each square and ``cx, cy`` (m, k) their centres
    relative to its centre; ``chords`` the :func:`_chord_parameters` of all speckles for
    ellipses (None for discs). The union is integrated along ``y`` between the crossings of
    every pair of boundaries (:func:`_union_coverage`).
    """
    k = members.shape[1]
    pairs_i, pairs_j = np.triu_indices(k, 1)
    if chords is not None:
        slope_all, kappa_all, rho_all, quad_all = chords
        slope, kappa, rho = slope_all[members], kappa_all[members], rho_all[members]
        crossings = []
        for i, j in zip(pairs_i, pairs_j):
            c_i = np.stack([cx[:, i], cy[:, i]], axis=1)
            c_j = np.stack([cx[:, j], cy[:, j]], axis=1)
            crossings.append(_ellipse_crossings_y(c_i, speckles.shape[members[:, i]], c_j, quad_all[members[:, j]]))
        crossing_y = np.concatenate(crossings, axis=1) if crossings else np.zeros((cx.shape[0], 0))
    else:
        radius = speckles.radius[members]
        slope, kappa, rho = np.zeros_like(cx), np.ones_like(cx), radius
        crossing_y = _circle_crossings_y(cx[:, pairs_i], cy[:, pairs_i], radius[:, pairs_i],
                                         cx[:, pairs_j], cy[:, pairs_j], radius[:, pairs_j])
        crossing_y = crossing_y.reshape(cx.shape[0], -1)
    return _union_coverage(cx, cy, slope, kappa, rho, crossing_y)


def render_coverage(speckles: Speckles, *, width: int, height: int, x_start: int = 0, y_start: int = 0,
                    row_intervals: bool = False, progress: Optional[ProgressCallback] = None) -> np.ndarray:
    """Fraction of each pixel's area covered by the union of the speckles.

    Parameters
    ----------
    speckles : Speckles
        Discs (``shape`` None) or ellipses, in pixel coordinates.
    width, height : int
        Size of the rendered region (px).
    x_start, y_start : int
        Coordinates of the centre of the region's top-left pixel (negative to
        render a margin around an image).
    progress : callable, optional
        ``progress(done, total)`` over the speckles classified.
    row_intervals : bool
        Classify discs (not ellipses) from their row intervals instead of a dense stencil over
        each bounding box: the same coverage up to rounding, with a cost that grows with the
        discs' perimeters rather than their areas (used by the optics blur's fine grids, where
        discs are tens of cells wide). Off by default, so that images rendered without blur keep
        their bytes.

    Returns
    -------
    ndarray of float64, shape (height, width)
        Coverage in [0, 1]; exact up to floating-point rounding (see the module notes).
    """
    is_ellipse = speckles.shape is not None
    px = speckles.x - x_start
    py = speckles.y - y_start
    extent_x, extent_y, outer, chords = _extents(speckles)
    keep = ((px + extent_x > -0.5) & (px - extent_x < width - 0.5) & (py + extent_y > -0.5)
            & (py - extent_y < height - 0.5) & (outer > 0))
    index = np.flatnonzero(keep)
    index = index[np.argsort(np.maximum(extent_x[index], extent_y[index]), kind="stable")]
    if row_intervals and not is_ellipse:
        full, edge_pixels, edge_speckles = _classify_discs_by_rows(px, py, speckles.radius, index, width=width,
                                                                    height=height, progress=progress)
    else:
        full, edge_pixels, edge_speckles = _classify_by_stencil(px, py, extent_x, extent_y, outer, chords, index,
                                                                width=width, height=height, progress=progress)
    coverage = full.astype(np.float64)
    if not edge_pixels:
        return coverage.reshape(height, width)
    _cover_edge_pixels(coverage, full, np.concatenate(edge_pixels), np.concatenate(edge_speckles), speckles, px, py,
                       chords, width=width)
    np.clip(coverage, 0.0, 1.0, out=coverage)
    return coverage.reshape(height, width)


def _extents(speckles: Speckles):
    """Half extents along x and y, outer radius and (ellipses) chord parameters of each speckle."""
    if speckles.shape is None:
        return speckles.radius, speckles.radius, speckles.radius, None
    shape = speckles.shape
    extent_x = np.hypot(shape[:, 0, 0], shape[:, 0, 1])
    extent_y = np.hypot(shape[:, 1, 0], shape[:, 1, 1])
    singular = np.linalg.svd(shape, compute_uv=False)
    return extent_x, extent_y, singular[:, 0], _chord_parameters(shape)


def _classify_by_stencil(px, py, extent_x, extent_y, outer, chords, index, *, width, height, progress):
    """Pixels fully covered, and (pixel, speckle) pairs of the pixels a boundary may cut, by stencils.

    The speckles ``index`` (sorted by size) go in chunks of similar size, so that one
    stencil over each bounding box fits them all.
    """
    full = np.zeros(width * height, dtype=bool)
    edge_pixels: list[np.ndarray] = []
    edge_speckles: list[np.ndarray] = []
    done = 0
    start = 0
    while start < index.size:
        biggest = max(extent_x[index[start]], extent_y[index[start]])
        per = int(np.floor(2 * biggest)) + 2
        count = max(1, _PAIRS_PER_CHUNK // (per * per))
        chunk = index[start:start + count]
        start += count
        flat, valid, inside = _stencil(px[chunk], py[chunk], extent_x[chunk], extent_y[chunk], outer[chunk],
                                       None if chords is None else chords[3][chunk], width=width, height=height)
        full[flat[valid & inside]] = True
        edge = valid & ~inside
        edge_pixels.append(flat[edge])
        edge_speckles.append(np.broadcast_to(chunk[:, None, None], edge.shape)[edge])
        done += chunk.size
        if progress is not None:
            progress(done, index.size)
    return full, edge_pixels, edge_speckles


def _stencil(cxs, cys, ex, ey, outer, quad, *, width, height):
    """For a chunk of speckles, the flat pixel index of each bounding-box cell, whether it may be
    touched (in the image, nearest point within the outer radius) and whether it is fully inside."""
    size_x = int(np.floor(2 * ex.max())) + 2
    size_y = int(np.floor(2 * ey.max())) + 2
    col0 = np.floor(cxs - ex + 0.5).astype(np.int64)
    row0 = np.floor(cys - ey + 0.5).astype(np.int64)
    cols = col0[:, None] + np.arange(size_x)  # (n, kx)
    rows = row0[:, None] + np.arange(size_y)  # (n, ky)
    col_ok = (cols >= 0) & (cols < width) & (cols <= np.floor(cxs + ex + 0.5)[:, None])
    row_ok = (rows >= 0) & (rows < height) & (rows <= np.floor(cys + ey + 0.5)[:, None])
    dx0 = (cols - 0.5 - cxs[:, None])[:, None, :]
    dx1 = dx0 + 1.0
    dy0 = (rows - 0.5 - cys[:, None])[:, :, None]
    dy1 = dy0 + 1.0
    near2 = np.maximum(np.maximum(dx0, -dx1), 0.0) ** 2 + np.maximum(np.maximum(dy0, -dy1), 0.0) ** 2
    outer_c = outer[:, None, None]
    valid = row_ok[:, :, None] & col_ok[:, None, :] & (near2 < outer_c * outer_c)
    if quad is not None:
        qa, qb, qd = (quad[:, i][:, None, None] for i in range(3))
        inside = np.ones(valid.shape, dtype=bool)
        for cdx in (dx0, dx1):
            for cdy in (dy0, dy1):
                inside &= qa * cdx * cdx + 2 * qb * cdx * cdy + qd * cdy * cdy <= 1.0
    else:
        far2 = np.maximum(dx0 * dx0, dx1 * dx1) + np.maximum(dy0 * dy0, dy1 * dy1)
        inside = far2 <= outer_c * outer_c
    flat = rows[:, :, None] * width + cols[:, None, :]
    return flat, valid, inside


def _cover_edge_pixels(coverage, full, pixels, owners, speckles: Speckles, px, py, chords, *, width) -> None:
    """Fill ``coverage`` at the pixels a boundary cuts (not fully covered) with their exact covered area.

    A pixel cut by one disc gets the closed form :func:`disc_square_area`; pixels cut by
    ``k`` speckles (or by ellipses) go by groups of equal ``k`` to :func:`_union_in_unit_squares`.
    """
    cut = ~full[pixels]
    pixels, owners = pixels[cut], owners[cut]
    order = np.lexsort((owners, pixels))
    pixels, owners = pixels[order], owners[order]
    unique, first, counts = np.unique(pixels, return_index=True, return_counts=True)
    pixel_x = (unique % width).astype(np.float64)
    pixel_y = (unique // width).astype(np.float64)
    is_ellipse = chords is not None
    if not is_ellipse:
        single = counts == 1
        s = owners[first[single]]
        coverage[unique[single]] = disc_square_area(px[s], py[s], speckles.radius[s], pixel_x[single] - 0.5,
                                                    pixel_x[single] + 0.5, pixel_y[single] - 0.5,
                                                    pixel_y[single] + 0.5)
        groups = np.unique(counts[~single])
    else:
        groups = np.unique(counts)
    for k in groups:
        chosen = np.flatnonzero(counts == k)
        slots = first[chosen][:, None] + np.arange(k)  # (m, k) rows of the pair list
        members = owners[slots]
        per_chunk = _squares_per_chunk(k, is_ellipse)
        for begin in range(0, chosen.size, per_chunk):
            sel = slice(begin, begin + per_chunk)
            mem = members[sel]
            ox, oy = pixel_x[chosen[sel]][:, None], pixel_y[chosen[sel]][:, None]
            coverage[unique[chosen[sel]]] = _union_in_unit_squares(speckles, mem, px[mem] - ox, py[mem] - oy, chords)


# --------------------------------------------------------------------------------------
# Helpers for other renderers (the optics blur's cells of partly covered pixels)


def _disc_unit_square_area(centre_x: np.ndarray, centre_y: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """:func:`disc_square_area` for the square ``[-1/2, 1/2]^2``, the corners sharing their terms.

    The same inclusion-exclusion of the quadrant antiderivative; the parts that depend on one
    coordinate only (``min(|x|, r)`` and its primitive, the chord end ``sqrt(r^2 - y^2)`` and
    its primitive) are computed once per side instead of once per corner (half the square
    roots and arcsines).
    """
    r2 = radius * radius

    def primitive(t):
        return 0.5 * (t * np.sqrt(np.maximum(r2 - t * t, 0.0)) + r2 * np.arcsin(np.clip(t / radius, -1, 1)))

    sides_x = []
    for side in (-0.5, 0.5):
        x = side - centre_x
        ax = np.minimum(np.abs(x), radius)
        sides_x.append((np.sign(x), ax, primitive(ax)))
    sides_y = []
    for side in (-0.5, 0.5):
        y = side - centre_y
        ay = np.minimum(np.abs(y), radius)
        xs = np.sqrt(np.maximum(r2 - ay * ay, 0.0))
        sides_y.append((np.sign(y), ay, ay * xs - primitive(xs)))
    area = np.zeros(np.broadcast(centre_x, centre_y, radius).shape)
    for (sign_x, ax, prim_x), corner_x in zip(sides_x, (-1.0, 1.0)):
        for (sign_y, ay, rest_y), corner_y in zip(sides_y, (-1.0, 1.0)):
            quadrant = np.where(ax * ax + ay * ay <= r2, ax * ay, rest_y + prim_x)
            area += (corner_x * corner_y) * sign_x * sign_y * quadrant
    return area


def _union_areas_in_unit_squares(speckles: Speckles, owners: np.ndarray, relative_x: np.ndarray,
                                 relative_y: np.ndarray, first: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Exact area of the union of each square's speckles inside the square ``[-1/2, 1/2]^2``.

    The same closed forms as :func:`render_coverage` uses for its edge pixels (one disc:
    :func:`disc_square_area`; several, or ellipses: the union integrated along ``y``), for
    squares given as lists of speckles instead of a grid.

    Parameters
    ----------
    speckles : Speckles
        Radii and shapes in the squares' units (side 1); the centres are not read.
    owners : ndarray of int, shape (pairs,)
        Speckle of each (square, speckle) pair, the pairs of a square consecutive.
    relative_x, relative_y : ndarray, shape (pairs,)
        Centre of the pair's speckle relative to its square's centre.
    first, counts : ndarray of int, shape (squares,)
        First pair and number of pairs of each square (no speckle twice in a square).

    Returns
    -------
    ndarray of float64, shape (squares,)
        Covered area of each square, clipped to [0, 1].
    """
    areas = np.zeros(first.size)
    is_ellipse = speckles.shape is not None
    chords = _chord_parameters(speckles.shape) if is_ellipse else None
    if is_ellipse:
        groups = np.unique(counts)
    else:
        single = np.flatnonzero(counts == 1)
        pair = first[single]
        areas[single] = _disc_unit_square_area(relative_x[pair], relative_y[pair], speckles.radius[owners[pair]])
        groups = np.unique(counts[counts > 1])
    for k in groups:
        chosen = np.flatnonzero(counts == k)
        per_chunk = _squares_per_chunk(k, is_ellipse)
        for begin in range(0, chosen.size, per_chunk):
            squares = chosen[begin:begin + per_chunk]
            slots = first[squares][:, None] + np.arange(k)  # (m, k) pairs of each square
            areas[squares] = _union_in_unit_squares(speckles, owners[slots], relative_x[slots], relative_y[slots],
                                                    chords)
    np.clip(areas, 0.0, 1.0, out=areas)
    return areas
