"""Compiled loops of the Extended DIC refinement (numba): what surrounds ``cv2.remap``.

:func:`dicpipe.correlate.icgn.refine_points` calls three kernels per chunk of points:

:func:`precompute`
    once per point: the reference subset's mean and root sum of squared deviations, the
    Gauss-Newton Hessian of the scaled steepest-descent images, its condition number
    (the NO_TEXTURE / ILL_CONDITIONED tests), its inverse and the constant part of the
    increment, ``H^-1 J^T (f - f_mean)`` (Pan, Li & Tong 2013).
:func:`warp_positions`
    every iteration: the warped subset grid of every active point, as the float32
    positions on the interpolant's grid that ``Interpolant.sample_grid`` takes, and
    whether the warped subset still lies inside the deformed image.
:func:`gauss_newton_update`
    every iteration, after sampling: the deformed subset's mean and norm, ``J^T (g -
    g_mean)`` formed on the fly from the reference gradients and the offset monomials,
    the ZNCC, the increment, the inverse-compositional update of the warp matrix and the
    convergence tests.

Every sum runs in float64 over the subset's samples in row-major order, within one
thread for one point: a point's result depends neither on the other points of its chunk
nor on the number of threads nor on the CPU's vector width. The kernels are compiled
without ``fastmath`` (no reassociation, no fused multiply-add) and cached on disk.

References
----------
B. Pan, K. Li and W. Tong, "Fast, robust and accurate digital image correlation calculation
without redundant computations", Experimental Mechanics 53, 1277-1289, 2013.
doi:10.1007/s11340-012-9663-5

Y. Gao, T. Cheng, Y. Su, X. Xu, Y. Zhang and Q. Zhang, "High-efficiency and high-accuracy
digital image correlation for three-dimensional measurement", Optics and Lasers in
Engineering 65, 73-80, 2015. doi:10.1016/j.optlaseng.2014.05.013
"""

from __future__ import annotations

import os

# numba's OpenMP thread pool (GNU libgomp) spins by default after each parallel loop; between
# two kernels the cv2.remap threads then compete with spinning threads for the cores, several
# times slower on the muDIC dog-bone (docs/performance.md). Passive
# waiting is requested unless the user chose otherwise; libgomp reads it when numba first
# starts its threads.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np  # noqa: E402

from dicpipe.correlate.import_guard import refused_in_this_thread  # noqa: E402


def _import_numba_without_scipy_linalg() -> None:
    """Import numba's NumPy support without the SciPy BLAS that only ``np.linalg`` kernels use.

    ``numba.np.arraymath`` imports ``scipy.linalg`` when SciPy is installed, to offer
    ``np.dot``/``np.linalg`` inside kernels; these kernels use neither (their 6 x 6 and
    12 x 12 solves are written out below), and that import is a fifth of a command's fixed
    cost (``benchmarks/bench_startup.py``, case "Extended DIC, tiny pair"). ``scipy.linalg``
    is refused for the duration of the import, in the importing thread only
    (:mod:`dicpipe.correlate.import_guard`): other threads, and later imports, get it as usual.
    """
    with refused_in_this_thread("scipy.linalg"):
        import numba.np.arraymath  # noqa: F401


_import_numba_without_scipy_linalg()

from numba import njit, prange  # noqa: E402

from dicpipe import threads  # noqa: E402

# numba is loaded lazily, inside a command: the command's --threads budget now reaches its pool too.
threads.apply_budget()

# precompute's per-point codes
USABLE = 0
TEXTURELESS = 1
ILL = 2
# gauss_newton_update's per-point outcomes
RUNNING = 0
CONVERGED = 1
DIVERGED = 2  # the sampled subset is flat or the increment's warp cannot be inverted
LEFT = 3  # the warped subset left the deformed image (nothing sampled for it)
STOPPED = 4  # stopped early: clearly not converging (a low ZNCC after several iterations)

# Scaled steepest-descent image of each parameter (PARAM_NAMES order): gradient component
# (0: x, 1: y) times xn^X_POWER yn^Y_POWER, xn, yn the offsets divided by the half-width.
COMPONENT = np.array([0, 1, 0, 0, 1, 1, 0, 0, 0, 1, 1, 1], dtype=np.int64)
X_POWER = np.array([0, 0, 1, 0, 1, 0, 2, 1, 0, 2, 1, 0], dtype=np.int64)
Y_POWER = np.array([0, 0, 0, 1, 0, 1, 0, 1, 2, 0, 1, 2], dtype=np.int64)

