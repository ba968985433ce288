"""The random error of the affine subset's model error estimated from measured gradients, and the
misfit that curvature explains: the statistics of ``--shape-function auto``'s tests
(:mod:`dicpipe.correlate.autochoice`).

:func:`dicpipe.correlate.curvature.affine_model_error` estimates the first-order subset's
model error ``1/2 (u_xx + u_yy) <dx^2>`` from the slopes of surfaces fitted to the measured
displacement gradients over a window of grid points. Image noise makes those gradients
noisy, and the noise of neighbouring points is correlated, because their subsets share
pixels. This module propagates that noise through the fit, per point, so that a test on the
estimate (``--shape-function auto``) can tell curvature from noise, also where the window is
one-sided (the edge of the measured area), where the same noise gives slopes several times
noisier than inside.

The model (first-order error propagation of the Gauss-Newton solution, a texture with no
preferred place and direction): the error of an affine parameter is a weighted sum of the
image noise over the subset, with weights proportional to ``f_x dx`` for ``du/dx``, ``f_x dy``
for ``du/dy`` and likewise with ``f_y`` for v. For two subsets whose centres are ``d`` apart
the covariance of these errors is then, in units of the displacement's variance
``sigma_u^2 = 2 sigma^2 / sum f_x^2`` (Pan et al. 2010)::

    cov(du/dx at c, du/dx at c + d) = sigma_u^2 S^2 sum_p k(p) k(p - d),   k(dx, dy) = dx / sum dx^2

summed over the pixels both subsets hold (``du/dy`` with ``dy``; the cross term with one of
each). At ``d = 0`` this gives the familiar ``var(du/dx) = sigma_u^2 / <dx^2>``. The slope of a
least-squares surface at a point is a weighted sum of the window's gradients, ``w^T g``, so
its variance is ``w^T C w`` with ``C`` the covariance above between the window's points.

:func:`curvature_residual` gives what an estimated curvature leaves in the affine subset's
``1 - ZNCC``: a subset whose misfit is far above that and the noise's share is not a smooth
field's subset (an edge, a discontinuity), whatever its curvature estimate says.

References
----------
B. Pan, K. Qian, H. Xie and A. Asundi, "Two-dimensional digital image correlation for in-plane
displacement and strain measurement: a review", Meas. Sci. Technol. 20 (2009) 062001
(the first-order error propagation); B. Pan, Z. Wang and Z. Lu, "Genuine full-field deformation
measurement of an object with complex shape using reliability-guided digital image
correlation", Opt. Express 18 (2010) 1011 (``sqrt(2) sigma / sqrt(SSSIG)``).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

# Patterns per batched solve (bounds memory: about this many x 6 x window-size numbers).
_PATTERN_CHUNK = 4096


def _overlap_sums(first: np.ndarray, second: np.ndarray, shift: int) -> float:
    """``sum_x first(x) second(x - shift)`` for two 1-D kernels over ``-h..h`` (zero outside)."""
    size = first.size
    if abs(shift) >= size:
        return 0.0
    if shift >= 0:
        return float(np.dot(first[shift:], second[:size - shift]))
    return float(np.dot(first[:size + shift], second[-shift:]))


def gradient_covariance(subset_size: int, shifts_x: np.ndarray, shifts_y: np.ndarray) -> dict[str, np.ndarray]:
    """Covariances of the affine subsets' gradient errors between centres ``(shift_x, shift_y)`` px apart.

    Parameters
    ----------
    subset_size : int
        Odd side of the square subsets (px).
    shifts_x, shifts_y : ndarray of int
        Centre-to-centre offsets (px), any shape, broadcast together.

    Returns
    -------
    dict
        ``xx`` (``du/dx`` with ``du/dx``), ``yy`` (``du/dy`` with ``du/dy``) and ``xy``
        (``du/dx`` at the first centre with ``du/dy`` at the second), in units of
        ``sigma_u^2``; v's gradients are alike.
    """
    half = subset_size // 2
    offsets = np.arange(-half, half + 1, dtype=np.float64)
    moment = offsets / np.dot(offsets, offsets)  # k along the axis with the offset
    flat = np.full(offsets.size, 1.0 / offsets.size)  # along the other axis
    sx, sy = np.broadcast_arrays(np.asarray(shifts_x, np.int64), np.asarray(shifts_y, np.int64))
    out = {name: np.empty(sx.shape) for name in ("xx", "yy", "xy")}
    pairs = {"xx": ((moment, moment), (flat, flat)), "yy": ((flat, flat), (moment, moment)),
             "xy": ((moment, flat), (flat, moment))}
    scale = float(subset_size) ** 2
    unique_x, index_x = np.unique(sx, return_inverse=True)
    unique_y, index_y = np.unique(sy, return_inverse=True)
    for name, ((ax, bx), (ay, by)) in pairs.items():
        # the kernel of the first centre at p, the second's at p - d: overlap sums per axis
        along_x = np.array([_overlap_sums(ax, bx, int(shift)) for shift in unique_x])
        along_y = np.array([_overlap_sums(ay, by, int(shift)) for shift in unique_y])
        out[name] = scale * (along_x[index_x.reshape(sx.shape)] * along_y[index_y.reshape(sy.shape)])
    return out


def slope_weights(patterns: np.ndarray, models: np.ndarray, half: int) -> tuple[np.ndarray, np.ndarray]:
    """The weights that give a fitted surface's slopes at the window's centre from its values.

    Parameters
    ----------
    patterns : ndarray of bool, shape (k, 2 half + 1, 2 half + 1)
        Which window points enter each fit.
    models : ndarray of int, shape (k,)
        1: a plane, 2: a quadratic surface (:func:`dicpipe.correlate.curvature.plane_slopes`,
        :func:`~dicpipe.correlate.curvature.quadratic_slopes`).
    half : int
        Window half-width in grid points.

    Returns
    -------
    weights_x, weights_y : ndarray, shape (k, (2 half + 1)^2)
        ``slope_x = weights_x @ values`` (per grid step), zero at unused points.
    """
    offsets = np.arange(-half, half + 1, dtype=np.float64) / max(half, 1)
    j, i = (a.ravel() for a in np.meshgrid(offsets, offsets, indexing="ij"))
    full = np.stack([np.ones_like(i), i, j, i * i, i * j, j * j], axis=1)  # (n, 6)
    k = patterns.shape[0]
    used = patterns.reshape(k, -1).astype(np.float64)
    weights = np.zeros((k, 2, used.shape[1]))
    for model, terms in ((1, 3), (2, 6)):
        chosen = np.flatnonzero(models == model)
        for begin in range(0, chosen.size, _PATTERN_CHUNK):
            index = chosen[begin:begin + _PATTERN_CHUNK]
            design = full[None, :, :terms] * used[index, :, None]  # (m, n, terms)
            transposed = np.swapaxes(design, 1, 2)
            # rows 1 and 2 of (A^T A)^-1 (symmetric: solved for as its columns), times A^T
            rows = np.linalg.solve(transposed @ design, np.broadcast_to(np.eye(terms)[:, 1:3], (index.size, terms, 2)))
            weights[index] = np.swapaxes(rows, 1, 2) @ transposed
    return weights[:, 0] / max(half, 1), weights[:, 1] / max(half, 1)


def model_error_noise_factor(usable: np.ndarray, models: np.ndarray, half: int, *, steps: tuple[float, float],
                             subset_size: int) -> np.ndarray:
    """The std of the estimated model error of u (and of v) per point, in units of sigma_u.

    Parameters
    ----------
    usable : ndarray of bool, grid shape
        The points whose gradients enter the fits.
    models : ndarray of int, grid shape
        The fit at each point: 0 none, 1 plane, 2 quadratic surface (as the fitter chose).
    half : int
        Window half-width in grid points.
    steps : (float, float)
        Grid steps along x and y (px).
    subset_size : int
        The subsets' side (px).

    Returns
    -------
    ndarray, grid shape
        ``std(1/2 (u_xx + u_yy) <dx^2>) / sigma_u`` under the module's noise model; NaN
        where no fit was made. Points with the same window pattern share one computation.
    """
    step_x, step_y = float(steps[0]), float(steps[1])
    width = 2 * half + 1
    models = np.asarray(models)
    padded = np.pad(np.asarray(usable, bool), half, constant_values=False)
    windows = np.lib.stride_tricks.sliding_window_view(padded, (width, width)).reshape(-1, width * width)
    fitted = np.flatnonzero(models.ravel() > 0)
    out = np.full(models.size, np.nan)
    if fitted.size == 0:
        return out.reshape(models.shape)
    # most points have the whole window: one pattern per model, found without comparing windows
    point_models = models.ravel()[fitted]
    whole = windows[fitted].all(axis=1)
    full = np.ones((1, width, width), bool)
    for model in np.unique(point_models[whole]):
        chosen = fitted[whole & (point_models == model)]
        out[chosen] = _pattern_factors(full, np.array([model]), half, step_x, step_y, subset_size)[0]
    part = fitted[~whole]
    if part.size:
        keys = np.concatenate([np.packbits(windows[part], axis=1), models.ravel()[part, None].astype(np.uint8)], axis=1)
        _, first, shared = np.unique(keys, axis=0, return_index=True, return_inverse=True)
        factors = _pattern_factors(windows[part[first]].reshape(-1, width, width), models.ravel()[part[first]], half,
                                   step_x, step_y, subset_size)
        out[part] = factors[np.asarray(shared).ravel()]
    return out.reshape(models.shape)


def interior_noise_factor(half: int, *, steps: tuple[float, float], subset_size: int) -> float:
    """The smallest :func:`model_error_noise_factor` of a point: a whole window, either fit.

    Partial or one-sided windows give larger factors, so a test against this one finds every
    point that a test against the point's own factor could pass.
    """
    full = np.ones((2, 2 * half + 1, 2 * half + 1), bool)
    return float(np.min(_pattern_factors(full, np.array([1, 2]), half, float(steps[0]), float(steps[1]), subset_size)))


def _pattern_factors(patterns: np.ndarray, models: np.ndarray, half: int, step_x: float, step_y: float,
                     subset_size: int) -> np.ndarray:
    """:func:`model_error_noise_factor` for each distinct window pattern and fit."""
    weights_x, weights_y = slope_weights(patterns, models, half)
    cov = _window_covariance(subset_size, half, step_x, step_y)
    wx, wy = weights_x / step_x, weights_y / step_y  # slopes per px
    variance = (((wx @ cov["xx"]) * wx).sum(axis=1) + ((wy @ cov["yy"]) * wy).sum(axis=1)
                + 2.0 * ((wx @ cov["xy"]) * wy).sum(axis=1))
    moment = (subset_size * subset_size - 1) / 12.0
    return 0.5 * moment * np.sqrt(np.clip(variance, 0.0, None))


@lru_cache(maxsize=16)
def _window_covariance(subset_size: int, half: int, step_x: float, step_y: float) -> dict[str, np.ndarray]:
    """:func:`gradient_covariance` between every two points of a ``(2 half + 1)^2`` window (the second minus the first)."""
    grid = np.arange(-half, half + 1)
    gj, gi = (a.ravel() for a in np.meshgrid(grid, grid, indexing="ij"))
    shift_x = np.rint((gi[None, :] - gi[:, None]) * step_x).astype(np.int64)
    shift_y = np.rint((gj[None, :] - gj[:, None]) * step_y).astype(np.int64)
    return gradient_covariance(subset_size, shift_x, shift_y)


# Moments of curvature_residual: monomials dx^a dy^b of the normalised offsets up to degree 4, weighted
# by the gradient products gx gx, gx gy, gy gy (3 x 15), by gx and gy (2 x 15) and by 1.
_RESIDUAL_MONOMIALS = tuple((a, d - a) for d in range(5) for a in range(d, -1, -1))
_N_MONOMIALS = len(_RESIDUAL_MONOMIALS)
_LINEAR_POLYNOMIALS = ({(0, 0): 1.0}, {(1, 0): 1.0}, {(0, 1): 1.0})
_QUADRATIC_POLYNOMIALS = ({(2, 0): 0.5}, {(1, 1): 1.0}, {(0, 2): 0.5})


def _product(first: dict, second: dict) -> dict:
    out: dict = {}
    for (a, b), c in first.items():
        for (d, e), f in second.items():
            out[(a + d, b + e)] = out.get((a + d, b + e), 0.0) + c * f
    return out


def _moment_row(weight: str, polynomial: dict) -> np.ndarray:
    """The moment vector's coefficients of ``sum weight * polynomial`` (weight: xx, xy, yy, x, y or 1)."""
    blocks = ("xx", "xy", "yy", "x", "y")
    row = np.zeros(len(blocks) * _N_MONOMIALS + 1)
    for exponent, coefficient in polynomial.items():
        if weight == "1":
            row[-1] += coefficient if exponent == (0, 0) else 0.0
        else:
            row[blocks.index(weight) * _N_MONOMIALS + _RESIDUAL_MONOMIALS.index(exponent)] += coefficient
    return row


