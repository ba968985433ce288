"""What every command shares: error handling, stderr console, progress, options.

Commands parse options, call one library function and write files; no arithmetic
lives here. A :class:`~dicpipe.errors.DicpipeError` becomes
one sentence on stderr and exit status 2; typer's own usage errors also exit 2.
"""

from __future__ import annotations

import contextlib
import functools
import inspect
import sys
import warnings
from pathlib import Path
from typing import Annotated, Callable, Iterator, List, NoReturn, Optional

import typer
from typer.core import TyperCommand

from dicpipe.errors import DicpipeError, ParameterError

EXIT_USER_ERROR = 2

OverwriteOption = Annotated[bool, typer.Option("--overwrite", help="Replace existing output files.")]
QuietOption = Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar or table on stderr.")]
JsonOption = Annotated[bool, typer.Option("--json", help="Print the report as JSON on stdout.")]
ScaleOption = Annotated[Optional[Path], typer.Option(
    "--scale", metavar="SCALE.json", help="Scale from dicpipe calibrate, for results made without one.")]
PixelSizeOption = Annotated[Optional[str], typer.Option(
    "--pixel-size", metavar="LENGTH", help="Or the length of one pixel, e.g. 0.0125mm (units mm, um, m, in).")]
ThreadsOption = Annotated[Optional[int], typer.Option(
    "--threads", metavar="N", help="Threads of OpenCV, BLAS and numba together (see dicpipe.threads); with --jobs, "
                      "divided among the workers. Default: the cores this process may use. Give 1 when "
                      "several commands run at once (xargs -P).")]

ProgressCallback = Callable[[int, int], None]

# Placeholders in --help for options declared without a metavar, by click type name.
_PLAIN_METAVARS = {"path": "PATH", "int": "N", "integer": "N", "float": "NUMBER", "str": "TEXT", "text": "TEXT"}


def plain_metavar(param) -> str:
    """A placeholder in plain words for ``--help``: ``IMAGE...``, ``PATH``, ``N``; never a Python type."""
    if isinstance(param, typer.core.TyperArgument):
        return (param.name or "value").upper() + ("..." if param.nargs != 1 else "")
    types = getattr(param.type, "types", None) or [param.type]
    return " ".join(_PLAIN_METAVARS.get(kind.name, "VALUE") for kind in types)


class PlainHelpCommand(TyperCommand):
    """A command whose ``--help`` is in plain words.

    Every option and argument declared without a metavar gets one
    (:func:`plain_metavar`), and the usage line shows the arguments as ``REFERENCE
    IMAGE...`` rather than typer's ``{reference} {deformed}...``.
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        for param in self.params:
            if param.metavar is None:
                param.metavar = plain_metavar(param)

    def collect_usage_pieces(self, ctx) -> list[str]:
        return [piece.replace("{", "").replace("}", "") for piece in super().collect_usage_pieces(ctx)]


def _option_type(setting):
    """The type typer parses the option's text into (text when the setting parses it itself)."""
    if setting.kind is list:
        return Optional[List[str]]
    kind = str if setting.parse is not None else setting.kind
    return Optional[kind] if setting.default is None or setting.optional else kind


def setting_parameter(setting) -> inspect.Parameter:
    """The typer option of one registry setting (:mod:`dicpipe.settings`): flag, help, default, metavar."""
    option = typer.Option(*(setting.flags or (setting.flag,)), help=setting.help,
                          metavar=None if setting.kind is bool else setting.metavar, show_default=True)
    return inspect.Parameter(setting.name, inspect.Parameter.KEYWORD_ONLY, default=setting.default,
                             annotation=Annotated[_option_type(setting), option])


def with_settings(registry) -> Callable[[Callable], Callable]:
    """Decorate a command so that its ``settings`` parameter becomes the registry's options.

    typer sees one option per command-line setting of ``registry`` in place of
    ``settings``; the command receives them as given, in the dict ``settings``, and
    parses and checks them when it chooses (:meth:`dicpipe.settings.Registry.parsed`),
    e.g. after checking that its input files exist. Put it under :func:`handle_errors`,
    which turns a bad value into one sentence.
    """

    def decorate(func: Callable) -> Callable:
        names = registry.names(scope={"options", "command"})
        parameters = []
        for parameter in inspect.signature(func, eval_str=True).parameters.values():
            if parameter.name == "settings":
                parameters += [setting_parameter(registry[name]) for name in names]
            else:
                parameters.append(parameter.replace(kind=inspect.Parameter.KEYWORD_ONLY))

        @functools.wraps(func)
        def wrapper(**kwargs):
            settings = {name: kwargs.pop(name, registry.default(name)) for name in names}
            return func(settings=settings, **kwargs)

        wrapper.__signature__ = inspect.Signature(parameters)
        return wrapper

    return decorate


SUMMARY_NAME = "sequence.json"  # a sequence's summary in its -o folder (correlate, and on a cluster)


def sys_stderr(line: str) -> None:
    """One line on stderr, flushed (a failed frame's ``path: reason``)."""
    sys.stderr.write(line + "\n")
    sys.stderr.flush()


