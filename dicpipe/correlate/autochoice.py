"""Choices of the correlator made from the images: the prefilter (``--prefilter-sigma auto``) and the
shape function per point (``--shape-function auto``).

The Gaussian prefilter (Pan 2013) removes the sub-pixel phase bias of images whose
pattern holds energy up to the Nyquist frequency (unblurred hard-edged discs, such as the
DISTRESS paper's), but on blurred camera images it lowers the grey-level gradients, and
with them the precision, for no gain. ``auto`` applies it where the image is aliased: where
the share of the reference's spectral energy within 0.1 cycle/px of the Nyquist limit
(:func:`dicpipe.correlate.spectrum.nyquist_measures`) exceeds ``ALIASED_ENERGY_FRACTION`` and that band's
power density is below ``NOISE_FLATNESS`` times the density at 0.2-0.3 cycle/px (a spectrum
still decaying towards Nyquist: signal folded back, not white noise, which is flat). The
threshold and the evidence for it (the paper's images against camera images and the DIC
Challenge sets) are in docs/defaults.md, which ``benchmarks/bench_defaults.py`` reproduces.

References
----------
B. Pan, "Bias error reduction of digital image correlation using Gaussian pre-filtering",
Opt. Lasers Eng. 51 (2013) 1161-1167, doi:10.1016/j.optlaseng.2013.04.009.
"""

from __future__ import annotations

import numpy as np

from dicpipe.correlate.spectrum import NYQUIST_BAND_START, nyquist_measures

# The Nyquist-band energy share above which an image counts as aliased (docs/defaults.md).
ALIASED_ENERGY_FRACTION = 0.012
# ... and the band's mean power below this share of the power at 0.2-0.3 cycle/px (white noise: 1).
NOISE_FLATNESS = 0.5
# The prefilter applied to an aliased image (px): the recipe of docs/commands/correlate.md.
AUTO_PREFILTER_SIGMA = 1.0


def choose_prefilter(reference: np.ndarray) -> dict:
    """Decide the Gaussian prefilter of both images from the reference's spectrum.

    Parameters
    ----------
    reference : ndarray, shape (height, width)
        The reference image (or its region of interest).

    Returns
    -------
    dict
        ``sigma`` (px, 0 = none), ``nyquist_energy_fraction``, ``nyquist_flatness``, the
        two limits, ``aliased`` and ``reason`` (one sentence), for the result's ``meta``.

    Examples
    --------
    >>> import cv2
    >>> rng = np.random.default_rng(0)
    >>> blurred = cv2.GaussianBlur(rng.random((200, 200)), (0, 0), 2.0)
    >>> choose_prefilter(blurred)["sigma"]
    0.0
    """

    measures = nyquist_measures(reference)
    fraction, flatness = measures["fraction"], measures["flatness"]
    energetic = fraction > ALIASED_ENERGY_FRACTION
    flat = flatness >= NOISE_FLATNESS
    aliased = energetic and not flat
    share = (f"{fraction:.2%} of the reference's spectral energy lies at max(|fx|, |fy|) >= "
             f"{NYQUIST_BAND_START} cycle/px")
    if not energetic:
        reason = f"{share}, at or below the aliasing threshold {ALIASED_ENERGY_FRACTION:.1%}: no prefilter is applied."
    elif flat:
        reason = (f"{share}, above the aliasing threshold {ALIASED_ENERGY_FRACTION:.1%}, but its power density is "
                  f"{flatness:.2f} of that at 0.2-0.3 cycle/px (at least {NOISE_FLATNESS}: a flat spectrum, noise "
                  f"rather than aliased signal): no prefilter is applied.")
    else:
        reason = (f"{share}, above the aliasing threshold {ALIASED_ENERGY_FRACTION:.1%}, with a power density "
                  f"{flatness:.2f} of that at 0.2-0.3 cycle/px (below {NOISE_FLATNESS}: aliased signal, not white "
                  f"noise): a {AUTO_PREFILTER_SIGMA:g} px Gaussian prefilter is applied.")
    return {"sigma": AUTO_PREFILTER_SIGMA if aliased else 0.0, "nyquist_energy_fraction": fraction,
            "nyquist_flatness": flatness, "threshold": ALIASED_ENERGY_FRACTION, "flatness_limit": NOISE_FLATNESS,
            "aliased": bool(aliased), "reason": reason}


