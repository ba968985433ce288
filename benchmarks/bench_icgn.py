"""Extended DIC (IC-GN) benchmarks: accuracy, noise bound, tolerance, speed, memory.

Sections (``--section``, default all):

``accuracy``
    Noise-free 500 px pairs, subset 31, points every 10 px, initial guess = truth rounded
    to whole pixels + zero gradients (isolates the refinement). Fields: translation
    (0.37, -0.21) px, 1 % affine strain (exx 0.01, eyy -0.005, shear 0.002), 0.5 degree
    rotation, and a quadratic field (affine and quadratic shape functions). Two patterns:
    ``blobs`` (Gaussian blobs of sigma 1.6 px in closed form, tests/unit/_blobs.py) and
    ``simulator`` (dicpipe.simulate: discs of 5 px by area coverage, Gaussian blur 1 px
    or 1.5 px, 16-bit; the hard disc edges alias, which sets a floor that no interpolant
    removes at blur 1 px).
``noise``
    The blob pair with Gaussian noise added to both images; the error's standard deviation
    against the noise bound ``sqrt(2) sigma / sqrt(sum over the subset of (df/dx)^2)``
    (per component, from the noise-free reference gradients); last rows with a 1 px Gaussian
    prefilter of both images (``--prefilter-sigma 1``), against the same bound.
``tolerance``
    Error and iterations against the convergence tolerance (and ``"paper"``).
``speed``
    1000 x 1000 blob pair, subset 31, step 5 (37,636 points), refinement only (the
    interpolant is built beforehand and timed separately): first the compiled kernels
    (``refine_points``) against the NumPy/BLAS path they replaced (``_refine_points_numpy``,
    its default chunk of 256 points) in the same run, alternating, with the ratio; where the
    kernels' time goes (kernels, ``cv2.remap``, the rest); the JIT costs measured in fresh
    processes (``import numba``, loading the cached kernels, compiling them into an empty
    cache); then points/s and mean iterations for several interpolations, chunk sizes and
    both shape functions.
``kernel``
    The first three parts of ``speed`` alone.
``early-stop``
    The cheap-failure rule (a point whose ZNCC is below Z from iteration T on stops as
    NOT_CONVERGED): for several (T, Z), the good points it would stop and the iterations it
    would save, replayed on the iterations of ``correlate_pair`` on sample_data and, when
    ../shared/realdata exists, OpenCorr, DIC Challenge and muDIC pairs (the dog-bone has a
    large background); ``--early-stop-timing`` also times the dog-bone with the rule on and off.
``conditioning``
    Condition numbers of the Gauss-Newton Hessians of speckle subsets (justifies the
    ILL_CONDITIONED threshold).
``memory``
    Peak of NumPy allocations (tracemalloc) during the 1000 x 1000 refinement, and the
    interpolant's size for 2000 x 2000 images.
``memory2000``
    In a fresh process: peak resident memory for a 2000 x 2000 pair, building the default
    interpolant and refining ``--memory-points`` points (default 1,000,000).

Timings were taken on a 2-core machine shared with other work: they are pessimistic.

Usage::

    .venv/bin/python benchmarks/bench_icgn.py [--section speed] [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "unit"))

from _blobs import affine_field, pair  # noqa: E402

from dicpipe.correlate import icgn  # noqa: E402
from dicpipe.correlate.icgn import DEFAULT_TOLERANCE, IcgnOptions, refine_points  # noqa: E402
from dicpipe.correlate.interp import DEFAULT_INTERPOLATION, build_interpolant, reference_gradients  # noqa: E402
from dicpipe.fields import Status  # noqa: E402

SUBSET = 31


def fields_for(size: int):
    centre = ((size - 1) / 2.0, (size - 1) / 2.0)
    angle = np.radians(0.5)
    c, s = np.cos(angle), np.sin(angle)

    def quadratic(X, Y):
        dx, dy = (X - centre[0]) / centre[0], (Y - centre[1]) / centre[1]
        return 0.3 + 1.5 * dx**2 + 0.5 * dx * dy, -0.2 + 1.0 * dy**2 - 0.8 * dx * dy

    return {
        "translation": affine_field(0.37, -0.21, 0, 0, 0, 0, centre),
        "affine 1%": affine_field(0.0, 0.0, 0.01, 0.002, 0.0, -0.005, centre),
        "rotation 0.5deg": affine_field(0.0, 0.0, c - 1, -s, s, c - 1, centre),
        "quadratic": quadratic,
    }


def simulator_pair(name: str, size: int, blur: float = 1.0):
    """The same fields rendered by dicpipe.simulate (discs of 0.01 L = 5 px, Gaussian blur, 16-bit)."""
    from dicpipe.simulate import simulate_from_options

    centre = (size - 1) / 2.0
    if name == "translation":
        kwargs = {"field": "translation", "field_params": {"u": 0.37, "v": -0.21}}
    elif name == "affine 1%":
        kwargs = {"field": "affine", "field_params": {"exx": 0.01, "eyy": -0.005, "gxy": 0.002}}
    elif name == "rotation 0.5deg":
        kwargs = {"field": "rotation", "field_params": {"angle": 0.5}}
    else:
        expression_u = f"0.3 + 1.5*((x-{centre})/{centre})**2 + 0.5*((x-{centre})/{centre})*((y-{centre})/{centre})"
        expression_v = f"-0.2 + 1.0*((y-{centre})/{centre})**2 - 0.8*((x-{centre})/{centre})*((y-{centre})/{centre})"
        kwargs = {"field": "expression", "field_params": {"u": expression_u, "v": expression_v}}
    sim = simulate_from_options(width=size, blur_sigma=blur, speckle_motion="deform", seed=1, **kwargs)

    def truth(X, Y):
        values = sim.field.evaluate(X, Y)
        return values.u, values.v

    return sim.reference.astype(np.float32), sim.deformed.astype(np.float32), truth


def grid(size: int, step: int):
    g = np.arange(SUBSET // 2 + 5, size - SUBSET // 2 - 5, step, dtype=np.float64)
    X, Y = np.meshgrid(g, g)
    return X.ravel(), Y.ravel()


def run(reference, interpolant, field, X, Y, **options):
    u, v = field(X, Y)
    initial = np.zeros((X.size, 6))
    initial[:, 0], initial[:, 1] = np.round(u), np.round(v)
    start = time.perf_counter()
    out = refine_points(reference, interpolant, X, Y, initial, IcgnOptions(subset_size=SUBSET, **options))
    elapsed = time.perf_counter() - start
    ok = out.status == Status.OK
    eu, ev = out.params[ok, 0] - u[ok], out.params[ok, 1] - v[ok]
    return out, eu, ev, elapsed


def section_accuracy(args):
    size = 500
    X, Y = grid(size, 10)
    methods = [DEFAULT_INTERPOLATION, "bspline5-up4", "bspline5-up8", "bspline5", "bspline3", "linear"]
    print(f"## Accuracy: noise-free {size} px pairs, subset {SUBSET}, {X.size} points, tolerance {DEFAULT_TOLERANCE} px")
    print()
    print("RMS error of u and v (px) at the points; initial guess = truth rounded + zero gradients.")
    print()
    print("| pattern | field | shape function | " + " | ".join(methods) + " |")
    print("|---|---|---|" + "---:|" * len(methods))
    for pattern in ("blobs", "simulator blur 1", "simulator blur 1.5"):
        for name, field in fields_for(size).items():
            if pattern == "blobs":
                reference, deformed = (a.astype(np.float32) for a in pair((size, size), field, seed=1))
            else:
                blur = float(pattern.rsplit(" ", 1)[1])
                reference, deformed, field = simulator_pair(name, size, blur)
            shape_functions = ("affine", "quadratic") if name == "quadratic" else ("affine",)
            interpolants = {m: build_interpolant(deformed, m) for m in methods}
            for shape_function in shape_functions:
                cells = []
                for m in methods:
                    out, eu, ev, _ = run(reference, interpolants[m], field, X, Y, shape_function=shape_function)
                    bad = int(np.sum(out.status != Status.OK))
                    cell = f"{np.sqrt(np.mean(eu**2)):.1e} / {np.sqrt(np.mean(ev**2)):.1e}"
                    cells.append(cell + (f" ({bad} bad)" if bad else ""))
                print(f"| {pattern} | {name} | {shape_function} | " + " | ".join(cells) + " |")
    print()


def section_noise(args):
    size = 500
    X, Y = grid(size, 10)
    field = fields_for(size)["translation"]
    clean_ref, clean_def = pair((size, size), field, seed=1)
    gx, gy = reference_gradients(clean_ref)
    half = SUBSET // 2
    rows = Y.astype(int)[:, None, None] + np.arange(-half, half + 1)[None, :, None]
    cols = X.astype(int)[:, None, None] + np.arange(-half, half + 1)[None, None, :]
    energy_x = np.sum(gx[rows, cols].astype(np.float64) ** 2, axis=(1, 2))
    energy_y = np.sum(gy[rows, cols].astype(np.float64) ** 2, axis=(1, 2))
    print(f"## Noise: translation (0.37, -0.21) px, {size} px blob pair (grey std {clean_ref.std():.3f}), "
          f"subset {SUBSET}, {X.size} points, Gaussian noise on both images, {DEFAULT_INTERPOLATION}")
    print()
    print("| prefilter sigma | noise sigma | std(u error) | bound u | ratio | std(v error) | bound v | ratio | "
          "mean iterations |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    rng = np.random.default_rng(12345)
    levels = [(0.0, sigma) for sigma in (0.002, 0.005, 0.01, 0.02, 0.05)] + [(1.0, 0.005), (1.0, 0.02)]
    for prefilter, sigma in levels:
        std_u, std_v, iters = [], [], []
        for _ in range(args.noise_repeats):
            ref = (clean_ref + rng.normal(0, sigma, clean_ref.shape)).astype(np.float32)
            de = (clean_def + rng.normal(0, sigma, clean_def.shape)).astype(np.float32)
            if prefilter:
                # what --prefilter-sigma does (kernel 2 round(4 sigma) + 1 px); the bound stays
                # that of the unfiltered images, the best any estimator can do
                size = 2 * int(round(4 * prefilter)) + 1
                ref = cv2.GaussianBlur(ref, (size, size), prefilter, borderType=cv2.BORDER_REFLECT)
                de = cv2.GaussianBlur(de, (size, size), prefilter, borderType=cv2.BORDER_REFLECT)
            out, eu, ev, _ = run(ref, build_interpolant(de), field, X, Y)
            std_u.append(np.std(eu))
            std_v.append(np.std(ev))
            iters.append(out.iterations.mean())
        bound_u = np.sqrt(2) * sigma / np.sqrt(energy_x)
        bound_v = np.sqrt(2) * sigma / np.sqrt(energy_y)
        bu = float(np.sqrt(np.mean(bound_u**2)))
        bv = float(np.sqrt(np.mean(bound_v**2)))
        su = float(np.sqrt(np.mean(np.square(std_u))))
        sv = float(np.sqrt(np.mean(np.square(std_v))))
        print(f"| {prefilter:g} | {sigma} | {su:.2e} | {bu:.2e} | {su / bu:.3f} | {sv:.2e} | {bv:.2e} | {sv / bv:.3f} | "
              f"{np.mean(iters):.2f} |")
    print()
    print(f"(bound: sqrt(2) sigma / sqrt(sum (df/dx)^2), RMS over the points; {args.noise_repeats} noise draws per row)")
    print()


def section_tolerance(args):
    size = 500
    X, Y = grid(size, 10)
    field = fields_for(size)["affine 1%"]
    reference, deformed = (a.astype(np.float32) for a in pair((size, size), field, seed=1))
    interpolant = build_interpolant(deformed)
    print(f"## Tolerance: 1 % affine strain, {size} px blob pair, subset {SUBSET}, {X.size} points, {DEFAULT_INTERPOLATION}")
    print()
    print("| shape function | tolerance | RMS error u | RMS error v | mean iterations | max iterations | not converged |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for shape_function in ("affine", "quadratic"):
        for tolerance in (1e-1, 3e-2, 1e-2, 3e-3, 1e-3, 3e-4, 1e-4, 3e-5, 1e-5, "paper", "paper, no floor rule"):
            floor = icgn.PAPER_FLOOR_START
            if tolerance == "paper, no floor rule":
                icgn.PAPER_FLOOR_START = 0.0  # the paper's criteria alone
            try:
                out, eu, ev, _ = run(reference, interpolant, field, X, Y, tolerance=tolerance.split(",")[0]
                                     if isinstance(tolerance, str) else tolerance, shape_function=shape_function)
            finally:
                icgn.PAPER_FLOOR_START = floor
            failed = int(np.sum(out.status == Status.NOT_CONVERGED))
            print(f"| {shape_function} | {tolerance} | {np.sqrt(np.mean(eu**2)):.3e} | {np.sqrt(np.mean(ev**2)):.3e} | "
                  f"{out.iterations.mean():.2f} | {out.iterations.max()} | {failed} |")
    print()


def speed_pair():
    size = 1000
    field = affine_field(0.37, -0.21, 0.002, 0.0, 0.0, -0.001, ((size - 1) / 2, (size - 1) / 2))
    reference, deformed = (a.astype(np.float32) for a in pair((size, size), field, seed=2))
    g = np.arange(15, size - 15, 5, dtype=np.float64)
    X, Y = (a.ravel() for a in np.meshgrid(g, g))
    return reference, deformed, field, X, Y


def _initial_guess(field, X, Y):
    u, v = field(X, Y)
    initial = np.zeros((X.size, 6))
    initial[:, 0], initial[:, 1] = np.round(u), np.round(v)
    return initial


def _kernel_against_numpy(args, reference, interpolant, field, X, Y):
    """Points/s of the compiled kernels and of the NumPy path, alternating in one run."""
    initial = _initial_guess(field, X, Y)
    prepared = icgn.prepare_reference(reference)
    paths = {"kernels (refine_points)": lambda: refine_points(prepared, interpolant, X, Y, initial,
                                                              IcgnOptions(subset_size=SUBSET)),
             "NumPy (_refine_points_numpy, chunk 256)": lambda: icgn._refine_points_numpy(
                 prepared, interpolant, X, Y, initial, IcgnOptions(subset_size=SUBSET, chunk_points=256))}
    paths["kernels (refine_points)"]()  # JIT cache load outside the timing
    best = {name: np.inf for name in paths}
    results = {}
    for _ in range(args.repeat):
        for name, call in paths.items():
            start = time.perf_counter()
            results[name] = call()
            best[name] = min(best[name], time.perf_counter() - start)
    new, old = (results[name] for name in paths)
    ok = (new.status == Status.OK) & (old.status == Status.OK)
    difference = np.max(np.abs(new.params[ok, :2] - old.params[ok, :2]))
    load = os.getloadavg()[0]
    print(f"## Speed: compiled kernels against the NumPy path, {X.size} points, {DEFAULT_INTERPOLATION}, affine, "
          f"best of {args.repeat} (alternating; load average {load:.1f} on {os.cpu_count()} cores)")
    print()
    print("| path | refine s | points/s | mean iterations |")
    print("|---|---:|---:|---:|")
    for name, result in results.items():
        print(f"| {name} | {best[name]:.2f} | {X.size / best[name]:,.0f} | {result.iterations.mean():.2f} |")
    names = list(paths)
    print()
    print(f"ratio kernels / NumPy: {best[names[1]] / best[names[0]]:.1f}x; largest |u, v| difference between the "
          f"paths {difference:.1e} px; numba threads {_numba_threads()}")
    print()


def _numba_threads():
    import numba

    return numba.get_num_threads()


def _where_the_time_goes(reference, interpolant, field, X, Y):
    """Wall time of each kernel, of the sampling (cv2.remap) and of the rest, in one refinement."""
    from dicpipe.correlate import icgn_kernels

    initial = _initial_guess(field, X, Y)
    prepared = icgn.prepare_reference(reference)
    spent = {}

    def timed(name, function):
        def wrapper(*a):
            start = time.perf_counter()
            out = function(*a)
            spent[name] = spent.get(name, 0.0) + time.perf_counter() - start
            return out
        return wrapper

    kernels = ("precompute", "warp_positions", "gauss_newton_update", "warp_positions_serial",
               "gauss_newton_update_serial")
    originals = {name: getattr(icgn_kernels, name) for name in kernels}
    sample_grid = type(interpolant).sample_grid
    for name, function in originals.items():
        # the serial twins (chunks with few active points left) count with their kernel
        setattr(icgn_kernels, name, timed(name.removesuffix("_serial"), function))
    type(interpolant).sample_grid = timed("sampling (Interpolant.sample_grid: cv2.remap)", sample_grid)
    try:
        start = time.perf_counter()
        refine_points(prepared, interpolant, X, Y, initial, IcgnOptions(subset_size=SUBSET))
        total = time.perf_counter() - start
    finally:
        for name, function in originals.items():
            setattr(icgn_kernels, name, function)
        type(interpolant).sample_grid = sample_grid
    spent["the rest (Python, NumPy bookkeeping)"] = total - sum(spent.values())
    print(f"## Where the time goes (kernels path, one refinement of {X.size} points: {total:.2f} s)")
    print()
    print("| part | s | share |")
    print("|---|---:|---:|")
    for name, seconds in spent.items():
        print(f"| {name} | {seconds:.3f} | {seconds / total:.0%} |")
    print()


_JIT_PROBE = """
import time
start = time.perf_counter()
import numba
numba_import = time.perf_counter() - start
import numpy as np
from dicpipe.correlate.icgn import IcgnOptions, refine_points
from dicpipe.correlate.interp import build_interpolant
yy, xx = np.mgrid[0:64, 0:64].astype(float)
image = (np.sin(xx / 3.1) * np.cos(yy / 2.3) + np.sin((xx + yy) / 4.7)).astype(np.float32)
deformed = build_interpolant(image, "linear")
def refine():
    start = time.perf_counter()
    refine_points(image, deformed, np.array([32.0]), np.array([32.0]), np.zeros((1, 6)), IcgnOptions(subset_size=21))
    return time.perf_counter() - start
