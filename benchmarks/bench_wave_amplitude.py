"""The amplitude of a wave as the quadratic subset measures it, against the fourth-order model error.

A wave ``u = A sin(2 pi x / p)`` (A = 0.5 px, p = 100 px) on three renderings: the simulator's
discs moved rigidly and mapped to ellipses (``--speckle-motion rigid / deform``, 400 px, 16-bit,
blur 1 px), and exact Gaussian blobs (``tests/unit/_blobs.py``: the pattern evaluated at each
deformed pixel's reference position, no approximation). The quadratic subset with the exact
quintic spline (``--shape-function quadratic --interpolation bspline5``), subsets 21, 31 and 41,
step 5, measures the amplitude by least squares; the texture-free model error
(:func:`dicpipe.correlate.quadratic_error.quartic_response`) predicts
``A (1 + c4 (2 pi / p)^4)``.

The differences between subset sizes test the model error; the amplitude at the smallest
subset, less its small model error, is the amplitude the images carry::

    python benchmarks/bench_wave_amplitude.py
"""

from __future__ import annotations

import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from dicpipe.correlate import CorrelateOptions, correlate_pair  # noqa: E402
from dicpipe.correlate.quadratic_error import quartic_response  # noqa: E402
from dicpipe.simulate import simulate_from_options  # noqa: E402
from tests.unit._blobs import pair as blob_pair  # noqa: E402

AMPLITUDE, PERIOD, SIZE = 0.5, 100.0, 400


def wave(x, y):
    return AMPLITUDE * np.sin(2 * np.pi * x / PERIOD), np.zeros_like(y)


def renderings():
    for motion in ("rigid", "deform"):
        simulated = simulate_from_options(width=SIZE, speckle_size=0.015, speckle_spacing=0.015, blur_sigma=1.0,
                                          bit_depth=16, field="sinusoid", speckle_motion=motion, seed=5,
                                          field_params={"amplitude": AMPLITUDE, "period": PERIOD, "component": "u"})
        yield f"simulator, {motion} discs", simulated.reference, simulated.deformed
    reference, deformed = blob_pair((SIZE, SIZE), wave, sigma=1.6, seed=5)
    yield "exact Gaussian blobs", 50000 * reference, 50000 * deformed


def measured_amplitude(reference, deformed, subset_size):
    field = correlate_pair(np.asarray(reference, np.float32), np.asarray(deformed, np.float32),
                           CorrelateOptions(subset_size=subset_size, step=5, shape_function="quadratic",
                                            interpolation="bspline5"))
    chosen = field.valid & (field.x > 40) & (field.x < SIZE - 40)
    k = 2 * np.pi / PERIOD
    basis = np.stack([np.sin(k * field.x[chosen]), np.cos(k * field.x[chosen]), np.ones(chosen.sum())], axis=1)
    return float(np.linalg.lstsq(basis, field.u[chosen], rcond=None)[0][0])


def main() -> None:
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                            cwd=Path(__file__).resolve().parent).stdout.strip()
    print(f"# bench_wave_amplitude: {platform.machine()}, commit {commit}, {time.strftime('%Y-%m-%d', time.gmtime())}")
    k4 = (2 * np.pi / PERIOD) ** 4
    sizes = (21, 31, 41)
    print("| rendering | " + " | ".join(f"S = {s}: measured (predicted)" for s in sizes)
          + " | carried by the images |")
    print("| --- |" + " ---: |" * (len(sizes) + 1))
    for label, reference, deformed in renderings():
        cells, carried = [], None
        for size in sizes:
            predicted = 1 + quartic_response(size)[0] * k4
            amplitude = measured_amplitude(reference, deformed, size)
            carried = amplitude / predicted if carried is None else carried
            cells.append(f"{amplitude:.5f} ({AMPLITUDE * predicted:.5f})")
        print(f"| {label} | " + " | ".join(cells) + f" | {carried:.5f} |")


if __name__ == "__main__":
    main()