def resolve_prefilter(setting: float | str, reference: np.ndarray) -> dict:
    """The prefilter to apply for ``--prefilter-sigma`` (a number of px, or "auto").

    Returns
    -------
    dict
        ``setting`` (as given), ``sigma`` (px applied, 0 = none) and ``reason``; for
        "auto" also the measurements of :func:`choose_prefilter`.
    """
    if setting == "auto":
        return {"setting": "auto", **choose_prefilter(reference)}
    sigma = float(setting)
    return {"setting": sigma, "sigma": sigma,
            "reason": f"--prefilter-sigma {sigma:g} was given" + (" (no prefilter)." if sigma <= 0 else ".")}


# Shape function per point (--shape-function auto, refine_curved_points below, called by
# dicpipe.correlate.assemble): the quadratic subset pays where the affine subset's estimated model error
# exceeds this many times its predicted random error. The quadratic's random error is about 1.9
# times the affine's (docs/defaults.md), so it lowers the total error only where
# bias^2 + std^2 > (1.9 std)^2, i.e. bias > sqrt(1.9^2 - 1) std = 1.6 std.
QUADRATIC_NOISE_FACTOR = 1.9
CURVATURE_TEST_FACTOR = float(np.sqrt(QUADRATIC_NOISE_FACTOR ** 2 - 1.0))
# ... by a margin of this many standard deviations of the estimate itself (the gradients' noise carried
# through the fit, dicpipe.correlate.curvature_noise): the estimate is 4 times noisier at the edge of
# the measured area than inside. Without the margin a pure translation at step 5 took the quadratic
# at 220 of 37,636 points, all at the grid's border, and measured them worse; with it, at 0
# (docs/defaults.md, "The evidence for the default").
CURVATURE_CONFIDENCE = 2.0
# A candidate keeps the affine subset unless its affine 1 - ZNCC is explained by the image's noise
# floor and the estimated curvature: at most RESIDUAL_FLOOR_FACTOR times the floor plus
# RESIDUAL_CURVATURE_FACTOR times what the curvature leaves (curvature_noise.curvature_residual).
# Subsets across an edge (a hole, a specimen's side) leave a median 44 times what their estimated
# curvature predicts, smooth curved subsets 2.5 times (90 % below 6): docs/defaults.md, "The shape
# function per point".
RESIDUAL_FLOOR_FACTOR = 1.3
RESIDUAL_CURVATURE_FACTOR = 4.0
# ... and unless more than this share of its subset is textureless: pixels whose grey-level std over a
# TEXTURE_WINDOW px square is below TEXTURELESS_LEVEL times the median of that std at the valid points
# (a hole, a background, an object in front of the specimen: a flat area at least TEXTURE_WINDOW px wide,
# which the gaps of a sparse speckle are not), that zone widened by TEXTURE_DILATION px (the std window
# shrinks a flat region by half its width on each side, and the region's edge lies 7 px beyond).
# Such subsets also stay out of the second derivatives' fits: an edge's wrong gradients made its
# neighbours look curved (docs/defaults.md, the static object of "The evidence for the default").
TEXTURE_WINDOW = 31
TEXTURELESS_LEVEL = 0.2
MAX_TEXTURELESS_FRACTION = 0.05
TEXTURE_DILATION = TEXTURE_WINDOW + 14
# At the points left affine, the affine subset's model error estimated over the correction's window
# (curvature.DEFAULT_WINDOW_FACTOR subsets) is subtracted where it exceeds CORRECTION_CONFIDENCE times its
# own std (the gradients' noise carried through the fit, as in the curvature test). Inside the grid that
# std is 0.03-0.05 of the random error, so the correction costs little noise where the quadratic would
# cost 1.9 times the random error. Where the fit is one-sided (the grid's border) it is up to 0.35: a false
# alarm there adds (2 std)^2, so no point is corrected whose std exceeds MAX_CORRECTION_NOISE times its
# predicted random error (a false alarm then adds at most 4 % to its mean square error). The misfit test
# allows CORRECTION_FLOOR_FACTOR times the floor: smooth fields leave up to 2.1 times it (the aliased paper
# images, OpenCorr's tension), noise-free subsets across an edge 58-2450 times, and noisy ones cannot be
# told apart by their misfit (1.1-3.1; the texture test excludes them). docs/defaults.md, "The model
# error corrected where it is significant".
CORRECTION_CONFIDENCE = CURVATURE_CONFIDENCE
MAX_CORRECTION_NOISE = 0.1
CORRECTION_FLOOR_FACTOR = 3.0


