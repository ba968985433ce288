"""Optics blur of the continuous speckle pattern: a Gaussian PSF integrated over square pixels.

With a Gaussian point-spread function of standard deviation ``s`` px and square pixels of
side 1, the camera records at pixel centre ``n``

    I(n) = integral of pattern(p) K(p - n) dp,   K(x, y) = k(x) k(y),
    k(t) = [erf((t + 1/2) / (s sqrt 2)) - erf((t - 1/2) / (s sqrt 2))] / 2,

the Gaussian convolved with the pixel box (the pattern is 1 inside a speckle, 0 outside).
Blurring the pixel-sampled coverage instead (a discrete filter after sampling) keeps the
aliasing of the hard speckle edges, because the box-integrated pattern is not band-limited.

How it is computed here:

1. Each pixel is split into ``f x f`` square cells, each with the *exact* area fraction
   covered by the speckles (the direct form ``_render_blurred_fine_grid`` renders every cell
   with :func:`dicpipe.simulate.render.render_coverage` on the geometry scaled by ``f``;
   step 4 says which cells :func:`render_blurred` renders).
2. The integral is the sum over cells of the cell's coverage times the integral of ``K``
   over the cell. ``K`` is separable and the cells are rectangles, so the integral of ``K``
   over a cell is the product of 1-D cell integrals of ``k``, in closed form with
   ``G(t) = s [psi((t + 1/2)/s) - psi((t - 1/2)/s)]``, ``psi(z) = z Phi(z) + phi(z)``
   (``Phi``, ``phi``: the standard normal CDF and density). The weights are normalised to
   sum to 1 over the kernel's window, so a uniform pattern is preserved exactly.
3. This is exact for every cell that is fully covered or empty; only cells cut by a speckle
   boundary carry an error: the variation of ``K`` across the cell times the covered part's
   offset from the cell centre, which shrinks as ``1/f^2``.
4. The sum is not taken over every cell. With ``P`` the exact pixel coverage and ``U(P)`` its
   value repeated over each pixel's cells, the cell coverage is ``U(P) + r``. A cell's
   coverage lies in [0, 1] and the mean of a pixel's cells is ``P``, so the residual ``r`` is
   zero in every pixel with ``P`` = 0 or 1, touched or crossed by boundaries or not (e.g. a
   pixel covered only by the union of two overlapping discs). The sum over ``U(P)`` is a
   pixel-level separable kernel (each pixel's cell weights summed: ``2 H + 1`` taps,
   ``H = ceil(4 s) + 1``) applied to ``P``. Only the pixels that a speckle touches and none
   covers (found from each speckle's row spans) get cells: the cells inside a speckle from
   the chords at the cell row's top and bottom, the cells its boundary cuts with the exact
   areas of :func:`dicpipe.simulate.render.render_coverage`'s closed forms, ``P`` as their mean;
   each such pixel then adds ``W r W^T`` (``W`` the ``(2 H + 1) x f`` weights of its cells) to
   the ``(2 H + 1)^2`` pixels around it. This is the same sum as over the whole fine grid, up
   to rounding (``_render_blurred_fine_grid``, the direct form, agrees in
   tests/unit/test_simulate_optics.py), and it renders the cells of only the pixels that
   boundaries cut (their share of a paper pattern's pixels: the ``# paper-SIZE pattern``
   lines of ``benchmarks/bench_simulate.py``). The image is done in
   strips of rows with a halo of ``H`` px, and the cut pixels in chunks, so memory is bounded
   whatever the image size.

The remaining error against ``f = 32`` is measured by
``benchmarks/bench_simulate.py --blur-accuracy``.

References
----------
G. M. Hassan, A. V. Dyskin, C. K. MacNish, "A comparative study of techniques of distant
reconstruction of displacement fields by using DISTRESS simulator" (area-coverage rendering).
M. A. Sutton, J.-J. Orteu, H. W. Schreier, *Image Correlation for Shape, Motion and
Deformation Measurements*, Springer (2009), doi:10.1007/978-0-387-78747-3, ch. 3 (the camera's
pixel integration of the optical image).
"""

from __future__ import annotations

import math
from typing import Callable, Optional

import numpy as np

from dicpipe.errors import ParameterError
from dicpipe.simulate.render import _chord_parameters, _spans, _union_areas_in_unit_squares, render_coverage
from dicpipe.simulate.speckle import Speckles

