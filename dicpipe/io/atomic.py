"""Atomic output: write to a temporary file beside the target, then rename.

A run that fails leaves no half-written file and never replaces a good output
with a bad one (docs/conventions.md, "Files between stages").
"""

from __future__ import annotations

import contextlib
import os
import signal
import tempfile
import threading
from pathlib import Path
from typing import Iterator, Sequence

from dicpipe.errors import OutputError


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# Folders made for the outputs of the command in progress, outermost first; a command that fails
# or is interrupted removes those still empty (:func:`remove_created_folders`).
_created_folders: list[Path] = []
# Outputs renamed into place since the command began, for a message after an interrupt.
_written_outputs: list[Path] = []
# The interrupts (KeyboardInterrupt or a subclass) whose signal arrived since the command began.
_interrupts: list[type[KeyboardInterrupt]] = []


def make_folder(folder: str | os.PathLike) -> None:
    """Create ``folder`` and its missing parents, remembering each one made (see :func:`remove_created_folders`)."""
    folder = Path(folder)
    missing = []
    for candidate in (folder, *folder.parents):
        if candidate.exists():
            break
        missing.append(candidate)
    for candidate in reversed(missing):
        with signals_deferred():  # an interrupt never falls between making a folder and recording it
            try:
                candidate.mkdir()
            except FileExistsError:
                if not candidate.is_dir():
                    raise
                continue
            _created_folders.append(candidate)


def begin_command() -> None:
    """Start a new command: the folders made and files written so far are kept, whatever happens next."""
    _created_folders.clear()
    _written_outputs.clear()
    _interrupts.clear()
    _held_signals.clear()


def end_command() -> None:
    """End the command in progress: an interrupt it recorded no longer stops anything after it."""
    _interrupts.clear()


def record_interrupt(kind: type[KeyboardInterrupt]) -> None:
    """Remember that a signal asked the command to stop with ``kind`` (called by the signal handler).

    The handler raises ``kind`` too, but an exception raised by a signal handler can be lost
    in code the command does not own: with CPython 3.11, a Ctrl-C during the lazy import of
    SciPy (whose ``array_api_compat`` runs ``exec("from numpy import *")``, importing NumPy
    submodules) was seen to vanish, and the command ran on to the end.
    :func:`raise_recorded_interrupt` raises it again where it matters.
    """
    _interrupts.append(kind)


def raise_recorded_interrupt() -> None:
    """Raise the first interrupt recorded since :func:`begin_command` (see :func:`record_interrupt`), if any."""
    if _interrupts:
        raise _interrupts[0]()


def written_outputs() -> list[Path]:
    """The outputs written completely (renamed into place) since :func:`begin_command`."""
    return list(_written_outputs)


def remove_created_folders() -> list[Path]:
    """Remove the folders made by :func:`make_folder` since the command began, if still empty.

    Returns the folders removed (innermost first). Folders that hold anything are kept.
    """
    removed = []
    for folder in reversed(_created_folders):
        with contextlib.suppress(OSError):
            folder.rmdir()  # only an empty folder can be removed
            removed.append(folder)
    _created_folders.clear()
    return removed


# Suffixes of files that dicpipe reads or writes: a folder named like this is a typing slip.
FILE_SUFFIXES = (".npz", ".npy", ".json", ".csv", ".tif", ".tiff", ".png", ".jpg", ".jpeg", ".bmp", ".mat",
                 ".vtk", ".pdf", ".svg", ".txt")


