"""Speed of ``simulate``: the paper's presets, rigid and deform speckles, and where the time goes.

Run: ``python benchmarks/bench_simulate.py [--repeats N] [--accuracy] [--blur-accuracy] [--blur-only]``.
Prints a table (stdout) of wall times: minimum and median over the repeats (the continuous-blur cases run
``max(1, N // 5)`` times, each beside the same pair rendered over the whole fine grid, the method
before cells were rendered only in partly covered pixels); ``--blur-only`` runs only those;
``--accuracy`` adds the coverage's accuracy (union areas against the two-disc lens formula, and
the disc and ellipse code paths against each other on the paper-500 pattern); ``--blur-accuracy``
the continuous blur's quadrature error against a finer one. The target is the paper-2000 pair (both images
rendered, rigid discs) in <= 2 s on a 2-core machine. Timings depend on what else runs on the
machine; the figures in the README were measured while other jobs shared its two cores, so they
are pessimistic.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import platform
import statistics
import time

import numpy as np

from dicpipe.simulate import make_field, simulate_from_options
from dicpipe.simulate.camera import Camera, expose
from dicpipe.simulate.render import render_coverage
from dicpipe.simulate.speckle import deformed_speckles, make_speckles


def _time(function, repeats):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return min(times), statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--accuracy", action="store_true", help="Also measure the coverage's accuracy.")
    parser.add_argument("--blur-accuracy", action="store_true",
                        help="Also measure the continuous blur's error against a finer quadrature.")
    parser.add_argument("--blur-only", action="store_true", help="Time only the continuous-blur cases.")
    args = parser.parse_args()
    if args.accuracy:
        accuracy()
    if args.blur_accuracy:
        blur_accuracy()
    print(f"# dicpipe simulate benchmark: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"numpy {np.__version__}, repeats {args.repeats}")
    print(f"{'case':<52} {'min s':>8} {'median s':>9}")
    cases = [
        ("paper-500 pair (cantilever, rigid)", dict(preset="paper-500")),
        ("paper-1000 pair (cantilever, rigid)", dict(preset="paper-1000")),
        ("paper-2000 pair (cantilever, rigid)  [target <= 2 s]", dict(preset="paper-2000")),
        ("paper-2000 pair, discrete blur 1 + read + shot noise", dict(
            preset="paper-2000", blur_sigma=1.0, blur_method="discrete", noise_sigma=2.0, shot_noise=20000.0)),
        ("paper-2000 pair, deform (ellipses)", dict(preset="paper-2000", speckle_motion="deform")),
        ("paper-500 pair, deform (ellipses)", dict(preset="paper-500", speckle_motion="deform")),
    ]
    slow = [
        ("paper-500 pair, continuous blur 0.8 (f 8)", dict(preset="paper-500", blur_sigma=0.8)),
        ("paper-500 pair, continuous blur 1 (f 8)", dict(preset="paper-500", blur_sigma=1.0)),
        ("paper-500 pair, continuous blur 1, deform", dict(preset="paper-500", blur_sigma=1.0,
                                                           speckle_motion="deform")),
        ("paper-2000 pair, continuous blur 1 (f 8)", dict(preset="paper-2000", blur_sigma=1.0)),
        ("paper-2000 pair, continuous blur 1, deform", dict(preset="paper-2000", blur_sigma=1.0,
                                                            speckle_motion="deform")),
        ("paper-2000 pair, continuous blur 1 (f 8), peak MB", dict(preset="paper-2000", blur_sigma=1.0)),
    ]
    if args.blur_only:
        cases = []
    for name, options in cases:
        low, mid = _time(lambda: simulate_from_options(**options), args.repeats)
        print(f"{name:<52} {low:8.3f} {mid:9.3f}", flush=True)
    for name, options in slow:
        if name.endswith("peak MB"):
            print(f"{name:<52} {_peak_megabytes(options):8.0f}", flush=True)
            print(f"{'  the same over the whole fine grid (before)':<52} "
                  f"{_peak_megabytes(options, whole_fine_grid=True):8.0f}", flush=True)
            continue
        low, mid = _time(lambda: simulate_from_options(**options), max(1, args.repeats // 5))
        print(f"{name:<52} {low:8.3f} {mid:9.3f}", flush=True)
        with _whole_fine_grid():
            low, mid = _time(lambda: simulate_from_options(**options), max(1, args.repeats // 5))
        print(f"{'  the same over the whole fine grid (before)':<52} {low:8.3f} {mid:9.3f}", flush=True)
    for size in (500, 2000):
        pattern = make_speckles(width=size, height=size, speckle_size=0.01, speckle_spacing=0.01,
                                margin=0.03 * size, seed=0)
        coverage = render_coverage(pattern, width=size, height=size)
        print(f"# paper-{size} pattern: {np.mean((coverage > 0) & (coverage < 1)):.1%} of the pixels cut by a "
              f"boundary (the continuous blur renders cells there only)", flush=True)
    if args.blur_only:
        return
    # Where the time goes for paper-2000.
    width = height = 2000
    print("# paper-2000 stages")
    low, mid = _time(lambda: make_field("cantilever", {}, width=width, height=height), args.repeats)
    print(f"{'  make_field cantilever (max |d| over 4e6 pixels)':<52} {low:8.3f} {mid:9.3f}")
    field = make_field("cantilever", {}, width=width, height=height)
    low, mid = _time(lambda: make_speckles(width=width, height=height, speckle_size=0.01, speckle_spacing=0.01,
                                           margin=60.0, seed=0), args.repeats)
    print(f"{'  speckle placement (~10^4 discs)':<52} {low:8.3f} {mid:9.3f}")
    speckles = make_speckles(width=width, height=height, speckle_size=0.01, speckle_spacing=0.01, margin=60.0,
                             seed=0)
    low, mid = _time(lambda: render_coverage(speckles, width=width, height=height), args.repeats)
    print(f"{'  render one image (exact coverage)':<52} {low:8.3f} {mid:9.3f}")
    moved = deformed_speckles(speckles, field.evaluate(speckles.x, speckles.y), motion="deform")
    low, mid = _time(lambda: render_coverage(moved, width=width, height=height), max(1, args.repeats // 2))
    print(f"{'  render one image, ellipses':<52} {low:8.3f} {mid:9.3f}")
    coverage = render_coverage(speckles, width=width, height=height)
    low, mid = _time(lambda: expose(coverage, Camera(), rng=np.random.default_rng(0), deformed=False),
                     args.repeats)
    print(f"{'  expose (levels, rounding)':<52} {low:8.3f} {mid:9.3f}")
    # How much of the image needs exact work.
    edge = (coverage > 0) & (coverage < 1)
    print(f"# paper-2000: {len(speckles)} discs, {edge.mean():.1%} of pixels partly covered, "
          f"mean coverage {coverage.mean():.3f}")


@contextlib.contextmanager
def _whole_fine_grid():
    """simulate_pair with the continuous blur summed over every cell (``optics._render_blurred_fine_grid``)."""
    from dicpipe.simulate import optics, pair

    saved = pair.render_blurred
    pair.render_blurred = optics._render_blurred_fine_grid
    try:
        yield
    finally:
        pair.render_blurred = saved


def _peak_megabytes(options, *, whole_fine_grid: bool = False) -> float:
    """Peak resident memory (VmHWM) of a fresh process that simulates one pair, MB."""
    import subprocess
    import sys

    patch = ("from dicpipe.simulate import optics, pair\n"
             "pair.render_blurred = optics._render_blurred_fine_grid\n") if whole_fine_grid else ""
    code = (patch + "from dicpipe.simulate import simulate_from_options\n"
            f"simulate_from_options(**{options!r})\n"
            "print([l for l in open('/proc/self/status') if l.startswith('VmHWM')][0].split()[1])")
    output = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    return int(output.split()[-1]) / 1024


def blur_accuracy() -> None:
    """The continuous blur's quadrature error against f = 32 (and f = 32 against 48, its own error)."""
    from dicpipe.simulate.optics import _render_blurred_fine_grid, choose_oversample, render_blurred

    speckles = make_speckles(width=64, height=64, speckle_size=0.1, speckle_spacing=0.1, margin=12.0, seed=3)
    print("# continuous blur: 64 x 64 px region, 6.4 px discs at 6.4 px spacing (seed 3); error in fractions of "
          "the full speckle contrast, max / RMS over the pixels, against f = 32")
    print("# last column: the default f rendered in partly covered pixels only against the whole fine grid (max)")
    print(f"# {'sigma':>5} {'auto f':>6} {'f = 4':>17} {'f = 8':>17} {'f = 16':>17} {'32 vs 48 max':>13} "
          f"{'vs whole':>12}")
    for sigma in (0.25, 0.5, 0.8, 1.0, 1.5, 2.0):
        reference = render_blurred(speckles, width=64, height=64, blur_sigma=sigma, oversample=32)
        cells = []
        for oversample in (4, 8, 16):
            error = render_blurred(speckles, width=64, height=64, blur_sigma=sigma, oversample=oversample) - reference
            cells.append(f"{np.max(np.abs(error)):.1e} / {np.sqrt(np.mean(error ** 2)):.1e}")
        finer = render_blurred(speckles, width=64, height=64, blur_sigma=sigma, oversample=48)
        whole = _render_blurred_fine_grid(speckles, width=64, height=64, blur_sigma=sigma)
        print(f"# {sigma:5.2f} {choose_oversample(sigma):6d} {cells[0]:>17} {cells[1]:>17} {cells[2]:>17} "
              f"{np.max(np.abs(finer - reference)):13.1e} "
              f"{np.max(np.abs(render_blurred(speckles, width=64, height=64, blur_sigma=sigma) - whole)):12.1e}",
              flush=True)


