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
from dataclasses import asdict, dataclass
from typing import Callable, Literal, Sequence

import numpy as np

from dicpipe.choices import (DEFAULT_INTERPOLATION, DEFAULT_SEARCH_RADIUS, DEFAULT_STEP, DEFAULT_SUBSET_SIZE,
                             DEFAULT_TOLERANCE, DEFAULT_ZNCC_THRESHOLD, INITIAL_GUESSES, INTERPOLATIONS, METHODS,
                             SHAPE_FUNCTIONS)
from dicpipe.correlate.assemble import assemble_field
from dicpipe.correlate.grid import (PointChecks, background_warning, check_points, find_background, flag_background,
                                    make_grid, prefilter_images, prefilter_radius)
from dicpipe.correlate.guesses import features, initial_field as initial_field_guess, search, seeded
from dicpipe.correlate.guesses.state import GuessState, Progress, empty_work
from dicpipe.correlate.solvers import BasicSolver, ExtendedSolver
from dicpipe.correlate.zncc import SEARCH_METHODS
from dicpipe.errors import ParameterError
from dicpipe.fields import DisplacementField, Status
from dicpipe.io.images import check_image_array

# re-exported: the background check and the prefilter's radius are part of this module's interface
__all__ = ["CorrelateOptions", "background_warning", "check_image", "correlate_pair", "find_background",
           "prefilter_radius"]

DEFAULT_TEXTURE_THRESHOLD = 0.01
DEFAULT_MIN_MASK_FRACTION = 0.9
DEFAULT_FALLBACK_FRACTION = 0.1
DEFAULT_LOCAL_SEARCH_RADIUS = 3


def _default_interpolation() -> str:
    return DEFAULT_INTERPOLATION


def _default_tolerance() -> float:
    return DEFAULT_TOLERANCE


