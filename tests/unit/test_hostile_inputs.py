"""Hostile input for every reader: it succeeds or raises dicpipe's one-sentence error, nothing else.

Property-based (hypothesis): arbitrary and malformed bytes, arrays, JSON, tables, masks and
formulas go to the readers of images, sidecars, truth tables and descriptions, result and
strain files, masks and expressions. Whatever comes in, the outcome is a value or a
:class:`~dicpipe.errors.DicpipeError` whose message is one line; never another exception
(a traceback for the user). Examples are few and there is no deadline: the suite is fast
and does not depend on the machine's speed.
"""

from __future__ import annotations

import io
import json
import os
import string
import struct
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, assume, example, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from hypothesis.extra import numpy as hnp  # noqa: E402

from dicpipe.errors import DicpipeError  # noqa: E402

# A fixed, modest set of examples by default (fast, the same on every run); a deeper random search
# with DICPIPE_HYPOTHESIS_EXAMPLES=2000, say.
_DEEP = os.environ.get("DICPIPE_HYPOTHESIS_EXAMPLES")
SETTINGS = settings(max_examples=int(_DEEP) if _DEEP else 60, deadline=None, derandomize=not _DEEP,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


def outcome(function, *args, **kwargs):
    """Call ``function``; a DicpipeError is a fine answer if it is one line, anything else fails."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            return function(*args, **kwargs)
        except DicpipeError as exc:
            message = str(exc)
            assert message and "\n" not in message and "Traceback" not in message, message
            return exc


# --------------------------------------------------------------------------- byte soups

MAGIC = [b"", b"II*\x00", b"MM\x00*", b"\x89PNG\r\n\x1a\n", b"\xff\xd8\xff", b"BM", b"PK\x03\x04", b"\x93NUMPY",
         b"{", b"MATLAB 5.0", b"# vtk"]


@st.composite
def hostile_bytes(draw):
    """Bytes that start like a known format (or not), then garbage."""
    head = draw(st.sampled_from(MAGIC))
    return head + draw(st.binary(max_size=300))


def scratch(tmp_path_factory, name: str) -> Path:
    return tmp_path_factory.mktemp("hostile") / name


@SETTINGS
@given(data=hostile_bytes(), suffix=st.sampled_from([".tif", ".png", ".jpg", ".bmp", ".tiff", ".gif"]))
def test_image_reader_on_arbitrary_bytes(tmp_path_factory, data, suffix):
    from dicpipe.io.images import read_image

    path = scratch(tmp_path_factory, "image" + suffix)
    path.write_bytes(data)
    outcome(read_image, path)


image_arrays = hnp.arrays(
    dtype=st.sampled_from([np.uint8, np.uint16, np.int16, np.int32, np.float32, np.float64, np.bool_, np.uint32]),
    shape=hnp.array_shapes(min_dims=1, max_dims=4, min_side=1, max_side=6))


@SETTINGS
@given(array=image_arrays)
def test_image_reader_on_arbitrary_tiff_arrays(tmp_path_factory, array):
    import tifffile

    from dicpipe.io.images import read_image

    path = scratch(tmp_path_factory, "array.tif")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            tifffile.imwrite(path, array)
    except Exception:  # noqa: BLE001 - an array that tifffile itself cannot write is not a test case
        assume(False)
    image = outcome(read_image, path)
    if not isinstance(image, DicpipeError):
        assert image.data.dtype == np.float32 and image.data.ndim == 2 and np.all(np.isfinite(image.data))


@SETTINGS
@given(width=st.integers(0, 2**32 - 1), height=st.integers(0, 2**32 - 1),
       bits=st.sampled_from([1, 8, 16, 32, 64, 128]), fmt=st.sampled_from([1, 2, 3, 4]))
def test_image_reader_on_tiff_headers_declaring_any_size(tmp_path_factory, width, height, bits, fmt):
    from dicpipe.io.images import read_image
    from tests.integration.test_bad_input import tiny_tiff_declaring

    path = tiny_tiff_declaring(scratch(tmp_path_factory, "header.tif"), width, height, bits=bits, sample_format=fmt)
    outcome(read_image, path)  # never an allocation of the declared size: the file has no pixels


@SETTINGS
@given(data=hostile_bytes())
def test_describe_file_names_any_bytes(tmp_path_factory, data):
    from dicpipe.io.filekinds import describe_file

    path = scratch(tmp_path_factory, "thing")
    path.write_bytes(data)
    kind = describe_file(path)
    assert isinstance(kind, str) and kind.startswith(("a ", "an "))


# --------------------------------------------------------------------------- sidecars and truth

json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-10**6, 10**6) | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=12),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=5),
    max_leaves=20)


@st.composite
def sidecar_like(draw):
    """A dicpipe.truth/1 sidecar with some keys removed, retyped or replaced."""
    sidecar = json.loads(json.dumps(_SIDECAR))
    for _ in range(draw(st.integers(0, 4))):
        path = draw(st.sampled_from(_SIDECAR_PATHS))
        node = sidecar
        for part in path[:-1]:
            node = node.get(part) if isinstance(node, dict) else None
        if isinstance(node, dict):
            if draw(st.booleans()):
                node.pop(path[-1], None)
            else:
                node[path[-1]] = draw(json_values)
    return sidecar


def _paths(node, prefix=()):
    if isinstance(node, dict):
        for key, value in node.items():
            yield prefix + (key,)
            yield from _paths(value, prefix + (key,))


_SIDECAR = json.loads((Path(__file__).resolve().parents[2] / "sample_data" / "truth.json").read_text())
_SIDECAR_PATHS = sorted(_paths(_SIDECAR))


@SETTINGS
@given(sidecar=sidecar_like())
def test_sidecar_reader_and_truth_on_damaged_sidecars(tmp_path_factory, sidecar):
    from dicpipe.io.sidecar import field_from_sidecar, read_sidecar
    from dicpipe.score.truth import read_truth

    path = scratch(tmp_path_factory, "truth.json")
    path.write_text(json.dumps(sidecar))
    read = outcome(read_sidecar, path)
    if not isinstance(read, DicpipeError):
        outcome(field_from_sidecar, read)
    truth = outcome(read_truth, str(path))
    if not isinstance(truth, DicpipeError):
        outcome(truth.evaluate, np.array([[10.0, 20.5]]), np.array([[3.0, 40.0]]))


@SETTINGS
@given(data=hostile_bytes() | st.builds(lambda v: json.dumps(v).encode(), json_values))
def test_sidecar_reader_on_arbitrary_bytes(tmp_path_factory, data):
    from dicpipe.io.sidecar import read_sidecar
    from dicpipe.score.truth import read_truth

    path = scratch(tmp_path_factory, "truth.json")
    path.write_bytes(data)
    outcome(read_sidecar, path)
    outcome(read_truth, str(path))


cells = st.one_of(st.sampled_from(["", "nan", "inf", "-1", "0", "1e300", "x", "1,2", '"q"', " 3 "]),
                  st.floats(allow_nan=True).map(repr), st.text(alphabet=string.printable, max_size=6))
headers = st.lists(st.sampled_from(["x_px", "y_px", "x", "u_px", "v_px", "u", "v", "exx", "eyy", "file", "u0_px",
                                    "dudx", "u_L1_px", "u_L3_px", "y_deformed_px", "exx_microstrain", "junk", ""]),
                   min_size=1, max_size=5)


@SETTINGS
@given(header=headers, rows=st.lists(st.lists(cells, min_size=0, max_size=6), max_size=6),
       options=st.sampled_from(["", ",u=u_px", ",v=nope", ",exx=exx", ",bogus=1", ",u=u_L3_px,v=v_px"]))
def test_truth_tables_of_any_shape_and_content(tmp_path_factory, header, rows, options):
    from dicpipe.score.truth import read_truth

    path = scratch(tmp_path_factory, "truth.csv")
    text = "\n".join([",".join(header)] + [",".join(row) for row in rows]) + "\n"
    path.write_text(text, encoding="utf-8")
    meta = {"inputs": {"deformed": {"path": "frames/def_L3.tif"}}}
    truth = outcome(read_truth, f"table:{path}{options}", result_meta=meta)
    if not isinstance(truth, DicpipeError):
        outcome(truth.evaluate, np.array([[0.0, 5.0]]), np.array([[0.0, 5.0]]))


@SETTINGS
@given(spec=st.one_of(st.text(max_size=40),
                      st.builds(lambda n, p: f"{n}:{p}", st.sampled_from(["translation", "affine", "rotation",
                                                                          "sinusoid", "cantilever", "expression",
                                                                          "nosuch", "table"]),
                                st.text(alphabet="uvxyz=,.0123456789e-+*()[]", max_size=30))))
def test_truth_descriptions_of_any_text(spec):
    from dicpipe.score.truth import read_truth

    truth = outcome(read_truth, spec, image_size=(64, 48))
    if not isinstance(truth, DicpipeError):
        outcome(truth.evaluate, np.array([[1.0, 30.0]]), np.array([[2.0, 40.0]]))


# --------------------------------------------------------------------------- expressions

expression_text = st.text(alphabet="xy0123456789.e+-*/() ,_pisncoqrtlgahbj", max_size=60)


@SETTINGS
@given(u=expression_text, v=st.sampled_from(["0", "y", "1/(x-x)", "sqrt(-1)", "x**1e6", "9" * 400]))
@example(u="x", v="9" * 400)  # an integer too large for a float
@example(u="+".join(["x"] * 101), v="0")  # nested past the limit
def test_expressions_of_any_text(u, v):
    from dicpipe.simulate.fields import make_field

    field = outcome(make_field, "expression", {"u": u, "v": v}, width=32, height=24)
    if not isinstance(field, DicpipeError):
        values = field.evaluate(np.array([[0.0, 31.0]]), np.array([[0.0, 23.0]]))
        assert values.u.shape == (1, 2)


# --------------------------------------------------------------------------- result and strain files

NAMES = ["x", "y", "u", "v", "valid", "status", "zncc", "iterations", "meta", "dudx", "dudy", "dvdx", "dvdy",
         "d2udx2", "model_error_u", "exx", "eyy", "gxy", "exy", "other"]
arrays = hnp.arrays(dtype=st.sampled_from([np.float64, np.float32, np.int8, np.int64, np.bool_, np.uint16,
                                           np.complex64, np.dtype("U3"), np.dtype("S2")]),
                    shape=hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=4))


def good_result_arrays():
    y, x = np.mgrid[0:3, 0:4].astype(float)
    return {"x": x, "y": y, "u": np.zeros((3, 4)), "v": np.zeros((3, 4)), "valid": np.ones((3, 4), bool),
            "status": np.zeros((3, 4), np.int8), "zncc": np.ones((3, 4)), "iterations": np.ones((3, 4), np.int16),
            "meta": np.array('{"schema": "dicpipe.result/1"}')}


@SETTINGS
@given(changes=st.dictionaries(st.sampled_from(NAMES), arrays | st.none(), max_size=4),
       meta=st.none() | json_values.map(json.dumps) | st.text(max_size=10))
def test_result_and_strain_loaders_on_damaged_archives(tmp_path_factory, changes, meta):
    from dicpipe.io.fieldfiles import load_result, load_strain

    content = good_result_arrays()
    for name, value in changes.items():
        if value is None:
            content.pop(name, None)
        else:
            content[name] = value
    if meta is not None:
        content["meta"] = np.array(meta)
    path = scratch(tmp_path_factory, "r.npz")
    with open(path, "wb") as handle:
        np.savez(handle, **content)
    field = outcome(load_result, path)
    if not isinstance(field, DicpipeError):
        from dicpipe.export import to_csv_text
        from dicpipe.strain import compute_strain

        assert field.u.shape == field.x.shape == field.status.shape
        outcome(compute_strain, field, method="differentiate", window=3)
        outcome(to_csv_text, field)
    outcome(load_strain, path)


@SETTINGS
@given(data=hostile_bytes(), pickled=st.booleans())
def test_result_loader_on_arbitrary_bytes_and_pickles(tmp_path_factory, data, pickled):
    from dicpipe.io.fieldfiles import load_result

    path = scratch(tmp_path_factory, "r.npz")
    if pickled:  # a valid zip of .npy members, one of them an object array
        buffer = io.BytesIO()
        np.save(buffer, np.array([{"a": data}], dtype=object), allow_pickle=True)
        with zipfile.ZipFile(path, "w") as archive:
            archive.writestr("x.npy", buffer.getvalue())
            archive.writestr("u.npy", data)
    else:
        path.write_bytes(data)
    assert isinstance(outcome(load_result, path), DicpipeError)


# --------------------------------------------------------------------------- masks


@SETTINGS
@given(mask=hnp.arrays(dtype=st.sampled_from([np.uint8, np.uint16, np.float32, np.bool_]),
                       shape=st.sampled_from([(64, 64), (64, 63), (1, 64), (64, 64, 3)]),
                       elements=st.integers(0, 1)))
def test_masks_of_any_content_and_shape(tmp_path_factory, mask):
    import tifffile

    from dicpipe.correlate.roi import read_mask_file

    path = scratch(tmp_path_factory, "mask.tif")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        tifffile.imwrite(path, mask)
    read = outcome(read_mask_file, path, (64, 64))
    if not isinstance(read, DicpipeError):
        assert read.shape == (64, 64) and read.data.any()


def test_a_header_declaring_a_huge_png_or_bmp_is_refused_before_decoding(tmp_path):
    from dicpipe.io.images import read_image

    bmp = tmp_path / "huge.bmp"
    bmp.write_bytes(b"BM" + b"\0" * 16 + struct.pack("<ii", 70000, -70000) + b"\0" * 30)
    assert "declares 70000 x 70000 px" in str(outcome(read_image, bmp))
