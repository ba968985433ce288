"""A virtual extensometer over a sequence: the engineering strain of a gauge length per frame.

The gauge runs from --from X0,Y0 to --to X1,Y1 in the reference image (px); in each frame
the displacements of its two ends are interpolated on the result's grid and the strain is
L / L0 - 1. SOURCE is the -o folder of dicpipe correlate with several deformed images
(its sequence.json gives the frames in order), or one result file. Writes a CSV table,
one row per frame, the reference first; with a scale (correlate --scale, or --scale here)
lengths also in its unit.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from dicpipe.cli._common import (OverwriteOption, PixelSizeOption, QuietOption, ScaleOption, handle_errors,
                                 stderr_console)
from dicpipe.cli.calibrate import parse_numbers


@handle_errors
def command(
    source: Annotated[Path, typer.Argument(help="Sequence folder (with sequence.json) or one result file (.npz).",
                                           metavar="OUTDIR")],
    start: Annotated[str, typer.Option("--from", metavar="X0,Y0", help="One end of the gauge (px).")],
    end: Annotated[str, typer.Option("--to", metavar="X1,Y1", help="The other end of the gauge (px).")],
    output: Annotated[Path, typer.Option("--output", "-o", help="Table to write (.csv).")],
    plot: Annotated[Optional[Path], typer.Option("--plot", metavar="PNG",
                                                 help="Also draw strain against frame (needs matplotlib).")] = None,
    scale: ScaleOption = None,
    pixel_size: PixelSizeOption = None,
    overwrite: OverwriteOption = False,
    quiet: QuietOption = False,
) -> None:
    from dicpipe.io.inputs import check_input_file

    check_input_file(source, "Sequence folder", file_only=False)
    begin = parse_numbers(start, "--from", 2)
    finish = parse_numbers(end, "--to", 2)
    from dicpipe.drawing.figures import new_figure
    from dicpipe.gauges import extensometer, gauge_table, plot_gauge
    from dicpipe.io.atomic import atomic_outputs, check_outputs
    from dicpipe.units import resolve_scale

    given = resolve_scale(scale, pixel_size)
    outputs = [output] + ([plot] if plot else [])
    check_outputs(outputs, overwrite=overwrite, inputs=[source, scale])
    if plot is not None:
        new_figure()  # matplotlib missing: said before any work
    reading = extensometer(source, begin, finish, scale=given)
    with atomic_outputs(outputs) as temporaries:
        temporaries[0].write_text(gauge_table(reading), encoding="utf-8")
        if plot is not None:
            plot_gauge(reading, temporaries[1], fmt=(plot.suffix.lstrip(".").lower() or "png"))
    if not quiet:
        console = stderr_console()
        last = reading.strain[-1]
        console.print(f"{output}: gauge of {reading.length0:.1f} px, {len(reading.frames) - 1} frame(s); "
                      f"last frame {100 * last:.3f} % strain")
        for note in reading.notes:
            console.print(f"note: {note}")
