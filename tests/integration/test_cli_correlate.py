"""`dicpipe correlate` end to end: files in, result file out; bad input gives one sentence."""

from __future__ import annotations

import numpy as np
import pytest
import tifffile
from typer.testing import CliRunner

from dicpipe.cli.main import app
from dicpipe.fields import Status
from dicpipe.io.fieldfiles import load_result
from dicpipe.io.images import sha256_file
from tests._patterns import blob_pattern


def blob_image(shape, *, shift=(0.0, 0.0), seed=0, sigma=2.0, density=0.05):
    """Closed-form Gaussian-blob speckle, 16-bit scale; ``shift`` moves every blob (exact)."""
    image = blob_pattern(shape, shift=shift, seed=seed, sigma=sigma, density=density)
    return 2000.0 + 40000.0 * image / image.max()


def write16(path, image):
    tifffile.imwrite(path, np.clip(np.rint(image), 0, 65535).astype(np.uint16))
    return path


@pytest.fixture(scope="module")
def images(tmp_path_factory):
    folder = tmp_path_factory.mktemp("pair")
    reference = write16(folder / "ref.tif", blob_image((120, 130), seed=2))
    deformed = write16(folder / "def.tif", blob_image((120, 130), shift=(0.4, -0.7), seed=2))
    far = write16(folder / "far.tif", blob_image((120, 130), shift=(12.2, 9.6), seed=2))
    return {"reference": reference, "deformed": deformed, "far": far, "folder": folder}


def run(*args):
    result = CliRunner().invoke(app, ["correlate", *map(str, args)])
    return result


def assert_user_error(result, output, *words):
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    message = result.stderr.strip()
    assert message.startswith("Error:") and message.count("\n") == 0, message
    for word in words:
        assert word in message, message
    assert not output.exists()
    assert not any(p.name.startswith(f".{output.name}") for p in output.parent.iterdir())


@pytest.mark.parametrize("method", ["basic", "extended"])
def test_correlate_writes_a_result_with_provenance(images, tmp_path, method):
    output = tmp_path / "result.npz"
    result = run(images["reference"], images["deformed"], "-o", output, "--method", method,
                 "--subset-size", "21", "--step", "10", "--quiet")
    assert result.exit_code == 0, result.output
    assert result.stdout == f"{output}\n"  # stdout carries the paths written (README conventions)
    assert result.stderr == ""
    field = load_result(output)
    assert field.shape == (12, 13)
    ok = field.status == Status.OK
    assert ok.sum() >= 60 and np.all(field.valid == ok)
    assert np.all(field.status[~field.valid] != Status.OK) and np.isnan(field.u[~field.valid]).all()
    # exact blob pair, 16-bit. Basic: measured max |error| 0.047 px. Extended: 0.0015 px inside,
    # 0.020 px in the column x = 10 whose subset touches the image's first column (the
    # interpolant's boundary), so the interior is checked tightly and the border loosely.
    interior = ok & (field.x > 10)
    tolerance = 0.1 if method == "basic" else 0.005
    np.testing.assert_allclose(field.u[interior], 0.4, rtol=0, atol=tolerance)
    np.testing.assert_allclose(field.v[interior], -0.7, rtol=0, atol=tolerance)
    np.testing.assert_allclose(field.u[ok], 0.4, rtol=0, atol=max(tolerance, 0.04))
    np.testing.assert_allclose(field.v[ok], -0.7, rtol=0, atol=max(tolerance, 0.04))
    assert (field.gradients is not None) == (method == "extended")
    meta = field.meta
    assert meta["inputs"]["reference"]["sha256"] == sha256_file(images["reference"])
    assert meta["inputs"]["deformed"]["path"] == str(images["deformed"])
    assert meta["options"]["subset_size"] == 21 and meta["options"]["method"] == method
    assert set(meta["versions"]) >= {"dicpipe", "numpy", "opencv", "scipy"}
    assert {"load", "total", "per_point", "basic_search"} <= set(meta["timings"])
    assert sum(meta["status_counts"].values()) == field.status.size
    assert meta["status_counts"]["SUBSET_OUTSIDE_IMAGE"] == int((field.status == Status.SUBSET_OUTSIDE_IMAGE).sum())


