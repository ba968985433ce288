"""Extended DIC's initial guesses: the search's displacement against the refined neighbour's warp.

Run ``python benchmarks/bench_carried_start.py [--repeat N] [--step S] [--strides]``. Extended
DIC searches a sparse subset of the grid (``dicpipe.correlate.guesses.search``: every 3rd point
in x and y when the rules were compared, every 5th now); the other points used
to start from the nearest searched point's integer-search displacement (gradients zero),
and now start from the nearest *refined* searched point's warp carried to them with its
gradients (``refine_from_nearest``). This script keeps the old rule callable
(``_search_start_only``, a copy of the function as it was) and runs both on the same pairs,
alternating, in one process (``--strides``: the carried start with the search at every 3rd
and at every 5th grid point instead): Gauss-Newton iterations, refinement seconds (best of
``--repeat``), valid points, the RMS error vector against the truth, and the largest
change of (u, v) between the two.

Pairs: simulated 1000 x 1000 pairs (the speed section's translation, a cantilever, a
sinusoid) and, where ``DICPIPE_REALDATA`` (default ``../shared/realdata``) holds them, the
external sets with a truth that ``bench_defaults.py`` uses.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

from _table import table  # noqa: E402
from bench_defaults import _real_pairs  # noqa: E402

from dataclasses import replace  # noqa: E402

from dicpipe.correlate.guesses import search  # noqa: E402
from dicpipe.correlate.pipeline import CorrelateOptions, correlate_pair  # noqa: E402
from dicpipe.fields import Status  # noqa: E402
from dicpipe.io.images import read_image  # noqa: E402
from dicpipe.simulate.fields import make_field  # noqa: E402

SIMULATED = [
    ("simulated translation (0.37, -0.21) px", "translation", ["u=0.37", "v=-0.21"]),
    ("simulated cantilever (defaults)", "cantilever", []),
    ("simulated sinusoid 1.5 px / 150 px", "sinusoid", ["amplitude=1.5", "period=150"]),
]


def _search_start_only(state, searched, stride):
    """The rule before: every candidate starts from the nearest searched point's search displacement."""
    found = searched[state.flat_status[searched] == Status.OK]
    if stride == 1:
        targets = sources = found
    elif found.size:
        marked = np.zeros(state.grid.shape, bool)
        marked.ravel()[found] = True
        nearest = search.nearest_marked(marked, stride)
        targets = np.flatnonzero((state.candidates & (nearest >= 0)).ravel())
        sources = nearest.ravel()[targets]
    else:
        targets = sources = np.zeros(0, np.int64)
    if targets.size:
        initial = np.zeros((targets.size, state.n_params))
        initial[:, :2] = state.flat_params[sources, :2]
        state.store(targets, state.solve(targets, initial, state.progress.stage(1)))


RULES = {"search start (before)": (_search_start_only, 3), "carried start (now)": (search.refine_from_nearest, 3)}
STRIDES = {"carried, stride 3": (search.refine_from_nearest, 3), "carried, stride 5 (default)": (search.refine_from_nearest, 5)}


def _simulated(folder: Path):
    from dicpipe.cli.main import app
    from typer.testing import CliRunner

    pairs = []
    for k, (label, name, params) in enumerate(SIMULATED):
        out = folder / f"pair{k}"
        args = ["simulate", "-o", str(out), "--size", "1000", "--field", name, "--blur-sigma", "0.9",
                "--seed", str(k + 1), "--quiet"]
        for param in params:
            args += ["--param", param]
        result = CliRunner().invoke(app, args)
        if result.exit_code != 0:
            raise SystemExit(result.output)
        field = json.loads((out / "truth.json").read_text())["field"]
        model = make_field(field["name"], field["params"], width=1000, height=1000)

        def truth(x, y, model=model):
            values = model.evaluate(x, y)
            return values.u, values.v

        pairs.append((label, out / "reference.tif", out / "deformed.tif", 31, truth))
    return pairs


def _measure(reference, deformed, options, variants, repeat):
    """Each variant's field, best refinement seconds and CPU seconds, the variants alternating
    (the same load on all). A variant is a rule (``refine_from_nearest``) and a search stride."""
    fields, seconds, cpu = {}, {name: np.inf for name in variants}, {name: np.inf for name in variants}
    for _ in range(repeat):
        for name, (rule, stride) in variants.items():
            search.refine_from_nearest = rule
            started = time.process_time()
            fields[name] = correlate_pair(reference, deformed, replace(options, search_stride=stride))
            cpu[name] = min(cpu[name], time.process_time() - started)
            seconds[name] = min(seconds[name], fields[name].meta["timings"]["refinement"])
    return fields, seconds, cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--step", type=int, default=5)
    parser.add_argument("--strides", action="store_true",
                        help="compare search strides 3 and 5 (both with the carried start) instead of the two rules")
    args = parser.parse_args()
    variants = STRIDES if args.strides else RULES
    original = search.refine_from_nearest
    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        pairs = _simulated(Path(scratch)) + [p for p in _real_pairs() if p[4] is not None and p[1].is_file()]
        for label, ref_path, def_path, subset, truth in pairs:
            reference = read_image(ref_path).data.astype(np.float32)
            deformed = read_image(def_path).data.astype(np.float32)
            options = CorrelateOptions(subset_size=subset, step=args.step)
            fields, seconds, cpu = _measure(reference, deformed, options, variants, args.repeat)
            search.refine_from_nearest = original
            old, new = fields.values()
            both = old.valid & new.valid
            row = [label, search_mode(new)]
            for field in (old, new):
                row.append(field.meta["work"]["iterations"])
            row += [f"{seconds[n]:.2f}" for n in variants]
            row += [f"{cpu[n]:.2f}" for n in variants]
            row += [int(old.valid.sum()), int(new.valid.sum())]
            for field in (old, new):
                chosen = field.valid & (field.x >= 1000 if label.startswith("Star") else True)
                true_u, true_v = truth(field.x[chosen], field.y[chosen])
                row.append(f"{np.sqrt(np.mean((field.u[chosen] - true_u) ** 2 + (field.v[chosen] - true_v) ** 2)):.3e}")
            change = np.max(np.hypot(old.u[both] - new.u[both], old.v[both] - new.v[both])) if both.any() else 0.0
            row.append(f"{change:.1e}")
            rows.append(row)
            print(row, flush=True)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    before, now = variants
    table(f"Extended DIC, subset 31, step {args.step}: {before} (before) against {now} (now) "
          f"(refinement wall s and the whole correlate_pair's CPU s of all threads: best of {args.repeat}; load average {load:.2f})",
          ["pair", "strategy", "iterations before", "iterations now", "refine s before", "refine s now",
           "CPU s before", "CPU s now",
           "valid before", "valid now", "RMS error before", "RMS error now", "largest change (px)"], rows)


def search_mode(field) -> str:
    return str(field.meta.get("initial_guess_strategy"))


if __name__ == "__main__":
    start = time.perf_counter()
    main()
    print(f"\n{time.perf_counter() - start:.0f} s")
