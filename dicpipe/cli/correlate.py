"""Measure the displacement field between a reference and a deformed image.

Basic DIC (integer ZNCC search + quadratic peak fit, Chen et al. 1993) or Extended
DIC (first- or second-order subsets refined by inverse-compositional Gauss-Newton).
Writes a result file (.npz): x, y, u, v, valid, status, zncc, iterations and, for
Extended DIC, dudx, dudy, dvdx, dvdy on the grid, plus the run's metadata.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated, Optional

import typer

from dicpipe.cli._common import OverwriteOption, QuietOption, handle_errors, progress_bar, stderr_console
from dicpipe.correlate.interp import DEFAULT_INTERPOLATION, INTERPOLATIONS
from dicpipe.correlate.pipeline import (DEFAULT_SEARCH_RADIUS, DEFAULT_STEP, DEFAULT_SUBSET_SIZE,
                                        DEFAULT_ZNCC_THRESHOLD, INITIAL_GUESSES)
from dicpipe.errors import ParameterError


def _numbers(text: str | None, option: str, count: int, kind: type):
    """Parse ``"a,b,..."`` into ``count`` numbers of ``kind``; None stays None."""
    if text is None:
        return None
    parts = [part.strip() for part in text.split(",")]
    try:
        values = tuple(kind(part) for part in parts)
    except ValueError:
        values = ()
    if len(values) != count:
        names = "X0,Y0,X1,Y1" if count == 4 else "X,Y"
        what = "whole numbers" if kind is int else "numbers"
        msg = f"{option} must be {count} {what} {names} separated by commas, not {text!r}."
        raise ParameterError(msg)
    return values


def _tolerance(text: str | None):
    if text is None or text == "paper":
        return text
    try:
        return float(text)
    except ValueError:
        msg = f"--tolerance must be a positive number or 'paper', not {text!r}."
        raise ParameterError(msg) from None


@handle_errors
def command(
    reference: Annotated[Path, typer.Argument(help="Reference image (TIFF 8/16-bit/float, PNG, BMP, JPEG).")],
    deformed: Annotated[Path, typer.Argument(help="Deformed image, same size as the reference.")],
    output: Annotated[Path, typer.Option("--output", "-o", help="Result file to write (.npz).")],
    method: Annotated[str, typer.Option(help="basic or extended.")] = "extended",
    subset_size: Annotated[int, typer.Option(help="Side of the square subset, odd, px.")] = DEFAULT_SUBSET_SIZE,
    step: Annotated[int, typer.Option(help="Distance between points of interest, px.")] = DEFAULT_STEP,
    roi: Annotated[Optional[str], typer.Option(
        help="X0,Y0,X1,Y1: pixel bounds, inclusive-exclusive (columns X0..X1-1, rows Y0..Y1-1); "
             "points and their whole subsets lie inside. Default: the whole image.")] = None,
    mask: Annotated[Optional[Path], typer.Option(
        help="Mask image, same size: non-zero = measure. A point is measured if its centre and at "
             "least 90 % of its subset are in the mask.")] = None,
    search_radius: Annotated[int, typer.Option(
        help="Integer search window -R..R px around zero; larger displacements switch to a "
             "seeded search automatically.")] = DEFAULT_SEARCH_RADIUS,
    interpolation: Annotated[str, typer.Option(
        help=f"Interpolation of the deformed image (Extended DIC): {', '.join(INTERPOLATIONS)}.")
    ] = DEFAULT_INTERPOLATION,
    prefilter_sigma: Annotated[float, typer.Option(help="Gaussian prefilter of both images, px; 0 = off.")] = 0.0,
    max_iterations: Annotated[int, typer.Option(help="Gauss-Newton iteration limit per point.")] = 40,
    tolerance: Annotated[Optional[str], typer.Option(
        help="Convergence tolerance (a number, px) or 'paper' (the DISTRESS paper's criteria). "
             "Default: the IC-GN module's measured default.")] = None,
    shape_function: Annotated[str, typer.Option(help="affine or quadratic (Extended DIC).")] = "affine",
    seed_point: Annotated[Optional[str], typer.Option(
        help="X,Y of the seed for the seeded search; default: a well-textured point near the ROI centre.")
    ] = None,
    zncc_threshold: Annotated[float, typer.Option(
        help="Points with a lower ZNCC are flagged LOW_CORRELATION.")] = DEFAULT_ZNCC_THRESHOLD,
    initial_guess: Annotated[str, typer.Option(
        help=f"One of {', '.join(INITIAL_GUESSES)}. auto: search around zero, falling back to "
             "seeded when the search fails at more than 10 % of the points; search: only the "
             "search; seeded: a global seed search and reliability-guided propagation.")] = "auto",
    overwrite: OverwriteOption = False,
    quiet: QuietOption = False,
) -> None:
    from dicpipe.correlate.pipeline import CorrelateOptions, correlate_pair
    from dicpipe.io.atomic import check_outputs
    from dicpipe.io.fieldfiles import save_result
    from dicpipe.io.images import read_image

    options = CorrelateOptions(
        method=method, subset_size=subset_size, step=step, roi=_numbers(roi, "--roi", 4, int),
        search_radius=search_radius, interpolation=interpolation, prefilter_sigma=prefilter_sigma,
        max_iterations=max_iterations, tolerance=_tolerance(tolerance), shape_function=shape_function,
        seed_point=_numbers(seed_point, "--seed-point", 2, float), zncc_threshold=zncc_threshold,
        initial_guess=initial_guess)
    check_outputs([output], overwrite=overwrite)
    started = time.perf_counter()
    reference_image = read_image(reference)
    deformed_image = read_image(deformed)
    mask_image = read_image(mask) if mask is not None else None
    load_seconds = time.perf_counter() - started
    if reference_image.shape != deformed_image.shape:
        msg = (f"Images {reference} ({reference_image.shape[1]} x {reference_image.shape[0]} px) and "
               f"{deformed} ({deformed_image.shape[1]} x {deformed_image.shape[0]} px) differ in size; "
               f"they must be the same.")
        raise ParameterError(msg)
    if mask_image is not None and mask_image.shape != reference_image.shape:
        msg = (f"Mask {mask} is {mask_image.shape[1]} x {mask_image.shape[0]} px but the images are "
               f"{reference_image.shape[1]} x {reference_image.shape[0]} px; they must be the same size.")
        raise ParameterError(msg)
    if mask_image is not None and not mask_image.data.any():
        msg = f"Mask {mask} is empty (no non-zero pixel), so there is nothing to measure."
        raise ParameterError(msg)
    with progress_bar(f"correlate ({options.method})", quiet=quiet) as callback:
        field = correlate_pair(reference_image.data, deformed_image.data, options,
                               mask=None if mask_image is None else mask_image.data, progress=callback)
    field.meta["inputs"] = {
        "reference": {"path": str(reference), "sha256": reference_image.sha256,
                      "bit_depth": reference_image.bit_depth},
        "deformed": {"path": str(deformed), "sha256": deformed_image.sha256,
                     "bit_depth": deformed_image.bit_depth},
        "mask": None if mask_image is None else {"path": str(mask), "sha256": mask_image.sha256},
    }
    field.meta["timings"]["load"] = load_seconds
    save_result(output, field)
    if not quiet:
        meta = field.meta
        stderr_console().print(
            f"{output}: {meta['method']} DIC, {meta['n_valid']} of {meta['n_points']} points valid "
            f"({meta['n_measurable']} measurable), {meta['timings']['total']:.2f} s")
