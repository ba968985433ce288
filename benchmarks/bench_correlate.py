"""Benchmarks of the correlate pipeline: search paths, accuracy, speed, memory.

Run ``python benchmarks/bench_correlate.py [--section NAME ...]``; each section prints a
table on stdout. Sections:

- ``search``: box-filter vs per-point matchTemplate integer search (1000 x 1000, subset 31,
  step 5) for several search radii; the numbers behind ``zncc``'s automatic choice.
- ``accuracy``: Basic and Extended DIC on noise-free simulator pairs (500 px, blur 0.8 and 1 px,
  subset 31, step 10): sub-pixel translation, 1 % affine strain, 0.5 deg rotation; without
  and with a 1 px prefilter.
- ``paper``: the paper's own images (``simulate_pair(preset="paper-500")``, no blur,
  subset 41, speckle seeds 1 and 0): mean end-to-end error of Basic and Extended DIC,
  without and with a 1 px prefilter, and with ``--curvature-correction``.
- ``paper-floor``: where Extended DIC's error on those images comes from: bias and spread of
  u and v, and the first-order (affine) subset's model error on the curved cantilever field
  predicted from the field's exact second derivatives (Schreier & Sutton 2002), for the
  largest displacement 5 px (the preset) and 1 px, prefilter 0 and 1, affine and quadratic.
- ``curvature``: ``--curvature-correction`` (the affine subset's model error, estimated from
  the measured gradients, subtracted) on the paper-500 images (seeds 0 and 1, largest
  displacement 5 and 1 px, prefilter 0 and 1 px, steps 5/10/20, windows 1-4 subsets,
  subsets 31/41/51), on a parabolic field of band-limited blobs, and its cost in noise
  (translation with noise, where there is no model error to remove).
- ``speed``: whole-pipeline points per second, 1000 x 1000 pair, subset 31, step 5.
- ``basic-threads``: Basic DIC on the speed pair with a thread budget of 1 (the box search's
  offsets in one thread) against all cores, alternating rounds; checks the fields' bits agree.
- ``seeded``: displacements beyond the search radius (translation 12 px, rotation 3 deg).
- ``seeded-paper``: the paper's 2000 px cantilever images (largest displacement 20 px): the
  uniqueness of the seed's whole-image peak (subset vs 3-subset window) and the seeded path
  against a plain search of radius 23, Basic and Extended DIC, subsets 21/31/41, steps 32/16.
- ``memory``: a 2000 x 2000 pair with step 1 (every pixel a point), in a child process,
  peak RSS from ``resource.getrusage``; ``--memory-method extended`` for IC-GN too (slow),
  ``extended-corrected`` with ``--curvature-correction``.
- ``threshold``: peak ZNCC of true and of unrelated pairs (the default ``--zncc-threshold``).
- ``realdata``: DIC Challenge Sample 14 (sine sweep) and Stars 1 and 3 (if ../shared/realdata exists).

Timings are wall-clock on whatever machine runs this; on the development machine
(2 cores, shared with three other engineers' jobs) they are pessimistic.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np

from dicpipe.correlate import CorrelateOptions, correlate_pair

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

from _table import table  # noqa: E402


def simulated(width: int, field: str, params: dict, *, blur: float = 0.9, seed: int = 1, preset=None):
    from dicpipe.simulate.pair import simulate_from_options

    kwargs = {} if preset else {"width": width, "field": field, "field_params": params}
    pair = simulate_from_options(preset=preset, blur_sigma=blur, seed=seed, **kwargs)
    return pair.reference.astype(np.float32), pair.deformed.astype(np.float32), pair.field


def errors(result, model) -> dict[str, float]:
    truth = model.evaluate(result.x, result.y)
    ok = result.valid
    eu = (result.u - truth.u)[ok]
    ev = (result.v - truth.v)[ok]
    e2e = np.hypot(eu, ev)
    if e2e.size == 0:
        nan = float("nan")
        return {"n_valid": 0, "n": int(ok.size), "rms_u": nan, "rms_v": nan, "rms_e2e": nan,
                "mean_e2e": nan, "max_e2e": nan}
    return {"n_valid": int(ok.sum()), "n": int(ok.size), "rms_u": float(np.sqrt(np.mean(eu ** 2))),
            "rms_v": float(np.sqrt(np.mean(ev ** 2))), "rms_e2e": float(np.sqrt(np.mean(e2e ** 2))),
            "mean_e2e": float(np.mean(e2e)), "max_e2e": float(np.max(e2e))}


def section_search() -> None:
    from dicpipe.correlate.grid import make_grid
    from dicpipe.correlate.zncc import estimate_search_cost, zncc_search

    reference, deformed, _ = simulated(1000, "translation", {"u": 0.37, "v": -0.21})
    grid = make_grid(reference.shape, subset_size=31, step=5)
    x, y = grid.x[grid.inside], grid.y[grid.inside]
    rows = []
    for radius in (2, 4, 6, 8, 10, 15):
        times = {}
        for method in ("box", "template"):
            started = time.perf_counter()
            zncc_search(reference, deformed, x, y, subset_size=31, search_radius=radius, method=method)
            times[method] = time.perf_counter() - started
        model = estimate_search_cost(n_points=x.size, crop_area=1000 * 1000, subset_size=31, search_radius=radius)
        _, chosen = zncc_search(reference, deformed, x[:1], y[:1], subset_size=31, search_radius=radius)
        auto = "box" if model["box"] < model["template"] else "template"
        rows.append([radius, x.size, times["box"], times["template"], x.size / times["box"],
                     x.size / times["template"], model["box"], model["template"], auto])
    table("Integer search: box filter vs per-point matchTemplate (1000 x 1000, subset 31, step 5)",
          ["radius px", "points", "box s", "template s", "box pts/s", "template pts/s",
           "model box s", "model template s", "auto picks"], rows)


def section_accuracy() -> None:
    cases = [
        ("translation (0.37, -0.21) px", "translation", {"u": 0.37, "v": -0.21}),
        ("affine exx 1 %, eyy -0.5 %, gxy 0.5 %", "affine", {"exx": 0.01, "eyy": -0.005, "gxy": 0.005}),
        ("rotation 0.5 deg", "rotation", {"angle": 0.5}),
    ]
    rows = []
    for blur in (0.8, 1.0):
        for label, field, params in cases:
            reference, deformed, model = simulated(500, field, params, blur=blur)
            for method in ("basic", "extended"):
                for prefilter in (0.0, 1.0):
                    options = CorrelateOptions(method=method, subset_size=31, step=10, prefilter_sigma=prefilter)
                    e = errors(correlate_pair(reference, deformed, options), model)
                    rows.append([blur, label, method, prefilter, f"{e['n_valid']}/{e['n']}", e["rms_u"], e["rms_v"],
                                 e["rms_e2e"], e["mean_e2e"], e["max_e2e"]])
    table("Accuracy on noise-free simulator pairs (500 px, subset 31, step 10; errors px)",
          ["blur px", "field", "method", "prefilter sigma", "valid", "RMS u", "RMS v", "RMS e2e", "mean e2e",
           "max e2e"], rows)


def section_paper() -> None:
    rows = []
    for seed in (1, 0):
        reference, deformed, model = simulated(500, "", {}, blur=0.0, preset="paper-500", seed=seed)
        for method, prefilter, curvature in (("basic", 0.0, False), ("basic", 1.0, False), ("extended", 0.0, False),
                                             ("extended", 1.0, False), ("extended", 1.0, True)):
            options = CorrelateOptions(method=method, subset_size=41, step=10, prefilter_sigma=prefilter,
                                       curvature_correction=curvature)
            result = correlate_pair(reference, deformed, options)
            e = errors(result, model)
            rows.append([seed, method, prefilter, "yes" if curvature else "no", f"{e['n_valid']}/{e['n']}",
                         e["mean_e2e"], e["rms_e2e"], e["max_e2e"], result.meta["initial_guess_strategy"],
                         result.meta["timings"]["total"]])
    table("The paper's images (preset paper-500, cantilever, no blur, subset 41, step 10; errors px)",
          ["seed", "method", "prefilter sigma", "curvature correction", "valid", "mean e2e", "RMS e2e", "max e2e",
           "guess", "time s"], rows)


def _second_derivatives(model, x: np.ndarray, y: np.ndarray, step: float = 0.5) -> dict[str, np.ndarray]:
    """Central differences (step px) of the model's exact gradients: u_xx, u_yy, v_xx, v_yy (1/px)."""
    plus_x, minus_x = model.evaluate(x + step, y), model.evaluate(x - step, y)
    plus_y, minus_y = model.evaluate(x, y + step), model.evaluate(x, y - step)
    return {"u_xx": (plus_x.dudx - minus_x.dudx) / (2 * step), "u_yy": (plus_y.dudy - minus_y.dudy) / (2 * step),
            "v_xx": (plus_x.dvdx - minus_x.dvdx) / (2 * step), "v_yy": (plus_y.dvdy - minus_y.dvdy) / (2 * step)}


