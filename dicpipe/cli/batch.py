"""Run a batch of dicpipe command lines, one per row of CASES, here or on a Dask cluster.

Each row of CASES is one dicpipe command line (it may start with dicpipe; blank rows and
rows starting with # are skipped), split as a shell splits it: quotes work, patterns and
variables are not expanded. Without --scheduler the rows run one after another; with it,
each row is a task on the cluster, run in the folder this command runs in (the workers
must see the same files). Each row's standard output is printed in row order; a failed
row is reported as 'CASES:LINE: its error' and the batch goes on; the exit status is 2
if any row failed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from dicpipe.cli._common import QuietOption, handle_errors, progress_bar

# the commands a row may run (not batch itself, nor demo, which writes a whole tree)
BATCH_COMMANDS = ("simulate", "correlate", "strain", "score", "export", "plot")
# the commands with a --threads option
THREADED_COMMANDS = ("correlate", "simulate", "strain", "score")


@handle_errors
def command(
    cases: Annotated[Path, typer.Argument(metavar="CASES", help="Text file: one dicpipe command line per row.")],
    scheduler: Annotated[Optional[str], typer.Option(
        metavar="local|tcp://HOST:PORT",
        help="Run the rows on a Dask cluster (pip install 'dicpipe[cluster]'; docs/cluster.md): local starts "
             "--jobs worker processes; tcp://HOST:PORT uses a running scheduler. Default: one after another "
             "here.")] = None,
    jobs: Annotated[int, typer.Option(
        help="With --scheduler local: rows run at once (worker processes).")] = 1,
    threads: Annotated[Optional[int], typer.Option(
        help="Threads of each row that takes --threads and does not give it (correlate, simulate, strain, "
             "score). Default: with --scheduler local, the cores divided by --jobs; otherwise the row's own "
             "default.")] = None,
    quiet: QuietOption = False,
) -> None:
    import sys

    from dicpipe.cli._common import fail
    from dicpipe.cluster import check_scheduler, read_command_lines, run_command_lines
    from dicpipe.io.inputs import check_input_file
    from dicpipe.threads import available_cores, check_threads

    check_input_file(cases, "Batch file")
    check_threads(jobs, "--jobs")
    if threads is not None:
        check_threads(threads)
    if scheduler is not None:
        check_scheduler(scheduler)
    rows = read_command_lines(cases, BATCH_COMMANDS)
    if threads is None and scheduler == "local":
        threads = max(1, available_cores() // jobs)
    if threads is not None:
        for row in rows:
            if row.args[0] in THREADED_COMMANDS and not any(a == "--threads" or a.startswith("--threads=")
                                                            for a in row.args):
                row.args += ["--threads", str(threads)]
    failures: list[str] = []

    def report(result) -> None:
        if result.stdout:
            typer.echo(result.stdout.rstrip("\n"))
        if result.returncode != 0:
            message = result.error[len("Error: "):] if result.error.startswith("Error: ") else result.error
            failures.append(f"{cases}:{result.row.line}")
            sys.stderr.write(f"{cases}:{result.row.line}: {message.rstrip('.')}.\n")
            sys.stderr.flush()

    label = f"batch ({len(rows)} command lines{' on the cluster' if scheduler else ''})"
    if scheduler is None:
        with progress_bar(label, quiet=quiet) as callback:
            run_command_lines(rows, on_result=report, progress=callback)
    else:
        from dicpipe.cluster import connect

        def line(text: str) -> None:
            if not quiet:
                sys.stderr.write(text + "\n")

        with connect(scheduler, jobs=jobs, threads=1, report=line) as client:
            with progress_bar(label, quiet=quiet) as callback:
                run_command_lines(rows, client=client, on_result=report, progress=callback)
    if failures:
        fail(f"{len(failures)} of {len(rows)} command lines failed ({', '.join(failures[:5])}"
             f"{', ...' if len(failures) > 5 else ''}); the others ran.")