def _pair(first: str, second: str) -> str:
    return "".join(sorted(first + second))


def _residual_tables() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Linear maps from the moment vector to the normal matrix, the projections and the change's energy."""
    columns = [(c, poly) for c in "xy" for poly in _LINEAR_POLYNOMIALS] + [("1", {(0, 0): 1.0})]
    quadratic = [(c, poly) for c in "xy" for poly in _QUADRATIC_POLYNOMIALS]

    def row(a, b):
        (ca, pa), (cb, pb) = a, b
        if ca == "1" and cb == "1":
            return _moment_row("1", _product(pa, pb))
        if "1" in (ca, cb):
            return _moment_row(cb if ca == "1" else ca, _product(pa, pb))
        return _moment_row(_pair(ca, cb), _product(pa, pb))

    normal = np.array([[row(a, b) for b in columns] for a in columns])  # (7, 7, m)
    project = np.array([[row(a, t) for t in quadratic] for a in columns])  # (7, 6, m)
    energy = np.array([[row(s, t) for t in quadratic] for s in quadratic])  # (6, 6, m)
    return normal, project, energy


_NORMAL_TABLE, _PROJECT_TABLE, _ENERGY_TABLE = _residual_tables()


def curvature_residual(reference: np.ndarray, grad_x: np.ndarray, grad_y: np.ndarray, x: np.ndarray, y: np.ndarray,
                       second: np.ndarray, *, subset_size: int, chunk_points: int = 512) -> tuple[np.ndarray, np.ndarray]:
    """The affine subset's ``1 - ZNCC`` that curvature alone would leave, and the subset's grey-level variance.

    Parameters
    ----------
    reference, grad_x, grad_y : ndarray, 2-D
        The reference image and its intensity gradients.
    x, y : ndarray of int, shape (k,)
        Subset centres (px), each subset inside the image.
    second : ndarray, shape (k, 6)
        ``u_xx, u_xy, u_yy, v_xx, v_xy, v_yy`` (1/px) at each point.
    subset_size : int

    Returns
    -------
    residual : ndarray, shape (k,)
        ``|r|^2 / (2 |f - mean f|^2)`` with ``r`` the part of the quadratic terms' image change
        (``f_x (u_xx dx^2 / 2 + u_xy dx dy + u_yy dy^2 / 2) + f_y (...)``) that no affine warp
        and grey offset absorbs: what the curvature adds to ``1 - ZNCC`` at the affine solution.
    variance : ndarray, shape (k,)
        The subset's grey-level variance ``|f - mean f|^2 / n``: image noise of std sigma in both
        images adds ``sigma^2 / variance`` to ``1 - ZNCC``.

    Notes
    -----
    Every entry of the least-squares problem is a sum over the subset of a gradient product
    times a monomial of the offsets, so the whole problem comes from one matrix product of
    the subsets' gradients with a table of monomials (as
    :func:`dicpipe.correlate.curvature.subset_model_sensitivity`), and
    ``|r|^2 = |change|^2 - p^T N^-1 p`` from the 7 x 7 normal matrix ``N`` and projections ``p``.
    """
    half = subset_size // 2
    offsets = np.arange(-half, half + 1, dtype=np.float64) / max(half, 1)
    dy, dx = (a.ravel() for a in np.meshgrid(offsets, offsets, indexing="ij"))
    monomials = np.stack([dx**a * dy**b for a, b in _RESIDUAL_MONOMIALS], axis=1)  # (n, 15)
    shape = (subset_size, subset_size)
    views = [np.lib.stride_tricks.sliding_window_view(np.asarray(a, np.float32), shape)
             for a in (grad_x, grad_y, reference)]
    scaled = np.asarray(second, np.float64) * float(max(half, 1)) ** 2  # per normalised offset
    residual, variance = np.empty(x.size), np.empty(x.size)
    count = float(dx.size)
    for begin in range(0, x.size, chunk_points):
        rows = np.asarray(y[begin:begin + chunk_points], np.int64) - half
        cols = np.asarray(x[begin:begin + chunk_points], np.int64) - half
        k = rows.size
        gx, gy, f = (v[rows, cols].reshape(k, -1).astype(np.float64) for v in views)
        weights = np.stack([gx * gx, gx * gy, gy * gy, gx, gy], axis=1)  # (k, 5, n)
        moments = np.concatenate([(weights @ monomials).reshape(k, -1), np.full((k, 1), count)], axis=1)
        normal = moments @ _NORMAL_TABLE.reshape(49, -1).T
        project = np.einsum("kij,kj->ki", (moments @ _PROJECT_TABLE.reshape(42, -1).T).reshape(k, 7, 6),
                            scaled[begin:begin + k])
        energy = np.einsum("ki,kij,kj->k", scaled[begin:begin + k],
                           (moments @ _ENERGY_TABLE.reshape(36, -1).T).reshape(k, 6, 6), scaled[begin:begin + k])
        with np.errstate(divide="ignore", invalid="ignore"):
            solved = np.linalg.solve(normal.reshape(k, 7, 7) + 1e-12 * np.eye(7), project[..., None])[..., 0]
            remainder = np.clip(energy - np.einsum("ki,ki->k", solved, project), 0.0, None)
            centred = (f * f).sum(axis=1) - f.sum(axis=1) ** 2 / count
            residual[begin:begin + k] = remainder / (2.0 * centred)
        variance[begin:begin + k] = centred / count
    return residual, variance