ProgressCallback = Callable[[int, int], None]

MIN_OVERSAMPLE = 8
MAX_OVERSAMPLE = 32
# Fine cells (float64) rendered at once; bounds the strip's memory (about 8 bytes each, plus
# the renderer's own chunks).
_FINE_CELLS_PER_STRIP = 12_000_000
# render_blurred: pixels of the extended grid per strip, and cells (plus per-pixel kernel
# products) of partly covered pixels handled at once.
_PIXELS_PER_STRIP = 1_000_000
# Small enough for the per-chunk arrays to stay in cache.
_CELLS_PER_CHUNK = 500_000
_PRODUCT_SIZE = 200_000  # multiply-adds per matrix product in _pixel_sums (one BLAS thread)
MAX_CELLS_PER_SIDE = 64  # the covered cells of a pixel's cell row are held as the bits of a uint64
_BITS_OF_OCTET = ((np.arange(256)[:, None] >> np.arange(8)) & 1).astype(np.float64)  # [byte, bit]


def blur_halo(blur_sigma: float) -> int:
    """Pixels of pattern needed on each side of a pixel: ``ceil(4 s) + 1``."""
    return int(math.ceil(4.0 * blur_sigma)) + 1


def choose_oversample(blur_sigma: float) -> int:
    """Cells per pixel side for ``blur_sigma``: ``clip(ceil(4 / s), 8, 32)``.

    The error of the cell quadrature grows with the kernel's slope across a cell, which
    scales as ``1 / (s f)``; ``f = 4 / s`` keeps ``s f >= 4`` down to ``s = 0.125`` px
    (``f = 8`` for ``s >= 0.5``). The errors are measured by
    ``benchmarks/bench_simulate.py --blur-accuracy``.
    """
    if not (math.isfinite(blur_sigma) and blur_sigma > 0):
        msg = f"--blur-sigma must be positive for the continuous blur, not {blur_sigma:g}."
        raise ParameterError(msg)
    return int(min(MAX_OVERSAMPLE, max(MIN_OVERSAMPLE, math.ceil(4.0 / blur_sigma - 1e-9))))


def _psi(z: np.ndarray) -> np.ndarray:
    """Antiderivative of the standard normal CDF: ``z Phi(z) + phi(z)``."""
    from scipy.special import ndtr  # here, not at the top: simulate's usage errors load no SciPy

    return z * ndtr(z) + np.exp(-0.5 * z * z) / math.sqrt(2.0 * math.pi)


def pixel_kernel_integral(t: np.ndarray, blur_sigma: float) -> np.ndarray:
    """``G(t)``, the integral of ``k`` from ``-inf`` to ``t`` (Gaussian convolved with the pixel box)."""
    t = np.asarray(t, dtype=np.float64)
    s = float(blur_sigma)
    return s * (_psi((t + 0.5) / s) - _psi((t - 0.5) / s))


def cell_weights(blur_sigma: float, oversample: int) -> np.ndarray:
    """The 1-D weights of the ``(2 H + 1) f`` cells around a pixel (``H`` = :func:`blur_halo`).

    Weight ``d`` is the integral of ``k`` over cell ``d``, whose centre is at offset
    ``(d + 1/2) / f - H - 1/2`` px from the pixel centre; normalised to sum 1.
    """
    halo = blur_halo(blur_sigma)
    edges = np.arange((2 * halo + 1) * oversample + 1, dtype=np.float64) / oversample - halo - 0.5
    weights = np.diff(pixel_kernel_integral(edges, blur_sigma))
    return weights / weights.sum()


def _decimation_matrix(weights: np.ndarray, oversample: int, count: int):
    """Sparse ``(count, f (count - 1) + len(weights))`` matrix: row ``j`` holds ``weights`` from column ``f j``."""
    from scipy.sparse import csr_matrix  # deferred, as ndtr above: simulate's usage errors load no SciPy

    taps = weights.size
    columns = oversample * np.arange(count)[:, None] + np.arange(taps)
    indptr = np.arange(count + 1) * taps
    return csr_matrix((np.tile(weights, count), columns.ravel(), indptr),
                      shape=(count, oversample * (count - 1) + taps))