_OPTIONS = {"cache": True, "nogil": True}


@njit(**_OPTIONS)
def _invert_in_place(a, out):
    """Gauss-Jordan inverse with partial pivoting of the small square matrix ``a`` (destroyed).

    Returns the determinant (0.0 for an exactly singular matrix; ``out`` is then undefined).
    """
    n = a.shape[0]
    for i in range(n):
        for j in range(n):
            out[i, j] = 1.0 if i == j else 0.0
    det = 1.0
    for col in range(n):
        pivot = col
        best = abs(a[col, col])
        for row in range(col + 1, n):
            if abs(a[row, col]) > best:
                best = abs(a[row, col])
                pivot = row
        if not best > 0.0:
            return 0.0
        if pivot != col:
            det = -det
            for j in range(n):
                a[col, j], a[pivot, j] = a[pivot, j], a[col, j]
                out[col, j], out[pivot, j] = out[pivot, j], out[col, j]
        diagonal = a[col, col]
        det *= diagonal
        for j in range(n):
            a[col, j] /= diagonal
            out[col, j] /= diagonal
        for row in range(n):
            if row != col:
                factor = a[row, col]
                if factor != 0.0:
                    for j in range(n):
                        a[row, j] -= factor * a[col, j]
                        out[row, j] -= factor * out[col, j]
    return det


@njit(**_OPTIONS)
def _cholesky_inverse(a, out):
    """Inverse of a small symmetric matrix by Cholesky factorisation; False if it is not positive definite."""
    n = a.shape[0]
    low = np.zeros((n, n))
    for j in range(n):
        acc = a[j, j]
        for k in range(j):
            acc -= low[j, k] * low[j, k]
        if not acc > 0.0:
            return False
        low[j, j] = np.sqrt(acc)
        for i in range(j + 1, n):
            acc = a[i, j]
            for k in range(j):
                acc -= low[i, k] * low[j, k]
            low[i, j] = acc / low[j, j]
    # inv_low = L^-1 (lower triangular), then out = L^-T L^-1
    inv_low = np.zeros((n, n))
    for i in range(n):
        inv_low[i, i] = 1.0 / low[i, i]
        for j in range(i):
            acc = 0.0
            for k in range(j, i):
                acc -= low[i, k] * inv_low[k, j]
            inv_low[i, j] = acc / low[i, i]
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for k in range(max(i, j), n):
                acc += inv_low[k, i] * inv_low[k, j]
            out[i, j] = acc
    return True


@njit(**_OPTIONS)
def _eigen_extremes(matrix):
    """Smallest and largest eigenvalue of a small symmetric matrix (cyclic Jacobi rotations)."""
    n = matrix.shape[0]
    a = matrix.copy()
    for _sweep in range(60):
        off = 0.0
        scale = 0.0
        for i in range(n):
            scale += a[i, i] * a[i, i]
            for j in range(i + 1, n):
                off += a[i, j] * a[i, j]
        if off <= 1e-30 * scale:
            break
        for p in range(n - 1):
            for q in range(p + 1, n):
                apq = a[p, q]
                if apq == 0.0:
                    continue
                theta = (a[q, q] - a[p, p]) / (2.0 * apq)
                t = 1.0 / (abs(theta) + np.sqrt(theta * theta + 1.0))
                if theta < 0.0:
                    t = -t
                c = 1.0 / np.sqrt(t * t + 1.0)
                s = t * c
                for k in range(n):
                    akp, akq = a[k, p], a[k, q]
                    a[k, p] = c * akp - s * akq
                    a[k, q] = s * akp + c * akq
                for k in range(n):
                    apk, aqk = a[p, k], a[q, k]
                    a[p, k] = c * apk - s * aqk
                    a[q, k] = s * apk + c * aqk
    low = a[0, 0]
    high = a[0, 0]
    for i in range(1, n):
        low = min(low, a[i, i])
        high = max(high, a[i, i])
    return low, high


@njit(**_OPTIONS)
def _subset_sum(values, r0, c0, size):
    """Sum of a subset's values in float64, row by row (each row as in :func:`_sample_sum`)."""
    total = 0.0
    for r in range(size):
        total += _sample_sum(values[r0 + r, c0:c0 + size])
    return total


