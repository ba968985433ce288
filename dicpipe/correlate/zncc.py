"""Basic DIC: integer ZNCC search and a quadratic fit of the correlation peak.

This is the Peak-Finding Algorithm of Chen et al. (1993), the "Basic DIC" of the
DISTRESS study (Hassan, Dyskin & MacNish): the reference subset is compared with the
deformed image at every integer offset of a search window, by the zero-normalised
cross-correlation (ZNCC), which is exactly ``cv2.matchTemplate(..., cv2.TM_CCOEFF_NORMED)``:

    C(d) = sum (f - f_mean)(g_d - g_d_mean) / sqrt(sum (f - f_mean)^2 sum (g_d - g_d_mean)^2),

f the reference subset and g_d the deformed subset shifted by the integer offset d.
A least-squares second-order polynomial ``a + b x + c y + d x^2 + e x y + f y^2`` fitted
to the 3 x 3 correlation values around the integer peak gives the sub-pixel displacement
as the fitted surface's maximum.

Two numerically equivalent ways to compute the search (``method``):

- ``"template"``: one ``cv2.matchTemplate`` call per point over its search window, a
  Python loop; the reference path, and the faster one for large windows or few points.
- ``"box"``: for each integer offset, one pass over the image of the product
  ``f(p) g(p + d)`` turned into subset sums at all points at once by an integral image
  (with integral images of f, f^2, g, g^2 computed once); ``(2R + 1)^2`` image-sized
  passes, evaluated only at the points; fast for small search radii and dense grids. The
  offsets are shared among the command's threads (:func:`dicpipe.threads.budget`, else the
  available cores): NumPy and OpenCV release the GIL on image-sized arrays, and each offset
  is computed whole by one thread, so the numbers do not depend on the thread count.

``"auto"`` chooses by a cost model measured on this project's machine (see
``benchmarks/bench_correlate.py``). Points are processed in chunks so memory stays bounded.

References
----------
D. J. Chen, F. P. Chiang, Y. S. Tan, H. S. Don, "Digital speckle-displacement measurement
using a complex spectrum method", Applied Optics 32 (1993) 1839-1849, doi:10.1364/AO.32.001839.
B. Pan, H. Xie, Z. Wang, K. Qian, Z. Wang, "Study on subset size selection in digital image
correlation for speckle patterns", Optics Express 16 (2008) 7037, doi:10.1364/OE.16.007037.
G. M. Hassan, A. V. Dyskin, C. K. MacNish, "A Comparative Study of Techniques of Distant
Reconstruction of Displacement Fields by using DISTRESS Simulator".
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Callable, Literal

import numpy as np

from dicpipe import threads
from dicpipe.correlate.boxsum import box_sums, integral_image
from dicpipe.errors import ParameterError
from dicpipe.fields import Status
from dicpipe.settings import CORRELATE

SearchMethod = Literal["auto", "box", "template"]
SEARCH_METHODS = CORRELATE["search_method"].choices  # declared once, in dicpipe.settings

# Cost model for the automatic choice, measured on this machine (2 cores, shared; see
# benchmarks/bench_correlate.py --section search): seconds per image pixel per offset
# for the box path, and per point for one matchTemplate call.
_BOX_SECONDS_PER_PIXEL_OFFSET = 4.0e-9
_TEMPLATE_SECONDS_PER_CALL = 1.5e-5
_TEMPLATE_SECONDS_PER_WINDOW_PIXEL = 1.2e-8
# Upper bound on the scores held at once: chunk size = this / number of offsets (float32).
_MAX_SCORES_IN_MEMORY = 16_000_000
# Largest offset of the fitted peak from the integer peak that is accepted (px).
MAX_FIT_OFFSET = 1.0


@dataclass(frozen=True)
class PeakSearch:
    """Result of the integer search at N points.

    Attributes
    ----------
    shift_x, shift_y : ndarray of int64, shape (N,)
        Integer displacement at the correlation peak (guess + offset in the window).
    peak_zncc : ndarray of float64, shape (N,)
        ZNCC at the integer peak (NaN if no offset could be evaluated).
    neighbourhood : ndarray of float64, shape (N, 3, 3)
        ZNCC at the peak and its 8 neighbours, ``[1 + dy, 1 + dx]``; NaN where not available.
    on_edge : ndarray of bool, shape (N,)
        The peak lies on the edge of the search window (or next to an offset whose
        subset left the deformed image), so it may not be the true maximum.
    """

    shift_x: np.ndarray
    shift_y: np.ndarray
    peak_zncc: np.ndarray
    neighbourhood: np.ndarray
    on_edge: np.ndarray


@dataclass(frozen=True)
class BasicResult:
    """Basic DIC at N points: sub-pixel displacement, ZNCC and status."""

    u: np.ndarray
    v: np.ndarray
    zncc: np.ndarray
    status: np.ndarray
    method: str


def subset_std(image: np.ndarray, x: np.ndarray, y: np.ndarray, subset_size: int,
               *, integral: np.ndarray | None = None, integral_sq: np.ndarray | None = None
               ) -> np.ndarray:
    """Grey-level standard deviation of the square subsets centred on ``(x, y)``.

    The subsets must lie inside the image. Vectorised with integral images.
    """
    half = subset_size // 2
    n = float(subset_size * subset_size)
    offset = float(np.mean(image))
    shifted = np.asarray(image, dtype=np.float64) - offset
    if integral is None:
        integral = integral_image(shifted)
    if integral_sq is None:
        integral_sq = integral_image(shifted * shifted)
    s1 = box_sums(integral, x, y, half)
    s2 = box_sums(integral_sq, x, y, half)
    variance = np.maximum(s2 / n - (s1 / n) ** 2, 0.0)
    return np.sqrt(variance)


def estimate_search_cost(*, n_points: int, crop_area: int, subset_size: int,
                         search_radius: int) -> dict[str, float]:
    """Estimated seconds of the two search paths (the model behind ``method="auto"``)."""
    n_offsets = (2 * search_radius + 1) ** 2
    window = (subset_size + 2 * search_radius) ** 2
    return {
        "box": n_offsets * crop_area * _BOX_SECONDS_PER_PIXEL_OFFSET,
        "template": n_points * (_TEMPLATE_SECONDS_PER_CALL + window * _TEMPLATE_SECONDS_PER_WINDOW_PIXEL),
    }


def _scores_template(reference: np.ndarray, deformed: np.ndarray, x: np.ndarray, y: np.ndarray,
                     guess_x: np.ndarray, guess_y: np.ndarray, half: int, radius: int) -> np.ndarray:
    """ZNCC volume (N, 2R+1, 2R+1) by one cv2.matchTemplate call per point."""
    import cv2  # OpenCV deferred: the CLI's --help and usage errors load no numerical library

    height, width = deformed.shape
    side = 2 * radius + 1
    scores = np.full((x.size, side, side), np.nan, dtype=np.float32)
    for i in range(x.size):
        cx, cy = int(x[i]), int(y[i])
        template = reference[cy - half:cy + half + 1, cx - half:cx + half + 1]
        # Window of deformed pixels covering all shifted subsets, clipped to the image.
        wx0 = cx + int(guess_x[i]) - radius - half
        wy0 = cy + int(guess_y[i]) - radius - half
        wx1 = wx0 + side + 2 * half
        wy1 = wy0 + side + 2 * half
        cx0, cy0 = max(wx0, 0), max(wy0, 0)
        cx1, cy1 = min(wx1, width), min(wy1, height)
        if cx1 - cx0 < 2 * half + 1 or cy1 - cy0 < 2 * half + 1:
            continue
        result = cv2.matchTemplate(deformed[cy0:cy1, cx0:cx1], template, cv2.TM_CCOEFF_NORMED)
        oy, ox = cy0 - wy0, cx0 - wx0
        scores[i, oy:oy + result.shape[0], ox:ox + result.shape[1]] = result
    return scores


def _deformed_statistics(def_norm: np.ndarray, half: int) -> tuple[np.ndarray, np.ndarray]:
    """Sum and (n x) variance of the deformed subset centred on every pixel (NaN near edges)."""
    height, width = def_norm.shape
    n = float((2 * half + 1) ** 2)
    sum_g = np.full((height, width), np.nan)
    var_g = np.full((height, width), np.nan)
    if height > 2 * half and width > 2 * half:
        side = 2 * half + 1

        def window_sums(integral: np.ndarray) -> np.ndarray:
            return (integral[side:, side:] - integral[:-side, side:]
                    - integral[side:, :-side] + integral[:-side, :-side])

        s1 = window_sums(integral_image(def_norm))
        sum_g[half:height - half, half:width - half] = s1
        var_g[half:height - half, half:width - half] = window_sums(integral_image(def_norm * def_norm)) - s1 * s1 / n
    return sum_g, var_g


def _scores_box(ref_norm: np.ndarray, def_norm: np.ndarray, sum_g_image: np.ndarray,
                var_g_image: np.ndarray, x: np.ndarray, y: np.ndarray, shift_x: int, shift_y: int,
                half: int, radius: int, *, workers: int = 1) -> np.ndarray:
    """ZNCC volume (N, 2R+1, 2R+1) for points sharing one integer guess, by box sums.

    ``ref_norm``/``def_norm`` are the images with their global mean removed and scaled
    to unit standard deviation (float32 or float64; the sums are float64), which keeps
    the subset sums well conditioned;
    ``sum_g_image``/``var_g_image`` come from :func:`_deformed_statistics`.
    ``workers`` threads share the offsets (NumPy and OpenCV release the GIL on these
    image-sized operations); each offset is computed whole by one thread with its own
    buffers, so the result does not depend on ``workers``.
    """
    height, width = def_norm.shape
    side = 2 * radius + 1
    n = float((2 * half + 1) ** 2)
    # Reference crop that holds every subset of these points.
    rx0, ry0 = int(x.min()) - half, int(y.min()) - half
    rx1, ry1 = int(x.max()) + half + 1, int(y.max()) + half + 1
    crop = ref_norm[ry0:ry1, rx0:rx1].astype(np.float64)
    int_f = integral_image(crop)
    int_f2 = integral_image(crop * crop)
    px, py = x - rx0, y - ry0
    sum_f = box_sums(int_f, px, py, half)
    var_f = np.maximum(box_sums(int_f2, px, py, half) - sum_f * sum_f / n, 0.0)
    # Flat indices of the four integral-image corners of each subset in the crop.
    stride = crop.shape[1] + 1
    r0, r1 = (py - half) * stride, (py + half + 1) * stride
    c0, c1 = px - half, px + half + 1
    corners = (r1 + c1, r0 + c1, r1 + c0, r0 + c0)
    centre = y * width + x
    scores = np.full((side, side, x.size), np.nan, dtype=np.float32)
    # Points whose shifted subset lies inside the deformed image, in x for each column of the
    # window and in y for each row.
    inside_x = [(x + sx - half >= 0) & (x + sx + half < width) for sx in range(shift_x - radius, shift_x + radius + 1)]
    inside_y = [(y + sy - half >= 0) & (y + sy + half < height) for sy in range(shift_y - radius, shift_y + radius + 1)]

    def score_offsets(offsets: list[tuple[int, int]]) -> None:
        product = np.zeros(crop.shape, dtype=ref_norm.dtype)
        for jy, jx in offsets:
            sy = shift_y + jy - radius
            sx = shift_x + jx - radius
            ok = inside_x[jx] & inside_y[jy]
            if not ok.any():
                continue
            # Product f(p) g(p + s) over the part of the crop whose partner is in the image.
            a0, a1 = max(ry0, -sy), min(ry1, height - sy)
            b0, b1 = max(rx0, -sx), min(rx1, width - sx)
            if (a0, a1, b0, b1) != (ry0, ry1, rx0, rx1):
                product.fill(0.0)
            if a1 > a0 and b1 > b0:
                np.multiply(ref_norm[a0:a1, b0:b1], def_norm[a0 + sy:a1 + sy, b0 + sx:b1 + sx],
                            out=product[a0 - ry0:a1 - ry0, b0 - rx0:b1 - rx0])
            int_fg = integral_image(product).ravel()
            sum_fg = (int_fg.take(corners[0]) - int_fg.take(corners[1])
                      - int_fg.take(corners[2]) + int_fg.take(corners[3]))
            shifted = np.clip(centre + (sy * width + sx), 0, height * width - 1)
            sum_g = sum_g_image.take(shifted)
            var_g = var_g_image.take(shifted)
            covariance = sum_fg - sum_f * sum_g / n
            denominator = np.sqrt(var_f * np.maximum(var_g, 0.0))
            with np.errstate(divide="ignore", invalid="ignore"):
                value = np.where(ok & (denominator > 1e-9 * n), covariance / denominator, np.nan)
            scores[jy, jx] = value

    offsets = [(jy, jx) for jy in range(side) for jx in range(side)]
    workers = max(1, min(int(workers), len(offsets)))
    if workers == 1:
        score_offsets(offsets)
    else:
        with ThreadPoolExecutor(max_workers=workers) as pool:
            for job in [pool.submit(score_offsets, offsets[w::workers]) for w in range(workers)]:
                job.result()
    return np.ascontiguousarray(np.moveaxis(scores, 2, 0))


def _peaks(scores: np.ndarray, guess_x: np.ndarray, guess_y: np.ndarray, radius: int):
    """Integer peak, its 3 x 3 neighbourhood and the edge flag, from a score volume."""
    count, side, _ = scores.shape
    flat = np.where(np.isnan(scores), -np.inf, scores).reshape(count, side * side)
    best = np.argmax(flat, axis=1)
    peak = flat[np.arange(count), best].astype(np.float64)
    jy, jx = np.divmod(best, side)
    # The 3 x 3 values around the peak, NaN outside the window.
    rows = jy[:, None, None] + np.arange(-1, 2)[None, :, None]
    cols = jx[:, None, None] + np.arange(-1, 2)[None, None, :]
    outside = (rows < 0) | (rows >= side) | (cols < 0) | (cols >= side)
    neighbourhood = scores[np.arange(count)[:, None, None], np.clip(rows, 0, side - 1),
                           np.clip(cols, 0, side - 1)].astype(np.float64)
    neighbourhood[outside] = np.nan
    on_edge = (jx == 0) | (jy == 0) | (jx == side - 1) | (jy == side - 1)
    on_edge |= np.isnan(neighbourhood).any(axis=(1, 2))
    peak = np.where(np.isfinite(peak), peak, np.nan)
    return (guess_x + jx - radius, guess_y + jy - radius, peak, neighbourhood, on_edge)


def _check_search(method: str, search_radius, deformed: np.ndarray) -> int:
    """The search radius as an int, after checking it and the method (one sentence each)."""
    if method not in SEARCH_METHODS:
        msg = f"The search method must be one of {', '.join(SEARCH_METHODS)}, not {method!r}."
        raise ParameterError(msg)
    if int(search_radius) != search_radius or search_radius < 1:
        msg = f"The search radius (--search-radius) must be a whole number of pixels >= 1, not {search_radius!r}."
        raise ParameterError(msg)
    radius = int(search_radius)
    if radius > max(np.shape(deformed)):
        msg = (f"The search radius (--search-radius) {radius} px is larger than the image "
               f"({deformed.shape[1]} x {deformed.shape[0]} px); at most {max(deformed.shape)} px can be searched.")
        raise ParameterError(msg)
    return radius


def _guess_groups(guess_x: np.ndarray, guess_y: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    """The distinct integer guesses and the points of each (the box path needs a common shift)."""
    if np.all(guess_x == guess_x[0]) and np.all(guess_y == guess_y[0]):
        return np.array([[guess_x[0], guess_y[0]]]), [np.arange(guess_x.size)]
    keys = np.stack([guess_x, guess_y], axis=1)
    unique, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.ravel()
    return unique, [np.flatnonzero(inverse == k) for k in range(unique.shape[0])]


def _cheaper_method(groups: list[np.ndarray], x: np.ndarray, y: np.ndarray, *, subset_size: int, radius: int) -> str:
    """``box`` or ``template``, whichever :func:`estimate_search_cost` finds cheaper over the groups."""
    half = subset_size // 2
    box_cost = template_cost = 0.0
    for members in groups:
        area = ((int(np.ptp(x[members])) + 2 * half + 1) * (int(np.ptp(y[members])) + 2 * half + 1))
        cost = estimate_search_cost(n_points=members.size, crop_area=area, subset_size=subset_size,
                                    search_radius=radius)
        box_cost += cost["box"]
        template_cost += cost["template"]
    return "box" if box_cost < template_cost else "template"


def _box_inputs(reference: np.ndarray, deformed: np.ndarray, half: int):
    """The box path's normalised images and the deformed image's window sums and variances."""
    ref_mean, ref_std = float(reference.mean()), float(reference.std()) or 1.0
    def_mean, def_std = float(deformed.mean()), float(deformed.std()) or 1.0
    ref_norm = ((reference.astype(np.float64) - ref_mean) / ref_std).astype(np.float32)
    def_norm64 = (deformed.astype(np.float64) - def_mean) / def_std
    sum_g_image, var_g_image = _deformed_statistics(def_norm64, half)
    # Products in float32 (values O(1), summed in float64 by the integral image): faster per
    # offset than float64, ZNCC unchanged to ~1e-7 (tests/unit/test_zncc.py).
    return ref_norm, def_norm64.astype(np.float32), sum_g_image, var_g_image


def zncc_search(reference: np.ndarray, deformed: np.ndarray, x: np.ndarray, y: np.ndarray, *,
                subset_size: int, search_radius: int, guess_x: np.ndarray | None = None,
                guess_y: np.ndarray | None = None, method: SearchMethod = "auto",
                progress: Callable[[int, int], None] | None = None) -> tuple[PeakSearch, str]:
    """Integer ZNCC search (``TM_CCOEFF_NORMED``) around integer guesses at many points.

    Parameters
    ----------
    reference, deformed : ndarray of float32, shape (H, W)
        The two images (same shape).
    x, y : ndarray of int, shape (N,)
        Points whose reference subsets lie inside the image.
    subset_size : int
        Odd side of the square subset (px).
    search_radius : int
        The window covers integer offsets ``-R..R`` in x and y around the guess.
    guess_x, guess_y : ndarray of int, shape (N,), optional
        Integer displacement guesses (default 0).
    method : {"auto", "box", "template"}
        How to compute the scores (see the module notes); all give the same numbers.
    progress : callable, optional
        ``progress(done, total)`` in points.

    Returns
    -------
    PeakSearch, str
        The peaks and the method that was used (``"box"`` or ``"template"``).
    """
    radius = _check_search(method, search_radius, deformed)
    half = subset_size // 2
    x = np.asarray(x, dtype=np.int64).ravel()
    y = np.asarray(y, dtype=np.int64).ravel()
    count = x.size
    guess_x = np.zeros(count, np.int64) if guess_x is None else np.asarray(guess_x, np.int64).ravel()
    guess_y = np.zeros(count, np.int64) if guess_y is None else np.asarray(guess_y, np.int64).ravel()
    side = 2 * radius + 1
    shift_x = np.zeros(count, np.int64)
    shift_y = np.zeros(count, np.int64)
    peak = np.full(count, np.nan)
    neighbourhood = np.full((count, 3, 3), np.nan)
    on_edge = np.zeros(count, bool)
    if count == 0:
        return PeakSearch(shift_x, shift_y, peak, neighbourhood, on_edge), "template"
    reference = np.ascontiguousarray(reference, dtype=np.float32)
    deformed = np.ascontiguousarray(deformed, dtype=np.float32)

    unique, groups = _guess_groups(guess_x, guess_y)
    chosen = method if method != "auto" else _cheaper_method(groups, x, y, subset_size=subset_size, radius=radius)
    if chosen == "box":
        ref_norm, def_norm, sum_g_image, var_g_image = _box_inputs(reference, deformed, half)
        workers = threads.budget() or threads.available_cores()
    chunk = max(1, _MAX_SCORES_IN_MEMORY // (side * side))
    done = 0
    for k, members in enumerate(groups):
        # Within a group, chunks of points in row order keep the crops compact.
        members = members[np.lexsort((x[members], y[members]))]
        for start in range(0, members.size, chunk):
            part = members[start:start + chunk]
            if chosen == "box":
                scores = _scores_box(ref_norm, def_norm, sum_g_image, var_g_image, x[part], y[part],
                                     int(unique[k, 0]), int(unique[k, 1]), half, radius, workers=workers)
            else:
                scores = _scores_template(reference, deformed, x[part], y[part], guess_x[part],
                                          guess_y[part], half, radius)
            sx, sy, pk, nb, edge = _peaks(scores, guess_x[part], guess_y[part], radius)
            shift_x[part], shift_y[part], peak[part], neighbourhood[part], on_edge[part] = sx, sy, pk, nb, edge
            done += part.size
            if progress is not None:
                progress(done, count)
    return PeakSearch(shift_x, shift_y, peak, neighbourhood, on_edge), chosen


def _fit_matrix() -> np.ndarray:
    """Least-squares operator (6, 9): 3 x 3 values -> quadratic coefficients a..f."""
    dy, dx = np.mgrid[-1:2, -1:2]
    dx, dy = dx.ravel().astype(float), dy.ravel().astype(float)
    design = np.stack([np.ones(9), dx, dy, dx * dx, dx * dy, dy * dy], axis=1)
    return np.linalg.pinv(design)


_FIT = _fit_matrix()


def fit_peak(neighbourhood: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sub-pixel peak of a 3 x 3 correlation neighbourhood by a quadratic surface.

    Fits ``f = a + b x + c y + d x^2 + e x y + f y^2`` by least squares to the nine values
    and returns the stationary point, which must be a maximum (``d < 0`` and
    ``4 d f - e^2 > 0``) within :data:`MAX_FIT_OFFSET` px of the centre.

    Parameters
    ----------
    neighbourhood : ndarray, shape (N, 3, 3)
        ``[1 + dy, 1 + dx]`` correlation values.

    Returns
    -------
    offset_x, offset_y : ndarray of float64, shape (N,)
        Sub-pixel offset from the centre (NaN where the fit has no maximum).
    ok : ndarray of bool, shape (N,)
        True where the fit is a maximum near the centre.

    Examples
    --------
    >>> dy, dx = np.mgrid[-1:2, -1:2]
    >>> values = 1 - (dx - 0.3) ** 2 - 2 * (dy + 0.1) ** 2
    >>> ox, oy, ok = fit_peak(values[None].astype(float))
    >>> round(float(ox[0]), 6), round(float(oy[0]), 6), bool(ok[0])
    (0.3, -0.1, True)
    """
    values = np.asarray(neighbourhood, dtype=np.float64).reshape(-1, 9)
    # The nine terms summed one after the other, not by a BLAS product, whose order of
    # summation (and so the last bit) changed with the thread count at the array's tail.
    coefficients = values[:, 0:1] * _FIT[:, 0]
    for k in range(1, 9):
        coefficients = coefficients + values[:, k:k + 1] * _FIT[:, k]
    b, c, d, e, f = (coefficients[:, i] for i in range(1, 6))
    determinant = 4.0 * d * f - e * e
    with np.errstate(divide="ignore", invalid="ignore"):
        offset_x = (e * c - 2.0 * f * b) / determinant
        offset_y = (e * b - 2.0 * d * c) / determinant
    ok = (d < 0) & (determinant > 0) & np.isfinite(offset_x) & np.isfinite(offset_y)
    ok &= (np.abs(offset_x) <= MAX_FIT_OFFSET) & (np.abs(offset_y) <= MAX_FIT_OFFSET)
    offset_x = np.where(ok, offset_x, np.nan)
    offset_y = np.where(ok, offset_y, np.nan)
    return offset_x, offset_y, ok


