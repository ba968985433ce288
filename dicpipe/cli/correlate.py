"""Measure the displacement field between a reference and one or more deformed images.

Basic DIC (integer ZNCC search + quadratic peak fit, Chen et al. 1993) or Extended
DIC (first- or second-order subsets refined by inverse-compositional Gauss-Newton).
Writes a result file (.npz): x, y, u, v, valid, status, zncc, iterations and, for
Extended DIC, dudx, dudy, dvdx, dvdy on the grid, plus the run's metadata.

With several deformed images (or a quoted glob pattern such as 'frames/*.tif',
expanded in natural order) -o is a folder: one OUTDIR/<image stem>.npz per image and
OUTDIR/sequence.json, each image against the reference (--reference-mode fixed), the
previous image (incremental) or a reference refreshed every N images (every:N), the
fields always relative to REFERENCE.
"""

from __future__ import annotations

import glob
import json
import re
import time
from pathlib import Path
from typing import Annotated, Optional

import typer

from dicpipe.cli._common import (OverwriteOption, QuietOption, ThreadsOption, handle_errors, progress_bar,
                                 stderr_console, with_thread_budget)
from dicpipe.choices import (DEFAULT_INTERPOLATION, DEFAULT_SEARCH_RADIUS, DEFAULT_STEP, DEFAULT_SUBSET_SIZE,
                             DEFAULT_ZNCC_THRESHOLD, INITIAL_GUESSES, INTERPOLATIONS)
from dicpipe.errors import ParameterError

SUMMARY_NAME = "sequence.json"
_GLOB_CHARACTERS = re.compile(r"[*?\[]")


def _natural_key(path: Path):
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", str(path))]


def expand_images(arguments: list[Path]) -> tuple[list[Path], bool]:
    """The deformed images: glob patterns expanded (natural order), literal paths kept.

    Returns the paths and whether any argument was a pattern.
    """
    images: list[Path] = []
    pattern_given = False
    for argument in arguments:
        text = str(argument)
        if _GLOB_CHARACTERS.search(text) and not Path(text).exists():
            pattern_given = True
            matches = sorted((Path(m) for m in glob.glob(text) if Path(m).is_file()), key=_natural_key)
            if not matches:
                msg = f"The pattern {text!r} matches no file; quote it so that dicpipe expands it, and check the folder."
                raise ParameterError(msg)
            images.extend(matches)
        else:
            images.append(Path(text))
    return images, pattern_given


