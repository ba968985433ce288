"""The ground-truth sidecar of a simulated pair (``truth.json``, schema ``dicpipe.truth/1``).

It holds everything needed to recompute the true displacement and gradients at any
point (docs/conventions.md): the image size and bit depth, the field's name and fully
resolved parameters (for the cantilever these include the physical-to-pixel
mapping and the magnification), the speckle and camera parameters, the seed, the
paper's minimum subset size ``ss_min``, the names and SHA-256 of both images and
the dicpipe version. :func:`field_from_sidecar` rebuilds the analytic model.
"""

from __future__ import annotations

import copy
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from dicpipe.errors import DicpipeError, SidecarError
from dicpipe.io.atomic import atomic_outputs, check_outputs
from dicpipe.io.images import sha256_file, write_tiff
from dicpipe.simulate.fields import make_field

SIDECAR_SCHEMA = "dicpipe.truth/1"
#: File names of the sidecar and of the optional dense truth in a simulated pair's folder.
SIDECAR_NAME = "truth.json"
DENSE_TRUTH_NAME = "truth.npz"

# Keys every sidecar must have (nested keys as "a.b").
_REQUIRED = ("schema", "image.width", "image.height", "image.bit_depth", "field.name", "field.params",
             "speckle", "camera", "seed", "ss_min", "files.reference.name", "files.reference.sha256",
             "files.deformed.name", "files.deformed.sha256", "dicpipe_version")


