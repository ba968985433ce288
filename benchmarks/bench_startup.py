"""Start-up cost of the command line: --help, every command's --help, one-sentence usage errors.

Run ``python benchmarks/bench_startup.py [--repeat N] [--against COMMIT]``. Each case is
a fresh ``python -c`` process running the console script's ``main()``; the last cases are
whole ``correlate`` commands on a 128 x 128 pair (400 points: process start to exit with
almost no work, i.e. a command's fixed cost: imports, loading the cached kernels, reading,
writing) and on ``bench_correlate.py --section speed``'s 1000 x 1000 pair (37,636 points,
the whole command), each run once untimed first so that numba's on-disk cache is filled; the table gives
the median and the fastest of N runs (wall clock), next to two fixed reference
workloads measured in the same run: a bare interpreter, and an interpreter that imports
what the command line used to import eagerly (SciPy's ndimage, OpenCV, typer).
``--against COMMIT`` also times that commit's dicpipe (``git archive`` into a temporary
folder, run with the same interpreter and packages), so the ratio old / new is measured in
one run on a machine whose load changes from minute to minute.
"""

from __future__ import annotations

import argparse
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

CASES = [
    ("dicpipe --help", ["--help"]),
    *[(f"dicpipe {name} --help", [name, "--help"])
      for name in ("correlate", "simulate", "strain", "score", "export", "plot", "demo")],
    ("correlate: missing image", ["correlate", "missing.tif", "missing2.tif", "-o", "out.npz"]),
    ("correlate: --step 0", ["correlate", "missing.tif", "missing2.tif", "-o", "out.npz", "--step", "0"]),
    ("simulate: --size 0", ["simulate", "-o", "pair", "--size", "0"]),
    ("strain: missing result", ["strain", "missing.npz", "-o", "strain.npz"]),
]
TINY_PAIR = ["tiny/reference.tif", "tiny/deformed.tif", "-o", "tiny.npz", "--overwrite", "--quiet", "--threads", "2"]
SPEED_PAIR = ["speed/reference.tif", "speed/deformed.tif", "-o", "speed.npz", "--overwrite", "--quiet", "--threads", "2",
              "--subset-size", "31", "--step", "5"]
WORK_CASES = [
    ("correlate: Extended DIC, tiny pair (fixed cost)", ["correlate", *TINY_PAIR]),
    ("correlate: Basic DIC, tiny pair (fixed cost)", ["correlate", *TINY_PAIR, "--method", "basic"]),
    ("correlate: Extended DIC, 1000 x 1000, 37,636 points", ["correlate", *SPEED_PAIR]),
    ("correlate: Basic DIC, 1000 x 1000, 37,636 points", ["correlate", *SPEED_PAIR, "--method", "basic"]),
]
# Bytecode is cached as on a user's machine (a sandbox may set PYTHONDONTWRITEBYTECODE, and then
# every run compiles every module again, more so for the side with more code); the untimed
# first runs write the caches of both sides.
CHILD_ENVIRONMENT = {name: value for name, value in os.environ.items() if name != "PYTHONDONTWRITEBYTECODE"}
REFERENCES = [
    ("reference: python -c pass", "pass"),
    ("reference: import scipy.ndimage, cv2, typer", "import scipy.ndimage, cv2, typer"),
]


def _command_line(source: Path | None, argv: list[str]) -> list[str]:
    prefix = f"import sys; sys.path.insert(0, {str(source)!r}); " if source is not None else "import sys; "
    code = prefix + f"sys.argv = ['dicpipe', *{argv!r}]; from dicpipe.cli.main import main; main()"
    return [sys.executable, "-c", code]


def _seconds(command: list[str], repeat: int, folder: Path) -> list[float]:
    times = []
    for _ in range(repeat):
        started = time.perf_counter()
        subprocess.run(command, cwd=folder, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=False,
                       env=CHILD_ENVIRONMENT)
        times.append(time.perf_counter() - started)
    return times


def _export(commit: str, folder: Path) -> Path:
    archive = subprocess.run(["git", "-C", str(REPO), "archive", commit, "dicpipe"], check=True,
                             capture_output=True).stdout
    folder.mkdir()
    subprocess.run(["tar", "-x", "-C", str(folder)], input=archive, check=True)
    return folder


def _make_pairs(folder: Path) -> None:
    """The tiny pair (128 px) and the speed section's pair of bench_correlate (1000 px)."""
    for name, size in (("tiny", "128"), ("speed", "1000")):
        argv = ["simulate", "-o", name, "--size", size, "--field", "translation", "--param", "u=0.37",
                "--param", "v=-0.21", "--blur-sigma", "0.9", "--seed", "1", "--quiet"]
        subprocess.run(_command_line(None, argv), cwd=folder, check=True, stdout=subprocess.DEVNULL)


def _alternating(new: list[str], old: list[str] | None, repeat: int, folder: Path) -> tuple[list, list]:
    """Time the two command lines in turn (new, old, new, old ...) so that both see the same load."""
    new_times, old_times = [], []
    for _ in range(repeat):
        new_times += _seconds(new, 1, folder)
        if old is not None:
            old_times += _seconds(old, 1, folder)
    return new_times, old_times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=10)
    parser.add_argument("--against", help="an older commit to time in the same run")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        folder = Path(scratch)
        old = _export(args.against, folder / "old") if args.against else None
        (folder / "run").mkdir()
        rows = []
        for label, code in REFERENCES:
            times = _seconds([sys.executable, "-c", code], args.repeat, folder / "run")
            rows.append([label, statistics.median(times), min(times), "", "", ""])
        _make_pairs(folder / "run")
        for label, argv in CASES + WORK_CASES:
            new_line = _command_line(None, argv)
            old_line = _command_line(old, argv) if old is not None else None
            # untimed first runs: the bytecode caches, numba's cache, the page cache
            _alternating(new_line, old_line, 1, folder / "run")
            times, before = _alternating(new_line, old_line, args.repeat, folder / "run")
            row = [label, statistics.median(times), min(times)]
            if old is not None:
                row += [statistics.median(before), min(before), statistics.median(before) / statistics.median(times)]
            else:
                row += ["", "", ""]
            rows.append(row)
    with open("/proc/loadavg", encoding="ascii") as handle:
        load = handle.read().split()[0]
    columns = ["case", "median s", "fastest s", f"{args.against or 'old'} median s",
               f"{args.against or 'old'} fastest s", "old / new (medians)"]
    table(f"Start-up, {args.repeat} runs each (wall clock; load average {load} at the end)", columns, rows)


if __name__ == "__main__":
    main()
