"""Resource limits checked before the work, and silent surprises made into one sentence."""

from __future__ import annotations

import struct

import numpy as np
import pytest
import tifffile

from dicpipe.errors import InputFileError, ParameterError
from tests.conftest import SAMPLE_DATA
from tests._cli import invoke, one_sentence

REFERENCE = SAMPLE_DATA / "reference.tif"
DEFORMED = SAMPLE_DATA / "deformed.tif"


def tiny_tiff_declaring(path, width, height, bits=64, sample_format=3):
    """A TIFF of a few hundred bytes whose header declares a width x height image (no pixel data)."""
    entries = [(256, 4, width), (257, 4, height), (258, 3, bits), (259, 3, 1), (262, 3, 1), (273, 4, 8),
               (277, 3, 1), (278, 4, height), (279, 4, (width * height * bits // 8) & 0xFFFFFFFF),
               (339, 3, sample_format)]
    ifd = struct.pack("<H", len(entries))
    for tag, kind, value in entries:
        ifd += struct.pack("<HHIHH", tag, kind, 1, value, 0) if kind == 3 else struct.pack("<HHII", tag, kind, 1, value)
    path.write_bytes(b"II*\x00" + struct.pack("<I", 16) + b"\0" * 8 + ifd + struct.pack("<I", 0))
    return path


def test_an_image_declaring_a_huge_size_is_refused_before_any_allocation(tmp_path):
    from dicpipe.io.images import read_image

    huge = tiny_tiff_declaring(tmp_path / "huge.tif", 100_000, 100_000)
    assert huge.stat().st_size < 300
    with pytest.raises(InputFileError, match=r"declares 100000 x 100000 px \(10,000,000,000 px, 111.8 GiB"):
        read_image(huge)
    png = tmp_path / "huge.png"  # a PNG signature and an IHDR declaring 60000 x 60000
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + b"IHDR" + struct.pack(">II", 60000, 60000)
                    + b"\x08\x00\x00\x00\x00" + b"\0" * 4)
    with pytest.raises(InputFileError, match="declares 60000 x 60000 px"):
        read_image(png)
    one_sentence(invoke("correlate", REFERENCE, huge, "-o", tmp_path / "r.npz"), "crop or bin it first")
    assert not (tmp_path / "r.npz").exists()


def test_a_multi_page_tiff_is_refused_not_read_as_its_first_page(tmp_path):
    from dicpipe.io.images import read_image

    with tifffile.TiffWriter(tmp_path / "stack.tif") as writer:
        for level in range(3):
            writer.write(np.full((32, 32), level, np.uint8), photometric="minisblack")
    with pytest.raises(InputFileError, match=r"is a multi-page TIFF \(3 images\); give one image per file"):
        read_image(tmp_path / "stack.tif")


def test_gray_stored_as_rgb_keeps_its_grey_levels_exactly(tmp_path, recwarn):
    from dicpipe.io.images import read_image

    gray = np.arange(64 * 64, dtype=np.uint16).reshape(64, 64) * 7
    tifffile.imwrite(tmp_path / "rgb.tif", np.dstack([gray] * 3), photometric="rgb")
    image = read_image(tmp_path / "rgb.tif")
    np.testing.assert_array_equal(image.data, gray.astype(np.float32))
    assert image.bit_depth == 16 and not [w for w in recwarn if "colour" in str(w.message)]


def test_search_radius_beyond_the_image_is_one_sentence(tmp_path):
    for radius in ("1000000000", "257"):
        one_sentence(invoke("correlate", REFERENCE, DEFORMED, "-o", tmp_path / "r.npz", "--method", "basic",
                            "--search-radius", radius),
                     f"The search radius (--search-radius) {radius} px is larger than the image (256 x 256 px)")
    assert list(tmp_path.iterdir()) == []


def test_simulate_refuses_what_it_cannot_hold_naming_its_own_options(tmp_path):
    one_sentence(invoke("simulate", "-o", tmp_path / "p", "--size", "100000000"), "more than the 100,000,000 px")
    one_sentence(invoke("simulate", "-o", tmp_path / "p", "--size", "128", "--field", "expression",
                        "--param", "u=200*x", "--param", "v=0"),
                 "wide enough for the field's largest displacement", "(--param)", "--speckle-spacing")
    assert list(tmp_path.iterdir()) == []


def test_expressions_nested_too_deep_are_one_sentence():
    from dicpipe.simulate.fields import MAX_EXPRESSION_DEPTH, make_field

    chain = "+".join(["x"] * 150)
    with pytest.raises(ParameterError, match="nests .* levels deep"):
        make_field("expression", {"u": chain, "v": "0"}, width=64, height=64)
    with pytest.raises(ParameterError, match="characters, more than"):
        make_field("expression", {"u": "-" * 5000 + "x", "v": "0"}, width=64, height=64)
    with pytest.raises(ParameterError, match="not a valid formula"):
        make_field("expression", {"u": "(" * 300 + "x" + ")" * 300, "v": "0"}, width=64, height=64)
    flat = "+".join(["x"] * MAX_EXPRESSION_DEPTH)  # exactly the limit: accepted
    field = make_field("expression", {"u": flat, "v": "0"}, width=64, height=64)
    assert float(field.evaluate(np.array([1.0]), np.array([0.0])).u[0]) == MAX_EXPRESSION_DEPTH


def test_score_names_the_formula_briefly(tmp_path):
    from tests.integration.test_faults import make_result

    result = make_result(tmp_path / "r.npz")
    res = invoke("score", result, "-t", "expression:u=" + "+".join(["x"] * 500) + ",v=0")
    one_sentence(res, "--truth expression:u=x+x", "...", "nests 500 levels deep")
    assert len(res.output) < 400


def test_seed_point_outside_the_roi_and_unreachable_tolerance(tmp_path):
    out = tmp_path / "r.npz"
    one_sentence(invoke("correlate", REFERENCE, DEFORMED, "-o", out, "--seed-point", "1000,1000"),
                 "--seed-point 1000,1000 lies outside the 256 x 256 px image")
    one_sentence(invoke("correlate", REFERENCE, DEFORMED, "-o", out, "--roi", "40,40,200,200", "--seed-point",
                        "20,100"), "lies outside the ROI (--roi 40,40,200,200)", "x in [40, 199]")
    for tolerance in ("1e-300", "1e-7"):
        one_sentence(invoke("correlate", REFERENCE, DEFORMED, "-o", out, "--tolerance", tolerance),
                     "cannot be reached", "at least 1e-06 px")
    assert not out.exists()


def test_a_flat_roi_is_one_sentence(tmp_path):
    rng = np.random.default_rng(0)
    flat = (30000 + rng.normal(0, 1, (96, 96)) * 3e-3).astype(np.float32)  # rounding-level "texture"
    tifffile.imwrite(tmp_path / "flat.tif", flat)
    one_sentence(invoke("correlate", tmp_path / "flat.tif", tmp_path / "flat.tif", "-o", tmp_path / "r.npz",
                        "--step", "16"), "No point of interest can be measured", "NO_TEXTURE")


def test_plot_labels_with_dollars_are_drawn_as_written(tmp_path):
    pytest.importorskip("matplotlib")
    from tests.integration.test_faults import make_result

    result = make_result(tmp_path / "r.npz")
    table = tmp_path / "runs.csv"
    for label in ("cost $x_{", "a $b$ c"):
        assert invoke("score", result, "-t", "translation:u=0.5,v=0.25", "--append", table, "--label", label,
                      "-q").exit_code == 0
    res = invoke("plot", table, "-o", tmp_path / "fig.png", "--by", "label", "--title", "$\\frac{", "-q")
    assert res.exit_code == 0, res.output
    assert (tmp_path / "fig.png").stat().st_size > 1000
