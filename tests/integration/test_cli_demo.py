"""`dicpipe demo`: the newcomer's first command runs the whole pipeline."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from dicpipe.cli.main import app
from tests.conftest import SAMPLE_DATA

runner = CliRunner()


def test_demo_on_sample_data_writes_every_stage_and_a_summary(tmp_path):
    outcome = runner.invoke(app, ["demo", "--input", str(SAMPLE_DATA), "--output", str(tmp_path), "--quiet"])
    assert outcome.exit_code == 0, outcome.output
    for name in ("result.npz", "strain.npz", "report.json"):
        assert (tmp_path / name).is_file()
    assert any((tmp_path / "maps").glob("*.png"))
    report = json.loads((tmp_path / "report.json").read_text())
    # Measured on sample_data (256 px cantilever, continuous blur 0.8, subset 31, step 4): mean e2e 0.0013 px
    # (0.0030 px before --shape-function auto subtracted the affine model error where significant, 36838c5).
    assert report["displacement"]["e2e"]["mean"] < 0.002
    assert "demo done" in outcome.stdout and "mean end-to-end error" in outcome.stdout


def test_demo_without_arguments_simulates_its_own_pair(tmp_path):
    outcome = runner.invoke(app, ["demo", "--output", str(tmp_path), "--quiet"])
    assert outcome.exit_code == 0, outcome.output
    assert (tmp_path / "reference.tif").is_file() and (tmp_path / "truth.json").is_file()
    # The demo simulates exactly the sample_data pair: same bytes.
    assert (tmp_path / "reference.tif").read_bytes() == (SAMPLE_DATA / "reference.tif").read_bytes()


def test_demo_refuses_a_folder_without_a_pair(tmp_path):
    outcome = runner.invoke(app, ["demo", "--input", str(tmp_path), "--output", str(tmp_path / "out")])
    assert outcome.exit_code == 2
    assert "holds no pair: it needs reference.tif, deformed.tif, truth.json" in outcome.output
    assert "Traceback" not in outcome.output
    (tmp_path / "reference.tif").write_bytes(b"")
    outcome = runner.invoke(app, ["demo", "--input", str(tmp_path), "--output", str(tmp_path / "out")])
    assert outcome.exit_code == 2 and "lacks deformed.tif and truth.json of its pair" in outcome.output
    assert not (tmp_path / "out" / "result.npz").exists()


def test_demo_without_output_keeps_nothing_and_is_silent_with_quiet(tmp_path, monkeypatch):
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # where the demo's temporary folder goes
    outcome = runner.invoke(app, ["demo", "--input", str(SAMPLE_DATA), "--quiet"])
    assert outcome.exit_code == 0, outcome.output
    assert outcome.stderr == ""
    assert outcome.stdout.count("\n") == 1 and "files not kept (give -o DIR to keep them)" in outcome.stdout
    assert list(tmp_path.iterdir()) == []