@njit(**_OPTIONS)
def _reference_moments(image, grad_x, grad_y, r0, c0, normalised, mean, degree, moments, jac_f):
    """Gradient moments and ``J^T (f - f_mean)`` of one reference subset; returns sum (f - f_mean)^2.

    ``moments[k, i, j] = sum G_k xn^i yn^j`` for ``G = (gx^2, gx gy, gy^2)`` and ``i + j <=
    degree``; ``jac_f[a] = sum J_a (f - f_mean)``; ``normalised`` holds the offsets divided by
    the half-width. Each row is summed first (powers of xn), then weighted by the row's
    powers of yn.
    """
    size = normalised.size
    n_params = jac_f.size
    row = np.zeros((5, 5))  # gx^2, gx gy, gy^2, gx fc, gy fc times xn^i
    squares = 0.0
    moments[:, :, :] = 0.0
    jac_f[:] = 0.0
    for r in range(size):
        yn = normalised[r]
        xx0 = xx1 = xx2 = xx3 = xx4 = 0.0
        xy0 = xy1 = xy2 = xy3 = xy4 = 0.0
        yy0 = yy1 = yy2 = yy3 = yy4 = 0.0
        xf0 = xf1 = xf2 = yf0 = yf1 = yf2 = 0.0
        row_squares = 0.0
        f_row = image[r0 + r, c0:c0 + size]
        gx_row = grad_x[r0 + r, c0:c0 + size]
        gy_row = grad_y[r0 + r, c0:c0 + size]
        # Two copies of the sample loop, the affine one without the higher moments: one loop with
        # a branch on degree inside was slower (measured with numba 0.68, threads 1, on 36,864 subsets).
        if degree == 2:
            for c in range(size):
                xn = normalised[c]
                fc = np.float64(f_row[c]) - mean
                gx = np.float64(gx_row[c])
                gy = np.float64(gy_row[c])
                row_squares += fc * fc
                gxx, gxy, gyy, gxf, gyf = gx * gx, gx * gy, gy * gy, gx * fc, gy * fc
                xn2 = xn * xn
                xx0 += gxx
                xy0 += gxy
                yy0 += gyy
                xx1 += gxx * xn
                xy1 += gxy * xn
                yy1 += gyy * xn
                xx2 += gxx * xn2
                xy2 += gxy * xn2
                yy2 += gyy * xn2
                xf0 += gxf
                yf0 += gyf
                xf1 += gxf * xn
                yf1 += gyf * xn
        else:
            for c in range(size):
                xn = normalised[c]
                fc = np.float64(f_row[c]) - mean
                gx = np.float64(gx_row[c])
                gy = np.float64(gy_row[c])
                row_squares += fc * fc
                gxx, gxy, gyy, gxf, gyf = gx * gx, gx * gy, gy * gy, gx * fc, gy * fc
                xn2 = xn * xn
                xx0 += gxx
                xy0 += gxy
                yy0 += gyy
                xx1 += gxx * xn
                xy1 += gxy * xn
                yy1 += gyy * xn
                xx2 += gxx * xn2
                xy2 += gxy * xn2
                yy2 += gyy * xn2
                xf0 += gxf
                yf0 += gyf
                xf1 += gxf * xn
                yf1 += gyf * xn
                xn3 = xn2 * xn
                xn4 = xn2 * xn2
                xx3 += gxx * xn3
                xy3 += gxy * xn3
                yy3 += gyy * xn3
                xx4 += gxx * xn4
                xy4 += gxy * xn4
                yy4 += gyy * xn4
                xf2 += gxf * xn2
                yf2 += gyf * xn2
        squares += row_squares
        row[0, 0], row[0, 1], row[0, 2], row[0, 3], row[0, 4] = xx0, xx1, xx2, xx3, xx4
        row[1, 0], row[1, 1], row[1, 2], row[1, 3], row[1, 4] = xy0, xy1, xy2, xy3, xy4
        row[2, 0], row[2, 1], row[2, 2], row[2, 3], row[2, 4] = yy0, yy1, yy2, yy3, yy4
        row[3, 0], row[3, 1], row[3, 2] = xf0, xf1, xf2
        row[4, 0], row[4, 1], row[4, 2] = yf0, yf1, yf2
        y_power = 1.0
        for j in range(degree + 1):
            for i in range(degree + 1 - j):
                for k in range(3):
                    moments[k, i, j] += row[k, i] * y_power
            y_power *= yn
        # J_a = g_(COMPONENT a) xn^X_POWER yn^Y_POWER
        for a in range(n_params):
            weight = 1.0
            for _ in range(Y_POWER[a]):
                weight *= yn
            jac_f[a] += row[3 + COMPONENT[a], X_POWER[a]] * weight
    return squares