def _clean(value: Any) -> Any:
    """Make NumPy scalars and tuples plain JSON values; reject NaN and infinity."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        msg = f"cannot store the non-finite number {value} in a sidecar"
        raise ValueError(msg)
    return value


def write_sidecar(path: str | os.PathLike, sidecar: dict) -> None:
    """Write a sidecar as indented, key-sorted JSON, atomically.

    Parameters
    ----------
    path : path-like
        Target file (usually ``truth.json``).
    sidecar : dict
        The sidecar; it must have ``"schema": "dicpipe.truth/1"``.

    Raises
    ------
    SidecarError
        If the dict lacks required keys or holds values JSON cannot store.
    """
    _validate(sidecar, str(path))
    try:
        text = json.dumps(_clean(sidecar), indent=2, sort_keys=True, allow_nan=False) + "\n"
    except (TypeError, ValueError) as exc:
        msg = f"Sidecar {path} cannot be written as JSON ({exc})."
        raise SidecarError(msg) from None
    with atomic_outputs([path]) as (tmp,):
        Path(tmp).write_text(text, encoding="utf-8")


def _lookup(sidecar: dict, dotted: str) -> Any:
    node: Any = sidecar
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            raise KeyError(dotted)
        node = node[part]
    return node


def _validate(sidecar: Any, where: str) -> None:
    if not isinstance(sidecar, dict):
        msg = f"Sidecar {where} is not a JSON object."
        raise SidecarError(msg)
    schema = sidecar.get("schema")
    if schema != SIDECAR_SCHEMA:
        msg = f"Sidecar {where} has schema {schema!r}; dicpipe reads {SIDECAR_SCHEMA!r}."
        raise SidecarError(msg)
    for key in _REQUIRED:
        try:
            _lookup(sidecar, key)
        except KeyError:
            msg = f"Sidecar {where} lacks the key {key!r} that schema {SIDECAR_SCHEMA} requires."
            raise SidecarError(msg) from None
    width, height = sidecar["image"]["width"], sidecar["image"]["height"]
    if not (isinstance(width, int) and isinstance(height, int) and width > 0 and height > 0):
        msg = f"Sidecar {where} has image size {width!r} x {height!r}; positive integers are needed."
        raise SidecarError(msg)
    if not isinstance(sidecar["field"]["params"], dict):
        msg = f"Sidecar {where} has field params that are not a JSON object."
        raise SidecarError(msg)
    if not isinstance(sidecar["field"]["name"], str):
        msg = f"Sidecar {where} has a field name that is not a string ({sidecar['field']['name']!r})."
        raise SidecarError(msg)


def read_sidecar(path: str | os.PathLike) -> dict:
    """Read and check a sidecar.

    Raises
    ------
    SidecarError
        If the file is missing or unreadable, is not JSON, or does not follow the
        schema ``dicpipe.truth/1``.
    """
    path = Path(path)
    if not path.is_file():
        msg = f"Sidecar {path} does not exist or is not a file."
        raise SidecarError(msg)
    try:
        sidecar = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        msg = f"Sidecar {path} cannot be read ({exc})."
        raise SidecarError(msg) from None
    except json.JSONDecodeError as exc:
        msg = f"Sidecar {path} is not valid JSON (line {exc.lineno}: {exc.msg})."
        raise SidecarError(msg) from None
    _validate(sidecar, str(path))
    return sidecar


def field_from_sidecar(sidecar: dict):
    """Rebuild the analytic displacement model a sidecar describes.

    Returns
    -------
    model
        As :func:`dicpipe.simulate.fields.make_field` gives it; ``model.evaluate(x, y)``
        is the truth at reference pixel coordinates.

    Raises
    ------
    SidecarError
        If the sidecar's field cannot be rebuilt (unknown name, bad parameters).
    """
    _validate(sidecar, "(in memory)")
    field = sidecar["field"]
    try:
        return make_field(field["name"], field["params"], width=sidecar["image"]["width"],
                          height=sidecar["image"]["height"])
    except DicpipeError as exc:
        msg = f"The sidecar's field cannot be rebuilt: {exc}"
        raise SidecarError(msg) from None
    except (TypeError, ValueError, OverflowError):  # a parameter of the wrong JSON type (a list, null)
        msg = (f"The sidecar's field {field['name']!r} cannot be rebuilt: its params hold values that are "
               f"not numbers or formulas.")
        raise SidecarError(msg) from None


def write_simulation(directory: str | os.PathLike, pair, *, overwrite: bool = False) -> list[Path]:
    """Write a simulated pair: ``reference.tif``, ``deformed.tif``, ``truth.json`` (and ``truth.npz``).

    The sidecar written is ``pair.sidecar`` with the images' file names and SHA-256
    filled in; ``truth.npz`` (float64 ``u, v, dudx, dudy, dvdx, dvdy``) is written
    when ``pair.truth`` is not None. All files are checked before any work and
    written atomically: on failure none of them is left behind.

    Returns
    -------
    list of Path
        The files written.

    Raises
    ------
    OutputError
        If a file exists and ``overwrite`` is false, or the folder is not writable.
    """
    folder = Path(directory)
    files = pair.sidecar["files"]
    targets = [folder / files["reference"]["name"], folder / files["deformed"]["name"], folder / SIDECAR_NAME]
    if pair.truth is not None:
        targets.append(folder / DENSE_TRUTH_NAME)
    targets = check_outputs(targets, overwrite=overwrite)
    sidecar = copy.deepcopy(pair.sidecar)
    _validate(sidecar, str(targets[2]))
    with atomic_outputs(targets) as temporaries:
        write_tiff(temporaries[0], pair.reference)
        write_tiff(temporaries[1], pair.deformed)
        sidecar["files"]["reference"]["sha256"] = sha256_file(temporaries[0])
        sidecar["files"]["deformed"]["sha256"] = sha256_file(temporaries[1])
        if pair.truth is not None:
            with open(temporaries[3], "wb") as handle:
                np.savez(handle, **{key: np.asarray(value, dtype=np.float64) for key, value in pair.truth.items()})
            sidecar["files"]["dense_truth"] = {"name": DENSE_TRUTH_NAME, "sha256": sha256_file(temporaries[3])}
        try:
            text = json.dumps(_clean(sidecar), indent=2, sort_keys=True, allow_nan=False) + "\n"
        except (TypeError, ValueError) as exc:
            msg = f"Sidecar {targets[2]} cannot be written as JSON ({exc})."
            raise SidecarError(msg) from None
        Path(temporaries[2]).write_text(text, encoding="utf-8")
    return targets
