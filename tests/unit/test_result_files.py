"""The one result/strain loader: the whole schema checked once, other files named, never a pickle."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from dicpipe.cli.main import app
from dicpipe.errors import InputFileError
from dicpipe.fields import DisplacementField, StrainField
from dicpipe.io.fieldfiles import load_result, load_strain, save_result, save_strain
from tests._cli import one_sentence

SHAPE = (3, 4)


def good_arrays() -> dict[str, np.ndarray]:
    y, x = np.mgrid[10:40:10, 10:50:10].astype(float)
    rng = np.random.default_rng(0)
    arrays = {"x": x, "y": y, "u": rng.random(SHAPE), "v": rng.random(SHAPE), "valid": np.ones(SHAPE, bool),
              "status": np.zeros(SHAPE, np.int8), "zncc": np.ones(SHAPE), "iterations": np.ones(SHAPE, np.int16),
              "meta": np.array(json.dumps({"schema": "dicpipe.result/1", "method": "extended",
                                           "options": {"subset_size": 21, "step": 10}}))}
    for name in ("dudx", "dudy", "dvdx", "dvdy"):
        arrays[name] = np.zeros(SHAPE)
    return arrays


def write(tmp_path, arrays, name="r.npz"):
    path = tmp_path / name
    with open(path, "wb") as handle:
        np.savez(handle, **arrays)
    return path


def test_a_good_file_loads(tmp_path):
    field = load_result(write(tmp_path, good_arrays()))
    assert field.u.shape == SHAPE and field.gradients is not None and field.meta["method"] == "extended"


MALFORMED = {
    "status of the wrong shape": ({"status": np.zeros((2, 2), np.int8)}, "array status of shape (2, 2)"),
    "zncc of the wrong shape": ({"zncc": np.ones(5)}, "array zncc of shape (5,)"),
    "gradient of the wrong shape": ({"dvdy": np.zeros((4, 3))}, "array dvdy of shape (4, 3)"),
    "extra of the wrong shape": ({"d2udx2": np.zeros((1, 1))}, "array d2udx2"),
    "iterations of the wrong shape": ({"iterations": np.ones((3, 5), np.int16)}, "array iterations"),
    "status as text": ({"status": np.full(SHAPE, "ok")}, "array status of type <U2"),
    "u as complex": ({"u": np.zeros(SHAPE, complex)}, "array u of type complex128"),
    "status out of range": ({"status": np.full(SHAPE, 1000, np.int32)}, "status codes outside -128..127"),
    "valid not boolean": ({"valid": np.full(SHAPE, 3)}, "values other than 0 and 1"),
    "x of one dimension": ({"x": np.arange(12.0)}, "x of shape (12,)"),
    "NaN position": ({"x": np.full(SHAPE, np.nan)}, "NaN or infinite point positions in x"),
    "valid point without a value": ({"u": np.full(SHAPE, np.nan)}, "NaN or infinite u values at points marked valid"),
    "meta not JSON": ({"meta": np.array("{nope")}, "meta string that is not valid JSON"),
    "meta a list": ({"meta": np.array("[1, 2]")}, "meta that is not a JSON object"),
    "meta an array": ({"meta": np.arange(3)}, "meta of type int64 and shape (3,)"),
    "meta options a number": ({"meta": np.array('{"options": 3}')}, "meta whose 'options' is not an object"),
    "meta of a strain file": ({"meta": np.array('{"schema": "dicpipe.strain/1"}')}, "schema 'dicpipe.strain/1'"),
    "meta image shape bad": ({"meta": np.array('{"image_shape": [0, "a"]}')}, "image_shape"),
    "unknown array": ({"bogus": np.zeros(SHAPE)}, "arrays that a result file does not have (bogus)"),
}


@pytest.mark.parametrize("case", list(MALFORMED))
def test_a_malformed_result_is_refused_in_one_sentence(tmp_path, case):
    change, fragment = MALFORMED[case]
    arrays = {**good_arrays(), **change}
    with pytest.raises(InputFileError) as info:
        load_result(write(tmp_path, arrays))
    assert fragment in str(info.value)
    assert str(info.value).count(". ") == 0 and str(info.value).endswith(".")


def test_half_the_gradients_and_missing_arrays(tmp_path):
    arrays = good_arrays()
    del arrays["dudx"]
    with pytest.raises(InputFileError, match="has the gradients dudy, dvdx, dvdy but not dudx"):
        load_result(write(tmp_path, arrays))
    del arrays["valid"]
    with pytest.raises(InputFileError, match="lacks the arrays valid"):
        load_result(write(tmp_path, arrays))


def test_a_pickled_array_is_never_loaded(tmp_path):
    arrays = {**good_arrays(), "meta": np.array([{"a": 1}], dtype=object)}
    with pytest.raises(InputFileError, match="object \\(pickled\\) array, which dicpipe never loads") as info:
        load_result(write(tmp_path, arrays))
    assert "allow_pickle" not in str(info.value)


def test_other_files_are_named_by_what_they_are(tmp_path):
    import cv2

    (tmp_path / "truth.json").write_text(json.dumps({"schema": "dicpipe.truth/1"}))
    cv2.imwrite(str(tmp_path / "image.png"), np.zeros((4, 4), np.uint8))
    (tmp_path / "table.csv").write_text("x_px,u_px\n0,1\n")
    (tmp_path / "empty.npz").write_bytes(b"")
    np.save(tmp_path / "one.npy", np.zeros(3))
    strain = StrainField(x=good_arrays()["x"], y=good_arrays()["y"], exx=np.zeros(SHAPE), eyy=np.zeros(SHAPE),
                         gxy=np.zeros(SHAPE), valid=np.ones(SHAPE, bool))
    save_strain(tmp_path / "s.npz", strain)
    result = write(tmp_path, good_arrays())
    expected = {"truth.json": "is a dicpipe truth sidecar", "image.png": "is a PNG image",
                "table.csv": "is a CSV table", "empty.npz": "is an empty file",
                "one.npy": "is a single NumPy array (.npy)", "s.npz": "is a strain file (of dicpipe strain), not the"}
    for name, fragment in expected.items():
        with pytest.raises(InputFileError, match="not the .npz result of dicpipe correlate") as info:
            load_result(tmp_path / name)
        assert fragment in str(info.value), str(info.value)
    with pytest.raises(InputFileError, match="is a result file .* not the .npz strain file"):
        load_strain(result)
    with pytest.raises(InputFileError, match="is a folder"):
        load_result(tmp_path)


runner = CliRunner()


def test_every_command_refuses_a_malformed_result(tmp_path):
    bad = write(tmp_path, {**good_arrays(), "zncc": np.ones(2)}, name="bad.npz")
    for args in (["score", bad, "-t", "translation:u=0,v=0"], ["strain", bad, "-o", tmp_path / "s.npz"],
                 ["export", bad, "-o", tmp_path / "e.csv"],
                 ["score", write(tmp_path, good_arrays()), "-t", "none", "--noise-floor", bad]):
        one_sentence(runner.invoke(app, [str(a) for a in args]), "array zncc of shape (2,)")
    one_sentence(runner.invoke(app, ["score", str(tmp_path / "r.npz"), "-t", "none", "-s", str(bad)]),
                 "bad.npz is a result file (of dicpipe correlate), not the .npz strain file")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.npz", "r.npz"]


def test_swapped_score_arguments_say_what_each_file_is(tmp_path):
    result = write(tmp_path, good_arrays())
    sidecar = tmp_path / "truth.json"
    sidecar.write_text(json.dumps({"schema": "dicpipe.truth/1"}))
    one_sentence(runner.invoke(app, ["score", str(sidecar), "-t", str(result)]),
                 "truth.json is a dicpipe truth sidecar", "not the .npz result of dicpipe correlate")
    one_sentence(runner.invoke(app, ["score", str(result), "-t", str(result)]),
                 "is a result file (of dicpipe correlate), not a truth", "table:FILE.csv", "translation:")
    table = tmp_path / "t.csv"
    table.write_text("x_px,u_px\n0,1\n")
    one_sentence(runner.invoke(app, ["score", str(result), "-t", str(table)]), f"table:{table}")


def test_a_short_row_in_a_truth_table_is_called_a_short_row(tmp_path):
    result = write(tmp_path, good_arrays())
    table = tmp_path / "t.csv"
    table.write_text("x_px,u_px\n0,1\n20\n60,1\n")
    one_sentence(runner.invoke(app, ["score", str(result), "-t", f"table:{table}"]),
                 "a short row: data row 2 has 1 cells under a header of 2")
    table.write_text("x_px,u_px\n0,1\n20,one\n60,1\n")
    one_sentence(runner.invoke(app, ["score", str(result), "-t", f"table:{table}"]),
                 "data row 2, column u_px holds 'one', which is not a number")


def test_round_trip_of_the_writer_passes_the_checks(tmp_path):
    arrays = good_arrays()
    field = DisplacementField(x=arrays["x"], y=arrays["y"], u=arrays["u"], v=arrays["v"], valid=arrays["valid"],
                              status=arrays["status"], zncc=arrays["zncc"], iterations=arrays["iterations"],
                              gradients=None, meta={"method": "basic"})
    save_result(tmp_path / "w.npz", field)
    assert load_result(tmp_path / "w.npz").meta["schema"] == "dicpipe.result/1"
