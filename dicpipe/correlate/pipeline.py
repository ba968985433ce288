"""The correlate pipeline: grid, checks, initial guesses, Basic or Extended DIC.

:func:`correlate_pair` takes two images as arrays and returns a
:class:`~dicpipe.fields.DisplacementField`. It is a short driver: the checks live in
:mod:`dicpipe.correlate.grid`, the point solvers in :mod:`dicpipe.correlate.solvers`, the
initial-guess strategies in :mod:`dicpipe.correlate.guesses` (one module each, one
interface), the curvature correction in :mod:`dicpipe.correlate.curvature` and the result's
arrays and meta in :mod:`dicpipe.correlate.assemble`. Stages:

1. the grid of points of interest in the ROI (:mod:`dicpipe.correlate.grid`), with the
   points whose subset leaves the ROI, lies outside the mask or has no texture flagged;
2. an optional Gaussian prefilter of both images (points whose subset reaches the pixels
   it computed from reflected ones, within its radius of the image edge, are flagged);
   then a background, texture at the image's noise level that matches nowhere in the
   deformed image, is flagged NO_TEXTURE and reported once
   (:func:`~dicpipe.correlate.grid.find_background`);
3. Basic DIC (:mod:`dicpipe.correlate.zncc`): integer ZNCC search around zero within the
   search radius and a quadratic peak fit;
4. if that search fails (peak on the window's edge or ZNCC below the threshold) for more
   than ``fallback_fraction`` of the points, the displacement is larger than the search
   window: the guesses of an ``initial_field`` (a sequence's previous solution) that pass a
   cheap check at the new image, or else a global seed search, and reliability-guided
   propagation replace it (:mod:`dicpipe.correlate.seeds`);
5. Extended DIC: inverse-compositional Gauss-Newton refinement
   (:mod:`dicpipe.correlate.icgn`) from the Basic DIC displacement (gradients zero);
6. points that failed are tried once more from their solved neighbours (propagation);
   if most points are still unsolved, one affine map from matched features is tried at
   the unsolved ones whose guess from it passes the same check;
7. optionally (``curvature_correction``), the affine shape function's model error on a
   curved field, estimated from the measured gradients, is subtracted from u and v
   (:mod:`dicpipe.correlate.curvature`).

The texture rule: a point is ``NO_TEXTURE`` when its reference subset's grey-level
standard deviation is at most ``texture_threshold`` times the reference image's
dynamic range in the ROI (99.5th minus 0.5th percentile of the grey levels).

References
----------
D. J. Chen et al., Applied Optics 32 (1993) 1839, doi:10.1364/AO.32.001839 (Basic DIC).
B. Pan, K. Li, W. Tong, Exp. Mech. 53 (2013) 1277, doi:10.1007/s11340-012-9663-5 (IC-GN).
B. Pan, Applied Optics 48 (2009) 1535, doi:10.1364/AO.48.001535 (reliability-guided DIC).
"""

from __future__ import annotations

import time
from typing import Callable, Sequence

import numpy as np

from dicpipe.correlate.assemble import assemble_field
from dicpipe.correlate.autochoice import resolve_prefilter
from dicpipe.correlate.grid import (PointChecks, background_warning, check_points, find_background, flag_background,
                                    make_grid, prefilter_images, prefilter_radius)
from dicpipe.correlate.guesses import features, initial_field as initial_field_guess, search, seeded
from dicpipe.correlate.guesses.state import GuessState, Progress, empty_work
from dicpipe.correlate.kernel_loader import start_loading_kernels, wait_for_kernels
from dicpipe.correlate.options import CorrelateOptions  # declared from dicpipe.settings; re-exported here
from dicpipe.correlate.solvers import BasicSolver, ExtendedSolver
from dicpipe.errors import ParameterError
from dicpipe.fields import DisplacementField, Status
from dicpipe.io.images import check_image_array

# re-exported: the background check and the prefilter's radius are part of this module's interface
__all__ = ["CorrelateOptions", "background_warning", "check_image", "correlate_pair", "find_background",
           "prefilter_radius"]

def check_image(name: str, image: np.ndarray) -> np.ndarray:
    """The image as a C-contiguous float32 array, after :func:`~dicpipe.io.images.check_image_array`."""
    return np.ascontiguousarray(check_image_array(image, f"{name} image"), dtype=np.float32)


