"""`examples/paper_study.sh --quick`: the paper's study in one shell script, reduced grid.

The quick run (500 px paper preset, subsets 21 and 41, step 10 px, Basic DIC, Extended DIC with
the default interpolation and with plain cv2.remap cubic) takes 74 s on the 2-core machine (quiet, 2026-12-17).
The trends asserted are the paper's; the bounds come from the values measured on that run.
"""

from __future__ import annotations

import csv
import importlib.util
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "examples" / "paper_study.sh"
HAS_MATPLOTLIB = importlib.util.find_spec("matplotlib") is not None

pytestmark = pytest.mark.skipif(shutil.which("sh") is None, reason="needs a POSIX sh")
# The quick run takes over a minute on 2 cores: the README's test command leaves the cases that
# need it out (`slow`); CI runs them too (`.ci/run`).
slow = pytest.mark.slow


def _run(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env["PATH"] = os.path.dirname(sys.executable) + os.pathsep + env.get("PATH", "")
    env.pop("DICPIPE", None)
    return subprocess.run(["sh", str(SCRIPT), *args], capture_output=True, text=True, env=env,
                          cwd=REPO, check=False)


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    work = tmp_path_factory.mktemp("study")
    args = ["--quick", "--work", str(work)] + ([] if HAS_MATPLOTLIB else ["--no-figures"])
    outcome = _run(*args)
    assert outcome.returncode == 0, outcome.stderr[-3000:]
    return work, outcome


def _e2e(rows: list[dict[str, str]]) -> dict[tuple[str, int], float]:
    return {(row["label"], int(row["subset_size"])): float(row["e2e_mean"]) for row in rows}


@slow
def test_quick_run_scores_every_case_into_one_table(quick_run):
    work, outcome = quick_run
    assert outcome.stdout.strip() == str(work / "study.csv")
    rows = _rows(work / "study.csv")
    # one header for every method (dicpipe.table/2), the variant in the label column
    from dicpipe.score.table import TABLE_COLUMNS

    assert list(rows[0]) == list(TABLE_COLUMNS)
    cases = {(row["label"], row["image_width"], row["subset_size"], row["step"]) for row in rows}
    expected = {(variant, "500", subset, "10") for variant in ("basic", "extended", "extended-cubic")
                for subset in ("21", "41")}
    assert cases == expected and len(rows) == 6
    for row in rows:
        assert row["method"] == ("basic" if row["label"] == "basic" else "extended")
        assert int(row["n_scored"]) > 1500  # measured 2043-2238 of 2500 points
    assert {row["interpolation"] for row in rows if row["label"] == "extended-cubic"} == {"cubic"}
    # Basic DIC has no gradients: its cells of the Extended DIC strain columns are empty, not invented.
    basic = next(row for row in rows if row["label"] == "basic")
    assert basic["strain.gradients.exx.mae"] == ""
    assert float(next(row for row in rows if row["label"] == "extended")["strain.gradients.exx.mae"]) > 0


@slow
def test_quick_run_shows_the_papers_trends(quick_run):
    work, _ = quick_run
    e2e = _e2e(_rows(work / "study.csv"))
    for subset in (21, 41):
        # Extended DIC better than Basic DIC at every subset size (measured 0.0094 vs 0.041 px at 21,
        # 0.0057 vs 0.034 px at 41: ratios 0.23 and 0.17).
        assert e2e["extended", subset] < 0.4 * e2e["basic", subset]
        # dicpipe's default interpolation beats plain cv2.remap cubic (measured 0.0094 vs 0.0102 px at
        # 21, 0.0057 vs 0.0065 px at 41); the images and the algorithm are deterministic.
        assert e2e["extended", subset] < e2e["extended-cubic", subset]
    for variant in ("basic", "extended", "extended-cubic"):
        # errors do not grow with the subset size (measured: they fall by 17-39 % from 21 to 41)
        assert e2e[variant, 41] <= 1.05 * e2e[variant, 21]
    # the paper's levels: Basic DIC about 0.03-0.04 px, Extended DIC about 0.006 px (measured 0.034, 0.0057)
    assert e2e["basic", 41] < 0.05
    assert e2e["extended", 41] < 0.008


@slow
def test_quick_run_writes_the_strain_table(quick_run):
    work, _ = quick_run
    rows = _rows(work / "strain.csv")
    methods = {(row["variant"], row["subset_size"], row["strain_method"]) for row in rows}
    for subset in ("21", "41"):
        for method in ("differentiate", "smooth-differentiate", "gradients", "gradients-smoothed"):
            assert ("extended", subset, method) in methods
        assert ("basic", subset, "differentiate") in methods
        assert ("basic", subset, "gradients") not in methods
    value = {(row["variant"], row["subset_size"], row["strain_method"]): float(row["exx_mae_microstrain"])
             for row in rows}
    for subset in ("21", "41"):
        # smoothing before differentiating helps (measured exx mae 167 vs 363 microstrain at 21, 95 vs 139 at 41)
        assert value["extended", subset, "smooth-differentiate"] < value["extended", subset, "differentiate"]
        # Extended DIC displacements differentiate better than Basic DIC's (measured 363 vs 1445 at 21)
        assert value["extended", subset, "differentiate"] < value["basic", subset, "differentiate"]


@slow
@pytest.mark.skipif(not HAS_MATPLOTLIB, reason="dicpipe plot needs matplotlib (pip install 'dicpipe[plot]')")
def test_quick_run_draws_the_papers_figures(quick_run):
    work, _ = quick_run
    figures = work / "figures"
    for variant in ("basic", "extended", "extended-cubic"):
        for kind in ("e2e", "u", "v", "time"):
            assert (figures / f"{kind}-{variant}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for name in ("iterations-extended.png", "e2e-500.png", "strain-exx-extended-500.png", "strain-gxy-basic-500.png",
                 "e2e-basic-extended.png"):
        assert (figures / name).stat().st_size > 1000
    assert not (figures / "iterations-basic.png").exists()


@slow
def test_rerun_skips_finished_cases(quick_run):
    work, _ = quick_run
    log_before = (work / "cases.log").read_text()
    table_before = (work / "study.csv").read_text()
    assert len(log_before.splitlines()) == 6
    outcome = _run("--quick", "--work", str(work), "--no-figures")
    assert outcome.returncode == 0, outcome.stderr[-3000:]
    assert (work / "cases.log").read_text() == log_before  # no case ran again
    assert (work / "study.csv").read_text() == table_before


def test_unknown_option_is_one_sentence(tmp_path):
    outcome = _run("--fast", "--work", str(tmp_path / "w"))
    assert outcome.returncode == 2
    assert outcome.stderr.strip() == ("Error: unknown option --fast (use --quick, --work DIR, --variants LIST, "
                                     "--no-figures, --scheduler ADDRESS or --jobs N).")
    assert not (tmp_path / "w").exists()


def test_unknown_variant_is_one_sentence(tmp_path):
    outcome = _run("--quick", "--variants", "basic,fast", "--work", str(tmp_path / "w"))
    assert outcome.returncode == 2
    assert outcome.stderr.startswith("Error: --variants: fast is not a variant of this run (choose from: basic ")
    assert len(outcome.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "w").exists()
