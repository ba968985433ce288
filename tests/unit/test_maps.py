"""Score maps: what is drawn where (colours of known values, invalid hatching, layout)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dicpipe.errors import OutputError
from dicpipe.fields import DisplacementField
from dicpipe.drawing.maps import COLOUR_OPACITY, IMAGE_CONTRAST_UNDER_COLOURS, _diverging_lut, render_map, write_png
from dicpipe.score.maps import render_score_maps
from dicpipe.score.truth import affine_truth
from dicpipe.strain import compute_strain

TITLE_H, MARGIN = 64, 10  # the layout of render_map


def make_field():
    y, x = np.mgrid[20:200:10, 20:300:10].astype(float)
    valid = np.ones(x.shape, bool)
    valid[4:7, 5:9] = False
    u = np.where(valid, 0.001 * x, np.nan)
    v = np.where(valid, 0.5 - 0.002 * y, np.nan)
    return DisplacementField(x=x, y=y, u=u, v=v, valid=valid, status=np.where(valid, 0, 4).astype(np.int8),
                             zncc=np.ones(x.shape), iterations=np.zeros(x.shape, np.int16))


def test_colours_over_a_flat_reference_follow_the_value():
    field = make_field()
    reference = np.full((220, 320), 100.0)  # flat: drawn as mid grey 128
    picture = render_map(field.u, field.valid, field.x, field.y, title="u", units="px",
                         reference_image=reference, value_range=(0.0, 0.3))
    scale = 2  # 320 px wide images are drawn twice as large (long side >= 512)
    assert picture.shape[1] == 320 * scale + 150 + 2 * MARGIN
    # the point at x = 290 (u = 0.29) sits at pixel column 290: colour of level 246 blended over grey 127
    gray = 128.0
    lut = cv2.applyColorMap(np.array([[int(0.29 / 0.3 * 255)]], np.uint8), cv2.COLORMAP_VIRIDIS)[0, 0]
    row = TITLE_H + 100 * scale
    col = MARGIN + 290 * scale
    expected = COLOUR_OPACITY * lut + (1 - COLOUR_OPACITY) * (IMAGE_CONTRAST_UNDER_COLOURS * gray + (1 - IMAGE_CONTRAST_UNDER_COLOURS) * 128)
    np.testing.assert_allclose(picture[row, col].astype(float), expected, rtol=0, atol=2.0)
    # outside the measured area (x < 15) the grey image shows unchanged
    assert np.all(np.abs(picture[row, MARGIN + 5 * scale].astype(float) - gray) <= 1.0)


def test_invalid_points_are_hatched_grey():
    field = make_field()
    reference = np.random.default_rng(1).uniform(0, 255, (220, 320))
    picture = render_map(field.u, field.valid, field.x, field.y, title="u", units="px", reference_image=reference)
    # the invalid block covers x 70..100, y 60..80 (grid rows 4..6, cols 5..8)
    block = picture[TITLE_H + 62 * 2:TITLE_H + 78 * 2, MARGIN + 72 * 2:MARGIN + 98 * 2]
    colours = {tuple(int(c) for c in p) for p in block.reshape(-1, 3)}
    assert (70, 70, 70) in colours  # the hatch lines
    assert all(c[0] == c[1] == c[2] for c in colours)  # nothing but grey
    # and a valid region is coloured (not grey)
    valid_block = picture[TITLE_H + 150 * 2, MARGIN + 250 * 2]
    assert len(set(valid_block.tolist())) > 1


def test_diverging_map_is_light_at_zero_and_symmetric():
    lut = _diverging_lut()[:, 0, ::-1].astype(int)  # RGB
    assert lut[128].min() > 200  # near white in the middle
    assert lut[0][2] > lut[0][0] and lut[255][0] > lut[255][2]  # blue below, red above


def test_all_maps_of_a_score_run():
    field = make_field()
    strain = compute_strain(field, method="window", window=3)
    truth = affine_truth(dudx=0.001, v0=0.5, dvdy=-0.002)
    maps = render_score_maps(field, truth, strains=[strain])
    assert set(maps) == {"u", "v", "error_u", "error_v", "error_e2e"} | {
        f"strain{kind}_window_{c}" for kind in ("", "_error") for c in ("exx", "eyy", "gxy")}
    for picture in maps.values():
        assert picture.dtype == np.uint8 and picture.ndim == 3
        assert (picture[:TITLE_H] < 128).any()  # a title was written


def test_write_png_failure_is_an_output_error_naming_the_map(tmp_path):
    """A failed write is an OSError that atomic_outputs reports with the map's name, not its temporary's."""
    from dicpipe.io.atomic import atomic_outputs

    with pytest.raises(OSError):
        write_png(tmp_path / "missing-folder" / "u.png", np.zeros((4, 4, 3), np.uint8))
    target = tmp_path / "maps" / "u.png"
    with pytest.raises(OutputError) as info:
        with atomic_outputs([target]) as (tmp,):
            tmp.unlink()
            tmp.mkdir()  # the temporary path cannot be written as a file
            write_png(tmp, np.zeros((4, 4, 3), np.uint8))
    assert str(info.value).startswith(f"Cannot write output {target}: ") and ".part" not in str(info.value)
