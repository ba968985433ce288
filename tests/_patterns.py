"""A closed-form speckle pattern shared by the correlator tests.

A sum of isotropic Gaussian blobs evaluated exactly at every pixel centre; ``shift``
moves every blob by ``(u, v)`` px, so the deformed image ``g(x) = f(x - u)`` is exact
(no interpolation enters the truth; docs/conventions.md's Lagrangian sign).
"""

from __future__ import annotations

import numpy as np


def blob_pattern(shape, *, shift=(0.0, 0.0), seed=0, sigma=2.0, density=0.05, margin=30):
    """Return the float64 blob pattern of ``shape`` (rows, cols), unnormalised."""
    rng = np.random.default_rng(seed)
    height, width = shape
    count = int(density * (height + 2 * margin) * (width + 2 * margin))
    cx = rng.uniform(-margin, width + margin, count) + shift[0]
    cy = rng.uniform(-margin, height + margin, count) + shift[1]
    amplitude = rng.uniform(0.5, 1.0, count)
    ex = np.exp(-(np.arange(width)[None, :] - cx[:, None]) ** 2 / (2 * sigma ** 2))
    ey = np.exp(-(np.arange(height)[None, :] - cy[:, None]) ** 2 / (2 * sigma ** 2))
    return ey.T @ (amplitude[:, None] * ex)
