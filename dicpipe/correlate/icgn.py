"""Extended DIC: sub-pixel refinement of subset warps by inverse-compositional Gauss-Newton.

Each point of interest has a square reference subset of ``subset_size`` pixels centred on
an integer pixel. Its warp into the deformed image is either first order (``"affine"``, six
parameters) or second order (``"quadratic"``, twelve parameters, Lu & Cary 2000). The
warp is refined by the inverse-compositional Gauss-Newton algorithm (IC-GN; Baker &
Matthews 2004, Pan, Li & Tong 2013) minimising the zero-normalised sum of squared
differences (ZNSSD), which is insensitive to an offset and a scale of the grey levels.

Parameter order (``IcgnResult.params`` columns, also the order of ``initial``)::

    0 u      1 v      2 du/dx    3 du/dy    4 dv/dx    5 dv/dy
    6 d2u/dx2   7 d2u/dxdy   8 d2u/dy2   9 d2v/dx2   10 d2v/dxdy   11 d2v/dy2   (quadratic)

so that a reference subset point at offset ``(dx, dy)`` from the point of interest
``(x, y)`` is found in the deformed image at::

    x + dx + u + du/dx dx + du/dy dy + 1/2 d2u/dx2 dx^2 + d2u/dxdy dx dy + 1/2 d2u/dy2 dy^2
    y + dy + v + dv/dx dx + dv/dy dy + 1/2 d2v/dx2 dx^2 + d2v/dxdy dx dy + 1/2 d2v/dy2 dy^2

(a Taylor series of the Lagrangian displacement about the point; docs/conventions.md).

How the work is organised (Pan, Li & Tong 2013): the inverse Hessians and the constant part
of the increments are computed once per point; each iteration then writes the warped subset
grid of every active point of a chunk, samples the deformed image for the whole chunk in one
``Interpolant.sample_grid`` (``cv2.remap``) call and updates every point's warp. Everything
but the sampling runs in the compiled loops of :mod:`dicpipe.correlate.icgn_kernels` (numba,
loaded when a refinement runs, compiled once per machine into an on-disk cache), one point
per thread with float64 sums in a fixed order: a point's result does not depend on its chunk,
the number of threads or the CPU. Points that converge leave the chunk's active set. Chunks
of ``chunk_points`` points (default 2048, about 12 kB each: maps, samples, inverse Hessians)
bound memory; docs/performance.md has the figures.

References
----------
S. Baker and I. Matthews, "Lucas-Kanade 20 years on: a unifying framework", International
Journal of Computer Vision 56(3), 221-255, 2004. doi:10.1023/B:VISI.0000011205.11775.fd

B. Pan, K. Li and W. Tong, "Fast, robust and accurate digital image correlation calculation
without redundant computations", Experimental Mechanics 53, 1277-1289, 2013.
doi:10.1007/s11340-012-9663-5

H. Lu and P. D. Cary, "Deformation measurements by digital image correlation:
implementation of a second-order displacement gradient", Experimental Mechanics 40(4),
393-400, 2000.

Y. Gao, T. Cheng, Y. Su, X. Xu, Y. Zhang and Q. Zhang, "High-efficiency and high-accuracy
digital image correlation for three-dimensional measurement", Optics and Lasers in
Engineering 65, 73-80, 2015. doi:10.1016/j.optlaseng.2014.05.013
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from dicpipe import threads
from dicpipe.correlate.interp import Interpolant, build_interpolant, reference_gradients, septic_interpolant
from dicpipe.errors import ParameterError
from dicpipe.fields import Status
from dicpipe.io.images import check_image_array
from dicpipe.settings import CORRELATE, DEFAULT_TOLERANCE

N_PARAMS = {"affine": 6, "quadratic": 12}
# the refinement's own shape functions; "auto" is chosen per point by the pipeline
# (dicpipe.correlate.autochoice.refine_curved_points), which refines with these
SHAPE_FUNCTIONS = tuple(name for name in CORRELATE["shape_function"].choices if name in N_PARAMS)
PARAM_NAMES = (
    "u", "v", "dudx", "dudy", "dvdx", "dvdy",
    "d2udx2", "d2udxdy", "d2udy2", "d2vdx2", "d2vdxdy", "d2vdy2",
)  # fmt: skip

# Convergence: the Euclidean norm of the increment with every term expressed as the
# displacement it causes at the subset's half-width h (px): du, dv, h*d(du/dx), ...,
# h^2/2*d(d2u/dx2), h^2*d(d2u/dxdy), ... The default, DEFAULT_TOLERANCE, was chosen with
# benchmarks/bench_icgn.py (tolerance sweep) and is declared in dicpipe.settings.
# The DISTRESS paper's criteria: change of the sum of the parameters below 0.5e-8 and change
# of the correlation coefficient below 1e-8.
PAPER_PARAMETER_CHANGE = 0.5e-8
PAPER_CORRELATION_CHANGE = 1e-8
# Those thresholds lie below what float32 sampling can resolve (increments stop shrinking near
# 1e-5 px: benchmarks/bench_icgn.py, tolerance sweep): in "paper" mode a point whose increment is below
# PAPER_FLOOR_START px and no longer shrinks (ratio to the previous one above PAPER_STALL_RATIO)
# has reached the precision floor and counts as converged.
PAPER_FLOOR_START = 1e-4
PAPER_STALL_RATIO = 0.5
# Cheap failures: a point whose ZNCC is still below EARLY_STOP_ZNCC at iteration
# EARLY_STOP_ITERATION or later is not converging and stops there as NOT_CONVERGED (instead of
# running to max_iterations). Chosen with benchmarks/bench_icgn.py --section early-stop; a
# rule on growing increments was measured too and stops good points that start far away.
EARLY_STOP_ITERATION = 10
EARLY_STOP_ZNCC = 0.3
# Below this many active points an iteration's kernels run in the calling thread only.
PARALLEL_MIN_POINTS = 256
DEFAULT_CHUNK_POINTS = 2048  # bench_icgn.py --section speed (chunk sizes); about 12 kB per point

# A reference subset whose grey-level standard deviation is below this fraction of the whole
# image's is NO_TEXTURE; one whose Gauss-Newton Hessian (px-scaled parameters) has a condition number
# above MAX_CONDITION is ILL_CONDITIONED (speckle subsets of 11-31 px: at most 124 affine,
# 4462 quadratic, benchmarks/bench_icgn.py --section conditioning).
MIN_RELATIVE_TEXTURE = 1e-4
MAX_CONDITION = 1e6

ProgressCallback = Callable[[int, int], None]


@dataclass(frozen=True)
class IcgnOptions:
    """Options of the Extended DIC refinement.

    Attributes
    ----------
    subset_size : int
        Side of the square subset in pixels; odd, at least 5.
    shape_function : {"affine", "quadratic"}
        First-order (6 parameters) or second-order (12 parameters, Lu & Cary 2000) warp.
    max_iterations : int
        Iteration limit per point; points that have not converged by then are NOT_CONVERGED.
    tolerance : float or "paper"
        Stop when the increment's norm (px at the subset's half-width, see module notes) is
        below this; ``"paper"`` selects the DISTRESS paper's criteria (change of the sum of
        the parameters < 0.5e-8 and change of ZNCC < 1e-8).
    chunk_points : int
        Points refined together in one chunk (bounds the memory: about
        ``chunk_points * subset_size**2 * 12`` bytes).
    """

    subset_size: int
    shape_function: str = "affine"  # the refinement's own; the pipeline's default "auto" starts from it
    max_iterations: int = CORRELATE.default("max_iterations")
    tolerance: float | str = DEFAULT_TOLERANCE
    chunk_points: int = DEFAULT_CHUNK_POINTS

    def __post_init__(self) -> None:
        if self.tolerance is None:
            object.__setattr__(self, "tolerance", DEFAULT_TOLERANCE)
        # the settings' checks (dicpipe.settings.CORRELATE), naming them as in Python
        if self.shape_function not in N_PARAMS:  # the refinement's own; the pipeline resolves "auto"
            msg = f"shape_function must be {' or '.join(N_PARAMS)}, not {self.shape_function!r}."
            raise ParameterError(msg)
        CORRELATE.check({name: getattr(self, name) for name in ("subset_size", "shape_function", "max_iterations",
                                                               "tolerance")}, style="name")
        chunk = self.chunk_points
        if isinstance(chunk, bool) or not isinstance(chunk, (int, np.integer)) or chunk < 1:
            msg = f"chunk_points must be a positive integer, got {chunk!r}."
            raise ParameterError(msg)

    @property
    def n_params(self) -> int:
        return N_PARAMS[self.shape_function]


@dataclass
class IcgnResult:
    """Per-point output of :func:`refine_points`.

    Attributes
    ----------
    params : ndarray of float64, shape (N, 6) or (N, 12)
        Warp parameters in the order of ``PARAM_NAMES`` (module notes); NaN where status
        is not OK.
    zncc : ndarray of float64, shape (N,)
        Zero-normalised cross-correlation (= 1 - ZNSSD / 2) of the reference subset and the
        deformed subset sampled at the last iteration's warp; NaN where status is not OK.
    iterations : ndarray of int, shape (N,)
        Gauss-Newton iterations made.
    status : ndarray of int8, shape (N,)
        :class:`dicpipe.fields.Status` codes: OK, NOT_CONVERGED, ILL_CONDITIONED,
        LEFT_IMAGE, NO_TEXTURE or NO_INITIAL_GUESS (non-finite initial guess).
    """

    params: np.ndarray
    zncc: np.ndarray
    iterations: np.ndarray
    status: np.ndarray


def _subset_offsets(subset_size: int) -> tuple[np.ndarray, np.ndarray]:
    half = subset_size // 2
    offsets = np.arange(-half, half + 1, dtype=np.float64)
    dy, dx = np.meshgrid(offsets, offsets, indexing="ij")
    return dx.ravel(), dy.ravel()


def _monomials(dx: np.ndarray, dy: np.ndarray, quadratic: bool) -> np.ndarray:
    """Rows of the warp basis: [dx, dy, 1] or [dx^2, dx dy, dy^2, dx, dy, 1]."""
    rows = [dx, dy, np.ones_like(dx)]
    if quadratic:
        rows = [dx * dx, dx * dy, dy * dy] + rows
    return np.stack(rows)


def _warp_matrices(params: np.ndarray, quadratic: bool) -> np.ndarray:
    """Warp matrices acting on the monomial vector (3x3 affine; 6x6 of Gao et al. 2015).

    Affine: ``[dx', dy', 1] = M [dx, dy, 1]``. Quadratic: ``M`` maps
    ``[dx^2, dx dy, dy^2, dx, dy, 1]`` to the same monomials of the warped offsets, keeping
    the terms up to second order (exact for the last three rows); the inverse-compositional
    update ``M <- M(p) M(dp)^-1`` is then exact at its fixed point dp = 0.
    """
    k = params.shape[0]
    u, v, ux, uy, vx, vy = (params[:, i] for i in range(6))
    a1, a2, b1, b2 = 1.0 + ux, uy, vx, 1.0 + vy
    if not quadratic:
        m = np.zeros((k, 3, 3))
        m[:, 0, 0], m[:, 0, 1], m[:, 0, 2] = a1, a2, u
        m[:, 1, 0], m[:, 1, 1], m[:, 1, 2] = b1, b2, v
        m[:, 2, 2] = 1.0
        return m
    uxx, uxy, uyy, vxx, vxy, vyy = (params[:, i] for i in range(6, 12))
    # dx' = u + a1 dx + a2 dy + A dx^2 + B dx dy + C dy^2 (A = uxx/2, B = uxy, C = uyy/2)
    qa, qb, qc = 0.5 * uxx, uxy, 0.5 * uyy
    ra, rb, rc = 0.5 * vxx, vxy, 0.5 * vyy
    m = np.zeros((k, 6, 6))
    # row dx'^2
    m[:, 0] = np.stack([a1 * a1 + 2 * u * qa, 2 * a1 * a2 + 2 * u * qb, a2 * a2 + 2 * u * qc,
                        2 * u * a1, 2 * u * a2, u * u], axis=1)  # fmt: skip
    # row dx' dy'
    m[:, 1] = np.stack([a1 * b1 + u * ra + v * qa, a1 * b2 + a2 * b1 + u * rb + v * qb,
                        a2 * b2 + u * rc + v * qc, u * b1 + v * a1, u * b2 + v * a2, u * v], axis=1)  # fmt: skip
    # row dy'^2
    m[:, 2] = np.stack([b1 * b1 + 2 * v * ra, 2 * b1 * b2 + 2 * v * rb, b2 * b2 + 2 * v * rc,
                        2 * v * b1, 2 * v * b2, v * v], axis=1)  # fmt: skip
    m[:, 3] = np.stack([qa, qb, qc, a1, a2, u], axis=1)
    m[:, 4] = np.stack([ra, rb, rc, b1, b2, v], axis=1)
    m[:, 5, 5] = 1.0
    return m


def _params_from_matrices(m: np.ndarray, quadratic: bool) -> np.ndarray:
    if not quadratic:
        return np.stack(
            [m[:, 0, 2], m[:, 1, 2], m[:, 0, 0] - 1.0, m[:, 0, 1], m[:, 1, 0], m[:, 1, 1] - 1.0], axis=1
        )
    r3, r4 = m[:, 3], m[:, 4]
    return np.stack(
        [r3[:, 5], r4[:, 5], r3[:, 3] - 1.0, r3[:, 4], r4[:, 3], r4[:, 4] - 1.0,
         2 * r3[:, 0], r3[:, 1], 2 * r3[:, 2], 2 * r4[:, 0], r4[:, 1], 2 * r4[:, 2]], axis=1,
    )  # fmt: skip


def _param_scales(half: float, quadratic: bool) -> np.ndarray:
    """Displacement (px) at the subset's half-width caused by a unit change of each parameter."""
    scales = [1.0, 1.0, half, half, half, half]
    if quadratic:
        scales += [0.5 * half**2, half**2, 0.5 * half**2] * 2
    return np.asarray(scales)


