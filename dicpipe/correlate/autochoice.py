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


def choose_shape_functions(field, reference: np.ndarray, *, subset_size: int, noise_sigma: float,
                           factor: float = CURVATURE_TEST_FACTOR, window: int | None = None) -> dict:
    """Per point: affine where it suffices, quadratic where the affine solution shows curvature.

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
        Quadratic where ``|model error| > factor * predicted std``.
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
        :func:`dicpipe.correlate.curvature.affine_model_error`), ``predicted_std`` (px:
        the larger of ``sqrt(2) sigma / sqrt(SSSIG)`` of u and v), ``factor``, ``window``.
    """
    return curvature_test(field.x, field.y, field.valid, field.gradients, reference, subset_size=subset_size,
                          noise_sigma=noise_sigma, factor=factor, window=window)


def curvature_test(x: np.ndarray, y: np.ndarray, valid: np.ndarray, gradients: dict, reference: np.ndarray, *,
                   subset_size: int, noise_sigma: float, factor: float = CURVATURE_TEST_FACTOR,
                   window: int | None = None) -> dict:
    """:func:`choose_shape_functions` on grid-shaped arrays (positions, validity, affine gradients)."""
    from dicpipe.correlate.curvature import affine_model_error
    from dicpipe.score.noise import predicted_displacement_std

    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64)
    valid = np.asarray(valid, bool)
    if window is None:
        step = float(x[0, 1] - x[0, 0]) if x.shape[1] > 1 else float(y[1, 0] - y[0, 0])
        window = int(max(subset_size + step, 2 * step))
    estimate = affine_model_error(x, y, valid, gradients, subset_size=subset_size, window=window)
    model_error = np.hypot(estimate.error_u, estimate.error_v)
    std_u, std_v = predicted_displacement_std(reference, x, y, subset_size=subset_size,
                                              noise_sigma=max(float(noise_sigma), 1e-12))
    predicted = np.fmax(std_u, std_v)
    quadratic = valid & np.isfinite(model_error) & (model_error > factor * predicted)
    return {"quadratic": quadratic, "model_error": model_error, "predicted_std": predicted, "factor": factor,
            "window": window}


def refine_curved_points(prepared_reference, reference: np.ndarray, deformed: np.ndarray, interpolant,
                         grid_x: np.ndarray, grid_y: np.ndarray, params: np.ndarray, zncc: np.ndarray,
                         status: np.ndarray, iterations: np.ndarray, *, icgn_options, zncc_threshold: float) -> dict:
    """``--shape-function auto``: refine with the quadratic subset the points whose affine solution is curved.

    The affine solution (``params`` with 6 parameters per point) is tested by
    :func:`curvature_test`; the points it selects are refined again from it with the
    quadratic shape function (:func:`dicpipe.correlate.icgn.refine_points`). A point whose
    quadratic refinement fails or falls below ``zncc_threshold`` keeps its affine solution.
    The noise in the bound is the root mean square of the two images' estimates
    (:func:`dicpipe.correlate.zncc.image_noise_sigma`): the bound's ``sqrt(2) sigma`` is
    the noise of both images.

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
    sigma = float(np.sqrt(0.5 * (image_noise_sigma(reference) ** 2 + image_noise_sigma(deformed) ** 2)))
    test = curvature_test(grid_x, grid_y, valid, gradients, reference, subset_size=icgn_options.subset_size,
                          noise_sigma=sigma)
    extended = np.full(params.shape[:2] + (12,), np.nan)
    extended[:, :, :6] = params[:, :, :6]
    zncc, iterations = zncc.copy(), iterations.copy()
    index = np.flatnonzero(test["quadratic"].ravel())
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
    n_valid = int(np.count_nonzero(valid))
    n_quadratic = int(index.size) - kept
    info = {"setting": "auto", "n_quadratic": n_quadratic, "n_affine": n_valid - n_quadratic,
            "n_quadratic_failed_kept_affine": kept, "noise_sigma": sigma, "factor": test["factor"],
            "window_px": int(test["window"]),
            "reason": (f"quadratic at {n_quadratic} of {n_valid} valid points, where the affine subset's model "
                       f"error estimated from the measured gradients' second derivatives ({test['window']} px "
                       f"window) exceeds {test['factor']:.2f} times the predicted random error sqrt(2) sigma / "
                       f"sqrt(SSSIG) (sigma {sigma:.3g}); affine elsewhere. The choice per point: finite "
                       f"d2udx2 ... d2vdy2 at the quadratic points, NaN at the affine ones.")}
    return {"params": extended, "zncc": zncc, "status": status, "iterations": iterations, "info": info}
