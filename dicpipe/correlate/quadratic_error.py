"""Correction of the second-order (quadratic) subset's model error on short waves.

A quadratic subset shape function (Lu & Cary 2000) follows a field's second derivatives, not
its fourth. As for the first-order subset (Schreier & Sutton 2002, and
:mod:`dicpipe.correlate.curvature`), the least-squares match then reports at the subset centre
the displacement plus a share of the higher terms. The odd (third-order) terms cancel on a
square subset; of the fourth-order Taylor terms ``u_xxxx x^4 / 24 + u_xxyy x^2 y^2 / 4 +
u_yyyy y^4 / 24`` the centre keeps the constant of their least-squares projection onto the
quadratic basis. For a texture with no preferred place::

    u_measured - u = c4 (u_xxxx + u_yyyy) + c22 u_xxyy
    c4 = (m4 - m2 (m6 - m4 m2) / (m4 - m2^2)) / 24,   c22 = -m2^2 / 4

with ``m_k`` the mean of ``d^k`` over the subset's offsets ``d = -h .. h`` (:func:`quartic_response`;
S = 31 px: c4 = -204 px^4, c22 = -1600 px^4). On a wave of period p and amplitude A that is
``|c4| A (2 pi / p)^4``: 0.0039 px at p = 80 px, subset 31 (DIC Challenge 2.0 Star 1).

The fourth derivatives need no ground truth: they are the curvatures of least-squares
quadratic surfaces fitted to the measured second derivatives of the quadratic points over a
window of ``WINDOW_FACTOR`` subsets (``u_xxxx`` from ``u_xx`` along x, ``u_yyyy`` from ``u_yy``
along y, ``u_xxyy`` the mean of ``u_xx`` along y and ``u_yy`` along x). Each of the three terms is
kept where it exceeds ``CONFIDENCE`` times its standard deviation, which the fit's residuals
give (:meth:`dicpipe.correlate.curvature._QuadraticFit.second_derivatives`).

That standard deviation treats the residuals as independent. Neighbouring subsets share pixels,
so it is low: on a pure-noise pair with the quadratic subset everywhere it let 3.8 % (step 10) and
14 % (step 5) of the terms through at 3 standard deviations (0.27 % for independent residuals).
With the window of two subsets a term's noise is a small part of the point's random error, so
these false alarms cost 0.03-0.07 % of the RMS error there (``benchmarks/bench_defaults.py
--sections quadratic-error``; docs/defaults.md has the figures).

References
----------
H. Lu and P. D. Cary, "Deformation measurements by digital image correlation: implementation of
a second-order displacement gradient", Experimental Mechanics 40(4), 393-400, 2000.
doi:10.1007/BF02326485

H. W. Schreier and M. A. Sutton, "Systematic errors in digital image correlation due to
undermatched subset shape functions", Experimental Mechanics 42(3), 303-310, 2002.
doi:10.1007/BF02410987
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dicpipe.correlate.curvature import MIN_QUADRATIC_HALF

# The fitting window (px) as a multiple of the subset size. One subset plus a step left a
# noise of 1 % of the random error on a pure-noise pair where every term was kept (DIC
# Challenge 2.0 Star 2's static pair, step 10); two subsets, 0.1 %, for about the same gain on the
# noise-free Star 1 (0.00325 -> 0.00305 px; 2.5 and 3 subsets: 0.00309, 0.00314; docs/defaults.md).
WINDOW_FACTOR = 2.0
# A fourth-derivative term is subtracted where it exceeds this many of its standard deviations.
CONFIDENCE = 3.0
TERMS = ("xxxx", "yyyy", "xxyy")


@dataclass(frozen=True)
class QuadraticSubsetError:
    """What :func:`quadratic_model_error` estimated, grid-shaped.

    Attributes
    ----------
    error_u, error_v : ndarray
        The estimated model error of u and v (px), the sum of the terms kept; NaN where no
        term of u or v was kept (and at every point that was not usable).
    kept : dict of str to int
        How many points kept each term, ``"u_xxxx"`` ... ``"v_xxyy"``.
    window_points : int
        Half-width of the window in grid points (0: the grid is too coarse for the window).
    """

    error_u: np.ndarray
    error_v: np.ndarray
    kept: dict[str, int]
    window_points: int


def quartic_response(subset_size: int) -> tuple[float, float]:
    """``(c4, c22)`` (px^4): the centre's texture-free response to the fourth derivatives (module notes)."""
    half = subset_size // 2
    offsets = np.arange(-half, half + 1, dtype=np.float64)
    m2, m4, m6 = (float(np.mean(offsets**k)) for k in (2, 4, 6))
    return (m4 - m2 * (m6 - m4 * m2) / (m4 - m2 * m2)) / 24.0, -m2 * m2 / 4.0


