"""The spectrum of an image near Nyquist: how much of a speckle pattern is aliased.

Used by ``dicpipe inspect`` (:mod:`dicpipe.inspect`) and by ``--prefilter-sigma auto``
(:mod:`dicpipe.correlate.autochoice`).
"""

from __future__ import annotations

import numpy as np

# The spectrum and the autocorrelation are computed over at most this central square (px):
# enough for thousands of speckles, and bounded cost on large images.
ANALYSIS_SIDE = 1024
# The band near Nyquist: max(|f_x|, |f_y|) at least this (cycles/px; Nyquist is 0.5).
NYQUIST_BAND_START = 0.4


def central_crop(image: np.ndarray, side: int = ANALYSIS_SIDE) -> np.ndarray:
    """The central ``side`` x ``side`` px of the image (all of it when smaller)."""
    height, width = image.shape
    top = max(0, (height - side) // 2)
    left = max(0, (width - side) // 2)
    return image[top:top + min(side, height), left:left + min(side, width)]


def nyquist_measures(image: np.ndarray, *, band_start: float = NYQUIST_BAND_START) -> dict[str, float]:
    """The share of the image's spectral energy near Nyquist, and how flat the spectrum is there.

    Parameters
    ----------
    image : ndarray, shape (height, width)
    band_start : float
        The band is ``max(|f_x|, |f_y|) >= band_start`` cycles/px (Nyquist: 0.5).

    Returns
    -------
    dict
        ``fraction``: the energy in the band over all energy, of the mean-subtracted image
        times a 2-D Hann window (so that the image's borders add no spurious high
        frequencies); ``flatness``: the band's mean power over the mean power at
        ``0.2 <= max(|f_x|, |f_y|) < 0.3``, about 1 for white noise and well below 1 for a
        pattern whose spectrum decays towards Nyquist. Both 0 for a constant image.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> measures = nyquist_measures(rng.standard_normal((256, 256)))  # white noise: 1 - 0.8^2 of the bins
    >>> round(measures["fraction"], 2), round(measures["flatness"], 1)
    (0.36, 1.0)
    """
    data = central_crop(np.asarray(image, np.float64))
    data = data - data.mean()
    height, width = data.shape
    window = np.outer(np.hanning(height), np.hanning(width))
    # the half spectrum of the real image (half the work of the full one): every column but the
    # zero one (and, for an even width, the Nyquist one) stands for itself and its mirror image
    half = np.fft.rfft2(data * window)
    weight = np.full(half.shape[1], 2.0)
    weight[0] = 1.0
    if width % 2 == 0:
        weight[-1] = 1.0
    power = (half.real ** 2 + half.imag ** 2) * weight
    total = float(power.sum())
    if total <= 0:
        return {"fraction": 0.0, "flatness": 0.0}
    fy = np.abs(np.fft.fftfreq(height))[:, None]
    fx = np.fft.rfftfreq(width)[None, :]
    radius = np.maximum(fx, fy)
    band = radius >= band_start
    middle = (radius >= 0.2) & (radius < 0.3)
    counts = np.broadcast_to(weight, power.shape)  # the full spectrum's bins each half-spectrum bin stands for
    middle_power = float(power[middle].sum() / counts[middle].sum()) if middle.any() else 0.0
    flatness = float(power[band].sum() / counts[band].sum() / middle_power) if middle_power > 0 and band.any() else 0.0
    return {"fraction": float(power[band].sum() / total), "flatness": flatness}


def nyquist_energy_fraction(image: np.ndarray, *, band_start: float = NYQUIST_BAND_START) -> float:
    """The share of the image's spectral energy near Nyquist (:func:`nyquist_measures`' ``fraction``).

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> round(nyquist_energy_fraction(rng.standard_normal((256, 256))), 2)  # white noise: 1 - 0.8^2
    0.36
    """
    return nyquist_measures(image, band_start=band_start)["fraction"]
