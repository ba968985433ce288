"""--roi-polygon: points inside a polygon, pixel-centre convention (dicpipe/correlate/roi.py)."""

from __future__ import annotations

import numpy as np
import pytest

from dicpipe.correlate.roi import MaskSpec, parse_polygon, polygon_mask
from dicpipe.errors import ParameterError
from dicpipe.io.fieldfiles import load_result
from tests._cli import invoke, one_sentence
from tests.integration.test_cli_correlate import blob_image, write16


def test_a_rectangle_holds_the_pixel_centres_inside_and_on_its_edges():
    mask = polygon_mask(parse_polygon("10,10 20,10 20,30 10,30"), (40, 40))
    rows, cols = np.nonzero(mask)
    assert (cols.min(), cols.max(), rows.min(), rows.max()) == (10, 20, 10, 30)
    assert mask.sum() == 11 * 21


def test_a_triangle_and_a_half_pixel_outline_hold_the_counted_pixels():
    # x + y <= 10 with x, y >= 0: 11 + 10 + ... + 1 = 66 pixel centres
    assert polygon_mask(parse_polygon("0,0 10,0 0,10"), (20, 20)).sum() == 66
    # an outline along pixel edges holds exactly the pixels it surrounds (columns 3..6, rows 2..4)
    mask = polygon_mask(parse_polygon("2.5,1.5 6.5,1.5 6.5,4.5 2.5,4.5"), (10, 10))
    expected = np.zeros((10, 10), bool)
    expected[2:5, 3:7] = True
    np.testing.assert_array_equal(mask, expected)


def test_a_concave_polygon_leaves_its_notch_out():
    # a U: columns 0..30, rows 0..30, notch x 10..20, y 0..20 cut out
    mask = polygon_mask(parse_polygon("0,0 10,0 10,20 20,20 20,0 30,0 30,30 0,30"), (40, 40))
    assert mask[25, 15] and mask[5, 5] and mask[5, 25] and not mask[10, 15]
    assert mask[20, 15] and mask[5, 10]  # the notch's edges are the polygon's boundary


def test_parts_outside_the_image_are_clipped():
    mask = polygon_mask(parse_polygon("-5,-5 5,-5 5,5 -5,5"), (20, 20))
    assert mask.sum() == 36 and mask[:6, :6].all()


@pytest.mark.parametrize(("text", "fragment"), [
    ("1,2 3,4", "at least 3 vertices"),
    ("1,2 3,4 5", "vertex '5' is not two numbers"),
    ("1,2 3,x 5,6", "vertex '3,x' is not two numbers"),
    ("1,2,3 4,5 6,7", "is not two numbers"),
    ("nan,1 2,3 4,5", "is not two numbers"),
])
def test_bad_polygons_are_one_sentence(text, fragment):
    with pytest.raises(ParameterError, match=fragment.replace("(", r"\(")):
        parse_polygon(text)


def test_a_polygon_outside_the_image_is_refused():
    spec = MaskSpec.from_options(None, "100,100 120,100 120,120", False)
    with pytest.raises(ParameterError, match="holds no pixel centre of the 50 x 40 px image"):
        spec.build(np.zeros((40, 50), np.float32))


def test_correlate_measures_only_inside_the_polygon(tmp_path):
    shape = (120, 130)
    reference = write16(tmp_path / "ref.tif", blob_image(shape, seed=2))
    deformed = write16(tmp_path / "def.tif", blob_image(shape, shift=(0.4, -0.7), seed=2))
    polygon = "20,20 110,20 20,100"  # a right triangle
    out = tmp_path / "r.npz"
    result = invoke("correlate", reference, deformed, "-o", out, "--subset-size", "15", "--step", "5",
                    "--roi-polygon", polygon, "--quiet")
    assert result.exit_code == 0, result.output
    field = load_result(out)
    inside = polygon_mask(parse_polygon(polygon), shape)
    assert field.valid.sum() > 50
    # every measured point has its centre in the triangle and 90 % of its subset too
    assert inside[field.y[field.valid].astype(int), field.x[field.valid].astype(int)].all()
    assert not field.valid[(field.x + field.y > 125) | (field.x < 20) | (field.y < 20)].any()
    record = field.meta["inputs"]["mask"]
    assert record["polygon"] == [[20.0, 20.0], [110.0, 20.0], [20.0, 100.0]] and len(record["sha256"]) == 64
    np.testing.assert_allclose(field.u[field.valid], 0.4, atol=0.01)
    one_sentence(invoke("correlate", reference, deformed, "-o", tmp_path / "x.npz", "--roi-polygon", "1,1 2,2"),
                 "at least 3 vertices")
    one_sentence(invoke("correlate", reference, deformed, "-o", tmp_path / "x.npz", "--roi-polygon",
                        "500,500 600,500 600,600"), "holds no pixel centre")
    assert not (tmp_path / "x.npz").exists()


def test_a_mask_file_and_a_polygon_combine_and_say_so_when_nothing_is_left(tmp_path):
    import tifffile

    mask = np.zeros((40, 50), np.uint8)
    mask[:, :25] = 255  # the left half
    tifffile.imwrite(tmp_path / "mask.tif", mask)
    image = np.zeros((40, 50), np.float32)
    both = MaskSpec.from_options(tmp_path / "mask.tif", "10,0 40,0 40,39 10,39", False).build(image)
    assert both.data.sum() == 15 * 40  # columns 10..24 of 40 rows
    assert both.record["path"] == str(tmp_path / "mask.tif") and both.record["file_sha256"] != both.sha256
    alone = MaskSpec.from_options(tmp_path / "mask.tif", None, False).build(image)
    assert alone.record == {"path": str(tmp_path / "mask.tif"), "sha256": alone.sha256}  # as before: the file
    with pytest.raises(ParameterError, match="leave no pixel to measure"):
        MaskSpec.from_options(tmp_path / "mask.tif", "30,0 45,0 45,39", False).build(image)
    assert MaskSpec.from_options(None, None, False) is None