def is_one_pair(n_images: int, pattern_given: bool, output: Path, resume: bool) -> bool:
    """True when ``correlate`` measures one pair into the file ``output``, False for a sequence
    into the folder ``output``; a ParameterError when ``-o`` fits neither."""
    from dicpipe.io.atomic import FILE_SUFFIXES

    suffix = output.suffix.lower()
    if n_images == 1 and not pattern_given and suffix == ".npz":
        if resume:
            msg = "--resume continues a sequence (several deformed images and an -o folder), not one pair."
            raise ParameterError(msg)
        return True
    if n_images == 1 and not pattern_given and not output.is_dir() and suffix in FILE_SUFFIXES:
        msg = f"With one deformed image -o is the result file, named .npz, not {output}."
        raise ParameterError(msg)
    if suffix == ".npz":
        msg = (f"With {n_images} deformed images -o must be a folder (one <image stem>.npz per image), "
               f"not the file name {output}.")
        raise ParameterError(msg)
    return False


def read_pair(reference: Path, deformed: Path):
    """Both images of a pair (:func:`dicpipe.io.images.read_image`), refused in one sentence if their sizes differ."""
    from dicpipe.io.images import read_image

    reference_image, deformed_image = read_image(reference), read_image(deformed)
    if reference_image.shape != deformed_image.shape:
        msg = (f"Images {reference} ({reference_image.shape[1]} x {reference_image.shape[0]} px) and "
               f"{deformed} ({deformed_image.shape[1]} x {deformed_image.shape[0]} px) differ in size; "
               f"they must be the same.")
        raise ParameterError(msg)
    return reference_image, deformed_image


def frame_outputs(folder: Path, images: list, reference_mode: str, resume: bool) -> list[Path]:
    """A sequence's result file per image (``folder/<stem>.npz``), after the checks of the folder and names."""
    from dicpipe.correlate.sequence import parse_reference_mode
    from dicpipe.io.atomic import check_output_folder

    if parse_reference_mode(reference_mode) is not None and resume:
        msg = (f"--resume continues only --reference-mode fixed sequences; in {reference_mode} mode each image "
               f"depends on the one before, so run it again from the start.")
        raise ParameterError(msg)
    if folder.exists() and not folder.is_dir():
        msg = f"Output {folder} is a file; with several deformed images -o must be a folder."
        raise ParameterError(msg)
    check_output_folder(folder)
    outputs = [folder / f"{image.stem}.npz" for image in images]
    seen: dict[Path, Path] = {}
    for image, output in zip(images, outputs):
        if output in seen:
            msg = (f"Images {seen[output]} and {image} would both be written to {output}; "
                   f"give images with different names.")
            raise ParameterError(msg)
        seen[output] = image
    return outputs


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
    from dicpipe.io.atomic import hold_signal, record_interrupt

    if hold_signal(signum):  # inside signals_deferred: raised again when the block ends
        return
    record_interrupt(Terminated)
    raise Terminated()


def _raise_interrupted(signum, frame):
    from dicpipe.io.atomic import hold_signal, record_interrupt

    if hold_signal(signum):
        return
    record_interrupt(Interrupted)
    raise Interrupted()


def _quiet_lost_interrupts(default_hook):
    """A ``sys.unraisablehook`` that drops the command's own interrupts, recorded already.

    A signal whose handler raises while Python runs code that cannot propagate an
    exception (a weakref callback of the import system, a ``__del__``) has its exception
    printed as "Exception ignored in ..." with a traceback; the interrupt was recorded by the
    handler and is raised again at the command's next checkpoint, so only other exceptions
    reach the default hook.
    """

    def hook(unraisable):
        if isinstance(unraisable.exc_value, (Interrupted, Terminated)):
            return
        default_hook(unraisable)

    return hook


def _interrupt_message(exc: KeyboardInterrupt) -> str:
    from dicpipe.io.atomic import written_outputs

    what = "Terminated (SIGTERM)" if isinstance(exc, Terminated) else "Interrupted"
    written = written_outputs()
    if not written:
        return f"{what}; no output was written."
    names = ", ".join(str(path) for path in written[:4]) + (", ..." if len(written) > 4 else "")
    return f"{what} after writing {len(written)} complete file(s) ({names}); no file is half-written."


def exit_interrupted_outside_a_command(exc: KeyboardInterrupt) -> NoReturn:
    """Ctrl-C before a command took over SIGINT, or after it ended: one sentence and status 130, no traceback.

    For the console script (:func:`dicpipe.cli.main.main`): a Ctrl-C while Python loads the
    command line (a second or so) reached Python's own handler, whose ``KeyboardInterrupt``
    printed a traceback. The sentence names the files written, if a command had finished;
    a SIGTERM that arrived as the command ended exits with 143.
    """
    sys.stderr.write(f"Error: {_interrupt_message(exc)}\n")
    sys.stderr.flush()
    raise SystemExit(EXIT_TERMINATED if isinstance(exc, Terminated) else EXIT_INTERRUPTED)


class _CommandScope:
    """The outermost command in progress: SIGINT and SIGTERM handlers, and the folders it made.

    The handlers record the signal (:func:`dicpipe.io.atomic.record_interrupt`) as well as
    raising, so that an interrupt whose exception is lost in a library is raised again
    before any output is written and when the command returns; inside
    :func:`dicpipe.io.atomic.signals_deferred` they hold it until the block ends
    (:func:`dicpipe.io.atomic.hold_signal`). SIGINT is taken over only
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
            self.previous_unraisablehook = sys.unraisablehook
            sys.unraisablehook = _quiet_lost_interrupts(sys.unraisablehook)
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
            sys.unraisablehook = self.previous_unraisablehook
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
