"""The result of :func:`dicpipe.correlate.pipeline.correlate_pair`: arrays, meta and warnings.

:func:`assemble_field` turns the solution of a
:class:`~dicpipe.correlate.guesses.state.GuessState` into a
:class:`~dicpipe.fields.DisplacementField` (NaN wherever ``status`` is not OK), with the
optional curvature correction (:func:`dicpipe.correlate.curvature.correct_measured_field`)
and the run's ``meta``.
"""

from __future__ import annotations

import time
import warnings

import numpy as np

from dicpipe import __version__
from dicpipe.correlate.grid import PointChecks, background_warning
from dicpipe.correlate.guesses.state import GuessState
from dicpipe.fields import GRADIENT_NAMES, SECOND_DERIVATIVE_NAMES, DisplacementField, Status


def versions() -> dict[str, str]:
    """The versions of dicpipe and the numerical libraries it ran with."""
    import cv2  # OpenCV and SciPy deferred: the CLI's --help and usage errors load no numerical library
    import scipy

    return {"dicpipe": __version__, "numpy": np.__version__, "opencv": cv2.__version__, "scipy": scipy.__version__}


def _warn_background(state: GuessState, info: dict, valid: np.ndarray) -> None:
    """The flagged background's warning, with the box around the measured points."""
    kept = valid if valid.any() else state.candidates
    half, x, y = state.grid.half, state.grid.x, state.grid.y
    info["measured_box"] = [int(x[kept].min() - half), int(y[kept].min() - half),
                            int(x[kept].max() + half + 1), int(y[kept].max() + half + 1)]
    warnings.warn(background_warning(info), stacklevel=4)


def _warn_nothing_measured(state: GuessState) -> None:
    status, candidates = state.status, state.candidates
    worst = max(((int(np.count_nonzero(status[candidates] == code)), Status(code).name)
                 for code in np.unique(status[candidates])), default=(0, "none"))
    tries = (state.info["seed"] or {}).get("tries", [])
    best_seed = max((entry["zncc"] for entry in tries if entry.get("zncc") is not None), default=None)
    hint = ""
    if best_seed is not None:
        hint = (f"; the best seed's whole-image peak reached ZNCC {best_seed:.2f} against "
                f"--zncc-threshold {state.options.zncc_threshold:g} (images that correlate less, such as "
                f"particle images, need lower --zncc-threshold and --seed-zncc-threshold)")
    warnings.warn(f"No point could be measured; most of the {state.n_candidates} measurable points are "
                  f"{worst[1]} (are the images of the same specimen?){hint}.", stacklevel=4)


def _count_iterations(state: GuessState, iterations: np.ndarray) -> None:
    """A later stage's per-point ``iterations`` (earlier ones included) into ``state``, the added ones into ``work``.

    (``work["point_solves"]`` counts the guess strategies' solves only.)
    """
    iterations = np.asarray(iterations).astype(state.iterations.dtype)
    state.work["iterations"] += int(np.sum(iterations, dtype=np.int64) - np.sum(state.iterations, dtype=np.int64))
    state.iterations = iterations


def _choose_shape_per_point(state: GuessState, valid: np.ndarray) -> dict:
    """``--shape-function auto``: the quadratic subset where the affine solution is curved (in ``state``).

    :func:`dicpipe.correlate.autochoice.refine_curved_points` refines those points again;
    ``state.params`` then has 12 parameters per point, the second derivatives NaN at the
    points left affine (the choice per point), and ``state.info["shape_function"]`` says why.
    """
    from dicpipe.correlate.autochoice import refine_curved_points  # SciPy deferred, as for the curvature below

    tick = time.perf_counter()
    solver = state.solver
    prefilter = state.info.get("prefilter") or {"sigma": 0.0}
    chosen = refine_curved_points(solver.source, state.reference, state.deformed, solver.interpolant, state.grid.x,
                                  state.grid.y, state.params, state.zncc, state.status, state.iterations,
                                  icgn_options=solver.icgn_options, zncc_threshold=state.options.zncc_threshold,
                                  noise_sigma=prefilter.get("image_noise_sigma"), prefilter_sigma=prefilter["sigma"])
    state.params, state.zncc = chosen["params"], chosen["zncc"]
    _count_iterations(state, chosen["iterations"])
    state.info["shape_function"] = chosen["info"]
    state.timings["shape_function"] = time.perf_counter() - tick
    return chosen


def _correct_affine_points(state: GuessState, chosen: dict, u: np.ndarray, v: np.ndarray, extras: dict):
    """``--shape-function auto``: the affine points' model error subtracted where significant (u, v, info)."""
    from dicpipe.correlate.autochoice import correct_significant_model_error

    tick = time.perf_counter()
    corrected = correct_significant_model_error(
        state.solver.source, state.reference, state.grid.x, state.grid.y, state.params, state.zncc,
        chosen["textured"], chosen["predicted_std"], subset_size=state.options.subset_size,
        floor=chosen["info"]["misfit_floor"])
    error_u, error_v = corrected["error_u"], corrected["error_v"]
    extras["model_error_u"], extras["model_error_v"] = error_u, error_v  # the choice per point: finite where corrected
    u, v = u - np.nan_to_num(error_u), v - np.nan_to_num(error_v)
    state.timings["curvature_correction"] = time.perf_counter() - tick
    return u, v, corrected["info"]