@njit(parallel=True, **_OPTIONS)
def precompute(image, grad_x, grad_y, rows, cols, normalised, n_params, texture_floor, max_condition,
               f_mean, f_norm, inverse, constant, code):
    """Per-point constants of the ZNSSD Gauss-Newton iteration (Pan, Li & Tong 2013).

    ``image``, ``grad_x``, ``grad_y`` (float32) hold the reference grey levels and
    gradients; point ``p``'s subset is ``[rows[p]:rows[p] + size, cols[p]:cols[p] + size]``.
    Writes ``f_mean``, ``f_norm`` (root sum of squared deviations), ``inverse`` (H^-1 of
    the scaled steepest-descent images, inverted in Jacobi-scaled form), ``constant``
    (``H^-1 J^T (f - f_mean)``) and ``code`` (USABLE, TEXTURELESS, ILL).
    """
    degree = 2 if n_params == 6 else 4
    size = normalised.size
    for p in prange(rows.size):
        r0, c0 = rows[p], cols[p]
        mean = _subset_sum(image, r0, c0, size) / (size * size)
        moments = np.empty((3, degree + 1, degree + 1))
        jac_f = np.empty(n_params)
        squares = _reference_moments(image, grad_x, grad_y, r0, c0, normalised, mean, degree, moments, jac_f)
        hessian = np.empty((n_params, n_params))
        for i in range(n_params):
            for j in range(n_params):
                k = COMPONENT[i] + COMPONENT[j]  # (x, x) 0, (x, y) 1, (y, y) 2
                hessian[i, j] = moments[k, X_POWER[i] + X_POWER[j], Y_POWER[i] + Y_POWER[j]]
        f_mean[p] = mean
        f_norm[p] = np.sqrt(squares)
        flat = not (f_norm[p] > texture_floor)
        diag = np.empty(n_params)
        for i in range(n_params):
            diag[i] = np.sqrt(hessian[i, i]) if hessian[i, i] > 0.0 else 0.0
            if not diag[i] > 0.0:
                flat = True
        if flat:
            code[p] = TEXTURELESS
            continue
        # H^-1 in Jacobi-scaled form (well posed); a Hessian that is not positive definite
        # has an infinite condition number
        scaled = np.empty((n_params, n_params))
        for i in range(n_params):
            for j in range(n_params):
                scaled[i, j] = hessian[i, j] / (diag[i] * diag[j])
        scaled_inverse = np.empty((n_params, n_params))
        if not _cholesky_inverse(scaled, scaled_inverse):
            code[p] = ILL
            continue
        trace = 0.0
        inverse_trace = 0.0
        for i in range(n_params):
            for j in range(n_params):
                inverse[p, i, j] = scaled_inverse[i, j] / (diag[i] * diag[j])
            trace += hessian[i, i]
            inverse_trace += inverse[p, i, i]
        # Condition number of the Hessian of the px-scaled parameters (not of its
        # Jacobi-scaled form, which would hide a direction with tiny gradient energy):
        # tr(H) tr(H^-1) / n^2 <= cond(H) <= tr(H) tr(H^-1) decides most points; the
        # eigenvalues (Jacobi rotations) the others.
        bound = trace * inverse_trace
        if not bound <= max_condition:
            low, high = _eigen_extremes(hessian)
            if not (bound / (n_params * n_params) <= max_condition and low > 0.0 and high / low <= max_condition):
                code[p] = ILL
                continue
        for i in range(n_params):
            acc = 0.0
            for j in range(n_params):
                acc += inverse[p, i, j] * jac_f[j]
            constant[p, i] = acc
        code[p] = USABLE