def choose_shape_functions(field, reference: np.ndarray, *, subset_size: int, noise_sigma: float,
                           factor: float = CURVATURE_TEST_FACTOR, window: int | None = None) -> dict:
    """Per point: affine where it suffices, quadratic where the affine solution shows curvature.

    The curvature test alone (the first of ``--shape-function auto``'s three tests); the misfit
    and texture tests need the correlation's ZNCC and the images, and
    :func:`refine_curved_points` applies all three.

    Parameters
    ----------
    field : DisplacementField
        An affine Extended DIC result (with gradients) on a regular grid.
    reference : ndarray
        The reference image, for each subset's predicted random error.
    subset_size : int
        The subset that measured ``field`` (px).
    noise_sigma : float
        Image noise std (grey levels), e.g. :func:`dicpipe.correlate.zncc.image_noise_sigma`.
    factor : float
        Quadratic where ``|model error| - CURVATURE_CONFIDENCE * its std > factor * predicted std``.
    window : int, optional
        Width (px) of the window the second derivatives are fitted over
        (:func:`dicpipe.correlate.curvature.affine_model_error`); None: the subset plus one
        grid step, at least two steps (the correction's default of three subsets smooths a
        100 px wave away: docs/defaults.md).

    Returns
    -------
    dict
        ``quadratic`` (bool, grid-shaped), ``model_error`` (px: the length of the affine
        subset's model error estimated from the measured gradients' second derivatives,
        :func:`dicpipe.correlate.curvature.affine_model_error`), ``model_error_std`` (px: its
        std from the gradients' noise, :func:`dicpipe.correlate.curvature_noise.model_error_noise_factor`),
        ``predicted_std`` (px: the larger of ``sqrt(2) sigma / sqrt(SSSIG)`` of u and v),
        ``second_derivatives``, ``factor``, ``confidence``, ``window``.
    """
    return curvature_test(field.x, field.y, field.valid, field.gradients, reference, subset_size=subset_size,
                          noise_sigma=noise_sigma, factor=factor, window=window)


def curvature_test(x: np.ndarray, y: np.ndarray, valid: np.ndarray, gradients: dict, reference: np.ndarray, *,
                   subset_size: int, noise_sigma: float, factor: float = CURVATURE_TEST_FACTOR,
                   window: int | None = None, confidence: float | None = None,
                   noise_filter_sigma: float = 0.0) -> dict:
    """:func:`choose_shape_functions` on grid-shaped arrays (positions, validity, affine gradients).

    ``noise_filter_sigma``: the prefilter (px) that blurred ``reference``, ``noise_sigma`` then being
    the noise before it (:func:`dicpipe.score.noise.predicted_displacement_std`). ``confidence``:
    None for ``CURVATURE_CONFIDENCE``.
    """
    from dicpipe.correlate.curvature import affine_model_error
    from dicpipe.correlate.curvature_noise import model_error_noise_factor
    from dicpipe.score.noise import predicted_displacement_std

    confidence = CURVATURE_CONFIDENCE if confidence is None else float(confidence)
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64)
    valid = np.asarray(valid, bool)
    step_x, step_y = _grid_steps(x, y)
    if window is None:
        window = int(max(subset_size + step_x, 2 * step_x))
    estimate = affine_model_error(x, y, valid, gradients, subset_size=subset_size, window=window)
    model_error = np.hypot(estimate.error_u, estimate.error_v)
    std_u, std_v = predicted_displacement_std(reference, x, y, subset_size=subset_size,
                                              noise_sigma=max(float(noise_sigma), 1e-12),
                                              noise_filter_sigma=noise_filter_sigma)
    predicted = np.fmax(std_u, std_v)
    estimate_std = predicted * model_error_noise_factor(estimate.usable, estimate.fit_models, estimate.window_points,
                                                        steps=(step_x, step_y), subset_size=subset_size)
    quadratic = valid & np.isfinite(model_error) & (model_error - confidence * estimate_std > factor * predicted)
    return {"quadratic": quadratic, "model_error": model_error, "model_error_std": estimate_std,
            "predicted_std": predicted, "second_derivatives": estimate.second_derivatives, "factor": factor,
            "confidence": confidence, "window": window}


