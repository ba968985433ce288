"""Interpolation bias of every method in dicpipe.correlate.interp, against sub-pixel shift.

For each shift s = 0, 0.05, ..., 1 px along x the deformed image is the speckle pattern
evaluated in closed form at x - s (Gaussian blobs, ``tests/unit/_blobs.py``: no interpolation
in the truth). Two measures per interpolation method:

1. value error: RMS of (interpolant of the reference sampled at x - s) - (exact deformed
   image), over the interior pixels, in % of the image's grey-level standard deviation;
2. IC-GN position error: the affine IC-GN (subset 31, default tolerance) started from the
   truth rounded to whole pixels; mean error of u (the bias) and RMS end-point error, px.

Usage::

    .venv/bin/python benchmarks/bench_interp_bias.py [--size 400] [--sigma 1.6] [--step 0.05]

Prints Markdown tables on stdout. Timings are not measured here (see bench_icgn.py).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "unit"))

from _blobs import blob_centres, render  # noqa: E402

from dicpipe.correlate.icgn import IcgnOptions, refine_points  # noqa: E402
from dicpipe.correlate.interp import INTERPOLATIONS, build_interpolant  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=400, help="image side, px")
    parser.add_argument("--sigma", type=float, default=1.6, help="blob standard deviation, px")
    parser.add_argument("--step", type=float, default=0.05, help="shift step, px")
    parser.add_argument("--point-step", type=int, default=8, help="grid step of the IC-GN points, px")
    parser.add_argument("--subset", type=int, default=31)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--methods", nargs="*", default=list(INTERPOLATIONS))
    args = parser.parse_args()

    shape = (args.size, args.size)
    density = 0.06 * (1.6 / args.sigma) ** 2
    blobs = blob_centres(shape, density=density, seed=args.seed)
    reference = render(shape, blobs, sigma=args.sigma)
    grey_std = float(reference.std())
    half = args.subset // 2
    margin = half + 4
    grid = np.arange(margin, args.size - margin, args.point_step, dtype=np.float64)
    X, Y = (a.ravel() for a in np.meshgrid(grid, grid))
    yy, xx = np.mgrid[0 : args.size, 0 : args.size].astype(np.float32)
    inner = (slice(margin, -margin), slice(margin, -margin))
    ref32 = reference.astype(np.float32)
    ref_interpolants = {m: build_interpolant(ref32, m) for m in args.methods}
    shifts = np.round(np.arange(0.0, 1.0 + 1e-9, args.step), 6)

    value_rms = {m: [] for m in args.methods}
    bias_u = {m: [] for m in args.methods}
    rms_pos = {m: [] for m in args.methods}
    start = time.perf_counter()
    for s in shifts:
        deformed = render(
            shape, blobs, sigma=args.sigma,
            forward=lambda X_, Y_, s=s: (np.full_like(X_, s), np.zeros_like(Y_)),
            inverse=lambda xd, yd, s=s: (xd - s, yd),
        )
        for m in args.methods:
            sampled = ref_interpolants[m].sample(xx - np.float32(s), yy)
            err = (sampled - deformed)[inner]
            value_rms[m].append(100.0 * np.sqrt(np.mean(err**2)) / grey_std)
            interpolant = build_interpolant(deformed.astype(np.float32), m)
            initial = np.zeros((X.size, 6))
            initial[:, 0] = np.round(s)
            out = refine_points(ref32, interpolant, X, Y, initial, IcgnOptions(subset_size=args.subset))
            eu = out.params[:, 0] - s
            ev = out.params[:, 1]
            bias_u[m].append(float(np.nanmean(eu)))
            rms_pos[m].append(float(np.sqrt(np.nanmean(eu**2 + ev**2))))
    elapsed = time.perf_counter() - start

    print(f"# Interpolation bias: {args.size} px blob speckle (sigma {args.sigma} px, grey std {grey_std:.3f}), "
          f"shift along x; IC-GN affine, subset {args.subset}, {X.size} points, initial = truth rounded")
    print()
    for title, table, fmt in (
        ("Value error, RMS in % of the grey-level std", value_rms, "{:.4f}"),
        ("IC-GN bias of u (mean error), px", bias_u, "{:+.1e}"),
        ("IC-GN RMS end-point error, px", rms_pos, "{:.1e}"),
    ):
        print(f"## {title}")
        print()
        print("| shift px | " + " | ".join(args.methods) + " |")
        print("|---:|" + "---:|" * len(args.methods))
        for i, s in enumerate(shifts):
            print(f"| {s:.2f} | " + " | ".join(fmt.format(table[m][i]) for m in args.methods) + " |")
        worst = [max(abs(v) for v in table[m]) for m in args.methods]
        print("| **max** | " + " | ".join(fmt.format(w) for w in worst) + " |")
        print()
    print(f"(run time {elapsed:.0f} s)")


if __name__ == "__main__":
    main()
