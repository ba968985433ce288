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

A video (.avi, .mp4, ...) or multi-page TIFF given alone is a sequence: its first frame,
or frame --reference N, is the reference, the frames after it the deformed images, each
written as OUTDIR/<stem>_<N>.npz (dicpipe/io/frames.py).
"""

from __future__ import annotations

import glob
import json
import re
import time
from pathlib import Path
from typing import Annotated, Optional

import typer

from dicpipe.cli._common import (SUMMARY_NAME, OverwriteOption, QuietOption, ThreadsOption, frame_outputs,
                                 handle_errors, is_one_pair, progress_bar, read_pair, stderr_console, sys_stderr,
                                 with_settings, with_thread_budget)
from dicpipe.errors import ParameterError
from dicpipe.settings import CORRELATE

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


OPTION_NAMES = frozenset(CORRELATE.names(scope={"options"}))


@handle_errors
@with_thread_budget
@with_settings(CORRELATE)
def command(
    reference: Annotated[Path, typer.Argument(metavar="REFERENCE", help=(
        "Reference image (TIFF 8/16-bit/float, PNG, BMP, JPEG), or a video (.avi, .mp4, ...) or "
        "multi-page TIFF given alone: its frames are the sequence."))],
    output: Annotated[Path, typer.Option("--output", "-o", metavar="PATH", help=(
        "Result file to write (.npz) for one deformed image; a folder for several (one <stem>.npz per "
        "image and sequence.json)."))],
    deformed: Annotated[Optional[list[Path]], typer.Argument(
        metavar="IMAGE...",
        help="Deformed image(s), same size as the reference, or a quoted glob pattern ('frames/*.tif'); "
             "a video or multi-page TIFF stands for all its frames.")] = None,
    settings: dict = None,  # the registry's options, filled in by with_settings
    threads: ThreadsOption = None,
    overwrite: OverwriteOption = False,
    quiet: QuietOption = False,
) -> None:
    from dicpipe.io.inputs import check_input_file
    from dicpipe.units import resolve_scale

    image_scale = resolve_scale(settings["scale"], settings["pixel_size"])
    scheduler = settings["scheduler"]
    # a mistyped path is the commonest error: refused before NumPy and OpenCV load
    check_input_file(reference)
    if settings["mask"] is not None:
        check_input_file(settings["mask"], "Mask")
    settings = CORRELATE.parsed(settings)
    mask, reference_mode, jobs, resume = (settings[name] for name in ("mask", "reference_mode", "jobs", "resume"))
    reference_index, roi_polygon, auto_mask = (settings[name] for name in ("reference_index", "roi_polygon",
                                                                           "auto_mask"))
    from dicpipe.correlate.checks import check_tolerance
    from dicpipe.correlate.options import CorrelateOptions

    options = CorrelateOptions(**{name: value for name, value in settings.items() if name in OPTION_NAMES})
    check_tolerance(options.tolerance)
    images, pattern_given = expand_images(list(deformed or []))
    from dicpipe.correlate.roi import MaskSpec
    from dicpipe.io.frames import expand_inputs

    reference, images, from_container = expand_inputs(reference, images, reference_index=reference_index)
    if scheduler is not None:  # the same outputs, the work on a Dask cluster (dicpipe/cli/_cluster.py)
        _on_cluster(reference, images, pattern_given, output, options, settings, from_container=from_container,
                    image_scale=image_scale, threads=threads, overwrite=overwrite, quiet=quiet, scheduler=scheduler)
        return
    pattern_given = pattern_given or from_container
    mask = MaskSpec.from_options(mask, roi_polygon, auto_mask)
    if is_one_pair(len(images), pattern_given, output, resume):
        _pair(reference.path, images[0].path, output, options, mask=mask, overwrite=overwrite, quiet=quiet,
              image_scale=image_scale)
        return
    _sequence(reference, images, output, options, mask=mask, reference_mode=reference_mode, jobs=jobs,
              overwrite=overwrite, quiet=quiet, resume=resume, image_scale=image_scale)


def _on_cluster(reference, images, pattern_given: bool, output: Path, options, settings: dict, *,
                from_container: bool, image_scale, threads, overwrite: bool, quiet: bool, scheduler: str) -> None:
    """``--scheduler``: image files (and a --mask file) measured on a Dask cluster."""
    unsupported = [name for name, given in (("a video or stack", from_container),
                                            ("--roi-polygon", settings["roi_polygon"] is not None),
                                            ("--auto-mask", settings["auto_mask"]),
                                            ("--scale/--pixel-size", image_scale is not None)) if given]
    if unsupported:
        msg = (f"--scheduler runs image files with --mask or --roi; {' and '.join(unsupported)} "
               f"run without --scheduler.")
        raise ParameterError(msg)
    from dicpipe.cli._cluster import correlate as correlate_on_cluster

    correlate_on_cluster(reference.path, [image.path for image in images], pattern_given, output, options,
                         mask=settings["mask"], reference_mode=settings["reference_mode"], jobs=settings["jobs"],
                         threads=threads, overwrite=overwrite, quiet=quiet, resume=settings["resume"],
                         scheduler=scheduler)


def _pair(reference: Path, deformed: Path, output: Path, options, *, mask, overwrite: bool,
          quiet: bool, image_scale: dict | None = None) -> None:
    from dicpipe.correlate.checks import check_seed_point
    from dicpipe.correlate.pipeline import correlate_pair
    from dicpipe.io.atomic import check_outputs
    from dicpipe.io.fieldfiles import save_result
    from dicpipe.threads import budget

    check_outputs([output], overwrite=overwrite, inputs=[reference, deformed, mask and mask.file])
    started = time.perf_counter()
    reference_image, deformed_image = read_pair(reference, deformed)
    load_seconds = time.perf_counter() - started
    check_seed_point(options.seed_point, options.roi, reference_image.shape)
    mask_image = _build_mask(mask, reference_image.data, deformed_image.data, options, quiet=quiet)
    with progress_bar(f"correlate ({options.method})", quiet=quiet) as callback:
        field = correlate_pair(reference_image.data, deformed_image.data, options,
                               mask=None if mask_image is None else mask_image.data, progress=callback)
    field.meta["inputs"] = {
        "reference": {"path": str(reference), "sha256": reference_image.sha256,
                      "bit_depth": reference_image.bit_depth},
        "deformed": {"path": str(deformed), "sha256": deformed_image.sha256,
                     "bit_depth": deformed_image.bit_depth},
        "mask": None if mask_image is None else mask_image.record,
    }
    field.meta["timings"]["load"] = load_seconds
    field.meta["threads"] = budget()
    if image_scale is not None:
        field.meta["scale"] = image_scale
    save_result(output, field)
    typer.echo(str(output))
    if not quiet:
        meta = field.meta
        stderr_console().print(
            f"{output}: {meta['method']} DIC, {meta['n_valid']} of {meta['n_points']} points valid "
            f"({meta['n_measurable']} measurable), {meta['timings']['total']:.2f} s")


def _build_mask(mask, reference, deformed, options, *, quiet: bool):
    """The run's mask (``--mask``, ``--roi-polygon``, ``--auto-mask`` combined), None without one."""
    if mask is None:
        return None
    built = mask.build(reference, deformed, options)
    if built.summary and not quiet:
        stderr_console().print(built.summary)
    return built


