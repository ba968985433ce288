"""Box sums: the sum of an image over many squares at once, from its summed-area table.

The grid's mask check (:func:`dicpipe.correlate.grid.mask_fraction`) and the subset
statistics of :mod:`dicpipe.correlate.zncc` use them.
"""

from __future__ import annotations

import numpy as np


def integral_image(image: np.ndarray) -> np.ndarray:
    """Summed-area table with a leading row and column of zeros (float64 sums).

    float32 and float64 images are summed as they are (in float64); others are converted.

    ``I[r, c]`` is the sum of ``image[:r, :c]``, so the sum over rows ``r0 <= r < r1`` and
    columns ``c0 <= c < c1`` is ``I[r1, c1] - I[r0, c1] - I[r1, c0] + I[r0, c0]``.
    """
    import cv2  # OpenCV deferred: the CLI's --help and usage errors load no numerical library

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
