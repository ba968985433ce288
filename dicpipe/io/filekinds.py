"""What a file is, from its first bytes: for messages that say what was given and what was expected.

A user who swaps two arguments (``dicpipe score truth.json -t r.npz``) or gives an image
where a result is expected should hear "truth.json is a dicpipe truth sidecar (JSON), not
a result file", not a decoder's complaint. :func:`describe_file` names the kind of any
file dicpipe reads or writes, without trusting its suffix.
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path

_MAGIC = (
    (b"II*\x00", "a TIFF image"),
    (b"MM\x00*", "a TIFF image"),
    (b"II+\x00", "a BigTIFF image"),
    (b"MM\x00+", "a BigTIFF image"),
    (b"\x89PNG\r\n\x1a\n", "a PNG image"),
    (b"\xff\xd8\xff", "a JPEG image"),
    (b"BM", "a BMP image"),
    (b"\x93NUMPY", "a single NumPy array (.npy), not an .npz archive"),
    (b"MATLAB 5.0", "a MATLAB .mat file"),
    (b"# vtk", "a VTK file"),
    (b"%PDF", "a PDF document"),
    (b"\x1f\x8b", "a gzip file"),
)

_JSON_SCHEMAS = {
    "dicpipe.truth/1": "a dicpipe truth sidecar (JSON, truth.json of dicpipe simulate)",
    "dicpipe.score/1": "a dicpipe score report (JSON)",
}

# array names that tell one kind of dicpipe .npz from another
_STRAIN_ARRAYS = {"exx", "eyy", "gxy"}
_RESULT_ARRAYS = {"x", "y", "u", "v", "valid"}
_DENSE_TRUTH_ARRAYS = {"u", "v", "dudx", "dudy", "dvdx", "dvdy"}


def _json_kind(head: bytes, path: Path) -> str | None:
    if not head.lstrip()[:1] in (b"{", b"["):
        return None
    try:
        value = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError):
        return "a text file that starts like JSON but is not valid JSON"
    if isinstance(value, dict):
        schema = value.get("schema")
        if isinstance(schema, str):
            return _JSON_SCHEMAS.get(schema, f"a JSON file of schema {schema!r}")
        if "images" in value and "reference" in value:
            return "a dicpipe sequence summary (JSON, sequence.json)"
        return "a JSON file"
    return "a JSON file (not an object)"


def npz_kind(names: set[str]) -> str:
    """Name the kind of a dicpipe ``.npz`` archive from the arrays it holds."""
    if _STRAIN_ARRAYS <= names:
        return "a strain file (of dicpipe strain)"
    if _RESULT_ARRAYS <= names:
        return "a result file (of dicpipe correlate)"
    if _DENSE_TRUTH_ARRAYS <= names and not {"x", "y"} & names:
        return "a dense truth file (truth.npz of dicpipe simulate)"
    return "an .npz archive of other arrays"


def _zip_kind(path: Path) -> str:
    try:
        with zipfile.ZipFile(path) as archive:
            members = archive.namelist()
    except (OSError, zipfile.BadZipFile, EOFError, ValueError):
        return "a damaged zip archive"
    if members and all(name.endswith(".npy") for name in members):
        return npz_kind({name[:-4] for name in members})
    return "a zip archive that is not an .npz file"


def _as_text(head: bytes) -> str | None:
    """``head`` decoded as UTF-8 text (its last character may be cut), or None for binary data."""
    if b"\x00" in head:
        return None
    for cut in range(4):
        try:
            return head[:len(head) - cut].decode("utf-8")
        except UnicodeDecodeError:
            continue
    return None


def describe_file(path: str | os.PathLike) -> str:
    """A few words saying what ``path`` holds, judged by its bytes (e.g. ``"a PNG image"``).

    Parameters
    ----------
    path : path-like
        An existing file.

    Returns
    -------
    str
        An indefinite noun phrase: ``"a TIFF image"``, ``"a dicpipe truth sidecar ..."``,
        ``"a result file (of dicpipe correlate)"``, ``"an empty file"``, ``"a CSV or text
        file"``, ``"a binary file of unknown kind"``.
    """
    path = Path(path)
    try:
        with open(path, "rb") as handle:
            head = handle.read(512)
    except OSError as exc:
        return f"a file that cannot be read ({exc.strerror or exc})"
    if not head:
        return "an empty file"
    if head.startswith(b"PK\x03\x04") or head.startswith(b"PK\x05\x06"):
        return _zip_kind(path)
    for magic, kind in _MAGIC:
        if head.startswith(magic):
            return kind
    json_kind = _json_kind(head, path)
    if json_kind is not None:
        return json_kind
    text = _as_text(head)
    if text is None:
        return "a binary file of unknown kind"
    first = text.splitlines()[0] if text.splitlines() else ""
    if "," in first:
        return "a CSV table"
    return "a text file"
