"""What every command shares: error handling, stderr console, progress, options.

Commands parse options, call one library function and write files; no arithmetic
lives here. A :class:`~dicpipe.errors.DicpipeError` becomes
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


EXIT_INTERRUPTED = 130  # 128 + SIGINT, as a shell reports a command stopped by Ctrl-C
EXIT_TERMINATED = 143  # 128 + SIGTERM


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread as Ctrl-C raises KeyboardInterrupt, so that clean-up runs."""


class Interrupted(KeyboardInterrupt):
    """SIGINT (Ctrl-C) during a command.

    A subclass, not KeyboardInterrupt itself: CPython remembers a bare KeyboardInterrupt
    that leaves code run by ``exec`` of a string (SciPy's import does that) and then ends
    the process by SIGINT instead of with the status the command chose.
    """


def fail(message: str, status: int = EXIT_USER_ERROR) -> NoReturn:
    """Print ``message`` as one sentence on stderr and exit with ``status`` (2: a user error)."""
    sys.stderr.write(f"Error: {message}\n")
    sys.stderr.flush()
    raise typer.Exit(status)


def _show_warning(message, category, filename, lineno, file=None, line=None):
    sys.stderr.write(f"Warning: {message}\n")


def _raise_terminated(signum, frame):
    from dicpipe.io.atomic import record_interrupt

    record_interrupt(Terminated)
    raise Terminated()


def _raise_interrupted(signum, frame):
    from dicpipe.io.atomic import record_interrupt

    record_interrupt(Interrupted)
    raise Interrupted()


def _interrupt_message(exc: KeyboardInterrupt) -> str:
    from dicpipe.io.atomic import written_outputs

    what = "Terminated (SIGTERM)" if isinstance(exc, Terminated) else "Interrupted"
    written = written_outputs()
    if not written:
        return f"{what}; no output was written."
    names = ", ".join(str(path) for path in written[:4]) + (", ..." if len(written) > 4 else "")
    return f"{what} after writing {len(written)} complete file(s) ({names}); no file is half-written."


class _CommandScope:
    """The outermost command in progress: SIGINT and SIGTERM handlers, and the folders it made.

    The handlers record the signal (:func:`dicpipe.io.atomic.record_interrupt`) as well as
    raising, so that an interrupt whose exception is lost in a library is raised again
    before any output is written and when the command returns. SIGINT is taken over only
    from Python's default handler: a SIGINT ignored (a command started with ``&`` by a
    script) stays ignored. The folders made are removed if the command fails.
    """

    depth = 0

    def __enter__(self):
        import signal
        import threading

        from dicpipe.io.atomic import begin_command

        self.outermost = _CommandScope.depth == 0
        _CommandScope.depth += 1
        self.previous_handlers = {}
        if self.outermost:
            begin_command()
            warnings.showwarning = _show_warning
            if threading.current_thread() is threading.main_thread():
                if hasattr(signal, "SIGTERM"):
                    self.previous_handlers[signal.SIGTERM] = signal.signal(signal.SIGTERM, _raise_terminated)
                if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
                    self.previous_handlers[signal.SIGINT] = signal.signal(signal.SIGINT, _raise_interrupted)
        return self

    def __exit__(self, kind, exc, traceback):
        import signal

        from dicpipe.io.atomic import end_command, remove_created_folders

        _CommandScope.depth -= 1
        failed = kind is not None and not (issubclass(kind, (typer.Exit, SystemExit))
                                           and getattr(exc, "exit_code", getattr(exc, "code", 1)) in (0, None))
        if failed:
            remove_created_folders()
        if self.outermost:
            end_command()
        for signum, handler in self.previous_handlers.items():
            signal.signal(signum, handler)
        return False


# What to change when a command runs out of memory, by command (the module's name).
MEMORY_HINTS = {
    "simulate": "use a smaller --size, a smaller --blur-oversample, or a field with smaller displacements",
    "correlate": "use a smaller --roi, a larger --step, a smaller --search-radius, or smaller images",
    "score": "use a result with fewer points, or leave out --maps",
    "strain": "use a result with fewer points, or a smaller --window",
}


def handle_errors(func: Callable) -> Callable:
    """Decorate a command so that user errors print one sentence, never a traceback.

    A :class:`~dicpipe.errors.DicpipeError` exits with status 2, SIGINT (Ctrl-C) with 130 and
    SIGTERM with 143, each after one sentence saying what was written; temporary files are
    removed on the way out (:func:`dicpipe.io.atomic.atomic_outputs`), and so are the output
    folders the command made that are still empty. A signal whose exception a library lost
    still ends the command with its status (:class:`_CommandScope`).
    """

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        from dicpipe.io.atomic import raise_recorded_interrupt

        with _CommandScope():
            try:
                result = func(*args, **kwargs)
                raise_recorded_interrupt()
                return result
            except DicpipeError as exc:
                fail(str(exc))
            except KeyboardInterrupt as exc:
                status = EXIT_TERMINATED if isinstance(exc, Terminated) else EXIT_INTERRUPTED
                fail(_interrupt_message(exc), status)
            except MemoryError:
                command = func.__module__.rpartition(".")[2]
                fail(f"Out of memory; {MEMORY_HINTS.get(command, MEMORY_HINTS['correlate'])}.")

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