def section_paper_floor() -> None:
    """Decompose Extended DIC's error on the paper-500 images (project issue #3).

    A first-order (affine) subset shape function fitted to a field with second
    derivatives is biased at the subset centre by about ``1/2 (u_xx <dx^2> + u_yy <dy^2>)``
    with ``<dx^2> = (S^2 - 1) / 12`` for a square subset of S px and a texture with no
    preferred place (Schreier & Sutton 2002, "Systematic errors in digital image
    correlation due to undermatched subset shape functions", Exp. Mech. 42:303,
    doi:10.1007/BF02410987). The table gives that prediction from the field model and the
    mean error once it is subtracted: if the residual matches the 1 px case, the model
    error is the displacement-dependent part of the floor. The last column is the same
    run with ``curvature_correction=True``, which estimates that error per subset from the
    measured gradients (no truth; :mod:`dicpipe.correlate.curvature`).
    """
    from dicpipe.simulate.pair import simulate_pair, simulate_from_options

    rows, phase_rows = [], []
    edges = np.linspace(0.0, 1.0, 11)
    for largest in (5.0, 1.0):
        pair = simulate_pair(preset="paper-500", field_params={"max_displacement": largest})
        reference, deformed, model = pair.reference.astype(np.float32), pair.deformed.astype(np.float32), pair.field
        cases = [("affine", 0.0, 41, {}), ("affine", 1.0, 41, {}), ("quadratic", 1.0, 41, {})]
        if largest == 5.0:
            cases += [("affine", 1.0, 31, {}), ("affine", 1.0, 51, {}), ("affine", 1.0, 41, {"tolerance": 1e-5}),
                      ("affine", 1.0, 41, {"tolerance": "paper"}), ("affine", 1.0, 41, {"interpolation": "bspline5"})]
        for shape, prefilter, subset, extra in cases:
            moment = (subset ** 2 - 1) / 12.0
            options = CorrelateOptions(method="extended", subset_size=subset, step=10, prefilter_sigma=prefilter,
                                       shape_function=shape, **extra)
            result = correlate_pair(reference, deformed, options)
            truth = model.evaluate(result.x, result.y)
            ok = result.valid
            eu, ev = (result.u - truth.u)[ok], (result.v - truth.v)[ok]
            curvature = _second_derivatives(model, result.x[ok], result.y[ok])
            predicted_u = 0.5 * (curvature["u_xx"] + curvature["u_yy"]) * moment if shape == "affine" else 0.0 * eu
            predicted_v = 0.5 * (curvature["v_xx"] + curvature["v_yy"]) * moment if shape == "affine" else 0.0 * ev
            interior = (result.x[ok] >= 60) & (result.x[ok] <= 440) & (result.y[ok] >= 60) & (result.y[ok] <= 440)
            e2e = np.hypot(eu, ev)
            measured = "-"
            if shape == "affine":
                corrected = correlate_pair(reference, deformed, replace(options, curvature_correction=True))
                ok_c = corrected.valid
                measured = float(np.hypot(corrected.u - truth.u, corrected.v - truth.v)[ok_c].mean())
                for name, true, error in (() if extra or subset != 41 else (("u", truth.u[ok], eu), ("v", truth.v[ok], ev))):
                    phase = np.clip(np.digitize(true - np.floor(true), edges) - 1, 0, 9)
                    phase_rows.append([largest, prefilter, name] + [float(error[phase == b].mean()) if np.sum(phase == b) > 5
                                                                    else "-" for b in range(10)])
            variant = ", ".join(f"{k} {v}" for k, v in extra.items()) or "-"
            rows.append([largest, shape, prefilter, subset, variant, int(ok.sum()), float(e2e.mean()), float(e2e[interior].mean()),
                         float(eu.mean()), float(eu.std()), float(ev.mean()), float(ev.std()),
                         float(np.mean(predicted_v)), float(np.corrcoef(ev, predicted_v)[0, 1]) if shape == "affine"
                         else "-", float(np.hypot(eu - predicted_u, ev - predicted_v).mean()), measured])
    table("Error floor on the paper's images (paper-500, no blur, Extended DIC, step 10; px). "
          "'model v' = predicted affine model error of v, mean; 'corr' = its correlation with the error of v; "
          "'mean e2e - model' = mean e2e after subtracting the prediction; "
          "'corrected' = with --curvature-correction (no truth)",
          ["largest displacement px", "shape", "prefilter", "subset", "option", "valid", "mean e2e", "mean e2e interior",
           "bias u", "std u", "bias v", "std v", "model v", "corr", "mean e2e - model",
           "mean e2e corrected"], rows)
    motion_rows = []
    for largest in (5.0, 1.0):
        for motion in ("rigid", "deform"):
            pair = simulate_from_options(preset="paper-500", speckle_motion=motion, field_params={"max_displacement": largest})
            options = CorrelateOptions(subset_size=41, step=10, prefilter_sigma=1.0, curvature_correction=True)
            result = correlate_pair(pair.reference.astype(np.float32), pair.deformed.astype(np.float32), options)
            truth = pair.field.evaluate(result.x, result.y)
            e2e = np.hypot(result.u - truth.u, result.v - truth.v)[result.valid]
            motion_rows.append([largest, motion, int(result.valid.sum()), float(e2e.mean()), float(e2e.max())])
    table("What is left with --prefilter-sigma 1 --curvature-correction (subset 41, step 10; px): hard discs "
          "that keep their shape (rigid, the paper's) or strain with the field (deform)",
          ["largest displacement px", "speckle motion", "valid", "mean e2e", "max e2e"], motion_rows)
    table("Mean error (px) of affine Extended DIC against the fractional part of the true displacement "
          "(subset 41, bins of 0.1 px; the sub-pixel phase bias of the unblurred, aliased images)",
          ["largest displacement px", "prefilter", "component"] + [f"{a:.1f}-{b:.1f}" for a, b in zip(edges[:-1], edges[1:])],
          phase_rows)