class _ImageLoader:
    """Reads one image when called (picklable, for worker processes)."""

    def __init__(self, path: Path):
        self.path = path

    def __call__(self):
        from dicpipe.io.images import read_image

        return read_image(self.path).data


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
@with_thread_budget
def command(
    reference: Annotated[Path, typer.Argument(help="Reference image (TIFF 8/16-bit/float, PNG, BMP, JPEG).")],
    deformed: Annotated[list[Path], typer.Argument(
        help="Deformed image(s), same size as the reference, or a quoted glob pattern ('frames/*.tif').")],
    output: Annotated[Path, typer.Option("--output", "-o", help=(
        "Result file to write (.npz) for one deformed image; a folder for several (one <stem>.npz per "
        "image and sequence.json)."))],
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
    seed_zncc_threshold: Annotated[Optional[float], typer.Option(
        help="ZNCC a seed of the seeded path must reach after solving (at least --zncc-threshold); "
             "default 0.9. Particle (PIV) images correlate less: see the README.")] = None,
    initial_guess: Annotated[str, typer.Option(
        help=f"One of {', '.join(INITIAL_GUESSES)}. auto: search around zero, falling back to "
             "seeded when the search fails at more than 10 % of the points, and to features when "
             "the seeded path leaves more than half of the points unsolved; search: only the "
             "search; seeded: a global seed search and reliability-guided propagation; features: "
             "one affine map from matched ORB keypoints (large rotations).")] = "auto",
    curvature_correction: Annotated[bool, typer.Option(
        "--curvature-correction/--no-curvature-correction",
        help="Extended DIC, affine: subtract the shape function's model error on a curved field, "
             "1/2 (u_xx + u_yy) (S^2 - 1)/12, with the second derivatives fitted to the measured "
             "gradients. For smooth fields in low-noise images (with --prefilter-sigma 1 on unblurred "
             "synthetic images).")] = False,
    curvature_window: Annotated[Optional[int], typer.Option(
        help="Width (px) of the window the second derivatives are fitted over (at least two steps); "
             "default: three subsets.")] = None,
    reference_mode: Annotated[str, typer.Option(
        help="Sequences: fixed (each image against REFERENCE), incremental (each against the previous "
             "image, accumulated back to REFERENCE) or every:N (reference refreshed every N images).")
    ] = "fixed",
    jobs: Annotated[int, typer.Option(
        help="Sequences in fixed mode: images measured in N worker processes, each with --threads / N "
             "threads (at least 1); other modes run in order, since each image depends on the previous "
             "one.")] = 1,
    resume: Annotated[bool, typer.Option(
        "--resume", help="Sequences in fixed mode: keep the results of an interrupted run that are complete "
                         "(same images and options, by content hash) and measure the others.")] = False,
    threads: ThreadsOption = None,
    overwrite: OverwriteOption = False,
    quiet: QuietOption = False,
    scheduler: Annotated[Optional[str], typer.Option(
        metavar="local|tcp://HOST:PORT",
        help="Run on a Dask cluster (pip install 'dicpipe[cluster]'; docs/cluster.md): local starts --jobs "
             "worker processes of --threads threads each, tcp://HOST:PORT uses a running scheduler. Sequences: "
             "one task per image (fixed, every:N); incremental sequences and single pairs: the points in "
             "chunks.")] = None,
) -> None:
    from dicpipe.io.inputs import check_input_file

    # a mistyped path is the commonest error: refused before NumPy and OpenCV load
    check_input_file(reference)
    if mask is not None:
        check_input_file(mask, "Mask")
    from dicpipe.correlate.checks import check_tolerance
    from dicpipe.correlate.pipeline import CorrelateOptions
    from dicpipe.io.atomic import FILE_SUFFIXES

    options = CorrelateOptions(
        method=method, subset_size=subset_size, step=step, roi=_numbers(roi, "--roi", 4, int),
        search_radius=search_radius, interpolation=interpolation, prefilter_sigma=prefilter_sigma,
        max_iterations=max_iterations, tolerance=_tolerance(tolerance), shape_function=shape_function,
        seed_point=_numbers(seed_point, "--seed-point", 2, float), zncc_threshold=zncc_threshold,
        initial_guess=initial_guess, seed_zncc_threshold=seed_zncc_threshold,
        curvature_correction=curvature_correction, curvature_window=curvature_window)
    check_tolerance(options.tolerance)
    images, pattern_given = expand_images(list(deformed))
    if scheduler is not None:  # the same outputs, the work on a Dask cluster (dicpipe/cli/_cluster.py)
        from dicpipe.cli._cluster import correlate as correlate_on_cluster

        correlate_on_cluster(reference, images, pattern_given, output, options, mask=mask,
                             reference_mode=reference_mode, jobs=jobs, threads=threads, overwrite=overwrite,
                             quiet=quiet, resume=resume, scheduler=scheduler)
        return
    if len(images) == 1 and not pattern_given and output.suffix.lower() == ".npz":
        if resume:
            msg = "--resume continues a sequence (several deformed images and an -o folder), not one pair."
            raise ParameterError(msg)
        _pair(reference, images[0], output, options, mask=mask, overwrite=overwrite, quiet=quiet)
        return
    if len(images) == 1 and not pattern_given and not output.is_dir() and output.suffix.lower() in FILE_SUFFIXES:
        msg = f"With one deformed image -o is the result file, named .npz, not {output}."
        raise ParameterError(msg)
    if output.suffix.lower() == ".npz":
        msg = (f"With {len(images)} deformed images -o must be a folder (one <image stem>.npz per image), "
               f"not the file name {output}.")
        raise ParameterError(msg)
    _sequence(reference, images, output, options, mask=mask, reference_mode=reference_mode, jobs=jobs,
              overwrite=overwrite, quiet=quiet, resume=resume)


def _pair(reference: Path, deformed: Path, output: Path, options, *, mask: Path | None, overwrite: bool,
          quiet: bool) -> None:
    from dicpipe.correlate.checks import check_seed_point
    from dicpipe.correlate.pipeline import correlate_pair
    from dicpipe.io.atomic import check_outputs
    from dicpipe.io.fieldfiles import save_result
    from dicpipe.io.images import read_image
    from dicpipe.threads import budget

    check_outputs([output], overwrite=overwrite, inputs=[reference, deformed, mask])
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
    check_seed_point(options.seed_point, options.roi, reference_image.shape)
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
    field.meta["threads"] = budget()
    save_result(output, field)
    typer.echo(str(output))
    if not quiet:
        meta = field.meta
        stderr_console().print(
            f"{output}: {meta['method']} DIC, {meta['n_valid']} of {meta['n_points']} points valid "
            f"({meta['n_measurable']} measurable), {meta['timings']['total']:.2f} s")


def _read_mask(mask: Path | None, shape) -> object:
    from dicpipe.io.images import read_image

    if mask is None:
        return None
    mask_image = read_image(mask)
    if mask_image.shape != shape:
        msg = (f"Mask {mask} is {mask_image.shape[1]} x {mask_image.shape[0]} px but the images are "
               f"{shape[1]} x {shape[0]} px; they must be the same size.")
        raise ParameterError(msg)
    if not mask_image.data.any():
        msg = f"Mask {mask} is empty (no non-zero pixel), so there is nothing to measure."
        raise ParameterError(msg)
    return mask_image