def residual_explained(reference: np.ndarray, gradient_images, x: np.ndarray, y: np.ndarray, second: np.ndarray,
                       misfit: np.ndarray, floor: float, *, subset_size: int,
                       floor_factor: float | None = None) -> np.ndarray:
    """Which candidates' affine misfit (``1 - ZNCC``) the noise floor and their curvature explain.

    Parameters
    ----------
    reference : ndarray
        The reference image.
    gradient_images : (grad_x, grad_y)
        Its intensity gradients.
    x, y : ndarray of int, shape (k,)
        The candidates' subset centres.
    second : ndarray, shape (k, 6)
        Their estimated second derivatives (``SECOND_DERIVATIVE_NAMES`` order).
    misfit : ndarray, shape (k,)
        ``1 - ZNCC`` of their affine solutions.
    floor : float
        The grid's typical ``(1 - ZNCC)`` times subset grey variance (grey levels squared):
        the noise and interpolation floor, :func:`misfit_floor`.
    subset_size : int
    floor_factor : float, optional
        The floor's factor; None for ``RESIDUAL_FLOOR_FACTOR``.

    Returns
    -------
    ndarray of bool, shape (k,)
        ``misfit <= RESIDUAL_FLOOR_FACTOR * floor / variance + RESIDUAL_CURVATURE_FACTOR * curvature's``.
    """
    from dicpipe.correlate.curvature_noise import curvature_residual

    grad_x, grad_y = gradient_images
    curvature, variance = curvature_residual(reference, grad_x, grad_y, x, y, second, subset_size=subset_size)
    with np.errstate(divide="ignore", invalid="ignore"):
        allowed = ((RESIDUAL_FLOOR_FACTOR if floor_factor is None else floor_factor) * floor / variance
                   + RESIDUAL_CURVATURE_FACTOR * curvature)
    return misfit <= allowed


def misfit_floor(reference: np.ndarray, x: np.ndarray, y: np.ndarray, zncc: np.ndarray, *, subset_size: int,
                 variance: np.ndarray | None = None) -> float:
    """The median over the points of ``(1 - ZNCC) * subset grey variance`` (grey levels squared).

    With noise of std sigma in both images ``1 - ZNCC`` is about ``sigma^2 / variance`` for a
    subset that the warp matches, so this is the noise the correlation itself sees (the
    image noise estimate is an upper one on fine speckle), plus the interpolation's floor.
    ``variance``: the reference subsets' grey-level variances at the points, when the caller
    has them (:func:`subset_variance`); otherwise they are computed here.
    """
    if not np.size(x):
        return 0.0
    if variance is None:
        variance = subset_variance(reference, x, y, subset_size=subset_size)
    return float(np.median((1.0 - np.asarray(zncc, np.float64)) * variance))


def subset_variance(reference: np.ndarray, x: np.ndarray, y: np.ndarray, *, subset_size: int,
                    crop: bool = False) -> np.ndarray:
    """Grey-level variance of the reference subsets centred on the (rounded) points.

    With ``crop``, from the integral images of the points' bounding box only (for a few points
    of a large image; the sums then start elsewhere, so the last bits can differ).
    """
    from dicpipe.correlate.zncc import subset_std

    cols, rows = np.rint(x).astype(np.int64), np.rint(y).astype(np.int64)
    if crop:
        half = subset_size // 2
        x0, y0 = int(cols.min()) - half, int(rows.min()) - half
        reference = reference[y0:int(rows.max()) + half + 1, x0:int(cols.max()) + half + 1]
        cols, rows = cols - x0, rows - y0
    return subset_std(reference, cols, rows, subset_size) ** 2


