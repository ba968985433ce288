"""What an image allows: speckle size, contrast, aliasing, noise and the subset it needs.

:func:`inspect_images` measures a reference image (and optionally a deformed one) before
any correlation, and recommends a subset size for a target random error:

- **speckle size**: the full width at half maximum of the pattern's autocorrelation along
  x and y (the circular autocorrelation of the image minus its local mean over a 32 px
  Gaussian, normalised to 1 at zero lag). For Gaussian blobs of standard deviation ``s`` it is
  ``2 sqrt(2 ln 2) sqrt(2) s = 3.33 s``; for the simulator's discs of diameter ``D``
  (spacing ``D``, blurred) about two thirds of ``D`` (docs/defaults.md).
- **contrast**: the mean intensity gradient ``mean |grad f|`` (Pan et al. 2010) and the sum
  of squared subset intensity gradients, SSSIG ``= sum over the subset of f_x^2`` (and
  ``f_y^2``; Pan et al. 2008), with the gradients of :func:`numpy.gradient` (central
  differences), as :func:`dicpipe.score.noise.predicted_displacement_std` computes them.
- **aliasing**: the share of the image's spectral energy (mean subtracted, Hann window)
  at spatial frequencies within 0.1 cycle/px of the Nyquist limit in x or y
  (``max(|f_x|, |f_y|) >= 0.4``), and the band's flatness (its mean power over that at
  0.2-0.3 cycle/px), :func:`nyquist_measures`. Blurred (camera-like) images hold little
  energy there; unblurred hard-edged discs hold much more, with a spectrum still decaying
  towards Nyquist. White noise puts ``0.36 sigma^2 / var(image)`` there with a flat spectrum
  (flatness about 1).
- **noise**: :func:`dicpipe.correlate.zncc.image_noise_sigma` (Immerkaer's operator, the
  estimate the correlator uses for its background check). Speckle finer than a few
  pixels reaches the operator and raises it: an upper estimate.
- **subset size**: the smallest odd subset whose predicted displacement std,
  ``sqrt(2) sigma / sqrt(SSSIG)`` (Pan et al. 2010; the bound ``dicpipe score`` reports,
  :func:`dicpipe.score.noise.predicted_displacement_std`), is at most the target at 90 %
  of the subsets, and at least three speckles wide (Sutton, Orteu & Schreier 2009, 7.2).

References
----------
B. Pan, H. Xie, Z. Wang, K. Qian, Z. Wang, "Study on subset size selection in digital image
correlation for speckle patterns", Optics Express 16 (2008) 7037, doi:10.1364/OE.16.007037.
B. Pan, Z. Lu, H. Xie, "Mean intensity gradient: an effective global parameter for quality
assessment of the speckle patterns used in digital image correlation", Opt. Lasers Eng. 48
(2010) 469-477, doi:10.1016/j.optlaseng.2009.08.010.
M. A. Sutton, J.-J. Orteu, H. W. Schreier, Image Correlation for Shape, Motion and
Deformation Measurements, Springer (2009), doi:10.1007/978-0-387-78747-3.
"""

from __future__ import annotations

import numpy as np

# the spectrum measures are also this module's interface (``dicpipe inspect`` reports them)
from dicpipe.correlate.spectrum import (ANALYSIS_SIDE, NYQUIST_BAND_START, central_crop,  # noqa: F401
                                       nyquist_energy_fraction, nyquist_measures)
from dicpipe.correlate.zncc import image_noise_sigma
from dicpipe.score.noise import predicted_displacement_std

# Speckle size: the local mean over a Gaussian of this std (px) is subtracted first.
LOCAL_MEAN_SIGMA = 32.0
# The share of the subsets whose predicted std must meet the target.
SUBSET_QUANTILE = 0.9
# A subset at least this many speckles wide (Sutton, Orteu & Schreier 2009).
MIN_SPECKLES_PER_SUBSET = 3
SMALLEST_SUBSET = 11
LARGEST_SUBSET = 201


def _half_maximum_lag(profile: np.ndarray) -> float:
    """The lag (px) where a profile that is 1 at lag 0 first falls to 1/2, linearly interpolated."""
    below = np.flatnonzero(profile <= 0.5)
    if below.size == 0:
        return float("nan")
    k = int(below[0])
    if k == 0:
        return 0.0
    a, b = float(profile[k - 1]), float(profile[k])
    return (k - 1) + (a - 0.5) / (a - b)


