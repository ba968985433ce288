"""Byte comparison of correlate results between two checkouts of dicpipe.

Run it once with each checkout on ``PYTHONPATH`` (``--save DIR``), then compare the two
folders (``--compare OLD NEW``)::

    PYTHONPATH=/tmp/old python benchmarks/compare_results.py --save /tmp/cmp/old
    PYTHONPATH=.        python benchmarks/compare_results.py --save /tmp/cmp/new
    python benchmarks/compare_results.py --compare /tmp/cmp/old /tmp/cmp/new
    python benchmarks/compare_results.py --speed /tmp/old . --rounds 3

Each case (pairs on a simulated pair, ``sample_data/`` and the real sets of
``DICPIPE_REALDATA``, sequences in each reference mode) writes its arrays to ``CASE.npz``
and its meta, without timings and versions, to ``CASE.json``. The comparison says, per
case, whether every array is bit-identical (``np.array_equal`` with NaN equal to NaN, same
dtype) and lists the meta keys that differ.

``--speed OLD NEW`` times the workload of ``bench_correlate.py --section speed`` (a
1000 x 1000 px translation, defaults: basic, extended, extended with the curvature
correction) with each checkout in a fresh interpreter, the two alternating round by round
(after one warm-up run each, which compiles the kernels), and prints the ratio of the
median times, NEW / OLD.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import warnings
from functools import partial
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
REALDATA = Path(os.environ.get("DICPIPE_REALDATA", REPO.parent / "shared" / "realdata"))
# meta entries that depend on the clock or the installed packages
VOLATILE = {"timings", "versions", "seconds"}


def _image(path: Path) -> np.ndarray:
    from dicpipe.io.images import read_image

    return read_image(path).data


def _frame(source) -> np.ndarray:
    return source if isinstance(source, np.ndarray) else _image(source)


def _simulated() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    from dicpipe.simulate.pair import simulate_from_options

    demo = simulate_from_options(width=256, field="cantilever", speckle_size=0.02, speckle_spacing=0.02, blur_sigma=0.8,
                         seed=1)
    moved = simulate_from_options(width=240, field="translation", field_params={"u": 13.4, "v": -9.7}, speckle_size=0.02,
                          speckle_spacing=0.02, blur_sigma=0.8, seed=2)
    return demo.reference, demo.deformed, moved.reference, moved.deformed


def _pair_cases():
    from dicpipe.correlate.pipeline import CorrelateOptions as O

    sim_ref, sim_def, big_ref, big_def = _simulated()
    sample_ref = _image(REPO / "sample_data" / "reference.tif")
    sample_def = _image(REPO / "sample_data" / "deformed.tif")
    yield "sim_extended", sim_ref, sim_def, O(step=8), None
    yield "sim_basic", sim_ref, sim_def, O(method="basic", step=8), None
    yield "sim_quadratic", sim_ref, sim_def, O(step=8, shape_function="quadratic"), None
    yield "sim_curvature_prefilter", sim_ref, sim_def, O(step=6, curvature_correction=True, prefilter_sigma=1.0), None
    yield "sim_large_auto", big_ref, big_def, O(step=8), None
    yield "sim_large_basic", big_ref, big_def, O(method="basic", step=8), None
    yield "sim_large_features", big_ref, big_def, O(step=8, initial_guess="features"), None
    yield "sim_large_seeded_stride1", big_ref, big_def, O(step=8, initial_guess="seeded", search_stride=1), None
    yield "sample_extended", sample_ref, sample_def, O(), None
    yield "sample_basic", sample_ref, sample_def, O(method="basic"), None
    yield "sample_search_forced", sample_ref, sample_def, O(initial_guess="search", step=7), None
    mask = np.zeros(sample_ref.shape, np.uint8)
    mask[30:220, 40:200] = 1
    yield "sample_mask", sample_ref, sample_def, O(step=6), mask
    if not REALDATA.is_dir():
        return
    speckle = REALDATA / "opencorr_speckle_affine"
    pattern = _image(speckle / "Pattern_1.bmp")
    for kind in ("Translation", "Tension", "Shear"):
        yield f"opencorr_{kind.lower()}", pattern, _image(speckle / f"Pattern_1_{kind}.bmp"), O(step=10), None
    translation, shear = _image(speckle / "Pattern_1_Translation.bmp"), _image(speckle / "Pattern_1_Shear.bmp")
    yield "opencorr_translation_basic", pattern, translation, O(method="basic", step=10), None
    yield "opencorr_shear_seeded", pattern, shear, O(step=10, initial_guess="seeded"), None
    rotation = REALDATA / "opencorr_rotation_170deg"
    yield ("opencorr_rotation_auto", _image(rotation / "rotation_000.tif"), _image(rotation / "rotation_170.tif"),
           O(step=12), None)
    dog = REALDATA / "mudic_tensile_dogbone"
    dog_ref, dog_170 = _image(dog / "ut_151.tif"), _image(dog / "ut_170.tif")
    yield "dogbone_roi", dog_ref, dog_170, O(step=8, roi=(316, 209, 523, 1055)), None
    yield "dogbone_whole", dog_ref, dog_170, O(step=16), None
    yield "dogbone_roi_basic", dog_ref, dog_170, O(method="basic", step=10, roi=(316, 209, 523, 1055)), None


def _sequence_cases():
    from dicpipe.correlate.pipeline import CorrelateOptions as O
    from dicpipe.simulate.pair import simulate_from_options

    # a large motion that grows a little per image: the previous solution seeds the next
    moves = [simulate_from_options(width=240, field="translation", field_params={"u": u, "v": v}, speckle_size=0.02,
                           speckle_spacing=0.02, blur_sigma=0.8, seed=2) for u, v in ((13.4, -9.7), (13.6, -9.8))]
    for mode in ("fixed", "incremental"):
        yield (f"sim_sequence_{mode}", moves[0].reference, [move.deformed for move in moves], O(step=8), mode)
    if not REALDATA.is_dir():
        return
    dog = REALDATA / "mudic_tensile_dogbone"
    frames = [dog / "ut_170.tif", dog / "ut_190.tif"]
    for mode in ("fixed", "incremental", "every:1"):
        yield (f"dogbone_sequence_{mode.replace(':', '')}", _image(dog / "ut_151.tif"), frames,
               O(step=10, roi=(316, 209, 523, 1055)), mode)
    speckle = REALDATA / "opencorr_speckle_affine"
    frames = [speckle / "Pattern_1_Translation.bmp", speckle / "Pattern_1_Tension.bmp", speckle / "Pattern_1_Shear.bmp"]
    for mode in ("fixed", "incremental", "every:2"):
        yield f"opencorr_sequence_{mode.replace(':', '')}", _image(speckle / "Pattern_1.bmp"), frames, O(step=12), mode
    # fixed mode in two worker processes
    yield "opencorr_sequence_fixed_jobs2", _image(speckle / "Pattern_1.bmp"), frames, O(step=12), ("fixed", 2)


def _strip(meta):
    if isinstance(meta, dict):
        return {k: _strip(v) for k, v in meta.items() if k not in VOLATILE}
    if isinstance(meta, list):
        return [_strip(v) for v in meta]
    return meta


def _save_field(field, path: Path) -> None:
    arrays = {"x": field.x, "y": field.y, "u": field.u, "v": field.v, "valid": field.valid, "status": field.status,
              "zncc": field.zncc, "iterations": field.iterations}
    arrays.update({f"gradient_{k}": v for k, v in (field.gradients or {}).items()})
    arrays.update({f"extra_{k}": v for k, v in (field.extras or {}).items()})
    np.savez(path.with_suffix(".npz"), **arrays)
    path.with_suffix(".json").write_text(json.dumps(_strip(field.meta), indent=1, sort_keys=True, default=str))


def save(folder: Path, only: list[str] | None) -> None:
    from dicpipe.correlate.pipeline import correlate_pair
    from dicpipe.correlate.sequence import correlate_sequence

    folder.mkdir(parents=True, exist_ok=True)
    for name, reference, deformed, options, mask in _pair_cases():
        if only and name not in only:
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            field = correlate_pair(reference, deformed, options, mask=mask)
        _save_field(field, folder / name)
        print(name, field.meta["initial_guess_strategy"], field.meta["n_valid"], flush=True)
    for name, reference, paths, options, mode in _sequence_cases():
        if only and name not in only:
            continue
        loaders = [partial(_frame, p) for p in paths]  # picklable, for the worker processes
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            mode, jobs = mode if isinstance(mode, tuple) else (mode, 1)
            results = correlate_sequence(reference, loaders, options, reference_mode=mode, jobs=jobs)
        for result in results:
            if result.field is None:
                (folder / f"{name}_{result.index}.json").write_text(json.dumps({"error": result.error}))
            else:
                _save_field(result.field, folder / f"{name}_{result.index}")
        print(name, [r.field.meta["initial_guess_strategy"] if r.field else r.error for r in results], flush=True)


def _meta_differences(old, new, prefix: str = "") -> list[str]:
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for key in sorted(set(old) | set(new)):
            if key not in old or key not in new:
                out.append(f"{prefix}{key} ({'added' if key in new else 'removed'})")
            else:
                out += _meta_differences(old[key], new[key], f"{prefix}{key}.")
        return out
    return [] if old == new else [prefix.rstrip(".")]


def compare(old: Path, new: Path) -> int:
    bad = 0
    names = sorted({p.stem for p in old.glob("*.json")} | {p.stem for p in new.glob("*.json")})
    for name in names:
        problems = []
        old_npz, new_npz = old / f"{name}.npz", new / f"{name}.npz"
        if old_npz.exists() != new_npz.exists():
            problems.append("result missing on one side")
        elif old_npz.exists():
            with np.load(old_npz) as a, np.load(new_npz) as b:
                if set(a.files) != set(b.files):
                    problems.append(f"arrays differ: {sorted(set(a.files) ^ set(b.files))}")
                for key in sorted(set(a.files) & set(b.files)):
                    same = a[key].dtype == b[key].dtype and np.array_equal(a[key], b[key],
                                                                           equal_nan=a[key].dtype.kind == "f")
                    if not same:
                        problems.append(f"array {key} differs")
        meta_old = json.loads((old / f"{name}.json").read_text()) if (old / f"{name}.json").exists() else None
        meta_new = json.loads((new / f"{name}.json").read_text()) if (new / f"{name}.json").exists() else None
        differing = _meta_differences(meta_old, meta_new)
        if differing:
            problems.append("meta differs: " + ", ".join(differing))
        bad += bool(problems)
        print(f"{name}: {'identical' if not problems else '; '.join(problems)}")
    print(f"{len(names) - bad} of {len(names)} results identical (arrays bit for bit, meta without {sorted(VOLATILE)})")
    return 1 if bad else 0


_SPEED_CHILD = """
import json, sys, time
sys.path.insert(0, sys.argv[1])
import bench_correlate as bench
from dicpipe.correlate.pipeline import CorrelateOptions, correlate_pair
reference, deformed, _ = bench.simulated(1000, "translation", {"u": 0.37, "v": -0.21})
times = {}
for label, method, curvature in (("basic", "basic", False), ("extended", "extended", False),
                                 ("extended --curvature-correction", "extended", True)):
    started = time.perf_counter()
    correlate_pair(reference, deformed, CorrelateOptions(method=method, curvature_correction=curvature))
    times[label] = time.perf_counter() - started
