"""Find the specimen in a reference image: the textured region whose subsets match in the deformed image.

``dicpipe correlate --auto-mask`` masks the background (a bright or smooth backdrop, a
dark gap between grips) before the measurement, so that its points are neither
correlated nor counted. Two tests, both from the measurement's own criteria:

1. **Matching** (where the specimen is): Basic DIC (the integer ZNCC search and its
   initial-guess strategies, :func:`~dicpipe.correlate.pipeline.correlate_pair`) on a
   coarse grid, step half a subset. Points that are valid with a ZNCC of at least
   ``zncc_threshold`` match; the background detection of the pipeline
   (:func:`~dicpipe.correlate.pipeline.find_background`) has already flagged the
   textureless ones. The largest 8-connected group of matching points (holes filled) is
   the specimen's core; it must hold :data:`MIN_CORE_POINTS` points.
2. **Texture** (where its outline runs, to the pixel): the grey-level standard deviation in
   a :data:`TEXTURE_WINDOW` px window over the image noise
   (:func:`~dicpipe.correlate.zncc.image_noise_sigma`) must reach the ratio below which a
   subset cannot reach ``zncc_threshold`` even at its true match
   (:func:`~dicpipe.correlate.zncc.noise_texture_bound`). The textured pixels are closed
   and opened with a disc of :data:`CLOSING_DIAMETER` px (gaps between speckles closed,
   specks of dust in the background removed), then eroded by half a window (a pixel
   counts as textured as soon as its window reaches texture, which moves the outline out
   by that much).

The specimen is every connected region of textured pixels that holds a point of the core
(so specimen parts that leave the field of view in the deformed image stay in it), holes
filled. Background is everything else.
"""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np

from dicpipe.settings import CORRELATE
from dicpipe.correlate.grid import NOISE_TEXTURE_RATIO  # the ceiling the background detection uses
from dicpipe.errors import ParameterError

TEXTURE_WINDOW = 7
CLOSING_DIAMETER = 15
# the fewest neighbouring matching points taken for a specimen (a 3 x 3 block); fewer are chance matches
MIN_CORE_POINTS = 9


def _core(reference: np.ndarray, deformed: np.ndarray, options, mask: np.ndarray | None):
    """The grid of the coarse Basic DIC run and its largest group of matching points."""
    from scipy import ndimage  # deferred on purpose: --help and usage errors stay fast

    from dicpipe.correlate.pipeline import CorrelateOptions, correlate_pair

    options = CorrelateOptions() if options is None else options
    coarse = replace(options, method="basic", step=max(options.step, options.subset_size // 2),
                     curvature_correction=False, curvature_window=None, seed_point=None)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the background warning: the mask is what answers it
        field = correlate_pair(reference, deformed, coarse, mask=mask)
    matched = np.asarray(field.valid, bool) & (np.nan_to_num(field.zncc) >= options.zncc_threshold)
    labels, count = ndimage.label(matched, structure=np.ones((3, 3)))
    sizes = ndimage.sum(matched, labels, range(1, count + 1)) if count else np.zeros(1)
    if sizes.max() < MIN_CORE_POINTS:
        msg = (f"--auto-mask found no {MIN_CORE_POINTS} neighbouring points whose subsets match in the deformed "
               f"image, so it cannot tell the specimen from the background; give --roi, --roi-polygon or --mask.")
        raise ParameterError(msg)
    core = ndimage.binary_fill_holes(labels == 1 + int(np.argmax(sizes)))
    return field, core, int(np.count_nonzero(matched))


def _textured(reference: np.ndarray, zncc_threshold: float) -> tuple[np.ndarray, float, float]:
    import cv2  # deferred on purpose: --help and usage errors stay fast

    from dicpipe.correlate.zncc import image_noise_sigma, noise_texture_bound

    image = np.asarray(reference, np.float64)
    window = (TEXTURE_WINDOW, TEXTURE_WINDOW)
    mean = cv2.blur(image, window)
    spread = np.sqrt(np.maximum(cv2.blur(image * image, window) - mean * mean, 0.0))
    noise = image_noise_sigma(reference)
    bound = noise_texture_bound(zncc_threshold, ceiling=NOISE_TEXTURE_RATIO)
    textured = (spread > bound * noise).astype(np.uint8)
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (CLOSING_DIAMETER, CLOSING_DIAMETER))
    textured = cv2.morphologyEx(textured, cv2.MORPH_CLOSE, disc)
    textured = cv2.morphologyEx(textured, cv2.MORPH_OPEN, disc)
    # a pixel is textured once its window reaches texture: the outline moves half a window back
    textured = cv2.erode(textured, np.ones(window, np.uint8))
    return textured.astype(bool), float(noise), float(bound)


