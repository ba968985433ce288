"""Optics blur of the continuous speckle pattern: a Gaussian PSF integrated over square pixels.

With a Gaussian point-spread function of standard deviation ``s`` px and square pixels of
side 1, the camera records at pixel centre ``n``

    I(n) = integral of pattern(p) K(p - n) dp,   K(x, y) = k(x) k(y),
    k(t) = [erf((t + 1/2) / (s sqrt 2)) - erf((t - 1/2) / (s sqrt 2))] / 2,

the Gaussian convolved with the pixel box (the pattern is 1 inside a speckle, 0 outside).
Blurring the pixel-sampled coverage instead (a discrete filter after sampling) keeps the
aliasing of the hard speckle edges, because the box-integrated pattern is not band-limited.

How it is computed here:

1. Each pixel is split into ``f x f`` square cells and the *exact* area fraction of every
   cell covered by the speckles is rendered (:func:`dicpipe.simulate.render.render_coverage`
   on the geometry scaled by ``f``, discs classified by row intervals).
2. The integral is the sum over cells of the cell's coverage times the integral of ``K``
   over the cell. ``K`` is separable and the cells are rectangles, so the integral of ``K``
   over a cell is the product of 1-D cell integrals of ``k``, in closed form with
   ``G(t) = s [psi((t + 1/2)/s) - psi((t - 1/2)/s)]``, ``psi(z) = z Phi(z) + phi(z)``
   (``Phi``, ``phi``: the standard normal CDF and density). The weights are normalised to
   sum to 1 over the kernel's window, so a uniform pattern is preserved exactly.
3. This is exact for every cell that is fully covered or empty; only cells cut by a speckle
   boundary carry an error: the variation of ``K`` across the cell times the covered part's
   offset from the cell centre, which shrinks as ``1/f^2``.
4. The sum is two 1-D passes (rows, then columns; sparse matrices whose row ``j`` holds the
   weights from cell ``f j`` on) that produce the pixel-centre values directly (no full-resolution blurred image). The fine grid is rendered in strips of
   rows with a halo of ``ceil(4 s) + 1`` px, so memory is bounded whatever the image size.

The remaining error against ``f = 32`` is measured by
``benchmarks/bench_simulate.py --blur-accuracy`` (figures in the README simulate section).

References
----------
G. M. Hassan, A. V. Dyskin, C. K. MacNish, "A comparative study of techniques of distant
reconstruction of displacement fields by using DISTRESS simulator" (area-coverage rendering).
M. A. Sutton, J.-J. Orteu, H. W. Schreier, *Image Correlation for Shape, Motion and
Deformation Measurements*, Springer (2009), doi:10.1007/978-0-387-78747-3, ch. 3 (the camera's
pixel integration of the optical image).
"""

from __future__ import annotations

import math
from typing import Callable, Optional

import numpy as np
from scipy.special import ndtr

from dicpipe.errors import ParameterError
from dicpipe.simulate.render import render_coverage
from dicpipe.simulate.speckle import Speckles

ProgressCallback = Callable[[int, int], None]

MIN_OVERSAMPLE = 8
MAX_OVERSAMPLE = 32
# Fine cells (float64) rendered at once; bounds the strip's memory (about 8 bytes each, plus
# the renderer's own chunks).
_FINE_CELLS_PER_STRIP = 12_000_000


def blur_halo(blur_sigma: float) -> int:
    """Pixels of pattern needed on each side of a pixel: ``ceil(4 s) + 1``."""
    return int(math.ceil(4.0 * blur_sigma)) + 1


def choose_oversample(blur_sigma: float) -> int:
    """Cells per pixel side for ``blur_sigma``: ``clip(ceil(4 / s), 8, 32)``.

    The error of the cell quadrature grows with the kernel's slope across a cell, which
    scales as ``1 / (s f)``; ``f = 4 / s`` keeps ``s f >= 4`` down to ``s = 0.125`` px
    (``f = 8`` for ``s >= 0.5``). Measured errors: README simulate section.
    """
    if not (math.isfinite(blur_sigma) and blur_sigma > 0):
        msg = f"--blur-sigma must be positive for the continuous blur, not {blur_sigma:g}."
        raise ParameterError(msg)
    return int(min(MAX_OVERSAMPLE, max(MIN_OVERSAMPLE, math.ceil(4.0 / blur_sigma - 1e-9))))


def _psi(z: np.ndarray) -> np.ndarray:
    """Antiderivative of the standard normal CDF: ``z Phi(z) + phi(z)``."""
    return z * ndtr(z) + np.exp(-0.5 * z * z) / math.sqrt(2.0 * math.pi)


def pixel_kernel_integral(t: np.ndarray, blur_sigma: float) -> np.ndarray:
    """``G(t)``, the integral of ``k`` from ``-inf`` to ``t`` (Gaussian convolved with the pixel box)."""
    t = np.asarray(t, dtype=np.float64)
    s = float(blur_sigma)
    return s * (_psi((t + 0.5) / s) - _psi((t - 0.5) / s))


