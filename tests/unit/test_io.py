"""Files: atomic outputs, image reading, result and strain round trips."""

from __future__ import annotations

import numpy as np
import pytest
import tifffile

from dicpipe.errors import InputFileError, OutputError
from dicpipe.fields import DisplacementField, StrainField
from dicpipe.io.atomic import atomic_outputs, check_outputs
from dicpipe.io.fieldfiles import load_result, load_strain, save_result, save_strain
from dicpipe.io.images import quantise, read_image, write_tiff


def test_atomic_outputs_leave_nothing_on_failure(tmp_path):
    targets = [tmp_path / "a.tif", tmp_path / "b.json"]
    with pytest.raises(RuntimeError):
        with atomic_outputs(targets) as temporaries:
            temporaries[0].write_bytes(b"half")
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_atomic_outputs_rename_all(tmp_path):
    targets = [tmp_path / "a.txt", tmp_path / "sub" / "b.txt"]
    with atomic_outputs(targets) as (first, second):
        first.write_text("1")
        second.write_text("2")
    assert targets[0].read_text() == "1" and targets[1].read_text() == "2"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "sub"]


def test_check_outputs_refuses_existing_without_overwrite(tmp_path):
    existing = tmp_path / "r.npz"
    existing.write_bytes(b"x")
    with pytest.raises(OutputError, match="--overwrite"):
        check_outputs([existing], overwrite=False)
    assert check_outputs([existing], overwrite=True) == [existing]


def test_read_image_keeps_16_bit_depth(tmp_path):
    data = np.array([[0, 1000, 65535], [3, 4, 5], [6, 7, 8]], dtype=np.uint16)
    path = tmp_path / "i.tif"
    write_tiff(path, data)
    image = read_image(path)
    assert image.bit_depth == 16 and image.data.dtype == np.float32
    np.testing.assert_array_equal(image.data, data.astype(np.float32))


def test_read_image_rejects_nan_and_corrupt_and_missing(tmp_path):
    bad = np.ones((5, 5), np.float32)
    bad[2, 2] = np.nan
    tifffile.imwrite(tmp_path / "nan.tif", bad)
    with pytest.raises(InputFileError, match="NaN"):
        read_image(tmp_path / "nan.tif")
    (tmp_path / "corrupt.tif").write_bytes(b"II*\x00garbage")
    with pytest.raises(InputFileError, match="cannot be read"):
        read_image(tmp_path / "corrupt.tif")
    with pytest.raises(InputFileError, match="does not exist"):
        read_image(tmp_path / "missing.png")


def test_read_colour_png_warns_and_converts(tmp_path):
    import cv2

    colour = np.zeros((4, 4, 3), np.uint8)
    colour[..., 2] = 200  # red in OpenCV's BGR order
    cv2.imwrite(str(tmp_path / "c.png"), colour)
    with pytest.warns(UserWarning, match="colour image converted"):
        image = read_image(tmp_path / "c.png")
    np.testing.assert_allclose(image.data, 0.299 * 200, rtol=0, atol=1e-3)
    assert image.bit_depth == 8


def test_quantise_rounds_and_clips():
    np.testing.assert_array_equal(quantise(np.array([-3.0, 0.4, 0.6, 300.0]), 8), [0, 0, 1, 255])


def test_result_and_strain_round_trip(tmp_path):
    shape = (2, 3)
    rng = np.random.default_rng(0)
    result = DisplacementField(
        x=rng.random(shape), y=rng.random(shape), u=rng.random(shape), v=rng.random(shape),
        valid=np.array([[True, False, True], [True, True, True]]),
        status=np.zeros(shape, np.int8), zncc=rng.random(shape), iterations=np.ones(shape, np.int16),
        gradients={name: rng.random(shape) for name in ("dudx", "dudy", "dvdx", "dvdy")},
        meta={"method": "extended", "subset_size": np.int64(31)},
        extras={"d2udx2": rng.random(shape), "model_error_v": rng.random(shape)},
    )
    save_result(tmp_path / "r.npz", result)
    back = load_result(tmp_path / "r.npz")
    np.testing.assert_array_equal(back.u, result.u)
    assert sorted(back.extras) == ["d2udx2", "model_error_v"]
    np.testing.assert_array_equal(back.extras["model_error_v"], result.extras["model_error_v"])
    with pytest.raises(ValueError, match="Unknown extra"):
        save_result(tmp_path / "x.npz", DisplacementField(**{**result.__dict__, "extras": {"bogus": result.u}}))
    assert not (tmp_path / "x.npz").exists()
    np.testing.assert_array_equal(back.gradients["dvdy"], result.gradients["dvdy"])
    assert back.meta["subset_size"] == 31 and back.meta["schema"] == "dicpipe.result/1"
    strain = StrainField(x=result.x, y=result.y, exx=result.u, eyy=result.v, gxy=result.zncc,
                         valid=result.valid, meta={"method": "gradients"})
    save_strain(tmp_path / "s.npz", strain)
    again = load_strain(tmp_path / "s.npz")
    np.testing.assert_array_equal(again.exy, result.zncc / 2)
    with pytest.raises(InputFileError, match="is a text file, not the .npz result"):
        (tmp_path / "bad.npz").write_bytes(b"nonsense")
        load_result(tmp_path / "bad.npz")


def test_top_level_api_names_resolve():
    import dicpipe

    for name in ("simulate_pair", "correlate_pair", "CorrelateOptions", "compute_strain", "score_field",
                 "read_truth"):
        assert callable(getattr(dicpipe, name)), name
    with pytest.raises(AttributeError):
        dicpipe.no_such_name  # noqa: B018


def test_lzw_tiff_is_read_without_imagecodecs(tmp_path):
    """OpenCV writes LZW TIFF by default; tifffile needs imagecodecs for it, so OpenCV reads it back."""
    import cv2

    from dicpipe.io.images import read_image

    rng = np.random.default_rng(0)
    pixels = rng.integers(0, 256, (40, 50), dtype=np.uint8)
    path = tmp_path / "lzw.tif"
    assert cv2.imwrite(str(path), pixels)
    image = read_image(path)
    assert image.bit_depth == 8 and image.data.shape == (40, 50)
    np.testing.assert_array_equal(image.data, pixels.astype(np.float32))