def basic_dic(reference: np.ndarray, deformed: np.ndarray, x: np.ndarray, y: np.ndarray, *,
              subset_size: int, search_radius: int, zncc_threshold: float,
              guess_x: np.ndarray | None = None, guess_y: np.ndarray | None = None,
              method: SearchMethod = "auto",
              progress: Callable[[int, int], None] | None = None) -> BasicResult:
    """Basic DIC (Chen et al. 1993): integer ZNCC search plus a quadratic peak fit.

    Parameters
    ----------
    reference, deformed : ndarray of float32, shape (H, W)
    x, y : ndarray of int, shape (N,)
        Points whose reference subsets lie inside the image.
    subset_size, search_radius : int
        See :func:`zncc_search`.
    zncc_threshold : float
        Peaks with a lower ZNCC are flagged ``LOW_CORRELATION``.
    guess_x, guess_y : ndarray of int, optional
        Integer displacement guesses, default 0.
    method : {"auto", "box", "template"}
    progress : callable, optional

    Returns
    -------
    BasicResult
        ``u, v`` (NaN where not OK), ``zncc`` at the integer peak, ``status``: OK,
        PEAK_ON_SEARCH_EDGE, LOW_CORRELATION or FIT_NOT_MAXIMUM, in that priority.

    References
    ----------
    D. J. Chen et al., Applied Optics 32 (1993) 1839, doi:10.1364/AO.32.001839.
    """
    search, used = zncc_search(reference, deformed, x, y, subset_size=subset_size,
                               search_radius=search_radius, guess_x=guess_x, guess_y=guess_y,
                               method=method, progress=progress)
    offset_x, offset_y, fit_ok = fit_peak(search.neighbourhood)
    status = np.full(search.peak_zncc.shape, int(Status.OK), dtype=np.int8)
    status[~fit_ok] = Status.FIT_NOT_MAXIMUM
    low = ~(search.peak_zncc >= zncc_threshold)
    status[low] = Status.LOW_CORRELATION
    status[search.on_edge] = Status.PEAK_ON_SEARCH_EDGE
    ok = status == Status.OK
    u = np.where(ok, search.shift_x + offset_x, np.nan)
    v = np.where(ok, search.shift_y + offset_y, np.nan)
    return BasicResult(u=u, v=v, zncc=search.peak_zncc, status=status, method=used)


