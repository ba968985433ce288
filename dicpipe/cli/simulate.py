"""Simulate a speckle image pair with an exact ground truth (the DISTRESS simulator).

Writes DIR/reference.tif, DIR/deformed.tif (16-bit unless --bit-depth 8) and the
sidecar DIR/truth.json (schema dicpipe.truth/1); with --dense-truth also DIR/truth.npz
(u, v, dudx, dudy, dvdx, dvdy at every pixel centre). Both images are rendered from the
speckle geometry by exact area coverage; no image is interpolated. The specimen's length
L = 1 spans the image width; speckle size and spacing are fractions of L.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, List, Optional

import typer

from dicpipe.cli._common import (OverwriteOption, QuietOption, ThreadsOption, handle_errors, stderr_console,
                                 with_thread_budget)
from dicpipe.choices import FIELD_KEYS
from dicpipe.errors import ParameterError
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


def _parse_size(text: str) -> tuple[int, int]:
    """``W`` or ``WxH`` (pixels) -> (width, height)."""
    parts = text.lower().replace(" ", "").split("x")
    try:
        numbers = [int(part) for part in parts]
    except ValueError:
        numbers = []
    if len(numbers) not in (1, 2) or min(numbers) <= 0:
        msg = f"--size must be W or WxH with positive whole pixels (e.g. 500 or 640x480), not {text!r}."
        raise ParameterError(msg)
    return (numbers[0], numbers[-1])


def _parse_params(items: list[str]) -> dict[str, str]:
    params: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            msg = f"--param must be KEY=VALUE (e.g. --param u=0.5), not {item!r}."
            raise ParameterError(msg)
        params[key.strip()] = value.strip()
    return params


@handle_errors
@with_thread_budget
def command(
    output: Annotated[Path, typer.Option("--output", "-o", help="Folder to write the pair and truth.json into.")],
    preset: Annotated[Optional[str], typer.Option("--preset", help=f"One of: {', '.join(PRESETS)}.")] = None,
    size: Annotated[Optional[str], typer.Option("--size", help="Image size W or WxH in px (default 500).")] = None,
    field: Annotated[Optional[str], typer.Option(
        "--field", help=f"Displacement field: {', '.join(FIELD_KEYS)} (default translation).")] = None,
    param: Annotated[Optional[List[str]], typer.Option(
        "--param", help="Field parameter KEY=VALUE (repeatable); keys listed above.")] = None,
    speckle_size: Annotated[Optional[float], typer.Option(
        "--speckle-size", help="Speckle diameter, fraction of L (default 0.01).")] = None,
    speckle_spacing: Annotated[Optional[float], typer.Option(
        "--speckle-spacing", help="Mean speckle centre spacing = cell side, fraction of L (default 0.01); "
                                  "at least size/2 and 1 px.")] = None,
    speckle_size_jitter: Annotated[float, typer.Option(
        "--speckle-size-jitter", help="Relative standard deviation of the diameters.")] = 0.0,
    speckle_motion: Annotated[str, typer.Option(
        "--speckle-motion", help="rigid: discs keep their shape and move with their centre (the paper); "
                                 "deform: discs become the ellipses of the local affine map.")] = "rigid",
    background: Annotated[float, typer.Option(
        "--background", help="Background grey, fraction of full scale.")] = 0.1,
    speckle_grey: Annotated[float, typer.Option(
        "--speckle-grey", help="Speckle grey, fraction of full scale (bright on dark by default).")] = 0.9,
    bit_depth: Annotated[int, typer.Option("--bit-depth", help="8 or 16.")] = 16,
    blur_sigma: Annotated[float, typer.Option(
        "--blur-sigma", help="Gaussian optics blur sigma, px (0 = none).")] = 0.0,
    blur_method: Annotated[str, typer.Option(
        "--blur-method", help="continuous: the PSF acts on the continuous pattern, integrated over each pixel "
                              "(exact cell coverage, f x f cells per pixel); discrete: a Gaussian filter of the "
                              "pixel-sampled coverage (aliased; the first method, for comparison).")] = "continuous",
    blur_oversample: Annotated[int, typer.Option(
        "--blur-oversample", help="Cells per pixel side of the continuous blur (0 = from sigma: "
                                  "clip(ceil(4/sigma), 8, 32)).")] = 0,
    noise_sigma: Annotated[float, typer.Option(
        "--noise-sigma", help="Gaussian read noise sigma, grey levels of the output bit depth.")] = 0.0,
    shot_noise: Annotated[float, typer.Option(
        "--shot-noise", help="Poisson shot noise: full-well electrons at full scale (0 = off).")] = 0.0,
    brightness: Annotated[float, typer.Option(
        "--brightness", help="Deformed image: add this fraction of full scale.")] = 0.0,
    contrast: Annotated[float, typer.Option(
        "--contrast", help="Deformed image: multiply intensities by this factor.")] = 1.0,
    seed: Annotated[int, typer.Option("--seed", help="Random seed of pattern and noise (>= 0).")] = 0,
    dense_truth: Annotated[bool, typer.Option(
        "--dense-truth", help="Also write truth.npz with the truth at every pixel.")] = False,
    threads: ThreadsOption = None,
    overwrite: OverwriteOption = False,
    quiet: QuietOption = False,
) -> None:
    # parsed before the imports below, which load NumPy: a bad --size or --param costs nothing
    width, height = _parse_size(size) if size is not None else (None, None)
    params = _parse_params(param or [])
    from dicpipe.cli._common import progress_bar
    from dicpipe.io.atomic import check_output_folder, check_outputs
    from dicpipe.io.sidecar import write_simulation
    from dicpipe.simulate.pair import DEFORMED_NAME, DENSE_TRUTH_NAME, REFERENCE_NAME, SIDECAR_NAME, simulate_pair

    names = [REFERENCE_NAME, DEFORMED_NAME, SIDECAR_NAME] + ([DENSE_TRUTH_NAME] if dense_truth else [])
    check_output_folder(output)
    folder_existed = output.exists()
    check_outputs([output / name for name in names], overwrite=overwrite)
    try:
        with progress_bar("Rendering", quiet=quiet) as callback:
            pair = simulate_pair(preset=preset, width=width, height=height, field=field, field_params=params,
                                 speckle_size=speckle_size, speckle_spacing=speckle_spacing,
                                 speckle_size_jitter=speckle_size_jitter, speckle_motion=speckle_motion,
                                 background=background, speckle_grey=speckle_grey, bit_depth=bit_depth,
                                 blur_sigma=blur_sigma, blur_method=blur_method, blur_oversample=blur_oversample,
                                 noise_sigma=noise_sigma, shot_noise=shot_noise,
                                 brightness=brightness, contrast=contrast, seed=seed, with_dense_truth=dense_truth,
                                 progress=callback)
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