def section_curvature() -> None:
    """The curvature correction of the affine shape function (dicpipe.correlate.curvature)."""
    from dicpipe.simulate.pair import simulate_pair

    sys.path.insert(0, str(REPO))
    from tests.unit._blobs import pair as blob_pair

    def mean_e2e(result, truth_u, truth_v) -> tuple[float, float, int]:
        ok = result.valid
        e2e = np.hypot(result.u - truth_u, result.v - truth_v)[ok]
        return float(e2e.mean()), float(e2e.max()), int(ok.sum())

    rows = []
    for largest in (5.0, 1.0):
        for seed in (0, 1):
            sim = simulate_pair(preset="paper-500", field_params={"max_displacement": largest}, seed=seed)
            reference, deformed = sim.reference.astype(np.float32), sim.deformed.astype(np.float32)
            cases = [(41, 10, 1.0), (41, 10, 0.0)]
            if largest == 5.0 and seed == 0:
                cases += [(41, 5, 1.0), (41, 20, 1.0), (31, 10, 1.0), (51, 10, 1.0)]
            for subset, step, prefilter in cases:
                base = CorrelateOptions(subset_size=subset, step=step, prefilter_sigma=prefilter)
                result = correlate_pair(reference, deformed, base)
                truth = sim.field.evaluate(result.x, result.y)
                raw = mean_e2e(result, truth.u, truth.v)
                cells = []
                for factor in (1.0, 2.0, 3.0, 4.0):
                    window = int(round(factor * subset))
                    if window < 2 * step:
                        cells.append("-")
                        continue
                    options = CorrelateOptions(subset_size=subset, step=step, prefilter_sigma=prefilter,
                                               curvature_correction=True, curvature_window=window)
                    corrected = correlate_pair(reference, deformed, options)
                    cells.append(mean_e2e(corrected, truth.u, truth.v)[0])
                rows.append([f"paper-500 seed {seed}, largest {largest:g} px", subset, step, prefilter, raw[2], raw[0],
                             *cells])
    centre = 130.0

    def parabola(X, Y):
        return 1.5e-4 * (X - centre) ** 2 + 0.3, -1e-4 * (Y - centre) ** 2 - 0.2

    reference, deformed = (a.astype(np.float32) for a in blob_pair((260, 260), parabola, sigma=1.6, seed=4))
    for subset in (31, 41):
        result = correlate_pair(reference, deformed, CorrelateOptions(subset_size=subset, step=8))
        raw = mean_e2e(result, *parabola(result.x, result.y))
        cells = []
        for factor in (1.0, 2.0, 3.0, 4.0):
            options = CorrelateOptions(subset_size=subset, step=8, curvature_correction=True,
                                       curvature_window=int(round(factor * subset)))
            corrected = correlate_pair(reference, deformed, options)
            cells.append(mean_e2e(corrected, *parabola(corrected.x, corrected.y))[0])
        rows.append(["blobs, parabola u_xx 3e-4, v_yy -2e-4 /px", subset, 8, 0.0, raw[2], raw[0], *cells])
    table("Curvature correction: mean e2e error (px) without and with it, by window (multiples of the subset)",
          ["images", "subset", "step", "prefilter", "valid", "without", "window 1 S", "2 S", "3 S (default)", "4 S"], rows)

    # Quadratic surfaces against planes for the second derivatives (curvature.DEFAULT_FIT), on
    # the study's 500 px grid (step 6): the planes' slope is the window centroid's, which differs
    # from the point's where the window is one-sided, and large subsets leave few points whose
    # window is whole. Same correlation, the correction recomputed with each fit.
    import cv2

    from dicpipe.correlate.curvature import affine_model_error, subset_model_sensitivity
    from dicpipe.correlate.icgn import prepare_reference
    from dicpipe.correlate.pipeline import prefilter_radius

    sim = simulate_pair(preset="paper-500")
    reference, deformed = sim.reference.astype(np.float32), sim.deformed.astype(np.float32)
    size = 2 * prefilter_radius(1.0) + 1
    prepared = prepare_reference(cv2.GaussianBlur(reference, (size, size), 1.0, borderType=cv2.BORDER_REFLECT))
    fit_rows = []
    for subset in (41, 61, 101):
        result = correlate_pair(reference, deformed, CorrelateOptions(subset_size=subset, step=6, search_radius=8,
                                                                      prefilter_sigma=1.0))
        ok = result.valid
        truth = sim.field.evaluate(result.x, result.y)
        sensitivity = np.full(ok.shape + (2, 6), np.nan)
        sensitivity[ok] = subset_model_sensitivity(prepared.grad_x, prepared.grad_y, result.x[ok].astype(int),
                                                   result.y[ok].astype(int), subset_size=subset)
        cells = [float(np.hypot(result.u - truth.u, result.v - truth.v)[ok].mean())]
        for fit in ("quadratic", "plane"):
            model = affine_model_error(result.x, result.y, ok, result.gradients, subset_size=subset,
                                       sensitivity=sensitivity, fit=fit)
            done = ok & np.isfinite(model.error_u)
            u = np.where(done, result.u - model.error_u, result.u)
            v = np.where(done, result.v - model.error_v, result.v)
            cells.append(float(np.hypot(u - truth.u, v - truth.v)[ok].mean()))
        fit_rows.append([subset, int(ok.sum()), *cells])
    table("Second derivatives from quadratic surfaces (default) or planes: paper-500, prefilter 1 px, step 6, "
          "default window (3 subsets); mean e2e error (px)",
          ["subset", "valid", "without correction", "quadratic", "plane"], fit_rows)

    # The cost where there is nothing to correct: a translation with noise.
    def translation(X, Y):
        return 0.37 + 0 * X, -0.21 + 0 * Y

    clean_ref, clean_def = blob_pair((400, 400), translation, sigma=1.6, seed=2)
    rng = np.random.default_rng(7)
    noise_rows = []
    for sigma in (0.005, 0.02):
        stds = {False: [], True: [], "plane": []}
        for _ in range(3):
            ref = (clean_ref + rng.normal(0, sigma, clean_ref.shape)).astype(np.float32)
            de = (clean_def + rng.normal(0, sigma, clean_def.shape)).astype(np.float32)
            for corrected in (False, True):
                result = correlate_pair(ref, de, CorrelateOptions(subset_size=31, step=10,
                                                                  curvature_correction=corrected))
                ok = result.valid
                stds[corrected].append([np.std(result.u[ok]), np.std(result.v[ok])])
            # the same correction with planes (fit="plane"), recomputed from the uncorrected result
            uncorrected = correlate_pair(ref, de, CorrelateOptions(subset_size=31, step=10))
            ok = uncorrected.valid
            gradients = prepare_reference(ref)
            sensitivity = np.full(ok.shape + (2, 6), np.nan)
            sensitivity[ok] = subset_model_sensitivity(gradients.grad_x, gradients.grad_y, uncorrected.x[ok].astype(int),
                                                       uncorrected.y[ok].astype(int), subset_size=31)
            model = affine_model_error(uncorrected.x, uncorrected.y, ok, uncorrected.gradients, subset_size=31,
                                       sensitivity=sensitivity, fit="plane")
            done = ok & np.isfinite(model.error_u)
            stds["plane"].append([np.std(np.where(done, uncorrected.u - model.error_u, uncorrected.u)[ok]),
                                  np.std(np.where(done, uncorrected.v - model.error_v, uncorrected.v)[ok])])
        plain, with_correction, with_planes = (np.sqrt(np.mean(np.square(stds[k]), axis=0))
                                               for k in (False, True, "plane"))
        noise_rows.append([sigma, *plain, *with_correction, *(with_correction / plain), *(with_planes / plain)])
    table("Cost in noise: translation (0.37, -0.21) px, 400 px blob pair, subset 31, step 10, Gaussian noise "
          "(3 draws); std of u and v (px) without and with the correction (default window, 3 S; last columns: "
          "with planes instead of quadratic surfaces)",
          ["noise sigma", "std u", "std v", "std u corrected", "std v corrected", "ratio u", "ratio v",
           "ratio u, planes", "ratio v, planes"], noise_rows)


