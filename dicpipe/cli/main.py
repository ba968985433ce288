"""The ``dicpipe`` application: registers one command per module."""

from __future__ import annotations

import atexit
import importlib
import importlib.util
import os
import sys
import threading
from typing import Annotated, NoReturn

import typer

from dicpipe import __version__
from dicpipe.cli._common import PlainHelpCommand

# Command name -> module in dicpipe.cli; each module defines ``command``.
COMMANDS = {
    "demo": "demo",
    "simulate": "simulate",
    "correlate": "correlate",
    "strain": "strain",
    "score": "score",
    "export": "export",
    "plot": "plot",
    "calibrate": "calibrate",
    "maps": "maps",
    "extensometer": "extensometer",
    "profile": "profile",
    "inspect": "inspect",
    "batch": "batch",
}

app = typer.Typer(
    name="dicpipe",
    help="Digital Image Correlation pipeline: simulate speckle images, correlate them, score the result.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"dicpipe {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    # a plain bool, not Optional[bool]: typer >= 0.29 coerces any other annotation through pydantic,
    # whose import every subcommand's --help would then pay (tests/unit/test_startup.py)
    version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                          help="Print the version and exit.")] = False,
) -> None:
    """Digital Image Correlation pipeline: simulate, correlate, strain, score."""


for _name, _module in COMMANDS.items():
    if importlib.util.find_spec(f"dicpipe.cli.{_module}") is None:
        continue
    _mod = importlib.import_module(f"dicpipe.cli.{_module}")
    # the module's docstring is the command's help, shown as plain text (no reST literal marks)
    app.command(_name, help=_mod.__doc__.replace("``", ""), cls=PlainHelpCommand)(_mod.command)


def main() -> NoReturn:
    """Console-script entry point: one command in this process, which then ends.

    See :func:`dicpipe.threads.dedicate_process`; the process ends by :func:`end_process`.
    """
    from dicpipe.threads import dedicate_process

    dedicate_process()
    try:
        try:
            app()
        except KeyboardInterrupt as exc:  # before a command took over SIGINT (or after it ended)
            from dicpipe.cli._common import exit_interrupted_outside_a_command

            exit_interrupted_outside_a_command(exc)
    except SystemExit as exc:
        end_process(exc.code)
    end_process(0)


def end_process(code: int | str | None) -> NoReturn:
    """End the command's process with ``code`` (as ``sys.exit`` would), without the interpreter's teardown.

    Every output is closed and renamed by then; the exit handlers (``atexit``: logging,
    multiprocessing, temporary folders) run and stdout and stderr are flushed, and then
    ``os._exit`` skips the teardown of the loaded modules, which for numba's compiled kernels
    and thread pool costs a command a fifth of a second (``benchmarks/bench_startup.py``).
    A thread other than a daemon still running gets Python's own shutdown, which waits for it.
    """
    if code is None:
        status = 0
    elif isinstance(code, int):
        status = code
    else:  # sys.exit("message"): the message on stderr, status 1
        sys.stderr.write(f"{code}\n")
        status = 1
    if any(thread.is_alive() and not thread.daemon for thread in threading.enumerate()
           if thread is not threading.main_thread()):
        sys.exit(status)
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe (dicpipe ... | head): nothing more to say
            pass
    os._exit(status)


if __name__ == "__main__":
    main()