def test_existing_output_needs_overwrite(images, tmp_path):
    output = tmp_path / "r.npz"
    args = (images["reference"], images["deformed"], "-o", output, "--method", "basic", "--step", "20", "-q")
    assert run(*args).exit_code == 0
    before = output.read_bytes()
    result = run(*args)
    assert result.exit_code == 2 and "--overwrite" in result.stderr
    assert output.read_bytes() == before
    assert run(*args, "--overwrite").exit_code == 0


def test_large_displacement_falls_back_to_seeded_propagation(images, tmp_path):
    output = tmp_path / "far.npz"
    result = run(images["reference"], images["far"], "-o", output, "--subset-size", "21", "--step", "10", "-q")
    assert result.exit_code == 0, result.output
    field = load_result(output)
    assert field.meta["initial_guess_strategy"] == "seeded"
    ok = field.valid
    assert ok.sum() >= 30
    # measured max |error| 0.0012 px (extended, exact pair)
    np.testing.assert_allclose(field.u[ok], 12.2, rtol=0, atol=0.005)
    np.testing.assert_allclose(field.v[ok], 9.6, rtol=0, atol=0.005)


def test_mask_and_roi_restrict_the_points(images, tmp_path):
    mask = np.zeros((120, 130), np.uint8)
    mask[:, :65] = 255
    mask_path = images["folder"] / "mask.png"
    import cv2

    cv2.imwrite(str(mask_path), mask)
    output = tmp_path / "masked.npz"
    result = run(images["reference"], images["deformed"], "-o", output, "--method", "basic",
                 "--subset-size", "21", "--step", "10", "--mask", mask_path, "--roi", "0,0,130,100", "-q")
    assert result.exit_code == 0, result.output
    field = load_result(output)
    assert field.shape == (10, 13) and field.y.max() == 90
    # columns 60 and beyond: centre or > 10 % of the subset outside the mask
    right = field.x >= 60
    inside_roi = field.status != Status.SUBSET_OUTSIDE_IMAGE
    assert np.all(field.status[right & inside_roi] == Status.OUTSIDE_MASK)
    # left part: measured, except the first row and column, whose material (v = -0.7, and the
    # 3 x 3 peak neighbourhood at x = 10) needs pixels outside the image: PEAK_ON_SEARCH_EDGE
    interior = ~right & inside_roi & (field.x > 10) & (field.y > 10)
    assert np.all(field.status[interior] == Status.OK)
    border = ~right & inside_roi & ~interior
    assert np.all(field.status[border] == Status.PEAK_ON_SEARCH_EDGE)
    assert field.meta["initial_guess_strategy"] == "search"
    assert field.meta["inputs"]["mask"]["sha256"] == sha256_file(mask_path)


