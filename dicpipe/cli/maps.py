"""Draw maps of a measured field without a truth: u, v, magnitude and each strain component.

RESULT_OR_STRAIN is a result file of dicpipe correlate or a strain file of dicpipe strain (its
result, at the path recorded in it, is drawn too when it is still there). One PNG per field in
DIR, over the reference image (--on reference) or at the deformed positions over the deformed
image (--on deformed); --vectors adds a quiver to the magnitude map. Colour range: the 0.5-99.5
percentiles of the valid points, rounded out to round ticks; strain in % from 1 %, else
microstrain; axes in px or, with a scale, in its unit. Needs matplotlib (pip install 'dicpipe[plot]').
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from dicpipe.cli._common import (OverwriteOption, PixelSizeOption, QuietOption, ScaleOption, handle_errors,
                                 stderr_console)


def _load(path: Path, strain_path: Path | None):
    """The result and the strain field to draw, from the argument and --strain."""
    import zipfile

    from dicpipe.io.fieldfiles import load_result, load_strain

    try:  # a strain file holds exx.npy; anything else is read (and refused in one sentence) as a result
        with zipfile.ZipFile(path) as archive:
            is_strain = "exx.npy" in archive.namelist()
    except (OSError, zipfile.BadZipFile, EOFError, ValueError):
        is_strain = False
    if not is_strain:
        return load_result(path), (None if strain_path is None else load_strain(strain_path))
    strain = load_strain(path)
    source = strain.meta.get("input", {}).get("path") if isinstance(strain.meta.get("input"), dict) else None
    result = load_result(source) if source and Path(source).is_file() else None
    return result, strain


def _image_path(image: Path | None, meta: dict, on: str) -> Path | None:
    if image is not None:
        return image
    inputs = meta.get("inputs") or meta.get("source", {}).get("inputs") or {}
    entry = inputs.get("deformed" if on == "deformed" else "reference") if isinstance(inputs, dict) else None
    path = entry.get("path") if isinstance(entry, dict) else None
    return Path(path) if path and Path(path).is_file() else None


@handle_errors
def command(
    source: Annotated[Path, typer.Argument(help="Result (.npz) of dicpipe correlate or strain file of dicpipe strain.",
                                           metavar="RESULT_OR_STRAIN")],
    output: Annotated[Path, typer.Option("--output", "-o", metavar="DIR", help="Folder for the PNG maps.")],
    on: Annotated[str, typer.Option("--on", help="reference (the grid in the reference image) or deformed "
                                                 "(at x + u, y + v over the deformed image).")] = "reference",
    vectors: Annotated[bool, typer.Option("--vectors", help="Add displacement arrows to the magnitude map.")] = False,
    image: Annotated[Optional[Path], typer.Option(
        "--image", metavar="IMAGE", help="Image drawn under the fields (default: the reference, or the deformed "
                                         "image with --on deformed, from the result's meta).")] = None,
    strain: Annotated[Optional[Path], typer.Option(
        "--strain", "-s", metavar="STRAIN", help="With a result: its strain file, to draw as well.")] = None,
    scale: ScaleOption = None,
    pixel_size: PixelSizeOption = None,
    overwrite: OverwriteOption = False,
    quiet: QuietOption = False,
) -> None:
    from dicpipe.errors import ParameterError
    from dicpipe.io.inputs import check_input_file

    check_input_file(source, "Result or strain file", file_only=False)
    for path, what in ((strain, "Strain file"), (image, "Image")):
        if path is not None:
            check_input_file(path, what)
    if on not in ("reference", "deformed"):
        raise ParameterError(f"--on must be reference or deformed, not {on!r}.")
    from dicpipe.drawing.field_maps import field_maps, layers
    from dicpipe.drawing.figures import new_figure
    from dicpipe.io.atomic import atomic_outputs, check_output_folder, check_outputs
    from dicpipe.io.images import read_image
    from dicpipe.units import resolve_scale

    check_output_folder(output)
    given = resolve_scale(scale, pixel_size)
    new_figure()  # matplotlib missing: one sentence before any work
    result, strain_field = _load(source, strain)
    names = [layer.name for layer in layers(result, strain_field)]
    targets = [output / f"{name}.png" for name in names]
    check_outputs(targets, overwrite=overwrite, inputs=[source, strain, image, scale])
    meta = (result or strain_field).meta
    image_path = _image_path(image, meta, on)
    picture = read_image(image_path).data if image_path is not None else None
    figures = field_maps(result, strain_field, on=on, vectors=vectors, image=picture, scale=given)
    with atomic_outputs(targets) as temporaries:
        for name, temporary in zip(names, temporaries):
            figures[name].savefig(temporary, format="png")
    if not quiet:
        under = f"over {image_path}" if image_path is not None else "on a blank background (no image found)"
        stderr_console().print(f"{len(targets)} maps in {output} ({', '.join(names)}), {under}")
