"""Figures without pyplot state, and images made ready to draw under colours."""

from __future__ import annotations

import numpy as np

from dicpipe.errors import ParameterError


def new_figure(**options):
    """A matplotlib Figure (no pyplot state, nothing to close), or one sentence saying how to install it.

    Imported here, not at the top of the module, on purpose: matplotlib is optional and
    heavy, and ``--help`` and usage errors must stay fast (tests/unit/test_startup.py).
    """
    try:
        from matplotlib.figure import Figure
    except ImportError:
        msg = "Plots need matplotlib, which is not installed; install it with pip install 'dicpipe[plot]'."
        raise ParameterError(msg) from None
    return Figure(**options)


def gray8(image: np.ndarray) -> np.ndarray:
    """The image as 8-bit grey levels, its 0.5-99.5 percentiles stretched to 0-255 (flat: mid-grey)."""
    base = np.asarray(image, dtype=np.float64)
    lo, hi = np.percentile(base, [0.5, 99.5])
    if hi - lo <= 1e-9 * max(abs(hi), 1.0):
        return np.full(base.shape, 128, np.uint8)
    return np.clip((base - lo) / (hi - lo) * 255.0, 0, 255).astype(np.uint8)