def _sequence(reference: Path, images: list[Path], folder: Path, options, *, mask: Path | None,
              reference_mode: str, jobs: int, overwrite: bool, quiet: bool, resume: bool = False) -> None:
    from dicpipe.cli._common import fail
    from dicpipe.correlate.checks import check_seed_point
    from dicpipe.correlate.sequence import correlate_sequence, parse_reference_mode
    from dicpipe.io.atomic import atomic_outputs, check_output_folder, check_outputs
    from dicpipe.io.fieldfiles import save_result
    from dicpipe.io.images import read_image, sha256_file
    from dicpipe.io.resume import RESUME_KEY, completed_frames, frame_key, summary_row
    from dicpipe.threads import budget

    if parse_reference_mode(reference_mode) is not None and resume:
        msg = (f"--resume continues only --reference-mode fixed sequences; in {reference_mode} mode each image "
               f"depends on the one before, so run it again from the start.")
        raise ParameterError(msg)
    if folder.exists() and not folder.is_dir():
        msg = f"Output {folder} is a file; with several deformed images -o must be a folder."
        raise ParameterError(msg)
    check_output_folder(folder)
    outputs = [folder / f"{image.stem}.npz" for image in images]
    seen: dict[Path, Path] = {}
    for image, output in zip(images, outputs):
        if output in seen:
            msg = (f"Images {seen[output]} and {image} would both be written to {output}; "
                   f"give images with different names.")
            raise ParameterError(msg)
        seen[output] = image
    summary_path = folder / SUMMARY_NAME
    check_outputs([*outputs, summary_path], overwrite=overwrite or resume, inputs=[reference, *images, mask])
    reference_image = read_image(reference)
    check_seed_point(options.seed_point, options.roi, reference_image.shape)
    mask_image = _read_mask(mask, reference_image.shape)

    def key(deformed_sha256: str | None) -> str:
        return frame_key(reference_sha256=reference_image.sha256, deformed_sha256=deformed_sha256,
                         mask_sha256=None if mask_image is None else mask_image.sha256, options=options,
                         reference_mode=reference_mode)

    done = completed_frames(outputs, [key(sha256_file(image)) for image in images],
                            overwrite=overwrite) if resume else {}
    console = None if quiet else stderr_console()
    rows: dict[int, dict] = {index: summary_row(field, images[index], outputs[index], reference)
                             for index, field in done.items()}
    failures: list[str] = []
    if done and console is not None:
        console.print(f"resume: {len(done)} of {len(images)} results are complete and kept")

    def write(result) -> None:
        frame = result.index
        image, output = images[frame], outputs[frame]
        row = {"image": str(image), "file": str(output), "reference": (str(reference) if result.reference < 0
                                                                       else str(images[result.reference])),
               "seconds": round(result.seconds, 4)}
        if result.field is None:
            row.update(status="error", error=result.error, n_valid=0, n_points=0, mean_iterations=None)
            failures.append(str(image))
            sys_stderr(f"{image}: {result.error}.")
        else:
            field = result.field
            try:
                digest = sha256_file(image)
            except OSError:
                digest = None
            field.meta["inputs"] = {
                "reference": {"path": str(reference), "sha256": reference_image.sha256,
                              "bit_depth": reference_image.bit_depth},
                "deformed": {"path": str(image), "sha256": digest},
                "mask": None if mask_image is None else {"path": str(mask), "sha256": mask_image.sha256},
            }
            field.meta[RESUME_KEY] = key(digest)  # the image hashed once, for both records
            save_result(output, field)
            typer.echo(str(output))
            n_valid = int(field.meta["n_valid"])
            row.update(status="ok", n_valid=n_valid, n_points=int(field.valid.size),
                       mean_iterations=round(float(field.meta.get("mean_iterations", 0.0)), 3),
                       strategy=field.meta.get("initial_guess_strategy"))
            if console is not None:
                console.print(f"{output}: {n_valid} of {field.valid.size} points valid, {result.seconds:.2f} s")
        rows[frame] = row

    started = time.perf_counter()
    if len(done) < len(images):
        with progress_bar(f"correlate ({options.method}, {len(images) - len(done)} images)", quiet=quiet) as callback:
            correlate_sequence(reference_image.data, [_ImageLoader(path) for path in images], options,
                               reference_mode=reference_mode, mask=None if mask_image is None else mask_image.data,
                               jobs=jobs, on_result=write, progress=callback, completed=done)
    summary = {"reference": str(reference), "reference_mode": reference_mode, "jobs": jobs, "threads": budget(),
               "n_images": len(images), "n_failed": len(failures), "n_resumed": len(done),
               "seconds": round(time.perf_counter() - started, 3), "images": [rows[k] for k in sorted(rows)]}
    with atomic_outputs([summary_path]) as (temporary,):
        temporary.write_text(json.dumps(summary, indent=2) + "\n")
    typer.echo(str(summary_path))
    if failures:
        fail(f"{len(failures)} of {len(images)} images could not be measured (listed above); "
             f"the other results are in {folder}.")


def sys_stderr(line: str) -> None:
    import sys

    sys.stderr.write(line + "\n")
    sys.stderr.flush()