def cell_weights(blur_sigma: float, oversample: int) -> np.ndarray:
    """The 1-D weights of the ``(2 H + 1) f`` cells around a pixel (``H`` = :func:`blur_halo`).

    Weight ``d`` is the integral of ``k`` over cell ``d``, whose centre is at offset
    ``(d + 1/2) / f - H - 1/2`` px from the pixel centre; normalised to sum 1.
    """
    halo = blur_halo(blur_sigma)
    edges = np.arange((2 * halo + 1) * oversample + 1, dtype=np.float64) / oversample - halo - 0.5
    weights = np.diff(pixel_kernel_integral(edges, blur_sigma))
    return weights / weights.sum()


def _decimation_matrix(weights: np.ndarray, oversample: int, count: int):
    """Sparse ``(count, f (count - 1) + len(weights))`` matrix: row ``j`` holds ``weights`` from column ``f j``."""
    from scipy.sparse import csr_matrix

    taps = weights.size
    columns = oversample * np.arange(count)[:, None] + np.arange(taps)
    indptr = np.arange(count + 1) * taps
    return csr_matrix((np.tile(weights, count), columns.ravel(), indptr),
                      shape=(count, oversample * (count - 1) + taps))


def _scaled(speckles: Speckles, index: np.ndarray, oversample: int, x_origin: float,
            y_origin: float) -> Speckles:
    """Speckles ``index`` in fine-cell coordinates: fine cell ``m`` covers ``[m - 1/2, m + 1/2]``,
    with the left/top edge of the fine grid at pixel position ``x_origin - 1/2``, ``y_origin - 1/2``."""
    f = float(oversample)
    shape = None if speckles.shape is None else speckles.shape[index] * f
    return Speckles(x=f * (speckles.x[index] - x_origin + 0.5) - 0.5, y=f * (speckles.y[index] - y_origin + 0.5) - 0.5,
                    radius=speckles.radius[index] * f, shape=shape)


def render_blurred(speckles: Speckles, *, width: int, height: int, blur_sigma: float,
                   oversample: int | None = None, x_start: float = 0.0, y_start: float = 0.0,
                   progress: Optional[ProgressCallback] = None) -> np.ndarray:
    """The pattern (coverage) blurred by a Gaussian PSF and integrated over each pixel.

    Parameters
    ----------
    speckles : Speckles
        Discs or ellipses in pixel coordinates.
    width, height : int
        Size of the rendered region (px).
    blur_sigma : float
        Standard deviation of the Gaussian PSF (px), positive.
    oversample : int, optional
        Cells per pixel side ``f`` (default :func:`choose_oversample`).
    x_start, y_start : float
        Position of the centre of the region's top-left pixel (px; need not be whole).
    progress : callable, optional
        ``progress(done, total)`` over the strips rendered.

    Returns
    -------
    ndarray of float64, shape (height, width)
        ``I(n) = integral pattern(p) K(p - n) dp`` in [0, 1] (module notes; the error against
        a much finer quadrature is in the README simulate section).

    Examples
    --------
    >>> disc = Speckles(x=np.array([10.0]), y=np.array([10.0]), radius=np.array([4.0]))
    >>> image = render_blurred(disc, width=21, height=21, blur_sigma=1.0)
    >>> round(float(image.sum()), 6) == round(math.pi * 16, 6)
    True
    """
    f = choose_oversample(blur_sigma) if oversample is None else int(oversample)
    if f < 1:
        msg = f"The blur's oversampling must be a positive number of cells per pixel, not {oversample!r}."
        raise ParameterError(msg)
    halo = blur_halo(blur_sigma)
    weights = cell_weights(blur_sigma, f)
    fine_width = (width + 2 * halo) * f
    rows_per_strip = max(1, _FINE_CELLS_PER_STRIP // (fine_width * f) - 2 * halo)
    x_origin = x_start - halo  # centre of the first fine grid's left pixel
    if speckles.shape is None:
        extent_y = speckles.radius
        extent_x = speckles.radius
    else:
        extent_x = np.hypot(speckles.shape[:, 0, 0], speckles.shape[:, 0, 1])
        extent_y = np.hypot(speckles.shape[:, 1, 0], speckles.shape[:, 1, 1])
    across = ((speckles.x + extent_x > x_origin - 0.5) & (speckles.x - extent_x < x_origin + width + 2 * halo - 0.5))
    strips = list(range(0, height, rows_per_strip))
    image = np.empty((height, width))
    column_matrix = _decimation_matrix(weights, f, width)
    row_matrices: dict = {}
    for number, first in enumerate(strips):
        count = min(rows_per_strip, height - first)
        y_origin = y_start + first - halo
        index = np.flatnonzero(across & (speckles.y + extent_y > y_origin - 0.5)
                               & (speckles.y - extent_y < y_origin + count + 2 * halo - 0.5))
        fine = render_coverage(_scaled(speckles, index, f, x_origin, y_origin), width=fine_width,
                               height=(count + 2 * halo) * f, row_intervals=True)
        if count not in row_matrices:
            row_matrices[count] = _decimation_matrix(weights, f, count)
        rows = row_matrices[count] @ fine  # (count, fine_width): out[j] = sum_d w_d fine[f j + d]
        image[first:first + count] = (column_matrix @ rows.T).T
        if progress is not None:
            progress(number + 1, len(strips))
    np.clip(image, 0.0, 1.0, out=image)
    return image