def _polish_interpolation(state: GuessState) -> None:
    """``--interpolation auto``: a last step with the exact septic spline where the grid limits (in ``state``).

    :func:`dicpipe.correlate.polish.polish_with_exact_spline` decides on a sample of points;
    ``state.info["interpolant"]`` says what it measured and why.
    """
    from dicpipe.correlate.polish import polish_with_exact_spline

    tick = time.perf_counter()
    solver = state.solver
    polished = polish_with_exact_spline(solver.source, state.reference, state.deformed, state.grid.x, state.grid.y,
                                        state.params, state.zncc, state.status, state.iterations,
                                        icgn_options=solver.icgn_options, zncc_threshold=state.options.zncc_threshold,
                                        border=state.border, grid=solver.interpolant.method)
    state.params, state.zncc = polished["params"], polished["zncc"]
    _count_iterations(state, polished["iterations"])
    state.info["interpolant"] = polished["info"]
    state.timings["interpolation"] = time.perf_counter() - tick


def _fields(state: GuessState, valid: np.ndarray, curvature_window: int | None):
    """u, v, the gradients, the extras and ``meta["curvature_correction"]``."""
    chosen = None
    if state.extended and state.options.shape_function == "auto" and valid.any():
        if state.options.curvature_correction:
            state.info["shape_function"] = {
                "setting": "auto", "n_quadratic": 0, "n_affine": int(np.count_nonzero(valid)),
                "reason": "--curvature-correction corrects the affine subset's model error at every point instead "
                          "of choosing the quadratic subset at some: affine everywhere."}
        else:
            chosen = _choose_shape_per_point(state, valid)
    if state.extended and state.options.interpolation == "auto" and valid.any():
        _polish_interpolation(state)
    params = state.params
    u = np.where(valid, params[:, :, 0], np.nan)
    v = np.where(valid, params[:, :, 1], np.nan)
    gradients = None
    extras: dict[str, np.ndarray] = {}
    if state.extended:
        gradients = {name: np.where(valid, params[:, :, 2 + k], np.nan) for k, name in enumerate(GRADIENT_NAMES)}
        if params.shape[-1] == 12:  # quadratic, or auto (NaN at its affine points)
            extras = {name: np.where(valid, params[:, :, 6 + k], np.nan)
                      for k, name in enumerate(SECOND_DERIVATIVE_NAMES)}
    if chosen is not None:
        u, v, info = _correct_affine_points(state, chosen, u, v, extras)
        return u, v, gradients, extras, info
    if not (state.options.curvature_correction and valid.any()):
        return u, v, gradients, extras, None
    # SciPy deferred: the CLI's --help and usage errors, which import the pipeline, load no numerical library
    from dicpipe.correlate.curvature import correct_measured_field

    tick = time.perf_counter()
    corrected = correct_measured_field(state.grid.x, state.grid.y, valid, u, v, gradients,
                                       state.solver.reference_gradients(), subset_size=state.options.subset_size,
                                       window=curvature_window)
    extras["model_error_u"], extras["model_error_v"] = corrected.model_error_u, corrected.model_error_v
    state.timings["curvature_correction"] = time.perf_counter() - tick
    if corrected.warning:
        warnings.warn(corrected.warning, stacklevel=4)
    return corrected.u, corrected.v, gradients, extras, corrected.info


def assemble_field(state: GuessState, *, strategy: str, checks: PointChecks, background: dict,
                   started: float) -> DisplacementField:
    """The :class:`~dicpipe.fields.DisplacementField` of a finished correlation, with its ``meta``.

    Warns (once each) about a flagged background, about no point measured at all and about
    a curvature correction that left most points uncorrected.
    """
    grid, status, iterations, timings = state.grid, state.status, state.iterations, state.timings
    resolved = state.resolved
    valid = status == Status.OK
    if background["n_flagged"]:
        _warn_background(state, background, valid)
    if not valid.any():
        _warn_nothing_measured(state)
    u, v, gradients, extras, curvature_info = _fields(state, valid, resolved["curvature_window"])
    iterations = state.iterations  # a per-point shape-function choice adds the quadratic's iterations
    zncc = np.where(np.isfinite(state.zncc), state.zncc, np.nan)
    total = time.perf_counter() - started
    timings["total"] = total
    timings["per_point"] = total / state.n_candidates
    meta = {
        "method": state.options.method,
        "options": resolved,
        "image_shape": [int(state.reference.shape[0]), int(state.reference.shape[1])],
        "grid_shape": [int(n) for n in grid.shape],
        "roi": list(grid.roi),
        "n_points": int(status.size),
        "n_measurable": state.n_candidates,
        "n_valid": int(np.count_nonzero(valid)),
        "status_counts": {Status(code).name: int(np.count_nonzero(status == code)) for code in Status},
        "initial_guess_strategy": strategy,
        "search": state.info["search"],
        "seed": state.info["seed"],
        "initial_field": state.info["initial_field"],
        "features": state.info["features"],
        "propagation_waves": state.waves,
        "mean_iterations": float(np.mean(iterations[valid])) if state.extended and valid.any() else 0.0,
        "work": state.work,
        "background": background,
        "texture_floor": checks.texture_floor,
        "dynamic_range": checks.dynamic_range,
        "mask": state.mask is not None,
        "curvature_correction": curvature_info,
        "prefilter": state.info.get("prefilter"),
        "shape_function": state.info.get("shape_function"),
        "interpolant": state.info.get("interpolant"),
        "versions": versions(),
        "timings": timings,
    }
    return DisplacementField(x=grid.x.astype(np.float64), y=grid.y.astype(np.float64), u=u, v=v, valid=valid,
                             status=status, zncc=zncc, iterations=iterations, gradients=gradients, meta=meta,
                             extras=extras)