def _scaled(speckles: Speckles, index: np.ndarray, oversample: int, x_origin: float,
            y_origin: float) -> Speckles:
    """Speckles ``index`` in fine-cell coordinates: fine cell ``m`` covers ``[m - 1/2, m + 1/2]``,
    with the left/top edge of the fine grid at pixel position ``x_origin - 1/2``, ``y_origin - 1/2``."""
    f = float(oversample)
    shape = None if speckles.shape is None else speckles.shape[index] * f
    return Speckles(x=f * (speckles.x[index] - x_origin + 0.5) - 0.5, y=f * (speckles.y[index] - y_origin + 0.5) - 0.5,
                    radius=speckles.radius[index] * f, shape=shape)


def _render_blurred_fine_grid(speckles: Speckles, *, width: int, height: int, blur_sigma: float,
                              oversample: int | None = None, x_start: float = 0.0, y_start: float = 0.0,
                              progress: Optional[ProgressCallback] = None) -> np.ndarray:
    """The same sum as :func:`render_blurred` over the whole fine grid (every cell rendered).

    The direct form of the quadrature (module notes, steps 1-4), kept as the reference that
    :func:`render_blurred` is tested and benchmarked against. Same arguments and result.
    """
    f = choose_oversample(blur_sigma) if oversample is None else int(oversample)
    if f < 1:
        msg = f"The blur's oversampling must be a positive number of cells per pixel, not {oversample!r}."
        raise ParameterError(msg)
    halo = blur_halo(blur_sigma)
    weights = cell_weights(blur_sigma, f)
    fine_width = (width + 2 * halo) * f
    rows_per_strip = max(1, _FINE_CELLS_PER_STRIP // (fine_width * f) - 2 * halo)
    x_origin = x_start - halo  # centre of the first fine grid's left pixel
    if speckles.shape is None:
        extent_y = speckles.radius
        extent_x = speckles.radius
    else:
        extent_x = np.hypot(speckles.shape[:, 0, 0], speckles.shape[:, 0, 1])
        extent_y = np.hypot(speckles.shape[:, 1, 0], speckles.shape[:, 1, 1])
    across = ((speckles.x + extent_x > x_origin - 0.5) & (speckles.x - extent_x < x_origin + width + 2 * halo - 0.5))
    strips = list(range(0, height, rows_per_strip))
    image = np.empty((height, width))
    column_matrix = _decimation_matrix(weights, f, width)
    row_matrices: dict = {}
    for number, first in enumerate(strips):
        count = min(rows_per_strip, height - first)
        ext_height = count + 2 * halo
        y_origin = y_start + first - halo
        index = np.flatnonzero(across & (speckles.y + extent_y > y_origin - 0.5)
                               & (speckles.y - extent_y < y_origin + ext_height - 0.5))
        fine = render_coverage(_scaled(speckles, index, f, x_origin, y_origin), width=fine_width,
                               height=(count + 2 * halo) * f, row_intervals=True)
        if count not in row_matrices:
            row_matrices[count] = _decimation_matrix(weights, f, count)
        rows = row_matrices[count] @ fine  # (count, fine_width): out[j] = sum_d w_d fine[f j + d]
        image[first:first + count] = (column_matrix @ rows.T).T
        if progress is not None:
            progress(number + 1, len(strips))
    np.clip(image, 0.0, 1.0, out=image)
    return image


# --------------------------------------------------------------------------------------
# The same sum with cells only where a pixel is partly covered


def _speckle_geometry(speckles: Speckles) -> dict:
    """Per speckle: chord parameters, half-width and the ``y`` offset of the leftmost point.

    The chord at height ``y`` (``t = y - c_y``, ``|t| <= rho``) is
    ``c_x + slope t +- kappa sqrt(rho^2 - t^2)``; the leftmost point is at ``t = left_dy``
    (``x = c_x - extent_x``) and the rightmost at ``t = -left_dy``.
    """
    if speckles.shape is None:
        radius = speckles.radius
        return {"slope": np.zeros_like(radius), "kappa": np.ones_like(radius), "rho": radius,
                "extent_x": radius, "left_dy": np.zeros_like(radius)}
    shape = speckles.shape
    slope, kappa, rho, _ = _chord_parameters(shape)
    extent_x = np.hypot(shape[:, 0, 0], shape[:, 0, 1])
    left_dy = -(shape[:, 1, 0] * shape[:, 0, 0] + shape[:, 1, 1] * shape[:, 0, 1]) / extent_x
    return {"slope": slope, "kappa": kappa, "rho": rho, "extent_x": extent_x, "left_dy": left_dy}


def _row_spans(cx, cy, slope, kappa, rho, extent_x, left_dy, first_row, n_rows: int, *, shrink: float = 0.0):
    """Squares of grid rows ``first_row .. first_row + n_rows - 1`` (square ``i`` covers
    ``[i - 1/2, i + 1/2]`` in both axes) that each convex speckle touches, and those it covers.

    Per-speckle arguments have shape (n,). Returns ``touch_lo, touch_hi, full_lo, full_hi``,
    int64 of shape (n, n_rows) (empty where ``hi < lo``). A square is covered when its four
    corners are inside (convexity), i.e. inside the chords at the row's top and bottom;
    ``shrink`` narrows that test, so that a square called covered is covered by more than
    rounding. A square is touched when it meets the speckle's ``x`` range over the row's band
    (the extreme point where it lies in the band, else a band end). The chords are evaluated
    once per row edge, shared by the rows above and below it.
    """
    cx, cy, slope, kappa, rho, extent_x, left_dy = (np.asarray(a, dtype=np.float64)[:, None]
                                                    for a in (cx, cy, slope, kappa, rho, extent_x, left_dy))
    t = (np.asarray(first_row)[:, None] - 0.5 - cy) + np.arange(n_rows + 1)  # row edges, from the centre
    clipped = np.clip(t, -rho, rho)
    half = kappa * np.sqrt(np.maximum(rho * rho - clipped * clipped, 0.0))
    centre = cx + slope * clipped
    lo, hi = centre - half, centre + half
    inside = np.abs(t) <= rho
    covered_rows = inside[:, :-1] & inside[:, 1:]
    full_lo = np.where(covered_rows, np.ceil(np.maximum(lo[:, :-1], lo[:, 1:]) + shrink + 0.5), 1).astype(np.int64)
    full_hi = np.where(covered_rows, np.floor(np.minimum(hi[:, :-1], hi[:, 1:]) - shrink - 0.5), 0).astype(np.int64)
    band_lo, band_hi = clipped[:, :-1], clipped[:, 1:]  # the band's part inside [-rho, rho]
    touches = band_lo < band_hi
    x_min = np.where((left_dy >= band_lo) & (left_dy <= band_hi), cx - extent_x, np.minimum(lo[:, :-1], lo[:, 1:]))
    x_max = np.where((-left_dy >= band_lo) & (-left_dy <= band_hi), cx + extent_x, np.maximum(hi[:, :-1], hi[:, 1:]))
    touch_lo = np.where(touches, np.floor(x_min - 0.5) + 1, 1).astype(np.int64)
    touch_hi = np.where(touches, np.ceil(x_max + 0.5) - 1, 0).astype(np.int64)
    return touch_lo, touch_hi, full_lo, full_hi


def _edge_spans(touch_lo, touch_hi, full_lo, full_hi, lowest: int, highest: int):
    """The touched squares that are not covered, as two spans per row, clipped to ``[lowest, highest]``."""
    touch_lo = np.maximum(touch_lo, lowest)
    touch_hi = np.minimum(touch_hi, highest)
    has_full = (full_hi >= full_lo) & (full_hi >= touch_lo) & (full_lo <= touch_hi)
    left = (touch_lo, np.where(has_full, np.minimum(full_lo - 1, touch_hi), touch_hi))
    right = (np.where(has_full, np.maximum(full_hi + 1, touch_lo), touch_hi + 1), touch_hi)
    return left, right


def _classify_pixels(geometry: dict, x: np.ndarray, y: np.ndarray, n_rows: int, n_cols: int) -> tuple:
    """The pixels that a speckle covers, and the (pixel, speckle) pairs of the others that speckles touch.

    ``x, y``: speckle centres in the grid's coordinates (pixel ``(0, 0)`` centred at the origin).
    A pixel is called covered only when a speckle covers it by more than rounding (then its
    coverage is 1); every other pixel that a speckle's boundary may cross is listed with that
    speckle. Returns the covered mask (n_rows, n_cols) and flat pixel and speckle indices,
    sorted by pixel.
    """
    rho = geometry["rho"]
    first_row = np.maximum(np.floor(y - rho - 0.5).astype(np.int64) + 1, 0)
    last_row = np.minimum(np.ceil(y + rho + 0.5).astype(np.int64) - 1, n_rows - 1)
    counts = np.maximum(last_row - first_row + 1, 0)
    spans = _row_spans(x, y, *(geometry[k] for k in ("slope", "kappa", "rho", "extent_x", "left_dy")), first_row,
                       int(counts.max(initial=0)), shrink=1e-7)
    used = np.arange(spans[0].shape[1]) < counts[:, None]
    owner = np.repeat(np.arange(x.size), counts)
    rows = _spans(first_row, last_row + 1)
    touch_lo, touch_hi, full_lo, full_hi = (span[used] for span in spans)
    # Covered pixels: a difference array along each row (a spare column takes the ends).
    full_lo, full_hi = np.maximum(full_lo, 0), np.minimum(full_hi, n_cols - 1)
    has_full = full_hi >= full_lo
    base = rows[has_full] * (n_cols + 1)
    ends = np.bincount(base + full_lo[has_full], minlength=n_rows * (n_cols + 1))
    ends -= np.bincount(base + full_hi[has_full] + 1, minlength=n_rows * (n_cols + 1))
    covered = np.cumsum(ends.reshape(n_rows, n_cols + 1), axis=1)[:, :n_cols] > 0
    pixels, speckles = [], []
    for lo, hi in _edge_spans(touch_lo, touch_hi, full_lo, full_hi, 0, n_cols - 1):
        lengths = np.maximum(hi - lo + 1, 0)
        flat = np.repeat(rows * n_cols, lengths) + _spans(lo, hi + 1)
        keep = ~covered.ravel()[flat]
        pixels.append(flat[keep])
        speckles.append(np.repeat(owner, lengths)[keep])
    pixels, speckles = np.concatenate(pixels), np.concatenate(speckles)
    order = np.argsort(pixels, kind="stable")
    return covered, pixels[order], speckles[order]


def _groups(sorted_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Distinct values of a sorted array, the index of each one's first occurrence and its count."""
    if sorted_ids.size == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, empty
    first = np.flatnonzero(np.concatenate(([True], sorted_ids[1:] != sorted_ids[:-1])))
    counts = np.diff(np.append(first, sorted_ids.size))
    return sorted_ids[first], first, counts


def _cells_of_pixels(geometry: dict, scaled: Speckles, pixel_x: np.ndarray, pixel_y: np.ndarray,
                     pair_pixel: np.ndarray, pair_speckle: np.ndarray, x: np.ndarray, y: np.ndarray,
                     oversample: int) -> np.ndarray:
    """Exact covered fraction of the ``f x f`` cells of the listed pixels.

    ``pixel_x, pixel_y``: the pixels' centres; ``pair_pixel`` (index into them, sorted) and
    ``pair_speckle``: every speckle that may cut each pixel; ``x, y``: speckle centres (same
    coordinates); ``scaled``: the speckles' radii and shapes in cell units. Returns (n, f, f).
    Cells covered by one speckle are 1; cells that boundaries cut get the union's exact area
    (:func:`dicpipe.simulate.render._union_areas_in_unit_squares`).
    """
    f = oversample
    n = pixel_x.size
    # Speckle centres in each pair's pixel-local cell grid (cell b centred at b).
    centre_x = f * (x[pair_speckle] - pixel_x[pair_pixel] + 0.5) - 0.5
    centre_y = f * (y[pair_speckle] - pixel_y[pair_pixel] + 0.5) - 0.5
    pair = np.repeat(np.arange(pair_pixel.size), f)
    cell_row = np.tile(np.arange(f), pair_pixel.size)
    line_speckle = pair_speckle[pair]
    spans = _row_spans(centre_x, centre_y, geometry["slope"][pair_speckle], geometry["kappa"][pair_speckle],
                       f * geometry["rho"][pair_speckle], f * geometry["extent_x"][pair_speckle],
                       f * geometry["left_dy"][pair_speckle], np.zeros(pair_speckle.size, dtype=np.int64), f)
    touch_lo, touch_hi, full_lo, full_hi = (span.ravel() for span in spans)
    # Covered cells of each (pixel, cell row): the union of the speckles' runs, as bits.
    full_lo, full_hi = np.maximum(full_lo, 0), np.minimum(full_hi, f - 1)
    has_full = full_hi >= full_lo
    ones = np.uint64(0xFFFFFFFFFFFFFFFF)
    masks = ((ones >> (63 - np.where(has_full, full_hi, 0)).astype(np.uint64))
             & (ones << np.where(has_full, full_lo, 0).astype(np.uint64)))
    line = pair_pixel[pair] * f + cell_row
    bits = np.zeros(n * f, dtype=np.uint64)
    np.bitwise_or.at(bits, line[has_full], masks[has_full])
    octets = bits.astype("<u8").view(np.uint8).reshape(-1, 8)[:, :(f + 7) // 8]
    cells = np.ascontiguousarray(_BITS_OF_OCTET[octets].reshape(n * f, -1)[:, :f])  # bit b of a line: cell b
    # Cells cut by a boundary and covered by no speckle: exact areas.
    cell_ids, owners, rel_x, rel_y = [], [], [], []
    for lo, hi in _edge_spans(touch_lo, touch_hi, full_lo, full_hi, 0, f - 1):
        lengths = np.maximum(hi - lo + 1, 0)
        column = _spans(lo, hi + 1)
        which = np.repeat(np.arange(pair.size), lengths)
        ids = line[which] * f + column
        keep = cells.ravel()[ids] == 0.0
        which, column = which[keep], column[keep]
        cell_ids.append(ids[keep])
        owners.append(line_speckle[which])
        rel_x.append(centre_x[pair[which]] - column)
        rel_y.append(centre_y[pair[which]] - cell_row[which])
    cell_ids, owners = np.concatenate(cell_ids), np.concatenate(owners)
    rel_x, rel_y = np.concatenate(rel_x), np.concatenate(rel_y)
    # Cells of one speckle as they come; those of several grouped (sorted), after them.
    single = np.bincount(cell_ids, minlength=cells.size)[cell_ids] == 1
    several = np.flatnonzero(~single)
    order = np.concatenate([np.flatnonzero(single), several[np.argsort(cell_ids[several], kind="stable")]])
    cell_ids, owners, rel_x, rel_y = cell_ids[order], owners[order], rel_x[order], rel_y[order]
    singles = int(np.count_nonzero(single))
    shared, shared_first, shared_counts = _groups(cell_ids[singles:])
    unique = np.concatenate([cell_ids[:singles], shared])
    first = np.concatenate([np.arange(singles), shared_first + singles])
    counts = np.concatenate([np.ones(singles, dtype=np.int64), shared_counts])
    cells.ravel()[unique] = _union_areas_in_unit_squares(scaled, owners, rel_x, rel_y, first, counts)
    return cells.reshape(n, f, f)


def _pixel_sums(cells: np.ndarray, cell_block: np.ndarray) -> np.ndarray:
    """``C[j, m, i] = sum_ab W[j, a] cells[m, a, b] W[i, b]`` for cells (n, f, f) and weights W (taps, f).

    Two matrix products over blocks of pixels small enough that OpenBLAS computes them on one
    thread: its worker threads, once woken, spin and take the CPU from the rest of the render
    on a machine with few, shared cores.
    """
    n, f, _ = cells.shape
    taps = cell_block.shape[0]
    out = np.empty((taps, n, taps))
    per_block = max(1, _PRODUCT_SIZE // (f * f * taps + taps * f * taps))
    for begin in range(0, n, per_block):
        part = cells[begin:begin + per_block]
        count = part.shape[0]
        half = (part.reshape(-1, f) @ cell_block.T).reshape(count, f, taps)
        out[:, begin:begin + count] = (cell_block @ half.transpose(1, 0, 2).reshape(f, -1)).reshape(taps, count, taps)
    return out


def render_blurred(speckles: Speckles, *, width: int, height: int, blur_sigma: float,
                   oversample: int | None = None, x_start: float = 0.0, y_start: float = 0.0,
                   progress: Optional[ProgressCallback] = None) -> np.ndarray:
    """The pattern (coverage) blurred by a Gaussian PSF and integrated over each pixel.

    The cell quadrature of the module notes, computed without rendering the cells of pixels
    that no speckle boundary cuts: with ``P`` the exact pixel coverage and ``U(P)`` its value
    repeated over each pixel's cells, the cell coverage is ``U(P) + r``, where the residual
    ``r`` is zero in every pixel with ``P`` = 0 or 1 (a cell's coverage lies in [0, 1] and their
    mean is ``P``). The sum over ``U(P)`` is the pixel-level separable kernel (each pixel's
    cell weights summed) applied to ``P``; ``r`` is rendered only in the partly covered pixels
    (:func:`_cells_of_pixels`) and its sum is taken per pixel (``W r W^T``, ``W`` the
    ``(2 H + 1) x f`` weights of a pixel's cells) and added where it falls. The same sum as
    rendering every cell, up to rounding.

    Parameters
    ----------
    speckles : Speckles
        Discs or ellipses in pixel coordinates.
    width, height : int
        Size of the rendered region (px).
    blur_sigma : float
        Standard deviation of the Gaussian PSF (px), positive.
    oversample : int, optional
        Cells per pixel side ``f``, 1 to 64 (default :func:`choose_oversample`).
    x_start, y_start : float
        Position of the centre of the region's top-left pixel (px; need not be whole).
    progress : callable, optional
        ``progress(done, total)`` over the image rows rendered (``total`` = ``height``; also
        called within a strip as its cut pixels are done).

    Returns
    -------
    ndarray of float64, shape (height, width)
        ``I(n) = integral pattern(p) K(p - n) dp`` in [0, 1] (module notes; the error against
        a much finer quadrature: ``benchmarks/bench_simulate.py --blur-accuracy``).

    Examples
    --------
    >>> disc = Speckles(x=np.array([10.0]), y=np.array([10.0]), radius=np.array([4.0]))
    >>> image = render_blurred(disc, width=21, height=21, blur_sigma=1.0)
    >>> round(float(image.sum()), 6) == round(math.pi * 16, 6)
    True
    """
    f = _cells_per_side(blur_sigma, oversample)
    halo = blur_halo(blur_sigma)
    cell_block = cell_weights(blur_sigma, f).reshape(2 * halo + 1, f)  # [j, a]: cell a of the pixel j - H away
    ext_width = width + 2 * halo
    rows_per_strip = max(1, _PIXELS_PER_STRIP // ext_width - 2 * halo)
    x_origin = x_start - halo  # centre of the extended grid's left pixel
    keep = speckles.radius > 0 if speckles.shape is None else np.abs(np.linalg.det(speckles.shape)) > 0
    if speckles.shape is None:
        extent_y = extent_x = speckles.radius
    else:
        extent_x = np.hypot(speckles.shape[:, 0, 0], speckles.shape[:, 0, 1])
        extent_y = np.hypot(speckles.shape[:, 1, 0], speckles.shape[:, 1, 1])
    across = keep & (speckles.x + extent_x > x_origin - 0.5) & (speckles.x - extent_x < x_origin + ext_width - 0.5)
    image = np.empty((height, width))
    for first in range(0, height, rows_per_strip):
        count = min(rows_per_strip, height - first)
        ext_height = count + 2 * halo
        y_origin = y_start + first - halo
        index = np.flatnonzero(across & (speckles.y + extent_y > y_origin - 0.5)
                               & (speckles.y - extent_y < y_origin + ext_height - 0.5))
        subset = Speckles(x=speckles.x[index], y=speckles.y[index], radius=speckles.radius[index],
                          shape=None if speckles.shape is None else speckles.shape[index])
        within = None if progress is None else _strip_progress(progress, first, count, height)
        image[first:first + count] = _blurred_strip(subset, cell_block, x_origin=x_origin, y_origin=y_origin,
                                                    count=count, width=width, progress=within)
        if progress is not None:
            progress(first + count, height)
    np.clip(image, 0.0, 1.0, out=image)
    return image


def _cells_per_side(blur_sigma: float, oversample: int | None) -> int:
    """The cells per pixel side ``f``: given, or :func:`choose_oversample`; ParameterError out of 1..64."""
    f = choose_oversample(blur_sigma) if oversample is None else int(oversample)
    if not 1 <= f <= MAX_CELLS_PER_SIDE:
        msg = (f"The blur's oversampling must be a whole number of cells per pixel from 1 to {MAX_CELLS_PER_SIDE}, "
               f"not {oversample!r}.")
        raise ParameterError(msg)
    return f


def _strip_progress(progress: ProgressCallback, first: int, count: int, height: int) -> Callable[[int, int], None]:
    """Progress within a strip of ``count`` rows from row ``first``: ``done`` of ``total`` chunks as rows."""
    return lambda done, total: progress(first + (count * done) // total, height)


def _blurred_strip(subset: Speckles, cell_block: np.ndarray, *, x_origin: float, y_origin: float, count: int,
                   width: int, progress: Optional[Callable[[int, int], None]]) -> np.ndarray:
    """``count`` rows of the blurred image, from the speckles near them (``subset``).

    The extended grid has a halo of ``H`` px on every side; its top-left pixel centre is
    ``(x_origin, y_origin)``. Returns the sum over ``U(P)`` (the pixel-level kernel on the
    pixel coverage ``P``) plus the residual of the cut pixels.
    """
    taps, f = cell_block.shape
    halo = (taps - 1) // 2
    ext_width, ext_height = width + 2 * halo, count + 2 * halo
    # Pixel coverage P: 1 where a speckle covers the pixel, the mean of the cells where boundaries cut it.
    geometry = _speckle_geometry(subset)
    x, y = subset.x - x_origin, subset.y - y_origin
    covered, pair_pixels, pair_speckles = _classify_pixels(geometry, x, y, ext_height, ext_width)
    coverage = covered.astype(np.float64)
    scaled = Speckles(x=x, y=y, radius=subset.radius * f, shape=None if subset.shape is None else subset.shape * f)
    residual = _cut_pixel_residual(coverage, geometry, scaled, x, y, pair_pixels, pair_speckles, cell_block,
                                   ext_width=ext_width, ext_height=ext_height, progress=progress)
    # The sum over U(P): the pixel-level kernel on P.
    pixel_weights = cell_block.sum(axis=1)
    rows = pixel_weights[0] * coverage[0:count]
    for j in range(1, taps):
        rows += pixel_weights[j] * coverage[j:j + count]
    strip = pixel_weights[0] * rows[:, 0:width]
    for i in range(1, taps):
        strip += pixel_weights[i] * rows[:, i:i + width]
    strip += residual.reshape(ext_height + 2 * halo, ext_width + 2 * halo)[2 * halo:2 * halo + count,
                                                                           2 * halo:2 * halo + width]
    return strip


def _cut_pixel_residual(coverage: np.ndarray, geometry: dict, scaled: Speckles, x: np.ndarray, y: np.ndarray,
                        pair_pixels: np.ndarray, pair_speckles: np.ndarray, cell_block: np.ndarray, *,
                        ext_width: int, ext_height: int, progress) -> np.ndarray:
    """Render the cells of the cut pixels: set their coverage ``P`` (the cells' mean) in ``coverage``, and
    return the residual ``r`` summed per pixel with the cell weights (``W r W^T``), added where it falls.

    The residual lands on a flat grid padded by ``2 H`` on the top and left (no bounds checks).
    The cut pixels go in chunks, so that memory is bounded.
    """
    taps, f = cell_block.shape
    halo = (taps - 1) // 2
    pixels_per_chunk = max(1, _CELLS_PER_CHUNK // (f * f + taps * taps))
    cut_ids, pair_first, _ = _groups(pair_pixels)
    padded_width = ext_width + 2 * halo
    residual = np.zeros((ext_height + 2 * halo) * padded_width)
    landing = (np.arange(taps) * padded_width)[:, None, None] + np.arange(taps)[None, None, :]
    pair_index = np.repeat(np.arange(cut_ids.size), np.diff(np.append(pair_first, pair_pixels.size)))
    chunk_starts = range(0, cut_ids.size, pixels_per_chunk)
    for number_in_strip, begin in enumerate(chunk_starts):
        if progress is not None and number_in_strip:
            progress(number_in_strip, len(chunk_starts))
        ids = cut_ids[begin:begin + pixels_per_chunk]
        lo, hi = np.searchsorted(pair_index, [begin, begin + ids.size])
        pixel_x = (ids % ext_width).astype(np.float64)
        pixel_y = (ids // ext_width).astype(np.float64)
        cells = _cells_of_pixels(geometry, scaled, pixel_x, pixel_y, pair_index[lo:hi] - begin,
                                 pair_speckles[lo:hi], x, y, f)
        mean = cells.sum(axis=(1, 2)) / (f * f)
        coverage.ravel()[ids] = mean
        cells -= mean[:, None, None]
        block = _pixel_sums(cells, cell_block)  # [j, m, i]: what pixel m adds at (row - j, column - i)
        base = (pixel_y.astype(np.int64) + 2 * halo) * padded_width + pixel_x.astype(np.int64) + 2 * halo
        lowest = int(base[0]) - int(landing[-1, 0, -1])
        targets = (base - lowest)[None, :, None] - landing
        span = int(base[-1]) - lowest + 1
        residual[lowest:lowest + span] += np.bincount(targets.ravel(), weights=block.ravel(), minlength=span)
    return residual