def _check_inputs(reference, deformed, mask) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """The two images as float32 and the mask as an array; one sentence when they do not fit."""
    reference = check_image("reference", reference)
    deformed = check_image("deformed", deformed)
    if reference.shape != deformed.shape:
        msg = (f"The images differ in size: reference {reference.shape[1]} x {reference.shape[0]} px, "
               f"deformed {deformed.shape[1]} x {deformed.shape[0]} px; they must be the same.")
        raise ParameterError(msg)
    if mask is not None:
        mask = np.asarray(mask)
        if mask.shape != reference.shape:
            msg = (f"The mask is {mask.shape[1] if mask.ndim > 1 else '?'} x {mask.shape[0]} px but the images "
                   f"are {reference.shape[1]} x {reference.shape[0]} px; they must be the same size.")
            raise ParameterError(msg)
        if not np.any(mask):
            msg = "The mask is empty (no non-zero pixel), so there is nothing to measure."
            raise ParameterError(msg)
    return reference, deformed, mask


def prepare_guess_state(reference: np.ndarray, deformed: np.ndarray, options: CorrelateOptions | None = None, *,
                        mask: np.ndarray | None = None, progress: Callable[[int, int], None] | None = None,
                        refiner: Callable | None = None) -> tuple[GuessState, PointChecks, dict]:
    """Everything before the initial guesses: checks, grid, prefilter, point checks, solver.

    Returns the :class:`~dicpipe.correlate.guesses.state.GuessState` (the candidates with
    status OK and no parameters yet, NaN), the point checks and ``meta["background"]``.
    Arguments as for :func:`correlate_pair`.
    """
    options = CorrelateOptions() if options is None else options
    reference, deformed, mask = _check_inputs(reference, deformed, mask)
    resolved = options.resolved()
    if options.method == "extended":
        # OpenCV deferred (icgn imports it): the CLI's usage errors, which import the pipeline, load none
        from dicpipe.correlate.icgn import warm_up_kernels

        start_loading_kernels(warm_up_kernels)  # in the background while the images are prepared and searched
    timings: dict[str, float] = {}
    grid = make_grid(reference.shape, subset_size=options.subset_size, step=options.step, roi=options.roi)
    status = np.where(grid.inside, int(Status.OK), int(Status.SUBSET_OUTSIDE_IMAGE)).astype(np.int8)
    tick = time.perf_counter()
    x0, y0, x1, y1 = grid.roi
    prefilter = resolve_prefilter(options.prefilter_sigma, reference[y0:y1, x0:x1])  # a number, or "auto" decided
    if prefilter["sigma"] > 0 and options.method == "extended" and options.shape_function == "auto":
        # the curvature test's noise bound needs the noise before the filter (autochoice.refine_curved_points)
        from dicpipe.correlate.zncc import image_noise_sigma

        prefilter["image_noise_sigma"] = float(np.sqrt(0.5 * (image_noise_sigma(reference) ** 2
                                                              + image_noise_sigma(deformed) ** 2)))
    reference, deformed, border = prefilter_images(reference, deformed, prefilter["sigma"], grid, status)
    timings["prefilter"], tick = time.perf_counter() - tick, time.perf_counter()
    checks = check_points(reference, grid, status, mask=mask, subset_size=options.subset_size,
                          min_mask_fraction=options.min_mask_fraction, texture_threshold=options.texture_threshold)
    timings["checks"], tick = time.perf_counter() - tick, time.perf_counter()
    background = flag_background(reference, deformed, grid, status, checks, subset_size=options.subset_size,
                                 zncc_threshold=options.zncc_threshold)
    timings["background"] = time.perf_counter() - tick
    candidates = status == Status.OK
    if options.method == "extended":
        solver = ExtendedSolver(reference, deformed, grid.x.ravel(), grid.y.ravel(), border=border, roi=grid.roi,
                                options=options, resolved=resolved, timings=timings, refiner=refiner)
    else:
        solver = BasicSolver(reference, deformed, grid.x.ravel(), grid.y.ravel(), border=border, options=options)
    state = GuessState(reference=reference, deformed=deformed, border=border, grid=grid, candidates=candidates,
                       texture=checks.texture, options=options, resolved=resolved, solver=solver, mask=mask,
                       progress=Progress(progress, int(np.count_nonzero(candidates)), 2), status=status,
                       work=empty_work(len(background["probes"])), timings=timings)
    state.info["prefilter"] = prefilter
    return state, checks, background


