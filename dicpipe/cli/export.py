"""Export a result to CSV, MATLAB .mat or legacy VTK (ParaView); format from --format or the suffix.

CSV: one row per point (x, y, u, v, gradients, strains, zncc, status name).
MAT: grid-shaped arrays and the meta as a JSON string. VTK: STRUCTURED_POINTS with
a displacement vector field and scalars; NaN where a point is invalid.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from dicpipe.cli._common import OverwriteOption, QuietOption, handle_errors, stderr_console


@handle_errors
def command(
    result: Annotated[Path, typer.Argument(metavar="RESULT", help="Result file (.npz) written by dicpipe correlate.")],
    output: Annotated[Path, typer.Option("--output", "-o", metavar="PATH", help="File to write (.csv, .mat or .vtk).")],
    fmt: Annotated[Optional[str], typer.Option("--format", "-f", metavar="NAME",
                                               help="csv, mat or vtk (default: from the suffix).")
                   ] = None,
    strain: Annotated[Optional[Path], typer.Option("--strain", "-s", metavar="STRAIN",
                                                   help="Strain file (.npz) to include.")] = None,
    overwrite: OverwriteOption = False,
    quiet: QuietOption = False,
    scale: Annotated[Optional[Path], typer.Option(
        "--scale", metavar="SCALE.json", help="Scale from dicpipe calibrate, for results made without one: "
                                              "x, y, u, v also in its unit.")] = None,
    pixel_size: Annotated[Optional[str], typer.Option(
        "--pixel-size", metavar="LENGTH", help="Or the length of one pixel, e.g. 0.0125mm.")] = None,
) -> None:
    from dicpipe.export import infer_format, write_csv, write_mat, write_vtk
    from dicpipe.io.atomic import atomic_outputs, check_outputs
    from dicpipe.io.fieldfiles import load_result, load_strain

    kind = infer_format(output.suffix, fmt)
    check_outputs([output], overwrite=overwrite, inputs=[result, strain, scale])
    from dicpipe.units import resolve_scale

    image_scale = resolve_scale(scale, pixel_size)
    field = load_result(result)
    if image_scale is not None:
        field.meta["scale"] = image_scale
    strain_field = load_strain(strain) if strain is not None else None
    with atomic_outputs([output]) as (tmp,):
        if kind == "csv":
            with open(tmp, "w", encoding="utf-8", newline="") as handle:
                write_csv(handle, field, strain_field)
        elif kind == "vtk":
            with open(tmp, "w", encoding="ascii", newline="") as handle:
                write_vtk(handle, field, strain_field, title=f"dicpipe result {result.name}")
        else:
            with open(tmp, "wb") as handle:
                write_mat(handle, field, strain_field)
    if not quiet:
        stderr_console().print(f"wrote {output} ({kind}, {field.x.size} points)")