@njit(**_OPTIONS)
def _point_positions(m, px, py, offsets, scale, offset, x_lo, x_hi, y_lo, y_hi, map_x, map_y):
    """:func:`warp_positions` of one point (warp matrix ``m``) into the rows ``map_x``, ``map_y``; True if inside."""
    size = offsets.size
    quadratic = m.shape[0] == 6
    for r in range(size):
        dy = offsets[r]
        if quadratic:
            ax, ay = m[3, 0], m[4, 0]
            bx, by = m[3, 1] * dy + m[3, 3], m[4, 1] * dy + m[4, 3]
            cx = m[3, 2] * (dy * dy) + m[3, 4] * dy + m[3, 5]
            cy = m[4, 2] * (dy * dy) + m[4, 4] * dy + m[4, 5]
        else:
            ax = ay = 0.0
            bx, by = m[0, 0], m[1, 0]
            cx, cy = m[0, 1] * dy + m[0, 2], m[1, 1] * dy + m[1, 2]
        row_x = map_x[r * size:(r + 1) * size]
        row_y = map_y[r * size:(r + 1) * size]
        for c in range(size):
            dx = offsets[c]
            row_x[c] = np.float32((px + ((ax * dx + bx) * dx + cx)) * scale + offset)
        for c in range(size):
            dx = offsets[c]
            row_y[c] = np.float32((py + ((ay * dx + by) * dx + cy)) * scale + offset)
    ok = True
    step = 1 if quadratic else size - 1
    for r in range(0, size, step):
        for c in range(0, size, step):
            gx = map_x[r * size + c]
            gy = map_y[r * size + c]
            if not (gx >= x_lo and gx <= x_hi and gy >= y_lo and gy <= y_hi):
                ok = False
    if not ok:
        map_x[:] = np.float32(x_lo)
        map_y[:] = np.float32(y_lo)
    return ok


@njit(parallel=True, **_OPTIONS)
def warp_positions(active, x, y, matrices, size, scale, offset, x_lo, x_hi, y_lo, y_hi, map_x, map_y, inside):
    """Positions (on the interpolant's grid, float32) of the warped subset of each active point.

    Row ``a`` of ``map_x``, ``map_y`` receives the samples of point ``active[a]`` in
    row-major subset order. The warped offset is formed first (small numbers), then the
    point's position is added, then the grid transform ``scale * x + offset`` applied, in
    float64, rounded once to float32. ``inside[a]`` tells whether every sample (the four
    corners for an affine warp) lies in ``[x_lo, x_hi] x [y_lo, y_hi]``; a point outside
    gets the position ``(x_lo, y_lo)`` for all its samples, so that sampling it is harmless.
    """
    half = size // 2
    offsets = np.arange(-half, half + 1).astype(np.float64)
    for a in prange(active.size):
        p = active[a]
        inside[a] = _point_positions(matrices[p], x[p], y[p], offsets, scale, offset, x_lo, x_hi, y_lo, y_hi,
                                     map_x[a], map_y[a])


@njit(**_OPTIONS)
def warp_positions_serial(active, x, y, matrices, size, scale, offset, x_lo, x_hi, y_lo, y_hi, map_x, map_y, inside):
    """:func:`warp_positions` in the calling thread (for few points: no thread hand-over)."""
    half = size // 2
    offsets = np.arange(-half, half + 1).astype(np.float64)
    for a in range(active.size):
        p = active[a]
        inside[a] = _point_positions(matrices[p], x[p], y[p], offsets, scale, offset, x_lo, x_hi, y_lo, y_hi,
                                     map_x[a], map_y[a])


@njit(**_OPTIONS)
def _warp_matrix(step, out):
    """Warp matrix of the parameters ``step`` (3x3 affine, 6x6 quadratic of Gao et al. 2015).

    The same entries as ``dicpipe.correlate.icgn._warp_matrices``.
    """
    u, v, ux, uy, vx, vy = step[0], step[1], step[2], step[3], step[4], step[5]
    a1, a2, b1, b2 = 1.0 + ux, uy, vx, 1.0 + vy
    out[:, :] = 0.0
    if out.shape[0] == 3:
        out[0, 0], out[0, 1], out[0, 2] = a1, a2, u
        out[1, 0], out[1, 1], out[1, 2] = b1, b2, v
        out[2, 2] = 1.0
        return
    qa, qb, qc = 0.5 * step[6], step[7], 0.5 * step[8]
    ra, rb, rc = 0.5 * step[9], step[10], 0.5 * step[11]
    out[0, 0], out[0, 1], out[0, 2] = a1 * a1 + 2 * u * qa, 2 * a1 * a2 + 2 * u * qb, a2 * a2 + 2 * u * qc
    out[0, 3], out[0, 4], out[0, 5] = 2 * u * a1, 2 * u * a2, u * u
    out[1, 0], out[1, 1] = a1 * b1 + u * ra + v * qa, a1 * b2 + a2 * b1 + u * rb + v * qb
    out[1, 2], out[1, 3], out[1, 4], out[1, 5] = a2 * b2 + u * rc + v * qc, u * b1 + v * a1, u * b2 + v * a2, u * v
    out[2, 0], out[2, 1], out[2, 2] = b1 * b1 + 2 * v * ra, 2 * b1 * b2 + 2 * v * rb, b2 * b2 + 2 * v * rc
    out[2, 3], out[2, 4], out[2, 5] = 2 * v * b1, 2 * v * b2, v * v
    out[3, 0], out[3, 1], out[3, 2], out[3, 3], out[3, 4], out[3, 5] = qa, qb, qc, a1, a2, u
    out[4, 0], out[4, 1], out[4, 2], out[4, 3], out[4, 4], out[4, 5] = ra, rb, rc, b1, b2, v
    out[5, 5] = 1.0


