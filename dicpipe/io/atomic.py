"""Atomic output: write to a temporary file beside the target, then rename.

A run that fails leaves no half-written file and never replaces a good output
with a bad one (CONVENTIONS.md, "Files between stages").
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import Iterator, Sequence

from dicpipe.errors import OutputError


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def check_outputs(paths: Sequence[str | os.PathLike], *, overwrite: bool) -> list[Path]:
    """Check that every output can be written, before any work is done.

    Parameters
    ----------
    paths : sequence of path-like
        The files a command is about to write.
    overwrite : bool
        Whether existing files may be replaced.

    Returns
    -------
    list of Path
        The paths, resolved.

    Raises
    ------
    OutputError
        If a file exists and ``overwrite`` is false, if the folder does not exist
        and cannot be created, or if it is not writable.
    """
    resolved = [Path(p) for p in paths]
    for path in resolved:
        if path.is_dir():
            msg = f"Output {path} is a folder; give a file name."
            raise OutputError(msg)
        if path.exists() and not overwrite:
            msg = f"Output {path} exists already; pass --overwrite to replace it."
            raise OutputError(msg)
    for folder in {p.parent for p in resolved}:
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            msg = f"Cannot create output folder {folder}: {exc.strerror or exc}."
            raise OutputError(msg) from None
        if not os.access(folder, os.W_OK | os.X_OK):
            msg = f"Output folder {folder} is not writable."
            raise OutputError(msg)
    return resolved


@contextlib.contextmanager
def atomic_outputs(paths: Sequence[str | os.PathLike]) -> Iterator[list[Path]]:
    """Give temporary paths for a set of outputs; rename them all at the end.

    Inside the ``with`` block, write each output to the temporary path yielded in
    its place. If the block raises, every temporary file is removed and no target
    is touched. If it succeeds, the temporary files are renamed onto their targets.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> folder = pathlib.Path(tempfile.mkdtemp())
    >>> with atomic_outputs([folder / "a.txt"]) as (tmp,):
    ...     _ = tmp.write_text("hello")
    >>> (folder / "a.txt").read_text()
    'hello'
    """
    targets = [Path(p) for p in paths]
    temporaries: list[Path] = []
    try:
        for target in targets:
            target.parent.mkdir(parents=True, exist_ok=True)
            fd, name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part" + target.suffix,
                                        dir=target.parent)
            os.close(fd)
            os.chmod(name, 0o666 & ~_current_umask())
            temporaries.append(Path(name))
        yield temporaries
    except BaseException:
        for tmp in temporaries:
            with contextlib.suppress(OSError):
                tmp.unlink()
        raise
    try:
        for tmp, target in zip(temporaries, targets):
            os.replace(tmp, target)
    except OSError as exc:
        for tmp in temporaries:
            with contextlib.suppress(OSError):
                tmp.unlink()
        msg = f"Cannot write output {target}: {exc.strerror or exc}."
        raise OutputError(msg) from None
