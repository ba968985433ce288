"""Points of interest: pure geometry of the regular grid, the ROI and the mask.

Everything here is geometry on integer pixel centres (docs/conventions.md: x = column,
y = row, centre of the top-left pixel at (0, 0)). Nothing here looks at grey levels
except :func:`mask_fraction`, which counts mask pixels, and the box-sum helpers,
which other modules use to evaluate sums over subsets at many points at once.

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

from dicpipe.errors import ParameterError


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
    """Return ``subset_size`` as an int if it is odd and at least 5; raise otherwise."""
    if isinstance(subset_size, bool) or int(subset_size) != subset_size:
        msg = f"The subset size (--subset-size) must be an odd whole number of pixels, not {subset_size!r}."
        raise ParameterError(msg)
    subset_size = int(subset_size)
    if subset_size < 5 or subset_size % 2 == 0:
        msg = f"The subset size (--subset-size) must be odd and at least 5 px, not {subset_size}."
        raise ParameterError(msg)
    return subset_size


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


def integral_image(image: np.ndarray) -> np.ndarray:
    """Summed-area table with a leading row and column of zeros (float64 sums).

    float32 and float64 images are summed as they are (in float64); others are converted.

    ``I[r, c]`` is the sum of ``image[:r, :c]``, so the sum over rows ``r0 <= r < r1`` and
    columns ``c0 <= c < c1`` is ``I[r1, c1] - I[r0, c1] - I[r1, c0] + I[r0, c0]``.
    """
    import cv2

    image = np.asarray(image)
    if image.dtype not in (np.float32, np.float64):
        image = image.astype(np.float64)
    return cv2.integral(np.ascontiguousarray(image), sdepth=cv2.CV_64F)


def box_sums(integral: np.ndarray, x: np.ndarray, y: np.ndarray, half: int) -> np.ndarray:
    """Sums over the squares ``[x - half, x + half] x [y - half, y + half]`` (all inside).

    Parameters
    ----------
    integral : ndarray
        From :func:`integral_image` of the image (or of an image crop, with ``x, y`` in
        the crop's coordinates).
    x, y : ndarray of int
        Square centres, any shape.
    half : int
        Half side of the square.
    """
    r0 = y - half
    r1 = y + half + 1
    c0 = x - half
    c1 = x + half + 1
    return integral[r1, c1] - integral[r0, c1] - integral[r1, c0] + integral[r0, c0]


def mask_fraction(mask: np.ndarray, x: np.ndarray, y: np.ndarray, subset_size: int) -> np.ndarray:
    """Fraction of each subset's pixels that are in the mask (non-zero).

    Points must have their subsets inside the image. Returns an array of ``x``'s shape.
    """
    half = subset_size // 2
    integral = integral_image(np.asarray(mask) != 0)
    return box_sums(integral, x, y, half) / float(subset_size * subset_size)