# Immerkær's noise filter: the difference of two discrete Laplacians, blind to grey-level
# planes and quadrics; the sum of its squared weights is 36.
_NOISE_FILTER = np.array([[1.0, -2.0, 1.0], [-2.0, 4.0, -2.0], [1.0, -2.0, 1.0]])
# median |X| / std of a zero-mean normal variable
_NORMAL_MEDIAN_ABS = 0.6744897501960817


def _median_abs(values: np.ndarray) -> float:
    """Median of ``|values|``; for whole numbers, interpolated within the unit bins.

    The filter response of an integer image is a whole number: its plain median moves in
    steps of one, a quarter of a grey level of sigma. The grouped median (the bin of width
    one around each whole number filled evenly) varies continuously.
    """
    magnitude = np.abs(values).ravel()
    if magnitude.size == 0:
        return 0.0
    if magnitude.max() < 2 ** 24 and np.array_equal(magnitude, np.rint(magnitude)):
        counts = np.bincount(magnitude.astype(np.int64))
        below = np.concatenate([[0], np.cumsum(counts)[:-1]])
        half = magnitude.size / 2.0
        k = int(np.searchsorted(below + counts, half))
        low_edge = max(k - 0.5, 0.0)
        width = 0.5 if k == 0 else 1.0
        return float(low_edge + width * (half - below[k]) / counts[k])
    return float(np.median(magnitude))