@njit(**_OPTIONS)
def _invert_warp(m, out, work):
    """Inverse of a warp matrix; False if it is not finite or its |determinant| <= 1e-6.

    The affine 3x3 matrix is inverted in closed form, ``[[e, -b, b f - c e], [-d, a, c d -
    a f]] / (a e - b d)``; the quadratic 6x6 one by Gauss-Jordan elimination.
    """
    n = m.shape[0]
    for i in range(n):
        for j in range(n):
            if not np.isfinite(m[i, j]):
                return False
    if n == 3:
        a, b, c = m[0, 0], m[0, 1], m[0, 2]
        d, e, f = m[1, 0], m[1, 1], m[1, 2]
        det = a * e - b * d
        if not (np.isfinite(det) and abs(det) > 1e-6):
            return False
        out[0, 0], out[0, 1], out[0, 2] = e / det, -b / det, (b * f - c * e) / det
        out[1, 0], out[1, 1], out[1, 2] = -d / det, a / det, (c * d - a * f) / det
        out[2, 0], out[2, 1], out[2, 2] = 0.0, 0.0, 1.0
        return True
    work[:, :] = m
    det = _invert_in_place(work, out)
    return np.isfinite(det) and abs(det) > 1e-6


@njit(**_OPTIONS)
def _sample_sum(values):
    """Sum of a 1-D float32 array in float64: four partial sums by index modulo 4, in a fixed order."""
    s0 = s1 = s2 = s3 = 0.0
    n = values.size
    stop = n - n % 4
    for s in range(0, stop, 4):
        s0 += np.float64(values[s])
        s1 += np.float64(values[s + 1])
        s2 += np.float64(values[s + 2])
        s3 += np.float64(values[s + 3])
    for s in range(stop, n):
        s0 += np.float64(values[s])
    return (s0 + s1) + (s2 + s3)


@njit(**_OPTIONS)
def _deformed_moments(g, g_mean, image, grad_x, grad_y, r0, c0, normalised, f_mean, b):
    """``b = J^T (g - g_mean)`` of one point (scaled steepest-descent images formed on the fly).

    Returns ``sum (g - g_mean)^2`` and ``sum (f - f_mean)(g - g_mean)``. Each row is summed
    first (powers of xn), then weighted by the row's powers of yn.
    """
    size = normalised.size
    quadratic = b.size == 12
    squares = cross = 0.0
    b[:] = 0.0
    for r in range(size):
        yn = normalised[r]
        x0 = x1 = x2 = y0 = y1 = y2 = 0.0  # sums of gx gc xn^i and gy gc xn^i over the row
        row_squares = row_cross = 0.0
        g_row = g[r * size:(r + 1) * size]
        f_row = image[r0 + r, c0:c0 + size]
        gx_row = grad_x[r0 + r, c0:c0 + size]
        gy_row = grad_y[r0 + r, c0:c0 + size]
        for c in range(size):
            xn = normalised[c]
            gc = np.float64(g_row[c]) - g_mean
            fc = np.float64(f_row[c]) - f_mean
            tx = np.float64(gx_row[c]) * gc
            ty = np.float64(gy_row[c]) * gc
            row_squares += gc * gc
            row_cross += fc * gc
            x0 += tx
            y0 += ty
            x1 += tx * xn
            y1 += ty * xn
            if quadratic:
                x2 += tx * (xn * xn)
                y2 += ty * (xn * xn)
        squares += row_squares
        cross += row_cross
        b[0] += x0
        b[1] += y0
        b[2] += x1
        b[3] += x0 * yn
        b[4] += y1
        b[5] += y0 * yn
        if quadratic:
            b[6] += x2
            b[7] += x1 * yn
            b[8] += x0 * (yn * yn)
            b[9] += y2
            b[10] += y1 * yn
            b[11] += y0 * (yn * yn)
    return squares, cross