def test_bad_inputs_give_one_sentence_and_no_file(images, tmp_path):
    out = tmp_path / "bad.npz"
    ref, dfm = images["reference"], images["deformed"]
    small = write16(tmp_path / "small.tif", blob_image((100, 130), seed=2))
    assert_user_error(run(ref, small, "-o", out), out, "differ in size")
    assert_user_error(run(ref, dfm, "-o", out, "--subset-size", "20"), out, "--subset-size", "odd")
    assert_user_error(run(ref, dfm, "-o", out, "--subset-size", "201"), out, "larger than the image")
    assert_user_error(run(ref, dfm, "-o", out, "--subset-size", "41", "--roi", "0,0,40,40"), out, "larger than the ROI")
    assert_user_error(run(ref, dfm, "-o", out, "--step", "0"), out, "--step")
    assert_user_error(run(ref, dfm, "-o", out, "--roi", "100,100,400,400"), out, "--roi")
    assert_user_error(run(ref, dfm, "-o", out, "--roi", "1,2,3"), out, "--roi")
    assert_user_error(run(ref, dfm, "-o", out, "--method", "fancy"), out, "--method")
    assert_user_error(run(ref, dfm, "-o", out, "--tolerance", "tight"), out, "--tolerance")
    assert_user_error(run(ref, dfm, "-o", out, "--interpolation", "nearest"), out, "--interpolation")
    assert_user_error(run(ref, dfm, "-o", out, "--method", "basic", "--curvature-correction"), out,
                      "--curvature-correction", "--method basic")
    assert_user_error(run(ref, dfm, "-o", out, "--curvature-correction", "--step", "10", "--curvature-window", "15"),
                      out, "--curvature-window", "two grid steps")
    empty = tmp_path / "empty.png"
    import cv2

    cv2.imwrite(str(empty), np.zeros((120, 130), np.uint8))
    assert_user_error(run(ref, dfm, "-o", out, "--mask", empty), out, "empty")
    flat = write16(tmp_path / "flat.tif", np.full((120, 130), 1000.0))
    assert_user_error(run(flat, flat, "-o", out), out, "NO_TEXTURE")
    nan_image = blob_image((120, 130), seed=2).astype(np.float32)
    nan_image[5, 7] = np.nan
    nan_path = tmp_path / "nan.tif"
    tifffile.imwrite(nan_path, nan_image)
    assert_user_error(run(nan_path, dfm, "-o", out), out, "NaN")
    corrupt = tmp_path / "corrupt.tif"
    corrupt.write_bytes(b"II*\x00 this is not a tiff")
    assert_user_error(run(corrupt, dfm, "-o", out), out, "corrupt.tif")
    assert_user_error(run(tmp_path / "missing.tif", dfm, "-o", out), out, "does not exist")


def test_options_reach_the_pipeline(images, tmp_path):
    output = tmp_path / "quadratic.npz"
    result = run(images["reference"], images["far"], "-o", output, "--subset-size", "21", "--step", "10",
                 "--shape-function", "quadratic", "--tolerance", "paper", "--prefilter-sigma", "0.8",
                 "--initial-guess", "seeded", "--seed-point", "64,61", "--interpolation", "bspline3", "-q")
    assert result.exit_code == 0, result.output
    field = load_result(output)
    options = field.meta["options"]
    assert options["shape_function"] == "quadratic" and options["tolerance"] == "paper"
    assert options["interpolation"] == "bspline3" and options["prefilter_sigma"] == 0.8
    assert field.meta["initial_guess_strategy"] == "seeded"
    assert (field.meta["seed"]["tries"][0]["x"], field.meta["seed"]["tries"][0]["y"]) == (60, 60)
    ok = field.valid
    assert ok.sum() >= 30
    error = np.hypot(field.u - 12.2, field.v - 9.6)
    # subsets within the prefilter's radius (round(4 x 0.8) = 3 px) of the image edge would see
    # its reflected pixels, which differ between the two images (they gave 0.052 px of error
    # there, 0.00094 px elsewhere): they are flagged, in the reference and in the deformed image
    interior = ok & (field.x > 10) & (field.y > 10)
    assert error[ok].max() < 0.005
    first_column = field.x == 10  # subset columns 0..20
    assert first_column.sum() >= 10 and np.all(field.status[first_column] == Status.SUBSET_OUTSIDE_IMAGE)
    assert np.all(field.iterations[ok] >= 1)
    # the quadratic shape function's second-order terms are in the file (a uniform shift: ~0)
    assert sorted(field.extras) == sorted(["d2udx2", "d2udxdy", "d2udy2", "d2vdx2", "d2vdxdy", "d2vdy2"])
    assert np.all(np.isnan(field.extras["d2udx2"][~ok]))
    assert np.abs(field.extras["d2vdy2"][interior]).max() < 1e-4