@dataclass(frozen=True, eq=False)
class PreparedReference:
    """A reference image with its B-spline gradients, for many :func:`refine_points` calls.

    Build it with :func:`prepare_reference`; a pipeline that refines the points in waves
    (seeded growth) then computes the gradients once instead of once per call.

    Attributes
    ----------
    image : ndarray of float32
    grad_x, grad_y : ndarray of float32
        :func:`dicpipe.correlate.interp.reference_gradients` of the whole image.
    grey_std : float
        Standard deviation of the image's grey levels (the NO_TEXTURE scale).
    """

    image: np.ndarray
    grad_x: np.ndarray
    grad_y: np.ndarray
    grey_std: float


def prepare_reference(reference: np.ndarray) -> PreparedReference:
    """Compute the reference image's gradients once (see :class:`PreparedReference`)."""
    ref = check_image_array(reference, "reference image", min_side=4)
    grad_x, grad_y = reference_gradients(np.asarray(ref, dtype=np.float64), order=5)
    image = np.ascontiguousarray(ref, dtype=np.float32)
    return PreparedReference(image, grad_x, grad_y, float(np.std(ref, dtype=np.float64)))


def _check_inputs(reference, deformed, x, y, initial, options):
    if not isinstance(options, IcgnOptions):
        msg = f"options must be an IcgnOptions, got {type(options).__name__}."
        raise ParameterError(msg)
    if not isinstance(deformed, Interpolant):
        msg = "deformed must be an Interpolant from dicpipe.correlate.interp.build_interpolant."
        raise ParameterError(msg)
    if isinstance(reference, PreparedReference):
        ref = reference.image
    else:
        ref = check_image_array(reference, "reference image")
    x = np.asarray(x, dtype=np.float64).ravel()
    y = np.asarray(y, dtype=np.float64).ravel()
    if x.shape != y.shape:
        msg = f"x and y must have the same length, got {x.size} and {y.size}."
        raise ParameterError(msg)
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))) or np.any(x != np.round(x)) or np.any(y != np.round(y)):
        msg = "the points of interest x, y must be integer pixel centres."
        raise ParameterError(msg)
    half = options.subset_size // 2
    height, width = ref.shape
    if x.size and (x.min() < half or y.min() < half or x.max() > width - 1 - half or y.max() > height - 1 - half):
        msg = (
            f"every {options.subset_size} x {options.subset_size} reference subset must lie inside the "
            f"{height} x {width} reference image; points must be at least {half} px from its border."
        )
        raise ParameterError(msg)
    n_params = options.n_params
    init = np.asarray(initial, dtype=np.float64)
    if init.ndim != 2 or init.shape[0] != x.size or init.shape[1] not in (6, n_params):
        msg = (
            f"initial must have shape ({x.size}, {n_params})"
            + (" or (N, 6)" if n_params == 12 else "")
            + f" for the {options.shape_function} shape function, got {init.shape}."
        )
        raise ParameterError(msg)
    if init.shape[1] < n_params:
        init = np.concatenate([init, np.zeros((init.shape[0], n_params - init.shape[1]))], axis=1)
    return ref, x, y, init