def section_speed() -> None:
    reference, deformed, _ = simulated(1000, "translation", {"u": 0.37, "v": -0.21})
    rows = []
    for method, curvature in (("basic", False), ("extended", False), ("extended", True)):
        started = time.perf_counter()
        result = correlate_pair(reference, deformed, CorrelateOptions(method=method, curvature_correction=curvature))
        elapsed = time.perf_counter() - started
        measured = result.meta["n_measurable"]
        stages = ", ".join(f"{k} {v:.2f}" for k, v in result.meta["timings"].items() if k not in ("total", "per_point"))
        label = method + (" --curvature-correction" if curvature else "")
        rows.append([label, measured, elapsed, measured / elapsed, result.meta["mean_iterations"],
                     result.meta["search"]["method"], stages])
    table("Speed, whole pipeline (1000 x 1000, subset 31, step 5, defaults; wall clock)",
          ["method", "points", "time s", "points/s", "mean iterations", "search", "stages s"], rows)


def section_basic_threads(rounds: int = 3) -> None:
    """Basic DIC, the speed section's pair, box offsets in one thread (the sequential loop) vs all cores.

    Rounds alternate the two so that the machine's load falls on both; the fields must be
    the same bits.
    """
    from dicpipe.threads import available_cores, thread_budget

    reference, deformed, _ = simulated(1000, "translation", {"u": 0.37, "v": -0.21})
    cores = available_cores()
    seconds: dict[int, list[float]] = {1: [], cores: []}
    fields = {}
    for _ in range(rounds):
        for budget in seconds:
            with thread_budget(budget):
                started = time.perf_counter()
                result = correlate_pair(reference, deformed, CorrelateOptions(method="basic"))
                seconds[budget].append(time.perf_counter() - started)
            fields[budget] = (result.u, result.v, result.zncc, result.status, result.meta["n_measurable"])
    one, many = fields[1], fields[cores]
    same = all(np.array_equal(a, b, equal_nan=True) for a, b in zip(one[:4], many[:4]))
    rows = [[f"{budget} thread(s)", fields[budget][4], float(np.median(times)), fields[budget][4] / float(np.median(times)),
             float(np.median(seconds[1])) / float(np.median(times)), same] for budget, times in seconds.items()]
    table(f"Basic DIC, whole pipeline by thread budget (1000 x 1000, subset 31, step 5; median of {rounds} alternating rounds)",
          ["budget", "points", "time s", "points/s", "speed-up vs 1 thread", "same bits"], rows)