@dataclass(frozen=True)
class CorrelateOptions:
    """Options of :func:`correlate_pair` (the ``dicpipe correlate`` options, same names).

    Attributes
    ----------
    method : {"basic", "extended"}
        Basic DIC (integer search + quadratic peak fit) or Extended DIC (IC-GN refinement).
    subset_size : int
        Odd side of the square subset, px.
    step : int
        Distance between points of interest, px.
    roi : tuple of int or None
        ``(x0, y0, x1, y1)``, inclusive-exclusive pixel bounds; None for the whole image.
    search_radius : int
        Integer search window ``-R..R`` px around zero (Basic DIC, initial guesses).
    interpolation : str or None
        Interpolant of the deformed image for Extended DIC (None: the default of
        :mod:`dicpipe.correlate.interp`).
    prefilter_sigma : float
        Standard deviation (px) of a Gaussian applied to both images; 0 = none.
    max_iterations : int
        IC-GN iteration limit.
    tolerance : float, "paper" or None
        IC-GN convergence tolerance (None: the default of :mod:`dicpipe.correlate.icgn`).
    shape_function : {"affine", "quadratic"}
        Subset shape function of Extended DIC.
    seed_point : tuple of float or None
        ``(x, y)`` of the seed for propagation; None chooses one near the ROI centre.
    zncc_threshold : float
        Points whose ZNCC is below it are ``LOW_CORRELATION``.
    initial_guess : {"auto", "search", "seeded", "features"}
        "search": Basic DIC around zero; "seeded": global seed + propagation; "features":
        one affine map from matched ORB keypoints (:mod:`dicpipe.correlate.features`) for
        every point, then propagation into the points it misses; "auto": search, falling
        back to seeded when it fails at more than ``fallback_fraction``, and to features
        when the seeded path leaves more than half of the points unsolved (the result with
        more valid points is kept).
    search_method : {"auto", "box", "template"}
        How the integer search is computed (same numbers; see :mod:`zncc`).
    texture_threshold : float
        NO_TEXTURE below this fraction of the image's dynamic range (subset std).
    min_mask_fraction : float
        With a mask: the fraction of a subset's pixels that must be in the mask.
    fallback_fraction : float
        See ``initial_guess``.
    local_search_radius : int
        Search radius (px) around a neighbour's displacement during propagation (Basic DIC).
    search_stride : int or None
        Extended DIC: the integer search runs at every ``search_stride``-th grid point in x
        and y; the other points start IC-GN from the nearest searched point's displacement.
        None: 3 (1 when fewer than 50 points would be searched). Basic DIC searches every point.
    propagation_layers : int or None
        Rings of grid points solved per propagation wave (:func:`seeds.propagate`); None: 3
        for Extended DIC (guesses carried with the gradients), 1 for Basic DIC.
    seed_zncc_threshold : float or None
        The ZNCC a seed must reach after Basic or Extended DIC to start propagation (at
        least ``zncc_threshold``); None: ``SEED_MIN_ZNCC`` = 0.9. Lower it with
        ``zncc_threshold`` for images that correlate less, e.g. particle images (PIV).
    curvature_correction : bool
        Extended DIC with the affine shape function: subtract the shape function's model
        error on a curved field, ``1/2 (u_xx + u_yy) (S^2 - 1) / 12`` (Schreier & Sutton
        2002), with the second derivatives fitted to the measured gradients
        (:mod:`dicpipe.correlate.curvature`). Pays on smooth fields in images with little
        noise and no aliasing (with a prefilter on unblurred synthetic images).
    curvature_window : int or None
        Width (px) of the square window of grid points the second derivatives are fitted
        over; None: three subsets (:func:`dicpipe.correlate.curvature.default_window`).
    """

    method: Literal["basic", "extended"] = "extended"
    subset_size: int = DEFAULT_SUBSET_SIZE
    step: int = DEFAULT_STEP
    roi: tuple[int, int, int, int] | None = None
    search_radius: int = DEFAULT_SEARCH_RADIUS
    interpolation: str | None = None
    prefilter_sigma: float = 0.0
    max_iterations: int = 40
    tolerance: float | str | None = None
    shape_function: Literal["affine", "quadratic"] = "affine"
    seed_point: tuple[float, float] | None = None
    zncc_threshold: float = DEFAULT_ZNCC_THRESHOLD
    initial_guess: Literal["auto", "search", "seeded", "features"] = "auto"
    search_method: Literal["auto", "box", "template"] = "auto"
    texture_threshold: float = DEFAULT_TEXTURE_THRESHOLD
    min_mask_fraction: float = DEFAULT_MIN_MASK_FRACTION
    fallback_fraction: float = DEFAULT_FALLBACK_FRACTION
    local_search_radius: int = DEFAULT_LOCAL_SEARCH_RADIUS
    search_stride: int | None = None
    propagation_layers: int | None = None
    seed_zncc_threshold: float | None = None
    curvature_correction: bool = False
    curvature_window: int | None = None

    def __post_init__(self) -> None:
        def choice(name: str, value, allowed) -> None:
            if value not in allowed:
                flag = name.replace("_", "-")
                msg = f"--{flag} must be one of {', '.join(allowed)}, not {value!r}."
                raise ParameterError(msg)

        def whole(name: str, value, minimum: int) -> None:
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
                flag = name.replace("_", "-")
                msg = f"--{flag} must be a whole number >= {minimum}, not {value!r}."
                raise ParameterError(msg)

        def number(name: str, value, low: float, high: float, *, low_open: bool = False) -> None:
            flag = name.replace("_", "-")
            ok = isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool)
            ok = ok and np.isfinite(value) and (value > low if low_open else value >= low) and value <= high
            if not ok:
                side = "(" if low_open else "["
                msg = f"--{flag} must be a number in {side}{low}, {high}], not {value!r}."
                raise ParameterError(msg)

        choice("method", self.method, METHODS)
        choice("shape_function", self.shape_function, SHAPE_FUNCTIONS)
        choice("initial_guess", self.initial_guess, INITIAL_GUESSES)
        choice("search_method", self.search_method, SEARCH_METHODS)
        whole("step", self.step, 1)
        whole("search_radius", self.search_radius, 1)
        whole("max_iterations", self.max_iterations, 1)
        if self.max_iterations > 10_000:
            msg = f"--max-iterations must be at most 10000 (iterations are stored as int16), not {self.max_iterations}."
            raise ParameterError(msg)
        whole("local_search_radius", self.local_search_radius, 1)
        if self.search_stride is not None:
            whole("search_stride", self.search_stride, 1)
        if self.propagation_layers is not None:
            whole("propagation_layers", self.propagation_layers, 1)
        number("prefilter_sigma", self.prefilter_sigma, 0.0, 100.0)
        number("zncc_threshold", self.zncc_threshold, -1.0, 1.0)
        number("texture_threshold", self.texture_threshold, 0.0, 1.0)
        number("min_mask_fraction", self.min_mask_fraction, 0.0, 1.0, low_open=True)
        number("fallback_fraction", self.fallback_fraction, 0.0, 1.0)
        if self.seed_zncc_threshold is not None:
            number("seed_zncc_threshold", self.seed_zncc_threshold, -1.0, 1.0)
        if self.tolerance is not None and self.tolerance != "paper":
            number("tolerance", self.tolerance, 0.0, 1.0, low_open=True)
        if self.curvature_window is not None:
            whole("curvature_window", self.curvature_window, 1)
        if self.curvature_correction and (self.method != "extended" or self.shape_function != "affine"):
            msg = ("--curvature-correction corrects the affine shape function of Extended DIC (it needs the "
                   "measured gradients); it does not apply to "
                   + ("--method basic." if self.method != "extended" else "--shape-function quadratic, "
                      "which has no such model error."))
            raise ParameterError(msg)
        if self.interpolation is not None:
            choice("interpolation", self.interpolation, INTERPOLATIONS)
        if self.seed_point is not None:
            values = tuple(self.seed_point)
            if len(values) != 2 or not all(np.isfinite(float(v)) for v in values):
                msg = f"--seed-point must be two numbers X,Y, not {self.seed_point!r}."
                raise ParameterError(msg)

    def resolved(self) -> dict:
        """The options with the defaults of other modules filled in (for ``meta``)."""
        values = asdict(self)
        if values["interpolation"] is None:
            values["interpolation"] = _default_interpolation()
        if values["tolerance"] is None:
            values["tolerance"] = _default_tolerance()
        if values["curvature_correction"] and values["curvature_window"] is None:
            from dicpipe.correlate.curvature import default_window

            values["curvature_window"] = default_window(self.subset_size)
        for key in ("roi", "seed_point"):
            if values[key] is not None:
                values[key] = list(values[key])
        return values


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
                        mask: np.ndarray | None = None, progress: Callable[[int, int], None] | None = None
                        ) -> tuple[GuessState, PointChecks, dict]:
    """Everything before the initial guesses: checks, grid, prefilter, point checks, solver.

    Returns the :class:`~dicpipe.correlate.guesses.state.GuessState` (the candidates with
    status OK and no parameters yet, NaN), the point checks and ``meta["background"]``.
    Arguments as for :func:`correlate_pair`.
    """
    options = CorrelateOptions() if options is None else options
    reference, deformed, mask = _check_inputs(reference, deformed, mask)
    resolved = options.resolved()
    timings: dict[str, float] = {}
    grid = make_grid(reference.shape, subset_size=options.subset_size, step=options.step, roi=options.roi)
    status = np.where(grid.inside, int(Status.OK), int(Status.SUBSET_OUTSIDE_IMAGE)).astype(np.int8)
    tick = time.perf_counter()
    reference, deformed, border = prefilter_images(reference, deformed, options.prefilter_sigma, grid, status)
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
                                options=options, resolved=resolved, timings=timings)
    else:
        solver = BasicSolver(reference, deformed, grid.x.ravel(), grid.y.ravel(), border=border, options=options)
    state = GuessState(reference=reference, deformed=deformed, border=border, grid=grid, candidates=candidates,
                       texture=checks.texture, options=options, resolved=resolved, solver=solver, mask=mask,
                       progress=Progress(progress, int(np.count_nonzero(candidates)), 2), status=status,
                       work=empty_work(len(background["probes"])), timings=timings)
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
                   progress: Callable[[int, int], None] | None = None) -> DisplacementField:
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
    state, checks, background = prepare_guess_state(reference, deformed, options, mask=mask, progress=progress)
    strategy = _start(state, initial_field)
    state.waves += state.propagate_from_solved()
    if strategy == "seeded":
        seeded.grow(state)
        unsolved = np.count_nonzero(state.solved()) < (1.0 - features.FEATURES_FALLBACK_FRACTION) * state.n_candidates
        if state.options.initial_guess == "auto" and unsolved and features.fill(state):
            strategy = "features"
    state.progress.finish()
    return assemble_field(state, strategy=strategy, checks=checks, background=background, started=started)
