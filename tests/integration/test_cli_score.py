"""dicpipe strain / score / plot on files: outputs, and bad input as one sentence (CliRunner)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from dicpipe.cli.main import app
from dicpipe.errors import ParameterError
from dicpipe.fields import DisplacementField
from dicpipe.io.fieldfiles import load_strain, save_result

runner = CliRunner()


def make_result(tmp_path, *, shift=(0.5, 0.25), image_shape=(120, 160), name="r.npz", seed=0):
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[20:100:10, 20:140:10].astype(float)
    x = x + 0.3  # non-integer point positions
    valid = np.ones(x.shape, bool)
    valid[2, 3] = False
    u = np.where(valid, shift[0] + rng.normal(0, 0.01, x.shape), np.nan)
    v = np.where(valid, shift[1] + rng.normal(0, 0.01, x.shape), np.nan)
    grads = {k: np.where(valid, rng.normal(0, 1e-4, x.shape), np.nan) for k in ("dudx", "dudy", "dvdx", "dvdy")}
    field = DisplacementField(
        x=x, y=y, u=u, v=v, valid=valid, status=np.where(valid, 0, 7).astype(np.int8), zncc=np.ones(x.shape),
        iterations=np.full(x.shape, 4, np.int16), gradients=grads,
        meta={"method": "extended", "options": {"subset_size": 21, "step": 10, "interpolation": "bspline3"},
              "image_shape": list(image_shape), "timings": {"total": 0.5, "per_point": 0.006},
              "inputs": {"reference": {"path": "ref.tif"}, "deformed": {"path": "def_005.tif"}}})
    path = tmp_path / name
    save_result(path, field)
    return path


def invoke(args):
    result = runner.invoke(app, [str(a) for a in args])
    return result


def assert_user_error(result, *fragments):
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("Error: "), result.output
    for fragment in fragments:
        assert fragment in result.output


def test_score_writes_report_json_table_and_maps(tmp_path):
    result = make_result(tmp_path)
    strain = tmp_path / "s.npz"
    assert invoke(["strain", result, "-o", strain, "--method", "window", "--window", "3", "-q"]).exit_code == 0
    assert load_strain(strain).meta["method"] == "window"
    report_path = tmp_path / "report.json"
    res = invoke(["score", result, "--truth", "translation:u=0.5,v=0.25", "-o", report_path, "--strain", strain,
                  "--append", tmp_path / "runs.csv", "--maps", tmp_path / "maps", "--json"])
    assert res.exit_code == 0, res.output
    report = json.loads(report_path.read_text())
    assert report["schema"] == "dicpipe.score/1"
    for key in ("bias", "mae", "std", "rms", "max", "p95"):
        assert report["displacement"]["u"][key] is not None
    # noise std 0.01 px per component; measured mae 0.0077 / 0.0082 px (96 points)
    assert report["displacement"]["u"]["mae"] < 0.012
    assert report["n_points"] == 96 and report["n_valid"] == 95
    assert report["invalid_by_status"] == {"NOT_CONVERGED": 1}
    assert set(report["strain"]) == {"gradients", "window"}
    assert report["strain"]["window"]["exx"]["mae"] is not None
    assert report["cost"]["seconds_per_subset"] == 0.006
    assert report["run"]["image_width"] == 160 and report["run"]["subset_size"] == 21
    # --json prints the same report on stdout (the table and notes go to stderr)
    assert '"schema": "dicpipe.score/1"' in res.stdout
    pngs = sorted(p.name for p in (tmp_path / "maps").glob("*.png"))
    assert {"u.png", "v.png", "error_u.png", "error_v.png", "error_e2e.png",
            "strain_window_exx.png", "strain_error_window_gxy.png"} <= set(pngs)
    lines = (tmp_path / "runs.csv").read_text().splitlines()
    assert len(lines) == 2 and "displacement.e2e.mean" in lines[0]


def test_score_with_a_per_file_table(tmp_path):
    result = make_result(tmp_path, shift=(0.5, 0.5))
    table = tmp_path / "gt.csv"
    table.write_text("file,role,u_px,v_px\nref.tif,reference,0,0\ndef_005.tif,deformed,0.5,0.5\n")
    res = invoke(["score", result, "--truth", f"table:{table}", "--json", "-q"])
    assert res.exit_code == 0, res.output
    report = json.loads(res.stdout)
    assert abs(report["displacement"]["u"]["bias"]) < 0.005  # zero-mean noise of 0.01 px, 95 points


def test_plot_from_an_appended_table(tmp_path):
    pytest.importorskip("matplotlib")
    table = tmp_path / "runs.csv"
    for k, (subset, size) in enumerate([(11, 120), (21, 120), (11, 160), (21, 160)]):
        result = make_result(tmp_path, image_shape=(size, size), name=f"r{k}.npz", seed=k)
        res = invoke(["score", result, "--truth", "translation:u=0.5,v=0.25", "--append", table, "-q"])
        assert res.exit_code == 0, res.output
    res = invoke(["plot", table, "-o", tmp_path / "fig.png", "--x", "n_valid", "--y", "e2e_mean",
                  "--yerr", "e2e_std", "--by", "image_width", "--title", "test"])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "fig.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert_user_error(invoke(["plot", table, "-o", tmp_path / "f2.png", "--y", "nope"]), "nope")
    assert_user_error(invoke(["plot", table, "-o", tmp_path / "f.gif"]), ".gif")


def _basic_result(tmp_path, name, seed):
    """A Basic DIC result (no gradients) on the points of make_result."""
    from dicpipe.io.fieldfiles import load_result

    path = make_result(tmp_path, name=name, seed=seed)
    field = load_result(path)
    field.gradients = None
    field.meta["method"] = "basic"
    save_result(path, field)
    return path


def test_one_table_mixes_methods_strain_files_and_labels(tmp_path):
    import csv

    table = tmp_path / "batch.csv"
    extended = make_result(tmp_path, name="e.npz")
    basic = _basic_result(tmp_path, "b.npz", 1)
    strain = tmp_path / "b-diff.npz"
    assert invoke(["strain", basic, "-o", strain, "--method", "differentiate", "-q"]).exit_code == 0
    for result, extra, label in ((extended, [], "extended, defaults"), (basic, ["--strain", strain], "basic"),
                                 (basic, [], None)):
        res = invoke(["score", result, "--truth", "translation:u=0.5,v=0.25", "--append", table, "-q", *extra]
                     + (["--label", label] if label else []))
        assert res.exit_code == 0, res.output
    rows = list(csv.DictReader(open(table, newline="", encoding="utf-8")))
    assert [(r["label"], r["method"]) for r in rows] == [("extended, defaults", "extended"), ("basic", "basic"),
                                                         ("", "basic")]
    assert rows[0]["strain.gradients.exx.mae"] != "" and rows[1]["strain.gradients.exx.mae"] == ""
    assert rows[1]["strain.differentiate.exx.mae"] != "" and rows[0]["strain.differentiate.exx.mae"] == ""
    # --label without --append, and a table of another header: one sentence, nothing written
    assert_user_error(invoke(["score", basic, "--truth", "translation:u=0.5,v=0.25", "--label", "x"]), "--append")
    old = tmp_path / "old.csv"
    old.write_text("image_width,e2e_mean\n100,0.1\n")
    res = invoke(["score", basic, "--truth", "translation:u=0.5,v=0.25", "--append", old,
                  "-o", tmp_path / "rep.json"])
    assert_user_error(res, "old.csv", "dicpipe.table/2", "new table")
    assert old.read_text() == "image_width,e2e_mean\n100,0.1\n" and not (tmp_path / "rep.json").exists()


def test_plot_by_two_columns_draws_one_line_per_combination(tmp_path):
    from dicpipe.drawing.plots import group_series, read_table

    table = tmp_path / "runs.csv"
    k = 0
    for size in (120, 160):
        for label in ("basic", "extended"):
            for step in (10, 20):  # two x values per line
                result = make_result(tmp_path, image_shape=(size, size), name=f"r{k}.npz", seed=k)
                res = invoke(["score", result, "--truth", "translation:u=0.5,v=0.25", "--append", table, "-q",
                              "--label", label])
                assert res.exit_code == 0, res.output
                k += 1
    columns = read_table(table)
    columns["step"] = [str(s) for s in (10, 20) * 4]  # vary x along each line
    series = group_series(columns, x="step", y="e2e_mean", by=["image_width", "label"])
    assert [line.label for line in series] == ["image width = 120, basic", "image width = 120, extended",
                                               "image width = 160, basic", "image width = 160, extended"]
    assert all(line.x.tolist() == [10.0, 20.0] for line in series)
    e2e = [float(c) for c in columns["e2e_mean"]]
    np.testing.assert_allclose(series[3].y, e2e[6:8], rtol=0, atol=0)
    with pytest.raises(ParameterError, match="twice"):
        group_series(columns, x="step", y="e2e_mean", by=["label", "label"])
    pytest.importorskip("matplotlib")
    res = invoke(["plot", table, "-o", tmp_path / "fig.png", "--x", "n_valid", "--y", "e2e_mean",
                  "--by", "image_width,label"])
    assert res.exit_code == 0, res.output
    assert "4 line(s)" in res.output
    assert (tmp_path / "fig.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert_user_error(invoke(["plot", table, "-o", tmp_path / "f3.png", "--by", "image_width,nope"]), "nope")


def test_sizes_that_differ_are_an_error(tmp_path):
    pytest.importorskip("dicpipe.io.sidecar")
    from dicpipe.io.sidecar import SIDECAR_SCHEMA

    result = make_result(tmp_path, image_shape=(120, 160))
    sidecar = {"schema": SIDECAR_SCHEMA, "image": {"width": 200, "height": 120, "bit_depth": 16},
               "field": {"name": "translation", "params": {"u": 0.5, "v": 0.25}}, "speckle": {},
               "camera": {}, "seed": 1, "ss_min": 11, "dicpipe_version": "0",
               "files": {"reference": {"name": "ref.tif", "sha256": "0"}, "deformed": {"name": "def.tif",
                                                                                      "sha256": "0"}}}
    path = tmp_path / "truth.json"
    path.write_text(json.dumps(sidecar))
    res = invoke(["score", result, "--truth", path, "-o", tmp_path / "rep.json"])
    assert_user_error(res, "160 x 120", "200 x 120")
    assert not (tmp_path / "rep.json").exists()


def test_truth_that_does_not_cover_the_points(tmp_path):
    result = make_result(tmp_path)
    table = tmp_path / "u.csv"
    table.write_text("x_px,u_px\n0,0.5\n100,0.5\n")  # the points reach x = 130.3
    res = invoke(["score", result, "--truth", f"table:{table}", "-o", tmp_path / "rep.json"])
    assert_user_error(res, "does not cover the points")
    assert not (tmp_path / "rep.json").exists()


def test_table_with_the_wrong_columns(tmp_path):
    result = make_result(tmp_path)
    table = tmp_path / "bad.csv"
    table.write_text("position,displacement\n0,1\n1,2\n")
    assert_user_error(invoke(["score", result, "--truth", f"table:{table}"]), str(table), "x_px")


def test_missing_key_in_a_result_file(tmp_path):
    path = tmp_path / "broken.npz"
    np.savez(path, x=np.zeros((2, 2)), y=np.zeros((2, 2)), u=np.zeros((2, 2)))
    assert_user_error(invoke(["score", path, "--truth", "translation:u=0,v=0"]), "lacks the arrays", "valid")


def test_bad_truth_parameters_and_files(tmp_path):
    result = make_result(tmp_path)
    assert_user_error(invoke(["score", result, "--truth", "translation:w=3"]), "translation")
    assert_user_error(invoke(["score", result, "--truth", tmp_path / "absent.json"]), "absent.json")
    assert_user_error(invoke(["score", tmp_path / "none.npz", "--truth", "translation:u=0"]), "none.npz")


def test_strain_command_errors(tmp_path):
    result = make_result(tmp_path)
    assert_user_error(invoke(["strain", result, "-o", tmp_path / "s.npz", "--method", "window", "--window", "1"]),
                      "--window 1")
    assert_user_error(invoke(["strain", result, "-o", tmp_path / "s.npz", "--method", "nonsense"]), "nonsense")
    assert not (tmp_path / "s.npz").exists()
    assert invoke(["strain", result, "-o", tmp_path / "s.npz", "-q"]).exit_code == 0
    assert_user_error(invoke(["strain", result, "-o", tmp_path / "s.npz"]), "--overwrite")


def test_images_option_gives_the_noise_bound_and_maps_over_the_image(tmp_path):
    from dicpipe.io.images import write_tiff

    rng = np.random.default_rng(3)
    reference = np.clip(rng.normal(30000, 8000, (120, 160)), 0, 65535).astype(np.uint16)
    write_tiff(tmp_path / "ref.tif", reference)
    write_tiff(tmp_path / "def.tif", reference)
    result = make_result(tmp_path)
    res = invoke(["score", result, "--truth", "translation:u=0.5,v=0.25", "--images", tmp_path / "ref.tif",
                  tmp_path / "def.tif", "--noise-sigma", "100", "--maps", tmp_path / "maps", "--json", "-q"])
    assert res.exit_code == 0, res.output
    report = json.loads(res.stdout)
    assert report["noise"]["sigma"] == 100.0 and report["noise"]["sigma_source"] == "given"
    assert report["noise"]["predicted_std_u"] > 0
    assert report["inputs"]["images"]["source"] == "--images"


def test_a_result_without_valid_points_is_scored_as_null(tmp_path):
    path = make_result(tmp_path)
    from dicpipe.io.fieldfiles import load_result

    field = load_result(path)
    field.valid[:] = False
    field.u[:] = np.nan
    field.v[:] = np.nan
    field.status[:] = 4
    save_result(tmp_path / "empty.npz", field)
    res = invoke(["score", tmp_path / "empty.npz", "--truth", "translation:u=0.5,v=0.25", "--json", "-q",
                  "--maps", tmp_path / "maps"])
    assert res.exit_code == 0, res.output
    report = json.loads(res.stdout)
    assert report["n_scored"] == 0 and report["displacement"]["u"]["mae"] is None
    assert report["invalid_by_status"] == {"LOW_CORRELATION": 96}
    assert any("no point could be scored" in note for note in report["notes"])


def test_plot_without_matplotlib_is_one_sentence(tmp_path, monkeypatch):
    import sys

    table = tmp_path / "runs.csv"
    table.write_text("subset_size,e2e_mean\n11,0.01\n21,0.005\n")
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib now raises ImportError
    res = invoke(["plot", table, "-o", tmp_path / "fig.png"])
    assert_user_error(res, "pip install 'dicpipe[plot]'")
    assert not (tmp_path / "fig.png").exists()


def test_images_in_the_meta_are_used_only_if_their_checksum_matches(tmp_path):
    from dicpipe.io.fieldfiles import load_result
    from dicpipe.io.images import sha256_file, write_tiff

    rng = np.random.default_rng(4)
    image = np.clip(rng.normal(30000, 8000, (120, 160)), 0, 65535).astype(np.uint16)
    write_tiff(tmp_path / "ref.tif", image)
    write_tiff(tmp_path / "def_005.tif", image)
    path = make_result(tmp_path)
    field = load_result(path)
    field.meta["inputs"] = {"reference": {"path": "ref.tif", "sha256": sha256_file(tmp_path / "ref.tif")},
                            "deformed": {"path": "def_005.tif", "sha256": "0" * 64}}
    save_result(path, field)
    report = json.loads(invoke(["score", path, "--truth", "translation:u=0.5,v=0.25", "--json", "-q"]).stdout)
    # found next to the result file; the deformed one has another checksum, so only the reference is used
    assert report["inputs"]["images"]["source"] == "the result's meta"
    assert report["inputs"]["images"]["deformed"] is None
    assert any("deformed image" in note and "not used" in note for note in report["notes"])
    assert report["noise"]["predicted_std_u"] is not None


def test_sidecar_with_a_missing_key(tmp_path):
    from dicpipe.io.sidecar import SIDECAR_SCHEMA

    result = make_result(tmp_path)
    path = tmp_path / "truth.json"
    path.write_text(json.dumps({"schema": SIDECAR_SCHEMA, "image": {"width": 160, "height": 120}}))
    res = invoke(["score", result, "--truth", path, "-o", tmp_path / "rep.json"])
    assert_user_error(res, "truth.json")
    assert not (tmp_path / "rep.json").exists()