def refine_points(
    reference: np.ndarray | PreparedReference,
    deformed: Interpolant,
    x: np.ndarray,
    y: np.ndarray,
    initial: np.ndarray,
    options: IcgnOptions,
    *,
    progress: ProgressCallback | None = None,
) -> IcgnResult:
    """Refine subset warps to sub-pixel accuracy with inverse-compositional Gauss-Newton.

    Parameters
    ----------
    reference : ndarray, 2-D, or PreparedReference
        Reference image (grey levels), or the same with its gradients from
        :func:`prepare_reference` (saves recomputing them when called many times).
    deformed : Interpolant
        The deformed image, from :func:`dicpipe.correlate.interp.build_interpolant`.
    x, y : ndarray, shape (N,)
        Integer pixel centres of the points of interest; every subset must lie inside the
        reference image.
    initial : ndarray, shape (N, 6) or (N, 12)
        Initial warp parameters (module notes for the order); for the quadratic shape
        function an (N, 6) guess is extended with zero second derivatives.
    options : IcgnOptions
    progress : callable, optional
        ``progress(done, total)`` after each chunk of points.

    Returns
    -------
    IcgnResult

    Notes
    -----
    ZNSSD Gauss-Newton increment (Pan, Li & Tong 2013, eq. 14)::

        dp = -H^-1 sum_subset J^T [(f - f_mean) - (df / dg) (g - g_mean)]

    with ``J = grad f . dW/dp`` the steepest-descent images of the reference subset (its
    gradients from the derivative of the quintic B-spline,
    :func:`dicpipe.correlate.interp.reference_gradients`), ``H = sum J^T J``, ``f`` and
    ``g`` the reference and warped deformed subsets and ``df``, ``dg`` their root sums of
    squared deviations. ``H^-1`` and ``H^-1 J^T (f - f_mean)`` are computed once per point;
    an iteration samples the deformed subset (``cv2.remap``) and forms ``J^T (g - g_mean)``
    on the fly from the reference gradients and the subset offsets, in compiled loops
    (:mod:`dicpipe.correlate.icgn_kernels`) with float64 sums in a fixed order, so that the
    result of a point depends neither on ``chunk_points`` nor on the number of numba threads
    (``numba.get_num_threads()``). The warp is updated inverse-compositionally,
    ``W(p) <- W(p) o W(dp)^-1`` (3x3 matrices for the affine warp, the 6x6 matrices of Gao
    et al. 2015 for the quadratic one). Status codes: NO_TEXTURE (reference subset without
    grey-level variation), ILL_CONDITIONED (Hessian condition number above
    ``MAX_CONDITION``), LEFT_IMAGE (a warped subset sample outside the deformed image's
    pixels), NOT_CONVERGED (no convergence within ``max_iterations``; or, a cheap failure,
    a ZNCC still below ``EARLY_STOP_ZNCC`` at iteration ``EARLY_STOP_ITERATION`` or later).
    ``iterations`` counts the iterations made, the early-stopped ones included.

    With ``tolerance="paper"`` a point converges when the change of the sum of its
    parameters is below 0.5e-8 and the change of its ZNCC below 1e-8 (the DISTRESS paper's
    criteria), or when its increment is below ``PAPER_FLOOR_START`` px and has stopped
    shrinking: float32 sampling (positions and grey levels) cannot resolve increments much
    below 1e-5 px, so without this rule most points would run to ``max_iterations``.

    Examples
    --------
    >>> import numpy as np
    >>> from dicpipe.correlate.interp import build_interpolant
    >>> yy, xx = np.mgrid[0:64, 0:64].astype(float)
    >>> def pattern(x, y):
    ...     return np.sin(x / 3.1) * np.cos(y / 2.3) + np.sin((x + y) / 4.7)
    >>> ref = pattern(xx, yy).astype(np.float32)
    >>> deformed = build_interpolant(pattern(xx - 0.3, yy + 0.2), "bspline5")
    >>> out = refine_points(ref, deformed, np.array([32.0]), np.array([32.0]), np.zeros((1, 6)),
    ...                     IcgnOptions(subset_size=21))
    >>> np.round(out.params[0, :2], 3).tolist(), int(out.status[0])
    ([0.3, -0.2], 0)
    """
    return _refine_points(reference, deformed, x, y, initial, options, progress, _KernelContext)