def find_specimen(reference: np.ndarray, deformed: np.ndarray, options=None, *, mask: np.ndarray | None = None
                  ) -> tuple[np.ndarray, dict]:
    """The specimen's pixels in the reference image (see the module docstring).

    Parameters
    ----------
    reference, deformed : ndarray, shape (H, W)
    options : CorrelateOptions, optional
        The run's options: subset size, step, ROI, search radius, initial guess and ZNCC
        threshold are those of the coarse run.
    mask : ndarray of bool, optional
        Where to look (another mask given with it); the specimen lies inside it.

    Returns
    -------
    specimen : ndarray of bool, shape (H, W)
    info : dict
        ``specimen_fraction`` and ``masked_fraction`` of the image's pixels, ``bounding_box``
        of the specimen ``[x0, y0, x1, y1]`` (inclusive-exclusive, as ``--roi``), the coarse
        grid's ``n_points`` and ``n_matched``, ``noise_sigma`` and ``texture_ratio_bound``.

    Raises
    ------
    ParameterError
        When no subset matches (nothing tells the specimen from the background).
    """
    from scipy import ndimage

    reference = np.asarray(reference, np.float32)
    deformed = np.asarray(deformed, np.float32)
    threshold = CORRELATE.default("zncc_threshold") if options is None else options.zncc_threshold
    field, core, n_matched = _core(reference, deformed, options, mask)
    textured, noise, bound = _textured(reference, threshold)
    if mask is not None:
        textured &= np.asarray(mask) != 0
    labels, _ = ndimage.label(textured, structure=np.ones((3, 3)))
    rows, cols = np.nonzero(core)
    hit = np.unique(labels[np.asarray(field.y, int)[rows, cols], np.asarray(field.x, int)[rows, cols]])
    specimen = ndimage.binary_fill_holes(np.isin(labels, hit[hit > 0]))
    if mask is not None:
        specimen &= np.asarray(mask) != 0
    if not specimen.any():
        msg = ("--auto-mask found matching points but no textured region around them; give --roi, "
               "--roi-polygon or --mask.")
        raise ParameterError(msg)
    ys, xs = np.nonzero(specimen)
    fraction = float(np.mean(specimen))
    info = {"method": "matching Basic DIC points + texture over noise", "specimen_fraction": round(fraction, 6),
            "masked_fraction": round(1.0 - fraction, 6),
            "bounding_box": [int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1],
            "n_points": int(field.valid.size), "n_matched": n_matched, "n_core": int(np.count_nonzero(core)),
            "coarse_step": int(field.meta["options"]["step"]), "noise_sigma": round(noise, 6),
            "texture_ratio_bound": round(bound, 6), "texture_window": TEXTURE_WINDOW,
            "closing_diameter": CLOSING_DIAMETER}
    return specimen, info


def describe_specimen(info: dict) -> str:
    """The stderr line about what ``--auto-mask`` masked."""
    box = ",".join(str(v) for v in info["bounding_box"])
    return (f"auto-mask: specimen {100 * info['specimen_fraction']:.1f} % of the image (bounding box {box}), "
            f"background {100 * info['masked_fraction']:.1f} % masked; {info['n_matched']} of "
            f"{info['n_points']} coarse points matched")
