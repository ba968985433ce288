"""``--interpolation auto``: the up-sampled grid while Gauss-Newton iterates, the exact septic spline last.

Gauss-Newton iterates on the quintic B-spline sampled on a grid 6 times finer than the
pixels and read bilinearly (``bspline5-up6``, :mod:`dicpipe.correlate.interp`): fast, and
at most about 2e-4 px of bias. On noise-free, well-sampled images that bias is all the
error, and the quintic spline itself stops at 4-8e-5 px (docs/defaults.md, "The
interpolant"). The septic B-spline, evaluated exactly (``bspline7``), reaches 0.7-1.0e-5
px on the same pairs, but its sampling costs 4-6 times the grid's.

:func:`polish_with_exact_spline` therefore samples, at ``SAMPLE_POINTS`` valid points near
the centre of the valid ones, the warped subsets of the grid's solution with the exact
septic spline instead of the grid (one iteration of :func:`dicpipe.correlate.icgn.refine_points`
that always stops: its ZNCC is that of the sampled subset), and compares the two misfit
floors (:func:`dicpipe.correlate.autochoice.misfit_floor`, the median of ``(1 - ZNCC)``
times the subset's grey-level variance). Where image noise or aliasing sets the floor, the
exact spline leaves it nearly as it was (a factor 0.96-3.4 on every noisy, camera or aliased
image measured); where the grid's linear step sets it, the floor falls 66-114 times (the
noise-free analytic pairs). Only when it falls at least ``MIN_FLOOR_RATIO`` times are the
valid points refined again from their solution with the exact spline (all but those whose
warped subset comes within ``EDGE_DISTANCE`` px of the image's edge, where the spline's
mirror boundary sets the error): one iteration mostly, since the grid's solution is already
within its 2e-4 px of the exact one (the step is below the convergence tolerance). The
septic spline's coefficients are computed for the whole image only then; for the sample,
over the window its subsets reach.

References
----------
M. Unser, "Splines: a perfect fit for signal and image processing", IEEE Signal Processing
Magazine 16(6), 22-38, 1999. doi:10.1109/79.799930 (the B-spline transform and its poles)

H. W. Schreier, J. R. Braasch and M. A. Sutton, "Systematic errors in digital image
correlation caused by intensity interpolation", Optical Engineering 39(11), 2915-2921,
2000. doi:10.1117/1.1314593 (the interpolant's bias, and higher-order splines against it)
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from dicpipe.fields import Status

# Points of the trial step, the valid points nearest the centre of the valid ones.
SAMPLE_POINTS = 256
# The exact spline is used when it lowers the trial points' misfit floor at least this many times
# (measured: 0.96-3.4 on noisy, camera and aliased images, 66-114 on noise-free analytic pairs;
# docs/defaults.md).
MIN_FLOOR_RATIO = 10.0
EXACT_INTERPOLATION = "bspline7"
# Points whose warped subset comes closer than this to the edge of the deformed image's domain keep
# the grid: there the mirror boundary of the spline's coefficients (decaying as 0.535^distance for
# the septic spline, 0.43^distance for the quintic one) sets the error. Measured on a noise-free
# 300 px translation: subsets 0-2 px from the edge 3.3e-3 px (grid) against 3.5e-3 (septic),
# 4-6 px 1.47e-4 against 1.45e-4, 8-12 px 1.36e-4 against 1.0e-5.
EDGE_DISTANCE = 6.0


def _quadratic_points(params: np.ndarray) -> np.ndarray:
    """Which flat points carry a quadratic warp (12 parameters, finite second derivatives)."""
    if params.shape[-1] < 12:
        return np.zeros(params.shape[0], dtype=bool)
    return np.isfinite(params[:, 6])


def refine_again(prepared_reference, interpolant, x: np.ndarray, y: np.ndarray, params: np.ndarray,
                 icgn_options) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Refine points from their solution (flat ``params``, 6 or 12 columns) with ``interpolant``.

    Each point keeps its shape function: quadratic where its second derivatives are finite.
    Returns ``(params, zncc, status, iterations)`` with the columns of ``params``.
    """
    from dicpipe.correlate.icgn import refine_points

    out = np.full_like(params, np.nan)
    zncc = np.full(x.size, np.nan)
    status = np.full(x.size, int(Status.NOT_CONVERGED), dtype=np.int8)
    iterations = np.zeros(x.size, dtype=np.int64)
    quadratic = _quadratic_points(params)
    for shape, chosen in (("affine", ~quadratic), ("quadratic", quadratic)):
        index = np.flatnonzero(chosen)
        if not index.size:
            continue
        width = 12 if shape == "quadratic" else 6
        result = refine_points(prepared_reference, interpolant, x[index], y[index], params[index, :width],
                               replace(icgn_options, shape_function=shape))
        out[index, :width] = result.params
        zncc[index], status[index] = result.zncc, result.status
        iterations[index] = result.iterations
    return out, zncc, status, iterations