def image_noise_sigma(image: np.ndarray) -> float:
    """Robust estimate of the standard deviation of an image's grey-level noise.

    The image is filtered with Immerkær's 3 x 3 mask ``[[1, -2, 1], [-2, 4, -2], [1, -2, 1]]``
    (Immerkær 1996), which cancels any grey-level plane (and the quadrics ``x^2``, ``xy``,
    ``y^2``) over its window and multiplies white noise of standard deviation sigma by 6. The
    estimate is the median absolute response divided by ``6 x 0.6745`` (the median absolute
    value of a normal variable), so that edges and speckle, which give large responses at a
    minority of the pixels, move it little. Pixels whose 3 x 3 neighbourhood is constant at
    the image's lowest or highest grey level (clipped: they hold no noise) are left out,
    unless they are half of the image or more (a noise-free binary pattern). Speckle finer
    than a few pixels does reach the filter and raises the estimate (docs/failures.md).

    Parameters
    ----------
    image : ndarray, shape (H, W)

    Returns
    -------
    float
        Sigma in grey levels (0 for an image smaller than 3 x 3).

    References
    ----------
    J. Immerkær, "Fast noise variance estimation", Computer Vision and Image Understanding 64
    (1996) 300-302, doi:10.1006/cviu.1996.0060.

    Examples
    --------
    >>> rng = np.random.default_rng(1)
    >>> y, x = np.mgrid[0:200, 0:200]
    >>> image = 0.01 * x * y + 3.0 * rng.standard_normal((200, 200))
    >>> abs(image_noise_sigma(image) - 3.0) < 0.2
    True
    """
    import cv2  # OpenCV deferred: the CLI's --help and usage errors load no numerical library

    values = np.asarray(image, dtype=np.float32)  # exact for 8- and 16-bit grey levels and their responses
    if values.ndim != 2 or min(values.shape) < 3:
        return 0.0
    response = cv2.filter2D(values, cv2.CV_32F, _NOISE_FILTER.astype(np.float32))[1:-1, 1:-1]
    box = np.ones((3, 3), np.uint8)
    highest = cv2.erode(values, box)[1:-1, 1:-1] == values.max()
    lowest = cv2.dilate(values, box)[1:-1, 1:-1] == values.min()
    clipped = highest | lowest
    if np.mean(clipped) < 0.5:
        response = response[~clipped]
    return _median_abs(response) / (6.0 * _NORMAL_MEDIAN_ABS)