def test_curvature_correction_from_the_command_line(images, tmp_path):
    output = tmp_path / "corrected.npz"
    result = run(images["reference"], images["deformed"], "-o", output, "--step", "8", "--subset-size", "21",
                 "--curvature-correction", "--curvature-window", "40", "-q")
    assert result.exit_code == 0, result.output
    field = load_result(output)
    assert field.meta["options"]["curvature_correction"] is True
    assert field.meta["options"]["curvature_window"] == 40
    info = field.meta["curvature_correction"]
    assert info["window_points"] == 2 and info["n_corrected"] + info["n_uncorrected"] == field.valid.sum()
    corrected = np.isfinite(field.extras["model_error_u"])
    assert corrected.sum() == info["n_corrected"] > 0
    # a uniform shift has no curvature: the estimated model error is noise, below 1e-3 px
    assert np.abs(field.extras["model_error_u"][corrected]).max() < 1e-3
    assert np.abs(field.u[field.valid] - 0.4).max() < 0.01


def test_library_progress_reaches_the_total():
    from dicpipe.correlate import CorrelateOptions, correlate_pair

    reference = blob_image((100, 100), seed=5)
    for method, shift, strategy in (("extended", (0.3, 0.2), "search"), ("basic", (9.3, -8.2), "seeded")):
        deformed = blob_image((100, 100), shift=shift, seed=5)
        calls = []
        field = correlate_pair(reference, deformed, CorrelateOptions(method=method, subset_size=21, step=8),
                               progress=lambda done, total: calls.append((done, total)))
        assert field.meta["initial_guess_strategy"] == strategy
        assert calls and calls[-1][0] == calls[-1][1]
        assert all(done <= total for done, total in calls)
        assert [done for done, _ in calls] == sorted(done for done, _ in calls)
        assert field.meta["n_valid"] > 0


def test_progress_bar_goes_to_stderr_only(images, tmp_path):
    output = tmp_path / "loud.npz"
    result = run(images["reference"], images["deformed"], "-o", output, "--method", "basic", "--step", "20")
    assert result.exit_code == 0, result.output
    assert result.stdout == f"{output}\n"
    assert "points valid" in result.stderr


def test_sparse_search_for_extended_guesses_gives_the_same_field():
    from dicpipe.correlate import CorrelateOptions, correlate_pair

    reference = blob_image((160, 160), seed=6)
    deformed = blob_image((160, 160), shift=(2.6, -1.45), seed=6)
    fields = {stride: correlate_pair(reference, deformed,
                                     CorrelateOptions(subset_size=21, step=4, search_stride=stride))
              for stride in (1, 3)}
    assert fields[3].meta["search"]["stride"] == 3 and fields[1].meta["search"]["stride"] == 1
    np.testing.assert_array_equal(fields[1].status, fields[3].status)
    ok = fields[1].valid
    assert ok.sum() > 1000
    # same optimum from different starting points, up to where IC-GN stops (tolerance 1e-4):
    # measured max difference 3.6e-4 px; mean error to the truth 0.00044 px for both
    np.testing.assert_allclose(fields[3].u[ok], fields[1].u[ok], rtol=0, atol=1e-3)
    np.testing.assert_allclose(fields[3].v[ok], fields[1].v[ok], rtol=0, atol=1e-3)
    for field in fields.values():
        assert np.mean(np.hypot(field.u - 2.6, field.v + 1.45)[ok]) < 0.001


def test_unrelated_images_give_a_file_of_flagged_points_and_a_warning(images, tmp_path):
    other = write16(tmp_path / "other.tif", blob_image((120, 130), seed=77))
    output = tmp_path / "unrelated.npz"
    result = run(images["reference"], other, "-o", output, "--subset-size", "21", "--step", "10", "-q")
    assert result.exit_code == 0, result.output
    assert "Warning: No point could be measured" in result.stderr
    field = load_result(output)
    assert not field.valid.any() and np.isnan(field.u).all()
    assert field.meta["initial_guess_strategy"] == "seeded"


