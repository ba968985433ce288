"""Two ``dicpipe correlate`` commands at once against one alone: does the thread budget hold?

Run ``python benchmarks/bench_concurrency.py [--repeat N] [--method extended]``. It
simulates a 1000 x 1000 translation pair (blur 0.9 px, seed 1) into a temporary folder,
then, for each thread setting (``--threads 2``, the default on a 2-core machine and the
thread counts every library used before ``--threads`` existed; and ``--threads 1``),
times the whole console-script command (subset 31, step 5, start-up and file writing
included) run alone and run as two copies started together, each copy timed from its
own start to its end. The ratio together / alone is the slowdown a shell loop with
``xargs -P 2`` sees; the last column compares the two copies with ``--threads 1`` to one
command alone with the default, the choice a user of such a loop makes.

``--libraries`` instead runs the same pair once per combination of BLAS threads (1, 2)
and OpenCV threads (1, 2) in one child process each (the environment variables set before
NumPy loads, as ``--threads`` does), with the pipeline's stage times and the CPU time, to
show which library's threads pay.

Timings are wall-clock on whatever machine runs this; the load average before and after
is printed, since other work on a shared machine changes every figure.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

from _table import table  # noqa: E402

DICPIPE = [sys.executable, "-m", "dicpipe.cli.main"]


def _load() -> str:
    with open("/proc/loadavg", encoding="ascii") as handle:
        return " ".join(handle.read().split()[:3])


def _environment() -> dict[str, str]:
    # no thread variable from the caller's shell: the budget alone decides
    names = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS",
             "OPENCV_FOR_THREADS_NUM")
    return {key: value for key, value in os.environ.items() if key not in names}


def _simulate(folder: Path) -> tuple[Path, Path]:
    subprocess.run([*DICPIPE, "simulate", "-o", str(folder), "--size", "1000", "--field", "translation",
                    "--param", "u=0.37", "--param", "v=-0.21", "--blur-sigma", "0.9", "--seed", "1", "--quiet"],
                   check=True, stdout=subprocess.DEVNULL, env=_environment())
    return folder / "reference.tif", folder / "deformed.tif"


def _correlate(pair: tuple[Path, Path], output: Path, method: str, threads: int) -> list[str]:
    return [*DICPIPE, "correlate", str(pair[0]), str(pair[1]), "-o", str(output), "--method", method,
            "--subset-size", "31", "--step", "5", "--threads", str(threads), "--overwrite", "--quiet"]


def _at_once(commands: list[list[str]]) -> list[float]:
    """Start every command together; each one's wall time from its start to its end."""
    started, processes = [], []
    for command in commands:
        started.append(time.perf_counter())
        processes.append(subprocess.Popen(command, env=_environment(), stdout=subprocess.DEVNULL,
                                          stderr=subprocess.PIPE))
    ended = [0.0] * len(processes)
    waiting = set(range(len(processes)))
    while waiting:
        for index in list(waiting):
            if processes[index].poll() is not None:
                ended[index] = time.perf_counter()
                waiting.discard(index)
        time.sleep(0.01)
    for process in processes:
        if process.returncode != 0:
            raise SystemExit(f"dicpipe correlate failed: {process.stderr.read().decode().strip()}")
    return [end - start for start, end in zip(started, ended)]


_LIBRARIES_CHILD = """
import json, sys, time
import cv2
from dicpipe.correlate.pipeline import CorrelateOptions, correlate_pair
from dicpipe.io.images import read_image
reference, deformed = (read_image(path).data for path in sys.argv[1:3])
cv2.setNumThreads(int(sys.argv[3]))
wall, cpu = time.perf_counter(), time.process_time()
field = correlate_pair(reference, deformed, CorrelateOptions(method=sys.argv[4], subset_size=31, step=5))
print(json.dumps({"wall": time.perf_counter() - wall, "cpu": time.process_time() - cpu,
                  "timings": field.meta["timings"]}))
"""


def _libraries(pair: tuple[Path, Path], method: str, repeat: int) -> None:
    rows = []
    for blas in (1, 2):
        for opencv in (1, 2):
            environment = {**_environment(), "OMP_NUM_THREADS": str(blas), "OPENBLAS_NUM_THREADS": str(blas),
                           "MKL_NUM_THREADS": str(blas)}
            runs = []
            for _ in range(repeat):
                done = subprocess.run([sys.executable, "-c", _LIBRARIES_CHILD, str(pair[0]), str(pair[1]), str(opencv),
                                       method], check=True, capture_output=True, text=True, env=environment)
                runs.append(json.loads(done.stdout.strip().splitlines()[-1]))
            best = min(runs, key=lambda run: run["wall"])
            stages = ", ".join(f"{name} {value:.2f}" for name, value in best["timings"].items()
                               if name not in ("total", "per_point") and value >= 0.05)
            rows.append([blas, opencv, best["wall"], best["cpu"], stages])
    table(f"One correlate_pair per thread count of BLAS and OpenCV ({method} DIC, 1000 x 1000, subset 31, step 5; "
          f"fastest of {repeat}; load average {_load()} at the end)",
          ["BLAS threads", "OpenCV threads", "wall s", "CPU s", "stages s"], rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=2, help="runs of each case (the median is shown)")
    parser.add_argument("--method", default="extended", choices=("basic", "extended"))
    parser.add_argument("--libraries", action="store_true", help="thread counts per library, one command alone")
    args = parser.parse_args()
    load_before = _load()
    with tempfile.TemporaryDirectory() as scratch:
        folder = Path(scratch)
        pair = _simulate(folder / "pair")
        if args.libraries:
            _libraries(pair, args.method, args.repeat)
            return
        alone: dict[int, float] = {}
        together: dict[int, list[float]] = {}
        for threads in (2, 1):
            single = [_at_once([_correlate(pair, folder / "alone.npz", args.method, threads)])[0]
                      for _ in range(args.repeat)]
            pairs = [_at_once([_correlate(pair, folder / f"copy{k}.npz", args.method, threads) for k in (1, 2)])
                     for _ in range(args.repeat)]
            alone[threads] = statistics.median(single)
            together[threads] = [statistics.median(run[k] for run in pairs) for k in (0, 1)]
    rows = []
    for threads in (2, 1):
        copies = together[threads]
        default = " (the default here)" if threads == len(os.sched_getaffinity(0)) else ""
        rows.append([f"--threads {threads}{default}",
                     alone[threads], copies[0], copies[1], max(copies) / alone[threads], max(copies) / alone[2]])
    table(f"Two correlate commands at once vs one alone ({args.method} DIC, 1000 x 1000, subset 31, step 5; "
          f"median of {args.repeat}; load average {load_before} before, {_load()} after)",
          ["setting", "alone s", "copy 1 s", "copy 2 s", "together / alone", "together / alone with --threads 2"],
          rows)


if __name__ == "__main__":
    main()