first = refine()
second = refine()
print(numba_import, first - second)
"""


def _jit_costs():
    """``import numba``, loading the cached kernels, and compiling them (empty cache), in fresh processes."""
    def probe(env):
        out = subprocess.run([sys.executable, "-c", _JIT_PROBE], capture_output=True, text=True, env=env, check=True)
        return [float(v) for v in out.stdout.split()]

    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        _, compile_time = probe(env)  # an empty cache: compile and write it
        numba_import, load_time = probe(env)  # the cache just written
    print("## JIT costs (fresh processes; the compile is paid once per machine, the cache is on disk)")
    print()
    print("| cost | s |")
    print("|---|---:|")
    print(f"| import numba | {numba_import:.2f} |")
    print(f"| load the cached kernels (first refine_points call minus the second) | {load_time:.2f} |")
    print(f"| compile the kernels into an empty cache (first call minus the second) | {compile_time:.2f} |")
    print()


def section_kernel(args):
    reference, deformed, field, X, Y = speed_pair()
    interpolant = build_interpolant(deformed)
    _kernel_against_numpy(args, reference, interpolant, field, X, Y)
    _where_the_time_goes(reference, interpolant, field, X, Y)
    _jit_costs()


def section_speed(args):
    section_kernel(args)
    reference, deformed, field, X, Y = speed_pair()
    print(f"## Speed: 1000 x 1000 blob pair, subset {SUBSET}, step 5, {X.size} points, refinement only "
          f"(best of {args.repeat}; 2 shared cores: pessimistic)")
    print()
    print("| interpolation | shape function | chunk points | build s | refine s | points/s | mean iterations | RMS error px |")
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    chunk = icgn.DEFAULT_CHUNK_POINTS
    cases = [(DEFAULT_INTERPOLATION, "affine", c) for c in (256, 1024, 2048, 4096)]
    cases += [("bspline5-up4", "affine", chunk), ("bspline5-up8", "affine", chunk), ("linear", "affine", chunk),
              ("bspline3", "affine", chunk), ("bspline5", "affine", chunk), (DEFAULT_INTERPOLATION, "quadratic", chunk)]
    built = {}
    for method, shape_function, chunk in cases:
        if method not in built:
            start = time.perf_counter()
            built[method] = (build_interpolant(deformed, method), time.perf_counter() - start)
        interpolant, build_time = built[method]
        best = np.inf
        for _ in range(args.repeat if method.startswith("bspline5-up") or method == "linear" else 1):
            out, eu, ev, elapsed = run(reference, interpolant, field, X, Y, shape_function=shape_function,
                                       chunk_points=chunk)
            best = min(best, elapsed)
        rms = np.sqrt(np.mean(eu**2 + ev**2))
        print(f"| {method} | {shape_function} | {chunk} | {build_time:.2f} | {best:.2f} | {X.size / best:,.0f} | "
              f"{out.iterations.mean():.2f} | {rms:.1e} |")
    print()


def section_conditioning(args):
    """Condition numbers of the px-scaled Hessians of speckle subsets (ILL_CONDITIONED threshold)."""
    size = 300
    reference, deformed = (a.astype(np.float32) for a in pair((size, size), fields_for(size)["translation"], seed=1))
    gx, gy = reference_gradients(reference)
    print(f"## Conditioning: Hessian condition numbers on a {size} px blob reference (threshold "
          f"{icgn.MAX_CONDITION:.0e})")
    print()
    print("| shape function | subset | points | median | max |")
    print("|---|---:|---:|---:|---:|")
    for shape_function in ("affine", "quadratic"):
        for subset in (11, 21, 31):
            options = IcgnOptions(subset_size=subset, shape_function=shape_function)
            context = icgn._Context(options, build_interpolant(deformed, "linear"), reference, gx, gy, 0, 0,
                                    float(reference.std()))
            g = np.arange(subset // 2, size - subset // 2, 5, dtype=np.float64)
            X, Y = (a.ravel() for a in np.meshgrid(g, g))
            rows = (Y - subset // 2).astype(int)
            cols = (X - subset // 2).astype(int)
            hessian = context._hessian(context.windows_gx[rows, cols].reshape(X.size, -1),
                                       context.windows_gy[rows, cols].reshape(X.size, -1))
            eig = np.linalg.eigvalsh(hessian)
            condition = eig[:, -1] / eig[:, 0]
            print(f"| {shape_function} | {subset} | {X.size} | {np.median(condition):.0f} | {condition.max():.0f} |")
    print()


_EARLY_STOP_PAIRS = [
    ("sample_data (simulated cantilever)", "sample_data/reference.tif", "sample_data/deformed.tif"),
    ("OpenCorr Pattern_1 Tension", "{real}/opencorr_speckle_affine/Pattern_1.bmp",
     "{real}/opencorr_speckle_affine/Pattern_1_Tension.bmp"),
    ("OpenCorr Pattern_10 Shear", "{real}/opencorr_speckle_affine/Pattern_10.bmp",
     "{real}/opencorr_speckle_affine/Pattern_10_Shear.bmp"),
    ("DIC Challenge Sample 3 (0.5 px, noise)", "{real}/dicchallenge1_sample3_translation/Sample3 Reference.tif",
     "{real}/dicchallenge1_sample3_translation/Sample3-005 X0.50 Y0.50 N2 C0 R0.tif"),
    ("DIC Challenge Sample 14 L5", "{real}/dicchallenge1_sample14_sine_sweep/Sample14 Reference.tif",
     "{real}/dicchallenge1_sample14_sine_sweep/Sample14 L5 Amp0.1b.tif"),
    ("muDIC dog-bone 151 -> 190 (background)", "{real}/mudic_tensile_dogbone/ut_151.tif",
     "{real}/mudic_tensile_dogbone/ut_190.tif"),
]
_EARLY_STOP_RULES = [(5, 0.3), (8, 0.2), (8, 0.3), (10, 0.2), (10, 0.3), (12, 0.3), (15, 0.5), (20, 0.3)]


def _trajectories(reference, deformed):
    """ZNCC and outcome of every point at every iteration of correlate_pair (early stop off)."""
    from dicpipe.correlate import CorrelateOptions, correlate_pair, icgn_kernels

    names = ("gauss_newton_update", "gauss_newton_update_serial")  # many points / few points
    updates = {name: getattr(icgn_kernels, name) for name in names}
    chunks: dict = {}

    def recording(update):
        def call(active, *a):
            update(active, *a)
            zncc, outcome = a[14], a[-1]
            trajectories = chunks.setdefault(id(zncc), ({}, zncc))[0]  # keeps the chunk's arrays alive
            for index, point in enumerate(active):
                trajectories.setdefault(int(point), []).append((float(zncc[point]), int(outcome[index])))
        return call

    for name, update in updates.items():
        setattr(icgn_kernels, name, recording(update))
    stop = icgn.EARLY_STOP_ITERATION
    icgn.EARLY_STOP_ITERATION = 10**9
    try:
        correlate_pair(reference, deformed, CorrelateOptions(method="extended"))
    finally:
        for name, update in updates.items():
            setattr(icgn_kernels, name, update)
        icgn.EARLY_STOP_ITERATION = stop
    return [t for trajectories, _ in chunks.values() for t in trajectories.values()]


def _first_stop(trajectory, iteration, zncc):
    """The iteration at which the rule would stop this point, or None."""
    from dicpipe.correlate import icgn_kernels

    for count, (value, outcome) in enumerate(trajectory, start=1):
        if outcome != icgn_kernels.RUNNING:
            return None
        if count >= iteration and not value >= zncc:
            return count
    return None


def section_early_stop(args):
    """False stops and iterations saved by the cheap-failure rule, on real and simulated pairs."""
    from dicpipe.correlate import icgn_kernels
    from dicpipe.io.images import read_image

    real = os.environ.get("DICPIPE_REALDATA", str(Path(__file__).resolve().parents[2] / "shared" / "realdata"))
    repo = Path(__file__).resolve().parents[1]
    print("## Cheap failures: the early-stop rule (ZNCC below Z from iteration T on), replayed on the iterations "
          "of `correlate_pair` (Extended DIC, defaults) with the rule off")
    print()
    print("Good point: converged with a final ZNCC >= 0.8 (the default --zncc-threshold). 'stopped good' counts the "
          "good points the rule would have stopped; 'saved' the share of all iterations it would have spared.")
    print()
    header = " | ".join(f"T={t} Z={z}" for t, z in _EARLY_STOP_RULES)
    print(f"| pair | trajectories | good | iterations | {header} |")
    print("|---|---:|---:|---:|" + "---:|" * len(_EARLY_STOP_RULES))
    for name, ref_path, def_path in _EARLY_STOP_PAIRS:
        paths = [Path(p.format(real=real)) for p in (ref_path, def_path)]
        paths = [p if p.is_absolute() else repo / p for p in paths]
        if not all(p.exists() for p in paths):
            print(f"| {name} | (not found) |")
            continue
        trajectories = _trajectories(*(read_image(p).data for p in paths))
        good = [t[-1][1] == icgn_kernels.CONVERGED and t[-1][0] >= 0.8 for t in trajectories]
        total = sum(len(t) for t in trajectories)
        cells = []
        for iteration, zncc in _EARLY_STOP_RULES:
            stopped_good = saved = 0
            for trajectory, is_good in zip(trajectories, good):
                stop = _first_stop(trajectory, iteration, zncc)
                if stop is not None:
                    saved += len(trajectory) - stop
                    stopped_good += is_good
            cells.append(f"{stopped_good} / {saved / total:.0%}")
        print(f"| {name} | {len(trajectories)} | {sum(good)} | {total} | " + " | ".join(cells) + " |")
    print()
    print(f"(cells: stopped good / saved; refine_points uses T={icgn.EARLY_STOP_ITERATION}, "
          f"Z={icgn.EARLY_STOP_ZNCC})")
    print()
    if args.early_stop_timing:
        _early_stop_timing(real)


def _early_stop_timing(real):
    """The whole dog-bone command with the rule on and off (slow: minutes)."""
    from dicpipe.correlate import CorrelateOptions, correlate_pair
    from dicpipe.io.images import read_image

    folder = Path(real) / "mudic_tensile_dogbone"
    reference, deformed = (read_image(folder / name).data for name in ("ut_151.tif", "ut_190.tif"))
    print("## Cheap failures: muDIC dog-bone 151 -> 190, correlate_pair defaults (Extended DIC), rule on and off")
    print()
    print("| early stop | time s | refinement s | valid points | mean iterations |")
    print("|---|---:|---:|---:|---:|")
    stop = icgn.EARLY_STOP_ITERATION
    for label, iteration in (("on", stop), ("off", 10**9)):
        icgn.EARLY_STOP_ITERATION = iteration
        try:
            start = time.perf_counter()
            result = correlate_pair(reference, deformed, CorrelateOptions(method="extended"))
            elapsed = time.perf_counter() - start
        finally:
            icgn.EARLY_STOP_ITERATION = stop
        valid = int(np.sum(result.status == Status.OK))
        print(f"| {label} | {elapsed:.1f} | {result.meta['timings'].get('refinement', float('nan')):.1f} | {valid} | "
              f"{result.meta.get('mean_iterations', float('nan')):.2f} |")
    print(f"(load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")
    print()


def section_memory(args):
    reference, deformed, field, X, Y = speed_pair()
    interpolant = build_interpolant(deformed)
    u, v = field(X, Y)
    initial = np.zeros((X.size, 6))
    initial[:, 0], initial[:, 1] = np.round(u), np.round(v)
    print("## Memory")
    print()
    print("| case | peak NumPy allocations MB |")
    print("|---|---:|")
    for shape_function in ("affine", "quadratic"):
        for chunk in (256, 1024):
            tracemalloc.start()
            base, _ = tracemalloc.get_traced_memory()
            refine_points(reference, interpolant, X, Y, initial,
                          IcgnOptions(subset_size=SUBSET, shape_function=shape_function, chunk_points=chunk))
            _, peak = tracemalloc.get_traced_memory()
            tracemalloc.stop()
            print(f"| refine {X.size} points, 1000 px, {shape_function}, chunk {chunk} | {(peak - base) / 1e6:.0f} |")
    print()
    print("| interpolation | bytes per pixel | 1000 x 1000 MB | 2000 x 2000 MB | largest image side px |")
    print("|---|---:|---:|---:|---:|")
    for method, factor in (("bspline5-up4", 4), ("bspline5-up6", 6), ("bspline5-up8", 8), ("bspline5", 1)):
        sizes = []
        for n in (1000, 2000):
            side = factor * (n - 1 + 4) + 1 if factor > 1 else n
            sizes.append(side * side * 4 / 1e6)
        largest = (32766 - 1) // factor - 3 if factor > 1 else 32766
        print(f"| {method} | {4 * factor * factor} | {sizes[0]:.0f} | {sizes[1]:.0f} | {largest} |")
    print()
    print(f"(the 1000 x 1000 {DEFAULT_INTERPOLATION} interpolant measured: {interpolant.nbytes / 1e6:.0f} MB)")
    del interpolant
    large = np.random.default_rng(0).random((2000, 2000), dtype=np.float32)
    tracemalloc.start()
    base, _ = tracemalloc.get_traced_memory()
    built = build_interpolant(large)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    print(f"(building the 2000 x 2000 {DEFAULT_INTERPOLATION} interpolant: {built.nbytes / 1e6:.0f} MB held, "
          f"peak NumPy allocations {(peak - base) / 1e6:.0f} MB)")
    print()


def memory_child(n_points: int) -> None:
    """Run in a fresh process: peak RSS of building the interpolant and refining many points."""
    from scipy import ndimage

    def peak_gb():
        # VmHWM: this process's peak resident set (ru_maxrss would include the parent's,
        # as Linux keeps it across fork and exec)
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1e6  # kB -> GB
        return float("nan")

    size = 2000
    rng = np.random.default_rng(5)
    reference = ndimage.gaussian_filter(rng.random((size, size), dtype=np.float32), 1.5)
    deformed = reference.copy()  # memory does not depend on the motion
    start_gb = peak_gb()
    interpolant = build_interpolant(deformed)
    built_gb = peak_gb()
    xs = np.arange(15.0, size - 15.0)
    ys = np.arange(15.0, 15.0 + -(-n_points // xs.size))
    X, Y = (a.ravel() for a in np.meshgrid(xs, ys))
    out = refine_points(reference, interpolant, X, Y, np.zeros((X.size, 6)), IcgnOptions(subset_size=SUBSET))
    print(f"| 2000 x 2000, {X.size:,} points, {DEFAULT_INTERPOLATION} | {start_gb:.2f} | {built_gb:.2f} | "
          f"{peak_gb():.2f} | {np.mean(out.status == Status.OK):.4f} |")


def section_memory_2000(args):
    import subprocess

    print("## Memory, 2000 x 2000 (fresh process, peak resident set size in GB)")
    print()
    print("| case | before | after building the interpolant | after refining | fraction OK |")
    print("|---|---:|---:|---:|---:|")
    sys.stdout.flush()
    subprocess.run([sys.executable, __file__, "--memory-child", str(args.memory_points)], check=True)
    print()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--section", default="all",
                        choices=["accuracy", "noise", "tolerance", "conditioning", "kernel", "speed", "early-stop", "memory",
                                 "memory2000", "all"])
    parser.add_argument("--repeat", type=int, default=3, help="repetitions of each speed case (best is kept)")
    parser.add_argument("--noise-repeats", type=int, default=3, help="noise draws per noise level")
    parser.add_argument("--memory-points", type=int, default=1_000_000, help="points of the 2000 px memory case")
    parser.add_argument("--early-stop-timing", action="store_true",
                        help="early-stop: also time the dog-bone pair with the rule on and off (minutes)")
    parser.add_argument("--memory-child", type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.memory_child:
        memory_child(args.memory_child)
        return
    print("# Extended DIC (IC-GN) benchmark")
    print()
    sections = {"accuracy": section_accuracy, "noise": section_noise, "tolerance": section_tolerance,
                "conditioning": section_conditioning, "kernel": section_kernel, "speed": section_speed,
                "early-stop": section_early_stop, "memory": section_memory,
                "memory2000": section_memory_2000}
    for name, function in sections.items():
        if args.section in (name, "all"):
            start = time.perf_counter()
            if name == "kernel" and args.section == "all":
                continue  # part of "speed"
            function(args)
            print(f"(section {name}: {time.perf_counter() - start:.0f} s)")
            print()
            sys.stdout.flush()


if __name__ == "__main__":
    main()