def warm_up_kernels() -> None:
    """Load the compiled kernels (or compile them) by refining a tiny synthetic problem.

    Enough copies of one point for the kernels' parallel path (``PARALLEL_MIN_POINTS``),
    then two for their serial path, through :func:`refine_points` itself, so that exactly
    the signatures of a real refinement are loaded
    (:mod:`dicpipe.correlate.kernel_loader` runs it in the background).
    """
    side, subset = 48, 11
    yy, xx = np.mgrid[0:side, 0:side].astype(np.float64)
    reference = (np.sin(xx / 2.1) * np.cos(yy / 1.7) + np.sin((xx + yy) / 3.3)).astype(np.float32)
    deformed = build_interpolant(np.sin((xx - 0.3) / 2.1) * np.cos((yy + 0.2) / 1.7) + np.sin((xx + yy - 0.1) / 3.3))
    for count in (PARALLEL_MIN_POINTS, 2):
        x = np.full(count, side / 2)
        refine_points(reference, deformed, x, x.copy(), np.zeros((count, 6)), IcgnOptions(subset_size=subset))
    # --interpolation auto's trial step samples the exact septic spline (dicpipe.correlate.polish)
    septic_interpolant(reference, (8, 8, 40, 40)).sample_grid(np.full((2, 4), 20.5, np.float32),
                                                              np.full((2, 4), 20.5, np.float32))


def _refine_points_numpy(reference, deformed, x, y, initial, options, *, progress=None) -> IcgnResult:
    """The NumPy/BLAS implementation that the kernels replaced, kept only for the speed ratio.

    benchmarks/bench_icgn.py --section speed times it against :func:`refine_points` in the
    same run; its float32 BLAS sums make results depend on the chunk (not for production).
    """
    return _refine_points(reference, deformed, x, y, initial, options, progress, _Context)


