"""Plot a metric against a parameter from a score --append table, one line per group.

Example: dicpipe plot runs.csv -o fig.png --x subset_size --y e2e_mean --yerr e2e_std --by image_width,label.

Needs matplotlib (pip install 'dicpipe[plot]').
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from dicpipe.cli._common import OverwriteOption, QuietOption, handle_errors, stderr_console


@handle_errors
def command(
    table: Annotated[Path, typer.Argument(metavar="TABLE", help="CSV table written by dicpipe score --append.")],
    output: Annotated[Path, typer.Option("--output", "-o", metavar="PATH", help="Figure to write (.png, .pdf, .svg).")],
    x: Annotated[str, typer.Option("--x", metavar="COLUMN", help="Column along the horizontal axis.")] = "subset_size",
    y: Annotated[str, typer.Option("--y", metavar="COLUMN", help="Column along the vertical axis.")] = "e2e_mean",
    yerr: Annotated[Optional[str], typer.Option("--yerr", metavar="COLUMN",
                                                help="Column of error bars (e.g. e2e_std).")] = None,
    by: Annotated[Optional[str], typer.Option(
        "--by", metavar="COLUMN[,COLUMN...]",
        help="One line per value of this column, or per combination of several: --by image_width,label.")] = None,
    logy: Annotated[bool, typer.Option("--logy", help="Logarithmic vertical axis.")] = False,
    title: Annotated[Optional[str], typer.Option("--title", metavar="TEXT", help="Figure title.")] = None,
    overwrite: OverwriteOption = False,
    quiet: QuietOption = False,
) -> None:
    from dicpipe.io.atomic import atomic_outputs, check_outputs
    from dicpipe.drawing.plots import axis_label, figure_format, group_series, plot_series, read_table

    kind = figure_format(output.suffix)
    check_outputs([output], overwrite=overwrite, inputs=[table])
    by_columns = None if by is None else [name.strip() for name in by.split(",")]
    series = group_series(read_table(table), x=x, y=y, yerr=yerr, by=by_columns)
    figure = plot_series(series, x_label=axis_label(x), y_label=axis_label(y), title=title, log_y=logy)
    with atomic_outputs([output]) as (tmp,):
        figure.savefig(tmp, format=kind)
    if not quiet:
        stderr_console().print(f"wrote {output}: {len(series)} line(s) of {y} against {x}")