print(json.dumps(times))
"""


def _time_checkout(checkout: Path) -> dict[str, float]:
    env = dict(os.environ, PYTHONPATH=str(checkout))
    completed = subprocess.run([sys.executable, "-c", _SPEED_CHILD, str(REPO / "benchmarks")], env=env,
                               capture_output=True, text=True, check=True)
    return json.loads(completed.stdout.strip().splitlines()[-1])


def speed(old: Path, new: Path, rounds: int) -> None:
    old, new = old.resolve(), new.resolve()
    _time_checkout(old), _time_checkout(new)  # warm-up: numba compiles (or loads) each checkout's kernels
    runs: dict[str, list[dict[str, float]]] = {"old": [], "new": []}
    for _ in range(rounds):
        runs["old"].append(_time_checkout(old))
        runs["new"].append(_time_checkout(new))
    print(f"| workload | old median s | new median s | new / old |  ({rounds} rounds, alternating)")
    print("|---|---|---|---|")
    totals = {"old": 0.0, "new": 0.0}
    for label in runs["old"][0]:
        medians = {side: statistics.median(run[label] for run in runs[side]) for side in runs}
        totals = {side: totals[side] + medians[side] for side in runs}
        print(f"| {label} | {medians['old']:.2f} | {medians['new']:.2f} | {medians['new'] / medians['old']:.3f} |")
    print(f"| all three | {totals['old']:.2f} | {totals['new']:.2f} | {totals['new'] / totals['old']:.3f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--save", type=Path, help="folder to write this checkout's results to")
    parser.add_argument("--only", action="append", help="run only this case (repeatable)")
    parser.add_argument("--compare", type=Path, nargs=2, metavar=("OLD", "NEW"))
    parser.add_argument("--speed", type=Path, nargs=2, metavar=("OLD", "NEW"), help="two checkouts to time")
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    if args.speed:
        speed(*args.speed, args.rounds)
    if args.save:
        save(args.save, args.only)
    if args.compare:
        sys.exit(compare(*args.compare))


if __name__ == "__main__":
    main()
