"""Measure the image scale (length per pixel) and write it as scale.json.

Two marks a known distance apart in the reference image (--points X0,Y0,X1,Y1 --distance 50mm),
or the pixel size given directly (--pixel-size 0.0125mm). Units: mm, um, m, in. Give the file
to correlate --scale (recorded in the result's meta) or to export, maps, score, extensometer
and profile --scale, which then report coordinates and displacements in that unit beside pixels.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from dicpipe.cli._common import OverwriteOption, QuietOption, handle_errors, stderr_console


def parse_numbers(text: str, option: str, count: int) -> tuple[float, ...]:
    """``"a,b,..."`` as ``count`` numbers, or one sentence naming the option."""
    from dicpipe.errors import ParameterError

    parts = [part.strip() for part in str(text).split(",")]
    try:
        values = tuple(float(part) for part in parts)
    except ValueError:
        values = ()
    if len(values) != count or not all(value == value and abs(value) != float("inf") for value in values):
        names = {2: "X,Y", 4: "X0,Y0,X1,Y1"}[count]
        msg = f"{option} must be {count} numbers {names} separated by commas (px), not {text!r}."
        raise ParameterError(msg)
    return values


@handle_errors
def command(
    reference: Annotated[Path, typer.Argument(help="Reference image (the marks are measured on it).",
                                              metavar="IMAGE")],
    output: Annotated[Path, typer.Option("--output", "-o", help="Scale file to write (.json).")],
    points: Annotated[Optional[str], typer.Option(
        "--points", metavar="X0,Y0,X1,Y1", help="Two marks in the image (px, x = column, y = row).")] = None,
    distance: Annotated[Optional[str], typer.Option(
        "--distance", metavar="LENGTH", help="Their real distance with a unit, e.g. 50mm.")] = None,
    pixel_size: Annotated[Optional[str], typer.Option(
        "--pixel-size", metavar="LENGTH", help="Instead of --points: the length of one pixel, e.g. 0.0125mm.")
    ] = None,
    plot: Annotated[Optional[Path], typer.Option(
        "--plot", metavar="PNG", help="Also draw the marks over the image (PNG).")] = None,
    overwrite: OverwriteOption = False,
    quiet: QuietOption = False,
) -> None:
    from dicpipe.errors import ParameterError
    from dicpipe.io.inputs import check_input_file

    check_input_file(reference)
    if pixel_size is not None and (points is not None or distance is not None):
        raise ParameterError("Give --pixel-size alone, or --points with --distance, not both.")
    if pixel_size is None and (points is None or distance is None):
        raise ParameterError("Give --points X0,Y0,X1,Y1 with --distance LENGTH (e.g. 50mm), or --pixel-size LENGTH.")
    if plot is not None and pixel_size is not None:
        raise ParameterError("--plot draws the --points marks; without them there is nothing to draw.")
    marks = None if points is None else parse_numbers(points, "--points", 4)
    from dicpipe.gauges import calibrate, draw_calibration
    from dicpipe.io.atomic import atomic_outputs, check_outputs
    from dicpipe.io.images import read_image

    check_outputs([output] + ([plot] if plot else []), overwrite=overwrite, inputs=[reference])
    image = read_image(reference)
    scale = calibrate(image, marks, distance=distance, pixel_size=pixel_size)
    scale["reference"] = {"path": str(reference), "sha256": image.sha256}
    import json

    paths = [output] + ([plot] if plot else [])
    with atomic_outputs(paths) as temporaries:
        temporaries[0].write_text(json.dumps(scale, indent=2) + "\n", encoding="utf-8")
        if plot is not None:
            from dicpipe.drawing.maps import write_png

            write_png(temporaries[1], draw_calibration(image.data, scale))
    if not quiet:
        stderr_console().print(f"{output}: 1 px = {scale['pixel_size']:.6g} {scale['unit']} ({scale['how']})")
