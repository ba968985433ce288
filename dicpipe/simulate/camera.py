"""The camera model beyond the paper: optics blur, lighting change, shot and read noise, quantisation.

All stages are off by default (the paper's camera is an ideal area sampler with
rounding to grey levels). In order, for each image:

1. ``intensity = background + (speckle - background) * coverage`` (fractions of
   full scale; the coverage is the area fraction of :mod:`dicpipe.simulate.render`).
2. Optics blur (``blur_sigma`` px), one of two methods (``blur_method``):

   - ``continuous`` (default): the Gaussian PSF acts on the continuous pattern and the
     result is integrated over each square pixel, computed from exact coverage of
     ``f x f`` cells per pixel (:mod:`dicpipe.simulate.optics`; ``blur_oversample`` = f,
     0 = chosen from sigma). The coverage handed to :func:`expose` is already blurred.
   - ``discrete`` (the simulator's first method, kept for comparison):
     :func:`scipy.ndimage.gaussian_filter` with ``truncate = 4`` applied to the
     *pixel-sampled* coverage rendered over the image plus a margin of ``ceil(4 sigma) + 1``
     px, with ``mode = "nearest"``, then cropped to the image (the edge mode never reaches
     the image). It keeps the aliasing of the pixel-sampled hard edges.

   Blur is applied to the coverage before step 1 (they commute, both being linear).
3. Lighting change of the deformed image only: ``intensity' = brightness + contrast *
   intensity`` (fractions of full scale).
4. Shot noise (``full_well`` electrons at full scale; 0 = off): the expected charge
   ``full_well * intensity`` (clipped at 0) is replaced by a Poisson draw and divided
   by ``full_well`` again: the noise's variance is ``intensity / full_well``
   (full-scale units), as for a sensor with gain ``full_scale / full_well`` grey
   levels per electron.
5. Read noise: Gaussian, standard deviation ``noise_sigma`` grey levels of the output
   bit depth, added after scaling to ``0 .. 2^bits - 1``.
6. Rounding to the nearest integer and clipping to ``0 .. 2^bits - 1``.

The two images draw independent noise from their own generators.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from dicpipe.settings import SIMULATE
from dicpipe.simulate.optics import choose_oversample

BLUR_TRUNCATE = 4.0
BLUR_METHODS = SIMULATE["blur_method"].choices
# The defaults (and ranges and help) of the fields are declared once, in dicpipe.settings.SIMULATE.
_DEFAULTS = SIMULATE.group_defaults("camera")


@dataclass(frozen=True)
class Camera:
    """Camera and lighting parameters (all recorded in the sidecar).

    Attributes
    ----------
    bit_depth : int
        8 or 16.
    background, speckle : float
        Grey levels of the bare surface and of a speckle, fractions of full scale
        (bright speckles on a dark background by default, as the paper).
    blur_sigma : float
        Standard deviation of the Gaussian optics blur (px); 0 = none.
    noise_sigma : float
        Standard deviation of the additive Gaussian read noise (grey levels of the
        output bit depth); 0 = none.
    full_well : float
        Electrons at full scale for Poisson shot noise; 0 = no shot noise.
    brightness, contrast : float
        Lighting change of the deformed image: ``brightness + contrast * intensity``.
    blur_method : {"continuous", "discrete"}
        How the blur is computed (module notes).
    blur_oversample : int
        Cells per pixel side of the continuous blur; 0 = chosen from ``blur_sigma``
        (:func:`dicpipe.simulate.optics.choose_oversample`).
    """

    bit_depth: int = _DEFAULTS["bit_depth"]
    background: float = _DEFAULTS["background"]
    speckle: float = _DEFAULTS["speckle"]
    blur_sigma: float = _DEFAULTS["blur_sigma"]
    noise_sigma: float = _DEFAULTS["noise_sigma"]
    full_well: float = _DEFAULTS["full_well"]
    brightness: float = _DEFAULTS["brightness"]
    contrast: float = _DEFAULTS["contrast"]
    blur_method: str = _DEFAULTS["blur_method"]
    blur_oversample: int = _DEFAULTS["blur_oversample"]

    def __post_init__(self) -> None:
        SIMULATE.check_group("camera", self)  # the --background, --bit-depth, ... checks (dicpipe.settings)

    @property
    def full_scale(self) -> int:
        """The largest grey level: 255 or 65535."""
        return (1 << self.bit_depth) - 1

    def blur_margin(self) -> int:
        """Extra pixels of pattern around the image that the blur reads: ``ceil(4 sigma) + 1``."""
        if self.blur_sigma == 0:
            return 0
        return int(math.ceil(BLUR_TRUNCATE * self.blur_sigma)) + 1

    @property
    def continuous_blur(self) -> bool:
        """True when the blur is computed on the continuous pattern (the coverage comes blurred)."""
        return self.blur_sigma > 0 and self.blur_method == "continuous"

    def oversample(self) -> int:
        """Cells per pixel side of the continuous blur (0 when there is none)."""
        if not self.continuous_blur:
            return 0
        return int(self.blur_oversample) or choose_oversample(self.blur_sigma)

    def to_dict(self) -> dict:
        """The parameters, with the derived blur settings, for the sidecar."""
        record = asdict(self)
        record["blur_truncate"] = BLUR_TRUNCATE
        record["blur_margin_px"] = self.blur_margin()
        record["blur_oversample"] = self.oversample()
        if self.continuous_blur:
            record["blur_description"] = (
                "Gaussian PSF on the continuous pattern integrated over each square pixel: I(n) = sum over "
                "f x f cells per pixel of the exact cell coverage times the cell integral of K(x, y) = k(x) k(y), "
                "k(t) = [erf((t + 1/2)/(s sqrt 2)) - erf((t - 1/2)/(s sqrt 2))]/2, weights normalised to 1 over "
                "+-(blur_margin_px + 1/2) px; f = blur_oversample")
        elif self.blur_sigma > 0:
            record["blur_description"] = (
                "scipy.ndimage.gaussian_filter(truncate = blur_truncate) of the pixel-sampled coverage "
                "rendered with blur_margin_px around the image")
        record["full_scale"] = self.full_scale
        return record


def expose(coverage: np.ndarray, camera: Camera, *, rng: np.random.Generator, deformed: bool) -> np.ndarray:
    """Turn a coverage rendering (with the blur margin) into a quantised image.

    Parameters
    ----------
    coverage : ndarray of float64
        With the ``discrete`` blur: the coverage over the image plus ``camera.blur_margin()`` px
        on every side. Otherwise the image's coverage, already blurred when the camera's blur
        is ``continuous`` (:func:`dicpipe.simulate.optics.render_blurred`).
    camera : Camera
    rng : numpy.random.Generator
        Generator of this image's noise.
    deformed : bool
        Apply the lighting change (deformed image only).

    Returns
    -------
    ndarray of uint8 or uint16
    """
    if camera.blur_sigma > 0 and not camera.continuous_blur:
        margin = camera.blur_margin()
        from scipy.ndimage import gaussian_filter  # deferred: simulate's usage errors load no SciPy

        coverage = gaussian_filter(coverage, camera.blur_sigma, mode="nearest", truncate=BLUR_TRUNCATE)
        coverage = coverage[margin:coverage.shape[0] - margin, margin:coverage.shape[1] - margin]
    intensity = camera.background + (camera.speckle - camera.background) * coverage
    if deformed:
        intensity = camera.brightness + camera.contrast * intensity
    if camera.full_well > 0:
        electrons = rng.poisson(np.maximum(intensity, 0.0) * camera.full_well)
        intensity = electrons / camera.full_well
    grey = intensity * camera.full_scale
    if camera.noise_sigma > 0:
        grey = grey + rng.normal(0.0, camera.noise_sigma, size=grey.shape)
    dtype = np.uint8 if camera.bit_depth == 8 else np.uint16
    return np.clip(np.rint(grey), 0, camera.full_scale).astype(dtype)
