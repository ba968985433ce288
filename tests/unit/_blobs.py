"""Exact synthetic speckle images for the interpolation and IC-GN tests and benchmarks.

The pattern is a sum of isotropic Gaussian blobs, evaluated in closed form at every pixel
centre. A deformed image is the same pattern evaluated at the exact reference position
``X(x')`` of each deformed pixel (the inverse of ``x' = X + u(X)``, solved by Newton's
method to 1e-12 px), so no interpolation enters the truth.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

Field = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


def blob_centres(shape, *, density=0.06, seed=0, margin=10.0):
    """Random blob centres and amplitudes covering ``shape`` (plus a margin)."""
    rng = np.random.default_rng(seed)
    height, width = shape
    area = (height + 2 * margin) * (width + 2 * margin)
    count = int(density * area)
    cx = rng.uniform(-margin, width - 1 + margin, count)
    cy = rng.uniform(-margin, height - 1 + margin, count)
    amplitude = rng.uniform(0.4, 1.0, count)
    return cx, cy, amplitude


def render(shape, blobs, *, sigma=1.6, inverse: Callable | None = None, forward: Field | None = None,
           background=0.1):
    """Evaluate the blob pattern on the pixel grid of ``shape``.

    ``inverse(xd, yd) -> (X, Y)`` maps deformed pixel centres to reference positions and
    ``forward(X, Y) -> (u, v)`` is the displacement (to find the pixels near each blob).
    Without them the reference image is rendered.
    """
    height, width = shape
    cx, cy, amp = blobs
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float64)
    if inverse is None:
        ref_x, ref_y = xx, yy
        fx, fy = cx, cy
    else:
        ref_x, ref_y = inverse(xx, yy)
        u, v = forward(cx, cy)
        fx, fy = cx + u, cy + v
    radius = int(np.ceil(5 * sigma)) + 2
    offsets = np.arange(-radius, radius + 1)
    ox, oy = np.meshgrid(offsets, offsets)
    cols = np.rint(fx)[:, None] + ox.ravel()[None, :]
    rows = np.rint(fy)[:, None] + oy.ravel()[None, :]
    ok = (cols >= 0) & (cols < width) & (rows >= 0) & (rows < height)
    blob_index = np.broadcast_to(np.arange(cx.size)[:, None], ok.shape)[ok]
    r = rows[ok].astype(np.int64)
    c = cols[ok].astype(np.int64)
    d2 = (ref_x[r, c] - cx[blob_index]) ** 2 + (ref_y[r, c] - cy[blob_index]) ** 2
    values = amp[blob_index] * np.exp(-d2 / (2 * sigma**2))
    image = np.bincount(r * width + c, weights=values, minlength=height * width).reshape(shape)
    return image + background


def invert(forward: Field, xd, yd, *, iterations=30):
    """Solve ``X + u(X) = xd`` by fixed-point/Newton-like iteration (smooth, small fields)."""
    X, Y = xd.copy(), yd.copy()
    for _ in range(iterations):
        u, v = forward(X, Y)
        X_new, Y_new = xd - u, yd - v
        if max(np.abs(X_new - X).max(), np.abs(Y_new - Y).max()) < 1e-13:
            return X_new, Y_new
        X, Y = X_new, Y_new
    return X, Y


def affine_field(u0, v0, dudx, dudy, dvdx, dvdy, centre):
    """Affine displacement about ``centre`` (x, y)."""
    cx, cy = centre

    def forward(X, Y):
        dx, dy = X - cx, Y - cy
        return u0 + dudx * dx + dudy * dy, v0 + dvdx * dx + dvdy * dy

    return forward


def pair(shape, forward: Field, *, sigma=1.6, seed=0, density=0.06):
    """Reference and deformed images (float64) of the blob pattern under ``forward``."""
    blobs = blob_centres(shape, density=density, seed=seed)
    reference = render(shape, blobs, sigma=sigma)
    deformed = render(
        shape, blobs, sigma=sigma, forward=forward, inverse=lambda xd, yd: invert(forward, xd, yd)
    )
    return reference, deformed