def speckle_size(image: np.ndarray) -> dict[str, float]:
    """The full width at half maximum (px) of the image's autocorrelation along x and y.

    Parameters
    ----------
    image : ndarray, shape (height, width)

    Returns
    -------
    dict
        ``x``, ``y`` and their mean ``mean`` (px); NaN along an axis where the
        autocorrelation never falls to 1/2 within half the image (no texture).

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> import cv2
    >>> blobs = cv2.GaussianBlur(rng.standard_normal((256, 256)), (0, 0), 2.0)
    >>> round(speckle_size(blobs)["mean"], 1)  # white noise blurred by s = 2 px: 3.33 s = 6.7 px expected
    6.4
    """
    import cv2

    data = central_crop(np.asarray(image, np.float64))
    # the local mean is removed first, so that a background, a hole or uneven lighting (scales
    # far above a speckle) does not widen the autocorrelation
    data = data - cv2.GaussianBlur(data, (0, 0), LOCAL_MEAN_SIGMA, borderType=cv2.BORDER_REFLECT)
    spectrum = np.abs(np.fft.rfft2(data)) ** 2
    correlation = np.fft.irfft2(spectrum, s=data.shape)
    if correlation[0, 0] <= 0:
        return {"x": float("nan"), "y": float("nan"), "mean": float("nan")}
    correlation = correlation / correlation[0, 0]
    height, width = data.shape
    along_x = 2.0 * _half_maximum_lag(correlation[0, : width // 2])
    along_y = 2.0 * _half_maximum_lag(correlation[: height // 2, 0])
    return {"x": along_x, "y": along_y, "mean": float(np.mean([along_x, along_y]))}


def _subset_grid(shape: tuple[int, int], subset_size: int, *, max_points: int = 4000) -> tuple[np.ndarray, np.ndarray]:
    """Subset centres on a regular grid with every subset inside the image."""
    height, width = shape
    half = subset_size // 2
    spacing = max(1, int(np.ceil(np.sqrt((height - 2 * half) * (width - 2 * half) / max_points))))
    ys = np.arange(half, height - half, spacing)
    xs = np.arange(half, width - half, spacing)
    grid_y, grid_x = np.meshgrid(ys, xs, indexing="ij")
    return grid_x.ravel().astype(np.float64), grid_y.ravel().astype(np.float64)


def subset_statistics(image: np.ndarray, subset_size: int, noise_sigma: float) -> dict[str, float]:
    """SSSIG and the predicted displacement std over the image's subsets of one size.

    Returns
    -------
    dict
        ``sssig_x_median``, ``sssig_y_median`` (grey levels^2), ``std_median`` and
        ``std_p90`` (px): the median and 90th percentile over the subsets of the larger
        of the two components' predicted std, ``sqrt(2) sigma / sqrt(SSSIG)``.
    """
    x, y = _subset_grid(image.shape, subset_size)
    if x.size == 0:
        nan = float("nan")
        return {"sssig_x_median": nan, "sssig_y_median": nan, "std_median": nan, "std_p90": nan}
    std_u, std_v = predicted_displacement_std(image, x, y, subset_size=subset_size, noise_sigma=noise_sigma)
    worst = np.fmax(std_u, std_v)
    # SSSIG back from the std: sqrt(2) sigma / std, squared (the same gradients, one computation)
    with np.errstate(divide="ignore", invalid="ignore"):
        sssig_x = 2.0 * noise_sigma ** 2 / std_u ** 2
        sssig_y = 2.0 * noise_sigma ** 2 / std_v ** 2
    return {"sssig_x_median": float(np.nanmedian(sssig_x)), "sssig_y_median": float(np.nanmedian(sssig_y)),
            "std_median": float(np.nanmedian(worst)), "std_p90": float(np.nanquantile(worst, SUBSET_QUANTILE))}


def recommend_subset(image: np.ndarray, *, noise_sigma: float, target_std: float,
                     speckle_width: float) -> dict:
    """The smallest odd subset that meets ``target_std`` at 90 % of the subsets.

    Returns
    -------
    dict
        ``subset_size`` (None when even the largest subset that fits, or 201 px, misses
        the target), ``std_p90`` at that size (px), ``limited_by`` ("noise": the target
        set it; "speckle": three speckles across set it) and ``reason`` (one sentence).
    """
    smallest_fit = SMALLEST_SUBSET
    if np.isfinite(speckle_width):
        smallest_fit = max(smallest_fit, int(np.ceil(MIN_SPECKLES_PER_SUBSET * speckle_width)) | 1)
    largest = min(LARGEST_SUBSET, (min(image.shape) - 1) | 1)
    if largest % 2 == 0:
        largest -= 1
    if noise_sigma <= 0:
        size = min(smallest_fit, largest)
        return {"subset_size": size, "std_p90": 0.0, "limited_by": "speckle",
                "reason": f"no noise was found, so the subset is set by the speckle: {MIN_SPECKLES_PER_SUBSET} "
                          f"speckles of {speckle_width:.1f} px across."}
    for size in range(smallest_fit, largest + 1, 2):
        p90 = subset_statistics(image, size, noise_sigma)["std_p90"]
        if p90 <= target_std:
            limited = "speckle" if size == smallest_fit else "noise"
            why = (f"{MIN_SPECKLES_PER_SUBSET} speckles of {speckle_width:.1f} px across already meet the target"
                   if limited == "speckle" else
                   f"the smallest odd subset whose predicted std sqrt(2) sigma / sqrt(SSSIG) is at most "
                   f"{target_std:g} px at {SUBSET_QUANTILE:.0%} of the subsets")
            return {"subset_size": size, "std_p90": p90, "limited_by": limited, "reason": why + "."}
    p90 = subset_statistics(image, largest, noise_sigma)["std_p90"]
    return {"subset_size": None, "std_p90": p90, "limited_by": "noise",
            "reason": f"even a {largest} px subset predicts {p90:.2g} px at {SUBSET_QUANTILE:.0%} of the subsets, "
                      f"above the target {target_std:g} px."}


def inspect_images(reference: np.ndarray, deformed: np.ndarray | None = None, *, target_std: float = 0.01,
                   subset_size: int = 31) -> dict:
    """Measure what a speckle image allows before it is correlated.

    Parameters
    ----------
    reference : ndarray, shape (height, width)
        The reference image (grey levels).
    deformed : ndarray, optional
        The deformed image: its noise is estimated too, and the larger of the two is used.
    target_std : float
        Target random error of the displacement (px) for the recommended subset.
    subset_size : int
        The subset (px, odd) at which the noise floor is predicted.

    Returns
    -------
    dict
        ``speckle_size_px`` (x, y, mean), ``contrast`` (grey-level std, mean intensity
        gradient, SSSIG medians at ``subset_size``), ``aliasing`` (the Nyquist energy
        fraction, the prefilter decision of :func:`dicpipe.correlate.autochoice.choose_prefilter`
        and its reason), ``noise`` (sigma per image and the one used, with the estimator's
        name), ``recommended_subset`` (:func:`recommend_subset`) and ``noise_floor``
        (predicted median and 90th-percentile std at ``subset_size``).
    """
    from dicpipe.correlate.autochoice import choose_prefilter

    data = np.asarray(reference, np.float64)
    sizes = speckle_size(data)
    sigmas = {"reference": image_noise_sigma(data)}
    if deformed is not None:
        sigmas["deformed"] = image_noise_sigma(np.asarray(deformed, np.float64))
    sigma = max(sigmas.values())
    grad_y, grad_x = np.gradient(data)
    # the predicted std is proportional to sigma: computed for unit noise, then scaled
    per_unit = subset_statistics(data, subset_size, 1.0)
    prefilter = choose_prefilter(data)
    floor = {"subset_size": subset_size, "std_median": sigma * per_unit["std_median"],
             "std_p90": sigma * per_unit["std_p90"],
             "reason": ("sqrt(2) sigma / sqrt(SSSIG) at each subset, the larger of u and v (Pan et al. 2010); "
                        "interpolation and shape-function errors come on top" if sigma > 0 else
                        "no noise was found: the floor is set by interpolation and shape-function errors")}
    return {
        "image_shape": [int(data.shape[0]), int(data.shape[1])],
        "speckle_size_px": sizes,
        "contrast": {"grey_level_std": float(data.std()),
                     "mean_intensity_gradient": float(np.mean(np.hypot(grad_x, grad_y))),
                     "sssig_x_median": per_unit["sssig_x_median"], "sssig_y_median": per_unit["sssig_y_median"],
                     "sssig_subset_size": subset_size},
        "aliasing": prefilter,
        "noise": {"sigma": sigma, "per_image": sigmas, "estimator": "dicpipe.correlate.zncc.image_noise_sigma",
                  "note": "Immerkaer's operator; fine speckle raises it (an upper estimate)"},
        "recommended_subset": {"target_std": target_std,
                               **recommend_subset(data, noise_sigma=sigma, target_std=target_std,
                                                  speckle_width=sizes["mean"])},
        "noise_floor": floor,
    }
