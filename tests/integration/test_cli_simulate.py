"""``dicpipe simulate`` through typer's CliRunner: outputs, messages, bad input."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from typer.testing import CliRunner

from dicpipe.cli.main import app

runner = CliRunner()
SMALL = ["--size", "64x48", "--speckle-size", "0.06", "--speckle-spacing", "0.06"]


def _run(*args):
    return runner.invoke(app, ["simulate", *args])


def test_writes_pair_sidecar_and_dense_truth(tmp_path):
    out = tmp_path / "pair"
    result = _run("-o", str(out), *SMALL, "--field", "expression", "--param", "u=0.5*sin(2*pi*x/32)",
                  "--param", "v=1e-3*y", "--dense-truth", "--bit-depth", "8", "--seed", "3")
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in out.iterdir()) == ["deformed.tif", "reference.tif", "truth.json", "truth.npz"]
    assert str(out / "truth.json") in result.stdout
    sidecar = json.loads((out / "truth.json").read_text())
    assert sidecar["field"]["params"] == {"u": "0.5*sin(2*pi*x/32)", "v": "1e-3*y"}
    assert sidecar["image"] == {"width": 64, "height": 48, "bit_depth": 8} and sidecar["seed"] == 3
    truth = np.load(out / "truth.npz")
    x = np.arange(64.0)
    np.testing.assert_allclose(truth["u"][5], 0.5 * np.sin(2 * np.pi * x / 32), rtol=0, atol=1e-15)
    np.testing.assert_allclose(truth["dudx"][5], 0.5 * 2 * np.pi / 32 * np.cos(2 * np.pi * x / 32), rtol=0,
                               atol=1e-15)
    assert truth["v"].shape == (48, 64)


def test_prints_ss_min_on_stderr_and_paths_on_stdout(tmp_path):
    result = _run("-o", str(tmp_path / "p"), "--preset", "paper-500", "--size", "100")
    assert result.exit_code == 0, result.output
    # 100 px, r_a = r_d = 0.01: ss_min = 100 (0.02 - 0.01) = 1 px.
    assert "ss_min = 1 px" in result.stderr
    assert "ss_min =" not in result.stdout
    assert result.stdout.strip().splitlines()[0].endswith("reference.tif")


def test_help_lists_every_field_key():
    result = runner.invoke(app, ["simulate", "--help"])
    assert result.exit_code == 0
    for key in ("max_displacement", "px_per_mm", "amplitude", "rotation", "paper-2000"):
        assert key in result.stdout


@pytest.mark.parametrize(("args", "message"), [
    (["--size", "0"], "--size must be W or WxH"),
    (["--size", "-5"], "--size must be W or WxH"),
    (["--size", "64x0"], "--size must be W or WxH"),
    (["--size", "256", "--speckle-size", "0.2", "--speckle-spacing", "0.05"], "more than 2 times"),
    (["--size", "256", "--field", "twist"], "Unknown field 'twist'"),
    (["--size", "256", "--param", "w=1"], "Unknown key 'w' for field 'translation'"),
    (["--size", "256", "--param", "u"], "--param must be KEY=VALUE"),
    (["--size", "256", "--field", "expression", "--param", "u=__import__('os')"], "is not allowed"),
    (["--size", "256", "--preset", "paper-9"], "Unknown preset"),
    (["--size", "256", "--bit-depth", "12"], "--bit-depth must be 8 or 16"),
])
def test_bad_input_one_sentence_no_traceback_no_files(tmp_path, args, message):
    out = tmp_path / "out"
    result = _run("-o", str(out), *args)
    assert result.exit_code == 2
    assert result.stderr.startswith("Error: ") and message in result.stderr
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.output
    assert not out.exists()


def test_existing_outputs_need_overwrite(tmp_path):
    assert _run("-o", str(tmp_path), *SMALL, "--quiet").exit_code == 0
    before = (tmp_path / "reference.tif").read_bytes()
    result = _run("-o", str(tmp_path), *SMALL, "--seed", "9")
    assert result.exit_code == 2 and "--overwrite" in result.stderr
    assert (tmp_path / "reference.tif").read_bytes() == before
    assert _run("-o", str(tmp_path), *SMALL, "--seed", "9", "--overwrite", "--quiet").exit_code == 0
    assert (tmp_path / "reference.tif").read_bytes() != before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


@pytest.mark.skipif(os.geteuid() == 0, reason="root can write into read-only folders")
def test_unwritable_output_folder(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        result = _run("-o", str(locked), *SMALL)
        assert result.exit_code == 2 and "not writable" in result.stderr
        assert list(locked.iterdir()) == []
    finally:
        locked.chmod(0o700)


def test_output_folder_that_cannot_be_created(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    result = _run("-o", str(blocker / "sub"), *SMALL)
    assert result.exit_code == 2 and result.stderr.startswith("Error: Cannot create output folder")
    assert "Traceback" not in result.output


def test_output_folder_reported_not_writable(tmp_path, monkeypatch):
    # Root may write anywhere; simulate the permission check failing instead.
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda path, mode, **kw: False if mode & os.W_OK else real_access(path, mode))
    result = _run("-o", str(tmp_path), *SMALL)
    assert result.exit_code == 2 and "is not writable" in result.stderr
    assert list(tmp_path.iterdir()) == []


def test_blur_method_option_reaches_the_sidecar_and_bad_values_are_refused(tmp_path):
    result = _run("-o", str(tmp_path / "c"), *SMALL, "--blur-sigma", "0.9", "--quiet")
    assert result.exit_code == 0, result.output
    camera = json.loads((tmp_path / "c" / "truth.json").read_text())["camera"]
    assert camera["blur_method"] == "continuous" and camera["blur_oversample"] == 8
    result = _run("-o", str(tmp_path / "d"), *SMALL, "--blur-sigma", "0.9", "--blur-method", "discrete",
                  "--quiet")
    assert result.exit_code == 0, result.output
    camera = json.loads((tmp_path / "d" / "truth.json").read_text())["camera"]
    assert camera["blur_method"] == "discrete" and camera["blur_oversample"] == 0
    result = _run("-o", str(tmp_path / "e"), *SMALL, "--blur-sigma", "0.9", "--blur-method", "fft")
    assert result.exit_code == 2 and "--blur-method must be continuous or discrete" in result.output
    assert "Traceback" not in result.output and not (tmp_path / "e").exists()
