"""The correlator's defaults beside the recipes, on the same pairs (issue 15's figures).

Run: ``python benchmarks/bench_defaults.py [--sections synthetic paper noisy interp strained-filter shape
border occluder hole sample12 shape-cost interp-cost real] [--step 10]``.

Pairs (Extended DIC, subset 31, step ``--step``, unless said otherwise):

- ``synthetic``: analytic camera-like speckle, 512 px: Gaussian blobs (std 1.5 px) evaluated
  exactly at the inverse-mapped position of every pixel centre (no interpolation enters the
  truth), noise-free, float: a translation (0.37, -0.21) px, a 0.5 degree rotation, a 1 %
  affine strain (exx) and a sinusoid (u, amplitude 0.5 px, period 100 px). Figure: RMS of the
  error vector's length, ``sqrt(mean(e_u^2 + e_v^2))``, px, at valid points a subset from every edge.
- ``paper``: ``simulate --preset paper-500`` (the DISTRESS paper's hard discs, no blur), subset
  41: mean end-to-end error (px), as ``dicpipe score`` reports it.
- ``noisy``: the analytic translation with white noise of 4 grey levels (the pattern's
  grey-level std is about 80): the random error (std of u and v errors) over the bound
  ``sqrt(2) sigma / sqrt(SSSIG)`` with the true sigma (the bound ``dicpipe score`` reports).
- ``interp``: the synthetic noise-free pairs with each interpolant (item 3 of the issue:
  does the up-sampled grid's linear step or the spline order limit the default?), with the
  refinement's seconds; ``auto`` (the default since e8f561b) is the grid plus a last step with
  the exact septic spline where a trial shows that the grid limits (:mod:`dicpipe.correlate.polish`).
- ``strained-filter``: the 1 % strain pair blurred before correlation, by the same 1 px Gaussian
  on both images and by a kernel strained with the deformed image (1.01 px along x): why the
  prefilter costs under strain.
- ``shape``: the analytic pairs, noise-free and with the noise, correlated with
  ``--shape-function affine``, ``quadratic`` and ``auto`` (the default: quadratic at the points whose affine
  solution is curved, :func:`dicpipe.correlate.autochoice.refine_curved_points`), and ``auto`` with its
  rule before 523b73d.
- ``border``: translations at the default step 5 (``bench_correlate.py``'s speed pair, the analytic
  pair noise-free and noisy): how many points take the quadratic, with the rule and with the rule
  before 523b73d (``RULE_BEFORE``: no margin for the test's own noise, no misfit or texture test).
- ``occluder``: a translation behind a static dark object: subsets across its edge.
- ``hole``: a plate with a hole (Kirsch's field around a 51 px hole, dark hole and static dark
  background beside the plate, as DIC Challenge Sample 12), affine, auto and quadratic, with and
  without the plate's mask: the errors where ``auto`` switches, on the plate and on the edges.
- ``sample12``: Sample 12 itself (no truth): where ``auto`` switches, and the distance of affine
  and auto there from an affine 17 px subset (0.30 of the model error).
- ``shape-cost``: the seconds of ``auto`` against ``affine`` on ``bench_correlate.py``'s speed pair
  (1000 x 1000 translation) and on the analytic translation, subset 31, step 5, alternated, best of 5.
- ``interp-cost``: the seconds of ``--interpolation auto`` against ``bspline5-up6`` on the speed pair
  (the trial only) and on the analytic translation (the exact spline's step at every point), step 5.
- ``quadratic-error``: the defaults with and without the quadratic points' model error correction
  (``quadratic_error.CONFIDENCE`` set to infinity), in one run: the analytic sinusoid (noise-free
  and noisy), the DIC Challenge 2.0 Stars 1-4 and Star 2's static pair (x >= 1000 px) and DIC
  Challenge 1.0 Sample 15's ramps (K50, K200, K400; rows 31-960, its Lagrangian table).
- ``real``: external sets in ../shared/realdata (skipped when absent): DIC Challenge 1.0
  Sample 3 (0.3 px shift), Sample 14 (L5), Sample 12 (no truth: the change against the
  defaults), DIC Challenge 2.0 Star 1, Star 3, and the noisy Star 2 (with its noise-floor image) and
  Star 4 (RMS over the valid points at x >= 1000 px, periods of 80 px and more), OpenCorr Pattern 1
  translation and tension.

Each recipe column is the defaults plus the options it names. Every pair also prints what ``--prefilter-sigma auto`` decided (the share of the reference's
spectral energy near Nyquist, :mod:`dicpipe.correlate.autochoice`). Timings are wall times on
a shared machine (noisy); the accuracy figures do not depend on it.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _table import table  # noqa: E402

from dicpipe.correlate import CorrelateOptions, correlate_pair  # noqa: E402
from dicpipe.correlate import autochoice, quadratic_error  # noqa: E402
from dicpipe.correlate.autochoice import choose_prefilter  # noqa: E402
from dicpipe.io.images import read_image  # noqa: E402
from dicpipe.score.noise import predicted_displacement_std  # noqa: E402
from dicpipe.simulate import simulate_from_options, simulate_pair  # noqa: E402
from dicpipe.simulate.fields import make_field  # noqa: E402

REALDATA = Path(os.environ.get("DICPIPE_REALDATA", Path(__file__).resolve().parents[2] / "shared" / "realdata"))
SIZE = 512
BLOB_SIGMA = 1.5
BLOB_DENSITY = 0.09  # blobs per px^2
SCALE = 133.0  # grey levels per unit blob amplitude: the pattern's grey-level std is about 80
NOISE = 4.0  # grey levels, the noisy pair

RECIPES = {
    "defaults": {},
    "affine (the default before 523b73d)": {"shape_function": "affine"},
    "prefilter auto": {"prefilter_sigma": "auto"},
    "prefilter 1": {"prefilter_sigma": 1.0},
    "bspline5": {"interpolation": "bspline5"},
    "bspline5-up8": {"interpolation": "bspline5-up8"},
    "bspline5 + prefilter 1": {"interpolation": "bspline5", "prefilter_sigma": 1.0},
    "quadratic + bspline5": {"shape_function": "quadratic", "interpolation": "bspline5"},
    "bspline5-up6 (the default before e8f561b)": {"interpolation": "bspline5-up6"},
    "bspline7": {"interpolation": "bspline7"},
    "prefilter 0 (the default before --prefilter-sigma auto)": {"prefilter_sigma": 0.0},
}
# --shape-function auto's rule before 523b73d: no margin for the test's own noise, no misfit or texture test
RULE_BEFORE = {"CURVATURE_CONFIDENCE": 0.0, "RESIDUAL_FLOOR_FACTOR": np.inf, "RESIDUAL_CURVATURE_FACTOR": np.inf,
               "MAX_TEXTURELESS_FRACTION": 1.0, "CORRECTION_CONFIDENCE": np.inf}


@contextlib.contextmanager
def rule_before():
    """``--shape-function auto`` as it chose before 523b73d (RULE_BEFORE), for one block."""
    saved = {name: getattr(autochoice, name) for name in RULE_BEFORE}
    saved_quadratic = quadratic_error.CONFIDENCE
    for name, value in RULE_BEFORE.items():
        setattr(autochoice, name, value)
    quadratic_error.CONFIDENCE = np.inf  # nor the quadratic points' model error correction
    try:
        yield
    finally:
        for name, value in saved.items():
            setattr(autochoice, name, value)
        quadratic_error.CONFIDENCE = saved_quadratic
FIELDS = {
    "translation": ("translation", {"u": 0.37, "v": -0.21}),
    "rotation 0.5 deg": ("rotation", {"angle": 0.5}),
    "affine exx 1 %": ("affine", {"exx": 0.01}),
    "sinusoid 0.5 px / 100 px": ("sinusoid", {"amplitude": 0.5, "period": 100.0, "component": "u"}),
}


def analytic_speckle(model, *, size: int = SIZE, seed: int = 0, sigma: float = BLOB_SIGMA, tile: int = 16):
    """Gaussian blobs at the reference positions of the pixel centres under ``model`` (None: the reference).

    The reference position ``X`` of a deformed pixel ``x`` solves ``X + u(X) = x``, by
    fixed-point iteration (the fields here have gradients well below 1).
    """
    rng = np.random.default_rng(seed)
    margin = 20.0
    count = int(BLOB_DENSITY * (size + 2 * margin) ** 2)
    cx = rng.uniform(-margin, size + margin, count)
    cy = rng.uniform(-margin, size + margin, count)
    amplitude = rng.uniform(0.5, 1.0, count)
    cutoff = 6.0 * sigma
    cell = 16.0
    cell_x = np.floor((cx + margin) / cell).astype(int)
    cell_y = np.floor((cy + margin) / cell).astype(int)
    image = np.zeros((size, size))
    for top in range(0, size, tile):
        for left in range(0, size, tile):
            py, px = np.mgrid[top:top + tile, left:left + tile].astype(np.float64)
            qx, qy = px.copy(), py.copy()
            if model is not None:
                for _ in range(40):
                    values = model.evaluate(qx, qy)
                    qx, qy = px - values.u, py - values.v
            lo_x, hi_x = qx.min() - cutoff, qx.max() + cutoff
            lo_y, hi_y = qy.min() - cutoff, qy.max() + cutoff
            near = ((cell_x >= np.floor((lo_x + margin) / cell)) & (cell_x <= np.floor((hi_x + margin) / cell))
                    & (cell_y >= np.floor((lo_y + margin) / cell)) & (cell_y <= np.floor((hi_y + margin) / cell)))
            dx = qx.ravel()[:, None] - cx[near][None, :]
            dy = qy.ravel()[:, None] - cy[near][None, :]
            image[top:top + tile, left:left + tile] = (np.exp(-(dx * dx + dy * dy) / (2 * sigma * sigma))
                                                       @ amplitude[near]).reshape(tile, tile)
    return 20.0 + SCALE * image


def _interior(field, shape, margin):
    height, width = shape
    return (field.valid & (field.x >= margin) & (field.x <= width - 1 - margin) & (field.y >= margin)
            & (field.y <= height - 1 - margin))


def rms_vector_error(field, truth_u, truth_v, chosen):
    return float(np.sqrt(np.mean((field.u[chosen] - truth_u) ** 2 + (field.v[chosen] - truth_v) ** 2)))


def run(reference, deformed, recipe: dict, *, subset: int, step: int):
    options = CorrelateOptions(subset_size=subset, step=step, **recipe)
    start = time.perf_counter()
    field = correlate_pair(np.asarray(reference, np.float32), np.asarray(deformed, np.float32), options)
    return field, time.perf_counter() - start


def _decision(reference) -> str:
    decision = choose_prefilter(np.asarray(reference, np.float64))
    return f"{decision['nyquist_energy_fraction']:.3%} -> {decision['sigma']:g} px"


def section_synthetic(args, recipes):
    rows = []
    reference = analytic_speckle(None)
    for label, (name, params) in FIELDS.items():
        model = make_field(name, params, width=SIZE, height=SIZE)
        deformed = analytic_speckle(model)
        row = [label, _decision(reference)]
        for recipe in recipes.values():
            field, _ = run(reference, deformed, recipe, subset=31, step=args.step)
            chosen = _interior(field, reference.shape, 31)
            truth = model.evaluate(field.x[chosen], field.y[chosen])
            row.append(rms_vector_error(field, truth.u, truth.v, chosen))
        rows.append(row)
    table("analytic speckle (blobs 1.5 px), noise-free, 512 px, subset 31: RMS error vector (px)",
          ["pair", "auto: Nyquist share -> sigma", *recipes], rows)


def section_paper(args, recipes):
    recipes = {**recipes, "prefilter 1 + curvature correction": {"prefilter_sigma": 1.0, "curvature_correction": True}}
    rows = []
    for seed in (1, 0):
        pair = simulate_pair(preset="paper-500", seed=seed)
        row = [f"paper-500 seed {seed}", _decision(pair.reference)]
        for recipe in recipes.values():
            if recipe.get("shape_function") == "quadratic":
                row.append("-")
                continue
            field, _ = run(pair.reference, pair.deformed, recipe, subset=41, step=args.step)
            truth = pair.field.evaluate(field.x[field.valid], field.y[field.valid])
            row.append(float(np.mean(np.hypot(field.u[field.valid] - truth.u, field.v[field.valid] - truth.v))))
        rows.append(row)
    table("simulate --preset paper-500 (hard discs, no blur), subset 41: mean end-to-end error (px)",
          ["pair", "auto: Nyquist share -> sigma", *recipes], rows)


def section_noisy(args, recipes):
    noise = NOISE
    rng = np.random.default_rng(11)
    clean_ref = analytic_speckle(None)
    model = make_field("translation", {"u": 0.37, "v": -0.21}, width=SIZE, height=SIZE)
    clean_def = analytic_speckle(model)
    reference = clean_ref + noise * rng.standard_normal(clean_ref.shape)
    deformed = clean_def + noise * rng.standard_normal(clean_def.shape)
    rows = []
    for label, recipe in recipes.items():
        field, _ = run(reference, deformed, recipe, subset=31, step=args.step)
        chosen = _interior(field, reference.shape, 31)
        bound_u, bound_v = predicted_displacement_std(clean_ref, field.x[chosen], field.y[chosen], subset_size=31,
                                                      noise_sigma=noise)
        std_u, std_v = float(np.std(field.u[chosen])), float(np.std(field.v[chosen]))
        rows.append([label, field.meta["prefilter"]["sigma"], std_u, std_v, std_u / float(np.median(bound_u)),
                     std_v / float(np.median(bound_v))])
    table(f"analytic translation with noise {noise:g} grey levels (pattern std ~80), subset 31: random error / bound "
          f"(auto: {_decision(reference)})", ["recipe", "prefilter applied", "std u", "std v", "std u / bound",
                                              "std v / bound"], rows)


def section_interp(args):
    methods = ["auto", "bspline5-up4", "bspline5-up6", "bspline5-up8", "bspline3", "bspline5", "bspline7"]
    reference = analytic_speckle(None)
    rows = []
    for label, (name, params) in list(FIELDS.items())[:3]:
        model = make_field(name, params, width=SIZE, height=SIZE)
        deformed = analytic_speckle(model)
        row = [label]
        for method in methods:
            field, seconds = run(reference, deformed, {"interpolation": method}, subset=31, step=args.step)
            chosen = _interior(field, reference.shape, 31)
            truth = model.evaluate(field.x[chosen], field.y[chosen])
            row.append(f"{rms_vector_error(field, truth.u, truth.v, chosen):.3g} ({seconds:.2f} s)")
        rows.append(row)
    table("interpolants on the noise-free analytic pairs, subset 31: RMS error vector px (correlate seconds)",
          ["pair", *methods], rows)


def section_strained_filter(args):
    """Why a 1 px prefilter costs on the 1 % strain: a fixed Gaussian does not commute with the warp."""
    import cv2

    reference = analytic_speckle(None)
    model = make_field("affine", {"exx": 0.01}, width=SIZE, height=SIZE)
    deformed = analytic_speckle(model)

    def blur(image, sigma_x, sigma_y):
        return cv2.GaussianBlur(image, (0, 0), sigmaX=sigma_x, sigmaY=sigma_y, borderType=cv2.BORDER_REFLECT)

    cases = {"no prefilter": (reference, deformed),
             "1 px on both": (blur(reference, 1, 1), blur(deformed, 1, 1)),
             "1 px on the reference, 1.01 x 1 px on the deformed (the kernel strained with the image)":
                 (blur(reference, 1, 1), blur(deformed, 1.01, 1))}
    rows = []
    for label, (ref, defo) in cases.items():
        field, _ = run(ref, defo, {"prefilter_sigma": 0.0}, subset=31, step=args.step)
        chosen = _interior(field, reference.shape, 40)  # away from the reflected border of the blur
        truth = model.evaluate(field.x[chosen], field.y[chosen])
        error_u = field.u[chosen] - truth.u
        rows.append([label, rms_vector_error(field, truth.u, truth.v, chosen), float(np.mean(error_u)),
                     float(np.std(error_u))])
    table("analytic affine exx 1 %, images blurred before correlate_pair (prefilter 0), subset 31",
          ["images", "RMS error vector (px)", "mean u error", "std u error"], rows)


def section_shape(args):
    """--shape-function auto against affine and quadratic everywhere, noise-free and noisy (and auto's rule before)."""
    rng = np.random.default_rng(3)
    clean_ref = analytic_speckle(None)
    rows = []
    for label in ("translation", "affine exx 1 %", "rotation 0.5 deg", "sinusoid 0.5 px / 100 px"):
        name, params = FIELDS[label]
        model = make_field(name, params, width=SIZE, height=SIZE)
        clean_def = analytic_speckle(model)
        for noise in (0.0, NOISE):
            reference = clean_ref + noise * rng.standard_normal(clean_ref.shape)
            deformed = clean_def + noise * rng.standard_normal(clean_def.shape)
            fields = {shape: run(reference, deformed, {"shape_function": shape}, subset=31, step=args.step)
                      for shape in ("affine", "quadratic", "auto")}
            with rule_before():
                fields["before"] = run(reference, deformed, {"shape_function": "auto"}, subset=31, step=args.step)
            chosen = _interior(fields["affine"][0], reference.shape, 31)
            for field, _ in fields.values():
                chosen &= field.valid
            truth = model.evaluate(fields["affine"][0].x[chosen], fields["affine"][0].y[chosen])
            counts = [f"{f.meta['shape_function']['n_quadratic']} of {int(f.valid.sum())}"
                      for f in (fields["auto"][0], fields["before"][0])]
            rows.append([label, noise, *counts,
                         *[rms_vector_error(field, truth.u, truth.v, chosen) for field, _ in fields.values()],
                         *[f"{seconds:.2f}" for _, seconds in list(fields.values())[:3]]])
    table(f"--shape-function auto, subset 31, step {args.step}: RMS error vector (px) and correlate seconds "
          "(before: auto's rule before 523b73d)",
          ["pair", "noise", "auto: quadratic points", "before", "affine", "quadratic", "auto", "auto before",
           "s affine", "s quadratic", "s auto"], rows)


def section_border(args):
    """Where a pure translation takes the quadratic at the default step 5: the grid's border, before 523b73d."""
    speed = simulate_from_options(width=1000, field="translation", field_params={"u": 0.37, "v": -0.21},
                                  blur_sigma=0.9, seed=1)  # bench_correlate.py --section speed
    name, params = FIELDS["translation"]
    model = make_field(name, params, width=SIZE, height=SIZE)
    rng = np.random.default_rng(5)
    clean_ref, clean_def = analytic_speckle(None), analytic_speckle(model)
    pairs = {"speed pair, 1000 px": (speed.reference, speed.deformed, (0.37, -0.21))}
    for noise in (0.0, NOISE):
        pairs[f"analytic translation, 512 px, noise {noise:g}"] = (
            clean_ref + noise * rng.standard_normal(clean_ref.shape),
            clean_def + noise * rng.standard_normal(clean_def.shape), (0.37, -0.21))
    rows = []
    for label, (reference, deformed, (u, v)) in pairs.items():
        affine, _ = run(reference, deformed, {"shape_function": "affine"}, subset=31, step=5)
        auto, _ = run(reference, deformed, {}, subset=31, step=5)
        with rule_before():
            before, _ = run(reference, deformed, {}, subset=31, step=5)
        switched = np.isfinite(before.extras["d2udx2"]) if "d2udx2" in before.extras else np.zeros_like(before.valid)
        row = [label, int(affine.valid.sum()), auto.meta["shape_function"]["n_quadratic"],
               before.meta["shape_function"]["n_quadratic"]]
        for field in (affine, before, auto):
            group = switched & field.valid
            row.append(rms_vector_error(field, np.full(group.sum(), u), np.full(group.sum(), v), group)
                       if group.any() else "-")
        rows.append(row)
    table("translations, subset 31, step 5: points that take the quadratic, and the RMS error vector (px) at "
          "the points that took it before 523b73d", ["pair", "valid points", "auto: quadratic points", "before",
                                                       "there: affine", "auto before", "auto"], rows)


def occluded_translation(noise: float):
    """A translation behind a static dark object over the left 60 px (tests/unit/test_autochoice.py's pair)."""
    pair = simulate_from_options(width=300, speckle_size=0.02, speckle_spacing=0.02, blur_sigma=1.0, noise_sigma=noise,
                                 bit_depth=8, field="translation", field_params={"u": 0.3, "v": -0.2},
                                 speckle_motion="deform", seed=5)
    reference, deformed = pair.reference.astype(np.float32), pair.deformed.astype(np.float32)
    reference[:, :60] = deformed[:, :60] = 10.0
    return reference, deformed


def section_occluder(args):
    """Subsets across the edge of a static object in front of the specimen: affine, auto, auto before 523b73d."""
    rows = []
    for noise in (0.0, 3.0):
        reference, deformed = occluded_translation(noise)
        fields = {"affine": run(reference, deformed, {"shape_function": "affine"}, subset=31, step=5)[0],
                  "auto": run(reference, deformed, {}, subset=31, step=5)[0]}
        with rule_before():
            fields["before"] = run(reference, deformed, {}, subset=31, step=5)[0]
        both = fields["affine"].valid & fields["auto"].valid & fields["before"].valid
        near = both & (fields["affine"].x < 60 + 16)
        row = [noise, *[f"{f.meta['shape_function']['n_quadratic']}" for f in (fields["auto"], fields["before"])]]
        for group in (near, both & ~near):
            row += [rms_vector_error(f, np.full(group.sum(), 0.3), np.full(group.sum(), -0.2), group)
                    for f in fields.values()]
        rows.append(row)
    table("a translation (0.3, -0.2) px behind a static dark object (x < 60 px), 300 px, subset 31, step 5: "
          "RMS error vector (px)", ["noise", "auto: quadratic points", "before", "within a subset of the edge: affine",
                                    "auto", "auto before", "elsewhere: affine", "auto", "auto before"], rows)


# The plate with a hole (section ``hole``): DIC Challenge 1.0 Sample 12's geometry on a 400 px
# square (hole radius 51 px, dark background beyond x = 40 and x = 360, as that set's images).
HOLE_SIZE, HOLE_RADIUS, HOLE_CENTRE = 400, 51.0, 200.0
PLATE_LEFT, PLATE_RIGHT = 40.0, 360.0
BACKGROUND = 8.0  # grey level of the hole and the background


class KirschField:
    """Plane-stress displacement around a circular hole in a plate under uniaxial tension along y.

    Kirsch's solution as given by M. H. Sadd, "Elasticity: Theory, Applications, and
    Numerics", Academic Press (2005), section 8.4.8 (tension along the x axis there; here the
    load axis is y), with E = 1 so that ``strain`` is the far-field normal strain along y,
    Poisson's ratio ``nu``, plus a rigid ``shift`` (px). Inside the hole the field is that of
    the hole's edge along the same ray (the hole is background there, its value unused).
    """

    def __init__(self, strain: float, shift: tuple[float, float], *, nu: float = 0.3) -> None:
        self.strain, self.shift, self.nu = strain, shift, nu

    def evaluate(self, x, y):
        a, nu = HOLE_RADIUS, self.nu
        kappa = (3.0 - nu) / (1.0 + nu)
        dx, dy = np.asarray(x, np.float64) - HOLE_CENTRE, np.asarray(y, np.float64) - HOLE_CENTRE
        r = np.maximum(np.hypot(dx, dy), a)
        theta = np.arctan2(dx, dy)  # from the load axis
        scale = self.strain * a * (1.0 + nu) / 4.0  # S a / (8 mu) with mu = 1 / (2 (1 + nu))
        u_r = scale * ((r / a) * (kappa - 1.0) + 2.0 * a / r
                       + (2.0 * r / a + 2.0 * (kappa + 1.0) * a / r - 2.0 * a ** 3 / r ** 3) * np.cos(2.0 * theta))
        u_theta = -scale * (2.0 * r / a + 2.0 * (kappa - 1.0) * a / r + 2.0 * a ** 3 / r ** 3) * np.sin(2.0 * theta)
        u = u_r * np.sin(theta) + u_theta * np.cos(theta) + self.shift[0]
        v = u_r * np.cos(theta) - u_theta * np.sin(theta) + self.shift[1]
        return SimpleNamespace(u=u, v=v)


def kirsch_edge_tractions(model: KirschField, step: float = 1e-4) -> float:
    """The largest traction on the hole's edge (strain units; 0 for Kirsch's field), by central differences."""
    theta = np.linspace(0.05, np.pi - 0.05, 25)
    radius = HOLE_RADIUS + 10 * step  # the differences stay outside the hole
    x = HOLE_CENTRE + radius * np.sin(theta)
    y = HOLE_CENTRE + radius * np.cos(theta)
    ux = (model.evaluate(x + step, y).u - model.evaluate(x - step, y).u) / (2 * step)
    uy = (model.evaluate(x, y + step).u - model.evaluate(x, y - step).u) / (2 * step)
    vx = (model.evaluate(x + step, y).v - model.evaluate(x - step, y).v) / (2 * step)
    vy = (model.evaluate(x, y + step).v - model.evaluate(x, y - step).v) / (2 * step)
    nu = model.nu
    sxx, syy = (ux + nu * vy) / (1 - nu ** 2), (vy + nu * ux) / (1 - nu ** 2)
    sxy = (uy + vx) / (2 * (1 + nu))
    nx, ny = np.sin(theta), np.cos(theta)
    return float(np.max(np.hypot(sxx * nx + sxy * ny, sxy * nx + syy * ny)))


def _material(x, y):
    """1 on the plate, 0 in the hole and the background, a 1 px ramp between (the edges' blur)."""
    distance = np.minimum.reduce([np.hypot(x - HOLE_CENTRE, y - HOLE_CENTRE) - HOLE_RADIUS, x - PLATE_LEFT,
                                  PLATE_RIGHT - x])
    return np.clip(distance + 0.5, 0.0, 1.0)


def open_hole_pair(model: KirschField, noise: float, seed: int = 0):
    """Reference, deformed and the plate's mask: analytic speckle on the plate, static background."""
    py, px = np.mgrid[0:HOLE_SIZE, 0:HOLE_SIZE].astype(np.float64)
    qx, qy = px.copy(), py.copy()
    for _ in range(40):  # the reference position of every deformed pixel (gradients well below 1)
        values = model.evaluate(qx, qy)
        qx, qy = px - values.u, py - values.v
    reference = BACKGROUND + _material(px, py) * (analytic_speckle(None, size=HOLE_SIZE, seed=seed) - BACKGROUND)
    deformed = BACKGROUND + _material(qx, qy) * (analytic_speckle(model, size=HOLE_SIZE, seed=seed) - BACKGROUND)
    rng = np.random.default_rng(100 + seed)
    reference = reference + noise * rng.standard_normal(reference.shape)
    deformed = deformed + noise * rng.standard_normal(deformed.shape)
    return reference, deformed, _material(px, py) > 0.5


def section_hole(args):
    """--shape-function affine, auto and quadratic on the plate with a hole (Kirsch's field): where auto switches."""
    check = KirschField(0.003, (0.0, 0.0))
    print(f"\n(Kirsch field: the largest traction on the hole's edge is {kirsch_edge_tractions(check) / check.strain:.1e}"
          f" of the far-field stress: free edge)")
    rows = []
    half = 15
    for strain, shift in ((0.003, (0.2, -1.3)), (0.006, (0.3, -2.6))):
        model = KirschField(strain, shift)
        for noise in (0.0, 2.0, NOISE):
            reference, deformed, plate = open_hole_pair(model, noise)
            for masked in (False, True):
                pair = (np.asarray(reference, np.float32), np.asarray(deformed, np.float32))
                fields = {shape: correlate_pair(*pair, CorrelateOptions(subset_size=31, step=5, shape_function=shape),
                                                mask=plate if masked else None)
                          for shape in ("affine", "auto", "quadratic")}
                with rule_before():
                    fields["before"] = correlate_pair(*pair, CorrelateOptions(subset_size=31, step=5),
                                                      mask=plate if masked else None)
                auto = fields["auto"]
                switched = np.isfinite(auto.extras["d2udx2"]) if "d2udx2" in auto.extras else np.zeros_like(auto.valid)
                x, y = auto.x, auto.y
                truth = model.evaluate(x, y)
                chosen = _material(x, y) > 0.5  # the point's centre on the plate: its truth is defined
                for field in fields.values():
                    chosen &= field.valid
                # subsets that reach an edge (the hole's, the plate's), with a pixel for the edges' ramp
                on_edge = ((np.hypot(x - HOLE_CENTRE, y - HOLE_CENTRE) < HOLE_RADIUS + (half + 1) * np.sqrt(2))
                           | (x - half - 1 < PLATE_LEFT) | (x + half + 1 > PLATE_RIGHT))
                row = [f"{strain:.1%}", noise, "plate" if masked else "none",
                       f"{int(np.count_nonzero(switched & chosen))} of {int(np.count_nonzero(chosen))}"]
                for group in (chosen, chosen & switched & ~on_edge, chosen & switched & on_edge):
                    for field in (fields.values() if group is chosen else [fields[k] for k in ("affine", "auto")]):
                        row.append(rms_vector_error(field, truth.u[group], truth.v[group], group) if group.any() else "-")
                rows.append(row)
    table("plate with a hole (Kirsch, far-field strain along y, 400 px, hole radius 51 px, static dark background "
          "beyond x = 40 and 360), subset 31, step 5: RMS error vector (px) of affine / auto / quadratic",
          ["strain", "noise", "mask", "auto: quadratic points", "all: affine", "auto", "quadratic", "auto before",
           "switched, subset on the plate: affine", "auto", "switched, subset on an edge: affine", "auto"], rows)


def _sample15_pairs():
    """DIC Challenge 1.0 Sample 15: (label, reference, deformed, truth) of its three ramps."""
    folder = REALDATA / "dicchallenge1_sample15_vertical_steps"
    with open(folder / "ground_truth_v_vs_y_lagrangian.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    table_y = np.array([float(r["y_reference_px"]) for r in rows])
    reference = read_image(folder / "Reference.tif").data
    for ramp in ("K50", "K200", "K400"):
        table_v = np.array([float(r[f"v_{ramp}_px"]) for r in rows])
        yield (f"Sample 15 {ramp} (rows 31-960)", reference, read_image(folder / f"P200_{ramp}_N2.tif").data,
               lambda x, y, table_v=table_v: (np.zeros_like(x), np.interp(y, table_y, table_v)))


def section_quadratic_error(args):
    """The defaults with and without the quadratic points' model error correction, on curved fields."""
    pairs = []
    name, params = FIELDS["sinusoid 0.5 px / 100 px"]
    model = make_field(name, params, width=SIZE, height=SIZE)
    rng = np.random.default_rng(3)
    clean_ref, clean_def = analytic_speckle(None), analytic_speckle(model)

    def sinusoid(x, y):
        values = model.evaluate(x, y)
        return values.u, values.v

    everywhere = lambda field: True  # noqa: E731  (the interior points, as every section)
    for noise in (0.0, NOISE):
        pairs.append((f"analytic sinusoid, noise {noise:g}", clean_ref + noise * rng.standard_normal(clean_ref.shape),
                      clean_def + noise * rng.standard_normal(clean_def.shape), sinusoid, everywhere))
    if REALDATA.is_dir():
        for label, ref_path, def_path, _, truth in _real_pairs():
            if label.startswith("Star") and ref_path.is_file():
                pairs.append((label, read_image(ref_path).data, read_image(def_path).data, truth,
                              lambda field: field.x >= 1000))
        if (REALDATA / "dicchallenge1_sample15_vertical_steps").is_dir():
            pairs += [(*pair, lambda field: field.y <= 960) for pair in _sample15_pairs()]
    rows = []
    saved = quadratic_error.CONFIDENCE
    for label, reference, deformed, truth, where in pairs:
        errors = []
        for confidence in (np.inf, saved):
            quadratic_error.CONFIDENCE = confidence
            try:
                field, _ = run(reference, deformed, {}, subset=31, step=args.step)
            finally:
                quadratic_error.CONFIDENCE = saved
            chosen = _interior(field, np.shape(reference), 31) & where(field)
            true_u, true_v = truth(field.x[chosen], field.y[chosen])
            errors.append(rms_vector_error(field, true_u, true_v, chosen))
        info = field.meta["curvature_correction"]["quadratic_points"]
        rows.append([label, f"{info['n_corrected']} of {info['n_quadratic']}", errors[0], errors[1],
                     errors[1] / errors[0]])
    table(f"the quadratic points' model error, subset 31, step {args.step}: RMS error vector (px) of the defaults "
          "without and with it", ["pair", "corrected of the quadratic points", "without", "with", "with / without"],
          rows)
    if REALDATA.is_dir():
        _quadratic_error_on_noise()


def _quadratic_error_on_noise():
    """The correction's false alarms on pure noise: Star 2's static pair, the quadratic subset everywhere."""
    from dicpipe.correlate.autochoice import _grid_steps

    label, ref_path, def_path, _, _ = next(p for p in _real_pairs() if p[0].startswith("Star 2, noise floor"))
    reference, deformed = read_image(ref_path).data, read_image(def_path).data
    rows = []
    for step in (10, 5):
        field, _ = run(reference, deformed, {"shape_function": "quadratic"}, subset=31, step=step)
        chosen = _interior(field, reference.shape, 31) & (field.x >= 1000)
        second = {name: field.extras[name] for name in ("d2udx2", "d2udy2", "d2vdx2", "d2vdy2")}
        row = [step, rms_vector_error(field, 0.0, 0.0, chosen)]
        for confidence in (quadratic_error.CONFIDENCE, 0.0):
            saved, quadratic_error.CONFIDENCE = quadratic_error.CONFIDENCE, confidence
            try:
                estimate = quadratic_error.quadratic_model_error(field.valid, second, steps=_grid_steps(field.x, field.y),
                                                                 subset_size=31)
            finally:
                quadratic_error.CONFIDENCE = saved
            u, v = field.u - np.nan_to_num(estimate.error_u), field.v - np.nan_to_num(estimate.error_v)
            error = float(np.sqrt(np.mean(u[chosen] ** 2 + v[chosen] ** 2)))
            if confidence:
                row += [f"{sum(estimate.kept.values()) / (6 * field.valid.sum()):.3f}",
                        f"{np.isfinite(estimate.error_u)[chosen].mean():.3f}"]
            row.append(error)
        rows.append(row)
    table(f"{label}, the quadratic subset everywhere, subset 31: the correction's false alarms and their cost "
          "(RMS error vector, px)", ["step", "uncorrected", "terms passing", "points corrected", "with the test",
                                     "every term at every point"], rows)


def section_sample12(args):
    """Sample 12 (no truth): where --shape-function auto switches, and which solution a smaller subset backs.

    An affine subset of 17 px has (17^2 - 1) / (31^2 - 1) = 0.30 of the 31 px subset's model
    error (Schreier & Sutton 2002), at about twice its random error: a referee for the points
    where affine and quadratic disagree by more than the noise, and for the points whose model
    error auto subtracts, with and without the set's region-of-interest mask (plate minus hole).
    """
    folder = REALDATA / "dicchallenge1_sample12_openhole_cfrp"
    if not folder.is_dir():
        print(f"\n(Sample 12 skipped: {folder} is absent)")
        return
    reference = read_image(folder / "oht_cfrp_00.tiff").data.astype(np.float32)
    mask = read_image(folder / "roi_mask_from_ncorr.png").data > 127
    centre, radius = (194.0, 543.0), 51.0  # the hole (the set's SOURCE.md)
    rows = []
    for frame in ("05", "11"):
        deformed = read_image(folder / f"oht_cfrp_{frame}.tiff").data.astype(np.float32)
        for masked in (False, True):
            runs = {name: correlate_pair(reference, deformed, CorrelateOptions(step=args.step, **options),
                                         mask=mask if masked else None)
                    for name, options in (("affine", {"shape_function": "affine"}), ("auto", {"shape_function": "auto"}),
                                          ("referee", {"subset_size": 17, "shape_function": "affine"}))}
            auto = runs["auto"]
            switched = np.isfinite(auto.extras["d2udx2"]) if "d2udx2" in auto.extras else np.zeros_like(auto.valid)
            near_hole = np.hypot(auto.x - centre[0], auto.y - centre[1]) < 2 * radius + 20
            both = runs["affine"].valid & auto.valid & runs["referee"].valid
            row = [frame, "ROI" if masked else "none", f"{int(np.count_nonzero(switched))} of {int(auto.valid.sum())}",
                   int(np.count_nonzero(switched & near_hole))]
            corrected = np.isfinite(auto.extras["model_error_u"]) if "model_error_u" in auto.extras else ~auto.valid
            row.append(f"{int(np.count_nonzero(corrected))}")
            for group in (both & switched & near_hole, both & switched & ~near_hole, both & corrected):
                for name in ("affine", "auto"):
                    if not group.any():
                        row.append("-")
                        continue
                    distance = np.hypot(runs[name].u[group] - runs["referee"].u[group],
                                        runs[name].v[group] - runs["referee"].v[group])
                    row.append(f"{np.sqrt(np.mean(distance ** 2)):.4f} ({np.median(distance):.4f})")
            rows.append(row)
    table(f"DIC Challenge 1.0 Sample 12 (frames 5 and 11 against 0), subset 31, step {args.step}: RMS (median) "
          "distance (px) from an affine 17 px subset at the points auto measured with the quadratic, and at those "
          "whose affine model error it subtracted", ["frame", "mask", "auto: quadratic points",
                                                    "of them within 71 px of the hole's edge", "corrected points",
                                                    "near the hole: affine", "auto",
                                                    "elsewhere (the plate's edges): affine", "auto",
                                                    "corrected: affine", "auto"], rows)


def _cost_pairs() -> dict:
    """The two translations the cost sections time: bench_correlate.py's speed pair and the analytic pair."""
    speed = simulate_from_options(width=1000, field="translation", field_params={"u": 0.37, "v": -0.21},
                                  blur_sigma=0.9, seed=1)  # bench_correlate.py --section speed
    name, params = FIELDS["translation"]
    pairs = {"speed pair, 1000 px translation": (speed.reference, speed.deformed),
             "analytic translation, 512 px": (analytic_speckle(None),
                                              analytic_speckle(make_field(name, params, width=SIZE, height=SIZE)))}
    return {label: tuple(np.asarray(image, np.float32) for image in pair) for label, pair in pairs.items()}


def _alternated(reference, deformed, option: str, choices: tuple[str, str], stage: str, rounds: int):
    """Best seconds of ``correlate_pair`` per value of ``option`` (alternated, subset 31, step 5), the second
    value's best ``meta["timings"][stage]`` and its last field."""
    correlate_pair(reference, deformed, CorrelateOptions())  # compiles the kernels
    seconds = {choice: [] for choice in choices}
    stages = []
    for _ in range(rounds):
        for choice in choices:
            field, elapsed = run(reference, deformed, {option: choice}, subset=31, step=5)
            seconds[choice].append(elapsed)
            if choice == choices[1]:
                stages.append(field.meta["timings"][stage])
                last = field
    return {choice: min(values) for choice, values in seconds.items()}, min(stages), last


def section_shape_cost(args, rounds: int = 5):
    """Seconds of --shape-function auto against affine, alternated, best of N, subset 31, step 5.

    Two translations: bench_correlate.py's speed pair (1000 x 1000) and the analytic pair
    (512 px). At step 5 a few points at the grid's border choose the quadratic on both.
    """
    rows = []
    for label, (reference, deformed) in _cost_pairs().items():
        best, stage, field = _alternated(reference, deformed, "shape_function", ("affine", "auto"), "shape_function",
                                         rounds)
        info = field.meta["shape_function"]
        rows.append([label, info["n_quadratic"] + info["n_affine"], info["n_quadratic"], best["affine"], best["auto"],
                     best["auto"] / best["affine"], stage])
    table(f"--shape-function auto against affine, subset 31, step 5 (best of {rounds}, alternated; wall clock)",
          ["pair", "points", "auto: quadratic points", "affine s", "auto s", "auto / affine",
           "auto's shape stage s (best)"], rows)


def section_interp_cost(args, rounds: int = 5):
    """Seconds of --interpolation auto against bspline5-up6, alternated, best of N, subset 31, step 5.

    The speed pair (its trial step does not take the exact spline: the cost of the decision) and
    the analytic noise-free translation (it does: the cost of the last step at every point).
    """
    rows = []
    for label, (reference, deformed) in _cost_pairs().items():
        best, stage, field = _alternated(reference, deformed, "interpolation", ("bspline5-up6", "auto"),
                                         "interpolation", rounds)
        info = field.meta["interpolant"]
        rows.append([label, int(field.valid.sum()), f"{info['floor_ratio']:.3g}", info["polished"],
                     best["bspline5-up6"], best["auto"], best["auto"] / best["bspline5-up6"], stage])
    table(f"--interpolation auto against bspline5-up6, subset 31, step 5 (best of {rounds}, alternated; wall clock)",
          ["pair", "points", "trial floor ratio", "exact spline taken", "bspline5-up6 s", "auto s", "auto / grid",
           "auto's stage s (best)"], rows)


def _real_pairs():
    """(label, reference path, deformed path, subset, truth(x, y) -> (u, v) or None)."""
    s3 = REALDATA / "dicchallenge1_sample3_translation"
    s14 = REALDATA / "dicchallenge1_sample14_sine_sweep"
    s12 = REALDATA / "dicchallenge1_sample12_openhole_cfrp"
    star1 = REALDATA / "dicchallenge2_star1_disp_nonoise"
    star3 = REALDATA / "dicchallenge2_star3_strain_nonoise"
    star2 = REALDATA / "dicchallenge2_star2_disp_noisy"
    star4 = REALDATA / "dicchallenge2_star4_strain_noisy"
    oc = REALDATA / "opencorr_speckle_affine"

    def sample14(x, y):
        with open(s14 / "ground_truth_u_vs_x.csv", newline="") as handle:
            rows = list(csv.DictReader(handle))
        table_x = np.array([float(r["x_px"]) for r in rows])
        table_u = np.array([float(r["u_L5_px"]) for r in rows])
        return np.interp(x, table_x, table_u), np.zeros_like(y)

    def star(x, y, kind):
        period = 10.0 + 0.07 * x
        if kind == 1:
            return np.zeros_like(x), 0.5 * np.cos(2 * np.pi * (y - 250) / period)
        return np.zeros_like(x), 0.05 * period / (2 * np.pi) * np.sin(2 * np.pi * (y - 250) / period)

    return [
        ("Sample 3, 0.3 px shift", s3 / "Sample3 Reference.tif", s3 / "Sample3-003 X0.30 Y0.30 N2 C0 R0.tif", 31,
         lambda x, y: (np.full_like(x, 0.3), np.full_like(y, 0.3))),
        ("Sample 14 L5", s14 / "Sample14 Reference.tif", s14 / "Sample14 L5 Amp0.1b.tif", 31, sample14),
        ("Sample 12 frame 5 (no truth)", s12 / "oht_cfrp_00.tiff", s12 / "oht_cfrp_05.tiff", 31, None),
        ("Star 1 (x >= 1000: periods >= 80 px)", star1 / "DIC_Challenge_Wave_Reference_NoiseFree.tif",
         star1 / "DIC_Challenge_Wave_Deformed_NoiseFree.tif", 31, lambda x, y: star(x, y, 1)),
        ("Star 3 (x >= 1000)", star3 / "DIC_Challenge_Wave_Reference_Strain.tif", star3 / "DIC_Challenge_Wave_Deformed_Strain.tif",
         31, lambda x, y: star(x, y, 3)),
        ("Star 2, noisy (x >= 1000)", star2 / "DIC_Challenge_Wave_Reference_Noisy.tif",
         star2 / "DIC_Challenge_Wave_Deformed_Noisy.tif", 31, lambda x, y: star(x, y, 1)),
        ("Star 2, noise floor: a second static image (x >= 1000)", star2 / "DIC_Challenge_Wave_Reference_Noisy.tif",
         star2 / "DIC_Challenge_Wave_Noisy2.tif", 31, lambda x, y: (np.zeros_like(x), np.zeros_like(y))),
        ("Star 4, noisy (x >= 1000)", star4 / "DIC_Challenge_Wave_Reference_Strain_Noise.tif",
         star4 / "DIC_Challenge_Wave_Deformed_Strain_Noise.tif", 31, lambda x, y: star(x, y, 3)),
        ("OpenCorr Pattern 1 translation", oc / "Pattern_1.bmp", oc / "Pattern_1_Translation.bmp", 31,
         lambda x, y: (np.full_like(x, 7.085), np.full_like(y, 7.085))),
        ("OpenCorr Pattern 1 tension", oc / "Pattern_1.bmp", oc / "Pattern_1_Tension.bmp", 31,
         lambda x, y: (0.02 * x, -0.01 * (y - 250))),
    ]


def section_real(args, recipes):
    if not REALDATA.is_dir():
        print(f"\n(real sets skipped: {REALDATA} is absent)")
        return
    recipes = {k: v for k, v in recipes.items() if k in ("defaults", "affine (the default before 523b73d)",
                                                        "prefilter auto", "prefilter 1", "bspline5", "bspline5-up8",
                                                        "quadratic + bspline5",
                                                        "bspline5-up6 (the default before e8f561b)", "bspline7",
                                                        "prefilter 0 (the default before --prefilter-sigma auto)")}
    rows = []
    for label, ref_path, def_path, subset, truth in _real_pairs():
        if not (ref_path.is_file() and def_path.is_file()):
            continue
        reference, deformed = read_image(ref_path).data, read_image(def_path).data
        row = [label, _decision(reference)]
        baseline = None
        for recipe in recipes.values():
            field, _ = run(reference, deformed, recipe, subset=subset, step=args.step)
            if truth is None:
                if baseline is None:
                    baseline = field
                    row.append(f"{int(field.valid.sum())} valid")
                else:
                    both = baseline.valid & field.valid
                    change = float(np.sqrt(np.mean((field.u[both] - baseline.u[both]) ** 2
                                                   + (field.v[both] - baseline.v[both]) ** 2)))
                    row.append(f"RMS change {change:.3g}")
                continue
            chosen = _interior(field, reference.shape, subset)
            if label.startswith("Star"):
                chosen &= field.x >= 1000
            true_u, true_v = truth(field.x[chosen], field.y[chosen])
            row.append(rms_vector_error(field, true_u, true_v, chosen))
        rows.append(row)
    table("real and external sets, subset 31: RMS error vector (px) against the published truth",
          ["pair", "auto: Nyquist share -> sigma", *recipes], rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sections", nargs="+", default=["synthetic", "paper", "noisy", "interp", "strained-filter",
                                                          "shape", "border", "occluder", "hole", "sample12",
                                                          "shape-cost", "interp-cost", "quadratic-error", "real"])
    parser.add_argument("--step", type=int, default=10)
    args = parser.parse_args()
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                            cwd=Path(__file__).resolve().parent).stdout.strip()
    print(f"# bench_defaults: {platform.machine()}, {os.cpu_count()} cores, commit {commit}, "
          f"{time.strftime('%Y-%m-%d', time.gmtime())}, step {args.step}")
    sections = {
        "synthetic": lambda: section_synthetic(args, RECIPES),
        "paper": lambda: section_paper(args, RECIPES),
        "noisy": lambda: section_noisy(args, RECIPES),
        "interp": lambda: section_interp(args),
        "strained-filter": lambda: section_strained_filter(args),
        "shape": lambda: section_shape(args),
        "border": lambda: section_border(args),
        "occluder": lambda: section_occluder(args),
        "hole": lambda: section_hole(args),
        "sample12": lambda: section_sample12(args),
        "shape-cost": lambda: section_shape_cost(args),
        "quadratic-error": lambda: section_quadratic_error(args),
        "interp-cost": lambda: section_interp_cost(args),
        "real": lambda: section_real(args, RECIPES),
    }
    unknown = sorted(set(args.sections) - set(sections))
    if unknown:
        raise SystemExit(f"unknown section(s) {', '.join(unknown)}; choose from {', '.join(sections)}")
    for name in args.sections:
        sections[name]()

if __name__ == "__main__":
    main()
