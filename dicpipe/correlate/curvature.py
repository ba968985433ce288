"""Correction of the first-order subset's model error on curved displacement fields.

A first-order (affine) subset shape function cannot follow a displacement field with
second derivatives. The least-squares match then reports, at the subset centre, the
displacement plus a share of the field's quadratic terms. Linearising the match
(Gauss-Newton at its solution) gives that share exactly for each subset::

    [du, dv] = (H^-1 J^T Q)[u, v rows] q,   q = [u_xx, u_xy, u_yy, v_xx, v_xy, v_yy]

with ``J`` the subset's steepest-descent images of the six affine parameters
(``f_x, f_y, f_x dx, f_x dy, f_y dx, f_y dy``), ``H = J^T J`` and ``Q`` the images of the
quadratic terms (``f_x dx^2/2, f_x dx dy, f_x dy^2/2`` and the same with ``f_y``). For a
texture with no preferred place this averages to the undermatched-shape-function error of
Schreier & Sutton (2002)::

    u_measured - u = 1/2 (u_xx + u_yy) <dx^2>,   <dx^2> = (S^2 - 1) / 12

but a real subset weights its pixels by their squared intensity gradients, and that
weighting varies from subset to subset: on a parabolic field (tests/unit/test_curvature.py)
the per-subset form leaves 2e-4 px where the averaged one leaves 3e-3 px.

The correction needs no ground truth: ``q`` is the slopes of the measured displacement
gradients (a least-squares quadratic surface fitted to each gradient component over the
valid grid points in a square window around the point, its slope taken at the point;
``u_xy`` is the mean of the two slopes that give it), and the estimated error is subtracted
from u and v. The gradients themselves
are left as measured (a symmetric subset's quadratic terms bias them little).

Use it where the field is smooth over the window (beams, plates, waves longer than the
window); across a crack or a shear band the fit mixes the two sides. It also adds
the noise of the slope estimates to u and v, so it pays where the model error exceeds the
noise: low-noise images without aliasing (a prefilter on unblurred synthetic images) and
large subsets. On the paper's cantilever (preset ``paper-500``, subset 41, prefilter 1 px)
the mean end-to-end error goes from 0.0032 to 0.0020 px
(``benchmarks/bench_correlate.py --section curvature``); in the study's
``extended-corrected`` variant (prefilter and correction) at subset 101, 0.0008 px (500 px) and
0.0006 (1000 px), against 0.0145 and 0.0078 with neither (docs/study.md).

References
----------
H. W. Schreier and M. A. Sutton, "Systematic errors in digital image correlation due to
undermatched subset shape functions", Experimental Mechanics 42(3), 303-310, 2002.
doi:10.1007/BF02410987
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dicpipe.errors import ParameterError

# A window's valid points must spread along x and along y at least this fraction of the
# full window's spread (variance of the offsets), and not lie along a line, for a plane.
MIN_SPREAD_FRACTION = 0.25
MAX_OFFSET_CORRELATION = 0.9
# The default window (px), as a multiple of the subset size: the smallest whose error on curved
# fields is as low as larger windows' at a small cost in random error
# (benchmarks/bench_correlate.py --section curvature; figures in docs/extended-dic.md).
DEFAULT_WINDOW_FACTOR = 3.0
# How the second derivatives are fitted to the gradients: "quadratic" surfaces, whose slope is
# taken at the point, or "plane"s, whose slope is that of the window's centroid (biased where
# the window is one-sided, at the edge of the measured area); compared in
# benchmarks/bench_correlate.py --section curvature ("quadratic surfaces or planes").
FITS = ("quadratic", "plane")
DEFAULT_FIT = "quadratic"

# Moment tables of subset_model_sensitivity. Monomials x^a y^b of the normalised offsets;
# the affine parameters' steepest-descent images are gradient component c times term t and
# the quadratic terms' component c times coefficient times s (PARAM_NAMES order).
_MONOMIALS = ((0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2), (3, 0), (2, 1), (1, 2), (0, 3))
_AFFINE = ((0, (0, 0)), (1, (0, 0)), (0, (1, 0)), (0, (0, 1)), (1, (1, 0)), (1, (0, 1)))
_QUADRATIC = ((0, (2, 0), 0.5), (0, (1, 1), 1.0), (0, (0, 2), 0.5), (1, (2, 0), 0.5), (1, (1, 1), 1.0),
              (1, (0, 2), 0.5))


def _moment_tables():
    index = {exponent: i for i, exponent in enumerate(_MONOMIALS)}
    h_pair = np.array([[ci + cj for cj, _ in _AFFINE] for ci, _ in _AFFINE])
    h_monomial = np.array([[index[(ti[0] + tj[0], ti[1] + tj[1])] for _, tj in _AFFINE] for _, ti in _AFFINE])
    x_pair = np.array([[ci + cj for cj, _, _ in _QUADRATIC] for ci, _ in _AFFINE])
    x_monomial = np.array([[index[(ti[0] + sj[0], ti[1] + sj[1])] for _, sj, _ in _QUADRATIC] for _, ti in _AFFINE])
    x_coefficient = np.array([[c for _, _, c in _QUADRATIC]] * len(_AFFINE))
    return h_pair, h_monomial, x_pair, x_monomial, x_coefficient


_H_PAIR, _H_MONOMIAL, _X_PAIR, _X_MONOMIAL, _X_COEFFICIENT = _moment_tables()


@dataclass(frozen=True)
class CurvatureCorrection:
    """What :func:`affine_model_error` estimated, grid-shaped.

    Attributes
    ----------
    error_u, error_v : ndarray
        The estimated model error of u and v (px), subtracted by
        :func:`dicpipe.correlate.pipeline.correlate_pair`; NaN where it could not be
        estimated (invalid points, too few valid neighbours).
    second_derivatives : dict of str to ndarray
        ``d2udx2, d2udxdy, d2udy2, d2vdx2, d2vdxdy, d2vdy2`` (1/px) from the plane fits;
        NaN likewise.
    window_points : int
        Half-width of the window in grid points.
    usable : ndarray of bool
        The points whose gradients entered the fits (valid, all four gradients finite).
    fit_models : ndarray of int
        The surface fitted at each point: 0 none, 1 a plane, 2 a quadratic surface
        (:func:`dicpipe.correlate.curvature_noise.model_error_noise_factor` propagates the
        gradients' noise through the same fits).
    """

    error_u: np.ndarray
    error_v: np.ndarray
    second_derivatives: dict[str, np.ndarray]
    window_points: int
    usable: np.ndarray
    fit_models: np.ndarray


def default_window(subset_size: int) -> int:
    """The default fitting window (px) for a subset size: ``DEFAULT_WINDOW_FACTOR`` subsets."""
    return int(round(DEFAULT_WINDOW_FACTOR * subset_size))


def subset_second_moment(subset_size: int) -> float:
    """``<dx^2> = (S^2 - 1) / 12``: the mean squared offset over a square subset of S px."""
    return (subset_size * subset_size - 1) / 12.0


def _correlate_axis(values: np.ndarray, weights: np.ndarray, axis: int) -> np.ndarray:
    """``out[i] = sum_k weights[k] values[i + k - half]`` along one axis, zero beyond the ends.

    Plain shifted sums in the same order at every element (so equal neighbourhoods give equal
    bits, which :class:`_QuadraticFit` relies on), and no SciPy: ``scipy.ndimage`` costs a
    third of a second to import, on every default ``correlate`` command.
    """
    half = weights.size // 2
    pad = [(0, 0), (0, 0)]
    pad[axis] = (half, half)
    padded = np.pad(values, pad)
    length = values.shape[axis]
    out = np.zeros_like(values)
    for k, weight in enumerate(weights):
        if weight != 0.0:
            out += weight * (padded[:, k:k + length] if axis == 1 else padded[k:k + length, :])
    return out


class _WindowSums:
    """``sum over the window of values[r + j, c + i] * i^power_x * j^power_y`` (zeros outside), memoised.

    Each pass along x is computed once for all powers along y.

    The plane and quadratic fits of the same array share their sums: the same bits as
    separate calls, in about half the passes.
    """

    def __init__(self, values: np.ndarray, half: int):
        self.values, self.half = np.asarray(values, np.float64), half
        self.offsets = np.arange(-half, half + 1, dtype=np.float64)
        self._along_x: dict[int, np.ndarray] = {}
        self._sums: dict[tuple[int, int], np.ndarray] = {}

    def __call__(self, power_x: int, power_y: int) -> np.ndarray:
        key = (power_x, power_y)
        if key not in self._sums:
            if power_x not in self._along_x:
                self._along_x[power_x] = _correlate_axis(self.values, self.offsets**power_x, 1)
            self._sums[key] = _correlate_axis(self._along_x[power_x], self.offsets**power_y, 0)
        return self._sums[key]


def plane_slopes(values: np.ndarray, usable: np.ndarray, half: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Slopes of least-squares planes fitted over ``(2 half + 1)^2`` windows of a grid.

    Parameters
    ----------
    values : ndarray, shape (n_rows, n_cols)
        The gridded quantity (ignored where ``usable`` is False).
    usable : ndarray of bool
        Which grid values enter the fits.
    half : int
        Window half-width in grid points.

    Returns
    -------
    slope_x, slope_y : ndarray
        Per grid step along columns and rows; NaN where the valid points of the window do
        not determine a plane (``MIN_SPREAD_FRACTION``, ``MAX_OFFSET_CORRELATION``).
    fitted : ndarray of bool
        Where the slopes are defined.

    Notes
    -----
    Normalised convolution: every moment of the normal equations is one separable
    correlation of the validity mask (or of the masked values) with a polynomial kernel,
    so the cost does not depend on the window size per point beyond the 1-D kernels.
    """
    return _PlaneFit(usable, half).slopes(values)


class _PlaneFit:
    """The plane fits of :func:`plane_slopes` for one validity mask and window.

    Their normal equations depend only on which points are valid: computed once, applied
    to any number of gridded quantities.
    """

    def __init__(self, usable: np.ndarray, half: int, sums: _WindowSums | None = None):
        self.usable, self.half = usable, half
        sums = _WindowSums(usable.astype(np.float64), half) if sums is None else sums
        n = sums(0, 0)
        sx, sy = sums(1, 0), sums(0, 1)
        sxx, syy = sums(2, 0), sums(0, 2)
        sxy = sums(1, 1)
        with np.errstate(divide="ignore", invalid="ignore"):
            # Offsets centred on the valid points' centroid: slopes from the 2x2 system.
            self.n, self.mean_x, self.mean_y = n, sx / n, sy / n
            self.cxx = sxx / n - self.mean_x**2
            self.cyy = syy / n - self.mean_y**2
            self.cxy = sxy / n - self.mean_x * self.mean_y
            self.det = self.cxx * self.cyy - self.cxy**2
            full = half * (half + 1) / 3.0  # variance of the offsets -half..half
            correlation = np.abs(self.cxy) / np.sqrt(self.cxx * self.cyy)
        self.fitted = (usable & (n >= 3.5) & (self.cxx >= MIN_SPREAD_FRACTION * full)
                       & (self.cyy >= MIN_SPREAD_FRACTION * full) & (correlation <= MAX_OFFSET_CORRELATION))

    def slopes(self, values: np.ndarray, sums: _WindowSums | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if sums is None:
            sums = _WindowSums(np.where(self.usable, values, 0.0), self.half)
        t0 = sums(0, 0)
        tx, ty = sums(1, 0), sums(0, 1)
        with np.errstate(divide="ignore", invalid="ignore"):
            bx, by = tx / self.n - self.mean_x * t0 / self.n, ty / self.n - self.mean_y * t0 / self.n
            slope_x = (self.cyy * bx - self.cxy * by) / self.det
            slope_y = (self.cxx * by - self.cxy * bx) / self.det
        slope_x = np.where(self.fitted, slope_x, np.nan)
        slope_y = np.where(self.fitted, slope_y, np.nan)
        return slope_x, slope_y, self.fitted

    def models(self) -> np.ndarray:
        """The surface fitted at each point: 0 none, 1 a plane."""
        return self.fitted.astype(np.int8)


_QUADRATIC_TERMS = ((0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2))
# The least window half-width (grid points) that fits a quadratic surface (quadratic_slopes).
MIN_QUADRATIC_HALF = 3


def quadratic_slopes(values: np.ndarray, usable: np.ndarray, half: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Slopes at each point of least-squares quadratic surfaces fitted over ``(2 half + 1)^2`` windows.

    As :func:`plane_slopes`, but the surface ``a + b i + c j + d i^2 + e i j + f j^2`` (``i, j``
    the offsets in grid steps) is fitted and its slope taken at the point itself (``b, c``).
    For a symmetric window this is the plane's slope; where the window is one-sided (the
    edge of the measured area) the plane's slope is that of the window's centroid, the
    quadratic's that of the point. Where the valid points do not determine a quadratic
    well (fewer than 15, or a normal matrix with condition number above 1e8), and for windows
    narrower than 7 points (``half < MIN_QUADRATIC_HALF``: a one-sided quadratic through 3-point rows is
    4 times noisier than the plane in the tests), the plane's slope is used.
    """
    return _QuadraticFit(usable, half).slopes(values)


class _QuadraticFit:
    """The quadratic fits of :func:`quadratic_slopes` for one validity mask and window.

    The normal matrices depend only on which points are valid, so their inverses (the two
    rows that give the slopes) are computed once, in chunks of points, and applied to any
    number of gridded quantities. Points with bit-for-bit the same window moments (every
    point whose whole window is valid, and most others) share one inverse, computed once.
    """

    _CHUNK = 200_000

    def __init__(self, usable: np.ndarray, half: int, rows: tuple[int, ...] = (1, 2)):
        self.usable, self.half, self.wanted = usable, half, list(rows)
        sums = _WindowSums(usable.astype(np.float64), half)
        self.plane = _PlaneFit(usable, half, sums)
        self.scale = float(max(half, 1))
        moments = {}
        for a in _QUADRATIC_TERMS:
            for b in _QUADRATIC_TERMS:
                key = (a[0] + b[0], a[1] + b[1])
                if key not in moments:
                    moments[key] = sums(*key) / self.scale ** sum(key)
        candidates = usable & (moments[(0, 0)] >= 14.5) & (half >= MIN_QUADRATIC_HALF)
        index = np.flatnonzero(candidates)
        keys = list(moments)
        per_point = np.ascontiguousarray(np.stack([moments[key].ravel()[index] for key in keys], axis=-1))
        # the same bits, the same system: compared as raw bytes (so -0.0 and 0.0 stay apart); every
        # point whose whole window is usable has the same moments, found without sorting
        whole = moments[(0, 0)].ravel()[index] == (2 * half + 1) ** 2
        shared = np.zeros(index.size, np.int64)
        part = np.flatnonzero(~whole)
        first = np.flatnonzero(whole)[:1]
        if part.size:
            raw = per_point[part].view(np.dtype((np.void, per_point.dtype.itemsize * len(keys)))).ravel()
            _, first_part, inverse = np.unique(raw, return_index=True, return_inverse=True)
            shared[part] = first.size + inverse.ravel()
            first = np.concatenate([first, part[first_part]])
        rows = self._inverse_rows({key: per_point[first, k] for k, key in enumerate(keys)}, first.size)
        rows = rows[shared]
        keep = np.isfinite(rows[:, 0, 0])
        self.index, self.rows = index[keep], rows[keep]
        self.count = moments[(0, 0)].ravel()[self.index]

    def _inverse_rows(self, flat: dict, count: int) -> np.ndarray:
        """The wanted rows of each normal matrix's inverse (NaN where ill-conditioned), from its moments.

        The slopes need rows 1 and 2 (the default); the curvatures and their stds all six.
        """
        rows = np.full((count, len(self.wanted), 6), np.nan)
        for begin in range(0, count, self._CHUNK):
            points = slice(begin, min(begin + self._CHUNK, count))
            system = np.stack([np.stack([flat[(a[0] + b[0], a[1] + b[1])][points] for b in _QUADRATIC_TERMS],
                                        axis=-1) for a in _QUADRATIC_TERMS], axis=-2)
            diag = np.sqrt(np.einsum("kii->ki", system))
            scaled = system / (diag[:, :, None] * diag[:, None, :])
            with np.errstate(divide="ignore", invalid="ignore"):
                good = np.linalg.cond(scaled) < 1e8
            if np.any(good):
                inverse = np.linalg.inv(scaled[good]) / (diag[good][:, :, None] * diag[good][:, None, :])
                block = rows[points]
                block[good] = inverse[:, self.wanted, :]
                rows[points] = block
        return rows

    def models(self) -> np.ndarray:
        """The surface fitted at each point: 0 none, 1 a plane (the fallback), 2 a quadratic surface."""
        models = self.plane.models()
        quadratic = np.zeros(models.size, bool)
        quadratic[self.index] = True
        models.ravel()[quadratic & (models.ravel() > 0)] = 2
        return models

    def second_derivatives(self, values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The fitted surfaces' second derivatives along columns and rows at each point, and their stds.

        Per grid step squared; NaN where no quadratic surface was fitted. The stds are those of
        least-squares coefficients with independent residuals: the residuals' mean square (over
        ``n - 6`` degrees of freedom) times the inverse normal matrix's diagonal. Needs all six
        rows of the inverse (``rows=range(6)``).
        """
        if self.wanted != list(range(6)):
            raise ValueError("second_derivatives needs the fit's six inverse rows")
        sums = _WindowSums(np.where(self.usable, values, 0.0), self.half)
        squares = _WindowSums(np.where(self.usable, values, 0.0) ** 2, self.half)(0, 0).ravel()[self.index]
        rhs = np.stack([(sums(*a) / self.scale ** sum(a)).ravel()[self.index] for a in _QUADRATIC_TERMS], axis=-1)
        coefficients = np.einsum("kij,kj->ki", self.rows, rhs)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean_square = np.clip(squares - np.einsum("ki,ki->k", coefficients, rhs), 0.0, None) / (self.count - 6)
        out = [np.full(values.shape, np.nan) for _ in range(4)]
        for k, term in enumerate((3, 5)):
            # a + ... + d i^2 + ... + f j^2 in offsets / scale: the second derivative is 2 d / scale^2
            out[k].ravel()[self.index] = 2.0 * coefficients[:, term] / self.scale**2
            out[k + 2].ravel()[self.index] = 2.0 * np.sqrt(mean_square * self.rows[:, term, term]) / self.scale**2
        return out[0], out[1], out[2], out[3]

    def slopes(self, values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        sums = _WindowSums(np.where(self.usable, values, 0.0), self.half)
        slope_x, slope_y, fitted = self.plane.slopes(values, sums)
        if self.index.size:
            rhs = np.stack([(sums(*a) / self.scale ** sum(a)).ravel()[self.index] for a in _QUADRATIC_TERMS], axis=-1)
            coefficients = np.empty((self.index.size, 2))
            for begin in range(0, self.index.size, self._CHUNK):
                part = slice(begin, begin + self._CHUNK)
                coefficients[part] = np.einsum("kij,kj->ki", self.rows[part].astype(np.float64), rhs[part])
            use = np.zeros(values.size, bool)
            use[self.index] = True
            use &= fitted.ravel()
            chosen = use[self.index]
            slope_x.ravel()[self.index[chosen]] = coefficients[chosen, 0] / self.scale
            slope_y.ravel()[self.index[chosen]] = coefficients[chosen, 1] / self.scale
        return slope_x, slope_y, fitted


def _grid_step(coordinate: np.ndarray, axis: int) -> float:
    differences = np.diff(coordinate, axis=axis)
    if differences.size == 0:
        return float("nan")
    step = float(np.median(differences))
    if not np.isfinite(step) or step <= 0 or not np.allclose(differences, step, rtol=0, atol=1e-6 * step):
        msg = "The curvature correction needs points on a regular grid."
        raise ParameterError(msg)
    return step


def subset_model_sensitivity(grad_x: np.ndarray, grad_y: np.ndarray, x: np.ndarray, y: np.ndarray, *,
                              subset_size: int, chunk_points: int = 256) -> np.ndarray:
    """How each affine subset's u and v respond to the field's second derivatives.

    Parameters
    ----------
    grad_x, grad_y : ndarray, shape (H, W)
        Intensity gradients of the reference image (the ones IC-GN uses,
        :func:`dicpipe.correlate.interp.reference_gradients`).
    x, y : ndarray of int, shape (k,)
        Subset centres (px); every subset must lie inside the image.
    subset_size : int
        Odd side of the square subsets (px).
    chunk_points : int
        Points per batched product (bounds memory: about ``chunk_points * 6 * S^2``
        float64 numbers).

    Returns
    -------
    ndarray, shape (k, 2, 6)
        ``M[k] @ [u_xx, u_xy, u_yy, v_xx, v_xy, v_yy]`` is the model error (px) of u (row
        0) and v (row 1) at point k: the first two rows of ``H^-1 J^T Q`` (module notes).
        NaN where ``H`` is singular.
    """
    half = subset_size // 2
    offsets = np.arange(-half, half + 1, dtype=np.float64)
    dy, dx = (a.ravel() for a in np.meshgrid(offsets, offsets, indexing="ij"))
    # normalised offsets keep the sums near 1 (the scaling is undone below)
    xn, yn = dx / max(half, 1), dy / max(half, 1)
    # Every entry of H = J J^T and of X = J Q^T is a sum over the subset of a product of two
    # gradient components (xx, xy, yy) and a monomial of degree <= 3: 3 x 10 moments per point.
    monomials = np.stack([xn**a * yn**b for a, b in _MONOMIALS], axis=1)  # (n, 10)
    shape = (subset_size, subset_size)
    windows_x = np.lib.stride_tricks.sliding_window_view(np.asarray(grad_x, np.float32), shape)
    windows_y = np.lib.stride_tricks.sliding_window_view(np.asarray(grad_y, np.float32), shape)
    x = np.asarray(x, np.int64)
    y = np.asarray(y, np.int64)
    out = np.empty((x.size, 2, 6))
    for begin in range(0, x.size, chunk_points):
        rows, cols = y[begin:begin + chunk_points] - half, x[begin:begin + chunk_points] - half
        k = rows.size
        gx = windows_x[rows, cols].reshape(k, -1).astype(np.float64)
        gy = windows_y[rows, cols].reshape(k, -1).astype(np.float64)
        products = np.stack([gx * gx, gx * gy, gy * gy], axis=1)  # (k, 3, n)
        moments = products @ monomials  # (k, 3, 10)
        hessian = moments[:, _H_PAIR, _H_MONOMIAL]
        cross = moments[:, _X_PAIR, _X_MONOMIAL] * _X_COEFFICIENT
        diag = np.sqrt(np.clip(np.einsum("kii->ki", hessian), 0.0, None))
        scale = np.where(diag > 0, diag, 1.0)
        scaled = hessian / (scale[:, :, None] * scale[:, None, :])
        with np.errstate(divide="ignore", invalid="ignore"):
            # Jacobi-scaled solve; a singular subset (no texture) gets NaN
            singular = ~(np.linalg.cond(scaled) < 1e12)
            scaled[singular] = np.eye(6)
            solved = np.linalg.solve(scaled, cross / scale[:, :, None]) / scale[:, :, None]
        solved[singular] = np.nan
        # u, v are px already; the quadratic terms were in normalised offsets
        out[begin:begin + k] = solved[:, :2] * float(max(half, 1) ** 2)
    return out


def affine_model_error(x: np.ndarray, y: np.ndarray, valid: np.ndarray, gradients: dict[str, np.ndarray], *,
                       subset_size: int, window: int | None = None,
                       sensitivity: np.ndarray | None = None, fit: str = DEFAULT_FIT) -> CurvatureCorrection:
    """Estimate the first-order subset's model error at every valid point of a grid.

    Parameters
    ----------
    x, y : ndarray, shape (n_rows, n_cols)
        Point positions on a regular grid (px).
    valid : ndarray of bool
        Points whose gradients are measured.
    gradients : dict
        ``dudx, dudy, dvdx, dvdy`` of an affine Extended DIC result.
    subset_size : int
        Side of the square subsets that measured them (px).
    window : int, optional
        Full width (px) of the square window of grid points the second derivatives are
        fitted over; default :func:`default_window` (three subsets). It must hold at least
        one neighbour on each side: ``window >= 2 step``.
    sensitivity : ndarray, shape (n_rows, n_cols, 2, 6), optional
        Each subset's own response to the second derivatives
        (:func:`subset_model_sensitivity`); None: the texture-free average
        ``1/2 (u_xx + u_yy) (S^2 - 1) / 12`` of Schreier & Sutton (2002).
    fit : {"quadratic", "plane"}
        The surface fitted to each gradient component over the window
        (:func:`quadratic_slopes`, :func:`plane_slopes`); see ``DEFAULT_FIT``.

    Returns
    -------
    CurvatureCorrection

    Notes
    -----
    ``d2udx2`` is the x-slope at the point of a surface fitted to ``dudx``, ``d2udy2`` the
    y-slope of one fitted to ``dudy`` and ``d2udxdy`` the mean of the y-slope of ``dudx``
    and the x-slope of ``dudy`` (likewise v). A quadratic surface gives the exact slope
    for gradients that vary quadratically (a cubic displacement field, such as the
    cantilever's) anywhere, also where the window is one-sided; a plane does so only at
    the centre of a symmetric window.

    Examples
    --------
    >>> import numpy as np
    >>> y, x = np.mgrid[20:200:10, 20:200:10].astype(float)
    >>> k = 1e-4                                    # u = k x^2 / 2: u_xx = k
    >>> g = {"dudx": k * x, "dudy": 0 * x, "dvdx": 0 * x, "dvdy": 0 * x}
    >>> c = affine_model_error(x, y, np.ones(x.shape, bool), g, subset_size=31)
    >>> round(float(c.error_u[5, 5]) / (0.5 * k * (31**2 - 1) / 12), 12)
    1.0
    """
    valid = np.asarray(valid, bool)
    steps = [_grid_step(np.asarray(x, float), 1), _grid_step(np.asarray(y, float), 0)]
    known = [s for s in steps if np.isfinite(s)]
    if not known:
        msg = "The curvature correction needs a grid of at least 2 x 2 points."
        raise ParameterError(msg)
    step = max(known)
    if window is None:
        window = default_window(subset_size)
    if window < 2 * step:
        msg = (f"--curvature-window {window} px is narrower than two grid steps ({2 * step:g} px): "
               f"it would hold no neighbour to fit the second derivatives from.")
        raise ParameterError(msg)
    half = max(1, int(round(window / (2.0 * step))))
    step_x = steps[0] if np.isfinite(steps[0]) else step
    step_y = steps[1] if np.isfinite(steps[1]) else step
    usable = valid & np.all([np.isfinite(gradients[name]) for name in ("dudx", "dudy", "dvdx", "dvdy")], axis=0)
    if fit not in FITS:
        msg = f"fit must be one of {', '.join(FITS)}, not {fit!r}."
        raise ParameterError(msg)

    fitter = _QuadraticFit(usable, half) if fit == "quadratic" else _PlaneFit(usable, half)
    slopes = {name: fitter.slopes(np.asarray(gradients[name], float))[:2] for name in ("dudx", "dudy", "dvdx", "dvdy")}
    second = {
        "d2udx2": slopes["dudx"][0] / step_x,
        "d2udxdy": 0.5 * (slopes["dudx"][1] / step_y + slopes["dudy"][0] / step_x),
        "d2udy2": slopes["dudy"][1] / step_y,
        "d2vdx2": slopes["dvdx"][0] / step_x,
        "d2vdxdy": 0.5 * (slopes["dvdx"][1] / step_y + slopes["dvdy"][0] / step_x),
        "d2vdy2": slopes["dvdy"][1] / step_y,
    }
    if sensitivity is None:
        moment = subset_second_moment(subset_size)
        error_u = 0.5 * (second["d2udx2"] + second["d2udy2"]) * moment
        error_v = 0.5 * (second["d2vdx2"] + second["d2vdy2"]) * moment
    else:
        terms = np.stack([second[name] for name in ("d2udx2", "d2udxdy", "d2udy2", "d2vdx2", "d2vdxdy", "d2vdy2")],
                         axis=-1)
        flat_sensitivity = sensitivity.reshape(-1, 2, 6)
        flat_terms = terms.reshape(-1, 6)
        error = np.empty((flat_terms.shape[0], 2))
        for begin in range(0, error.shape[0], _QuadraticFit._CHUNK):
            part = slice(begin, begin + _QuadraticFit._CHUNK)
            error[part] = np.einsum("kij,kj->ki", flat_sensitivity[part].astype(np.float64), flat_terms[part])
        error_u, error_v = error[:, 0].reshape(terms.shape[:-1]), error[:, 1].reshape(terms.shape[:-1])
    return CurvatureCorrection(error_u=error_u, error_v=error_v, second_derivatives=second, window_points=half,
                               usable=usable, fit_models=fitter.models())


@dataclass(frozen=True)
class CorrectedField:
    """The displacement after :func:`correct_measured_field`.

    Attributes
    ----------
    u, v : ndarray
        Corrected where ``model_error_u``/``model_error_v`` are finite, as measured elsewhere.
    model_error_u, model_error_v : ndarray
        The subtracted model error (NaN where none was estimated).
    info : dict
        ``meta["curvature_correction"]``: window (px and points), corrected and uncorrected
        counts, mean and largest correction (px).
    warning : str or None
        One sentence when most valid points were left uncorrected.
    """

    u: np.ndarray
    v: np.ndarray
    model_error_u: np.ndarray
    model_error_v: np.ndarray
    info: dict
    warning: str | None


def correct_measured_field(x: np.ndarray, y: np.ndarray, valid: np.ndarray, u: np.ndarray, v: np.ndarray,
                           gradients: dict[str, np.ndarray], reference_gradients, *, subset_size: int,
                           window: int) -> CorrectedField:
    """Subtract the affine shape function's model error from a measured Extended DIC field.

    Each valid subset's own sensitivity (:func:`subset_model_sensitivity`, from the
    reference's gradients) and the second derivatives fitted to the measured gradients
    (:func:`affine_model_error`) give the error at each valid point.

    Parameters
    ----------
    x, y : ndarray of int, grid shape
        Grid positions.
    valid : ndarray of bool
    u, v : ndarray
        The measured displacement (NaN where not valid).
    gradients : dict
        ``dudx, dudy, dvdx, dvdy`` as measured.
    reference_gradients : PreparedReference
        ``grad_x, grad_y`` of the whole reference (:func:`dicpipe.correlate.icgn.prepare_reference`).
    subset_size, window : int
        Subset side and fit window (px).
    """
    sensitivity = np.full(valid.shape + (2, 6), np.nan, dtype=np.float32)  # float32: 192 MB at 4e6 points
    sensitivity[valid] = subset_model_sensitivity(reference_gradients.grad_x, reference_gradients.grad_y,
                                                  x[valid], y[valid], subset_size=subset_size)
    correction = affine_model_error(x.astype(np.float64), y.astype(np.float64), valid, gradients,
                                    subset_size=subset_size, window=window, sensitivity=sensitivity)
    corrected = valid & np.isfinite(correction.error_u) & np.isfinite(correction.error_v)
    u = np.where(corrected, u - np.nan_to_num(correction.error_u), u)
    v = np.where(corrected, v - np.nan_to_num(correction.error_v), v)
    magnitude = np.hypot(correction.error_u, correction.error_v)[corrected]
    info = {
        "setting": "every point",
        "window_px": int(window),
        "window_points": int(correction.window_points),
        "n_corrected": int(np.count_nonzero(corrected)),
        # valid points whose window held too few valid neighbours keep the affine value
        "n_uncorrected": int(np.count_nonzero(valid & ~corrected)),
        "mean_correction_px": float(magnitude.mean()) if magnitude.size else 0.0,
        "max_correction_px": float(magnitude.max()) if magnitude.size else 0.0,
    }
    warning = None
    if info["n_uncorrected"] > info["n_corrected"]:
        warning = (f"--curvature-correction left {info['n_uncorrected']} of {int(np.count_nonzero(valid))} valid "
                   f"points uncorrected: their {window} px windows hold too few valid neighbours to fit the second "
                   f"derivatives (a grid one or two points wide, or isolated points).")
    return CorrectedField(u=u, v=v, model_error_u=np.where(corrected, correction.error_u, np.nan),
                          model_error_v=np.where(corrected, correction.error_v, np.nan), info=info, warning=warning)
