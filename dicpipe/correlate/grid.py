"""Points of interest: the regular grid, the ROI, the mask and the texture checks.

The grid is geometry on integer pixel centres (docs/conventions.md: x = column,
y = row, centre of the top-left pixel at (0, 0)). The checks that flag points before any
correlation live here too: the prefilter's image border (:func:`prefilter_images`), the
mask and the texture (:func:`check_points`) and a background (:func:`find_background`,
:func:`flag_background`).

The rules (documented in the README, section ``correlate``):

- The ROI ``(x0, y0, x1, y1)`` is inclusive-exclusive: columns ``x0 <= x < x1`` and rows
  ``y0 <= y < y1``. Without a ROI it is the whole image.
- Points lie at ``x = x0 + i * step``, ``y = y0 + j * step`` for every such position
  inside the ROI. A point whose square subset (``subset_size`` px, centred on the point)
  does not lie entirely inside the ROI keeps its grid place but is flagged
  ``SUBSET_OUTSIDE_IMAGE``; its pixels are never read.
- With a mask (non-zero = measure), a point is measured only if its centre pixel is in
  the mask and at least ``min_mask_fraction`` of its subset's pixels are (the subset
  itself stays square: the pixels outside the mask take part in the correlation).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dicpipe.correlate.boxsum import box_sums, integral_image
from dicpipe.correlate.seeds import SEED_MIN_PEAK_GAP, global_seed
from dicpipe.correlate.zncc import image_noise_sigma, noise_texture_bound, subset_std
from dicpipe.errors import ParameterError
from dicpipe.fields import Status
from dicpipe.settings import CORRELATE

__all__ = ["BACKGROUND_MIN_FRACTION", "BACKGROUND_PROBES", "NOISE_TEXTURE_RATIO", "Grid", "PointChecks",
           "background_warning", "box_sums", "check_points", "check_subset_size", "find_background",
           "flag_background", "integral_image", "make_grid", "mask_fraction", "prefilter_images",
           "prefilter_radius", "resolve_roi"]

# Background: points whose subset grey-level std is below this many times the image's noise
# (or below the ratio at which even the true match misses --zncc-threshold, if lower) are
# weak; when they are at least BACKGROUND_MIN_FRACTION of the measurable points and none of
# BACKGROUND_PROBES of them, searched over the whole deformed image, reaches --zncc-threshold,
# they are a background and flagged NO_TEXTURE before any search or refinement.
NOISE_TEXTURE_RATIO = 1.5
BACKGROUND_MIN_FRACTION = 0.05
BACKGROUND_PROBES = 5


@dataclass(frozen=True)
class Grid:
    """A regular grid of points of interest.

    Attributes
    ----------
    x, y : ndarray of int64, shape (n_rows, n_cols)
        Pixel centres of the points (column and row).
    roi : tuple of int
        ``(x0, y0, x1, y1)``, inclusive-exclusive, the region the grid and subsets lie in.
    subset_size : int
        Side of the square subset (odd, px).
    step : int
        Distance between neighbouring points (px).
    inside : ndarray of bool, shape (n_rows, n_cols)
        True where the point's subset lies entirely inside the ROI.
    """

    x: np.ndarray
    y: np.ndarray
    roi: tuple[int, int, int, int]
    subset_size: int
    step: int
    inside: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        return self.x.shape  # type: ignore[return-value]

    @property
    def half(self) -> int:
        """Half the subset size, rounded down: the subset spans ``x - half .. x + half``."""
        return self.subset_size // 2


def resolve_roi(image_shape: tuple[int, int], roi: tuple[int, int, int, int] | None = None
                ) -> tuple[int, int, int, int]:
    """Check a ROI against an image and return it as four ints (the whole image if None).

    Parameters
    ----------
    image_shape : tuple of int
        ``(height, width)`` of the image.
    roi : tuple of int or None
        ``(x0, y0, x1, y1)``, inclusive-exclusive pixel bounds.

    Raises
    ------
    ParameterError
        If the ROI is empty, not four integers, or not inside the image.
    """
    height, width = int(image_shape[0]), int(image_shape[1])
    if roi is None:
        return (0, 0, width, height)
    try:
        values = tuple(int(v) for v in roi)
    except (TypeError, ValueError):
        msg = f"The ROI (--roi) must be four integers X0,Y0,X1,Y1, not {roi!r}."
        raise ParameterError(msg) from None
    if len(values) != 4 or any(float(a) != b for a, b in zip(roi, values)):
        msg = f"The ROI (--roi) must be four integers X0,Y0,X1,Y1, not {roi!r}."
        raise ParameterError(msg)
    x0, y0, x1, y1 = values
    if not (0 <= x0 < x1 <= width and 0 <= y0 < y1 <= height):
        msg = (f"The ROI (--roi) {x0},{y0},{x1},{y1} is not a non-empty region inside the "
               f"{width} x {height} px image (0 <= X0 < X1 <= {width}, 0 <= Y0 < Y1 <= {height}).")
        raise ParameterError(msg)
    return (x0, y0, x1, y1)


def check_subset_size(subset_size: int) -> int:
    """``subset_size`` as an int, checked as the setting ``subset_size`` of :data:`dicpipe.settings.CORRELATE`."""
    CORRELATE["subset_size"].check(subset_size, style="name")
    return int(subset_size)


def make_grid(image_shape: tuple[int, int], *, subset_size: int, step: int,
              roi: tuple[int, int, int, int] | None = None) -> Grid:
    """Lay out the points of interest on a regular grid inside a ROI.

    Parameters
    ----------
    image_shape : tuple of int
        ``(height, width)`` of the reference image.
    subset_size : int
        Side of the square subset, odd, >= 5 px.
    step : int
        Distance between points, >= 1 px.
    roi : tuple of int or None
        ``(x0, y0, x1, y1)``, inclusive-exclusive; None for the whole image.

    Returns
    -------
    Grid
        Points at ``x0 + i * step``, ``y0 + j * step`` inside the ROI, with the flag of
        those whose subset fits inside the ROI.

    Raises
    ------
    ParameterError
        For an even or too small subset, a step below 1, a ROI outside the image, or a
        subset larger than the ROI.

    Examples
    --------
    >>> grid = make_grid((100, 120), subset_size=21, step=10)
    >>> grid.shape, int(grid.inside.sum())
    ((10, 12), 80)
    """
    subset_size = check_subset_size(subset_size)
    if isinstance(step, bool) or int(step) != step or int(step) < 1:
        msg = f"The step (--step) must be a whole number of pixels >= 1, not {step!r}."
        raise ParameterError(msg)
    step = int(step)
    x0, y0, x1, y1 = resolve_roi(image_shape, roi)
    if subset_size > min(x1 - x0, y1 - y0):
        what = "image" if (x0, y0, x1, y1) == (0, 0, int(image_shape[1]), int(image_shape[0])) else "ROI"
        msg = (f"The subset size (--subset-size) {subset_size} px is larger than the {what} "
               f"({x1 - x0} x {y1 - y0} px); choose a smaller subset or a larger ROI.")
        raise ParameterError(msg)
    columns = np.arange(x0, x1, step, dtype=np.int64)
    rows = np.arange(y0, y1, step, dtype=np.int64)
    x, y = np.meshgrid(columns, rows)
    half = subset_size // 2
    inside = (x - half >= x0) & (x + half < x1) & (y - half >= y0) & (y + half < y1)
    return Grid(x=x, y=y, roi=(x0, y0, x1, y1), subset_size=subset_size, step=step, inside=inside)


def mask_fraction(mask: np.ndarray, x: np.ndarray, y: np.ndarray, subset_size: int) -> np.ndarray:
    """Fraction of each subset's pixels that are in the mask (non-zero).

    Points must have their subsets inside the image. Returns an array of ``x``'s shape.
    """
    half = subset_size // 2
    integral = integral_image(np.asarray(mask) != 0)
    return box_sums(integral, x, y, half) / float(subset_size * subset_size)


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


def prefilter_images(reference: np.ndarray, deformed: np.ndarray, sigma: float, grid: Grid, status: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, int]:
    """Blur both images with a Gaussian of ``sigma`` px; flag the subsets that reach its border.

    Pixels within the kernel's radius (:func:`prefilter_radius`) of the image edge were
    computed partly from reflected pixels, which differ between the two images: the points
    whose subset reaches them are set to ``SUBSET_OUTSIDE_IMAGE`` in ``status`` (in place).
    Returns the two images (unchanged when ``sigma`` is 0) and the radius.
    """
    border = prefilter_radius(sigma)
    if not border:
        return reference, deformed, 0
    import cv2  # OpenCV deferred: the CLI's --help and usage errors load no numerical library

    size = 2 * border + 1
    reference = cv2.GaussianBlur(reference, (size, size), sigma, borderType=cv2.BORDER_REFLECT)
    deformed = cv2.GaussianBlur(deformed, (size, size), sigma, borderType=cv2.BORDER_REFLECT)
    height, width = reference.shape
    half = grid.half
    near_edge = ((grid.x - half < border) | (grid.x + half >= width - border)
                 | (grid.y - half < border) | (grid.y + half >= height - border))
    status[grid.inside & near_edge] = Status.SUBSET_OUTSIDE_IMAGE
    return reference, deformed, border


@dataclass(frozen=True)
class PointChecks:
    """What :func:`check_points` found: the texture of each subset and the ROI's grey levels.

    Attributes
    ----------
    texture : ndarray of float, grid shape
        Subset grey-level standard deviation (NaN where the subset leaves the ROI).
    texture_floor : float
        ``NO_TEXTURE`` at or below it.
    dynamic_range : float
        99.5th minus 0.5th percentile of the ROI's grey levels.
    roi_pixels : ndarray
        The reference's pixels in the ROI (for the noise estimate).
    """

    texture: np.ndarray
    texture_floor: float
    dynamic_range: float
    roi_pixels: np.ndarray


def check_points(reference: np.ndarray, grid: Grid, status: np.ndarray, *, mask: np.ndarray | None,
                 subset_size: int, min_mask_fraction: float, texture_threshold: float) -> PointChecks:
    """Flag the points outside the mask (``OUTSIDE_MASK``) and without texture (``NO_TEXTURE``).

    ``status`` is updated in place. A point is in the mask when its centre pixel is and at
    least ``min_mask_fraction`` of its subset's pixels are. A point is ``NO_TEXTURE`` when
    its reference subset's grey-level standard deviation is at most ``texture_threshold``
    times the ROI's dynamic range (and at most 1e-6 of its largest grey level).

    Raises
    ------
    ParameterError
        When no point is left to measure.
    """
    inside = grid.inside
    if mask is not None:
        in_mask = np.zeros(grid.shape, bool)
        xi, yi = grid.x[inside], grid.y[inside]
        fraction = mask_fraction(mask, xi, yi, subset_size)
        in_mask[inside] = (mask[yi, xi] != 0) & (fraction >= min_mask_fraction - 1e-12)
        status[inside & ~in_mask] = Status.OUTSIDE_MASK
    x0, y0, x1, y1 = grid.roi
    roi_pixels = reference[y0:y1, x0:x1]
    low, high = np.percentile(roi_pixels, [0.5, 99.5])
    dynamic_range = float(high - low)
    texture = np.full(grid.shape, np.nan)
    texture[inside] = subset_std(reference, grid.x[inside], grid.y[inside], subset_size)
    texture_floor = max(texture_threshold * dynamic_range, 1e-6 * max(float(np.max(np.abs(roi_pixels))), 1e-30))
    status[(status == Status.OK) & ~(texture > texture_floor)] = Status.NO_TEXTURE
    if not np.any(status == Status.OK):
        counts = {Status(code).name: int(np.count_nonzero(status == code)) for code in np.unique(status)}
        detail = ", ".join(f"{count} {name}" for name, count in counts.items())
        msg = (f"No point of interest can be measured ({detail}); check the ROI, the mask, the "
               f"subset size and that the region has speckle texture.")
        raise ParameterError(msg)
    return PointChecks(texture=texture, texture_floor=texture_floor, dynamic_range=dynamic_range,
                       roi_pixels=roi_pixels)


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


def flag_background(reference: np.ndarray, deformed: np.ndarray, grid: Grid, status: np.ndarray,
                    checks: PointChecks, *, subset_size: int, zncc_threshold: float) -> dict:
    """Set the points of a background (:func:`find_background`) to ``NO_TEXTURE`` in ``status``.

    Returns ``meta["background"]`` (with ``n_measurable``, the candidates before the check).

    Raises
    ------
    ParameterError
        When every measurable point is background.
    """
    candidates = status == Status.OK
    background, info = find_background(
        reference, deformed, grid.x, grid.y, candidates, checks.texture,
        noise_sigma=image_noise_sigma(checks.roi_pixels), subset_size=subset_size, zncc_threshold=zncc_threshold)
    info["n_measurable"] = int(np.count_nonzero(candidates))
    if background.any():
        status[background] = Status.NO_TEXTURE
        if not np.any(status == Status.OK):
            msg = (f"No point of interest can be measured: the texture of all {info['n_measurable']} "
                   f"points is at the image's noise level (grey-level spread below "
                   f"{info['texture_ratio_bound']:.2f} x the noise) and none of them matches anywhere "
                   f"in the deformed image (NO_TEXTURE); check that the region has speckle texture.")
            raise ParameterError(msg)
    return info


def background_warning(info: dict) -> str:
    """The one warning about a flagged background, with the ``--roi``/``--mask`` hint."""
    box = info.get("measured_box")
    where = f"--roi {','.join(str(v) for v in box)} (the box around the measured points)" if box else "--roi"
    return (f"{info['n_flagged']} of the {info['n_measurable']} measurable points are background: their "
            f"subsets' grey-level spread is below {info['texture_ratio_bound']:.2f} x the image noise "
            f"(sigma {info['noise_sigma']:.3g} grey levels) and none of {len(info['probes'])} of them, searched "
            f"over the whole deformed image, has a match of its own. They are flagged NO_TEXTURE and not "
            f"correlated; give {where} or a --mask of the specimen to leave them out.")