def _memory_child(method: str) -> None:
    reference, deformed, _ = simulated(2000, "translation", {"u": 0.37, "v": -0.21})
    started = time.perf_counter()
    corrected = method == "extended-corrected"
    options = CorrelateOptions(method="extended" if corrected else method, step=1, curvature_correction=corrected)
    result = correlate_pair(reference, deformed, options)
    elapsed = time.perf_counter() - started
    peak_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(json.dumps({"method": method, "points": int(result.status.size), "valid": int(result.valid.sum()),
                      "seconds": elapsed, "peak_rss_mib": peak_kib / 1024.0}))


def section_memory(methods: list[str]) -> None:
    rows = []
    for method in methods:
        output = subprocess.run([sys.executable, __file__, "--memory-child", method], check=True,
                                capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(REPO)})
        record = json.loads(output.stdout.strip().splitlines()[-1])
        rows.append([record["method"], record["points"], record["valid"], record["seconds"],
                     record["points"] / record["seconds"], record["peak_rss_mib"]])
    table("Memory: 2000 x 2000 pair, step 1 (every pixel a point), subset 31, child process",
          ["method", "points", "valid", "time s", "points/s", "peak RSS MiB"], rows)


def section_realdata() -> None:
    import csv

    from dicpipe.io.images import read_image

    folder = REPO.parent / "shared" / "realdata"
    if not folder.is_dir():
        print("\n(realdata: ../shared/realdata is absent; skipped)")
        return
    rows = []
    sine = folder / "dicchallenge1_sample14_sine_sweep"
    if sine.is_dir():
        with open(sine / "ground_truth_u_vs_x.csv") as handle:
            table_rows = list(csv.DictReader(handle))
        reference = read_image(sine / "Sample14 Reference.tif").data
        for level in ("L1", "L3", "L5"):
            true_u_by_column = np.array([float(r[f"u_{level}_px"]) for r in table_rows])
            deformed = read_image(sine / f"Sample14 {level} Amp0.1b.tif").data
            for method in ("basic", "extended"):
                result = correlate_pair(reference, deformed, CorrelateOptions(method=method, subset_size=31, step=10))
                true_u = true_u_by_column[result.x.astype(int)]
                ok = result.valid
                error_u = (result.u - true_u)[ok]
                rows.append([f"sample14 {level}", method, int(ok.sum()), float(np.sqrt(np.mean(error_u ** 2))),
                             float(np.mean(np.abs(error_u))), "u error, all columns"])
    for name, key in (("dicchallenge2_star1_disp_nonoise", "star1"), ("dicchallenge2_star3_strain_nonoise", "star3")):
        star = folder / name
        if not star.is_dir():
            continue
        reference = read_image(next(star.glob("*Reference*.tif"))).data
        deformed = read_image(next(star.glob("*Deformed*.tif"))).data
        for method, shape, window in (("basic", "affine", None), ("extended", "affine", None),
                                      ("extended", "quadratic", None), ("extended", "affine", 93),
                                      ("extended", "affine", 31)):
            options = CorrelateOptions(method=method, subset_size=31, step=10, shape_function=shape,
                                       curvature_correction=window is not None, curvature_window=window)
            result = correlate_pair(reference, deformed, options)
            x, y = result.x, result.y
            period = 10 + 0.07 * x
            if key == "star1":
                true_v = 0.5 * np.cos(2 * np.pi * (y - 250) / period)
            else:
                true_v = (0.05 * period / (2 * np.pi)) * np.sin(2 * np.pi * (y - 250) / period)
            # report where the period is long enough for a 31 px subset to follow it (p > 100 px)
            zone = result.valid & (period > 100)
            error = (result.v - true_v)[zone]
            label = method if method == "basic" else f"{method} ({shape})"
            if window is not None:
                label += f", --curvature-correction --curvature-window {window}"
            rows.append([key, label, int(zone.sum()), float(np.sqrt(np.mean(error ** 2))),
                         float(np.mean(np.abs(error))), "v error where p(x) > 100 px"])
    table("Real sets (DIC Challenge; subset 31, step 10; errors px)",
          ["set", "method", "points", "RMS error", "mean |error|", "what"], rows)


