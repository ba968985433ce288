"""Checks of a correlate request that can be made before any work: options that cannot work.

Each is one sentence naming the option: a ``--seed-point`` outside the ROI (it would
silently be replaced by the nearest measurable point), and a ``--tolerance`` so small
that the float32 arithmetic of IC-GN (:mod:`dicpipe.correlate.icgn`) cannot reach it
(every point would end NOT_CONVERGED, with a warning that blames the images).
"""

from __future__ import annotations

from dicpipe.errors import ParameterError
from dicpipe.settings import DEFAULT_TOLERANCE

# Smallest --tolerance (px) accepted: the increments of IC-GN have a float32 noise floor, below
# which (nearly) no point converges; measured, with the command, in docs/faults.md.
MIN_TOLERANCE = 1e-6


def check_tolerance(tolerance) -> None:
    """Refuse a numeric tolerance below :data:`MIN_TOLERANCE` ('paper' and None pass)."""
    if tolerance is None or isinstance(tolerance, str):
        return
    if 0 < tolerance < MIN_TOLERANCE:
        msg = (f"--tolerance {tolerance:g} px cannot be reached: IC-GN computes in float32, whose rounding "
               f"alone moves the increments by more; give at least {MIN_TOLERANCE:g} px (default {DEFAULT_TOLERANCE:g}).")
        raise ParameterError(msg)


def check_seed_point(seed_point, roi, image_shape: tuple[int, int]) -> None:
    """Refuse a ``--seed-point`` outside the ROI (the whole image without ``--roi``).

    Parameters
    ----------
    seed_point : tuple of float or None
        ``(x, y)`` in pixels (x = column, y = row).
    roi : tuple of int or None
        ``(X0, Y0, X1, Y1)``, inclusive-exclusive.
    image_shape : tuple of int
        ``(height, width)`` of the images.
    """
    if seed_point is None:
        return
    height, width = image_shape
    x0, y0, x1, y1 = roi if roi is not None else (0, 0, width, height)
    x, y = seed_point
    if not (x0 <= x <= x1 - 1 and y0 <= y <= y1 - 1):
        where = f"the ROI (--roi {x0},{y0},{x1},{y1})" if roi is not None else f"the {width} x {height} px image"
        msg = (f"--seed-point {x:g},{y:g} lies outside {where}; give a point with x in [{x0}, {x1 - 1}] and "
               f"y in [{y0}, {y1 - 1}].")
        raise ParameterError(msg)