def _refine_points(reference, deformed, x, y, initial, options, progress, context_type) -> IcgnResult:
    ref, x, y, init = _check_inputs(reference, deformed, x, y, initial, options)
    n_points = x.size
    n_params = options.n_params
    params = np.full((n_points, n_params), np.nan)
    zncc = np.full(n_points, np.nan)
    iterations = np.zeros(n_points, dtype=np.int64)
    status = np.full(n_points, int(Status.OK), dtype=np.int8)
    if n_points == 0:
        return IcgnResult(params, zncc, iterations, status)

    if isinstance(reference, PreparedReference):
        row0 = col0 = 0
        window32, grad_x, grad_y = reference.image, reference.grad_x, reference.grad_y
        global_std = reference.grey_std
    else:
        # Gradients and grey levels over the bounding box of the subsets (plus a margin that
        # makes the B-spline prefilter's boundary effect negligible: its influence decays as
        # 0.43^distance).
        half = options.subset_size // 2
        margin = 24
        height, width = ref.shape
        row0 = int(max(0, y.min() - half - margin))
        row1 = int(min(height, y.max() + half + margin + 1))
        col0 = int(max(0, x.min() - half - margin))
        col1 = int(min(width, x.max() + half + margin + 1))
        window = np.asarray(ref[row0:row1, col0:col1], dtype=np.float64)
        grad_x, grad_y = reference_gradients(window, order=5)
        window32 = window.astype(np.float32)
        global_std = float(np.std(ref, dtype=np.float64))

    finite = np.all(np.isfinite(init), axis=1)
    status[~finite] = Status.NO_INITIAL_GUESS
    todo = np.flatnonzero(finite)
    chunk = int(options.chunk_points)
    n_chunks = max(1, -(-todo.size // chunk))
    context = context_type(options, deformed, window32, grad_x, grad_y, row0, col0, global_std)
    skipped = n_points - todo.size
    for index in range(n_chunks):
        sel = todo[index * chunk : (index + 1) * chunk]
        if sel.size:
            p, c, it, st = context.refine_chunk(x[sel], y[sel], init[sel])
            params[sel], zncc[sel], iterations[sel], status[sel] = p, c, it, st
        if progress is not None:
            progress(skipped + min((index + 1) * chunk, todo.size), n_points)
    bad = status != Status.OK
    params[bad] = np.nan
    zncc[bad] = np.nan
    return IcgnResult(params, zncc, iterations, status)


# The NumPy path (kept for the benchmark's ratio). OpenBLAS runs a matrix product above
# about 1e6 multiply-adds on several threads, which on a loaded machine made the
# (points x terms) @ (terms x samples) product of the warp far slower (docs/performance.md).
# Products are therefore split into row blocks below that size, which stay single-threaded.
_BLAS_BLOCK = 600_000


def _product_in_blocks(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """``left @ right`` computed in row blocks small enough to stay single-threaded."""
    rows = max(1, _BLAS_BLOCK // max(1, right.shape[0] * right.shape[1]))
    if left.shape[0] <= rows:
        return left @ right
    out = np.empty((left.shape[0], right.shape[1]), dtype=np.result_type(left, right))
    for start in range(0, left.shape[0], rows):
        np.matmul(left[start : start + rows], right, out=out[start : start + rows])
    return out


class _Context:
    """The NumPy/BLAS path of :func:`_refine_points_numpy` (benchmark only): what every chunk shares."""

    def __init__(self, options, deformed, window, grad_x, grad_y, row0, col0, global_std):
        self.options = options
        self.deformed = deformed
        self.window, self.grad_x, self.grad_y = window, grad_x, grad_y
        self.row0, self.col0 = row0, col0
        self.global_std = global_std
        self.quadratic = options.shape_function == "quadratic"
        self.half = options.subset_size // 2
        dx, dy = _subset_offsets(options.subset_size)
        self.dx, self.dy = dx, dy
        self.n_samples = dx.size
        self.basis = _monomials(dx, dy, self.quadratic).astype(np.float32)  # (n_terms, n)
        self.scales = _param_scales(float(self.half), self.quadratic)
        # Normalised offsets for the scaled steepest-descent images.
        xn, yn = dx / self.half, dy / self.half
        if self.quadratic:
            sd_terms = [xn * xn, xn * yn, yn * yn]
        else:
            sd_terms = []
        self.sd_poly = np.stack([np.ones_like(xn), xn, yn] + sd_terms).astype(np.float32)  # (t, n)
        # Parameter -> (gradient component 0 = x / 1 = y, term of sd_poly), PARAM_NAMES order.
        component = [0, 1, 0, 0, 1, 1] + ([0, 0, 0, 1, 1, 1] if self.quadratic else [])
        term = [0, 0, 1, 2, 1, 2] + ([3, 4, 5, 3, 4, 5] if self.quadratic else [])
        n_terms = self.sd_poly.shape[0]
        pairs = [(i, j) for i in range(n_terms) for j in range(i, n_terms)]
        poly64 = np.stack([np.ones_like(xn), xn, yn] + sd_terms)
        products = np.stack([poly64[i] * poly64[j] for i, j in pairs]).astype(np.float32)
        self.term_products_t = np.ascontiguousarray(products.T)  # (n, n_products)
        pair_index = {pair: index for index, pair in enumerate(pairs)}
        n_params = len(component)
        self.hessian_pair = np.empty((n_params, n_params), dtype=np.int64)
        self.hessian_term = np.empty((n_params, n_params), dtype=np.int64)
        for a_ in range(n_params):
            for b_ in range(n_params):
                ca, cb = sorted((component[a_], component[b_]))
                self.hessian_pair[a_, b_] = ca + cb  # (x,x) 0, (x,y) 1, (y,y) 2
                self.hessian_term[a_, b_] = pair_index[tuple(sorted((term[a_], term[b_])))]
        shape = (options.subset_size, options.subset_size)
        self.windows = np.lib.stride_tricks.sliding_window_view(window, shape)
        self.windows_gx = np.lib.stride_tricks.sliding_window_view(grad_x, shape)
        self.windows_gy = np.lib.stride_tricks.sliding_window_view(grad_y, shape)
        # Subset corners suffice to bound an affine warp; a quadratic one is checked on all samples.
        corner = [0, options.subset_size - 1, self.n_samples - options.subset_size, self.n_samples - 1]
        self.corners = np.asarray(corner)
        tol = options.tolerance
        self.paper = isinstance(tol, str)
        self.tolerance = None if self.paper else float(tol)
        # Sample positions are built directly on the interpolant's grid (grid_transform).
        self.grid_scale, self.grid_offset = deformed.grid_transform
        self.x_range = tuple(v * self.grid_scale + self.grid_offset for v in deformed.x_range)
        self.y_range = tuple(v * self.grid_scale + self.grid_offset for v in deformed.y_range)

    def _precompute(self, x, y):
        """Reference subsets, ZNSSD normalisation, H^-1 J^T per point (Pan 2013)."""
        rows = (y - self.row0 - self.half).astype(np.int64)
        cols = (x - self.col0 - self.half).astype(np.int64)
        k = x.size
        # (k, size, size) windows gathered row by row from sliding-window views.
        f = self.windows[rows, cols].reshape(k, -1)
        gx = self.windows_gx[rows, cols].reshape(k, -1)
        gy = self.windows_gy[rows, cols].reshape(k, -1)
        f_mean = f.mean(axis=1, dtype=np.float64)
        fc = (f - f_mean[:, None].astype(np.float32)).astype(np.float32)
        f_norm = np.sqrt(np.einsum("kn,kn->k", fc, fc, dtype=np.float64))
        # Scaled steepest-descent images J, one row per parameter (the order of PARAM_NAMES),
        # each the derivative of the warped subset with respect to the parameter scaled to
        # px at the half-width: [gx, gy, gx xn, gx yn, gy xn, gy yn(, gx xn^2, gx xn yn,
        # gx yn^2, gy xn^2, gy xn yn, gy yn^2)] with xn, yn the offsets / half-width.
        poly = self.sd_poly  # rows: 1, xn, yn[, xn^2, xn yn, yn^2]
        n_params = self.options.n_params
        # One more row holds f - f_mean, so that the iteration's one batched product also
        # gives the cross term of the ZNCC.
        jac = np.empty((k, n_params + 1, self.n_samples), dtype=np.float32)
        jac[:, n_params] = fc
        jac[:, 0], jac[:, 1] = gx, gy
        np.multiply(gx, poly[1], out=jac[:, 2])
        np.multiply(gx, poly[2], out=jac[:, 3])
        np.multiply(gy, poly[1], out=jac[:, 4])
        np.multiply(gy, poly[2], out=jac[:, 5])
        if self.quadratic:
            for i, term in enumerate((3, 4, 5)):
                np.multiply(gx, poly[term], out=jac[:, 6 + i])
                np.multiply(gy, poly[term], out=jac[:, 9 + i])
        hessian = self._hessian(gx, gy)
        diag = np.sqrt(np.clip(np.einsum("kii->ki", hessian), 0.0, None))
        texture_floor = MIN_RELATIVE_TEXTURE * self.global_std * np.sqrt(self.n_samples)
        no_texture = (f_norm <= texture_floor) | np.any(diag <= 0.0, axis=1)
        safe_diag = np.where(diag > 0.0, diag, 1.0)
        # Condition number of the Hessian in px-scaled parameters (not of its Jacobi-scaled
        # form, which would hide a direction with tiny gradient energy).
        eig = np.linalg.eigvalsh(hessian)
        with np.errstate(divide="ignore", invalid="ignore"):
            condition = np.where(eig[:, 0] > 0.0, eig[:, -1] / eig[:, 0], np.inf)
        ill = (~no_texture) & ~(condition <= MAX_CONDITION)
        usable = ~(no_texture | ill)
        if not np.all(usable):
            jac, hessian, safe_diag = jac[usable], hessian[usable], safe_diag[usable]
            f_norm = f_norm[usable]
        # H^-1 J^T, inverted in Jacobi-scaled form (well posed), for the usable points only.
        jacobi = hessian / (safe_diag[:, :, None] * safe_diag[:, None, :])
        inverse = np.linalg.inv(jacobi) / (safe_diag[:, :, None] * safe_diag[:, None, :])
        # The constant part of the increment, -H^-1 J^T (f - f_mean), is computed once.
        jac_fc = np.matmul(jac[:, :n_params], jac[:, n_params, :, None]).astype(np.float64)
        constant = np.matmul(inverse, jac_fc)[:, :, 0]
        return f_norm, jac, inverse, constant, no_texture, ill, usable

    def _hessian(self, gx, gy):
        """``H = J J^T`` from moments: ``sum g_a g_b m`` for the monomials m of the term products.

        Each row of J is a gradient component times a term of ``sd_poly``, so every entry
        of H is one of ``[gx^2, gx gy, gy^2] @ products``: a (3 x n) @ (n x 6 or 15) product
        per point instead of (P x n) @ (n x P).
        """
        k = gx.shape[0]
        moments = np.empty((k, 3, self.n_samples), dtype=np.float32)
        np.multiply(gx, gx, out=moments[:, 0])
        np.multiply(gx, gy, out=moments[:, 1])
        np.multiply(gy, gy, out=moments[:, 2])
        # one small product per point (a point's result does not depend on its chunk)
        sums = np.matmul(moments, self.term_products_t).astype(np.float64)  # (k, 3, n_products)
        return sums[:, self.hessian_pair, self.hessian_term]

    def _maps(self, x, y, matrices):
        """Sample positions of the warped subset grid, one row per point (float32)."""
        rows = 3 if self.quadratic else 0
        # Offsets from the point (small numbers, precise in float32), then the point's
        # position, then the interpolant's grid transform. (Folding the position and the
        # transform into the product's constant term raised the float32 noise floor of the
        # increments, so that many more points failed to converge at a tight tolerance.)
        map_x = _product_in_blocks(matrices[:, rows + 0, :].astype(np.float32), self.basis)
        map_y = _product_in_blocks(matrices[:, rows + 1, :].astype(np.float32), self.basis)
        map_x += x.astype(np.float32)[:, None]
        map_y += y.astype(np.float32)[:, None]
        if self.grid_scale != 1.0 or self.grid_offset != 0.0:
            scale, offset = np.float32(self.grid_scale), np.float32(self.grid_offset)
            map_x *= scale
            map_x += offset
            map_y *= scale
            map_y += offset
        return map_x, map_y

    def _inside(self, map_x, map_y):
        if self.quadratic:
            mx, my = map_x, map_y
        else:
            mx, my = map_x[:, self.corners], map_y[:, self.corners]
        x_lo, x_hi = self.x_range
        y_lo, y_hi = self.y_range
        return (
            (mx.min(axis=1) >= x_lo) & (mx.max(axis=1) <= x_hi) & (my.min(axis=1) >= y_lo) & (my.max(axis=1) <= y_hi)
        )

    def refine_chunk(self, x, y, init):
        options = self.options
        quadratic = self.quadratic
        k = x.size
        out_status = np.full(k, int(Status.OK), dtype=np.int8)
        out_iter = np.zeros(k, dtype=np.int64)
        out_zncc = np.full(k, np.nan)
        f_norm, jac, inverse, constant, no_texture, ill, usable = self._precompute(x, y)
        out_status[no_texture] = Status.NO_TEXTURE
        out_status[ill] = Status.ILL_CONDITIONED
        with np.errstate(over="ignore", invalid="ignore"):
            matrices = _warp_matrices(init, quadratic)
        active = np.flatnonzero(usable)
        # Working copies restricted to the active set, compacted whenever points finish.
        work = _Active(active, x, y, f_norm, jac, inverse, constant)
        previous_zncc = np.full(k, np.nan)
        previous_norm = np.full(k, np.inf)
        inv_scales = 1.0 / self.scales
        for iteration in range(1, options.max_iterations + 1):
            if work.size == 0:
                break
            idx = work.index
            with np.errstate(over="ignore", invalid="ignore"):
                # an absurd guess or a diverging warp overflows float32 here: LEFT_IMAGE below
                map_x, map_y = self._maps(work.x, work.y, matrices[idx])
            inside = self._inside(map_x, map_y)
            if not np.all(inside):
                left = idx[~inside]
                out_status[left] = Status.LEFT_IMAGE
                out_iter[left] = iteration - 1
                work.drop(inside)
                if work.size == 0:
                    break
                idx = work.index
                map_x, map_y = map_x[inside], map_y[inside]
            g = self.deformed.sample_grid(map_x, map_y)
            g -= (np.add.reduce(g, axis=1) / np.float32(g.shape[1]))[:, None]
            g_norm = np.sqrt(np.matmul(g[:, None, :], g[:, :, None])[:, 0, 0].astype(np.float64))
            # [J^T (g - g_mean), (f - f_mean) . (g - g_mean)] in one batched product
            products = np.matmul(work.jac, g[:, :, None]).astype(np.float64)
            cross = products[:, -1, 0]
            failed = g_norm <= 0.0
            g_norm_safe = np.where(failed, 1.0, g_norm)
            correlation = cross / (work.f_norm * g_norm_safe)
            projected = np.matmul(work.inverse, products[:, :-1])[:, :, 0]
            scaled_step = -work.constant + (work.f_norm / g_norm_safe)[:, None] * projected
            step = scaled_step * inv_scales  # parameter increments (unscaled)
            # inverse-compositional update: M <- M(p) M(dp)^-1; an increment that is not
            # finite or whose warp cannot be inverted (a fold) means divergence
            with np.errstate(over="ignore", invalid="ignore"):
                inverse_step, invertible = _invert_warps(_warp_matrices(step, quadratic))
                failed |= ~invertible
                good = np.flatnonzero(invertible)
                matrices[idx[good]] = np.matmul(matrices[idx[good]], inverse_step[good])
            out_iter[idx] = iteration
            out_zncc[idx] = correlation
            step_norm = np.sqrt(np.einsum("kp,kp->k", scaled_step, scaled_step))
            if self.paper:
                step_sum = step.sum(axis=1)
                done = (np.abs(step_sum) < PAPER_PARAMETER_CHANGE) & (
                    np.abs(correlation - previous_zncc[idx]) < PAPER_CORRELATION_CHANGE
                )
                done |= (step_norm < PAPER_FLOOR_START) & (step_norm > PAPER_STALL_RATIO * previous_norm[idx])
                previous_zncc[idx] = correlation
                previous_norm[idx] = step_norm
            else:
                done = step_norm < self.tolerance
            done &= ~failed
            out_status[idx[failed]] = Status.NOT_CONVERGED
            finished = done | failed
            if np.any(finished):
                work.drop(~finished)
        # points still active after the last iteration did not converge
        if work.size:
            out_status[work.index] = Status.NOT_CONVERGED
        with np.errstate(over="ignore", invalid="ignore"):
            params = _params_from_matrices(matrices, quadratic)
        return params, out_zncc, out_iter, out_status


def _invert_warps(matrices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Batched inverse of warp matrices, and which of them were finite and invertible."""
    if matrices.shape[1:] == (3, 3):
        return _invert_affine(matrices)
    finite = np.all(np.isfinite(matrices), axis=(1, 2))
    det = np.zeros(matrices.shape[0])
    det[finite] = np.linalg.det(matrices[finite])
    ok = finite & (np.abs(det) > 1e-6)
    inverse = np.full_like(matrices, np.nan)
    if np.any(ok):
        inverse[ok] = np.linalg.inv(matrices[ok])
    return inverse, ok


def _invert_affine(matrices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form inverse of affine warps ``[[a, b, c], [d, e, f], [0, 0, 1]]``.

    ``[[e, -b, b f - c e], [-d, a, c d - a f]] / (a e - b d)``: elementwise, instead of a
    LAPACK call per matrix; the same determinant rule as the general path.
    """
    a, b, c = matrices[:, 0, 0], matrices[:, 0, 1], matrices[:, 0, 2]
    d, e, f = matrices[:, 1, 0], matrices[:, 1, 1], matrices[:, 1, 2]
    det = a * e - b * d
    ok = np.isfinite(det) & np.isfinite(c) & np.isfinite(f) & (np.abs(det) > 1e-6)
    safe = np.where(ok, det, 1.0)
    inverse = np.zeros_like(matrices)
    inverse[:, 0, 0], inverse[:, 0, 1], inverse[:, 0, 2] = e / safe, -b / safe, (b * f - c * e) / safe
    inverse[:, 1, 0], inverse[:, 1, 1], inverse[:, 1, 2] = -d / safe, a / safe, (c * d - a * f) / safe
    inverse[:, 2, 2] = 1.0
    inverse[~ok] = np.nan
    return inverse, ok


class _Active:
    """The still-iterating points of a chunk; their arrays are compacted whenever points finish."""

    def __init__(self, index, x, y, f_norm, jac, inverse, constant):
        # x, y are the chunk's; the other arrays hold the rows of the points in ``index``.
        self.index = index
        self.x, self.y = x[index], y[index]
        self.f_norm = f_norm
        self.jac, self.inverse, self.constant = jac, inverse, constant

    @property
    def size(self) -> int:
        return int(self.index.size)

    def drop(self, keep: np.ndarray) -> None:
        """Keep only the points where ``keep`` is True (one copy per change of the set)."""
        if np.all(keep):
            return
        self.index = self.index[keep]
        self.x, self.y = self.x[keep], self.y[keep]
        self.f_norm = self.f_norm[keep]
        self.jac, self.inverse, self.constant = self.jac[keep], self.inverse[keep], self.constant[keep]


class _KernelContext:
    """The compiled path (dicpipe.correlate.icgn_kernels): what every chunk shares."""

    def __init__(self, options, deformed, window, grad_x, grad_y, row0, col0, global_std):
        from dicpipe.correlate import kernel_loader

        kernel_loader.wait_for_kernels()  # numba's omp/workqueue layers take one calling thread at a time
        from dicpipe.correlate import icgn_kernels  # numba: loaded only when a refinement runs

        threads.apply_numba_budget()  # numba's thread count is per thread: the loader set only its own

        self.kernels = icgn_kernels
        self.options = options
        self.deformed = deformed
        self.window = np.ascontiguousarray(window, dtype=np.float32)
        self.grad_x = np.ascontiguousarray(grad_x, dtype=np.float32)
        self.grad_y = np.ascontiguousarray(grad_y, dtype=np.float32)
        self.row0, self.col0 = row0, col0
        self.quadratic = options.shape_function == "quadratic"
        self.size = int(options.subset_size)
        self.half = self.size // 2
        self.n_samples = self.size * self.size
        # subset offsets divided by the half-width (xn, yn of the steepest-descent images)
        self.normalised = np.arange(-self.half, self.half + 1, dtype=np.float64) / self.half
        self.inv_scales = 1.0 / _param_scales(float(self.half), self.quadratic)
        self.texture_floor = MIN_RELATIVE_TEXTURE * global_std * np.sqrt(self.n_samples)
        tol = options.tolerance
        self.paper = isinstance(tol, str)
        self.tolerance = 0.0 if self.paper else float(tol)
        self.grid_scale, self.grid_offset = (float(v) for v in deformed.grid_transform)
        self.x_range = tuple(v * self.grid_scale + self.grid_offset for v in deformed.x_range)
        self.y_range = tuple(v * self.grid_scale + self.grid_offset for v in deformed.y_range)

    def _precompute(self, x, y):
        k, n_params = x.size, self.options.n_params
        rows = (y - self.row0 - self.half).astype(np.int64)
        cols = (x - self.col0 - self.half).astype(np.int64)
        f_mean, f_norm = np.zeros(k), np.zeros(k)
        inverse, constant = np.zeros((k, n_params, n_params)), np.zeros((k, n_params))
        code = np.zeros(k, dtype=np.int8)
        self.kernels.precompute(self.window, self.grad_x, self.grad_y, rows, cols, self.normalised, n_params,
                                self.texture_floor, MAX_CONDITION, f_mean, f_norm, inverse, constant, code)
        return rows, cols, f_mean, f_norm, inverse, constant, code

    def refine_chunk(self, x, y, init):
        kernels, options = self.kernels, self.options
        k = x.size
        status = np.full(k, int(Status.OK), dtype=np.int8)
        iterations = np.zeros(k, dtype=np.int64)
        zncc = np.full(k, np.nan)
        rows, cols, f_mean, f_norm, inverse, constant, code = self._precompute(x, y)
        status[code == kernels.TEXTURELESS] = Status.NO_TEXTURE
        status[code == kernels.ILL] = Status.ILL_CONDITIONED
        with np.errstate(over="ignore", invalid="ignore"):
            matrices = np.ascontiguousarray(_warp_matrices(init, self.quadratic))
        active = np.flatnonzero(code == kernels.USABLE)
        previous_zncc = np.full(k, np.nan)
        previous_norm = np.full(k, np.inf)
        map_x = np.empty((active.size, self.n_samples), dtype=np.float32)
        map_y = np.empty_like(map_x)
        inside = np.empty(active.size, dtype=np.bool_)
        outcome = np.empty(active.size, dtype=np.int8)
        (x_lo, x_hi), (y_lo, y_hi) = self.x_range, self.y_range
        for iteration in range(1, options.max_iterations + 1):
            m = active.size
            if m == 0:
                break
            # few points: the calling thread alone (handing work to a pool thread that a loaded
            # machine has descheduled can cost more than the work); the same per-point code
            parallel = m >= PARALLEL_MIN_POINTS
            positions = kernels.warp_positions if parallel else kernels.warp_positions_serial
            update = kernels.gauss_newton_update if parallel else kernels.gauss_newton_update_serial
            positions(active, x, y, matrices, self.size, self.grid_scale, self.grid_offset,
                      x_lo, x_hi, y_lo, y_hi, map_x[:m], map_y[:m], inside[:m])
            g = np.ascontiguousarray(self.deformed.sample_grid(map_x[:m], map_y[:m]), dtype=np.float32)
            update(
                active, inside[:m], g, self.window, self.grad_x, self.grad_y, rows, cols, self.normalised, f_mean, f_norm,
                inverse, constant, self.inv_scales, matrices, zncc, previous_zncc, previous_norm, iteration,
                self.paper, self.tolerance, PAPER_PARAMETER_CHANGE, PAPER_CORRELATION_CHANGE,
                PAPER_FLOOR_START, PAPER_STALL_RATIO, EARLY_STOP_ITERATION, EARLY_STOP_ZNCC, outcome[:m])
            result = outcome[:m]
            iterations[active] = iteration
            left = active[result == kernels.LEFT]
            iterations[left] = iteration - 1
            status[left] = Status.LEFT_IMAGE
            status[active[(result == kernels.DIVERGED) | (result == kernels.STOPPED)]] = Status.NOT_CONVERGED
            active = active[result == kernels.RUNNING]
        # points still active after the last iteration did not converge
        status[active] = Status.NOT_CONVERGED
        with np.errstate(over="ignore", invalid="ignore"):
            params = _params_from_matrices(matrices, self.quadratic)
        return params, zncc, iterations, status
