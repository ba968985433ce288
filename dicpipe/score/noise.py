"""The displacement noise floor predicted from the images, and a noise estimate.

For a subset with grey-level gradients ``f_x, f_y`` and image noise of standard
deviation ``sigma`` (both images), the standard deviation of the measured
displacement is (Pan et al. 2010, from Wang et al. 2009)::

    std(u) = sqrt(2) sigma / sqrt(sum over the subset of f_x^2)
    std(v) = sqrt(2) sigma / sqrt(sum over the subset of f_y^2)

The ratio of the measured std to this bound tells how close a correlator comes to
what the images allow (1 is the bound; interpolation and shape-function errors
push it up).

When the camera noise is not known (images from elsewhere), ``sigma`` is estimated
from the reference image with Immerkaer's Laplacian-difference operator, made
robust to the speckle texture by taking a median rather than a mean.

References
----------
B. Pan, Z. Lu, H. Xie, "Mean intensity gradient: an effective global parameter for
quality assessment of the speckle patterns used in digital image correlation",
Opt. Lasers Eng. 48 (2010) 469-477, doi:10.1016/j.optlaseng.2009.08.010.
Y. Q. Wang, M. A. Sutton, H. A. Bruck, H. W. Schreier, "Quantitative error
assessment in pattern matching", Strain 45 (2009) 160-178,
doi:10.1111/j.1475-1305.2008.00592.x.
J. Immerkaer, "Fast noise variance estimation", Comput. Vis. Image Underst. 64
(1996) 300-302, doi:10.1006/cviu.1996.0060.
"""

from __future__ import annotations

import numpy as np

# Immerkaer's operator: the difference of two Laplacians; its output has std 6 sigma
# for white noise of std sigma (sum of squared weights = 36).
_IMMERKAER = np.array([[1.0, -2.0, 1.0], [-2.0, 4.0, -2.0], [1.0, -2.0, 1.0]])
_MAD_TO_SIGMA = 1.482602218505602  # 1 / Phi^-1(3/4)


def estimate_noise_sigma(image: np.ndarray) -> float:
    """Estimate the std of white noise in an image (grey levels), robustly.

    Parameters
    ----------
    image : ndarray, shape (height, width)

    Returns
    -------
    float
        ``1.4826 * median(|N * image|) / 6`` with Immerkaer's 3x3 operator ``N``.
        Speckle edges raise it somewhat: treat it as an upper estimate.
    """
    import cv2

    data = np.asarray(image, dtype=np.float64)
    response = cv2.filter2D(data, cv2.CV_64F, _IMMERKAER, borderType=cv2.BORDER_REFLECT)[1:-1, 1:-1]
    return float(_MAD_TO_SIGMA * np.median(np.abs(response)) / 6.0)


def _integral(values: np.ndarray) -> np.ndarray:
    out = np.zeros((values.shape[0] + 1, values.shape[1] + 1))
    out[1:, 1:] = values.cumsum(axis=0).cumsum(axis=1)
    return out


def _window_sums(integral: np.ndarray, rows: np.ndarray, cols: np.ndarray, half: int) -> np.ndarray:
    height, width = integral.shape[0] - 1, integral.shape[1] - 1
    r0 = np.clip(rows - half, 0, height)
    r1 = np.clip(rows + half + 1, 0, height)
    c0 = np.clip(cols - half, 0, width)
    c1 = np.clip(cols + half + 1, 0, width)
    return integral[r1, c1] - integral[r0, c1] - integral[r1, c0] + integral[r0, c0]


def predicted_displacement_std(reference: np.ndarray, x: np.ndarray, y: np.ndarray, *, subset_size: int,
                               noise_sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """The noise-limited std of u and v at each point (px).

    Parameters
    ----------
    reference : ndarray, shape (height, width)
        Reference image (grey levels).
    x, y : ndarray
        Point positions (px); rounded to the nearest pixel for the subset.
    subset_size : int
        Subset side (px); the sum runs over the square subset centred on the point,
        clipped to the image.
    noise_sigma : float
        Std of the noise in each image (grey levels).

    Returns
    -------
    std_u, std_v : ndarray
        ``sqrt(2) sigma / sqrt(sum f_x^2)`` and ``sqrt(2) sigma / sqrt(sum f_y^2)``;
        NaN at non-finite positions.
    """
    data = np.asarray(reference, dtype=np.float64)
    grad_y, grad_x = np.gradient(data)
    half = int(subset_size) // 2
    finite = np.isfinite(x) & np.isfinite(y)
    cols = np.where(finite, np.rint(np.nan_to_num(x)), 0).astype(np.int64)
    rows = np.where(finite, np.rint(np.nan_to_num(y)), 0).astype(np.int64)
    sum_xx = _window_sums(_integral(grad_x * grad_x), rows, cols, half)
    sum_yy = _window_sums(_integral(grad_y * grad_y), rows, cols, half)
    with np.errstate(divide="ignore", invalid="ignore"):
        std_u = np.where(finite & (sum_xx > 0), np.sqrt(2.0) * noise_sigma / np.sqrt(sum_xx), np.nan)
        std_v = np.where(finite & (sum_yy > 0), np.sqrt(2.0) * noise_sigma / np.sqrt(sum_yy), np.nan)
    return std_u, std_v
