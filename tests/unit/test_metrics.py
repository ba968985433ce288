"""Score metrics equal hand-computed values on small constructed fields."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from dicpipe.errors import OutputError, ParameterError, SidecarError
from dicpipe.fields import DisplacementField, Status, StrainField
from dicpipe.score.metrics import end_to_end_statistics, error_statistics, status_counts
from dicpipe.score.report import score_field
from dicpipe.score.table import TABLE_COLUMNS, append_row, check_table, flatten_report
from dicpipe.score.truth import affine_truth
from dicpipe.strain import compute_strain


def test_error_statistics_by_hand():
    errors = np.array([0.1, -0.2, 0.3, 0.0, np.nan])
    stats = error_statistics(errors)
    finite = [0.1, -0.2, 0.3, 0.0]
    mean = sum(finite) / 4  # 0.05
    np.testing.assert_allclose(stats["bias"], 0.05, rtol=0, atol=1e-15)
    np.testing.assert_allclose(stats["mae"], 0.6 / 4, rtol=0, atol=1e-15)
    np.testing.assert_allclose(stats["std"], math.sqrt(sum((e - mean) ** 2 for e in finite) / 4), rtol=0, atol=1e-15)
    np.testing.assert_allclose(stats["rms"], math.sqrt((0.01 + 0.04 + 0.09) / 4), rtol=0, atol=1e-15)
    np.testing.assert_allclose(stats["max"], 0.3, rtol=0, atol=1e-15)
    # |e| sorted 0, 0.1, 0.2, 0.3: 95th percentile at rank 2.85 -> 0.2 + 0.85 * 0.1
    np.testing.assert_allclose(stats["p95"], 0.285, rtol=0, atol=1e-15)
    assert error_statistics(np.array([np.nan]))["mae"] is None


def test_end_to_end_by_hand():
    stats = end_to_end_statistics(np.array([0.3, 0.0, np.nan]), np.array([0.4, -0.1, 0.2]))
    # points: (0.3, 0.4) -> 0.5, (0, -0.1) -> 0.1; the NaN point is left out
    np.testing.assert_allclose(stats["mean"], 0.3, rtol=0, atol=1e-15)
    np.testing.assert_allclose(stats["std"], 0.2, rtol=0, atol=1e-15)
    np.testing.assert_allclose(stats["rms"], math.sqrt((0.25 + 0.01) / 2), rtol=0, atol=1e-15)
    np.testing.assert_allclose(stats["max"], 0.5, rtol=0, atol=1e-15)


def _field(u, v, valid, status=None, x=None, y=None, gradients=None, meta=None):
    shape = np.shape(u)
    if x is None:
        y, x = np.mgrid[0:shape[0], 0:shape[1]].astype(float) * 10.0
    return DisplacementField(
        x=np.asarray(x, float), y=np.asarray(y, float), u=np.asarray(u, float), v=np.asarray(v, float),
        valid=np.asarray(valid, bool),
        status=np.asarray(status if status is not None else np.where(valid, 0, 4), np.int8),
        zncc=np.ones(shape), iterations=np.full(shape, 4, np.int16), gradients=gradients, meta=meta or {})


def test_score_field_counts_and_values_with_invalid_and_nan_points():
    # truth: constant shift (0.5, 0.25)
    u = np.array([[0.6, 0.4, np.nan], [0.5, 9.0, np.nan]])
    v = np.array([[0.25, 0.35, np.nan], [0.15, 9.0, 0.2]])
    valid = np.array([[True, True, False], [True, False, True]])  # (1, 2) is valid but has u = NaN
    status = np.array([[0, 0, Status.NOT_CONVERGED], [0, Status.LOW_CORRELATION, 0]])
    field = _field(u, v, valid, status, meta={"timings": {"total": 0.6, "per_point": 0.15}})
    report = score_field(field, affine_truth(u0=0.5, v0=0.25))
    assert report["schema"] == "dicpipe.score/1"
    assert (report["n_points"], report["n_valid"], report["n_scored"], report["n_invalid"],
            report["n_excluded"]) == (6, 4, 3, 2, 1)
    assert report["invalid_by_status"] == {"LOW_CORRELATION": 1, "NOT_CONVERGED": 1}
    assert report["excluded"] == {"valid_but_nan_displacement": 1}
    # scored errors: eu = (0.1, -0.1, 0.0), ev = (0.0, 0.1, -0.1)
    du = report["displacement"]["u"]
    np.testing.assert_allclose([du["bias"], du["mae"], du["max"]], [0.0, 0.2 / 3, 0.1], rtol=0, atol=1e-15)
    np.testing.assert_allclose(du["std"], math.sqrt(0.02 / 3), rtol=0, atol=1e-15)
    e2e = report["displacement"]["e2e"]
    expected = np.array([0.1, math.hypot(0.1, 0.1), 0.1])
    np.testing.assert_allclose(e2e["mean"], expected.mean(), rtol=0, atol=1e-15)
    np.testing.assert_allclose(e2e["std"], expected.std(), rtol=0, atol=1e-15)
    np.testing.assert_allclose(report["cost"]["seconds_per_point"], 0.1, rtol=0, atol=1e-15)  # 0.6 s / 6 points
    np.testing.assert_allclose(report["cost"]["seconds_per_subset"], 0.15, rtol=0, atol=0)
    np.testing.assert_allclose(report["cost"]["mean_iterations"], 4.0, rtol=0, atol=0)


def test_truth_is_evaluated_at_the_exact_non_integer_points():
    # u = 0.01 x: a point at x = 10.37 must be compared with 0.1037, not with u(10) = 0.1
    x = np.array([[10.37, 20.81]])
    y = np.array([[5.5, 7.25]])
    truth = affine_truth(dudx=0.01, dvdy=-0.02)
    field = _field(0.01 * x, -0.02 * y, np.ones((1, 2), bool), x=x, y=y)
    report = score_field(field, truth)
    assert report["displacement"]["e2e"]["max"] < 1e-15
    shifted = _field(0.01 * np.rint(x), -0.02 * np.rint(y), np.ones((1, 2), bool), x=x, y=y)
    report = score_field(shifted, truth)
    np.testing.assert_allclose(report["displacement"]["u"]["mae"], 0.01 * (0.37 + 0.19) / 2, rtol=0, atol=1e-15)


def test_strain_scores_in_strain_and_microstrain():
    y, x = np.mgrid[0:3, 0:3].astype(float) * 10
    exx = np.full((3, 3), 0.011)  # true 0.01: error 1000 microstrain
    strain = StrainField(x=x, y=y, exx=exx, eyy=np.full((3, 3), -0.02), gxy=np.full((3, 3), 0.0005),
                         valid=np.ones((3, 3), bool), meta={"method": "window", "window": 3})
    strain.valid[0, 0] = False
    field = _field(0.01 * x, -0.02 * y, np.ones((3, 3), bool))
    report = score_field(field, affine_truth(dudx=0.01, dvdy=-0.02), strains=[strain])
    entry = report["strain"]["window"]
    np.testing.assert_allclose(entry["exx"]["mae"], 0.001, rtol=0, atol=1e-15)
    np.testing.assert_allclose(entry["exx"]["mae_microstrain"], 1000.0, rtol=0, atol=1e-9)
    np.testing.assert_allclose(entry["eyy"]["mae"], 0.0, rtol=0, atol=1e-15)
    np.testing.assert_allclose(entry["gxy"]["bias"], 0.0005, rtol=0, atol=1e-15)
    assert entry["n_scored"] == 8


def test_result_gradients_are_scored_as_strain_gradients():
    y, x = np.mgrid[0:3, 0:4].astype(float) * 10
    grads = {"dudx": np.full(x.shape, 0.0101), "dudy": np.zeros(x.shape), "dvdx": np.zeros(x.shape),
             "dvdy": np.zeros(x.shape)}
    field = _field(0.01 * x, 0 * y, np.ones(x.shape, bool), gradients=grads)
    report = score_field(field, affine_truth(dudx=0.01))
    np.testing.assert_allclose(report["strain"]["gradients"]["exx"]["mae_microstrain"], 100.0, rtol=0, atol=1e-6)


def test_image_size_mismatch_is_an_error():
    truth = affine_truth()
    truth.image_size = (256, 256)
    field = _field(np.zeros((2, 2)), np.zeros((2, 2)), np.ones((2, 2), bool), meta={"image_width": 300,
                                                                                    "image_height": 256})
    with pytest.raises(SidecarError, match="300 x 256"):
        score_field(field, truth)


def test_truth_that_does_not_cover_the_points_is_an_error():
    truth = affine_truth()
    truth.coverage = (-0.5, 99.5, -0.5, 99.5)
    field = _field(np.zeros((2, 2)), np.zeros((2, 2)), np.ones((2, 2), bool), x=[[10, 120], [10, 120]],
                   y=[[5, 5], [50, 50]])
    with pytest.raises(SidecarError, match="does not cover the points"):
        score_field(field, truth)


def test_append_writes_the_header_once_and_refuses_another_header(tmp_path):
    field = _field(np.full((2, 2), 0.1), np.zeros((2, 2)), np.ones((2, 2), bool), meta={"subset_size": 21})
    row = flatten_report(score_field(field, affine_truth()))
    table = tmp_path / "runs.csv"
    append_row(table, row)
    append_row(table, row)
    lines = table.read_text().splitlines()
    assert len(lines) == 3 and lines[0] == ",".join(TABLE_COLUMNS)
    rows = list(csv.DictReader(open(table, newline="", encoding="utf-8")))
    np.testing.assert_allclose([float(r["displacement.u.mae"]) for r in rows], [0.1, 0.1], rtol=0, atol=1e-15)
    with pytest.raises(OutputError, match="does not have"):
        append_row(table, {"other": 1})


def test_a_table_of_an_older_header_is_one_sentence_and_left_alone(tmp_path):
    field = _field(np.full((2, 2), 0.1), np.zeros((2, 2)), np.ones((2, 2), bool), meta={"subset_size": 21})
    row = flatten_report(score_field(field, affine_truth()))
    table = tmp_path / "old.csv"
    old = "image_width,image_height,subset_size\n100,100,21\n"
    table.write_text(old)
    for call in (lambda: check_table(table), lambda: append_row(table, row)):
        with pytest.raises(OutputError, match=r"old.csv does not have the columns .* lacks label"):
            call()
    assert table.read_text() == old


def test_one_table_holds_basic_and_extended_rows_with_labels(tmp_path):
    """Round trip of a mixed table: same columns for any method and strain files; empty where absent."""
    rng = np.random.default_rng(3)
    y, x = np.mgrid[10:60:5, 10:60:5].astype(float)
    valid = np.ones(x.shape, bool)
    u = 0.01 * x + rng.normal(0, 1e-3, x.shape)  # the affine truth: u = 0.01 x
    v = np.zeros(x.shape)
    basic = _field(u, v, valid, x=x, y=y, meta={"method": "basic", "subset_size": 21})
    grads = {k: np.full(x.shape, 0.01 if k == "dudx" else 0.0) for k in ("dudx", "dudy", "dvdx", "dvdy")}
    extended = _field(u, v, valid, x=x, y=y, meta={"method": "extended", "subset_size": 21})
    extended.gradients = grads
    truth = affine_truth(dudx=0.01)
    strain = compute_strain(basic, method="smooth-differentiate", window=5)
    table = tmp_path / "mixed.csv"
    rows = [flatten_report(score_field(basic, truth, strains=[strain]), label="basic, 5x5 smoothing"),
            flatten_report(score_field(extended, truth), label='extended "raw"'),
            flatten_report(score_field(basic, truth))]
    for row in rows:
        assert list(row) == list(TABLE_COLUMNS)
        append_row(table, row)
    read = list(csv.DictReader(open(table, newline="", encoding="utf-8")))
    assert [r["label"] for r in read] == ["basic, 5x5 smoothing", 'extended "raw"', ""]
    assert [r["method"] for r in read] == ["basic", "extended", "basic"]
    # strain cells only where that method was scored
    assert read[0]["strain.smooth-differentiate.window"] == "5" and read[0]["strain.gradients.exx.mae"] == ""
    assert read[1]["strain.gradients.exx.mae"] != "" and read[1]["strain.smooth-differentiate.exx.mae"] == ""
    assert all(read[2][c] == "" for c in TABLE_COLUMNS if c.startswith("strain."))
    # the exact gradients equal the truth's: zero error (measured 0 to the last bit)
    np.testing.assert_allclose(float(read[1]["strain.gradients.exx.mae"]), 0.0, rtol=0, atol=1e-15)
    for written, back in zip(rows, read):
        for column in ("displacement.u.mae", "e2e_mean", "n_scored"):
            np.testing.assert_allclose(float(back[column]), written[column], rtol=0, atol=0)


def test_a_label_with_a_line_break_or_two_strains_of_one_method_cannot_be_a_row():
    field = _field(np.full((4, 4), 0.1), np.zeros((4, 4)), np.ones((4, 4), bool), meta={"subset_size": 21})
    report = score_field(field, affine_truth())
    with pytest.raises(ParameterError, match="one line"):
        flatten_report(report, label="a\nb")
    report["strain"]["window-w5"] = report["strain"].get("window", {})
    with pytest.raises(ParameterError, match="'window-w5' has no column"):
        flatten_report(report)


def test_status_counts_names_codes():
    counts = status_counts(np.array([0, 4, 4, 7, 99]))
    assert counts == {"OK": 1, "LOW_CORRELATION": 2, "NOT_CONVERGED": 1, "code_99": 1}


def _append_many(args):
    path, row, count = args
    for _ in range(count):
        append_row(path, row)


def test_parallel_appends_write_one_header_and_whole_rows(tmp_path):
    import multiprocessing

    rows = []
    for k, method in enumerate(("basic", "extended", "basic", "extended")):
        grads = ({g: np.zeros((2, 2)) for g in ("dudx", "dudy", "dvdx", "dvdy")} if method == "extended" else None)
        field = _field(np.full((2, 2), 0.1), np.zeros((2, 2)), np.ones((2, 2), bool), gradients=grads,
                       meta={"subset_size": 21, "method": method})
        rows.append(flatten_report(score_field(field, affine_truth()), label=f"process {k}, {method}"))
    table = tmp_path / "runs.csv"
    with multiprocessing.get_context("fork").Pool(4) as pool:
        pool.map(_append_many, [(table, row, 25) for row in rows])
    lines = table.read_text().splitlines()
    assert len(lines) == 101
    assert sum(line == ",".join(TABLE_COLUMNS) for line in lines) == 1
    # every row whole: four distinct rows (Basic and Extended DIC, quoted labels), 25 times each
    read = list(csv.DictReader(open(table, newline="", encoding="utf-8")))
    assert sorted({r["label"] for r in read}) == [f"process {k}, {m}" for k, m in
                                                  enumerate(("basic", "extended", "basic", "extended"))]
    assert all(sum(r["label"] == row["label"] for r in read) == 25 for row in rows)
    assert len(set(lines[1:])) == 4


def test_an_append_that_waited_while_another_run_removed_the_new_table_opens_it_again(tmp_path, monkeypatch):
    """Run B waits for the lock of a table that run A created; A's first row fails and A removes the
    table. B must not write its row into the removed file (lost), but into the table at the path."""
    import dicpipe.score.table as table_module

    if table_module.fcntl is None:
        pytest.skip("no fcntl locks here")
    field = _field(np.full((2, 2), 0.1), np.zeros((2, 2)), np.ones((2, 2), bool), meta={"subset_size": 21})
    row = flatten_report(score_field(field, affine_truth()), label="run B")
    table = tmp_path / "runs.csv"
    real_flock = table_module.fcntl.flock
    removals = []

    class RemovedWhileWaiting:
        LOCK_EX, LOCK_UN = real_flock.__self__.LOCK_EX, real_flock.__self__.LOCK_UN

        @staticmethod
        def flock(fd, operation):
            if operation == RemovedWhileWaiting.LOCK_EX and not removals:
                table.unlink()  # run A, failing its first row, removes the table it created
                removals.append(fd)
            real_flock(fd, operation)

    monkeypatch.setattr(table_module, "fcntl", RemovedWhileWaiting)
    append_row(table, row)
    assert removals and table.is_file()
    read = list(csv.DictReader(open(table, newline="", encoding="utf-8")))
    assert [r["label"] for r in read] == ["run B"]
