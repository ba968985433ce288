"""Benchmarks of image sequences and of the feature-based initial guess (needs ../shared/realdata).

Run ``python benchmarks/bench_sequence.py [--section NAME ...]``; each section prints a
table on stdout. Sections:

- ``sample3``: DIC Challenge Sample 3 (11 frames, 0 to 1 px): fixed mode seeded from the
  previous frames, ``--jobs 2`` (not seeded) and 11 independent pairs; largest |mean error|,
  mean IC-GN iterations and wall time.
- ``tension``: OpenCorr Boolean tension, utn_00 -> utn_30 -> utn_45 (30 % and 45 % strain),
  the whole strip at step 40: fixed and incremental mode, mean strain errors and valid points.
- ``rotation``: OpenCorr's 170 degree rotation (central 241 x 241 px, step 20): every
  ``--initial-guess`` strategy, valid points, errors and time; the feature map's inliers.
- ``features``: the cost of the feature step on pairs where auto does not need it, and what
  auto does on an unrelated pair (the features must find 12 RANSAC inliers).

Timings are wall-clock on whatever machine runs this; on the development machine
(2 cores, shared with three other engineers' jobs) they are pessimistic.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from dicpipe.correlate import CorrelateOptions, correlate_pair
from dicpipe.correlate.features import feature_affine
from dicpipe.correlate.sequence import correlate_sequence
from dicpipe.io.images import read_image

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

from _table import table  # noqa: E402
REALDATA = REPO.parent / "shared" / "realdata"


class Loader:
    def __init__(self, path: Path):
        self.path = path

    def __call__(self):
        return read_image(self.path).data


def section_sample3() -> None:
    folder = REALDATA / "dicchallenge1_sample3_translation"
    reference = read_image(folder / "Sample3 Reference.tif").data
    frames = [Loader(next(folder.glob(f"Sample3-{k:03d} *.tif"))) for k in range(11)]
    rows = []
    for step in (25, 5):
        options = CorrelateOptions(step=step)
        for label, jobs in (("fixed, seeded from the two previous frames", 1), ("fixed, --jobs 2 (not seeded)", 2)):
            tick = time.perf_counter()
            results = correlate_sequence(reference, frames, options, reference_mode="fixed", jobs=jobs)
            seconds = time.perf_counter() - tick
            worst = max(max(abs(np.nanmean(r.field.u) - 0.1 * k), abs(np.nanmean(r.field.v) - 0.1 * k))
                        for k, r in enumerate(results))
            iterations = np.mean([r.field.meta["mean_iterations"] for r in results])
            rows.append([step, label, int(results[0].field.valid.sum()), worst, iterations, seconds])
        tick = time.perf_counter()
        worst = 0.0
        for k, loader in enumerate(frames):
            field = correlate_pair(reference, loader(), options)
            worst = max(worst, abs(np.nanmean(field.u) - 0.1 * k), abs(np.nanmean(field.v) - 0.1 * k))
        rows.append([step, "11 independent pairs", int(field.valid.sum()), worst, float("nan"),
                     time.perf_counter() - tick])
    table("DIC Challenge Sample 3, 11 frames, Extended DIC, subset 31",
          ["step", "run", "valid points per frame", "max |mean error| (px)", "mean iterations", "time (s)"], rows)


def section_tension() -> None:
    folder = REALDATA / "opencorr_boolean_tension_large_strain"
    reference = read_image(folder / "utn_00.bmp").data
    frames = [Loader(folder / "utn_30.bmp"), Loader(folder / "utn_45.bmp")]
    truth = [(0.30, -0.090), (0.45, -0.135)]
    rows = []
    for mode in ("fixed", "incremental"):
        tick = time.perf_counter()
        results = correlate_sequence(reference, frames, CorrelateOptions(step=40), reference_mode=mode)
        seconds = time.perf_counter() - tick
        for result, (exx, eyy) in zip(results, truth):
            field = result.field
            valid = field.valid
            error = np.hypot(field.u - exx * field.x, field.v - eyy * (field.y - 250))[valid]
            rows.append([mode, f"{exx:.0%}", f"{int(valid.sum())} / {field.meta.get('n_measurable', 744)}",
                         float(np.mean(field.gradients["dudx"][valid]) - exx),
                         float(np.mean(field.gradients["dvdy"][valid]) - eyy),
                         float(error.mean()), float(error.max()), field.meta["initial_guess_strategy"],
                         result.seconds])
        rows.append([mode, "total", "", "", "", "", "", "", seconds])
    table("OpenCorr Boolean tension, whole image 3751 x 501, step 40, subset 31 (744 measurable points)",
          ["mode", "strain", "valid", "mean dudx - exx", "mean dvdy - eyy", "mean error (px)", "max error (px)",
           "guess", "time (s)"], rows)


def rotation_truth(x, y):
    angle = np.deg2rad(190.0)
    c, s = np.cos(angle), np.sin(angle)
    return 256 + c * (x - 256) - s * (y - 256) - x, 256 + s * (x - 256) + c * (y - 256) - y


def section_rotation() -> None:
    folder = REALDATA / "opencorr_rotation_170deg"
    reference = read_image(folder / "rotation_000.tif").data
    deformed = read_image(folder / "rotation_170.tif").data
    rows = []
    for guess in ("search", "seeded", "features", "auto"):
        tick = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            field = correlate_pair(reference, deformed, CorrelateOptions(step=20, roi=(136, 136, 377, 377),
                                                                         initial_guess=guess))
        seconds = time.perf_counter() - tick
        true_u, true_v = rotation_truth(field.x, field.y)
        error = np.hypot(field.u - true_u, field.v - true_v)[field.valid]
        features = field.meta["features"] or {}
        seed_zncc = [t.get("zncc") for t in (field.meta["seed"] or {}).get("tries", [])]
        rows.append([guess, field.meta["initial_guess_strategy"], f"{int(field.valid.sum())} / {field.meta['n_measurable']}",
                     float(error.mean()) if error.size else float("nan"),
                     float(error.max()) if error.size else float("nan"),
                     features.get("n_inliers", "-"), str([round(z, 2) for z in seed_zncc if z is not None][:5]) or "-",
                     seconds])
    table("OpenCorr 170 degree rotation, central 241 x 241 px, step 20, subset 31",
          ["--initial-guess", "used", "valid", "mean error (px)", "max error (px)", "feature inliers",
           "seed whole-image ZNCC", "time (s)"], rows)
    rows = []
    for size in (0, 1):
        tick = time.perf_counter()
        affine = feature_affine(reference, deformed)
        seconds = time.perf_counter() - tick
        c, s = np.cos(np.deg2rad(190.0)), np.sin(np.deg2rad(190.0))
        rows.append([affine.n_keypoints[0], affine.n_matches, affine.n_inliers,
                     float(np.abs(affine.matrix - [[c, -s], [s, c]]).max()), seconds])
    table("feature_affine on the rotation pair (two runs)", ["keypoints", "matches", "inliers",
                                                             "max |matrix error|", "time (s)"], rows)


def section_features() -> None:
    rows = []
    cases = [("dice_integer_pixel_shift", "ref.tif", "def_15.tif"),
             ("opencorr_speckle_affine", "Pattern_1.bmp", "Pattern_1_Tension.bmp"),
             ("opencorr_boolean_tension_large_strain", "utn_00.bmp", "utn_45.bmp")]
    for folder, ref_name, def_name in cases:
        reference = read_image(REALDATA / folder / ref_name).data
        deformed = read_image(REALDATA / folder / def_name).data
        tick = time.perf_counter()
        affine = feature_affine(reference, deformed)
        feature_seconds = time.perf_counter() - tick
        field = correlate_pair(reference, deformed, CorrelateOptions(step=25))
        rows.append([f"{folder}/{def_name}", field.meta["initial_guess_strategy"], int(field.valid.sum()),
                     field.meta["timings"]["total"], affine.n_inliers,
                     f"{affine.matrix[0, 0]:.4f}, {affine.matrix[1, 1]:.4f}" if affine.ok else "-", feature_seconds])
    unrelated = [("Sample 3 reference vs rotation_000 (unrelated)",
                  REALDATA / "dicchallenge1_sample3_translation" / "Sample3 Reference.tif",
                  REALDATA / "opencorr_rotation_170deg" / "rotation_000.tif")]
    for label, ref_path, def_path in unrelated:
        reference, deformed = read_image(ref_path).data, read_image(def_path).data
        tick = time.perf_counter()
        affine = feature_affine(reference, deformed)
        feature_seconds = time.perf_counter() - tick
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            field = correlate_pair(reference, deformed, CorrelateOptions(step=25))
        rows.append([label, field.meta["initial_guess_strategy"], int(field.valid.sum()),
                     field.meta["timings"]["total"], affine.n_inliers, "-" if not affine.ok else "ok",
                     feature_seconds])
    table("auto on pairs that do not need the features (and on an unrelated pair); the feature step's cost",
          ["pair", "auto used", "valid", "pipeline time (s)", "feature inliers", "feature F11, F22",
           "feature time (s)"], rows)


SECTIONS = {"sample3": section_sample3, "tension": section_tension, "rotation": section_rotation,
            "features": section_features}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--section", action="append", choices=sorted(SECTIONS),
                        help="run only these sections (repeatable); default: all")
    args = parser.parse_args()
    if not REALDATA.is_dir():
        sys.exit(f"{REALDATA} is absent; these benchmarks need the external image sets.")
    print("# bench_sequence (times on this machine; pessimistic under load)")
    for name in args.section or list(SECTIONS):
        SECTIONS[name]()


if __name__ == "__main__":
    main()