def check_output_folder(folder: str | os.PathLike, option: str = "-o") -> Path:
    """Refuse a new output folder named like a file (``-o res.csv`` would make a folder ``res.csv/``).

    Raises
    ------
    OutputError
        If ``folder`` is an existing file, or does not exist and ends in one of :data:`FILE_SUFFIXES`.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        msg = f"Output {folder} ({option}) is a file, but a folder is needed here."
        raise OutputError(msg)
    if not folder.exists() and folder.suffix.lower() in FILE_SUFFIXES:
        msg = (f"{option} {folder} names a folder to create, but ends in {folder.suffix} like a file; "
               f"give a folder name without a file suffix.")
        raise OutputError(msg)
    return folder


def _same_file(a: Path, b: Path) -> bool:
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
        return a.resolve() == b.resolve()
    except OSError:
        return False


def refuse_inputs_as_outputs(outputs: Sequence[str | os.PathLike],
                             inputs: Sequence[str | os.PathLike | None]) -> None:
    """Refuse any output that is one of the inputs (same resolved path or same file, e.g. a hard link).

    Raises
    ------
    OutputError
        Naming the output and the input it would destroy; ``--overwrite`` does not lift it.
    """
    given = [Path(p) for p in inputs if p is not None]
    for output in (Path(p) for p in outputs):
        for source in given:
            if _same_file(output, source):
                msg = (f"Output {output} is the input {source}; give another output name "
                       f"(an input is never overwritten, even with --overwrite).")
                raise OutputError(msg)


def check_outputs(paths: Sequence[str | os.PathLike], *, overwrite: bool,
                  inputs: Sequence[str | os.PathLike | None] = ()) -> list[Path]:
    """Check that every output can be written, before any work is done.

    Parameters
    ----------
    paths : sequence of path-like
        The files a command is about to write.
    overwrite : bool
        Whether existing files may be replaced.
    inputs : sequence of path-like, optional
        The files the command reads: none of them may be an output.

    Returns
    -------
    list of Path
        The paths, resolved.

    Raises
    ------
    OutputError
        If an output is one of the inputs, if a file exists and ``overwrite`` is false, if the
        folder does not exist and cannot be created, or if it is not writable.
    """
    resolved = [Path(p) for p in paths]
    refuse_inputs_as_outputs(resolved, inputs)
    for path in resolved:
        if path.is_dir():
            msg = f"Output {path} is a folder; give a file name."
            raise OutputError(msg)
        if path.exists() and not overwrite:
            msg = f"Output {path} exists already; pass --overwrite to replace it."
            raise OutputError(msg)
    for folder in {p.parent for p in resolved}:
        try:
            make_folder(folder)
        except OSError as exc:
            msg = f"Cannot create output folder {folder}: {exc.strerror or exc}."
            raise OutputError(msg) from None
        if not os.access(folder, os.W_OK | os.X_OK):
            msg = f"Output folder {folder} is not writable."
            raise OutputError(msg)
    return resolved


_DEFERRED_SIGNALS = ("SIGINT", "SIGTERM")
# Blocks of signals_deferred open in the main thread, and the signals whose handler held them
# back meanwhile (hold_signal), first arrived first.
_deferred_depth = 0
_held_signals: list[int] = []


def hold_signal(signum: int) -> bool:
    """For a signal handler: whether to hold ``signum`` back until the :func:`signals_deferred` block ends.

    True inside such a block in the main thread (the handler then returns without raising,
    and the signal is raised again when the block ends); else False, and the handler acts
    now. A signal mask alone is not enough: a signal sent to the process (``kill``, Ctrl-C)
    while the main thread blocks it goes to one of the process's other threads (OpenBLAS,
    OpenCV, numba, a Dask client's event loop), and CPython then runs the Python handler in
    the main thread at once, mask or not.
    """
    if _deferred_depth > 0:
        if signum not in _held_signals:
            _held_signals.append(signum)
        return True
    _held_signals.clear()  # delivered now: a signal held before it is answered by the same exception
    return False


@contextlib.contextmanager
def signals_deferred() -> Iterator[None]:
    """Hold SIGINT and SIGTERM back for a few statements (file bookkeeping that must not be cut).

    A signal that arrives meanwhile is delivered when the block ends, so its handler
    (a ``KeyboardInterrupt``) never falls between creating a temporary file and
    recording it, or between two renames (or between making a Dask cluster and
    handing it to the code that closes it, :func:`dicpipe.cluster.connect`). The main thread blocks the signals (POSIX signal
    masks, where they exist), and a handler that calls :func:`hold_signal` (the command
    line's) holds back one that reached another thread of the process. Blocks may nest;
    in a thread other than the main one, whose code no signal handler interrupts, only the
    mask applies.
    """
    global _deferred_depth

    numbers = {getattr(signal, name) for name in _DEFERRED_SIGNALS if hasattr(signal, name)}
    masks = hasattr(signal, "pthread_sigmask") and bool(numbers)
    in_main_thread = threading.current_thread() is threading.main_thread()
    previous = None
    if in_main_thread:
        _deferred_depth += 1  # first: from here on the handler holds a signal, so nothing below is cut
    try:
        if masks:
            previous = signal.pthread_sigmask(signal.SIG_BLOCK, numbers)
        yield
    finally:
        held: list[int] = []
        try:
            if in_main_thread:
                _deferred_depth -= 1
                if _deferred_depth == 0:
                    held, _held_signals[:] = list(_held_signals), []
        finally:
            if previous is not None:
                signal.pthread_sigmask(signal.SIG_SETMASK, previous)  # a signal pending in this thread arrives
        if held:
            signal.raise_signal(held[0])  # the handler in force now acts on it


def _remove(paths: Sequence[Path]) -> None:
    for path in paths:
        with contextlib.suppress(OSError):
            path.unlink()


def _write_failure(exc: OSError, targets: list[Path], temporaries: list[Path]) -> OutputError:
    """One sentence naming the output (never its temporary file) that could not be written."""
    failed = [target for target, tmp in zip(targets, temporaries)
              if exc.filename is not None and os.fspath(exc.filename) == os.fspath(tmp)]
    if not failed and len(targets) == 1:
        failed = targets
    reason = (exc.strerror or str(exc) or type(exc).__name__).rstrip(".")
    if failed:
        kept = "; the previous file is kept" if failed[0].exists() else ""
        return OutputError(f"Cannot write output {failed[0]}: {reason}{kept}.")
    folders = sorted({str(target.parent) for target in targets})
    names = ", ".join(target.name for target in targets[:3]) + (", ..." if len(targets) > 3 else "")
    return OutputError(f"Cannot write the {len(targets)} outputs in {', '.join(folders)} ({names}): {reason}; "
                       f"none of them was changed.")


@contextlib.contextmanager
def atomic_outputs(paths: Sequence[str | os.PathLike]) -> Iterator[list[Path]]:
    """Give temporary paths for a set of outputs; rename them all at the end.

    Inside the ``with`` block, write each output to the temporary path yielded in
    its place. If the block raises, every temporary file is removed and no target
    is touched; an ``OSError`` (a full disk, a lost folder) becomes an
    :class:`~dicpipe.errors.OutputError` naming the output. If it succeeds, the
    temporary files are renamed onto their targets. SIGINT and SIGTERM are held back
    while temporary files are created, removed or renamed (:func:`signals_deferred`),
    so an interrupt never leaves one behind; an interrupt recorded by
    :func:`record_interrupt` whose exception was lost on the way is raised again before
    the first temporary file is made and before the renames, so no output is written
    after a signal.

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
    raise_recorded_interrupt()
    try:
        for target in targets:
            make_folder(target.parent)
            with signals_deferred():
                fd, name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part" + target.suffix,
                                            dir=target.parent)
                temporaries.append(Path(name))
                os.close(fd)
            os.chmod(name, 0o666 & ~_current_umask())
        yield temporaries
    except BaseException as exc:
        with signals_deferred():
            _remove(temporaries)
        if isinstance(exc, OSError):
            raise _write_failure(exc, targets, temporaries) from None
        raise
    with signals_deferred():
        try:
            raise_recorded_interrupt()
        except KeyboardInterrupt:
            _remove(temporaries)
            raise
        try:
            for tmp, target in zip(temporaries, targets):
                os.replace(tmp, target)
                _written_outputs.append(target)
        except OSError as exc:
            _remove(temporaries)
            msg = f"Cannot write output {target}: {exc.strerror or exc}."
            raise OutputError(msg) from None
