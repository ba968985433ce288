"""Cheap failures: a background flagged before the expensive paths, seeds that never cost more than searching.

Run ``python benchmarks/bench_failures.py [--realdata PATH] [--section NAME ...]``; each
section prints a table on stdout (sections that need the external image sets say so and
are skipped when the folder is absent). Sections:

- ``dogbone``: the muDIC dog-bone pair (``ut_151.tif`` -> ``ut_190.tif``, 871 x 2050 px)
  with the defaults (subset 31, step 5: 71,750 points, 57 % of the measurable ones on the
  noisy background) against the fixed reference workload of the same command with an ROI on
  the gauge section; the background found, the work done and the ratio of the two times.
- ``sequence``: OpenCorr ``Pattern_1 -> Translation -> Tension -> Shear`` (other load cases),
  DIC Challenge Sample 3 frames 000-004 (0.1 px apart: the seeds are confirmed) and DICe
  ``ref -> def_1 -> def_2 -> def_5`` in fixed mode (each image seeded from the previous
  ones where the check confirms it) against each pair on its own: per-image time, the ratio,
  the points seeded / searched and the IC-GN iterations, the largest difference to the pair.
- ``flags``: the false-flag rate of the background rule on good speckle: sample_data and the
  external pairs used by the tests, correlated with the rule and with it disabled; the points
  flagged, and those valid without the rule that the rule flags.

Timings are wall-clock on whatever machine runs this, with one BLAS and OpenCV thread unless
``--threads`` says otherwise; on the development machine (2 cores, shared with four other
engineers' jobs) they are noisy, hence ratios within one run, best of ``repeat`` runs that
interleave the two sides image by image, and the IC-GN iterations, which do not depend on the
machine.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

import dicpipe.correlate.grid as grid_checks
from dicpipe.correlate import CorrelateOptions, correlate_pair
from dicpipe.correlate.sequence import correlate_sequence
from dicpipe.io.images import read_image

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

from _table import table  # noqa: E402

# the gauge section given in the set's SOURCE.md, (316, 209) to (523, 1055) px
DOGBONE_ROI = (316, 209, 524, 1056)


def _quiet(function, *args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return function(*args, **kwargs)


def _timed(function, *args, **kwargs):
    tick = time.perf_counter()
    result = _quiet(function, *args, **kwargs)
    return result, time.perf_counter() - tick


def _present(realdata: Path, *folders: str) -> bool:
    missing = [name for name in folders if not (realdata / name).is_dir()]
    if missing:
        print(f"\n(skipped: {', '.join(missing)} not found under {realdata}; pass --realdata PATH)")
    return not missing


def section_dogbone(realdata: Path) -> None:
    if not _present(realdata, "mudic_tensile_dogbone"):
        return
    folder = realdata / "mudic_tensile_dogbone"
    reference = read_image(folder / "ut_151.tif").data
    deformed = read_image(folder / "ut_190.tif").data
    rows = []
    timings = {}
    runs = (("defaults (whole image)", CorrelateOptions()),
            (f"--roi {','.join(map(str, DOGBONE_ROI))} (gauge section)", CorrelateOptions(roi=DOGBONE_ROI)))
    for label, options in runs:
        field, seconds = _timed(correlate_pair, reference, deformed, options)
        timings[label] = seconds
        meta, work = field.meta, field.meta["work"]
        rows.append([label, meta["n_points"], meta["background"]["n_flagged"], meta["n_measurable"],
                     meta["n_valid"], meta["initial_guess_strategy"], work["point_solves"], work["iterations"],
                     work["whole_image_searches"], seconds])
    table("muDIC dog-bone ut_151 -> ut_190, Extended DIC defaults",
          ["run", "points", "background flagged", "measurable", "valid", "strategy", "point solves",
           "IC-GN iterations", "whole-image searches", "seconds"], rows)
    first, second = timings.values()
    print(f"\nwhole image / gauge-section ROI: {first / second:.2f}x")


def _sequence_rows(title: str, reference, frames: list, names: list[str], options, repeat: int) -> None:
    _quiet(correlate_pair, reference, frames[0], options)  # warm-up: imports, caches
    sequence_seconds = np.full((repeat, len(frames)), np.inf)
    pair_seconds = np.full((repeat, len(frames)), np.inf)
    for run in range(repeat):
        # each image's pair runs right after the sequence has measured that image (on_result),
        # so that a change of the machine's load hits both sides alike
        pairs = []

        def pair_after(result, run=run):
            pair, pair_seconds[run, result.index] = _timed(correlate_pair, reference, frames[result.index], options)
            pairs.append(pair)

        results, _ = _timed(correlate_sequence, reference, [lambda f=f: f for f in frames], options,
                            on_result=pair_after)
        sequence_seconds[run] = [result.seconds for result in results]
    rows = []
    ratios = sequence_seconds.min(axis=0) / pair_seconds.min(axis=0)
    for k, (result, pair, name) in enumerate(zip(results, pairs, names)):
        field = result.field
        both = field.valid & pair.valid
        difference = float(np.max(np.hypot(field.u - pair.u, field.v - pair.v)[both])) if both.any() else float("nan")
        info = field.meta.get("initial_field") or {}
        work, pair_work = field.meta["work"], pair.meta["work"]
        rows.append([name, field.meta["initial_guess_strategy"], info.get("n_confirmed", "-"),
                     info.get("n_guessed", "-"), work["points_seeded"], work["points_searched"],
                     work["points_propagated"], work["iterations"], pair_work["iterations"],
                     int(field.valid.sum()), int(pair.valid.sum()), difference, float(sequence_seconds[:, k].min()),
                     float(pair_seconds[:, k].min()), float(ratios[k])])
    table(f"{title}; best of {repeat}", ["image", "strategy", "guesses confirmed", "guesses", "seeded", "searched",
                                         "propagated", "iterations", "pair's iterations", "valid", "pair's valid",
                                         "max |diff| to pair (px)", "seconds in sequence", "seconds as pair",
                                         "ratio"], rows)
    print(f"\nlargest ratio sequence / pair: {ratios.max():.2f}")


def section_sequence(realdata: Path, repeat: int = 5) -> None:
    options = CorrelateOptions()
    if _present(realdata, "opencorr_speckle_affine"):
        folder = realdata / "opencorr_speckle_affine"
        names = ["Pattern_1_Translation.bmp", "Pattern_1_Tension.bmp", "Pattern_1_Shear.bmp"]
        _sequence_rows("OpenCorr Pattern_1 -> Translation -> Tension -> Shear (fixed mode, defaults)",
                       read_image(folder / "Pattern_1.bmp").data, [read_image(folder / n).data for n in names],
                       names, options, repeat)
    if _present(realdata, "dicchallenge1_sample3_translation"):
        folder = realdata / "dicchallenge1_sample3_translation"
        paths = [next(folder.glob(f"Sample3-{k:03d} *.tif")) for k in range(5)]
        _sequence_rows("DIC Challenge Sample 3, frames 000-004 (0.1 px apart; fixed mode, defaults)",
                       read_image(folder / "Sample3 Reference.tif").data, [read_image(p).data for p in paths],
                       [p.name.split()[0] for p in paths], options, repeat)
    if _present(realdata, "dice_integer_pixel_shift"):
        folder = realdata / "dice_integer_pixel_shift"
        names = ["def_1.tif", "def_2.tif", "def_5.tif"]
        _sequence_rows("DICe ref -> def_1 -> def_2 -> def_5 (fixed mode, defaults)",
                       read_image(folder / "ref.tif").data, [read_image(folder / n).data for n in names],
                       names, options, repeat)


# (label, folder, reference, deformed) of the pairs the tests use, plus the repository's sample.
FLAG_PAIRS = [
    ("sample_data", None, "reference.tif", "deformed.tif"),
    ("Sample 3", "dicchallenge1_sample3_translation", "Sample3 Reference.tif", "Sample3-005 X0.50 Y0.50 N2 C0 R0.tif"),
    ("Sample 5", "dicchallenge1_sample5_contrast", "Sample5 Reference.tif", "Sample5-001 X0.10 Y0.10 N2 C100 R20.tif"),
    ("Sample 12", "dicchallenge1_sample12_openhole_cfrp", "oht_cfrp_00.tiff", "oht_cfrp_11.tiff"),
    ("Sample 14", "dicchallenge1_sample14_sine_sweep", "Sample14 Reference.tif", "Sample14 L5 Amp0.1b.tif"),
    ("Star 2", "dicchallenge2_star2_disp_noisy", "DIC_Challenge_Wave_Reference_Noisy.tif",
     "DIC_Challenge_Wave_Deformed_Noisy.tif"),
    ("DICe", "dice_integer_pixel_shift", "ref.tif", "def_5.tif"),
    ("OpenCorr tension", "opencorr_speckle_affine", "Pattern_1.bmp", "Pattern_1_Tension.bmp"),
    ("OpenCorr Pattern_10", "opencorr_speckle_affine", "Pattern_10.bmp", "Pattern_10_Shear.bmp"),
    ("OpenCorr 170 deg", "opencorr_rotation_170deg", "rotation_000.tif", "rotation_170.tif"),
    ("OpenCorr boolean 45 %", "opencorr_boolean_tension_large_strain", "utn_00.bmp", "utn_45.bmp"),
    ("OpenPIV", "openpiv_exp1_pair", "exp1_001_a.bmp", "exp1_001_b.bmp"),
    ("pyxel", "pyxel_openhole_composite", None, None),
    ("muDIC dog-bone", "mudic_tensile_dogbone", "ut_151.tif", "ut_190.tif"),
]


def section_flags(realdata: Path, step: int = 10) -> None:
    rows = []
    for label, folder_name, reference_name, deformed_name in FLAG_PAIRS:
        folder = REPO / "sample_data" if folder_name is None else realdata / folder_name
        if not folder.is_dir():
            rows.append([label, "absent", "", "", "", "", ""])
            continue
        if reference_name is None:
            reference_name, deformed_name = sorted(p.name for p in folder.glob("*.tif*"))[:2]
        reference = read_image(folder / reference_name).data
        deformed = read_image(folder / deformed_name).data
        options = CorrelateOptions(step=step)
        flagged = _quiet(correlate_pair, reference, deformed, options)
        saved = grid_checks.BACKGROUND_MIN_FRACTION
        grid_checks.BACKGROUND_MIN_FRACTION = 2.0  # the rule disabled: never enough weak points
        try:
            plain = _quiet(correlate_pair, reference, deformed, options)
        finally:
            grid_checks.BACKGROUND_MIN_FRACTION = saved
        background = flagged.meta["background"]
        lost = plain.valid & (flagged.status == 3) & (plain.status != 3)
        rows.append([label, background["noise_sigma"], background["n_weak"], background["n_flagged"],
                     int(plain.valid.sum()), int(flagged.valid.sum()), int(lost.sum())])
    table(f"Background rule on the test pairs (Extended DIC defaults, step {step})",
          ["pair", "noise sigma (grey levels)", "weak points", "flagged", "valid without the rule",
           "valid with it", "valid without, flagged with"], rows)


SECTIONS = {"dogbone": section_dogbone, "sequence": section_sequence, "flags": section_flags}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--section", action="append", choices=sorted(SECTIONS), help="default: all")
    parser.add_argument("--realdata", type=Path, default=REPO.parent / "shared" / "realdata",
                        help="folder of the external image sets (default: ../shared/realdata)")
    parser.add_argument("--threads", type=int, default=1,
                        help="BLAS and OpenCV threads (default 1: on a shared machine more threads make "
                             "the timings depend on the other jobs more than on the work)")
    args = parser.parse_args()
    import cv2
    from threadpoolctl import threadpool_limits

    cv2.setNumThreads(args.threads)
    print(f"threads: {args.threads} (BLAS, OpenCV)")
    with threadpool_limits(args.threads):
        for name in args.section or list(SECTIONS):
            SECTIONS[name](args.realdata)


if __name__ == "__main__":
    main()
