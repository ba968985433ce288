"""Videos and multi-page TIFF stacks as sequences: `dicpipe correlate clip.avi -o OUT/` (dicpipe/io/frames.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import tifffile

from dicpipe.io.fieldfiles import load_result
from dicpipe.io.frames import container_frames, expand_inputs
from tests._cli import invoke, one_sentence
from tests.integration.test_cli_correlate import blob_image

SHAPE = (110, 120)
SHIFTS = [(0.0, 0.0), (0.3, -0.2), (0.6, -0.4), (1.4, 0.9)]  # frame 0 is the reference
OPTIONS = ("--subset-size", "21", "--step", "10", "--quiet")


def eight_bit(image):
    return np.clip(np.rint(image / 257.0), 0, 255).astype(np.uint8)


def video_codec():
    """FFV1 (lossless) where this OpenCV writes it, else MJPG (lossy)."""
    import cv2

    return "FFV1" if cv2.VideoWriter_fourcc(*"FFV1") and _writes("FFV1") else "MJPG"


def _writes(fourcc):
    import tempfile

    import cv2

    with tempfile.TemporaryDirectory() as folder:
        writer = cv2.VideoWriter(f"{folder}/probe.avi", cv2.VideoWriter_fourcc(*fourcc), 10, (16, 16), isColor=False)
        opened = writer.isOpened()
        writer.release()
    return opened


def write_avi(path, frames, *, colour=False):
    import cv2

    height, width = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*video_codec()), 10, (width, height), isColor=colour)
    assert writer.isOpened()
    for frame in frames:
        writer.write(frame)
    writer.release()
    return path


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    folder = tmp_path_factory.mktemp("clip")
    frames = [eight_bit(blob_image(SHAPE, shift=shift, seed=5)) for shift in SHIFTS]
    return write_avi(folder / "clip.avi", frames), frames


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    folder = tmp_path_factory.mktemp("stack")
    pages = np.stack([np.clip(np.rint(blob_image(SHAPE, shift=s, seed=5)), 0, 65535).astype(np.uint16)
                      for s in SHIFTS])
    tifffile.imwrite(folder / "stack.tif", pages, photometric="minisblack")
    return folder / "stack.tif"


def interior_error(path, shift):
    field = load_result(path)
    inside = field.valid & (field.x > 15) & (field.y > 15) & (field.x < SHAPE[1] - 16) & (field.y < SHAPE[0] - 16)
    assert inside.sum() >= 40
    return max(np.abs(field.u[inside] - shift[0]).max(), np.abs(field.v[inside] - shift[1]).max()), field


def test_a_video_is_read_frame_by_frame_with_the_grey_levels_written(clip):
    path, frames = clip
    found = container_frames(path)
    assert [frame.index for frame in found] == [0, 1, 2, 3] and str(found[2]) == f"{path}#2"
    assert found[2].stem == "clip_2"
    if video_codec() == "FFV1":  # lossless: the grey levels exactly, in any order of reading
        for index in (3, 1, 2, 0):
            np.testing.assert_array_equal(found[index].read().data, frames[index].astype(np.float32))


def test_correlate_a_clip_measures_every_frame_against_the_first(clip, tmp_path):
    path, _ = clip
    out = tmp_path / "out"
    result = invoke("correlate", path, "-o", out, *OPTIONS)
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "sequence.json").read_text())
    assert summary["reference"] == f"{path}#0"
    assert [row["image"] for row in summary["images"]] == [f"{path}#{k}" for k in (1, 2, 3)]
    for k in (1, 2, 3):
        error, field = interior_error(out / f"clip_{k}.npz", SHIFTS[k])
        # 8-bit FFV1 frames of exact blob images: measured max |error| 0.014 px inside
        assert error < 0.03, (k, error)
        inputs = field.meta["inputs"]
        assert inputs["deformed"]["frame"] == k and inputs["reference"]["frame"] == 0
        assert inputs["deformed"]["path"] == str(path) and len(inputs["deformed"]["sha256"]) == 64


def test_reference_n_picks_the_reference_and_measures_the_frames_after_it(clip, tmp_path):
    path, _ = clip
    out = tmp_path / "out"
    result = invoke("correlate", path, "--reference", "1", "-o", out, *OPTIONS)
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in out.glob("*.npz")) == ["clip_2.npz", "clip_3.npz"]
    for k in (2, 3):
        relative = (SHIFTS[k][0] - SHIFTS[1][0], SHIFTS[k][1] - SHIFTS[1][1])
        error, _ = interior_error(out / f"clip_{k}.npz", relative)
        assert error < 0.03, (k, error)


def test_a_multi_page_tiff_is_a_sequence_of_its_pages(stack, tmp_path):
    out = tmp_path / "out"
    result = invoke("correlate", stack, "-o", out, "--reference-mode", "incremental", *OPTIONS)
    assert result.exit_code == 0, result.output
    for k in (1, 2, 3):
        error, _ = interior_error(out / f"stack_{k}.npz", SHIFTS[k])
        assert error < 0.005, (k, error)  # 16-bit pages, as the still-image tests (test_cli_sequence.py)


def test_resume_keys_name_each_frame_and_resume_keeps_the_complete_ones(stack, tmp_path):
    out = tmp_path / "out"
    assert invoke("correlate", stack, "-o", out, *OPTIONS).exit_code == 0
    keys = {k: load_result(out / f"stack_{k}.npz").meta["resume_key"] for k in (1, 2, 3)}
    assert len(set(keys.values())) == 3  # same file, three frames: three keys
    (out / "stack_2.npz").unlink()
    result = invoke("correlate", stack, "-o", out, "--resume", *OPTIONS)
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "sequence.json").read_text())
    assert summary["n_resumed"] == 2
    assert load_result(out / "stack_2.npz").meta["resume_key"] == keys[2]


def test_a_frame_that_cannot_be_decoded_fails_alone(tmp_path):
    pages = [np.clip(np.rint(blob_image(SHAPE, shift=s, seed=5)), 0, 65535).astype(np.uint16) for s in SHIFTS]
    path = tmp_path / "damaged.tif"
    with tifffile.TiffWriter(path) as writer:
        for page in pages:
            writer.write(page, photometric="minisblack", compression="zlib")
    with tifffile.TiffFile(path) as tif:
        offset = tif.pages[2].dataoffsets[0]
    data = bytearray(path.read_bytes())
    data[offset:offset + 64] = b"\xff" * 64  # page 2's compressed strip damaged
    path.write_bytes(bytes(data))
    out = tmp_path / "out"
    result = invoke("correlate", path, "-o", out, *OPTIONS)
    assert result.exit_code == 2 and "Traceback" not in result.output
    lines = result.stderr.strip().splitlines()
    assert lines[0].startswith(f"{path}#2: frame 2 of {path} cannot be decoded"), lines
    assert lines[-1].startswith("Error: 1 of 3 images could not be measured")
    assert (out / "damaged_1.npz").exists() and (out / "damaged_3.npz").exists()
    assert not (out / "damaged_2.npz").exists()
    # the same damaged page as the reference: one sentence, nothing written
    one_sentence(invoke("correlate", path, "--reference", "2", "-o", tmp_path / "ref2"),
                 f"frame 2 of {path} cannot be decoded")
    assert not (tmp_path / "ref2").exists() or not any((tmp_path / "ref2").iterdir())


def test_a_truncated_clip_fails_its_missing_frames(clip, tmp_path):
    path, _ = clip
    data = path.read_bytes()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(data[:int(len(data) * 0.75)])
    frames = container_frames(cut)
    assert len(frames) == 4  # the container's count
    outcomes = []
    for frame in frames:
        try:
            frame.read()
            outcomes.append("ok")
        except Exception as exc:  # noqa: BLE001
            outcomes.append(str(exc))
    assert outcomes[0] == "ok" and outcomes[-1].startswith(f"frame 3 of {cut} cannot be decoded"), outcomes


def test_colour_frames_become_gray_as_still_images_do(tmp_path):
    import cv2

    from dicpipe.io.images import read_image

    if video_codec() != "FFV1":
        pytest.skip("this OpenCV writes no lossless codec, so a frame and a PNG cannot hold the same pixels")
    rng = np.random.default_rng(3)
    colour = (rng.random((48, 64, 3)) * 255).astype(np.uint8)
    cv2.imwrite(str(tmp_path / "still.png"), colour)
    path = write_avi(tmp_path / "colour.avi", [colour, colour], colour=True)
    with pytest.warns(UserWarning, match="colour"):
        frame = container_frames(path)[1].read()
    with pytest.warns(UserWarning, match="colour"):
        still = read_image(tmp_path / "still.png")
    np.testing.assert_array_equal(frame.data, still.data)


def test_bad_frame_choices_are_one_sentence(clip, tmp_path):
    path, _ = clip
    one_sentence(invoke("correlate", path, "--reference", "4", "-o", tmp_path / "o"), "holds frames 0 to 3")
    one_sentence(invoke("correlate", path, "--reference", "3", "-o", tmp_path / "o"), "is the last frame")
    one_sentence(invoke("correlate", path, path, "-o", tmp_path / "o"), "is the whole sequence")
    still = tmp_path / "still.tif"
    tifffile.imwrite(still, np.zeros((20, 20), np.uint8))
    one_sentence(invoke("correlate", still, "--reference", "1", "-o", tmp_path / "o"), "--reference picks")
    one_sentence(invoke("correlate", still, "-o", tmp_path / "o"), "Give the deformed image(s)")
    garbage = tmp_path / "garbage.avi"
    garbage.write_bytes(b"not a video" * 10)
    one_sentence(invoke("correlate", garbage, "-o", tmp_path / "o"), "cannot be opened")


def test_expand_inputs_keeps_image_files_as_they_were(tmp_path):
    still = tmp_path / "a.tif"
    tifffile.imwrite(still, np.zeros((20, 20), np.uint8))
    reference, deformed, from_container = expand_inputs(still, [still])
    assert not from_container and deformed[0].stem == "a" and str(deformed[0]) == str(still)
    assert deformed[0].record() == {"path": str(still), "sha256": deformed[0].identity()}


def test_real_dogbone_frames_as_a_stack_and_a_clip_give_the_pair_results(realdata, tmp_path):
    folder = realdata / "mudic_tensile_dogbone"
    names = ["ut_151.tif", "ut_170.tif", "ut_190.tif"]
    # 870 of the 871 columns: OpenCV's FFV1 writer keeps an even width
    pages = [tifffile.imread(folder / name)[:, :870] for name in names]
    for name, page in zip(names, pages):
        tifffile.imwrite(tmp_path / name, page)
    tifffile.imwrite(tmp_path / "dog.tif", np.stack(pages), photometric="minisblack")
    if video_codec() != "FFV1":
        pytest.skip("this OpenCV writes no lossless codec: a clip would not hold the frames' grey levels")
    write_avi(tmp_path / "dog.avi", pages)
    roi = ("--subset-size", "31", "--step", "20", "--roi", "316,209,524,1056", "--quiet")  # docs/real-data.md
    assert invoke("correlate", tmp_path / names[0], tmp_path / names[2], "-o", tmp_path / "pair.npz",
                  *roi).exit_code == 0
    pair = load_result(tmp_path / "pair.npz")
    measured = {}
    for name in ("dog.tif", "dog.avi"):
        out = tmp_path / name.replace(".", "_")
        result = invoke("correlate", tmp_path / name, "-o", out, *roi)
        assert result.exit_code == 0, result.output
        measured[name] = frame = load_result(out / "dog_2.npz")
        # the pair's numbers (rigid v about -51 px, docs/real-data.md); the sequence seeds frame 2 from
        # frame 1, so the iterations stop elsewhere: measured max difference 1.0e-6 px
        np.testing.assert_array_equal(frame.valid, pair.valid)
        np.testing.assert_allclose(frame.v[frame.valid], pair.v[pair.valid], rtol=0, atol=1e-5)
        np.testing.assert_allclose(frame.u[frame.valid], pair.u[pair.valid], rtol=0, atol=1e-5)
        assert -60 < float(np.median(frame.v[frame.valid])) < -45
    # the stack and the lossless clip hold the same pixels: the same numbers exactly
    np.testing.assert_array_equal(container_frames(tmp_path / "dog.avi")[2](), pages[2].astype(np.float32))
    np.testing.assert_array_equal(measured["dog.tif"].v, measured["dog.avi"].v)


def test_frames_are_decoded_lazily_one_at_a_time_in_order(clip, tmp_path, monkeypatch):
    import dicpipe.io.frames as frames_module

    path, _ = clip
    decoded = []
    real = frames_module.read_video_frame

    def counting(file, index):
        decoded.append(index)
        return real(file, index)

    monkeypatch.setattr(frames_module, "read_video_frame", counting)
    found = container_frames(path)
    assert decoded == []  # listing the frames decodes none
    result = invoke("correlate", path, "-o", tmp_path / "out", *OPTIONS)
    assert result.exit_code == 0, result.output
    assert decoded == [0, 1, 2, 3] and len(found) == 4  # each frame once, when its turn comes


def test_mp4_frames_read_out_of_order_are_the_frames_read_in_order(tmp_path):
    import cv2

    rng = np.random.default_rng(0)
    base = (rng.random((64, 80)) * 255).astype(np.uint8)
    path = tmp_path / "clip.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10, (80, 64), isColor=False)
    if not writer.isOpened():
        pytest.skip("this OpenCV writes no MPEG-4 video")
    for k in range(40):  # a lossy codec with predicted frames: out of order needs a seek and decoding forward
        writer.write(np.roll(base, k, axis=1))
    writer.release()
    frames = container_frames(path)
    in_order = [frame() for frame in frames]
    for index in (31, 2, 39, 17, 18, 0, 25):
        np.testing.assert_array_equal(frames[index](), in_order[index])