def _start(state: GuessState, initial_field) -> str:
    """Run the first initial-guess strategy that holds; its name (``meta["initial_guess_strategy"]``).

    With ``initial_field`` and ``initial_guess`` auto or search, the pair's own search
    comes first: where it holds, its sub-pixel guesses are closer than a previous image's
    solution (which would only add iterations); the fields stand in for the global seed
    search where it fails (a motion beyond the search radius).
    """
    requested = state.options.initial_guess
    searchable = requested in ("auto", "search")
    if initial_field is not None:
        if searchable and search.start(state, force=requested == "search"):
            state.info["initial_field"] = initial_field_guess.unused_info(state)
            return "search"
        if initial_field_guess.start(state, initial_field):
            return "initial_field"
    elif searchable and search.start(state, force=requested == "search"):
        return "search"
    if requested == "features":
        features.start(state)
        return "features"
    seeded.start(state)
    return "seeded"


def correlate_pair(reference: np.ndarray, deformed: np.ndarray, options: CorrelateOptions | None = None,
                   *, mask: np.ndarray | None = None,
                   initial_field: DisplacementField | Sequence[DisplacementField] | None = None,
                   progress: Callable[[int, int], None] | None = None,
                   refiner: Callable | None = None) -> DisplacementField:
    """Measure the displacement field between two images (Basic or Extended DIC).

    Parameters
    ----------
    reference, deformed : ndarray, shape (H, W)
        Grayscale images (any real dtype; used as float32), same shape.
    options : CorrelateOptions, optional
        Defaults: Extended DIC, subset 31 px, step 5 px, whole image.
    mask : ndarray, shape (H, W), optional
        Non-zero where the specimen is to be measured.
    initial_field : DisplacementField or sequence of them, optional
        An initial guess (e.g. the previous image's solution in a sequence), on any regular
        grid, interpolated bilinearly at the points. With ``initial_guess`` "auto" or
        "search" it is used only if the search around zero fails, in place of the global
        seed search; each guess is checked cheaply first, the next field tried where the
        previous one's guess was rejected, and the image is measured exactly as without it
        when too few guesses hold (:mod:`dicpipe.correlate.guesses.initial_field`).
    progress : callable, optional
        ``progress(done, total)``, called as the work advances.
    refiner : callable, optional
        Extended DIC: ``refiner(reference, deformed, interpolation, border)``, called once
        with the (prefiltered) float32 images, returns a function with the signature of
        :func:`~dicpipe.correlate.icgn.refine_points` used in its place, e.g. one that
        refines the points in chunks on a cluster (:mod:`dicpipe.cluster`). Since each
        point's refinement is independent of the others, the result is the same.

    Returns
    -------
    DisplacementField
        Grid-shaped ``x, y, u, v, valid, status, zncc, iterations`` (and the gradients
        for Extended DIC); NaN values where ``status`` is not OK. ``meta`` holds the
        resolved options, versions, timings, counts per status, the guess strategy and
        its record, ``background`` (:func:`~dicpipe.correlate.grid.find_background`) and ``work``, the work really
        done (:func:`dicpipe.correlate.guesses.state.empty_work`).

    Raises
    ------
    ParameterError
        For images of different shapes, non-finite pixels, bad options, an empty mask,
        or when no point can be measured at all (e.g. a textureless region).

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> import cv2
    >>> base = cv2.GaussianBlur(rng.random((140, 140)).astype(np.float32), (0, 0), 2)
    >>> reference, deformed = base[10:130, 10:130], base[8:128, 11:131]
    >>> field = correlate_pair(reference, deformed, CorrelateOptions(method="basic", step=20))
    >>> round(float(np.nanmedian(field.u)), 2), round(float(np.nanmedian(field.v)), 2)
    (-1.0, 2.0)
    """
    started = time.perf_counter()
    state, checks, background = prepare_guess_state(reference, deformed, options, mask=mask, progress=progress,
                                                    refiner=refiner)
    strategy = _start(state, initial_field)
    state.waves += state.propagate_from_solved()
    if strategy == "seeded":
        seeded.grow(state)
        unsolved = np.count_nonzero(state.solved()) < (1.0 - features.FEATURES_FALLBACK_FRACTION) * state.n_candidates
        if state.options.initial_guess == "auto" and unsolved and features.fill(state):
            strategy = "features"
    state.progress.finish()
    field = assemble_field(state, strategy=strategy, checks=checks, background=background, started=started)
    # a run that refined nothing has not waited for the background kernel loader: it ends here,
    # not in the middle of the next command (or of the interpreter's exit)
    wait_for_kernels()
    return field
