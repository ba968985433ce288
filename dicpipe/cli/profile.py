"""Values along a line: u, v (and, with --strain, exx, eyy, gxy and the strain along the line).

The line runs from X0,Y0 to X1,Y1 in the reference image (px) and is sampled every half
grid step (or at --points N evenly spaced points); values are interpolated bilinearly on the
result's grid. Writes a CSV table; with a scale (correlate --scale, or --scale here) lengths
and displacements also in its unit.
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
    result: Annotated[Path, typer.Argument(help="Result file (.npz) written by dicpipe correlate.",
                                           metavar="RESULT")],
    line: Annotated[str, typer.Option("--line", metavar="X0,Y0,X1,Y1", help="The line's two ends (px).")],
    output: Annotated[Path, typer.Option("--output", "-o", help="Table to write (.csv).")],
    strain: Annotated[Optional[Path], typer.Option(
        "--strain", "-s", metavar="STRAIN", help="Strain file (.npz) of this result to sample too.")] = None,
    points: Annotated[Optional[int], typer.Option(
        "--points", metavar="N", help="Samples along the line, ends included. Default: one every half step.")
    ] = None,
    plot: Annotated[Optional[Path], typer.Option("--plot", metavar="PNG",
                                                 help="Also draw the profile (needs matplotlib).")] = None,
    scale: ScaleOption = None,
    pixel_size: PixelSizeOption = None,
    overwrite: OverwriteOption = False,
    quiet: QuietOption = False,
) -> None:
    from dicpipe.io.inputs import check_input_file

    check_input_file(result, "Result file", file_only=False)
    if strain is not None:
        check_input_file(strain, "Strain file", file_only=False)
    ends = parse_numbers(line, "--line", 4)
    from dicpipe.drawing.figures import new_figure
    from dicpipe.gauges import plot_profile, profile, profile_table
    from dicpipe.io.atomic import atomic_outputs, check_outputs
    from dicpipe.io.fieldfiles import load_result, load_strain
    from dicpipe.units import resolve_scale

    given = resolve_scale(scale, pixel_size)
    outputs = [output] + ([plot] if plot else [])
    check_outputs(outputs, overwrite=overwrite, inputs=[result, strain, scale])
    if plot is not None:
        new_figure()  # matplotlib missing: said before any work
    field = load_result(result)
    strain_field = None if strain is None else load_strain(strain)
    if strain_field is not None and strain_field.x.shape != field.x.shape:
        from dicpipe.errors import ParameterError

        raise ParameterError(f"Strain file {strain} has a grid of {strain_field.x.shape}, the result {field.x.shape}; "
                             f"give the strain of this result.")
    prof = profile(field, ends, strain=strain_field, n_points=points, scale=given)
    with atomic_outputs(outputs) as temporaries:
        temporaries[0].write_text(profile_table(prof), encoding="utf-8")
        if plot is not None:
            plot_profile(prof, temporaries[1], fmt=(plot.suffix.lstrip(".").lower() or "png"))
    if not quiet:
        import numpy as np

        valid = int(np.isfinite(prof.columns["u_px"]).sum())
        stderr_console().print(f"{output}: {prof.distance.size} points along {prof.distance[-1]:.1f} px, "
                               f"{valid} measured")
