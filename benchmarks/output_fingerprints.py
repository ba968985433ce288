"""Fingerprints of simulate and score outputs, to check that a refactoring changes no byte.

Simulates a few pairs (presets, cantilever and sinusoid fields, with and without blur,
8- and 16-bit), correlates two of them once (kept in ``WORK/cache``: correlation is not
what is checked, and its result's meta holds timings), computes a strain file, then runs
``dicpipe score`` with a sidecar, a named field, profile tables, ``--truth none``,
``--challenge`` (star, noise-floor), ``--maps``, ``--append`` and ``--json``. Every file
written (images, sidecars, reports, PNG maps, the table) and every command's stdout and
stderr is hashed (SHA-256) into a manifest.

Usage::

    python benchmarks/output_fingerprints.py WORK --save before.json    # on the old code
    python benchmarks/output_fingerprints.py WORK --compare before.json  # on the new code

Use the same WORK both times (reports record the input paths). Exit status 1 when a
fingerprint differs.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

PAIRS = {
    "paper500": ["--preset", "paper-500", "--seed", "1"],
    "sinusoid_blur": ["--size", "200", "--field", "sinusoid", "--param", "amplitude=0.8", "--param", "period=60",
                      "--blur-sigma", "0.8", "--noise-sigma", "2", "--seed", "2"],
    "cantilever_deform": ["--size", "160x120", "--field", "cantilever", "--speckle-motion", "deform",
                          "--blur-sigma", "1.2", "--blur-method", "discrete", "--seed", "3"],
    "sinusoid_8bit": ["--size", "150", "--field", "sinusoid", "--blur-sigma", "0.5", "--bit-depth", "8",
                      "--dense-truth", "--speckle-size-jitter", "0.2", "--seed", "4"],
    "cantilever_blur": ["--size", "240", "--field", "cantilever", "--blur-sigma", "1.5", "--shot-noise", "20000",
                        "--speckle-motion", "deform", "--seed", "5"],
}


def run(args: list[str], outputs: dict, key: str) -> None:
    """Run one dicpipe command; record its exit code, stdout and stderr."""
    done = subprocess.run([sys.executable, "-m", "dicpipe.cli.main", *args], capture_output=True, text=True)
    outputs[f"{key}.rc"] = done.returncode
    outputs[f"{key}.stdout"] = hashlib.sha256(done.stdout.encode()).hexdigest()
    outputs[f"{key}.stderr"] = hashlib.sha256(done.stderr.encode()).hexdigest()
    if done.returncode not in (0, 2):
        print(done.stderr, file=sys.stderr)


def write_tables(work: Path) -> None:
    """Profile truth tables: v(x) of the sinusoid pair (its truth), u(x) with a microstrain column (500 px)."""
    sidecar = json.loads((work / "sim" / "sinusoid_blur" / "truth.json").read_text())
    params = sidecar["field"]["params"]
    x = np.arange(0.0, 200.0, 0.5)
    v = params["amplitude"] * np.sin(2 * np.pi * x / params["period"] + np.radians(params.get("phase", 0.0)))
    lines = ["x_px,v_L1_px,v_L2_px"] + [f"{float(a)!r},{float(b)!r},{float(2 * b)!r}" for a, b in zip(x, v)]
    (work / "table_v.csv").write_text("\n".join(lines) + "\n")
    x = np.arange(0.0, 500.0, 0.5)
    lines = ["x_px,u_px,exx_microstrain"] + [f"{float(a)!r},{float(0.01 * a)!r},10000" for a in x]
    (work / "table_u.csv").write_text("\n".join(lines) + "\n")


def fingerprints(work: Path) -> dict:
    outputs: dict = {}
    sim = work / "sim"
    for name, options in PAIRS.items():
        run(["simulate", "-o", str(sim / name), *options, "--overwrite", "-q", "--threads", "1"], outputs,
            f"simulate.{name}")
    cache = work / "cache"
    cache.mkdir(exist_ok=True)
    results = {"sinusoid_blur": ["--step", "8", "--subset-size", "21"],
               "paper500": ["--step", "25", "--subset-size", "31"]}
    for name, options in results.items():
        target = cache / f"{name}.npz"
        if not target.exists():
            run(["correlate", str(sim / name / "reference.tif"), str(sim / name / "deformed.tif"), "-o", str(target),
                 *options, "-q", "--threads", "1"], {}, "correlate")
        strain = cache / f"{name}_strain.npz"
        if not strain.exists():
            run(["strain", str(target), "-o", str(strain), "-m", "smooth-differentiate", "-w", "5", "-q"], {}, "strain")
    write_tables(work)
    out = work / "score"
    sin, sin_strain = str(cache / "sinusoid_blur.npz"), str(cache / "sinusoid_blur_strain.npz")
    paper, paper_strain = str(cache / "paper500.npz"), str(cache / "paper500_strain.npz")
    table = out / "table.csv"
    if table.exists():
        table.unlink()
    common = ["--overwrite", "--threads", "1"]
    cases = {
        "sidecar": [sin, "-t", str(sim / "sinusoid_blur" / "truth.json"), "-s", sin_strain, "-o", str(out / "a.json"),
                    "--maps", str(out / "maps_a"), "--append", str(table), "--label", "a"],
        "sidecar_paper": [paper, "-t", str(sim / "paper500" / "truth.json"), "-s", paper_strain,
                          "-o", str(out / "b.json"), "--maps", str(out / "maps_b"), "--append", str(table)],
        "named": [sin, "-t", "sinusoid:amplitude=0.8,period=60", "--json", "--noise-sigma", "2"],
        "table_v": [sin, "-t", f"table:{work / 'table_v.csv'},v=v_L1_px", "--json"],
        "table_u": [paper, "-t", f"table:{work / 'table_u.csv'}", "-s", paper_strain, "--json"],
        "none": [sin, "-t", "none", "-s", sin_strain, "--maps", str(out / "maps_none"), "-o", str(out / "none.json")],
        "star": [sin, "-t", "sinusoid:amplitude=0.8,period=60", "--challenge", "star-displacement,p0=20,slope=0.1,"
                 "y0=100,amplitude=0.8", "--noise-floor", paper, "--maps", str(out / "maps_star"), "--json"],
        "star_strain": [paper, "-t", str(sim / "paper500" / "truth.json"), "--challenge",
                        "star-strain,p0=30,slope=0.1,y0=250,amplitude=0.01,smooth=3", "--json"],
        "noise_floor": [sin, "-t", "translation:u=0,v=0", "--challenge", "noise-floor", "--json"],
        "bad_label": [sin, "-t", "none", "--label", "x"],
        "bad_challenge": [sin, "-t", "none", "--challenge", "noise-floor"],
    }
    for name, args in cases.items():
        run(["score", *args, *common], outputs, f"score.{name}")
    for path in sorted(p for p in work.rglob("*") if p.is_file() and cache not in p.parents):
        outputs[str(path.relative_to(work))] = hashlib.sha256(path.read_bytes()).hexdigest()
    return outputs


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("work", type=Path)
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--save", type=Path)
    group.add_argument("--compare", type=Path)
    args = parser.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    outputs = fingerprints(args.work)
    if args.save:
        args.save.write_text(json.dumps(outputs, indent=1, sort_keys=True) + "\n")
        print(f"{len(outputs)} fingerprints saved to {args.save}")
        return 0
    before = json.loads(args.compare.read_text())
    differ = sorted(k for k in before.keys() | outputs.keys() if before.get(k) != outputs.get(k))
    for key in differ:
        print(f"DIFFERS: {key}: {before.get(key)} -> {outputs.get(key)}")
    print(f"{len(outputs)} fingerprints, {len(differ)} differ")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
