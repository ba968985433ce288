"""The correlate pipeline: grid, checks, initial guesses, Basic or Extended DIC.

:func:`correlate_pair` takes two images as arrays and returns a
:class:`~dicpipe.fields.DisplacementField`. Stages:

1. the grid of points of interest in the ROI (:mod:`dicpipe.correlate.grid`), with the
   points whose subset leaves the ROI, lies outside the mask or has no texture flagged;
2. an optional Gaussian prefilter of both images (points whose subset reaches the pixels
   it computed from reflected ones, within its radius of the image edge, are flagged);
   then a background, texture at the image's noise level that matches nowhere in the
   deformed image, is flagged NO_TEXTURE and reported once (:func:`find_background`);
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
import warnings
from dataclasses import asdict, dataclass
from typing import Callable, Literal, Sequence

import numpy as np

from dicpipe.choices import (DEFAULT_INTERPOLATION, DEFAULT_SEARCH_RADIUS, DEFAULT_STEP, DEFAULT_SUBSET_SIZE,
                             DEFAULT_TOLERANCE, DEFAULT_ZNCC_THRESHOLD, INITIAL_GUESSES, INTERPOLATIONS, METHODS,
                             SHAPE_FUNCTIONS)
from dicpipe.correlate.grid import make_grid, mask_fraction
from dicpipe.correlate.seeds import choose_seed_candidates, global_seed, propagate
from dicpipe.correlate.zncc import (SEARCH_METHODS, basic_dic, image_noise_sigma, noise_texture_bound, subset_std,
                                   warp_zncc)
from dicpipe.errors import ParameterError
from dicpipe.fields import GRADIENT_NAMES, SECOND_DERIVATIVE_NAMES, DisplacementField, Status
from dicpipe.io.images import check_image_array

DEFAULT_TEXTURE_THRESHOLD = 0.01
DEFAULT_MIN_MASK_FRACTION = 0.9
DEFAULT_FALLBACK_FRACTION = 0.1
DEFAULT_LOCAL_SEARCH_RADIUS = 3
# Extended DIC searches every 3rd point in x and y for its initial guesses (benchmarks/bench_correlate.py).
DEFAULT_EXTENDED_SEARCH_STRIDE = 3
_MIN_SPARSE_POINTS = 50
_SEED_TRIES = 5
# A seed's whole-image integer peak must pass --zncc-threshold and its own ZNCC after Basic or
# Extended DIC must reach this: unrelated speckle images reach 0.87 (integer) and 0.98 (IC-GN,
# subset 21, a degenerate warp) at single points (bench_correlate --section threshold).
SEED_MIN_ZNCC = 0.9
# The seed's whole-image search uses a window of this many subsets' side (at least the
# subset): a 21 px subset of the paper's binary speckles matches many places (bench_correlate
# --section seeded); and its peak must exceed every other place by this much.
SEED_WINDOW_FACTOR = 3
SEED_MIN_PEAK_GAP = 0.1
# Seeding rounds: after the first propagation, seed again among the points never reached
# while more than this fraction of the measurable points is unreached.
SEED_ROUNDS = 4
# A seed is kept when at least this many points are solved from it (or all that remain).
SEED_MIN_CONFIRMED = 3
RESEED_MIN_FRACTION = 0.05
# An initial field (the previous image's solution) is kept when at least this fraction of
# the points it gives a guess for are solved from it; otherwise the normal strategy runs.
INITIAL_FIELD_MIN_FRACTION = 0.5
# An initial guess (the previous image's solution, the features' affine map) is refined only
# where the deformed image sampled at it correlates with the reference subset at least this
# well (and at least --zncc-threshold): within about half a pixel of the solution on fine
# speckle, where refining it costs no more iterations than refining the integer search's
# guess (docs/failures.md). The check samples every 2nd pixel of the subset.
GUESS_CONFIRM_ZNCC = 0.95
GUESS_CHECK_STEP = 2
# auto: the feature-based affine guess is tried when the seeded path leaves more than this
# fraction of the measurable points unsolved (bench_correlate.py --section features).
FEATURES_FALLBACK_FRACTION = 0.5
# Background: points whose subset grey-level std is below this many times the image's noise
# (or below the ratio at which even the true match misses --zncc-threshold, if lower) are
# weak; when they are at least BACKGROUND_MIN_FRACTION of the measurable points and none of
# BACKGROUND_PROBES of them, searched over the whole deformed image, reaches --zncc-threshold,
# they are a background and flagged NO_TEXTURE before any search or refinement.
NOISE_TEXTURE_RATIO = 1.5
BACKGROUND_MIN_FRACTION = 0.05
BACKGROUND_PROBES = 5
# Extended DIC: the reference gradients are computed once for the whole image, before the first
# refinement, when the ROI covers at least this fraction of it.
PREPARE_REFERENCE_FRACTION = 0.25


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


def prefilter_radius(sigma: float) -> int:
    """Radius (px) of the Gaussian prefilter's kernel: ``round(4 sigma)``, 0 when off.

    The kernel is ``2 radius + 1`` px wide (OpenCV's own choice for float images); the
    image's outer ``radius`` pixels then depend on reflected pixels, so subsets that
    reach them are ``SUBSET_OUTSIDE_IMAGE`` and warped subsets that reach them in the
    deformed image ``LEFT_IMAGE``.
    """
    if sigma <= 0:
        return 0
    return max(1, int(round(4.0 * sigma)))


def find_background(reference: np.ndarray, deformed: np.ndarray, x: np.ndarray, y: np.ndarray,
                    candidates: np.ndarray, texture: np.ndarray, *, noise_sigma: float, subset_size: int,
                    zncc_threshold: float) -> tuple[np.ndarray, dict]:
    """The points of a background: texture at the noise level, and no match in the deformed image.

    A point is *weak* when its reference subset's grey-level standard deviation is below
    :func:`~dicpipe.correlate.zncc.noise_texture_bound` times the image's noise (the ratio at
    which even the true match falls short of ``zncc_threshold``, at most
    ``NOISE_TEXTURE_RATIO``). A fine speckle whose pixels look like noise to the estimate
    is weak too, so the weak points are flagged only when a probe says they match nowhere:
    ``BACKGROUND_PROBES`` of them, spread over the weak points in row order, are each searched
    over the whole deformed image (:func:`~dicpipe.correlate.seeds.global_seed`, the subset as
    window); if none has a peak that reaches ``zncc_threshold`` and exceeds every other place
    by ``SEED_MIN_PEAK_GAP`` (a match, not an edge of a saturated area that fits any corner),
    the weak points are the background. Fewer weak points than ``BACKGROUND_MIN_FRACTION``
    of the candidates are left to the normal path.

    Parameters
    ----------
    reference, deformed : ndarray of float32, shape (H, W)
    x, y : ndarray of int, grid shape
        Point positions.
    candidates : ndarray of bool, grid shape
        Points still to be measured.
    texture : ndarray of float, grid shape
        Subset grey-level standard deviation (NaN where unknown).
    noise_sigma : float
        The reference's noise (:func:`~dicpipe.correlate.zncc.image_noise_sigma`).
    subset_size : int
    zncc_threshold : float

    Returns
    -------
    flagged : ndarray of bool, grid shape
        The background points (a subset of ``candidates``; all False when none is found).
    info : dict
        For ``meta["background"]``: the noise, the ratio bound, the weak count, the probes
        (position and whole-image peak ZNCC) and the flagged count.
    """
    from dicpipe.correlate.seeds import global_seed

    bound = noise_texture_bound(zncc_threshold, ceiling=NOISE_TEXTURE_RATIO)
    weak = candidates & (texture < bound * noise_sigma)
    n_weak = int(np.count_nonzero(weak))
    info = {"noise_sigma": float(noise_sigma), "texture_ratio_bound": bound, "n_weak": n_weak,
            "probes": [], "n_flagged": 0}
    flagged = np.zeros(candidates.shape, bool)
    if n_weak == 0 or n_weak < BACKGROUND_MIN_FRACTION * np.count_nonzero(candidates):
        return flagged, info
    weak_index = np.flatnonzero(weak.ravel())
    picks = weak_index[np.unique(np.linspace(0, n_weak - 1, min(BACKGROUND_PROBES, n_weak)).round().astype(int))]
    for index in picks:
        px, py = int(x.ravel()[index]), int(y.ravel()[index])
        probe = global_seed(reference, deformed, px, py, subset_size=subset_size)
        peak = float(probe.zncc) if probe.ok else None
        second = float(probe.second_zncc) if np.isfinite(probe.second_zncc) else None
        info["probes"].append({"x": px, "y": py, "zncc": peak, "second_zncc": second})
        unique = second is None or (peak is not None and peak - second >= SEED_MIN_PEAK_GAP)
        if peak is not None and peak >= zncc_threshold and unique:
            return flagged, info
    info["n_flagged"] = n_weak
    return weak, info


def background_warning(info: dict) -> str:
    """The one warning about a flagged background, with the ``--roi``/``--mask`` hint."""
    box = info.get("measured_box")
    where = f"--roi {','.join(str(v) for v in box)} (the box around the measured points)" if box else "--roi"
    return (f"{info['n_flagged']} of the {info['n_measurable']} measurable points are background: their "
            f"subsets' grey-level spread is below {info['texture_ratio_bound']:.2f} x the image noise "
            f"(sigma {info['noise_sigma']:.3g} grey levels) and none of {len(info['probes'])} of them, searched "
            f"over the whole deformed image, has a match of its own. They are flagged NO_TEXTURE and not "
            f"correlated; give {where} or a --mask of the specimen to leave them out.")


def _check_image(name: str, image: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(check_image_array(image, f"{name} image"), dtype=np.float32)


def _versions() -> dict[str, str]:
    import cv2
    import scipy

    from dicpipe import __version__

    return {"dicpipe": __version__, "numpy": np.__version__, "opencv": cv2.__version__,
            "scipy": scipy.__version__}


class _Progress:
    """Maps stage progress onto one ``callback(done, total)`` over the whole run."""

    def __init__(self, callback: Callable[[int, int], None] | None, n_points: int, stages: int):
        self.callback = callback
        self.n_points = max(n_points, 1)
        self.total = self.n_points * stages
        self.offset = 0

    def stage(self, index: int) -> Callable[[int, int], None] | None:
        if self.callback is None:
            return None
        base = index * self.n_points

        def report(done: int, total: int) -> None:
            fraction = done / total if total else 1.0
            # never move backwards (a later stage may restart its own count)
            self.offset = max(self.offset, min(base + int(round(fraction * self.n_points)), self.total))
            self.callback(self.offset, self.total)

        return report

    def finish(self) -> None:
        if self.callback is not None:
            self.callback(self.total, self.total)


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
        An initial guess (e.g. the previous image's solution in a sequence), on any
        regular grid: interpolated bilinearly at the points (u, v and the gradients). With
        ``initial_guess`` "auto" or "search" the search around zero runs first, as for a
        pair, and the field is used only if the search fails (a motion beyond the search
        radius), in place of the global seed search. Each point's guess is checked cheaply
        first (the ZNCC of the deformed image sampled at its warp,
        :func:`~dicpipe.correlate.zncc.warp_zncc`, must reach ``GUESS_CONFIRM_ZNCC`` and
        ``zncc_threshold``); with several fields, the next one is tried where the previous
        one's guess was rejected (every 3rd point in x and y is checked first; when most of
        those are rejected, the others are not checked). The confirmed guesses are refined;
        propagation fills in the other points. If fewer than half of the points with a
        guess have a confirmed one, or fewer than half of those are solved from it, the
        image is measured exactly as without ``initial_field``.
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
        resolved options, versions, timings, counts per status, the guess strategy,
        ``background`` (:func:`find_background`) and ``work``: the work really done,
        discarded attempts included (``point_solves``: IC-GN refinements or, for Basic
        DIC, local searches; ``iterations``: their IC-GN iterations; ``points_searched``:
        points of the integer search around a uniform guess; ``points_seeded``: refined
        from a confirmed initial field; ``points_from_features``; ``points_propagated``:
        solved by propagation, retries included; ``guesses_checked`` / ``guesses_rejected``;
        ``whole_image_searches``: seeds and background probes).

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
    options = CorrelateOptions() if options is None else options
    reference = _check_image("reference", reference)
    deformed = _check_image("deformed", deformed)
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
    resolved = options.resolved()
    timings: dict[str, float] = {}

    grid = make_grid(reference.shape, subset_size=options.subset_size, step=options.step, roi=options.roi)
    half = grid.half
    n_rows, n_cols = grid.shape
    status = np.where(grid.inside, int(Status.OK), int(Status.SUBSET_OUTSIDE_IMAGE)).astype(np.int8)

    tick = time.perf_counter()
    height, width = reference.shape
    border = prefilter_radius(options.prefilter_sigma)
    if border:
        import cv2

        size = 2 * border + 1
        reference = cv2.GaussianBlur(reference, (size, size), options.prefilter_sigma, borderType=cv2.BORDER_REFLECT)
        deformed = cv2.GaussianBlur(deformed, (size, size), options.prefilter_sigma, borderType=cv2.BORDER_REFLECT)
        # Pixels within the kernel's radius of the image edge were computed partly from
        # reflected pixels, which differ between the two images: no subset may use them.
        near_edge = ((grid.x - half < border) | (grid.x + half >= width - border)
                     | (grid.y - half < border) | (grid.y + half >= height - border))
        status[grid.inside & near_edge] = Status.SUBSET_OUTSIDE_IMAGE
    timings["prefilter"] = time.perf_counter() - tick

    # Checks on the points whose subset fits: mask, then texture.
    tick = time.perf_counter()
    inside = grid.inside
    if mask is not None:
        in_mask = np.zeros(grid.shape, bool)
        xi, yi = grid.x[inside], grid.y[inside]
        fraction = mask_fraction(mask, xi, yi, options.subset_size)
        in_mask[inside] = (mask[yi, xi] != 0) & (fraction >= options.min_mask_fraction - 1e-12)
        status[inside & ~in_mask] = Status.OUTSIDE_MASK
    x0, y0, x1, y1 = grid.roi
    roi_pixels = reference[y0:y1, x0:x1]
    low, high = np.percentile(roi_pixels, [0.5, 99.5])
    dynamic_range = float(high - low)
    texture = np.full(grid.shape, np.nan)
    texture[inside] = subset_std(reference, grid.x[inside], grid.y[inside], options.subset_size)
    texture_floor = max(options.texture_threshold * dynamic_range,
                        1e-6 * max(float(np.max(np.abs(roi_pixels))), 1e-30))
    status[(status == Status.OK) & ~(texture > texture_floor)] = Status.NO_TEXTURE
    candidates = status == Status.OK
    n_candidates = int(np.count_nonzero(candidates))
    timings["checks"] = time.perf_counter() - tick
    if n_candidates == 0:
        counts = {Status(code).name: int(np.count_nonzero(status == code)) for code in np.unique(status)}
        detail = ", ".join(f"{count} {name}" for name, count in counts.items())
        msg = (f"No point of interest can be measured ({detail}); check the ROI, the mask, the "
               f"subset size and that the region has speckle texture.")
        raise ParameterError(msg)

    # Stage: a background (texture at the noise level that matches nowhere) is flagged
    # before any search or refinement is spent on it.
    tick = time.perf_counter()
    background, background_info = find_background(
        reference, deformed, grid.x, grid.y, candidates, texture, noise_sigma=image_noise_sigma(roi_pixels),
        subset_size=options.subset_size, zncc_threshold=options.zncc_threshold)
    background_info["n_measurable"] = n_candidates
    if background.any():
        status[background] = Status.NO_TEXTURE
        candidates = status == Status.OK
        n_candidates = int(np.count_nonzero(candidates))
        if n_candidates == 0:
            msg = (f"No point of interest can be measured: the texture of all {background_info['n_measurable']} "
                   f"points is at the image's noise level (grey-level spread below "
                   f"{background_info['texture_ratio_bound']:.2f} x the noise) and none of them matches anywhere "
                   f"in the deformed image (NO_TEXTURE); check that the region has speckle texture.")
            raise ParameterError(msg)
    timings["background"] = time.perf_counter() - tick

    # The integer search sees only the pixels the prefilter computed from the image itself
    # (the whole image without a prefilter); its points are in that crop's coordinates.
    inner_reference = reference[border:height - border, border:width - border]
    inner_deformed = deformed[border:height - border, border:width - border]
    extended = options.method == "extended"
    n_params = 2
    if extended:
        from dicpipe.correlate.icgn import IcgnOptions, prepare_reference, refine_points
        from dicpipe.correlate.interp import build_interpolant

        icgn_options = IcgnOptions(subset_size=options.subset_size, shape_function=options.shape_function,
                                   max_iterations=options.max_iterations, tolerance=resolved["tolerance"])
        n_params = icgn_options.n_params
    tracker = _Progress(progress, n_candidates, 2)

    flat_x = grid.x.ravel()
    flat_y = grid.y.ravel()
    params = np.full((n_rows, n_cols, n_params), np.nan)
    zncc = np.full(grid.shape, np.nan)
    iterations = np.zeros(grid.shape, np.int16)
    candidate_index = np.flatnonzero(candidates.ravel())

    if extended:
        tick = time.perf_counter()
        interpolant = build_interpolant(deformed, resolved["interpolation"]).without_border(border)
        timings["interpolant"] = time.perf_counter() - tick
        refine = refine_points if refiner is None else refiner(reference, deformed, resolved["interpolation"], border)

        # Propagation refines in many waves: the reference gradients are then computed once
        # for the whole image (PreparedReference) instead of once per call. When the ROI covers
        # most of the image they are computed once here, for the first refinement too (which
        # otherwise computes them over its points' bounding box: the same values to about 1e-9).
        prepared: dict = {}
        if (x1 - x0) * (y1 - y0) >= PREPARE_REFERENCE_FRACTION * reference.size:
            tick = time.perf_counter()
            prepared["reference"] = prepare_reference(reference)
            timings["reference_gradients"] = time.perf_counter() - tick

        def solve(index: np.ndarray, initial: np.ndarray, report=None):
            result = refine(prepared.get("reference", reference), interpolant, flat_x[index], flat_y[index], initial,
                                   icgn_options, progress=report)
            code = np.asarray(result.status, dtype=np.int8).copy()
            code[(code == Status.OK) & ~(result.zncc >= options.zncc_threshold)] = Status.LOW_CORRELATION
            return result.params, result.zncc, code, result.iterations
    else:
        def solve(index: np.ndarray, initial: np.ndarray, report=None):
            guess = np.rint(initial[:, :2])
            basic = basic_dic(inner_reference, inner_deformed, flat_x[index] - border, flat_y[index] - border,
                              subset_size=options.subset_size, search_radius=options.local_search_radius,
                              zncc_threshold=options.zncc_threshold, guess_x=guess[:, 0], guess_y=guess[:, 1],
                              method=options.search_method, progress=report)
            return np.stack([basic.u, basic.v], axis=1), basic.zncc, basic.status, np.zeros(index.size)

    # The work really done, rejected and discarded attempts included (meta["work"]).
    work = {"point_solves": 0, "iterations": 0, "points_searched": 0, "points_seeded": 0,
            "points_from_features": 0, "points_propagated": 0, "guesses_checked": 0, "guesses_rejected": 0,
            "whole_image_searches": len(background_info["probes"])}
    solve_once = solve

    def solve(index: np.ndarray, initial: np.ndarray, report=None):
        result = solve_once(index, initial, report)
        work["point_solves"] += int(index.size)
        work["iterations"] += int(np.sum(result[3]))
        return result

    def propagation_solve(index: np.ndarray, initial: np.ndarray):
        work["points_propagated"] += int(index.size)
        return solve(index, initial)

    confirm_zncc = max(options.zncc_threshold, GUESS_CONFIRM_ZNCC)

    def check_guesses(index: np.ndarray, initial: np.ndarray) -> np.ndarray:
        """True where an initial guess is worth refining: its warp's ZNCC reaches ``confirm_zncc``."""
        tick = time.perf_counter()
        scores = warp_zncc(reference, deformed, flat_x[index], flat_y[index], initial,
                           subset_size=options.subset_size, sample_step=GUESS_CHECK_STEP)
        confirmed = scores >= confirm_zncc
        work["guesses_checked"] += int(index.size)
        work["guesses_rejected"] += int(np.count_nonzero(~confirmed))
        timings["guess_check"] = timings.get("guess_check", 0.0) + time.perf_counter() - tick
        return confirmed

    strategy = options.initial_guess
    search_info: dict = {"method": None, "stride": None, "failed_fraction": [], "centre": []}
    seed_info = None
    flat_status = status.ravel()
    flat_params = params.reshape(-1, n_params)
    flat_zncc = zncc.ravel()
    timings["basic_search"] = 0.0
    timings["refinement"] = 0.0

    def search_stage(shift_x: int, shift_y: int, *, force: bool) -> bool:
        """Integer search around one uniform guess; keep it (and refine) unless it failed.

        The arrays are written only when the search is kept.
        """
        tick = time.perf_counter()
        pool = candidate_index
        # Extended DIC needs the integer search only for a guess: it searches every
        # ``stride``-th point in each direction and starts the others from the nearest one.
        stride = 1 if not extended else (options.search_stride or DEFAULT_EXTENDED_SEARCH_STRIDE)
        grid_rows, grid_cols = np.divmod(pool, n_cols)
        sparse = (grid_rows % stride == stride // 2) & (grid_cols % stride == stride // 2)
        if stride > 1 and np.count_nonzero(sparse) < _MIN_SPARSE_POINTS:
            stride, sparse = 1, np.ones(pool.size, bool)
        searched = pool[sparse]
        work["points_searched"] += int(searched.size)
        guess_x = np.full(searched.size, shift_x, np.int64)
        guess_y = np.full(searched.size, shift_y, np.int64)
        basic = basic_dic(inner_reference, inner_deformed, flat_x[searched] - border, flat_y[searched] - border,
                          subset_size=options.subset_size, search_radius=options.search_radius,
                          zncc_threshold=options.zncc_threshold, guess_x=guess_x, guess_y=guess_y,
                          method=options.search_method, progress=tracker.stage(0))
        timings["basic_search"] += time.perf_counter() - tick
        failed = np.isin(basic.status, (Status.PEAK_ON_SEARCH_EDGE, Status.LOW_CORRELATION))
        # Evidence of a too small window counts only where the whole window lies inside the
        # image: near the border, material that left the image fails the search anyway.
        reach = half + options.search_radius
        cx, cy = flat_x[searched] + shift_x, flat_y[searched] + shift_y
        window_inside = ((cx - reach >= border) & (cx + reach < width - border)
                         & (cy - reach >= border) & (cy + reach < height - border))
        judged = failed[window_inside] if window_inside.any() else failed
        failed_fraction = float(np.mean(judged))
        search_info["method"] = basic.method
        search_info["stride"] = stride
        search_info["failed_fraction"].append(failed_fraction)
        search_info["centre"].append([int(shift_x), int(shift_y)])
        if not force and failed_fraction > options.fallback_fraction:
            return False
        flat_status[pool] = Status.NO_INITIAL_GUESS
        flat_zncc[pool] = np.nan
        flat_params[pool] = np.nan
        flat_status[searched] = basic.status
        flat_zncc[searched] = basic.zncc
        flat_params[searched, 0] = basic.u
        flat_params[searched, 1] = basic.v
        if n_params > 2:
            flat_params[searched, 2:] = 0.0
        if extended:
            tick = time.perf_counter()
            found = searched[basic.status == Status.OK]
            if stride == 1:
                targets = sources = found
            elif found.size:
                from scipy.ndimage import distance_transform_edt

                found_grid = np.zeros(grid.shape, bool)
                found_grid.ravel()[found] = True
                distance, (near_row, near_col) = distance_transform_edt(~found_grid, return_indices=True)
                targets = np.flatnonzero((candidates & (distance <= stride)).ravel())
                sources = (near_row.ravel() * n_cols + near_col.ravel())[targets]
            else:
                targets = sources = np.zeros(0, np.int64)
            if targets.size:
                initial = np.zeros((targets.size, n_params))
                initial[:, :2] = flat_params[sources, :2]
                p, z, s, it = solve(targets, initial, tracker.stage(1))
                flat_params[targets], flat_zncc[targets], flat_status[targets] = p, z, s
                iterations.ravel()[targets] = it
            timings["refinement"] += time.perf_counter() - tick
        return True

    def reset_candidates() -> None:
        flat_status[candidate_index] = Status.NO_INITIAL_GUESS
        flat_zncc[candidate_index] = np.nan
        flat_params[candidate_index] = np.nan
        iterations.ravel()[candidate_index] = 0

    def guess_stage(index: np.ndarray, initial: np.ndarray, *, reset: bool = True) -> None:
        """Solve the points ``index`` from the given initial parameters (with ``reset``, all others unsolved)."""
        tick = time.perf_counter()
        if reset:
            reset_candidates()
        if index.size:
            p, z, s, it = solve(index, initial, tracker.stage(0))
            flat_params[index], flat_zncc[index], flat_status[index] = p, z, s
            iterations.ravel()[index] = it
        timings["refinement"] += time.perf_counter() - tick

    initial_info = None
    features_info = None
    def initial_field_stage() -> dict:
        """Refine the points whose guess from ``initial_field`` passes :func:`check_guesses`.

        Returns ``meta["initial_field"]``; ``used`` is False (and nothing is kept) when fewer
        than half of the points with a guess have a confirmed one, or fewer than half of
        those are solved from it.
        """
        from dicpipe.correlate.sequence import sample_field

        # Each guess is checked at the new image before it is refined (the fields in order,
        # the next one only where the previous guess was rejected); when most points have no
        # confirmed guess (e.g. another load case) the image is measured exactly as a pair.
        fields = [initial_field] if isinstance(initial_field, DisplacementField) else list(initial_field)

        def choose_guesses(among: np.ndarray):
            """Per candidate (``among`` them): a guess from some field, and a confirmed one."""
            guessed = np.zeros(candidate_index.size, bool)
            confirmed = np.zeros(candidate_index.size, bool)
            chosen = np.zeros((candidate_index.size, n_params))
            confirmed_by = []
            for guess_field in fields:
                todo = np.flatnonzero(among & ~confirmed)
                sampled, sampled_ok, _ = sample_field(guess_field, flat_x[candidate_index[todo]],
                                                      flat_y[candidate_index[todo]])
                todo = todo[sampled_ok]
                guessed[todo] = True
                initial = np.zeros((todo.size, n_params))
                initial[:, :min(6, n_params)] = sampled[sampled_ok][:, :min(6, n_params)]
                passed = check_guesses(candidate_index[todo], initial)
                chosen[todo[passed]] = initial[passed]
                confirmed[todo[passed]] = True
                confirmed_by.append(int(np.count_nonzero(passed)))
            return guessed, confirmed, chosen, confirmed_by

        # A sample first (every 3rd point in x and y, as the search): if most of it is
        # rejected, the rest is not checked.
        rows_of, cols_of = np.divmod(candidate_index, n_cols)
        stride = DEFAULT_EXTENDED_SEARCH_STRIDE
        sample = (rows_of % stride == stride // 2) & (cols_of % stride == stride // 2)
        if np.count_nonzero(sample) < _MIN_SPARSE_POINTS:
            sample = np.ones(candidate_index.size, bool)
        guessed, confirmed, chosen, confirmed_by = choose_guesses(sample)
        promising = np.count_nonzero(confirmed) >= max(1.0, INITIAL_FIELD_MIN_FRACTION * np.count_nonzero(guessed))
        if promising and not sample.all():
            guessed, confirmed, chosen, confirmed_by = choose_guesses(np.ones(candidate_index.size, bool))
        n_guessed = int(np.count_nonzero(guessed))
        n_confirmed = int(np.count_nonzero(confirmed))
        info = {"n_guessed": n_guessed, "n_confirmed": n_confirmed, "confirmed_by_field": confirmed_by,
                "checked_all": bool(promising or sample.all()), "confirm_zncc": confirm_zncc,
                "solved_fraction": 0.0, "used": False}
        index = candidate_index[confirmed]
        if n_confirmed and n_confirmed >= INITIAL_FIELD_MIN_FRACTION * n_guessed:
            guess_stage(index, chosen[confirmed])
            work["points_seeded"] += n_confirmed
            info["solved_fraction"] = float(np.mean(flat_status[index] == Status.OK))
            # the points without a confirmed guess are reached by propagation from the solved ones
            info["used"] = info["solved_fraction"] >= INITIAL_FIELD_MIN_FRACTION
            if not info["used"]:
                reset_candidates()
        return info

    searched_first = False
    if initial_field is not None and strategy in ("auto", "search"):
        # The pair's own search first: where it holds, its sub-pixel guesses are closer than a
        # previous image's solution (which would only add iterations). The seeds stand in for
        # the global seed search where it fails (a motion beyond the search radius).
        searched_first = True
        if search_stage(0, 0, force=strategy == "search"):
            strategy = "search"
            initial_info = {"n_guessed": 0, "n_confirmed": 0, "confirmed_by_field": [], "checked_all": False,
                            "confirm_zncc": confirm_zncc, "solved_fraction": 0.0, "used": False}
        else:
            initial_info = initial_field_stage()
            strategy = "initial_field" if initial_info["used"] else "seeded"
    elif initial_field is not None:
        initial_info = initial_field_stage()
        if initial_info["used"]:
            strategy = "initial_field"


    def features_stage(pool: np.ndarray | None = None) -> None:
        """Solve points from one affine map fitted to matched features.

        ``pool`` None: every candidate from the map (the others unsolved). Otherwise only the
        points ``pool`` whose guess passes :func:`check_guesses`; the others keep their state.
        """
        nonlocal features_info
        from dicpipe.correlate.features import feature_affine

        tick = time.perf_counter()
        region = np.zeros(reference.shape, bool)
        region[y0:y1, x0:x1] = True
        if mask is not None:
            region &= mask != 0
        affine = feature_affine(reference, deformed, reference_mask=region)
        features_info = affine.as_meta()
        features_info["seconds"] = time.perf_counter() - tick
        timings["features"] = timings.get("features", 0.0) + features_info["seconds"]
        if not affine.ok:
            if pool is None:
                reset_candidates()
            return
        index = candidate_index if pool is None else pool
        initial = np.zeros((index.size, n_params))
        initial[:, :min(6, n_params)] = affine.params_at(flat_x[index], flat_y[index])[:, :min(6, n_params)]
        if not extended:
            initial[:, 2:] = 0.0
        if pool is not None:
            confirmed = check_guesses(index, initial)
            index, initial = index[confirmed], initial[confirmed]
            features_info["n_confirmed"] = int(index.size)
        work["points_from_features"] += int(index.size)
        guess_stage(index, initial, reset=pool is None)

    # Stage: Basic DIC search around zero.
    solved = np.zeros(grid.shape, bool)
    attempted = ~candidates
    if strategy == "features":
        features_stage()
        solved = status == Status.OK
        attempted = ~candidates | solved
    elif strategy == "initial_field":
        solved = status == Status.OK
        attempted = ~candidates | solved
    if strategy in ("auto", "search"):
        if not searched_first:
            strategy = "search" if search_stage(0, 0, force=strategy == "search") else "seeded"
        if strategy == "search":
            solved = status == Status.OK
            # Points whose own search or refinement failed get one more try from a neighbour.
            attempted = ~candidates | solved

    tried_seeds: set[int] = set()

    def seed_stage(pool: np.ndarray) -> tuple[int, int] | None:
        """Try up to ``_SEED_TRIES`` seeds among the points ``pool``; the first accepted one is kept.

        Returns the accepted seed's rounded displacement, or None. Rejected seeds stay
        unsolved (NO_INITIAL_GUESS or their solver status) and may be reached later.
        """
        seeds = choose_seed_candidates(grid.x, grid.y, pool, texture, roi=grid.roi,
                                       seed_point=options.seed_point if not tried_seeds else None,
                                       count=_SEED_TRIES)
        for index in seeds:
            tried_seeds.add(index)
            # A large window first, whose peak must stand out (unique); under a large strain it
            # decorrelates: then the subset itself (a wrong peak there stalls propagation, and
            # the next seeding round starts elsewhere). A strained subset's peak is a ridge, so
            # the gap rule would reject true seeds at the subset size (OpenCorr 45 % tension).
            for window in dict.fromkeys((SEED_WINDOW_FACTOR * options.subset_size, options.subset_size)):
                work["whole_image_searches"] += 1
                seed = global_seed(reference, deformed, int(flat_x[index]), int(flat_y[index]),
                                   subset_size=options.subset_size, index=index, window_size=window)
                entry = {"x": int(flat_x[index]), "y": int(flat_y[index]), "window_size": seed.window_size,
                         "zncc": float(seed.zncc) if seed.ok else None,
                         "second_zncc": float(seed.second_zncc) if np.isfinite(seed.second_zncc) else None}
                tries.append(entry)
                if not seed.ok or not seed.zncc >= options.zncc_threshold:
                    # the seed's whole-image integer peak must itself pass the threshold
                    entry["status"] = "LOW_CORRELATION"
                elif (seed.window_size > options.subset_size and np.isfinite(seed.second_zncc)
                      and seed.second_zncc > seed.zncc - SEED_MIN_PEAK_GAP):
                    # another place of the deformed image matches about as well: ambiguous
                    entry["status"] = "AMBIGUOUS"
                else:
                    break
            else:
                continue
            initial = np.zeros((1, n_params))
            initial[0, :2] = seed.u, seed.v
            if not extended:
                # Basic DIC at the seed from the rounded global peak.
                initial[0, :2] = np.rint(initial[0, :2])
            idx = np.array([index])
            p, z, s, it = solve(idx, initial)
            entry.update({"u": float(seed.u), "v": float(seed.v), "status": Status(int(s[0])).name})
            flat_params[idx], flat_zncc[idx], flat_status[idx] = p, z, s
            iterations.ravel()[idx] = it
            if s[0] == Status.OK and not z[0] >= max(options.zncc_threshold, seed_min_zncc):
                # A seed starts everything: accept only a clearly correlated one.
                s = np.array([Status.LOW_CORRELATION], np.int8)
                flat_status[idx] = s
                entry["status"] = Status.LOW_CORRELATION.name
            entry["zncc_solved"] = None if not np.isfinite(z[0]) else float(z[0])
            if s[0] == Status.OK:
                return int(np.rint(p[0, 0])), int(np.rint(p[0, 1]))
        return None

    seed_min_zncc = SEED_MIN_ZNCC if options.seed_zncc_threshold is None else options.seed_zncc_threshold
    tries: list[dict] = []
    if strategy == "seeded":
        tick = time.perf_counter()
        flat_status[candidate_index] = Status.NO_INITIAL_GUESS
        flat_zncc[candidate_index] = np.nan
        flat_params[candidate_index] = np.nan
        before_seed = status.copy()
        found_seed = seed_stage(candidates)
        seed_info = {"tries": tries, "centred_search": False, "rounds": 1}
        timings["seed"] = time.perf_counter() - tick
        # A field close to uniform (a large rigid motion) is found fastest by one search
        # centred on the seed's displacement; otherwise the solution grows from the seed.
        if found_seed is not None and search_stage(*found_seed, force=False):
            seed_info["centred_search"] = True
        # Seeds that failed are reached again from their neighbours, with a better guess.
        solved = status == Status.OK
        attempted = ~candidates | solved

    # Stage: reliability-guided propagation into the points still unsolved.
    def propagation_stage(solved: np.ndarray, attempted: np.ndarray) -> int:
        tick = time.perf_counter()
        waves = 0
        if solved.any():
            if extended and "reference" not in prepared:
                prepared["reference"] = prepare_reference(reference)
            waves = propagate(grid.x, grid.y, candidates=candidates, solved=solved, attempted=attempted,
                              params=params, zncc=zncc, status=status, iterations=iterations,
                              solve=propagation_solve, layers=options.propagation_layers or (3 if extended else 1),
                              progress=tracker.stage(1))
        timings["propagation"] = timings.get("propagation", 0.0) + time.perf_counter() - tick
        return waves

    waves = propagation_stage(solved, attempted)

    def confirm_seed_round(before: np.ndarray) -> bool:
        """Keep the points solved since ``before`` only if the seed's neighbours confirm it.

        A wrong seed (a false whole-image peak) solves itself but not its neighbours: then
        it, and every point attempted from it, is set back to NO_INITIAL_GUESS.
        """
        changed = candidates & (status != before)
        grown = changed & (status == Status.OK)
        others = int(np.count_nonzero(candidates & (before == Status.NO_INITIAL_GUESS))) - 1
        if np.count_nonzero(grown) - 1 >= min(SEED_MIN_CONFIRMED, others):
            return True
        status[changed] = Status.NO_INITIAL_GUESS
        params[changed] = np.nan
        zncc[changed] = np.nan
        iterations[changed] = 0
        return False

    if strategy == "seeded":
        # Propagation stops at points it cannot solve (a region of low correlation, a
        # discontinuity, a wrong seed): seed again among the points never reached, each
        # seed passing the same rules and confirmed by its neighbours, and grow from it.
        seed_info["rejected"] = 0
        if found_seed is not None and not seed_info["centred_search"] and not confirm_seed_round(before_seed):
            seed_info["rejected"] += 1
        for _ in range(SEED_ROUNDS - 1):
            unreached = candidates & (status == Status.NO_INITIAL_GUESS)
            unreached.ravel()[list(tried_seeds)] = False
            if np.count_nonzero(unreached) <= RESEED_MIN_FRACTION * n_candidates:
                break
            tick = time.perf_counter()
            before = status.copy()
            found_seed = seed_stage(unreached)
            timings["seed"] += time.perf_counter() - tick
            seed_info["rounds"] += 1
            if found_seed is None:
                break
            solved = status == Status.OK
            waves += propagation_stage(solved, ~candidates | solved | (status != Status.NO_INITIAL_GUESS))
            if not confirm_seed_round(before):
                seed_info["rejected"] += 1
    n_solved = int(np.count_nonzero(status == Status.OK))
    if (options.initial_guess == "auto" and strategy == "seeded"
            and n_solved < (1.0 - FEATURES_FALLBACK_FRACTION) * n_candidates):
        # The search and the seeded path failed (e.g. a large rotation): one affine map from
        # matched features, tried only where it can help: at the textured points still
        # unsolved whose guess from the map is confirmed (check_guesses); then propagation.
        # The points already solved keep their solution.
        features_stage(candidate_index[flat_status[candidate_index] != Status.OK])
        if features_info.get("n_confirmed"):
            solved = status == Status.OK
            waves += propagation_stage(solved, ~candidates | solved)
            gained = int(np.count_nonzero(status == Status.OK)) - n_solved
            features_info["n_solved"] = gained
            if gained > n_solved:
                strategy = "features"
    tracker.finish()

    valid = status == Status.OK
    if background_info["n_flagged"]:
        kept = valid if valid.any() else candidates
        background_info["measured_box"] = [int(grid.x[kept].min() - half), int(grid.y[kept].min() - half),
                                           int(grid.x[kept].max() + half + 1), int(grid.y[kept].max() + half + 1)]
        warnings.warn(background_warning(background_info), stacklevel=2)
    if not valid.any():
        worst = max(((int(np.count_nonzero(status[candidates] == code)), Status(code).name)
                     for code in np.unique(status[candidates])), default=(0, "none"))
        best_seed = max((entry["zncc"] for entry in tries if entry.get("zncc") is not None), default=None)
        hint = ""
        if best_seed is not None:
            hint = (f"; the best seed's whole-image peak reached ZNCC {best_seed:.2f} against "
                    f"--zncc-threshold {options.zncc_threshold:g} (images that correlate less, such as "
                    f"particle images, need lower --zncc-threshold and --seed-zncc-threshold)")
        warnings.warn(f"No point could be measured; most of the {n_candidates} measurable points are "
                      f"{worst[1]} (are the images of the same specimen?){hint}.", stacklevel=2)
    u = np.where(valid, params[:, :, 0], np.nan)
    v = np.where(valid, params[:, :, 1], np.nan)
    gradients = None
    extras: dict[str, np.ndarray] = {}
    if extended:
        gradients = {name: np.where(valid, params[:, :, 2 + k], np.nan) for k, name in enumerate(GRADIENT_NAMES)}
        if options.shape_function == "quadratic":
            extras = {name: np.where(valid, params[:, :, 6 + k], np.nan)
                      for k, name in enumerate(SECOND_DERIVATIVE_NAMES)}
    curvature_info = None
    if options.curvature_correction and valid.any():
        from dicpipe.correlate.curvature import affine_model_error, subset_model_sensitivity

        tick = time.perf_counter()
        gradient_source = prepared.get("reference")
        if gradient_source is None:
            gradient_source = prepare_reference(reference)
        sensitivity = np.full(grid.shape + (2, 6), np.nan, dtype=np.float32)  # float32: 192 MB at 4e6 points
        sensitivity[valid] = subset_model_sensitivity(gradient_source.grad_x, gradient_source.grad_y,
                                                      grid.x[valid], grid.y[valid], subset_size=options.subset_size)
        correction = affine_model_error(grid.x.astype(np.float64), grid.y.astype(np.float64), valid, gradients,
                                        subset_size=options.subset_size, window=resolved["curvature_window"],
                                        sensitivity=sensitivity)
        corrected = valid & np.isfinite(correction.error_u) & np.isfinite(correction.error_v)
        u = np.where(corrected, u - np.nan_to_num(correction.error_u), u)
        v = np.where(corrected, v - np.nan_to_num(correction.error_v), v)
        extras["model_error_u"] = np.where(corrected, correction.error_u, np.nan)
        extras["model_error_v"] = np.where(corrected, correction.error_v, np.nan)
        magnitude = np.hypot(correction.error_u, correction.error_v)[corrected]
        curvature_info = {
            "window_px": int(resolved["curvature_window"]),
            "window_points": int(correction.window_points),
            "n_corrected": int(np.count_nonzero(corrected)),
            # valid points whose window held too few valid neighbours keep the affine value
            "n_uncorrected": int(np.count_nonzero(valid & ~corrected)),
            "mean_correction_px": float(magnitude.mean()) if magnitude.size else 0.0,
            "max_correction_px": float(magnitude.max()) if magnitude.size else 0.0,
        }
        timings["curvature_correction"] = time.perf_counter() - tick
        if curvature_info["n_uncorrected"] > curvature_info["n_corrected"]:
            warnings.warn(f"--curvature-correction left {curvature_info['n_uncorrected']} of "
                          f"{int(np.count_nonzero(valid))} valid points uncorrected: their "
                          f"{resolved['curvature_window']} px windows hold too few valid neighbours to fit "
                          f"the second derivatives (a grid one or two points wide, or isolated points).",
                          stacklevel=2)
    zncc = np.where(np.isfinite(zncc), zncc, np.nan)
    total = time.perf_counter() - started
    timings["total"] = total
    timings["per_point"] = total / n_candidates
    counts = {Status(code).name: int(np.count_nonzero(status == code)) for code in Status}
    meta = {
        "method": options.method,
        "options": resolved,
        "image_shape": [int(reference.shape[0]), int(reference.shape[1])],
        "grid_shape": [n_rows, n_cols],
        "roi": list(grid.roi),
        "n_points": int(status.size),
        "n_measurable": n_candidates,
        "n_valid": int(np.count_nonzero(valid)),
        "status_counts": counts,
        "initial_guess_strategy": strategy,
        "search": search_info,
        "seed": seed_info,
        "initial_field": initial_info,
        "features": features_info,
        "propagation_waves": waves,
        "mean_iterations": float(np.mean(iterations[valid])) if extended and valid.any() else 0.0,
        "work": work,
        "background": background_info,
        "texture_floor": texture_floor,
        "dynamic_range": dynamic_range,
        "mask": mask is not None,
        "curvature_correction": curvature_info,
        "versions": _versions(),
        "timings": timings,
    }
    return DisplacementField(x=grid.x.astype(np.float64), y=grid.y.astype(np.float64), u=u, v=v,
                             valid=valid, status=status, zncc=zncc, iterations=iterations,
                             gradients=gradients, meta=meta, extras=extras)
