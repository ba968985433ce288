"""`dicpipe correlate REFERENCE DEFORMED... -o OUTDIR`: sequences, globs, --jobs, bad frames."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from dicpipe.cli.main import app
from dicpipe.io.fieldfiles import load_result
from tests.integration.test_cli_correlate import blob_image, write16

SHAPE = (110, 120)
SHIFTS = {"f1": (0.3, -0.2), "f2": (0.6, -0.4), "f10": (0.9, -0.6)}


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    folder = tmp_path_factory.mktemp("frames")
    reference = write16(folder / "ref.tif", blob_image(SHAPE, seed=5))
    for name, shift in SHIFTS.items():
        write16(folder / f"{name}.tif", blob_image(SHAPE, shift=shift, seed=5))
    return folder, reference


def run(*args):
    return CliRunner().invoke(app, ["correlate", *map(str, args)])


def check_field(path, shift):
    field = load_result(path)
    # away from the image border, whose subsets touch the interpolant's boundary (see test_cli_correlate)
    interior = field.valid & (field.x > 15) & (field.y > 15) & (field.x < SHAPE[1] - 16) & (field.y < SHAPE[0] - 16)
    assert interior.sum() >= 40
    # exact blob images, 16-bit: measured max |error| 0.0011 px inside
    np.testing.assert_allclose(field.u[interior], shift[0], rtol=0, atol=0.005)
    np.testing.assert_allclose(field.v[interior], shift[1], rtol=0, atol=0.005)
    return field


@pytest.mark.parametrize("mode", ["fixed", "incremental", "every:2"])
def test_glob_in_natural_order_writes_one_result_per_image(frames, tmp_path, mode):
    folder, reference = frames
    out = tmp_path / "out"
    result = run(reference, folder / "f*.tif", "-o", out, "--subset-size", "21", "--step", "10",
                 "--reference-mode", mode, "--quiet")
    assert result.exit_code == 0, result.output
    written = result.stdout.splitlines()  # the paths written, the summary last
    assert written[-1] == str(out / "sequence.json")
    assert sorted(written[:-1]) == sorted(str(out / f"{name}.npz") for name in ("f1", "f2", "f10"))
    summary = json.loads((out / "sequence.json").read_text())
    # natural order: f1, f2, f10 (not f1, f10, f2)
    assert [row["image"].rsplit("/", 1)[-1] for row in summary["images"]] == ["f1.tif", "f2.tif", "f10.tif"]
    assert summary["reference_mode"] == mode and summary["n_failed"] == 0
    for row in summary["images"]:
        name = row["image"].rsplit("/", 1)[-1][:-4]
        field = check_field(out / f"{name}.npz", SHIFTS[name])
        assert row["n_valid"] == int(field.valid.sum()) and row["mean_iterations"] > 0
        assert field.meta["inputs"]["deformed"]["path"] == row["image"]
    assert sorted(p.name for p in out.iterdir()) == ["f1.npz", "f10.npz", "f2.npz", "sequence.json"]


def test_jobs_in_fixed_mode_give_the_same_fields(frames, tmp_path):
    folder, reference = frames
    images = [folder / "f1.tif", folder / "f10.tif"]
    one = run(reference, *images, "-o", tmp_path / "one", "--step", "10", "--quiet")
    two = run(reference, *images, "-o", tmp_path / "two", "--step", "10", "--jobs", "2", "--quiet")
    assert one.exit_code == 0 and two.exit_code == 0, two.output
    for name in ("f1", "f10"):
        a, b = load_result(tmp_path / "one" / f"{name}.npz"), load_result(tmp_path / "two" / f"{name}.npz")
        assert np.array_equal(a.valid, b.valid)
        # with --jobs 2 the images are not seeded by their predecessor, so IC-GN stops at another
        # point within its tolerance: measured max difference 1.0e-4 px
        np.testing.assert_allclose(a.u[a.valid], b.u[b.valid], rtol=0, atol=1e-3)
        np.testing.assert_allclose(a.v[a.valid], b.v[b.valid], rtol=0, atol=1e-3)
    assert json.loads((tmp_path / "two" / "sequence.json").read_text())["jobs"] == 2


def test_jobs_in_incremental_mode_say_they_run_in_order(frames, tmp_path):
    folder, reference = frames
    result = run(reference, folder / "f1.tif", folder / "f2.tif", "-o", tmp_path / "out", "--step", "10",
                 "--reference-mode", "incremental", "--jobs", "2", "--quiet")
    assert result.exit_code == 0, result.output
    assert "ignored in incremental mode" in result.stderr


def test_bad_frames_are_reported_and_the_others_written(frames, tmp_path):
    folder, reference = frames
    broken = tmp_path / "broken.tif"
    broken.write_bytes(b"not an image")
    small = write16(tmp_path / "small.tif", blob_image((60, 70), seed=5))
    out = tmp_path / "out"
    result = run(reference, folder / "f1.tif", broken, small, folder / "f2.tif", "-o", out, "--step", "10",
                 "--reference-mode", "incremental", "--quiet")
    assert result.exit_code == 2
    assert "Traceback" not in result.output
    lines = result.stderr.strip().splitlines()
    assert lines[0].startswith(f"{broken}: ") and "cannot be read" in lines[0]
    assert lines[1].startswith(f"{small}: ") and "same size" in lines[1]
    assert lines[-1].startswith("Error: 2 of 4 images could not be measured")
    check_field(out / "f1.npz", SHIFTS["f1"])
    check_field(out / "f2.npz", SHIFTS["f2"])   # against f1, accumulated
    assert not (out / "broken.npz").exists() and not (out / "small.npz").exists()
    summary = json.loads((out / "sequence.json").read_text())
    assert [row["status"] for row in summary["images"]] == ["ok", "error", "error", "ok"]
    assert summary["images"][3]["reference"].endswith("f1.tif")
    assert not any(p.name.startswith(".") for p in out.iterdir())


def assert_user_error(result, *words):
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    message = result.stderr.strip()
    assert message.startswith("Error:") and message.count("\n") == 0, message
    for word in words:
        assert word in message, message


def test_empty_glob(frames, tmp_path):
    folder, reference = frames
    out = tmp_path / "out"
    assert_user_error(run(reference, folder / "nothing*.tif", "-o", out), "matches no file")
    assert not out.exists()


def test_several_images_need_a_folder(frames, tmp_path):
    folder, reference = frames
    out = tmp_path / "result.npz"
    assert_user_error(run(reference, folder / "f1.tif", folder / "f2.tif", "-o", out), "must be a folder")
    assert not out.exists()


def test_existing_outputs_are_not_replaced_without_overwrite(frames, tmp_path):
    folder, reference = frames
    out = tmp_path / "out"
    out.mkdir()
    (out / "f2.npz").write_text("keep")
    assert_user_error(run(reference, folder / "f1.tif", folder / "f2.tif", "-o", out), "--overwrite")
    assert (out / "f2.npz").read_text() == "keep" and not (out / "f1.npz").exists()


def test_bad_reference_mode(frames, tmp_path):
    folder, reference = frames
    assert_user_error(run(reference, folder / "f1.tif", folder / "f2.tif", "-o", tmp_path / "out",
                          "--reference-mode", "every:0"), "--reference-mode")
