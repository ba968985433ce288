"""Run the whole pipeline once on a small pair: simulate, correlate, strain, score.

With no arguments a 256 x 256 px cantilever pair is simulated into a new temporary
folder; ``--input DIR`` uses a pair that exists already (``reference.tif``,
``deformed.tif`` and ``truth.json``, e.g. the repository's ``sample_data``).
Each step is the same code as the command of the same name; every file is written
into the output folder and the result is summarised at the end.
"""

from __future__ import annotations

import contextlib
import io
import json
import sys
import tempfile
from pathlib import Path
from typing import Annotated, Optional

import typer

from dicpipe.cli import correlate as correlate_cli
from dicpipe.cli import score as score_cli
from dicpipe.cli import simulate as simulate_cli
from dicpipe.cli import strain as strain_cli
from dicpipe.cli._common import (OverwriteOption, QuietOption, ThreadsOption, handle_errors, stderr_console,
                                 with_thread_budget)
from dicpipe.errors import InputFileError
from dicpipe.settings import CORRELATE

PAIR_FILES = ("reference.tif", "deformed.tif", "truth.json")


@handle_errors
@with_thread_budget
def command(
    input_folder: Annotated[Optional[Path], typer.Option(
        "--input", "-i", metavar="DIR", help="Folder holding reference.tif, deformed.tif and truth.json "
                              "(default: simulate a new pair).")] = None,
    output: Annotated[Optional[Path], typer.Option(
        "--output", "-o", metavar="DIR", help="Folder for every file the demo writes (default: a temporary folder, "
                               "removed at the end).")] = None,
    subset_size: Annotated[int, typer.Option(metavar="PX", help=CORRELATE["subset_size"].help)
                           ] = CORRELATE.default("subset_size"),
    step: Annotated[int, typer.Option(metavar="PX", help="Distance between points of interest, px.")] = 4,
    threads: ThreadsOption = None,
    overwrite: OverwriteOption = False,
    quiet: QuietOption = False,
) -> None:
    # the steps' own stdout (the paths they write) goes to stderr, or nowhere with --quiet:
    # stdout carries only the closing summary
    steps_stdout = io.StringIO() if quiet else sys.stderr
    with contextlib.ExitStack() as stack:
        folder = output
        if output is None:
            folder = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="dicpipe-demo-")))
        with contextlib.redirect_stdout(steps_stdout):
            report = _run(input_folder, folder, subset_size, step, overwrite=overwrite, quiet=quiet)
    where = f"files in {folder}" if output is not None else "files not kept (give -o DIR to keep them)"
    e2e = report["displacement"]["e2e"]
    typer.echo(f"demo done: {report['n_valid']} of {report['n_points']} points measured; "
               f"mean end-to-end error {e2e['mean']:.2g} px (std {e2e['std']:.2g} px); {where}")


def _run(input_folder, folder: Path, subset_size, step, *, overwrite, quiet):
    console = stderr_console()
    say = (lambda text: None) if quiet else console.print
    if input_folder is not None:
        if not Path(input_folder).is_dir():
            msg = f"Input folder {input_folder} does not exist."
            raise InputFileError(msg)
        missing = [name for name in PAIR_FILES if not (Path(input_folder) / name).is_file()]
        if missing:
            if len(missing) == len(PAIR_FILES):
                msg = f"Folder {input_folder} holds no pair: it needs {', '.join(PAIR_FILES)}."
            else:
                msg = f"Folder {input_folder} lacks {' and '.join(missing)} of its pair."
            raise InputFileError(msg)
        pair_folder = Path(input_folder)
        say(f"1/4 using the pair in {pair_folder}")
    else:
        pair_folder = folder
        say(f"1/4 simulate: a 256 x 256 px cantilever pair into {folder}")
        simulate_cli.command(output=folder, size="256", field="cantilever", speckle_size=0.02,
                             speckle_spacing=0.02, blur_sigma=0.8, seed=1, overwrite=overwrite, quiet=True)
    reference, deformed, truth = (pair_folder / name for name in PAIR_FILES)
    result = folder / "result.npz"
    say(f"2/4 correlate: Extended DIC, subset {subset_size} px, step {step} px -> {result}")
    correlate_cli.command(reference=reference, deformed=[deformed], output=result, subset_size=subset_size,
                          step=step, overwrite=overwrite, quiet=True)
    strain = folder / "strain.npz"
    say(f"3/4 strain: from the Extended DIC gradients -> {strain}")
    strain_cli.command(result=result, output=strain, method="gradients", overwrite=overwrite, quiet=True)
    report_path = folder / "report.json"
    maps = folder / "maps"
    say(f"4/4 score against {truth} -> {report_path}, maps in {maps}")
    score_cli.command(result=result, truth=str(truth), output=report_path, strain=[strain], maps=maps,
                      images=(reference, deformed), overwrite=overwrite, quiet=quiet)
    return json.loads(report_path.read_text(encoding="utf-8"))