def test_closed_loop_simulate_then_correlate(tmp_path):
    """dicpipe simulate -> dicpipe correlate, scored against the sidecar's exact truth."""
    from dicpipe.io.sidecar import field_from_sidecar, read_sidecar

    folder = tmp_path / "sim"
    simulated = CliRunner().invoke(app, ["simulate", "-o", str(folder), "--size", "240", "--field", "affine",
                                         "--param", "exx=0.01", "--param", "gxy=0.004", "--speckle-size", "0.02",
                                         "--speckle-spacing", "0.02", "--blur-sigma", "0.9", "--seed", "3"])
    assert simulated.exit_code == 0, simulated.output
    model = field_from_sidecar(read_sidecar(folder / "truth.json"))
    errors = {}
    for method in ("basic", "extended"):
        output = tmp_path / f"{method}.npz"
        result = run(folder / "reference.tif", folder / "deformed.tif", "-o", output, "--method", method,
                     "--subset-size", "31", "--step", "10", "-q")
        assert result.exit_code == 0, result.output
        field = load_result(output)
        truth = model.evaluate(field.x, field.y)
        ok = field.valid
        assert ok.sum() >= 0.9 * field.meta["n_measurable"]
        errors[method] = np.hypot(field.u - truth.u, field.v - truth.v)[ok]
        if method == "extended":
            # measured max |dudx error| 0.0009
            np.testing.assert_allclose(field.gradients["dudx"][ok], 0.01, rtol=0, atol=0.003)
    # measured (441 of 441 points valid) RMS end-to-end error: basic 0.021 px, extended 0.0030 px
    assert np.sqrt(np.mean(errors["basic"] ** 2)) < 0.04
    assert np.sqrt(np.mean(errors["extended"] ** 2)) < 0.008


def test_seed_zncc_threshold_is_checked_and_recorded(images, tmp_path):
    output = tmp_path / "bad.npz"
    result = run(images["reference"], images["deformed"], "-o", output, "--seed-zncc-threshold", "2")
    assert result.exit_code == 2 and "--seed-zncc-threshold must be a number in [-1.0, 1.0]" in result.stderr
    assert "Traceback" not in result.output and not output.exists()
    output = tmp_path / "seeded.npz"
    result = run(images["reference"], images["deformed"], "-o", output, "--subset-size", "21", "--step", "10",
                 "--initial-guess", "seeded", "--seed-zncc-threshold", "0.95", "-q")
    assert result.exit_code == 0, result.output
    field = load_result(output)
    assert field.meta["options"]["seed_zncc_threshold"] == 0.95
    assert field.meta["seed"]["tries"][0]["status"] == "OK" and field.meta["seed"]["tries"][0]["zncc_solved"] >= 0.95
    # measured: 99 valid and 11 LEFT_IMAGE at the border, the same as with --initial-guess search
    assert field.valid.sum() == 99 and field.meta["status_counts"]["LEFT_IMAGE"] == 11


def test_a_background_is_reported_once_on_stderr(tmp_path):
    from tests.unit.test_failures import strip_pair

    reference, deformed = strip_pair((1.3, -0.6))
    paths = [write16(tmp_path / f"{name}.tif", 10000 + 40000 * image)
             for name, image in (("ref", reference), ("def", deformed))]
    output = tmp_path / "strip.npz"
    result = run(*paths, "-o", output, "--subset-size", "21", "--step", "6", "-q")
    assert result.exit_code == 0, result.output
    lines = [line for line in result.stderr.splitlines() if "background" in line]
    assert len(lines) == 1 and lines[0].startswith("Warning: ") and "--roi" in lines[0]
    field = load_result(output)
    assert field.meta["background"]["n_flagged"] > 0
    assert np.count_nonzero(field.status == Status.NO_TEXTURE) >= field.meta["background"]["n_flagged"]