def textured_subsets(reference: np.ndarray, x: np.ndarray, y: np.ndarray, *, subset_size: int) -> np.ndarray:
    """Which subsets (centres ``x, y``: the valid points) have at most ``MAX_TEXTURELESS_FRACTION`` textureless pixels.

    A pixel is textureless where the grey-level std over the ``TEXTURE_WINDOW`` square around it is
    below ``TEXTURELESS_LEVEL`` times the median of that std at the points, or within a
    ``TEXTURE_DILATION`` square of such a pixel.
    """
    import cv2

    from dicpipe.correlate.boxsum import box_sums, integral_image

    data = np.asarray(reference, np.float64)
    size = (TEXTURE_WINDOW, TEXTURE_WINDOW)
    mean = cv2.boxFilter(data, -1, size, borderType=cv2.BORDER_REFLECT)
    mean_square = cv2.boxFilter(data * data, -1, size, borderType=cv2.BORDER_REFLECT)
    local_std = np.sqrt(np.clip(mean_square - mean * mean, 0.0, None))
    cols, rows = np.rint(x).astype(np.int64), np.rint(y).astype(np.int64)
    typical = float(np.median(local_std[rows, cols]))
    flat = (local_std < TEXTURELESS_LEVEL * typical).astype(np.uint8)
    if TEXTURE_DILATION > 1:
        flat = cv2.dilate(flat, np.ones((TEXTURE_DILATION, TEXTURE_DILATION), np.uint8))
    count = box_sums(integral_image(flat.astype(np.float64)), cols, rows, subset_size // 2)
    return count <= MAX_TEXTURELESS_FRACTION * subset_size * subset_size


def refine_curved_points(prepared_reference, reference: np.ndarray, deformed: np.ndarray, interpolant,
                         grid_x: np.ndarray, grid_y: np.ndarray, params: np.ndarray, zncc: np.ndarray,
                         status: np.ndarray, iterations: np.ndarray, *, icgn_options, zncc_threshold: float,
                         noise_sigma: float | None = None, prefilter_sigma: float = 0.0) -> dict:
    """``--shape-function auto``: refine with the quadratic subset the points whose affine solution is curved.

    The affine solution (``params`` with 6 parameters per point) is tested by
    :func:`curvature_test`; of the points it selects, those whose affine misfit their
    curvature explains (:func:`residual_explained`: not a subset across an edge) are refined
    again from it with the quadratic shape function (:func:`dicpipe.correlate.icgn.refine_points`).
    A point whose quadratic refinement fails or falls below ``zncc_threshold`` keeps its
    affine solution. The noise in the bound is the root mean square of the two images'
    estimates (:func:`dicpipe.correlate.zncc.image_noise_sigma`): the bound's ``sqrt(2) sigma``
    is the noise of both images. Where the images were prefiltered (``prefilter_sigma`` px), pass
    ``noise_sigma`` measured before the filter: the filtered images' own estimate is a fraction of
    it (0.15 against 2.56 grey levels on DIC Challenge Sample 3 at 1 px), and the filtered noise is
    no longer white.

    Returns
    -------
    dict
        ``params`` (grid-shaped, 12 parameters: NaN second derivatives at the affine points,
        which records the choice per point), ``zncc``, ``status``, ``iterations`` (affine
        plus quadratic) and ``info`` for ``meta["shape_function"]``.
    """
    from dataclasses import replace

    from dicpipe.correlate.icgn import refine_points
    from dicpipe.correlate.zncc import image_noise_sigma
    from dicpipe.fields import GRADIENT_NAMES, Status

    valid = status == Status.OK
    gradients = {name: np.where(valid, params[:, :, 2 + k], np.nan) for k, name in enumerate(GRADIENT_NAMES)}
    if noise_sigma is None:
        noise_sigma = np.sqrt(0.5 * (image_noise_sigma(reference) ** 2 + image_noise_sigma(deformed) ** 2))
    sigma = float(noise_sigma)
    subset_size = icgn_options.subset_size
    # subsets with a textureless part neither take the quadratic nor enter the second derivatives' fits
    textured = valid.copy()
    textured[valid] = textured_subsets(reference, grid_x[valid], grid_y[valid], subset_size=subset_size)
    floor = misfit_floor(reference, grid_x[valid], grid_y[valid], zncc[valid], subset_size=subset_size)
    test = curvature_test(grid_x, grid_y, textured, gradients, reference, subset_size=subset_size, noise_sigma=sigma,
                          noise_filter_sigma=prefilter_sigma)
    candidates = np.flatnonzero(test["quadratic"].ravel())
    index = candidates
    if candidates.size:
        index = _explained(candidates, test["second_derivatives"], _gradient_images(prepared_reference, reference),
                           reference, grid_x, grid_y, zncc, floor, subset_size)
    extended = np.full(params.shape[:2] + (12,), np.nan)
    extended[:, :, :6] = params[:, :, :6]
    zncc, iterations = zncc.copy(), iterations.copy()
    kept = 0
    if index.size:
        flat = extended.reshape(-1, 12)
        result = refine_points(prepared_reference, interpolant, grid_x.ravel()[index], grid_y.ravel()[index],
                               params.reshape(-1, params.shape[-1])[index, :6],
                               replace(icgn_options, shape_function="quadratic"))
        good = (np.asarray(result.status) == Status.OK) & (result.zncc >= zncc_threshold)
        flat[index[good]] = result.params[good]
        zncc.ravel()[index[good]] = result.zncc[good]
        iterations.ravel()[index] += np.asarray(result.iterations, iterations.dtype)
        kept = int(np.count_nonzero(~good))
    info = _shape_info(test, n_valid=int(np.count_nonzero(valid)), n_candidates=int(candidates.size),
                       n_refined=int(index.size), kept=kept, sigma=sigma, floor=floor)
    return {"params": extended, "zncc": zncc, "status": status, "iterations": iterations, "info": info,
            "textured": textured, "predicted_std": test["predicted_std"]}


def _shape_info(test: dict, *, n_valid: int, n_candidates: int, n_refined: int, kept: int, sigma: float,
                floor: float) -> dict:
    """``meta["shape_function"]`` of :func:`refine_curved_points`: the counts, the limits and why."""
    n_quadratic = n_refined - kept
    return {"setting": "auto", "n_quadratic": n_quadratic, "n_affine": n_valid - n_quadratic,
            "n_curved": n_candidates, "n_curved_unexplained_kept_affine": n_candidates - n_refined,
            "n_quadratic_failed_kept_affine": kept, "noise_sigma": sigma, "factor": test["factor"],
            "confidence": test["confidence"], "misfit_floor": floor,
            "residual_limits": [RESIDUAL_FLOOR_FACTOR, RESIDUAL_CURVATURE_FACTOR], "window_px": int(test["window"]),
            "reason": (f"quadratic at {n_quadratic} of {n_valid} valid points: where the affine subset's model "
                       f"error estimated from the measured gradients' second derivatives ({test['window']} px "
                       f"window), less {test['confidence']:g} times its own std, exceeds {test['factor']:.2f} "
                       f"times the predicted random error sqrt(2) sigma / sqrt(SSSIG) (sigma {sigma:.3g}; "
                       f"{n_candidates} points), and the affine misfit 1 - ZNCC is explained by the noise floor "
                       f"and that curvature (not a subset across an edge: {n_candidates - n_refined} kept affine); "
                       f"affine elsewhere. The choice per point: finite d2udx2 ... d2vdy2 at the quadratic points, "
                       f"NaN at the affine ones.")}


def correct_significant_model_error(prepared_reference, reference: np.ndarray, grid_x: np.ndarray, grid_y: np.ndarray,
                                    params: np.ndarray, zncc: np.ndarray, usable: np.ndarray,
                                    predicted_std: np.ndarray, *, subset_size: int, floor: float) -> dict:
    """``--shape-function auto``'s last step: the affine points' model error, subtracted where it is significant.

    The second derivatives are fitted to the measured gradients over a window of
    ``curvature.DEFAULT_WINDOW_FACTOR`` subsets (:func:`dicpipe.correlate.curvature.affine_model_error`,
    the points ``usable``: valid and textured). A point left affine (NaN second derivatives in
    ``params``, or 6 parameters) is corrected where the texture-free model error
    ``1/2 (u_xx + u_yy) (S^2 - 1) / 12`` (and v's) exceeds ``CORRECTION_CONFIDENCE`` times its
    std (``predicted_std`` times :func:`dicpipe.correlate.curvature_noise.model_error_noise_factor`),
    that std is at most ``MAX_CORRECTION_NOISE`` times ``predicted_std``, and its affine misfit is
    explained (:func:`residual_explained` with ``CORRECTION_FLOOR_FACTOR``: not a subset across an
    edge). The value subtracted is the subset's own response
    (:func:`dicpipe.correlate.curvature.subset_model_sensitivity`), computed at those points only.
    Schreier & Sutton (2002) give the model error; docs/defaults.md the evidence for each limit.
    At the quadratic points (finite second derivatives in ``params``) the quadratic subset's own
    model error, from the fourth derivatives, is subtracted where each term is significant
    (:func:`dicpipe.correlate.quadratic_error.quadratic_model_error`); ``info["quadratic_points"]``
    holds its counts and reason.

    Returns
    -------
    dict
        ``error_u``, ``error_v`` (grid-shaped, px: subtracted where finite) and ``info`` for
        ``meta["curvature_correction"]``.
    """
    from dicpipe.correlate.curvature import affine_model_error, default_window
    from dicpipe.fields import GRADIENT_NAMES

    steps = _grid_steps(grid_x, grid_y)
    window = max(default_window(subset_size), int(np.ceil(2 * max(steps))))
    gradients = {name: np.where(usable, params[:, :, 2 + k], np.nan) for k, name in enumerate(GRADIENT_NAMES)}
    estimate = affine_model_error(np.asarray(grid_x, np.float64), np.asarray(grid_y, np.float64), usable, gradients,
                                  subset_size=subset_size, window=window)
    affine = usable if params.shape[-1] == 6 else usable & np.isnan(params[:, :, 6])
    index, n_candidates = _significant(estimate, affine, predicted_std, steps=steps, subset_size=subset_size)
    error_u, error_v = np.full(usable.shape, np.nan), np.full(usable.shape, np.nan)
    if index.size:
        gradient_images = _gradient_images(prepared_reference, reference)
        index = _explained(index, estimate.second_derivatives, gradient_images, reference, grid_x, grid_y, zncc,
                           floor, subset_size, CORRECTION_FLOOR_FACTOR)
    if index.size:
        error = _subset_responses(index, estimate.second_derivatives, gradient_images, grid_x, grid_y, subset_size)
        error_u.ravel()[index], error_v.ravel()[index] = error[:, 0], error[:, 1]
    info = _correction_info(error_u, error_v, n_affine=int(np.count_nonzero(affine)), n_candidates=n_candidates,
                            window=window, window_points=estimate.window_points)
    if params.shape[-1] == 12:
        quadratic = _quadratic_model_error(params, usable & np.isfinite(params[:, :, 6]), steps, subset_size)
        corrected = np.isfinite(quadratic["error_u"])  # disjoint from the affine points
        error_u[corrected], error_v[corrected] = quadratic["error_u"][corrected], quadratic["error_v"][corrected]
        info["quadratic_points"] = quadratic["info"]
    return {"error_u": error_u, "error_v": error_v, "info": info}


def _quadratic_model_error(params: np.ndarray, quadratic: np.ndarray, steps: tuple[float, float],
                           subset_size: int) -> dict:
    """The quadratic points' model error (:mod:`dicpipe.correlate.quadratic_error`) and its part of ``meta``.

    Returns ``error_u``, ``error_v`` (finite where corrected) and ``info`` for
    ``meta["curvature_correction"]["quadratic_points"]``.
    """
    from dicpipe.correlate import quadratic_error
    from dicpipe.fields import SECOND_DERIVATIVE_NAMES

    second = {name: params[:, :, 6 + k] for k, name in enumerate(SECOND_DERIVATIVE_NAMES)}
    estimate = quadratic_error.quadratic_model_error(quadratic, second, steps=steps, subset_size=subset_size)
    corrected = np.isfinite(estimate.error_u)
    n_quadratic, n_corrected = int(np.count_nonzero(quadratic)), int(np.count_nonzero(corrected))
    window = int(round(quadratic_error.WINDOW_FACTOR * subset_size))
    if not estimate.window_points:
        reason = (f"no quadratic point corrected: a {window} px window spans fewer than "
                  f"{2 * quadratic_error.MIN_QUADRATIC_HALF + 1} grid points along each axis at this step.")
    else:
        reason = (f"the quadratic subset's model error subtracted at {n_corrected} of {n_quadratic} quadratic points: "
                  f"the fourth derivatives from quadratic surfaces fitted to the measured second derivatives "
                  f"({window} px window), each term where it exceeds {quadratic_error.CONFIDENCE:g} times its std "
                  f"from the fit's residuals.")
    info = {"n_quadratic": n_quadratic, "n_corrected": n_corrected, "window_px": window,
            "window_points": estimate.window_points, "confidence": quadratic_error.CONFIDENCE,
            "terms_kept": estimate.kept, "reason": reason}
    return {"error_u": estimate.error_u, "error_v": estimate.error_v, "info": info}


def _grid_steps(grid_x: np.ndarray, grid_y: np.ndarray) -> tuple[float, float]:
    """The grid's steps along x and y (px); one of them for a grid one point wide."""
    step_x = float(grid_x[0, 1] - grid_x[0, 0]) if grid_x.shape[1] > 1 else float(grid_y[1, 0] - grid_y[0, 0])
    step_y = float(grid_y[1, 0] - grid_y[0, 0]) if grid_y.shape[0] > 1 else step_x
    return step_x, step_y


def _significant(estimate, affine: np.ndarray, predicted_std: np.ndarray, *, steps: tuple[float, float],
                 subset_size: int) -> tuple[np.ndarray, int]:
    """The affine points (flat index) whose estimated model error passes the confidence and noise limits.

    The estimate's std is computed only where the error exceeds the limit that the smallest std (a
    whole window) gives: partial windows have larger ones. Also returns that candidates' count.
    """
    from dicpipe.correlate.curvature_noise import interior_noise_factor, model_error_noise_factor

    magnitude = np.hypot(estimate.error_u, estimate.error_v)
    least = CORRECTION_CONFIDENCE * predicted_std * interior_noise_factor(estimate.window_points, steps=steps,
                                                                          subset_size=subset_size)
    candidates = affine & np.isfinite(magnitude) & (magnitude > least)
    std = predicted_std * model_error_noise_factor(estimate.usable, np.where(candidates, estimate.fit_models, 0),
                                                   estimate.window_points, steps=steps, subset_size=subset_size)
    chosen = candidates & (magnitude > CORRECTION_CONFIDENCE * std) & (std <= MAX_CORRECTION_NOISE * predicted_std)
    return np.flatnonzero(chosen.ravel()), int(np.count_nonzero(candidates))


def _subset_responses(index: np.ndarray, second_derivatives: dict, gradient_images, grid_x: np.ndarray,
                      grid_y: np.ndarray, subset_size: int) -> np.ndarray:
    """Each chosen subset's own model error (px, shape (k, 2)) under the fitted second derivatives."""
    from dicpipe.correlate.curvature import subset_model_sensitivity
    from dicpipe.fields import SECOND_DERIVATIVE_NAMES

    grad_x, grad_y = gradient_images
    x, y = (np.rint(grid.ravel()[index]).astype(np.int64) for grid in (grid_x, grid_y))
    sensitivity = subset_model_sensitivity(grad_x, grad_y, x, y, subset_size=subset_size)
    second = np.stack([second_derivatives[name].ravel()[index] for name in SECOND_DERIVATIVE_NAMES], axis=-1)
    return np.einsum("kij,kj->ki", sensitivity, second)


def _gradient_images(prepared_reference, reference: np.ndarray):
    if hasattr(prepared_reference, "grad_x"):
        return prepared_reference.grad_x, prepared_reference.grad_y
    from dicpipe.correlate.interp import reference_gradients
    return reference_gradients(np.asarray(reference, np.float64), order=5)


def _explained(index: np.ndarray, second_derivatives: dict, gradient_images, reference: np.ndarray,
               grid_x: np.ndarray, grid_y: np.ndarray, zncc: np.ndarray, floor: float, subset_size: int,
               floor_factor: float | None = None) -> np.ndarray:
    """The points (flat ``index``) whose affine misfit the floor and curvature explain: :func:`residual_explained`."""
    from dicpipe.fields import SECOND_DERIVATIVE_NAMES

    second = np.stack([second_derivatives[name].ravel()[index] for name in SECOND_DERIVATIVE_NAMES], axis=-1)
    x, y = (np.rint(grid.ravel()[index]).astype(np.int64) for grid in (grid_x, grid_y))
    keep = residual_explained(reference, gradient_images, x, y, second, 1.0 - zncc.ravel()[index], floor,
                              subset_size=subset_size, floor_factor=floor_factor)
    return index[keep]


def _correction_info(error_u: np.ndarray, error_v: np.ndarray, *, n_affine: int, n_candidates: int, window: int,
                     window_points: int) -> dict:
    """``meta["curvature_correction"]`` of :func:`correct_significant_model_error`."""
    magnitude = np.hypot(error_u, error_v)
    magnitude = magnitude[np.isfinite(magnitude)]
    return {"setting": "auto", "window_px": int(window), "window_points": int(window_points),
            "confidence": CORRECTION_CONFIDENCE, "n_corrected": int(magnitude.size),
            "n_affine_uncorrected": n_affine - int(magnitude.size),
            "mean_correction_px": float(magnitude.mean()) if magnitude.size else 0.0,
            "max_correction_px": float(magnitude.max()) if magnitude.size else 0.0,
            "reason": (f"the affine subset's model error subtracted at {magnitude.size} of {n_affine} affine points: "
                       f"where the error estimated from the measured gradients' second derivatives ({window} px "
                       f"window) exceeds {CORRECTION_CONFIDENCE:g} times its own std ({n_candidates} before the "
                       f"misfit test) and the affine misfit is explained by the noise floor and that curvature. "
                       f"The choice per point: finite model_error_u / model_error_v.")}
