"""Closed loops through the command line: simulate -> correlate -> strain -> score.

Small images (240 px), speckles 0.03 L (7 px), blur 1 px, read noise 200 grey
levels of 16 bits, Extended DIC with 21 px subsets every 8 px. Tolerances are the
measured errors (in the comments) with a margin of about 2.
"""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from dicpipe.cli.main import app

runner = CliRunner()


def run(args):
    result = runner.invoke(app, [str(a) for a in args])
    assert result.exit_code == 0, result.output
    return result


def closed_loop(tmp_path, field, params, seed, strain_methods=()):
    folder = tmp_path / field
    simulate = ["simulate", "-o", folder, "--size", "240", "--field", field, "--speckle-size", "0.03",
                "--speckle-spacing", "0.03", "--blur-sigma", "1", "--noise-sigma", "200", "--seed", str(seed), "-q"]
    for key, value in params.items():
        simulate += ["--param", f"{key}={value}"]
    run(simulate)
    run(["correlate", folder / "reference.tif", folder / "deformed.tif", "-o", folder / "r.npz",
         "--subset-size", "21", "--step", "8", "-q"])
    strain_args = []
    for method in strain_methods:
        path = folder / f"strain-{method}.npz"
        run(["strain", folder / "r.npz", "-o", path, "--method", method, "-q"])
        strain_args += ["--strain", path]
    res = run(["score", folder / "r.npz", "--truth", folder / "truth.json", *strain_args, "--json", "-q"])
    return json.loads(res.stdout), folder


def test_translation(tmp_path):
    report, folder = closed_loop(tmp_path, "translation", {"u": 0.37, "v": -0.21}, seed=1)
    assert report["truth"]["kind"] == "sidecar"
    assert report["n_scored"] > 600  # measured 729 of 900 (the edge rows have no room for a subset)
    d = report["displacement"]
    # measured: e2e mean 0.0049 px, u bias 0.0003 px, v bias 0.0001 px, u max 0.013 px
    assert d["e2e"]["mean"] < 0.012
    assert abs(d["u"]["bias"]) < 0.002 and abs(d["v"]["bias"]) < 0.002
    assert d["u"]["max"] < 0.04
    # the noise bound uses the sidecar's camera noise; measured std / predicted: 2.1 (u), 1.8 (v)
    assert report["noise"]["sigma"] == 200.0
    assert 0.8 < report["noise"]["ratio_u"] < 4.0
    # the score must see a wrong truth: 0.1 px off in u gives a 0.1 px bias
    res = run(["score", folder / "r.npz", "--truth", "translation:u=0.47,v=-0.21", "--json", "-q"])
    wrong = json.loads(res.stdout)["displacement"]["u"]["bias"]
    assert abs(wrong + 0.1) < 0.003


def test_affine_strain(tmp_path):
    params = {"exx": 0.004, "eyy": -0.002, "gxy": 0.003}
    report, _ = closed_loop(tmp_path, "affine", params, seed=2,
                            strain_methods=("window", "smooth-differentiate"))
    d = report["displacement"]
    # measured: e2e mean 0.0044 px
    assert d["e2e"]["mean"] < 0.012
    s = report["strain"]
    # measured mae (microstrain): gradients exx 540, eyy 459, gxy 687; window 190 / 167 / 266;
    # smooth-differentiate 131 / 114 / 180 (its default window is 3 points at step 8)
    assert s["gradients"]["exx"]["mae_microstrain"] < 1100
    assert s["window"]["exx"]["mae_microstrain"] < 400
    assert s["window"]["gxy"]["mae_microstrain"] < 550
    assert s["smooth-differentiate"]["eyy"]["mae_microstrain"] < 300
    for method in s:
        # no bias worth the name: measured |bias| <= 19 microstrain
        for comp in ("exx", "eyy", "gxy"):
            assert abs(s[method][comp]["bias_microstrain"]) < 60


def test_cantilever(tmp_path):
    report, _ = closed_loop(tmp_path, "cantilever", {}, seed=3, strain_methods=("window",))
    assert report["truth"]["params"]["magnification"] > 1
    d = report["displacement"]
    # measured: e2e mean 0.0045 px, v bias -0.0008 px, u max 0.012 px (largest displacement 2.4 px)
    assert d["e2e"]["mean"] < 0.012
    assert abs(d["v"]["bias"]) < 0.005
    # measured mae: window exx 170, gxy 265 microstrain
    assert report["strain"]["window"]["exx"]["mae_microstrain"] < 400
    assert report["strain"]["window"]["gxy"]["mae_microstrain"] < 600


@pytest.mark.parametrize("method", ["differentiate", "gradients-smoothed"])
def test_every_strain_method_runs_on_a_real_result(tmp_path, method):
    report, _ = closed_loop(tmp_path, "affine", {"exx": 0.004}, seed=4, strain_methods=(method,))
    assert report["strain"][method]["exx"]["mae"] is not None


def test_paper_500_targets_through_the_command_line(tmp_path):
    """Issue #3's targets on the paper's own images (preset paper-500, no blur, subset 41).

    Measured (benchmarks/bench_correlate.py --section paper, speckle seed 0, step 10):
    Extended DIC mean e2e 0.0057 px without a prefilter, 0.0032 with --prefilter-sigma 1 and the
    affine subset, 0.00243 with the defaults (--prefilter-sigma auto finds the images aliased and
    applies 1 px; --shape-function auto subtracts the affine model error at 1275 of 2025 points;
    issue 15's target 0.0025), 0.0020 with --prefilter-sigma 1 --curvature-correction (target 0.003);
    Basic DIC 0.034, 0.0175 with --prefilter-sigma 1 (target 0.03).
    """
    run(["simulate", "-o", tmp_path, "--preset", "paper-500", "--seed", "0", "-q"])
    cases = {
        "extended-defaults": [],
        "extended-unfiltered": ["--prefilter-sigma", "0"],
        "extended-recipe": ["--prefilter-sigma", "1", "--curvature-correction"],
        "basic-prefilter": ["--method", "basic", "--prefilter-sigma", "1"],
    }
    means = {}
    for name, extra in cases.items():
        result = tmp_path / f"{name}.npz"
        run(["correlate", tmp_path / "reference.tif", tmp_path / "deformed.tif", "-o", result,
             "--subset-size", "41", "--step", "10", "-q", *extra])
        report = json.loads(run(["score", result, "--truth", tmp_path / "truth.json", "--json", "-q"]).stdout)
        assert report["n_scored"] > 2000  # measured 2025-2052 of 2500 (the rest is background)
        means[name] = report["displacement"]["e2e"]["mean"]
    assert 0.004 < means["extended-unfiltered"] < 0.007
    assert 0.0020 < means["extended-defaults"] < 0.0025
    assert means["extended-recipe"] < 0.0024
    assert means["basic-prefilter"] < 0.021
