"""Checks of input paths that need no image library: a missing file costs no import.

Commands call :func:`check_input_file` before they load NumPy, OpenCV or SciPy, so that
the most common usage error (a mistyped path) is one sentence at once;
:func:`dicpipe.io.images.read_image` makes the same check with the same words.
"""

from __future__ import annotations

import os
from pathlib import Path

from dicpipe.errors import InputFileError


def check_input_file(path: str | os.PathLike, what: str = "Image", *, file_only: bool = True) -> Path:
    """Refuse a path that does not exist (or, with ``file_only``, is not a file); return it as a Path.

    Raises
    ------
    InputFileError
        ``"{what} PATH does not exist."`` or ``"{what} PATH is not a file."``.
    """
    path = Path(path)
    if not path.exists():
        msg = f"{what} {path} does not exist."
        raise InputFileError(msg)
    if file_only and not path.is_file():
        msg = f"{what} {path} is not a file."
        raise InputFileError(msg)
    return path
