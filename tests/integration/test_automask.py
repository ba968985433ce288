"""--auto-mask on a real specimen: the muDIC dog-bone against a hand-drawn outline (dicpipe/correlate/automask.py)."""

from __future__ import annotations

import numpy as np
import pytest

from dicpipe.correlate.automask import find_specimen
from dicpipe.correlate.pipeline import CorrelateOptions
from dicpipe.correlate.roi import polygon_mask
from dicpipe.io.fieldfiles import load_result
from dicpipe.io.images import read_image
from tests._cli import invoke, one_sentence
from tests.integration.test_cli_correlate import blob_image, write16

# The dog-bone's outline in ut_151.tif, read by eye from the image at full resolution with a 25 px
# grid drawn over it (2026-12-17): left edge top to bottom, then right edge bottom to top; about
# +-3 px. The straight gauge section runs from x 313 to 545 (SOURCE.md: roughly columns 310..530).
DOGBONE_OUTLINE = [
    (243, 0), (262, 25), (280, 50), (293, 75), (302, 100), (308, 125), (312, 150), (315, 200), (313, 1000),
    (298, 1775), (293, 1800), (285, 1825), (275, 1850), (262, 1875), (248, 1900), (232, 1925), (212, 1950),
    (190, 1975), (160, 2000), (125, 2025), (85, 2049),
    (710, 2049), (678, 2025), (650, 2000), (630, 1975), (612, 1950), (595, 1925), (580, 1900), (568, 1875),
    (560, 1850), (553, 1825), (548, 1800), (545, 1775), (545, 1000), (548, 250), (549, 200), (550, 175),
    (552, 150), (555, 125), (560, 100), (568, 75), (585, 50), (605, 25), (630, 0)]


@pytest.fixture
def dogbone(realdata):
    folder = realdata / "mudic_tensile_dogbone"
    return folder / "ut_151.tif", folder / "ut_190.tif"


def iou(a, b):
    return float(np.count_nonzero(a & b) / np.count_nonzero(a | b))


def test_the_auto_mask_finds_the_dogbone_drawn_by_hand(dogbone):
    reference, deformed = (read_image(path).data for path in dogbone)
    hand = polygon_mask(np.array(DOGBONE_OUTLINE, float), reference.shape)
    specimen, info = find_specimen(reference, deformed, CorrelateOptions())
    # measured IoU 0.964 (13,852 px found outside the outline, 5,525 inside it missed: a band of
    # a few px along 4,300 px of edge)
    assert iou(specimen, hand) > 0.94
    assert 0.68 < info["masked_fraction"] < 0.72  # measured 0.698
    x0, y0, x1, y1 = info["bounding_box"]
    assert abs(x0 - 85) <= 10 and abs(x1 - 711) <= 35 and y0 == 0 and y1 == 2050  # measured 84, 739
    # the gauge section's width (hand: 313..545) to a few px: measured 306..545
    row = np.flatnonzero(specimen[1000])
    assert abs(row.min() - 313) <= 10 and abs(row.max() - 545) <= 10


def test_correlate_auto_mask_reports_what_it_masked_and_measures_the_specimen(dogbone, tmp_path):
    out = tmp_path / "dog.npz"
    result = invoke("correlate", *dogbone, "-o", out, "--subset-size", "31", "--step", "25", "--auto-mask")
    assert result.exit_code == 0, result.output
    assert "auto-mask: specimen 30.2 % of the image (bounding box " in result.stderr
    field = load_result(out)
    info = field.meta["inputs"]["mask"]["auto_mask"]
    assert 0.68 < info["masked_fraction"] < 0.72
    hand = polygon_mask(np.array(DOGBONE_OUTLINE, float), (2050, 871))
    xs, ys = field.x[field.valid].astype(int), field.y[field.valid].astype(int)
    assert field.valid.sum() > 250 and hand[ys, xs].mean() > 0.98  # measured points lie on the specimen
    # the background is no longer reported as such: it is masked
    assert field.meta["status_counts"]["NO_TEXTURE"] == 0
    # in the gauge section muDIC meshes (docs/real-data.md's ROI) the rigid motion up of SOURCE.md;
    # the whole specimen spans it from the moving top grip to the fixed bottom one
    gauge = field.valid & (field.x >= 316) & (field.x < 524) & (field.y >= 209) & (field.y < 1056)
    assert -60 < float(np.median(field.v[gauge])) < -45


def test_auto_mask_without_any_match_is_one_sentence(tmp_path):
    shape = (80, 90)
    reference = write16(tmp_path / "a.tif", blob_image(shape, seed=1))
    other = write16(tmp_path / "b.tif", blob_image(shape, seed=2))  # another pattern: nothing matches
    one_sentence(invoke("correlate", reference, other, "-o", tmp_path / "r.npz", "--subset-size", "15",
                        "--initial-guess", "search", "--auto-mask"), "--auto-mask found no 9 neighbouring points")
    assert not (tmp_path / "r.npz").exists()