@njit(**_OPTIONS)
def _update_point(a, active, inside, g, image, grad_x, grad_y, rows, cols, normalised, f_mean, f_norm, inverse,
                  constant, inv_scales, matrices, zncc, previous_zncc, previous_norm, iteration, paper,
                  tolerance, paper_parameter_change, paper_correlation_change, floor_start, stall_ratio,
                  early_iteration, early_zncc, outcome, vectors, matrices_work):
    """:func:`gauss_newton_update` of the point ``active[a]`` (``vectors``, ``matrices_work``: work space)."""
    n_params = constant.shape[1]
    size = normalised.size
    dim = matrices.shape[1]
    p = active[a]
    if not inside[a]:
        outcome[a] = LEFT
        return
    b, scaled_step, step = vectors[a, 0], vectors[a, 1], vectors[a, 2]
    delta, delta_inverse, work = matrices_work[a, 0], matrices_work[a, 1], matrices_work[a, 2]
    g_mean = _sample_sum(g[a]) / (size * size)
    squares, cross = _deformed_moments(g[a], g_mean, image, grad_x, grad_y, rows[p], cols[p], normalised,
                                       f_mean[p], b)
    g_norm = np.sqrt(squares)
    failed = not (g_norm > 0.0)
    safe_norm = 1.0 if failed else g_norm
    correlation = cross / (f_norm[p] * safe_norm)
    ratio = f_norm[p] / safe_norm
    step_norm2 = 0.0
    step_sum = 0.0
    for i in range(n_params):
        acc = 0.0
        for j in range(n_params):
            acc += inverse[p, i, j] * b[j]
        scaled_step[i] = -constant[p, i] + ratio * acc
        step[i] = scaled_step[i] * inv_scales[i]
        step_norm2 += scaled_step[i] * scaled_step[i]
        step_sum += step[i]
    step_norm = np.sqrt(step_norm2)
    _warp_matrix(step, delta)
    if _invert_warp(delta, delta_inverse, work):
        m = matrices[p]
        for i in range(dim):
            for j in range(dim):
                work[i, j] = m[i, j]
        for i in range(dim):
            for j in range(dim):
                acc = 0.0
                for k in range(dim):
                    acc += work[i, k] * delta_inverse[k, j]
                m[i, j] = acc
    else:
        failed = True
    zncc[p] = correlation
    if paper:
        done = abs(step_sum) < paper_parameter_change and abs(correlation - previous_zncc[p]) < paper_correlation_change
        done = done or (step_norm < floor_start and step_norm > stall_ratio * previous_norm[p])
        previous_zncc[p] = correlation
        previous_norm[p] = step_norm
    else:
        done = step_norm < tolerance
    if failed:
        outcome[a] = DIVERGED
    elif done:
        outcome[a] = CONVERGED
    elif iteration >= early_iteration and not correlation >= early_zncc:
        outcome[a] = STOPPED
    else:
        outcome[a] = RUNNING


@njit(parallel=True, **_OPTIONS)
def gauss_newton_update(active, inside, g, image, grad_x, grad_y, rows, cols, normalised, f_mean, f_norm, inverse,
                        constant, inv_scales, matrices, zncc, previous_zncc, previous_norm, iteration, paper,
                        tolerance, paper_parameter_change, paper_correlation_change, floor_start, stall_ratio,
                        early_iteration, early_zncc, outcome):
    """One inverse-compositional Gauss-Newton step of every active point, after sampling.

    ``g[a]`` holds the deformed subset of point ``active[a]`` sampled at its current warp
    (row-major subset order). The increment is (Pan, Li & Tong 2013, eq. 14)::

        dp = -H^-1 J^T (f - f_mean) + (f_norm / g_norm) H^-1 J^T (g - g_mean)

    and the warp matrix becomes ``M(p) M(dp)^-1``. Writes ``zncc`` (of the sampled subset),
    the warp ``matrices`` and ``outcome[a]``: RUNNING, CONVERGED (tolerance on the scaled
    increment's norm, or with ``paper`` the DISTRESS criteria and the float32 floor rule),
    DIVERGED, LEFT (``inside[a]`` False: nothing done) or STOPPED (from iteration
    ``early_iteration`` on, a ZNCC below ``early_zncc``: clearly not converging).
    """
    n_params, dim = constant.shape[1], matrices.shape[1]
    vectors = np.empty((active.size, 3, n_params))  # per-point work space, allocated once per call
    matrices_work = np.empty((active.size, 3, dim, dim))
    for a in prange(active.size):
        _update_point(a, active, inside, g, image, grad_x, grad_y, rows, cols, normalised, f_mean, f_norm, inverse,
                      constant, inv_scales, matrices, zncc, previous_zncc, previous_norm, iteration, paper, tolerance,
                      paper_parameter_change, paper_correlation_change, floor_start, stall_ratio, early_iteration,
                      early_zncc, outcome, vectors, matrices_work)


