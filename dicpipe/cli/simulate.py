"""Simulate a speckle image pair with an exact ground truth (the DISTRESS simulator).

Writes DIR/reference.tif, DIR/deformed.tif (16-bit unless --bit-depth 8) and the
sidecar DIR/truth.json (schema dicpipe.truth/1); with --dense-truth also DIR/truth.npz
(u, v, dudx, dudy, dvdx, dvdy at every pixel centre). Both images are rendered from the
speckle geometry by exact area coverage; no image is interpolated. The specimen's length
L = 1 spans the image width; speckle size and spacing are fractions of L.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from dicpipe.cli._common import (OverwriteOption, QuietOption, ThreadsOption, handle_errors, stderr_console,
                                 with_settings, with_thread_budget)
from dicpipe.choices import FIELD_KEYS
from dicpipe.settings import SIMULATE
from dicpipe.simulate.presets import PRESETS


def _field_help() -> str:
    lines = ["", "\b", "Fields and their --param keys (description, unit, default):"]
    for name, keys in FIELD_KEYS.items():
        lines.append(f"  {name}:")
        for key, text in keys.items():
            lines.append(f"    {key}: {text}")
    lines += ["", "\b", f"Presets: {', '.join(PRESETS)} (the paper's image sets: size, r_a = r_d = 0.01, "
              "cantilever); explicit options override them."]
    return "\n".join(lines)


__doc__ = (__doc__ or "") + _field_help()


@handle_errors
@with_thread_budget
@with_settings(SIMULATE)
def command(
    output: Annotated[Path, typer.Option("--output", "-o", metavar="DIR",
                                         help="Folder to write the pair and truth.json into.")],
    settings: dict,
    threads: ThreadsOption = None,
    overwrite: OverwriteOption = False,
    quiet: QuietOption = False,
) -> None:
    # checked before the imports below, which load NumPy: a bad --size or --param costs nothing
    settings = SIMULATE.parsed(settings)
    width, height = settings["size"] or (None, None)
    dense_truth = settings["dense_truth"]
    from dicpipe.cli._common import progress_bar
    from dicpipe.io.atomic import check_output_folder, check_outputs
    from dicpipe.io.sidecar import write_simulation
    from dicpipe.simulate.camera import Camera
    from dicpipe.simulate.pair import (DEFORMED_NAME, DENSE_TRUTH_NAME, REFERENCE_NAME, SIDECAR_NAME, SpeckleOptions,
                                       simulate_pair)

    names = [REFERENCE_NAME, DEFORMED_NAME, SIDECAR_NAME] + ([DENSE_TRUTH_NAME] if dense_truth else [])
    check_output_folder(output)
    folder_existed = output.exists()
    check_outputs([output / name for name in names], overwrite=overwrite)
    try:
        with progress_bar("Rendering", quiet=quiet) as callback:
            pair = simulate_pair(preset=settings["preset"], width=width, height=height, field=settings["field"],
                                 field_params=settings["param"] or {},
                                 speckles=SpeckleOptions(**SIMULATE.group_values("speckles", settings)),
                                 camera=Camera(**SIMULATE.group_values("camera", settings)), seed=settings["seed"],
                                 with_dense_truth=dense_truth, progress=callback)
        written = write_simulation(output, pair, overwrite=overwrite)
    except BaseException:
        if not folder_existed and output.is_dir() and not any(output.iterdir()):
            output.rmdir()  # leave nothing behind, not even the folder made for the outputs
        raise
    for path in written:
        typer.echo(str(path))
    if not quiet:
        sidecar = pair.sidecar
        speckle = sidecar["speckle"]
        stderr_console().print(
            f"{sidecar['image']['width']} x {sidecar['image']['height']} px, {sidecar['image']['bit_depth']}-bit, "
            f"field {sidecar['field']['name']}, {speckle['count']} speckles of {speckle['diameter_px']:.3g} px "
            f"at {speckle['spacing_px']:.3g} px spacing; ss_min = {sidecar['ss_min']:.4g} px "
            f"(the paper's minimum recommended subset size; smallest odd subset {sidecar['ss_min_odd']} px)")