def noise_texture_bound(zncc_threshold: float, *, ceiling: float) -> float:
    """The subset std / noise ratio below which a subset cannot reach ``zncc_threshold``.

    A subset whose grey-level variance ``s^2`` holds noise of variance ``sigma^2`` in both
    images correlates with its true match at most ``(s^2 - sigma^2) / s^2`` (the signal's
    share of the variance): below the ratio ``1 / sqrt(1 - zncc_threshold)`` even the
    perfect warp gives less than the threshold. ``ceiling`` caps the bound, leaving a
    margin for a noise estimate raised by fine speckle (:func:`image_noise_sigma`).
    """
    if zncc_threshold >= 1.0:
        return float(ceiling)
    return float(min(ceiling, 1.0 / np.sqrt(1.0 - zncc_threshold)))


def warp_zncc(reference: np.ndarray, deformed: np.ndarray, x: np.ndarray, y: np.ndarray,
              params: np.ndarray, *, subset_size: int, sample_step: int = 1,
              chunk_points: int = 2048) -> np.ndarray:
    """ZNCC of reference subsets with the deformed image sampled at given warps.

    The cheap check of an initial guess before it is refined: the reference subset around
    each point ``(x, y)`` is compared with the deformed image sampled bilinearly
    (``cv2.remap``) at the warp ``params`` (``[u, v, dudx, dudy, dvdx, dvdy, ...]``, the
    order of :mod:`dicpipe.correlate.icgn`; the second-order terms are used when given).
    One sampling of every subset: about one Gauss-Newton iteration's work.

    Parameters
    ----------
    reference, deformed : ndarray, shape (H, W)
    x, y : ndarray of int, shape (N,)
        Points whose reference subsets lie inside the image.
    params : ndarray, shape (N, 2), (N, 6) or (N, 12)
        Warps; NaN rows give NaN.
    subset_size : int
        Odd subset side (px).
    sample_step : int
        Use every ``sample_step``-th pixel of the subset in x and y.
    chunk_points : int
        Points sampled together (bounds the memory).

    Returns
    -------
    ndarray of float64, shape (N,)
        The ZNCC; NaN where the guess is not finite, a warped sample leaves the area of the
        deformed image's pixels (``-0.5 .. width - 0.5``, as for
        :class:`~dicpipe.correlate.interp.Interpolant`; the edge pixels are repeated up to
        there), or a subset has no grey-level variation.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> import cv2
    >>> base = cv2.GaussianBlur(rng.random((120, 120)).astype(np.float32), (0, 0), 2)
    >>> reference, deformed = base[10:110, 10:110], base[7:107, 12:112]
    >>> scores = warp_zncc(reference, deformed, np.array([50, 50]), np.array([50, 50]),
    ...                    np.array([[-2.0, 3.0], [2.0, -3.0]]), subset_size=21)
    >>> round(float(scores[0]), 6), bool(scores[1] < 0.5)
    (1.0, True)
    """
    import cv2  # OpenCV deferred: the CLI's --help and usage errors load no numerical library

    reference = np.ascontiguousarray(reference, dtype=np.float32)
    deformed = np.ascontiguousarray(deformed, dtype=np.float32)
    x = np.asarray(x, dtype=np.int64).ravel()
    y = np.asarray(y, dtype=np.int64).ravel()
    params = np.asarray(params, dtype=np.float64)
    params = params.reshape(x.size, params.shape[-1] if params.ndim > 1 else 2)
    half = subset_size // 2
    offsets = np.arange(-half, half + 1, max(1, int(sample_step)), dtype=np.float64)
    dy, dx = (grid.ravel() for grid in np.meshgrid(offsets, offsets, indexing="ij"))
    height, width = deformed.shape
    result = np.full(x.size, np.nan)
    for start in range(0, x.size, max(1, int(chunk_points))):
        part = slice(start, start + chunk_points)
        p = np.zeros((params[part].shape[0], 12))
        p[:, :params.shape[1]] = params[part][:, :12]
        px, py = x[part][:, None], y[part][:, None]
        map_x = (px + dx + p[:, 0:1] + p[:, 2:3] * dx + p[:, 3:4] * dy
                 + 0.5 * p[:, 6:7] * dx * dx + p[:, 7:8] * dx * dy + 0.5 * p[:, 8:9] * dy * dy)
        map_y = (py + dy + p[:, 1:2] + p[:, 4:5] * dx + p[:, 5:6] * dy
                 + 0.5 * p[:, 9:10] * dx * dx + p[:, 10:11] * dx * dy + 0.5 * p[:, 11:12] * dy * dy)
        inside = np.all((map_x >= -0.5) & (map_x <= width - 0.5) & (map_y >= -0.5) & (map_y <= height - 0.5), axis=1)
        g = cv2.remap(deformed, map_x.astype(np.float32), map_y.astype(np.float32), cv2.INTER_LINEAR,
                      borderMode=cv2.BORDER_REPLICATE).astype(np.float64)
        f = reference[(py + dy.astype(np.int64)), (px + dx.astype(np.int64))].astype(np.float64)
        f -= f.mean(axis=1, keepdims=True)
        g -= g.mean(axis=1, keepdims=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            score = np.einsum("ij,ij->i", f, g) / np.sqrt(np.einsum("ij,ij->i", f, f) * np.einsum("ij,ij->i", g, g))
        result[part] = np.where(inside & np.isfinite(score), score, np.nan)
    return result
