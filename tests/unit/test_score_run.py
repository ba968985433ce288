"""run_score: one score run from files, the same report as score_field, outputs checked before any work."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from dicpipe.errors import OutputError, ParameterError
from dicpipe.fields import DisplacementField
from dicpipe.io.fieldfiles import load_result, save_result
from dicpipe.score import ScoreRun, run_score
from dicpipe.score.report import report_to_json, score_field
from dicpipe.score.table import TABLE_COLUMNS
from dicpipe.score.truth import read_truth


@pytest.fixture
def result_file(tmp_path):
    """A 6 x 8 grid measuring u = 0.5 + a known error, v = 0.25; two points invalid."""
    y, x = np.mgrid[0:6, 0:8].astype(float) * 10.0 + 20.0
    error = 0.01 * np.sin(x / 7.0)
    valid = np.ones(x.shape, bool)
    valid[0, :2] = False
    field = DisplacementField(x=x, y=y, u=0.5 + error, v=np.full(x.shape, 0.25), valid=valid,
                              status=np.where(valid, 0, 4).astype(np.int8), zncc=np.ones(x.shape),
                              iterations=np.full(x.shape, 3, np.int16),
                              meta={"subset_size": 21, "step": 10, "image_width": 120, "image_height": 100})
    path = tmp_path / "result.npz"
    save_result(path, field)
    return path


def test_run_score_writes_the_report_of_score_field_and_a_table_row(result_file, tmp_path):
    truth = "translation:u=0.5,v=0.25"
    run = run_score(result_file, truth, output=tmp_path / "report.json", append=tmp_path / "runs.csv", label="a")
    assert isinstance(run, ScoreRun)
    assert run.written == [str(tmp_path / "report.json"), f"a row in {tmp_path / 'runs.csv'}"]
    assert (tmp_path / "report.json").read_text(encoding="utf-8") == run.text
    # the same numbers as score_field on the loaded field
    field = load_result(result_file)
    expected = score_field(field, read_truth(truth, result_meta=field.meta))
    report = json.loads(run.text)
    assert report["displacement"] == json.loads(report_to_json(expected))["displacement"]
    assert report["n_scored"] == 46 and report["n_invalid"] == 2
    assert report["inputs"]["result"]["path"] == str(result_file)
    rows = list(csv.reader((tmp_path / "runs.csv").open()))
    assert rows[0] == list(TABLE_COLUMNS) and len(rows) == 2
    assert rows[1][TABLE_COLUMNS.index("label")] == "a"


def test_run_score_without_truth_gives_the_statistics_and_maps(result_file, tmp_path):
    run = run_score(result_file, "none", maps=tmp_path / "maps")
    assert run.report["truth"] is None and run.report["n_valid"] == 46
    assert sorted(p.name for p in (tmp_path / "maps").iterdir()) == ["u.png", "v.png"]
    assert run.written == [f"2 maps in {tmp_path / 'maps'}"]


def test_run_score_refuses_bad_requests_before_writing_anything(result_file, tmp_path):
    with pytest.raises(ParameterError, match="--label tags a row"):
        run_score(result_file, "none", label="x", output=tmp_path / "r.json")
    with pytest.raises(ParameterError, match="need a truth"):
        run_score(result_file, "none", append=tmp_path / "runs.csv")
    (tmp_path / "report.json").write_text("old")
    with pytest.raises(OutputError):
        run_score(result_file, "translation:u=0,v=0", output=tmp_path / "report.json", maps=tmp_path / "maps")
    assert (tmp_path / "report.json").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.json", "result.npz"]
