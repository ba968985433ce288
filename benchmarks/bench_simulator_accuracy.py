"""How the simulator's blur method limits DIC accuracy: discrete (filter after sampling) vs continuous.

Run: ``python benchmarks/bench_simulator_accuracy.py [--size 500] [--blurs 0.8 1.0] [--oversample 0]``.

For each blur sigma, blur method (``discrete``: Gaussian filter of the pixel-sampled
coverage; ``continuous``: Gaussian PSF on the continuous pattern integrated over each pixel,
:mod:`dicpipe.simulate.optics`) and field (translation 0.37/-0.21 px, 1 % uniaxial affine
strain, 0.5 degree rotation), it simulates a noise-free 16-bit pair (hard discs of
``--speckle`` L diameter and spacing, seed 7; rigid discs, and for the strain also discs
turned into the ellipses of the local map) and correlates it with
``correlate_pair`` (Extended DIC: subset 31, step 10, the correlator's default interpolant;
Basic DIC: subset 31, step 10). It prints the RMS errors of u and v (px) at valid interior
points (subset centre at least one subset size from every image edge) against the exact truth
``pair.field.evaluate(x, y)``, and the simulation time. Timings are wall times on a shared
2-core machine (pessimistic).
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from dicpipe.correlate import CorrelateOptions, correlate_pair
from dicpipe.simulate import simulate_from_options

# (label, field, params, speckle motion). Rigid discs under a strain are not an affine image of
# the reference (the discs keep their shape), so the affine case is also run with "deform"
# (discs become the ellipses of the local map): only that one is a fair test of the pattern.
FIELDS = {
    "translation": ("translation 0.37/-0.21", "translation", {"u": 0.37, "v": -0.21}, "rigid"),
    "affine-rigid": ("affine exx 1 %, rigid", "affine", {"exx": 0.01}, "rigid"),
    "affine": ("affine exx 1 %, deform", "affine", {"exx": 0.01}, "deform"),
    "rotation": ("rotation 0.5 deg", "rotation", {"angle": 0.5}, "rigid"),
}


def rms_errors(pair, result, *, margin: float) -> tuple[float, float, int]:
    """RMS of u and v errors at valid points at least ``margin`` px from every edge."""
    height, width = pair.reference.shape
    inside = ((result.x >= margin) & (result.x <= width - 1 - margin) & (result.y >= margin)
              & (result.y <= height - 1 - margin))
    chosen = result.valid & inside
    truth = pair.field.evaluate(result.x[chosen], result.y[chosen])
    error_u = result.u[chosen] - truth.u
    error_v = result.v[chosen] - truth.v
    return float(np.sqrt(np.mean(error_u ** 2))), float(np.sqrt(np.mean(error_v ** 2))), int(chosen.sum())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=500)
    parser.add_argument("--speckle", type=float, default=0.016, help="speckle size = spacing, fraction of L")
    parser.add_argument("--blurs", type=float, nargs="+", default=[0.8, 1.0])
    parser.add_argument("--oversample", type=int, default=0, help="cells per pixel (0 = automatic)")
    parser.add_argument("--methods", nargs="+", default=["discrete", "continuous"])
    parser.add_argument("--fields", nargs="+", default=list(FIELDS), choices=list(FIELDS))
    args = parser.parse_args()
    print(f"# simulator blur vs DIC accuracy: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"numpy {np.__version__}; {args.size} px, speckles {args.speckle} L = {args.speckle * args.size:.1f} px, "
          "noise-free, 16-bit, seed 7, subset 31, step 10")
    print(f"{'blur':>5} {'method':<11} {'f':>3} {'field':<26} {'sim s':>6} {'ext u rms':>10} {'ext v rms':>10} "
          f"{'basic u rms':>11} {'basic v rms':>11} {'points':>6}")
    for blur in args.blurs:
        for method in args.methods:
            for label, field, params, motion in (FIELDS[name] for name in args.fields):
                start = time.perf_counter()
                pair = simulate_from_options(width=args.size, field=field, field_params=params, speckle_size=args.speckle,
                                     speckle_spacing=args.speckle, speckle_motion=motion, blur_sigma=blur, blur_method=method,
                                     blur_oversample=args.oversample, seed=7)
                seconds = time.perf_counter() - start
                oversample = pair.sidecar["camera"]["blur_oversample"]
                reference = pair.reference.astype(np.float32)
                deformed = pair.deformed.astype(np.float32)
                extended = correlate_pair(reference, deformed, CorrelateOptions(method="extended", subset_size=31,
                                                                                step=10))
                basic = correlate_pair(reference, deformed, CorrelateOptions(method="basic", subset_size=31, step=10))
                eu, ev, count = rms_errors(pair, extended, margin=31)
                bu, bv, _ = rms_errors(pair, basic, margin=31)
                print(f"{blur:5.2f} {method:<11} {oversample or '-':>3} {label:<26} {seconds:6.2f} {eu:10.2e} "
                      f"{ev:10.2e} {bu:11.2e} {bv:11.2e} {count:6d}", flush=True)


if __name__ == "__main__":
    main()
