"""The picture of a DIC Challenge star: measured and true amplitude against period.

Drawn with OpenCV from the ``challenge`` block of
:func:`dicpipe.score.challenge.star_challenge` (its curve, threshold, spatial
resolution, noise floor and MEI).
"""

from __future__ import annotations

from typing import Any

import numpy as np


def render_star_curve(block: dict[str, Any], *, width: int = 900, height: int = 520) -> np.ndarray:
    """A picture of measured and true amplitude against period, with the spatial resolution marked.

    Parameters
    ----------
    block : dict
        The ``challenge`` block of :func:`star_challenge`.
    width, height : int
        Size of the picture (px).

    Returns
    -------
    ndarray
        BGR uint8 picture drawn with OpenCV.
    """
    import cv2  # deferred: a usage error of dicpipe score loads no OpenCV (tests/unit/test_startup.py)

    canvas = np.full((height, width, 3), 255, np.uint8)
    left, right, top, bottom = 80, 30, 78, 60
    period = np.array([np.nan if v is None else v for v in block["curve"]["period"]], float)
    measured = np.array([np.nan if v is None else v for v in block["curve"]["measured_amplitude"]], float)
    amplitude = float(block["amplitude"])
    units = "px" if block["kind"] == "displacement" else ""
    scale = 1.0 if block["kind"] == "displacement" else 100.0  # strain drawn in %
    label = "amplitude of v (px)" if block["kind"] == "displacement" else "amplitude of dv/dy (%)"
    finite = np.isfinite(period) & np.isfinite(measured)
    p_min = float(np.nanmin(period)) if finite.any() else 0.0
    p_max = float(np.nanmax(period)) if finite.any() else 1.0
    if p_max <= p_min:
        p_max = p_min + 1.0
    y_max = 1.15 * amplitude * scale
    y_min = min(0.0, float(np.nanmin(measured[finite])) * scale) if finite.any() else 0.0

    def to_px(p, a):
        px = left + (p - p_min) / (p_max - p_min) * (width - left - right)
        py = top + (y_max - a) / (y_max - y_min) * (height - top - bottom)
        return int(round(px)), int(round(py))

    font = cv2.FONT_HERSHEY_SIMPLEX
    cv2.rectangle(canvas, (left, top), (width - right, height - bottom), (120, 120, 120), 1)
    for k in range(6):
        a = y_min + (y_max - y_min) * k / 5
        _, py = to_px(p_min, a)
        cv2.line(canvas, (left - 4, py), (left, py), (60, 60, 60), 1)
        cv2.putText(canvas, f"{a:.3g}", (8, py + 4), font, 0.4, (40, 40, 40), 1, cv2.LINE_AA)
    for k in range(6):
        p = p_min + (p_max - p_min) * k / 5
        px, _ = to_px(p, y_min)
        cv2.line(canvas, (px, height - bottom), (px, height - bottom + 4), (60, 60, 60), 1)
        cv2.putText(canvas, f"{p:.0f}", (px - 12, height - bottom + 18), font, 0.4, (40, 40, 40), 1, cv2.LINE_AA)
    cv2.putText(canvas, "period p(x) (px)", (width // 2 - 60, height - 18), font, 0.5, (20, 20, 20), 1, cv2.LINE_AA)
    cv2.putText(canvas, label, (8, top - 10), font, 0.45, (20, 20, 20), 1, cv2.LINE_AA)
    # truth and the threshold
    cv2.line(canvas, to_px(p_min, amplitude * scale), to_px(p_max, amplitude * scale), (40, 160, 40), 2, cv2.LINE_AA)
    threshold_level = block["threshold"] * amplitude * scale
    x0, yt = to_px(p_min, threshold_level)
    x1, _ = to_px(p_max, threshold_level)
    for xs in range(x0, x1, 12):
        cv2.line(canvas, (xs, yt), (min(xs + 6, x1), yt), (120, 120, 120), 1)
    # measured curve
    points = [to_px(p, a * scale) for p, a in zip(period[finite], measured[finite])]
    if len(points) >= 2:
        cv2.polylines(canvas, [np.array(points, np.int32).reshape(-1, 1, 2)], False, (180, 60, 20), 2, cv2.LINE_AA)
    for point in points[:: max(1, len(points) // 200)]:
        cv2.circle(canvas, point, 2, (180, 60, 20), -1, cv2.LINE_AA)
    resolution = block.get("spatial_resolution_px")
    if resolution is not None:
        px, _ = to_px(resolution, y_min)
        cv2.line(canvas, (px, top), (px, height - bottom), (30, 30, 200), 1, cv2.LINE_AA)
        cv2.putText(canvas, f"SR {resolution:.3g} px", (px + 4, top + 16), font, 0.45, (30, 30, 200), 1, cv2.LINE_AA)
    title = f"{block['name']}: measured (blue) vs true (green) amplitude; dashed {block['threshold']:g} x truth"
    cv2.putText(canvas, title[:110], (8, 20), font, 0.45, (20, 20, 20), 1, cv2.LINE_AA)
    nf = block.get("noise_floor")
    mei = block.get("mei")
    nf_units = units or "strain"
    sr_text = "-" if resolution is None else f"{resolution:.3g} px"
    nf_text = "-" if nf is None else f"{nf:.3g} {nf_units}"
    mei_text = "-" if mei is None else f"{mei:.3g} px^2"
    stats = f"spatial resolution {sr_text}; noise floor {nf_text}; MEI {mei_text}"
    cv2.putText(canvas, stats[:120], (8, 40), font, 0.45, (20, 20, 20), 1, cv2.LINE_AA)
    return canvas


__all__ = ["render_star_curve"]