def _central_sample(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Indices of the ``SAMPLE_POINTS`` points nearest the centre of ``x, y`` (ties in index order)."""
    distance = (x - np.mean(x)) ** 2 + (y - np.mean(y)) ** 2
    return np.sort(np.argsort(distance, kind="stable")[:SAMPLE_POINTS])


def _far_from_edges(x: np.ndarray, y: np.ndarray, params: np.ndarray, subset_size: int, shape: tuple[int, int],
                    border: int) -> np.ndarray:
    """Which points' warped subsets (affine part) stay ``EDGE_DISTANCE`` px inside the domain's edges."""
    half = subset_size // 2
    reach_x = half * (1.0 + np.abs(params[:, 2]) + np.abs(params[:, 3]))
    reach_y = half * (1.0 + np.abs(params[:, 4]) + np.abs(params[:, 5]))
    centre_x, centre_y = x + params[:, 0], y + params[:, 1]
    margin = border - 0.5 + EDGE_DISTANCE  # from the pixel centres 0 and n - 1
    high_x, high_y = shape[1] - 1 - margin, shape[0] - 1 - margin
    return ((centre_x - reach_x >= margin) & (centre_x + reach_x <= high_x) & (centre_y - reach_y >= margin)
            & (centre_y + reach_y <= high_y))


def _reach_window(x: np.ndarray, y: np.ndarray, params: np.ndarray, subset_size: int,
                  shape: tuple[int, int]) -> tuple[int, int, int, int]:
    """The image window (x0, y0, x1, y1) that the points' warped subsets reach, with the septic margin."""
    from dicpipe.correlate.interp import SEPTIC_WINDOW_MARGIN

    half = subset_size // 2
    stretch = 1.0 + float(np.max(np.abs(params[:, 2:6]))) * 2.0
    reach = int(np.ceil(half * stretch)) + SEPTIC_WINDOW_MARGIN + 4
    centre_x, centre_y = x + params[:, 0], y + params[:, 1]
    x0, y0 = int(np.floor(centre_x.min())) - reach, int(np.floor(centre_y.min())) - reach
    x1, y1 = int(np.ceil(centre_x.max())) + reach + 1, int(np.ceil(centre_y.max())) + reach + 1
    return (x0, y0, min(shape[1], x1), min(shape[0], y1))


def polish_with_exact_spline(prepared_reference, reference: np.ndarray, deformed: np.ndarray,
                             grid_x: np.ndarray, grid_y: np.ndarray, params: np.ndarray, zncc: np.ndarray,
                             status: np.ndarray, iterations: np.ndarray, *, icgn_options, zncc_threshold: float,
                             border: int, grid: str) -> dict:
    """``--interpolation auto``'s last step: the exact septic spline where the grid's error sets the misfit.

    Parameters
    ----------
    prepared_reference : PreparedReference or ndarray
        What :func:`dicpipe.correlate.icgn.refine_points` takes as the reference.
    reference, deformed : ndarray, 2-D
        The (prefiltered) images the grid solution was measured on.
    grid_x, grid_y, params, zncc, status, iterations : ndarray
        The grid solution (``params`` grid-shaped, 6 or 12 parameters per point).
    icgn_options : IcgnOptions
    zncc_threshold : float
        A polished point below it keeps the grid's solution.
    border : int
        The prefilter's border (pixels of the deformed image that are not measurements).
    grid : str
        The interpolation the solution was measured with (``interp.AUTO_GRID``, or
        ``interp.AUTO_LARGE`` for a large image), for the record.

    Returns
    -------
    dict
        ``params``, ``zncc``, ``iterations`` (grid-shaped; the trial's and the polish's
        iterations added) and ``info`` for ``meta["interpolant"]``.
    """
    from dicpipe.correlate.autochoice import misfit_floor, subset_variance
    from dicpipe.correlate.interp import septic_interpolant

    flat_params = params.reshape(-1, params.shape[-1])
    params, zncc, iterations = params.copy(), zncc.copy(), iterations.copy()
    out_params, out_zncc, out_iterations = (a.reshape(-1, a.shape[-1]) if a.ndim == 3 else a.ravel()
                                            for a in (params, zncc, iterations))
    index = np.flatnonzero(status.ravel() == Status.OK)
    info = {"setting": "auto", "grid": grid, "exact": EXACT_INTERPOLATION, "polished": False,
            "n_sampled": 0, "min_floor_ratio": MIN_FLOOR_RATIO}
    if not index.size:
        info["reason"] = f"{grid}: no valid point to test the exact spline on."
        return {"params": params, "zncc": zncc, "iterations": iterations, "info": info}
    x, y = grid_x.ravel()[index], grid_y.ravel()[index]
    sample = _central_sample(x, y)
    window = _reach_window(x[sample], y[sample], flat_params[index[sample]], icgn_options.subset_size, deformed.shape)
    trial_interpolant = septic_interpolant(deformed, window).without_border(border)
    # one iteration that always stops: its ZNCC is that of the subset sampled at the grid's solution
    trial = refine_again(prepared_reference, trial_interpolant, x[sample], y[sample], flat_params[index[sample]],
                         replace(icgn_options, max_iterations=1, tolerance=1.0))
    grid_zncc = zncc.ravel()[index[sample]]
    trial_zncc = np.where(trial[2] == Status.OK, trial[1], grid_zncc)
    size = icgn_options.subset_size
    variance = subset_variance(reference, x[sample], y[sample], subset_size=size, crop=True)
    floor_grid = misfit_floor(reference, x[sample], y[sample], grid_zncc, subset_size=size, variance=variance)
    floor_exact = misfit_floor(reference, x[sample], y[sample], trial_zncc, subset_size=size, variance=variance)
    polish = floor_grid > MIN_FLOOR_RATIO * floor_exact
    info.update(n_sampled=int(sample.size), misfit_floor_grid=floor_grid, misfit_floor_exact=floor_exact,
                floor_ratio=floor_grid / floor_exact if floor_exact > 0 else (np.inf if floor_grid > 0 else 1.0))
    out_iterations[index[sample]] += trial[3].astype(out_iterations.dtype)
    if not polish:
        info["reason"] = (f"{grid}: at {sample.size} central points, their subsets sampled at its solution with the "
                          f"exact septic spline instead have a misfit floor of {floor_exact:.3g} against "
                          f"{floor_grid:.3g}, less than {MIN_FLOOR_RATIO:g} times lower: noise or the images' "
                          f"sampling, not the interpolant, set the error.")
        return {"params": params, "zncc": zncc, "iterations": iterations, "info": info}
    chosen = np.flatnonzero(_far_from_edges(x, y, flat_params[index], icgn_options.subset_size, deformed.shape,
                                            border))
    exact = septic_interpolant(deformed).without_border(border)
    result = refine_again(prepared_reference, exact, x[chosen], y[chosen], flat_params[index[chosen]], icgn_options)
    out_iterations[index[chosen]] += result[3].astype(out_iterations.dtype)
    good = (result[2] == Status.OK) & (result[1] >= zncc_threshold)
    targets = index[chosen[good]]
    out_params[targets, :result[0].shape[1]] = result[0][good]
    out_zncc[targets] = result[1][good]
    n_polished = int(np.count_nonzero(good))
    n_edge = index.size - chosen.size
    n_failed = index.size - n_edge - n_polished
    info.update(polished=True, n_polished=n_polished, n_near_edge_kept_grid=n_edge, n_failed_kept_grid=n_failed,
                edge_distance_px=EDGE_DISTANCE,
                reason=(f"{grid}, then Gauss-Newton from its solution with the exact septic spline: at "
                        f"{sample.size} central points, sampling the subsets with it instead lowers the misfit floor "
                        f"from {floor_grid:.3g} to {floor_exact:.3g} (at least {MIN_FLOOR_RATIO:g} times), so the "
                        f"interpolant, not noise, set the error. Taken at {n_polished} of {index.size} valid points; "
                        f"{n_edge} whose warped subset comes within {EDGE_DISTANCE:g} px of the image's edge and "
                        f"{n_failed} whose step failed keep the solution of {grid}."))
    return {"params": params, "zncc": zncc, "iterations": iterations, "info": info}