def accuracy() -> None:
    """Coverage accuracy: exact identities and two independent code paths."""
    from dicpipe.simulate.speckle import Speckles

    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(2000):
        r1, r2 = rng.uniform(0.3, 12.0, 2)
        distance = rng.uniform(abs(r1 - r2), r1 + r2)
        angle = rng.uniform(0, 2 * np.pi)
        c1 = rng.uniform(14.0, 15.0, 2)
        c2 = c1 + distance * np.array([np.cos(angle), np.sin(angle)])
        coverage = render_coverage(Speckles(x=np.array([c1[0], c2[0]]), y=np.array([c1[1], c2[1]]),
                                            radius=np.array([r1, r2])), width=100, height=100, x_start=-43, y_start=-43)
        d = distance
        lens = (r1**2 * np.arccos(np.clip((d * d + r1 * r1 - r2 * r2) / (2 * d * r1), -1, 1))
                + r2**2 * np.arccos(np.clip((d * d + r2 * r2 - r1 * r1) / (2 * d * r2), -1, 1))
                - 0.5 * np.sqrt(max((-d + r1 + r2) * (d + r1 - r2) * (d - r1 + r2) * (d + r1 + r2), 0.0)))
        worst = max(worst, abs(coverage.sum() - (np.pi * (r1 * r1 + r2 * r2) - lens)))
    print(f"# accuracy: 2000 random overlapping disc pairs (r 0.3..12 px): largest |union area - lens formula| "
          f"= {worst:.1e} px^2")
    speckles = make_speckles(width=500, height=500, speckle_size=0.01, speckle_spacing=0.01, margin=10.0, seed=0)
    shapes = np.zeros((len(speckles), 2, 2))
    shapes[:, 0, 0] = shapes[:, 1, 1] = speckles.radius
    discs = render_coverage(speckles, width=500, height=500)
    ellipses = render_coverage(Speckles(x=speckles.x, y=speckles.y, radius=speckles.radius, shape=shapes),
                               width=500, height=500)
    for ratio in (1.0, 1.5, 2.0):
        pattern = make_speckles(width=400, height=400, speckle_size=0.01 * ratio, speckle_spacing=0.01, margin=12.0,
                                seed=0)
        covered = render_coverage(pattern, width=400, height=400).mean()
        print(f"# pattern: diameter / spacing {ratio:.1f}: {covered:.2%} of the surface covered (400 px, seed 0)")
    print(f"# accuracy: paper-500 pattern, disc path vs ellipse path (independent crossings and areas): "
          f"largest per-pixel difference {np.max(np.abs(discs - ellipses)):.1e} of a pixel area")


if __name__ == "__main__":
    main()