@njit(**_OPTIONS)
def gauss_newton_update_serial(active, inside, g, image, grad_x, grad_y, rows, cols, normalised, f_mean, f_norm, inverse,
                        constant, inv_scales, matrices, zncc, previous_zncc, previous_norm, iteration, paper,
                        tolerance, paper_parameter_change, paper_correlation_change, floor_start, stall_ratio,
                        early_iteration, early_zncc, outcome):
    """:func:`gauss_newton_update` in the calling thread (for few points: no thread hand-over)."""
    n_params, dim = constant.shape[1], matrices.shape[1]
    vectors = np.empty((active.size, 3, n_params))
    matrices_work = np.empty((active.size, 3, dim, dim))
    for a in range(active.size):
        _update_point(a, active, inside, g, image, grad_x, grad_y, rows, cols, normalised, f_mean, f_norm, inverse,
                      constant, inv_scales, matrices, zncc, previous_zncc, previous_norm, iteration, paper, tolerance,
                      paper_parameter_change, paper_correlation_change, floor_start, stall_ratio, early_iteration,
                      early_zncc, outcome, vectors, matrices_work)


# --- the exact septic B-spline (interp.Interpolant "bspline7") ---------------------------------

@njit(**_OPTIONS)
def _septic_weights(t, w):
    """The eight septic B-spline weights at offsets -3..4 of a fraction ``t`` in [0, 1) (into ``w``).

    The Cox-de Boor recursion for unit knots raised from degree 0: every term is a product of
    non-negative factors (no cancellation), 
    """
    w[0] = 1.0
    for degree in range(1, 8):
        # in place from the right: w[j] of this degree uses w[j - 1] and w[j] of the last one
        inverse = 1.0 / degree
        w[degree] = t * w[degree - 1] * inverse
        for j in range(degree - 1, 0, -1):
            w[j] = ((t + (degree - j)) * w[j - 1] + ((j + 1) - t) * w[j]) * inverse
        w[0] = (1.0 - t) * w[0] * inverse


@njit(**_OPTIONS)
def _mirror(i, n):
    """Whole-sample symmetric extension of index ``i`` into ``0 .. n - 1`` (n >= 2)."""
    if 0 <= i < n:
        return i
    period = 2 * (n - 1)
    if -period < i < 0:  # one reflection (no integer division: the taps are at most 4 px outside)
        i = -i
    elif n <= i < 2 * period:
        i = period - i if i <= period else i - period
    else:
        i = i % period
        if i < 0:
            i += period
    return i if i < n else period - i


@njit(**_OPTIONS)
def _septic_value(coefficients, col0, row0, x, y, wx, wy):
    height, width = coefficients.shape
    ix = np.floor(x)
    iy = np.floor(y)
    _septic_weights(x - ix, wx)
    _septic_weights(y - iy, wy)
    col = int(ix) - 3 - col0
    row = int(iy) - 3 - row0
    total = 0.0
    if col >= 0 and col + 8 <= width and row >= 0 and row + 8 <= height:
        # the taps inside the array: plain loops (1.5 times faster than with the mirror test in them)
        for m in range(8):
            line = 0.0
            for n in range(8):
                line += wx[n] * coefficients[row + m, col + n]
            total += wy[m] * line
        return total
    for m in range(8):
        r = _mirror(row + m, height)
        line = 0.0
        for n in range(8):
            line += wx[n] * coefficients[r, _mirror(col + n, width)]
        total += wy[m] * line
    return total


@njit(parallel=True, **_OPTIONS)
def sample_septic(coefficients, col0, row0, map_x, map_y, out):
    """The septic B-spline of ``coefficients`` (float64, mirror boundary) at each row of positions.

    ``coefficients[0, 0]`` sits at column ``col0``, row ``row0`` of the image, whose
    coordinates ``map_x, map_y`` are (float32, shape (rows, samples), like ``out``). Each
    value is a float64 sum in a fixed order, computed by one thread: the same whatever the
    number of threads.
    """
    rows, samples = map_x.shape
    for p in prange(rows):
        wx = np.empty(8)
        wy = np.empty(8)
        for s in range(samples):
            x, y = np.float64(map_x[p, s]), np.float64(map_y[p, s])
            out[p, s] = _septic_value(coefficients, col0, row0, x, y, wx, wy)