def section_threshold() -> None:
    """Peak ZNCC of true matches and of unrelated image pairs: the basis of --zncc-threshold."""
    from dicpipe.correlate.grid import make_grid
    from dicpipe.correlate.zncc import basic_dic
    from dicpipe.io.images import read_image

    folder = REPO.parent / "shared" / "realdata"
    if not folder.is_dir():
        print("\n(threshold: ../shared/realdata is absent; skipped)")
        return
    sample3 = folder / "dicchallenge1_sample3_translation"
    opencorr = folder / "opencorr_speckle_affine"
    pairs = {
        "true: Sample 3 frame 5 (noisy)": (sample3 / "Sample3 Reference.tif", next(sample3.glob("Sample3-005 *.tif"))),
        "true: OpenCorr Pattern_1 shear": (opencorr / "Pattern_1.bmp", opencorr / "Pattern_1_Shear.bmp"),
        "unrelated: Sample 3 vs OpenCorr Pattern_10": (sample3 / "Sample3 Reference.tif", opencorr / "Pattern_10.bmp"),
        "unrelated: DICe ref vs OpenCorr Pattern_1": (folder / "dice_integer_pixel_shift" / "ref.tif",
                                                      opencorr / "Pattern_1.bmp"),
    }
    rows = []
    for name, (a, b) in pairs.items():
        first, second = read_image(a).data, read_image(b).data
        height, width = min(first.shape[0], second.shape[0]), min(first.shape[1], second.shape[1])
        first, second = first[:height, :width], second[:height, :width]
        for subset in (21, 31, 41):
            grid = make_grid(first.shape, subset_size=subset, step=10)
            x, y = grid.x[grid.inside], grid.y[grid.inside]
            result = basic_dic(first, second, x, y, subset_size=subset, search_radius=6, zncc_threshold=-1.0)
            peak = result.zncc[np.isfinite(result.zncc)]
            p1, p50, p99 = np.percentile(peak, [1, 50, 99])
            rows.append([name, subset, peak.size, float(p1), float(p50), float(p99), float(peak.max()),
                         float(np.mean(peak >= 0.7)), float(np.mean(peak >= 0.8))])
    table("Peak ZNCC of the integer search (radius 6 px, step 10), true vs unrelated pairs",
          ["pair", "subset", "points", "1 %", "median", "99 %", "max", "fraction >= 0.7", "fraction >= 0.8"], rows)

    rows = []
    for name, (a, b) in pairs.items():
        first, second = read_image(a).data, read_image(b).data
        height, width = min(first.shape[0], second.shape[0]), min(first.shape[1], second.shape[1])
        first, second = first[:height, :width], second[:height, :width]
        for subset in (21, 31):
            result = correlate_pair(first, second, CorrelateOptions(subset_size=subset, step=15, zncc_threshold=-1.0,
                                                                    initial_guess="search"))
            value = result.zncc[result.valid]
            if value.size == 0:
                rows.append([name, subset, 0, "", "", "", "", ""])
                continue
            p01, p1, p50 = np.percentile(value, [0.1, 1, 50])
            rows.append([name, subset, value.size, float(p01), float(p1), float(p50), float(value.max()),
                         float(np.mean(value >= 0.8))])
    table("ZNCC after Extended DIC (IC-GN, search around zero, every point kept), step 15",
          ["pair", "subset", "points", "0.1 %", "1 %", "median", "max", "fraction >= 0.8"], rows)


