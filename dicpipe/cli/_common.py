"""What every command shares: error handling, stderr console, progress, options.

Commands parse options, call one library function and write files; no arithmetic
lives here (see ../shared/STYLE.md). A :class:`~dicpipe.errors.DicpipeError` becomes
one sentence on stderr and exit status 2; typer's own usage errors also exit 2.
"""

from __future__ import annotations

import contextlib
import functools
import sys
import warnings
from typing import Annotated, Callable, Iterator, NoReturn, Optional

import typer

from dicpipe.errors import DicpipeError

EXIT_USER_ERROR = 2

OverwriteOption = Annotated[bool, typer.Option("--overwrite", help="Replace existing output files.")]
QuietOption = Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar or table on stderr.")]
JsonOption = Annotated[bool, typer.Option("--json", help="Print the report as JSON on stdout.")]
ThreadsOption = Annotated[Optional[int], typer.Option(
    "--threads", help="Threads of OpenCV, BLAS and numba together (see dicpipe.threads); with --jobs, "
                      "divided among the workers. Default: the cores this process may use. Give 1 when "
                      "several commands run at once (xargs -P).")]

ProgressCallback = Callable[[int, int], None]


def stderr_console():
    """A rich console on stderr (stdout stays clean for data)."""
    from rich.console import Console

    return Console(stderr=True, highlight=False, soft_wrap=True)


def fail(message: str) -> NoReturn:
    """Print ``message`` as one sentence on stderr and exit with status 2."""
    sys.stderr.write(f"Error: {message}\n")
    sys.stderr.flush()
    raise typer.Exit(EXIT_USER_ERROR)


def _show_warning(message, category, filename, lineno, file=None, line=None):
    sys.stderr.write(f"Warning: {message}\n")


def handle_errors(func: Callable) -> Callable:
    """Decorate a command so that user errors print one sentence, never a traceback."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        warnings.showwarning = _show_warning
        try:
            return func(*args, **kwargs)
        except DicpipeError as exc:
            fail(str(exc))
        except KeyboardInterrupt:
            fail("Interrupted; no output was written.")
        except MemoryError:
            fail("Out of memory; use a smaller ROI, a larger --step, or smaller images.")

    return wrapper


def with_thread_budget(func: Callable) -> Callable:
    """Decorate a command so that its ``threads`` argument (``--threads``) bounds its threads.

    The budget (:func:`dicpipe.threads.thread_budget`) is set before the command imports
    any numerical library; None keeps a budget in force (``demo`` running ``correlate``).
    Put it under :func:`handle_errors`, which turns a bad ``--threads`` into one sentence.
    """

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        from dicpipe.threads import thread_budget

        with thread_budget(kwargs.get("threads")):
            return func(*args, **kwargs)

    return wrapper


@contextlib.contextmanager
def progress_bar(description: str, *, quiet: bool) -> Iterator[Optional[ProgressCallback]]:
    """Yield a ``callback(done, total)`` that drives a rich progress bar on stderr.

    The bar appears only once a run has taken more than a second; with ``quiet`` the
    callback is None and nothing is shown.
    """
    if quiet:
        yield None
        return
    import time

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    progress = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                        TimeRemainingColumn(), console=stderr_console(), transient=True)
    state = {"task": None, "start": time.perf_counter(), "started": False}

    def callback(done: int, total: int) -> None:
        if not state["started"]:
            if time.perf_counter() - state["start"] < 1.0 and done < total:
                return
            progress.start()
            state["started"] = True
            state["task"] = progress.add_task(description, total=total)
        progress.update(state["task"], completed=done, total=total)

    try:
        yield callback
    finally:
        if state["started"]:
            progress.stop()
