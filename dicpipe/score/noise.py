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
from the two images after registration (:func:`estimate_noise_from_pair`): the
deformed image is sampled (cubic B-spline) at the measured positions of the
reference subsets' pixels, and what a grey-level fit ``g = a f + b`` of the two
leaves over is noise of both images (interpolation adds a little). With one image
only, Immerkaer's Laplacian-difference operator is used (:func:`estimate_noise_sigma`);
on fine speckle it mistakes texture for noise and overestimates it. Both are
compared with the noise of DIC Challenge Sample 3, whose zero-shift frame gives it
directly, by ``benchmarks/bench_strain_score.py --section noise``.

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
    import cv2  # deferred: a usage error of dicpipe score loads no OpenCV (tests/unit/test_startup.py)

    data = np.asarray(image, dtype=np.float64)
    response = cv2.filter2D(data, cv2.CV_64F, _IMMERKAER, borderType=cv2.BORDER_REFLECT)[1:-1, 1:-1]
    return float(_MAD_TO_SIGMA * np.median(np.abs(response)) / 6.0)


def estimate_noise_from_pair(reference: np.ndarray, deformed: np.ndarray, x: np.ndarray, y: np.ndarray,
                             u: np.ndarray, v: np.ndarray, *, subset_size: int,
                             gradients: dict[str, np.ndarray] | None = None, max_points: int = 400) -> float | None:
    """Estimate the image noise std from the registered pair (grey levels).

    Parameters
    ----------
    reference, deformed : ndarray
        The two images.
    x, y, u, v : ndarray, 1-D
        Positions and measured displacements of valid points (px).
    subset_size : int
        Side of the square subsets used for the residuals (px).
    gradients : dict, optional
        ``dudx, dudy, dvdx, dvdy`` at the same points (first-order warp).
    max_points : int
        At most this many points, evenly spread over the list, are used.

    Returns
    -------
    float or None
        ``sqrt(median over subsets of var(g - a f - b) / (1 + a^2))``; None when no
        subset fits inside both images.

    Notes
    -----
    The residual of a subset holds the noise of both images (variance
    ``sigma^2 (1 + a^2)``), plus what the warp and the interpolation miss, so this
    is an upper estimate where the correlation is poor; the median over subsets
    keeps a few bad subsets out.
    """
    from scipy import ndimage  # deferred: a usage error of dicpipe score loads no SciPy (test_startup.py)

    x = np.asarray(x, np.float64).ravel()
    y = np.asarray(y, np.float64).ravel()
    u = np.asarray(u, np.float64).ravel()
    v = np.asarray(v, np.float64).ravel()
    half = int(subset_size) // 2
    height, width = reference.shape
    ok = np.isfinite(x) & np.isfinite(y) & np.isfinite(u) & np.isfinite(v)
    ok &= (np.rint(x) - half >= 0) & (np.rint(x) + half < width) & (np.rint(y) - half >= 0) & (np.rint(y) + half < height)
    ok &= (x + u - half >= 1) & (x + u + half < width - 2) & (y + v - half >= 1) & (y + v + half < height - 2)
    index = np.flatnonzero(ok)
    if index.size == 0:
        return None
    index = index[np.unique(np.linspace(0, index.size - 1, min(max_points, index.size)).astype(int))]
    offset_y, offset_x = np.mgrid[-half:half + 1, -half:half + 1].astype(np.float64)
    cols = np.rint(x[index])[:, None, None] + offset_x
    rows = np.rint(y[index])[:, None, None] + offset_y
    dx = cols - x[index][:, None, None]
    dy = rows - y[index][:, None, None]
    cols_def = cols + u[index][:, None, None]
    rows_def = rows + v[index][:, None, None]
    if gradients is not None:
        g = {name: np.nan_to_num(np.asarray(gradients[name], np.float64).ravel()[index])[:, None, None]
             for name in ("dudx", "dudy", "dvdx", "dvdy")}
        cols_def = cols_def + g["dudx"] * dx + g["dudy"] * dy
        rows_def = rows_def + g["dvdx"] * dx + g["dvdy"] * dy
    coefficients = ndimage.spline_filter(np.asarray(deformed, np.float64), order=3)
    sampled = ndimage.map_coordinates(coefficients, [rows_def.ravel(), cols_def.ravel()], order=3, prefilter=False,
                                      mode="nearest").reshape(cols.shape)
    ref = np.asarray(reference, np.float64)[rows.astype(np.int64), cols.astype(np.int64)]
    ref_c = ref - ref.mean(axis=(1, 2), keepdims=True)
    def_c = sampled - sampled.mean(axis=(1, 2), keepdims=True)
    energy = (ref_c * ref_c).sum(axis=(1, 2))
    good = energy > 0
    if not good.any():
        return None
    gain = (ref_c * def_c).sum(axis=(1, 2))[good] / energy[good]
    residual = def_c[good] - gain[:, None, None] * ref_c[good]
    n = ref[0].size
    variance = (residual * residual).sum(axis=(1, 2)) / (n - 2) / (1.0 + gain * gain)
    return float(np.sqrt(np.median(variance)))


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
                               noise_sigma: float, noise_filter_sigma: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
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
    noise_filter_sigma : float
        When the images were blurred by a Gaussian of this std (px; the correlator's
        prefilter), ``reference`` is the blurred image and ``noise_sigma`` the white noise's
        std before the blur. The error ``sum f_x (G * n) / sum f_x^2`` then has the std
        ``sqrt(2) sigma sqrt(sum (G * f_x)^2) / sum f_x^2``, which is the unfiltered bound for
        ``G`` the identity.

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
        if noise_filter_sigma > 0:
            import cv2  # deferred, as above

            blurred_x, blurred_y = (cv2.GaussianBlur(g, (0, 0), noise_filter_sigma) for g in (grad_x, grad_y))
            scale_x = np.sqrt(sum_xx * sum_xx / _window_sums(_integral(blurred_x * blurred_x), rows, cols, half))
            scale_y = np.sqrt(sum_yy * sum_yy / _window_sums(_integral(blurred_y * blurred_y), rows, cols, half))
        else:
            scale_x, scale_y = np.sqrt(sum_xx), np.sqrt(sum_yy)  # G the identity
        std_u = np.where(finite & (sum_xx > 0), np.sqrt(2.0) * noise_sigma / scale_x, np.nan)
        std_v = np.where(finite & (sum_yy > 0), np.sqrt(2.0) * noise_sigma / scale_y, np.nan)
    return std_u, std_v