def section_seeded() -> None:
    """Large displacements: the seeded path (seed-centred search, or propagation)."""
    cases = [("translation (12.3, -8.6) px", "translation", {"u": 12.3, "v": -8.6}),
             ("rotation 3 deg about the centre", "rotation", {"angle": 3.0})]
    rows = []
    for label, field, params in cases:
        reference, deformed, model = simulated(600, field, params, blur=0.9)
        for method in ("basic", "extended"):
            started = time.perf_counter()
            result = correlate_pair(reference, deformed, CorrelateOptions(method=method, step=5))
            elapsed = time.perf_counter() - started
            e = errors(result, model)
            seed = result.meta["seed"] or {}
            rows.append([label, method, f"{e['n_valid']}/{result.meta['n_measurable']}", e["mean_e2e"],
                         e["max_e2e"], result.meta["initial_guess_strategy"], seed.get("centred_search"),
                         result.meta["propagation_waves"], elapsed, result.meta["n_measurable"] / elapsed])
    table("Large displacements (600 x 600, blur 0.9 px, subset 31, step 5; errors px)",
          ["field", "method", "valid/measurable", "mean e2e", "max e2e", "guess", "seed-centred search",
           "waves", "time s", "points/s"], rows)


def section_seeded_paper() -> None:
    """The paper's 2000 px images (cantilever, largest displacement 20 px > search radius 6).

    Measured 2026-12-13 (2 shared cores, pessimistic), before (commit 2b298a2) -> after:
    ``--initial-guess seeded`` at subset 21 (steps 32 and 16): 1 valid point (a false seed
    363 px off; 3838 / 15360 NO_INITIAL_GUESS) -> 3829/3843 and 15189/15365 (Basic),
    3788/3843 and 15062/15365 (Extended); Extended seeded at subsets 31/41: 9.3-19.1 s ->
    2.3-3.3 s (the reference gradients once, not per wave), against 2.7-3.7 s for a plain
    search of radius 23. Full tables: README, section correlate. Section ``seeded``: same
    fields as before; Extended rotation 3 deg 1.59 s -> 0.75 s.
    """
    import cv2

    # seed 0: the images of `dicpipe simulate --preset paper-2000` (its default --seed)
    reference, deformed, model = simulated(2000, "", {}, blur=0.0, seed=0, preset="paper-2000")
    # Uniqueness of the whole-image peak: the seed point near the centre, subset vs 3-subset window.
    rows = []
    for subset in (21, 31, 41):
        for side in (subset, 3 * subset):
            half = side // 2
            template = np.ascontiguousarray(reference[992 - half:992 + half + 1, 992 - half:992 + half + 1])
            scores = cv2.matchTemplate(deformed, template, cv2.TM_CCOEFF_NORMED)
            row, col = np.unravel_index(int(np.argmax(scores)), scores.shape)
            peak = float(scores[row, col])
            truth = model.evaluate(np.array([992.0]), np.array([992.0]))
            error = float(np.hypot(col + half - 992 - truth.u[0], row + half - 992 - truth.v[0]))
            scores[max(row - half, 0):row + half + 1, max(col - half, 0):col + half + 1] = -1
            rows.append([subset, side, peak, float(np.max(scores)), error])
    table("Whole-image seed search at (992, 992), paper-2000: peak and next-best place",
          ["subset", "window", "peak ZNCC", "second ZNCC", "peak error px"], rows)
    rows = []
    cases = [(subset, step) for step in (32, 16) for subset in (21, 31, 41)]
    for method in ("basic", "extended"):
        for subset, step in cases:
            for label, extra in (("auto", {}), ("seeded", {"initial_guess": "seeded"}),
                                 ("search R=23", {"initial_guess": "search", "search_radius": 23})):
                options = CorrelateOptions(method=method, subset_size=subset, step=step, **extra)
                started = time.perf_counter()
                result = correlate_pair(reference, deformed, options)
                elapsed = time.perf_counter() - started
                e = errors(result, model)
                seed = result.meta["seed"] or {}
                rows.append([method, subset, step, label, f"{e['n_valid']}/{result.meta['n_measurable']}",
                             result.meta["status_counts"]["NO_INITIAL_GUESS"], e["mean_e2e"],
                             result.meta["initial_guess_strategy"], seed.get("rounds", "-"),
                             seed.get("rejected", "-"), elapsed])
    table("paper-2000 (no blur): the seeded path against a plain search of radius 23 (errors px)",
          ["method", "subset", "step", "guess", "valid/measurable", "NO_INITIAL_GUESS", "mean e2e",
           "strategy", "seed rounds", "seeds rejected", "time s"], rows)
    # The cost of the reseeding rounds when nothing matches: two unrelated paper-2000 patterns.
    other, _, _ = simulated(2000, "", {}, blur=0.0, seed=1, preset="paper-2000")
    rows = []
    for method in ("basic", "extended"):
        started = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            result = correlate_pair(reference, other, CorrelateOptions(method=method, subset_size=31, step=32))
        seed = result.meta["seed"] or {}
        rows.append([method, result.meta["n_valid"], result.meta["initial_guess_strategy"],
                     len(seed.get("tries", [])), result.meta["timings"].get("seed", 0.0),
                     time.perf_counter() - started])
    table("Unrelated paper-2000 patterns (seeds 0 and 1), subset 31, step 32",
          ["method", "valid", "strategy", "seed searches", "seed time s", "time s"], rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--section", action="append",
                        choices=["search", "accuracy", "paper", "paper-floor", "curvature", "speed", "basic-threads", "seeded", "seeded-paper", "memory",
                                 "realdata", "threshold", "all"])
    parser.add_argument("--memory-method", action="append", choices=["basic", "extended", "extended-corrected"])
    parser.add_argument("--memory-child", choices=["basic", "extended", "extended-corrected"], help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.memory_child:
        _memory_child(args.memory_child)
        return
    sections = args.section or ["all"]
    if "all" in sections:
        sections = ["search", "threshold", "accuracy", "paper", "paper-floor", "curvature", "speed", "basic-threads", "seeded", "seeded-paper", "memory",
                    "realdata"]
    print(f"# bench_correlate ({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {os.cpu_count()} CPUs)")
    for name in sections:
        if name == "memory":
            section_memory(args.memory_method or ["basic"])
        else:
            globals()[f"section_{name.replace('-', '_')}"]()


if __name__ == "__main__":
    main()