def _sequence(reference, images: list, folder: Path, options, *, mask,
              reference_mode: str, jobs: int, overwrite: bool, quiet: bool, resume: bool = False,
              image_scale: dict | None = None) -> None:
    from dicpipe.cli._common import fail
    from dicpipe.correlate.checks import check_seed_point
    from dicpipe.correlate.sequence import correlate_sequence
    from dicpipe.io.atomic import atomic_outputs, check_outputs
    from dicpipe.io.fieldfiles import save_result
    from dicpipe.io.resume import RESUME_KEY, completed_frames, frame_key, frame_row, summary_row
    from dicpipe.threads import budget

    outputs = frame_outputs(folder, images, reference_mode, resume)
    summary_path = folder / SUMMARY_NAME
    check_outputs([*outputs, summary_path], overwrite=overwrite or resume,
                  inputs=[reference.path, *(image.path for image in images), mask and mask.file])
    reference_image = reference.read()
    check_seed_point(options.seed_point, options.roi, reference_image.shape)
    mask_image = _build_mask(mask, reference_image.data, images[0], options, quiet=quiet)

    def key(deformed_sha256: str | None) -> str:
        return frame_key(reference_sha256=reference.identity(), deformed_sha256=deformed_sha256,
                         mask_sha256=None if mask_image is None else mask_image.sha256, options=options,
                         reference_mode=reference_mode)

    done = completed_frames(outputs, [key(image.identity()) for image in images],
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
        row = frame_row(result, images, outputs, reference)
        if result.field is None:
            failures.append(str(image))
            sys_stderr(f"{image}: {result.error}.")
        else:
            field = result.field
            try:  # the file hashed once per process, for both records (dicpipe.io.frames.file_sha256)
                record, digest = image.record(), image.identity()
            except OSError:
                record, digest = {"path": str(image), "sha256": None}, None
            field.meta["inputs"] = {
                "reference": {**reference.record(), "bit_depth": reference_image.bit_depth},
                "deformed": record,
                "mask": None if mask_image is None else mask_image.record,
            }
            field.meta[RESUME_KEY] = key(digest)
            if image_scale is not None:
                field.meta["scale"] = image_scale
            save_result(output, field)
            typer.echo(str(output))
            if console is not None:
                console.print(f"{output}: {row['n_valid']} of {field.valid.size} points valid, "
                              f"{result.seconds:.2f} s")
        rows[frame] = row

    started = time.perf_counter()
    if len(done) < len(images):
        with progress_bar(f"correlate ({options.method}, {len(images) - len(done)} images)", quiet=quiet) as callback:
            correlate_sequence(reference_image.data, images, options,
                               reference_mode=reference_mode, mask=None if mask_image is None else mask_image.data,
                               jobs=jobs, on_result=write, progress=callback, completed=done)
    summary = {"reference": str(reference), "reference_mode": reference_mode, "jobs": jobs, "threads": budget(),
               "n_images": len(images), "n_failed": len(failures), "n_resumed": len(done),
               "seconds": round(time.perf_counter() - started, 3), "images": [rows[k] for k in sorted(rows)]}
    if image_scale is not None:
        summary["scale"] = image_scale
    with atomic_outputs([summary_path]) as (temporary,):
        temporary.write_text(json.dumps(summary, indent=2) + "\n")
    typer.echo(str(summary_path))
    if failures:
        fail(f"{len(failures)} of {len(images)} images could not be measured (listed above); "
             f"the other results are in {folder}.")


