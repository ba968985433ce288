"""Image sampling at sub-pixel positions: the only image-sampling code of the correlator.

An :class:`Interpolant` is built once per deformed image by :func:`build_interpolant` and
then sampled at float positions (x = column, y = row, pixel centre (0, 0); see
docs/conventions.md) with :meth:`Interpolant.sample`. Every method but ``bspline7`` evaluates
through ``cv2.remap`` (OpenCV >= 5 evaluates linear and cubic interpolation at the exact float
position; OpenCV 4.x snapped positions to 1/32 px, which ``tests/unit/test_interp.py``
would catch).

Methods (``INTERPOLATIONS``; the bias figures come from ``benchmarks/bench_interp_bias.py``,
see ``docs/extended-dic.md``):

``"auto"`` (default)
    Builds ``AUTO_GRID`` (``bspline5-up6``), or ``AUTO_LARGE`` (``bspline5``) for an image
    beyond that grid's size limit; :mod:`dicpipe.correlate.polish` then decides from a trial
    whether every point takes one more Gauss-Newton step with ``bspline7``.
``"bspline7"``
    Exact septic B-spline (:func:`septic_interpolant`): 8 x 8 taps per value summed in float64
    by a compiled loop (:func:`dicpipe.correlate.icgn_kernels.sample_septic`), about 4-6 times
    the grid's sampling time; IC-GN bias at most 2.9e-6 px. Memory: 8 bytes per pixel.
``"bspline5-up6"``, ``"bspline5-up4"``, ``"bspline5-up8"``
    The image is represented by its quintic B-spline (coefficients by
    :func:`bspline_coefficients`, mirror boundary), evaluated once on a grid 6 (4, 8)
    times finer than the pixels; the correlator then samples that grid bilinearly, at
    ``cv2.remap`` speed. Memory: 36 (16, 64) float32 values per pixel, 145 MB (64, 258 MB)
    for 1000 x 1000. Measured IC-GN bias at most 8.1e-5 px (1.9e-4, 5.0e-5): the 6x grid is
    the smallest that keeps the 2e-4 px accuracy target with a margin. OpenCV limits a
    ``remap`` source to 32766 px a side, so these methods refuse images wider than about
    5457 (8188, 4092) px.
``"bspline3"``, ``"bspline5"``
    Exact cubic / quintic B-spline interpolation. Because B-spline weights are positive,
    each pair of neighbouring taps along an axis is one linear fetch at a shifted position
    (Sigg & Hadwiger 2005), so a cubic B-spline is 2 x 2 = 4 bilinear ``cv2.remap`` fetches
    and a quintic one 3 x 3 = 9, plus the weight arithmetic in NumPy (bias at most 5.7e-4 px
    for the cubic, 3.8e-5 px for the quintic B-spline; 4-6 times slower than the up-sampled
    grids).
``"linear"``, ``"cubic"``
    Plain ``cv2.remap`` ``INTER_LINEAR`` and ``INTER_CUBIC`` (Keys' kernel with a = -0.75,
    which does not reproduce quadratics and biases sub-pixel positions; kept for
    comparison only).

References
----------
M. Unser, "Splines: a perfect fit for signal and image processing", IEEE Signal Processing
Magazine 16(6), 22-38, 1999. doi:10.1109/79.799930

C. Sigg and M. Hadwiger, "Fast third-order texture filtering", in GPU Gems 2, ch. 20,
Addison-Wesley, 2005.

R. G. Keys, "Cubic convolution interpolation for digital image processing", IEEE Trans.
ASSP 29(6), 1153-1160, 1981. doi:10.1109/TASSP.1981.1163711
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import functools
import math

import cv2
import numpy as np

from dicpipe.errors import ParameterError
from dicpipe.io.images import check_image_array
from dicpipe.settings import CORRELATE, INTERPOLATIONS

DEFAULT_INTERPOLATION = CORRELATE.default("interpolation")  # declared in dicpipe.settings
# What "auto" samples while Gauss-Newton iterates (dicpipe.correlate.polish may add a last step
# with the exact septic spline).
AUTO_GRID = "bspline5-up6"
# ... and for an image too large for that grid (wider than about 5457 px): the exact quintic spline
# that the grid samples.
AUTO_LARGE = "bspline5"


# cv2.remap refuses maps with a side of SHRT_MAX (32767) or more; tile below that.
_MAP_SIDE_LIMIT = 32767
_TILE_COLUMNS = 4096
# Margin (in original pixels) of the up-sampled grid beyond the outermost pixel centres.
_UPSAMPLE_MARGIN = 2


def _bspline5_weights(t: np.ndarray) -> list[np.ndarray]:
    """Weights of the six quintic B-spline taps at offsets -2..3 for fractions t in [0, 1)."""
    s = 1.0 - t
    t2, s2 = t * t, s * s
    t5, s5 = t2 * t2 * t, s2 * s2 * s
    one_t = 1.0 + t
    one_s = 1.0 + s
    w0 = s5 / 120.0
    w5 = t5 / 120.0
    w1 = ((one_s * one_s) ** 2 * one_s - 6.0 * s5) / 120.0  # beta5(t + 1)
    w4 = ((one_t * one_t) ** 2 * one_t - 6.0 * t5) / 120.0  # beta5(2 - t)
    # Inner taps from the partition of unity and the first moment: stable, no cancellation
    # of large terms. sum(w) = 1 and sum(w_k * (k - t)) = 0 for offsets k = -2..3.
    rest = 1.0 - (w0 + w1 + w4 + w5)
    moment = -(w0 * (-2.0 - t) + w1 * (-1.0 - t) + w4 * (2.0 - t) + w5 * (3.0 - t))
    # w2 * (0 - t) + w3 * (1 - t) = moment and w2 + w3 = rest
    w3 = moment + t * rest
    w2 = rest - w3
    return [w0, w1, w2, w3, w4, w5]


def _bspline3_weights(t: np.ndarray) -> list[np.ndarray]:
    """Weights of the four cubic B-spline taps at offsets -1..2 for fractions t in [0, 1)."""
    s = 1.0 - t
    w0 = s * s * s / 6.0
    w3 = t * t * t / 6.0
    w1 = 2.0 / 3.0 - t * t * (1.0 - 0.5 * t)  # beta3(t)
    w2 = 1.0 - w0 - w1 - w3
    return [w0, w1, w2, w3]


_FIRST_TAP = {3: -1, 5: -2}
_WEIGHTS = {3: _bspline3_weights, 5: _bspline5_weights}


def _remap(source: np.ndarray, map_x: np.ndarray, map_y: np.ndarray, flags: int) -> np.ndarray:
    """``cv2.remap`` of any number of positions, tiled below OpenCV's map-size limit."""
    if map_x.ndim == 2 and max(map_x.shape) < _MAP_SIDE_LIMIT and map_x.size > 0:
        return cv2.remap(
            source,
            np.ascontiguousarray(map_x, dtype=np.float32),
            np.ascontiguousarray(map_y, dtype=np.float32),
            flags,
            borderMode=cv2.BORDER_REFLECT_101,
        )
    flat_x = np.ascontiguousarray(map_x, dtype=np.float32).ravel()
    flat_y = np.ascontiguousarray(map_y, dtype=np.float32).ravel()
    count = flat_x.size
    out = np.empty(count, dtype=np.float32)
    block = _TILE_COLUMNS * (_MAP_SIDE_LIMIT - 1)
    for start in range(0, count, block):
        stop = min(start + block, count)
        length = stop - start
        rows = -(-length // _TILE_COLUMNS)
        padded = rows * _TILE_COLUMNS
        tile_x = np.zeros(padded, dtype=np.float32)
        tile_y = np.zeros(padded, dtype=np.float32)
        tile_x[:length] = flat_x[start:stop]
        tile_y[:length] = flat_y[start:stop]
        values = cv2.remap(
            source,
            tile_x.reshape(rows, _TILE_COLUMNS),
            tile_y.reshape(rows, _TILE_COLUMNS),
            flags,
            borderMode=cv2.BORDER_REFLECT_101,
        )
        out[start:stop] = values.ravel()[:length]
    return out.reshape(map_x.shape)


def _upsample_axis(coefficients: np.ndarray, factor: int, margin: int, axis: int) -> np.ndarray:
    """Evaluate a quintic B-spline (given by its coefficients) along one axis every 1/factor px.

    The output samples lie at positions ``-margin + q / factor`` for
    ``q = 0 .. factor * (n - 1 + 2 * margin)``; coefficients are mirror-extended. The work
    is done in float32, in blocks along the other axis, so that the peak memory stays near
    the size of the float32 output.
    """
    data = np.moveaxis(coefficients, axis, 0)
    n = data.shape[0]
    pad = margin + 3
    n_out = factor * (n - 1 + 2 * margin) + 1
    out = np.empty((n_out,) + data.shape[1:], dtype=np.float32)
    phase_weights = [[np.float32(w) for w in _bspline5_weights(np.array(p / factor))] for p in range(factor)]
    other = data.shape[1] if data.ndim > 1 else 1
    block = max(1, (1 << 22) // max(1, n_out))
    for start in range(0, other, block):
        stop = min(other, start + block)
        part = data[:, start:stop] if data.ndim > 1 else data
        extended = np.pad(part, [(pad, pad)] + [(0, 0)] * (part.ndim - 1), mode="reflect").astype(np.float32)
        target = out[:, start:stop] if data.ndim > 1 else out
        if extended.ndim == 1:
            extended = extended[:, None]
            target = target[:, None]
        for phase in range(factor):
            # output q = factor * j + phase sits at x = -margin + j + phase / factor, and its
            # taps at -margin + j + d for d = -2 .. 3: a 6-tap correlation along axis 0,
            # dst[i] = sum_t w_t extended[i + t] (OpenCV, kernel anchored at its first tap),
            # read from i = pad - margin - 2 on; the rows it reads never reach the border.
            n_phase = len(range(phase, n_out, factor))
            kernel = np.asarray(phase_weights[phase], dtype=np.float32).reshape(6, 1)
            first = pad - margin - 2
            rows = extended[first:first + n_phase + 5]
            filtered = cv2.filter2D(rows, -1, kernel, anchor=(0, 0), borderType=cv2.BORDER_CONSTANT)
            target[phase::factor] = filtered[:n_phase]
    return np.moveaxis(out, 0, axis)


@dataclass(frozen=True, eq=False)
class Interpolant:
    """A deformed image prepared for sampling at float positions.

    Build it with :func:`build_interpolant`. ``x_range`` and ``y_range`` give the domain in
    which samples are meaningful: the area covered by the image's pixels,
    ``[-0.5, width - 0.5] x [-0.5, height - 0.5]``; positions outside it belong to no pixel
    (the correlator flags such points LEFT_IMAGE). Inside it, the boundary is handled by
    mirror extension of the B-spline coefficients (whole-sample symmetric, ``scipy.ndimage``'s
    mode ``"mirror"``).

    Attributes
    ----------
    method : str
        One of ``INTERPOLATIONS``.
    shape : tuple of int
        (height, width) of the image.
    """

    method: str
    shape: tuple[int, int]
    _source: np.ndarray = field(repr=False)
    _scale: float = 1.0
    _offset: float = 0.0
    _border: float = 0.0
    _origin: tuple[int, int] = (0, 0)  # "bspline7": (column, row) of the image where _source starts

    @property
    def x_range(self) -> tuple[float, float]:
        return (-0.5 + self._border, self.shape[1] - 0.5 - self._border)

    @property
    def y_range(self) -> tuple[float, float]:
        return (-0.5 + self._border, self.shape[0] - 0.5 - self._border)

    def without_border(self, pixels: int) -> "Interpolant":
        """The same interpolant whose domain excludes ``pixels`` pixels along each image edge.

        For an image whose outer pixels are not measurements of the specimen, e.g. those a
        prefilter computed partly from reflected pixels: the domain becomes the pixel
        centres ``pixels .. width - 1 - pixels`` (likewise in y).
        """
        if pixels <= 0:
            return self
        return replace(self, _border=float(pixels) + 0.5)

    @property
    def nbytes(self) -> int:
        """Memory held by the interpolant's arrays."""
        return int(self._source.nbytes)

    @property
    def grid_transform(self) -> tuple[float, float]:
        """``(scale, offset)``: position ``x`` in pixels is ``scale * x + offset`` on the sampled grid.

        (1, 0) except for the up-sampled methods. A caller that builds its sample
        positions itself can fold this into them and call :meth:`sample_grid`, saving
        two passes over the positions.
        """
        return (self._scale, self._offset)

    def sample_grid(self, grid_x: np.ndarray, grid_y: np.ndarray) -> np.ndarray:
        """Like :meth:`sample`, with positions already transformed by :attr:`grid_transform`."""
        if self.method.startswith("bspline5-up"):
            return _remap(self._source, grid_x, grid_y, cv2.INTER_LINEAR)
        if self.method == "bspline7":
            return self._sample_septic(grid_x, grid_y)
        return self.sample(grid_x, grid_y)

    def sample(self, map_x: np.ndarray, map_y: np.ndarray) -> np.ndarray:
        """Values of the image at positions ``(map_x, map_y)``.

        Parameters
        ----------
        map_x, map_y : ndarray, float32, same shape (any; 2-D is fastest)
            Column and row positions in pixels (pixel centre (0, 0)).

        Returns
        -------
        ndarray of float32, the shape of ``map_x``
        """
        map_x = np.asarray(map_x, dtype=np.float32)
        map_y = np.asarray(map_y, dtype=np.float32)
        if map_x.shape != map_y.shape:
            msg = f"map_x and map_y must have the same shape, got {map_x.shape} and {map_y.shape}."
            raise ParameterError(msg)
        method = self.method
        if method == "linear":
            return _remap(self._source, map_x, map_y, cv2.INTER_LINEAR)
        if method == "cubic":
            return _remap(self._source, map_x, map_y, cv2.INTER_CUBIC)
        if method.startswith("bspline5-up"):
            scale, offset = np.float32(self._scale), np.float32(self._offset)
            return _remap(self._source, map_x * scale + offset, map_y * scale + offset, cv2.INTER_LINEAR)
        if method == "bspline7":
            return self._sample_septic(map_x, map_y)
        return self._sample_bspline(map_x, map_y, 3 if method == "bspline3" else 5)

    def _sample_septic(self, map_x: np.ndarray, map_y: np.ndarray) -> np.ndarray:
        # compiled (numba): 64 taps per value in float64, no fetch positions rounded to float32
        from dicpipe import threads
        from dicpipe.correlate import kernel_loader

        kernel_loader.wait_for_kernels()
        from dicpipe.correlate import icgn_kernels

        threads.apply_numba_budget()
        shape = np.shape(map_x)
        columns = shape[-1] if len(shape) else 1
        grid_x = np.ascontiguousarray(map_x, dtype=np.float32).reshape(-1, columns)
        grid_y = np.ascontiguousarray(map_y, dtype=np.float32).reshape(-1, columns)
        out = np.empty(grid_x.shape, dtype=np.float64)
        icgn_kernels.sample_septic(self._source, self._origin[0], self._origin[1], grid_x, grid_y, out)
        return out.astype(np.float32).reshape(shape)

    def _sample_bspline(self, map_x: np.ndarray, map_y: np.ndarray, order: int) -> np.ndarray:
        # Pairs of neighbouring taps (weights a, b >= 0) are one linear fetch at
        # k + b / (a + b) with weight a + b. Weights and in-cell offsets are computed in
        # float32 (errors ~1e-7); the offset is added to the exact integer part last, so a
        # fetch position is rounded once, like the float32 map itself.
        first = _FIRST_TAP[order]
        fetch_x, weight_x = self._pair_fetches(map_x, order, first)
        fetch_y, weight_y = self._pair_fetches(map_y, order, first)
        out = np.zeros(map_x.shape, dtype=np.float32)
        row = np.empty(map_x.shape, dtype=np.float32)
        for fy, wy in zip(fetch_y, weight_y):
            row.fill(0.0)
            for fx, wx in zip(fetch_x, weight_x):
                row += wx * _remap(self._source, fx, fy, cv2.INTER_LINEAR)
            out += wy * row
        return out

    @staticmethod
    def _pair_fetches(positions: np.ndarray, order: int, first: int):
        positions = np.asarray(positions, dtype=np.float32)
        base = np.floor(positions)
        frac = positions - base  # exact
        weights = _WEIGHTS[order](frac)
        fetches, pair_weights = [], []
        for pair in range(len(weights) // 2):
            a, b = weights[2 * pair], weights[2 * pair + 1]
            total = a + b
            offset = b / total
            offset += np.float32(first + 2 * pair)
            offset += base
            fetches.append(offset)
            pair_weights.append(total)
        return fetches, pair_weights


# The B-spline sampled at the integers (Unser 1999, table I): the image is this kernel
# convolved with the coefficients, so the coefficients are the image filtered by its inverse.
_BSPLINE_AT_INTEGERS = {3: (1.0 / 6.0, 4.0 / 6.0, 1.0 / 6.0),
                        5: (1.0 / 120.0, 26.0 / 120.0, 66.0 / 120.0, 26.0 / 120.0, 1.0 / 120.0),
                        7: tuple(v / 5040.0 for v in (1.0, 120.0, 1191.0, 2416.0, 1191.0, 120.0, 1.0))}
# Half-length of the inverse filter kept: its taps decay as |z1|^k (z1 = sqrt(3) - 2 for the
# cubic, -0.4306 for the quintic, -0.5353 for the septic spline), so the first tap left out is
# below 1e-17 of the centre one for double precision and below 1e-10 (float32 resolves 6e-8)
# for coefficients that are stored as float32 (``single``; the septic spline's are float64, but
# to 4e-12 only).
_INVERSE_HALF_LENGTH = {(3, False): 30, (5, False): 48, (7, False): 72, (3, True): 18, (5, True): 28, (7, True): 42}




def _pole(w: float) -> float:
    """The root inside the unit circle of ``z + 1/z = w`` (w < -2), without cancellation."""
    return 2.0 / (w - math.sqrt(w * w - 4.0))


# The poles of the direct B-spline filter inside the unit circle (Unser 1999, table II): with
# w = z + 1/z, the sampled cubic spline z + 4 + 1/z vanishes at w = -4, the quintic one
# z^2 + 26 z + 66 + 26/z + 1/z^2 at w^2 + 26 w + 64 = 0, the septic one at
# w^3 + 120 w^2 + 1188 w + 2176 = 0 (its three poles, to double precision, from the same table).
_POLES = {3: (_pole(-4.0),), 5: (_pole(-13.0 + math.sqrt(105.0)), _pole(-13.0 - math.sqrt(105.0))),
          7: (-0.5352804307964382, -0.12255461519232669, -0.009148694809608277)}


@functools.lru_cache(maxsize=None)
def _inverse_bspline_filter(order: int, single: bool = False) -> np.ndarray:
    """Taps ``-K .. K`` of the direct B-spline filter (the inverse of the sampled B-spline).

    The impulse response of the filter's causal and anti-causal first-order recursions, one
    pair per pole (Unser 1999, section III), run over a unit impulse in the middle of a line
    eight times longer than the kept taps, whose ends are then far below double-precision
    resolution at the centre. Plain loops over a few hundred samples: no LAPACK solve, whose
    thread pool costs a command a large part of a second on a loaded machine.
    """
    half = _INVERSE_HALF_LENGTH[order, single]
    n = 8 * half + 1
    response = [0.0] * n
    response[n // 2] = 1.0
    for pole in _POLES[order]:
        gain = (1.0 - pole) * (1.0 - 1.0 / pole)
        response = [gain * value for value in response]
        for k in range(1, n):  # causal: c+[k] = s[k] + z c+[k-1]
            response[k] += pole * response[k - 1]
        response[n - 1] *= pole / (pole * pole - 1.0)
        for k in range(n - 2, -1, -1):  # anti-causal: c-[k] = z (c-[k+1] - c+[k])
            response[k] = pole * (response[k + 1] - response[k])
    return np.ascontiguousarray(response[n // 2 - half : n // 2 + half + 1])


def bspline_coefficients(image: np.ndarray, *, order: int = 5, single: bool = False) -> np.ndarray:
    """B-spline coefficients of an image (mirror boundary), float64.

    The direct B-spline transform (Unser 1999, doi:10.1109/79.799930) applied along each
    axis as a finite filter (the inverse filter's taps) over the whole-sample symmetric
    extension of the image, which is the mirror-boundary recursive filter of
    ``scipy.ndimage.spline_filter(mode="mirror")`` to double precision
    (``tests/unit/test_interp.py``); done with ``cv2.sepFilter2D`` so that a command loads no
    SciPy ndimage, a large part of its start-up (``benchmarks/bench_startup.py``). With
    ``single``, to about 1e-9 of the image's largest value only (white noise, the worst case),
    by a filter 40 % shorter: for coefficients (or gradients) that are then stored as float32,
    whose resolution is 6e-8.
    """
    taps = _inverse_bspline_filter(order, single)
    half = taps.size // 2
    values = np.asarray(image, dtype=np.float64)
    # numpy's "reflect" is the whole-sample symmetric extension, repeated for short sides
    extended = np.pad(values, half, mode="reflect")
    filtered = cv2.sepFilter2D(extended, cv2.CV_64F, taps, taps, borderType=cv2.BORDER_CONSTANT)
    return np.ascontiguousarray(filtered[half:-half, half:-half])


def build_interpolant(image: np.ndarray, method: str = DEFAULT_INTERPOLATION) -> Interpolant:
    """Prepare a (deformed) image for sub-pixel sampling.

    Parameters
    ----------
    image : ndarray, 2-D
        Grey levels (any real dtype; converted to float32/float64 internally).
    method : str
        One of ``INTERPOLATIONS``; default ``DEFAULT_INTERPOLATION``.

    Returns
    -------
    Interpolant

    Examples
    --------
    >>> import numpy as np
    >>> ramp = np.add.outer(np.arange(40.0), 2 * np.arange(40.0))  # f = y + 2 x
    >>> interp = build_interpolant(ramp, "bspline3")
    >>> round(float(interp.sample(np.array([[20.25]]), np.array([[19.5]]))[0, 0]), 3)
    60.0
    """
    if method not in INTERPOLATIONS:
        msg = f"interpolation must be one of {', '.join(INTERPOLATIONS)}, got {method!r}."
        raise ParameterError(msg)
    array = check_image_array(image, "image to interpolate", min_side=4)
    shape = (int(array.shape[0]), int(array.shape[1]))
    if method == "auto":  # the grid; dicpipe.correlate.polish decides on the exact spline's last step
        method = AUTO_GRID if _fits_remap(shape, AUTO_GRID) else AUTO_LARGE
    if method in ("linear", "cubic"):
        return Interpolant(method, shape, np.ascontiguousarray(array, dtype=np.float32))
    if method == "bspline7":
        return septic_interpolant(array)
    if method in ("bspline3", "bspline5"):
        order = 3 if method == "bspline3" else 5
        coefficients = bspline_coefficients(array, order=order, single=True).astype(np.float32)
        return Interpolant(method, shape, coefficients)
    factor = int(method.removeprefix("bspline5-up"))
    margin = _UPSAMPLE_MARGIN
    up_shape = _upsampled_shape(shape, method)
    if not _fits_remap(shape, method):
        msg = (
            f"interpolation {method!r} would need a {up_shape[0]} x {up_shape[1]} up-sampled image, "
            f"beyond OpenCV's 32767 px limit; use 'bspline3' or 'bspline5' for an image of {shape[0]} x {shape[1]}."
        )
        raise ParameterError(msg)
    coefficients = bspline_coefficients(array, order=5, single=True).astype(np.float32)
    rows_fine = _upsample_axis(coefficients, factor, margin, 1)  # (height, fine width)
    del coefficients
    fine = np.ascontiguousarray(_upsample_axis(rows_fine, factor, margin, 0))
    return Interpolant(method, shape, fine, float(factor), float(factor * margin))


def _upsampled_shape(shape: tuple[int, int], method: str) -> list[int]:
    factor = int(method.removeprefix("bspline5-up"))
    return [factor * (n - 1 + 2 * _UPSAMPLE_MARGIN) + 1 for n in shape]


def _fits_remap(shape: tuple[int, int], method: str) -> bool:
    """Whether an up-sampled method's grid stays below OpenCV's ``remap`` limit for an image of ``shape``."""
    return max(_upsampled_shape(shape, method)) < _MAP_SIDE_LIMIT


def septic_interpolant(image: np.ndarray, window: tuple[int, int, int, int] | None = None) -> Interpolant:
    """The exact septic B-spline interpolant of an image, or of a window of it.

    Parameters
    ----------
    image : ndarray, 2-D
    window : (x0, y0, x1, y1), optional
        Columns ``x0 .. x1 - 1`` and rows ``y0 .. y1 - 1``: the coefficients are computed
        over this window only (mirror-extended at its edges), so samples agree with the whole
        image's spline to about 2e-9 of the grey levels' range where the window extends at least
        ``SEPTIC_WINDOW_MARGIN`` px beyond their taps (the coefficients' dependence on a pixel
        decays as 0.535^distance), and exactly at the image's own edges. The domain
        (``x_range``, ``y_range``) stays the whole image's.

    Returns
    -------
    Interpolant
        Method ``"bspline7"``; sampled by a compiled loop
        (:func:`dicpipe.correlate.icgn_kernels.sample_septic`), 8 x 8 taps per value.
    """
    array = check_image_array(image, "image to interpolate", min_side=4)
    shape = (int(array.shape[0]), int(array.shape[1]))
    x0, y0, x1, y1 = window if window is not None else (0, 0, shape[1], shape[0])
    x0, y0, x1, y1 = max(0, int(x0)), max(0, int(y0)), min(shape[1], int(x1)), min(shape[0], int(y1))
    if x1 - x0 < 4 or y1 - y0 < 4:
        raise ParameterError(f"the septic B-spline's window must be at least 4 x 4 px inside the image, got {window}.")
    coefficients = bspline_coefficients(array[y0:y1, x0:x1], order=7, single=True)
    return Interpolant("bspline7", shape, coefficients, _origin=(x0, y0))


# A window of septic_interpolant reproduces the whole image's spline to 0.535^32 = 2e-9 of the
# grey levels' range at this distance from its edges.
SEPTIC_WINDOW_MARGIN = 32


def reference_gradients(image: np.ndarray, *, order: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """Intensity gradients at the pixel centres, from the image's B-spline.

    The derivative of the interpolating B-spline at the knots: for the quintic spline
    ``df/dx(i) = 5/12 (c[i+1] - c[i-1]) + 1/24 (c[i+2] - c[i-2])`` along each axis, with
    ``c`` the coefficients (Unser 1999); for the cubic one ``(c[i+1] - c[i-1]) / 2``.

    Parameters
    ----------
    image : ndarray, 2-D
    order : {3, 5}

    Returns
    -------
    grad_x, grad_y : ndarray of float32
        Derivatives along x (columns) and y (rows), grey levels per pixel.
    """
    if order not in (3, 5):
        msg = f"the B-spline order for gradients must be 3 or 5, got {order!r}."
        raise ParameterError(msg)
    coefficients = bspline_coefficients(image, order=order, single=True)  # the gradients are float32
    if order == 3:
        derivative = np.array([-0.5, 0.0, 0.5])
        sampling = np.array([1.0, 4.0, 1.0]) / 6.0
    else:
        derivative = np.array([-1.0 / 24.0, -5.0 / 12.0, 0.0, 5.0 / 12.0, 1.0 / 24.0])
        sampling = np.array([1.0, 26.0, 66.0, 26.0, 1.0]) / 120.0

    def along(kernel_x: np.ndarray, kernel_y: np.ndarray) -> np.ndarray:
        # cv2 correlates: out[i] = sum_j kernel[j] c[i + j - half], mirrored (whole-sample) at the edges
        return cv2.sepFilter2D(coefficients, cv2.CV_64F, kernel_x, kernel_y,
                               borderType=cv2.BORDER_REFLECT_101).astype(np.float32)

    return along(derivative, sampling), along(sampling, derivative)