def window_half_points(subset_size: int, step: float) -> int:
    """The window's half-width in grid points for ``WINDOW_FACTOR`` subsets; 0 where no quadratic fits."""
    half = int(round(WINDOW_FACTOR * subset_size / (2.0 * step)))
    return half if half >= MIN_QUADRATIC_HALF else 0


def quadratic_model_error(usable: np.ndarray, second_derivatives: dict[str, np.ndarray], *, steps: tuple[float, float],
                          subset_size: int) -> QuadraticSubsetError:
    """Estimate the quadratic subset's model error at the ``usable`` points of a grid.

    Parameters
    ----------
    usable : ndarray of bool, shape (n_rows, n_cols)
        The quadratic points whose second derivatives enter the fits (and which are corrected).
    second_derivatives : dict of str to ndarray
        The measured ``d2udx2, d2udy2, d2vdx2, d2vdy2`` (1/px), grid-shaped
        (:data:`dicpipe.fields.SECOND_DERIVATIVE_NAMES`; the mixed ones are not used).
    steps : (float, float)
        The grid's steps along x and y (px).
    subset_size : int
        Side of the square subsets (px).

    Returns
    -------
    QuadraticSubsetError
    """
    from dicpipe.correlate.curvature import _QuadraticFit

    step_x, step_y = steps
    half = window_half_points(subset_size, max(step_x, step_y))
    kept = {f"{c}_{t}": 0 for c in "uv" for t in TERMS}
    if not half or not usable.any():
        return QuadraticSubsetError(np.full(usable.shape, np.nan), np.full(usable.shape, np.nan), kept, half)
    fit = _QuadraticFit(usable, half, rows=tuple(range(6)))
    c4, c22 = quartic_response(subset_size)
    errors, corrected = {}, np.zeros(usable.shape, bool)
    for c in "uv":
        xx_along_x, xx_along_y, xx_std_x, xx_std_y = fit.second_derivatives(second_derivatives[f"d2{c}dx2"])
        yy_along_x, yy_along_y, yy_std_x, yy_std_y = fit.second_derivatives(second_derivatives[f"d2{c}dy2"])
        terms = {  # (value, std) of each term's share of the error (px)
            "xxxx": (c4 * xx_along_x / step_x**2, abs(c4) * xx_std_x / step_x**2),
            "yyyy": (c4 * yy_along_y / step_y**2, abs(c4) * yy_std_y / step_y**2),
            "xxyy": (c22 * 0.5 * (xx_along_y / step_y**2 + yy_along_x / step_x**2),
                     abs(c22) * 0.5 * np.hypot(xx_std_y / step_y**2, yy_std_x / step_x**2)),
        }
        errors[c] = np.zeros(usable.shape)
        for name, (value, std) in terms.items():
            with np.errstate(invalid="ignore"):
                keep = usable & np.isfinite(value) & (np.abs(value) > CONFIDENCE * std)
            errors[c][keep] += value[keep]
            corrected |= keep
            kept[f"{c}_{name}"] = int(np.count_nonzero(keep))
    return QuadraticSubsetError(np.where(corrected, errors["u"], np.nan), np.where(corrected, errors["v"], np.nan),
                                kept, half)
