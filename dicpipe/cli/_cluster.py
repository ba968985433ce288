"""``dicpipe correlate ... --scheduler``: the pair or sequence run on a Dask cluster (dicpipe.cluster).

The same checks, files and messages as without ``--scheduler`` (dicpipe/cli/correlate.py),
except that ``sequence.json`` is rewritten after each frame written (``"complete": false``
until the end), so that an interrupted run says which frames are done. Imported only when
``--scheduler`` is given.
"""

from __future__ import annotations

import contextlib
import json
import time
from pathlib import Path

import typer

from dicpipe.cli._common import fail, is_one_pair, progress_bar, read_pair, stderr_console


def correlate(reference: Path, images: list[Path], pattern_given: bool, output: Path, options, *,
              mask: Path | None, reference_mode: str, jobs: int, threads: int | None, overwrite: bool,
              quiet: bool, resume: bool, scheduler: str) -> None:
    """Run ``dicpipe correlate`` with ``--scheduler`` (the arguments as the command got them)."""
    from dicpipe.cluster import check_scheduler

    check_scheduler(scheduler)
    if is_one_pair(len(images), pattern_given, output, resume):
        _pair(reference, images[0], output, options, mask=mask, jobs=jobs, threads=threads, overwrite=overwrite,
              quiet=quiet, scheduler=scheduler)
        return
    _sequence(reference, images, output, options, mask=mask, reference_mode=reference_mode, jobs=jobs,
              threads=threads, overwrite=overwrite, quiet=quiet, resume=resume, scheduler=scheduler)


def _report(quiet: bool):
    import sys

    def line(text: str) -> None:
        if not quiet:
            sys.stderr.write(text + "\n")
            sys.stderr.flush()

    return line


def _pair(reference: Path, deformed: Path, output: Path, options, *, mask: Path | None, jobs: int,
          threads: int | None, overwrite: bool, quiet: bool, scheduler: str) -> None:
    from dicpipe.correlate.roi import read_mask_file
    from dicpipe.cluster import ChunkRefiner, connect
    from dicpipe.correlate.checks import check_seed_point
    from dicpipe.correlate.pipeline import correlate_pair
    from dicpipe.io.atomic import check_outputs
    from dicpipe.io.fieldfiles import save_result
    from dicpipe.threads import budget

    check_outputs([output], overwrite=overwrite, inputs=[reference, deformed, mask])
    reference_image, deformed_image = read_pair(reference, deformed)
    check_seed_point(options.seed_point, options.roi, reference_image.shape)
    mask_image = read_mask_file(mask, reference_image.shape) if mask is not None else None
    with connect(scheduler, jobs=jobs, threads=threads, report=_report(quiet)) as client:
        refiner = ChunkRefiner(client)
        with progress_bar(f"correlate ({options.method}, points in chunks on the cluster)", quiet=quiet) as callback:
            field = correlate_pair(reference_image.data, deformed_image.data, options,
                                   mask=None if mask_image is None else mask_image.data, progress=callback,
                                   refiner=refiner)
    field.meta["inputs"] = {
        "reference": {"path": str(reference), "sha256": reference_image.sha256, "bit_depth": reference_image.bit_depth},
        "deformed": {"path": str(deformed), "sha256": deformed_image.sha256, "bit_depth": deformed_image.bit_depth},
        "mask": None if mask_image is None else {"path": str(mask), "sha256": mask_image.sha256},
    }
    field.meta["threads"] = budget()
    field.meta["cluster"] = {"scheduler": scheduler, "chunks": refiner.chunks_done}
    save_result(output, field)
    typer.echo(str(output))
    if not quiet:
        meta = field.meta
        stderr_console().print(
            f"{output}: {meta['method']} DIC, {meta['n_valid']} of {meta['n_points']} points valid "
            f"({meta['n_measurable']} measurable, {refiner.chunks_done} chunks on the cluster), "
            f"{meta['timings']['total']:.2f} s")


def _replace_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` by a temporary file renamed onto it.

    Unlike :func:`dicpipe.io.atomic.atomic_outputs`, this writes also after an interrupt, so
    that the running summary of an interrupted sequence says what was done.
    """
    import os
    import tempfile

    from dicpipe.io.atomic import _current_umask

    descriptor, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    try:
        with os.fdopen(descriptor, "w", encoding="utf-8") as handle:
            handle.write(text)
        os.chmod(name, 0o666 & ~_current_umask())
        os.replace(name, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(name)
        raise


def _measure_frames(client, refiner, reference: Path, reference_data, images: list[Path], options, *,
                    reference_mode: str, mask, write, done: dict, quiet: bool) -> None:
    """The frames on the cluster: incremental with each pair's points in chunks, else one task per frame."""
    from dicpipe.cluster import PathLoader, correlate_frames
    from dicpipe.correlate.sequence import correlate_sequence, parse_reference_mode

    if parse_reference_mode(reference_mode) == 1:
        label = f"correlate ({options.method}, {len(images)} images, points in chunks on the cluster)"
        with progress_bar(label, quiet=quiet) as callback:
            correlate_sequence(reference_data, [PathLoader(str(path)) for path in images], options,
                               reference_mode=reference_mode, mask=mask, on_result=write, progress=callback,
                               refiner=refiner)
        return
    label = f"correlate ({options.method}, {len(images) - len(done)} images on the cluster)"
    with progress_bar(label, quiet=quiet) as callback:
        correlate_frames(client, str(reference), reference_data, [str(path) for path in images], options,
                         reference_mode=reference_mode, mask=mask, on_result=write, progress=callback,
                         completed=done)


def _sequence(reference: Path, images: list[Path], folder: Path, options, *, mask: Path | None,
              reference_mode: str, jobs: int, threads: int | None, overwrite: bool, quiet: bool, resume: bool,
              scheduler: str) -> None:
    from dicpipe.cli._common import SUMMARY_NAME, frame_outputs, sys_stderr
    from dicpipe.correlate.roi import read_mask_file
    from dicpipe.cluster import ChunkRefiner, connect
    from dicpipe.correlate.checks import check_seed_point
    from dicpipe.io.atomic import (atomic_outputs, check_outputs, raise_recorded_interrupt, signals_deferred,
                                   written_outputs)
    from dicpipe.io.fieldfiles import save_result
    from dicpipe.io.images import read_image, sha256_file
    from dicpipe.io.resume import RESUME_KEY, completed_frames, frame_key, frame_row, summary_row
    from dicpipe.threads import budget

    outputs = frame_outputs(folder, images, reference_mode, resume)
    summary_path = folder / SUMMARY_NAME
    check_outputs([*outputs, summary_path], overwrite=overwrite or resume, inputs=[reference, *images, mask])
    reference_image = read_image(reference)
    check_seed_point(options.seed_point, options.roi, reference_image.shape)
    mask_image = read_mask_file(mask, reference_image.shape) if mask is not None else None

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
    started = time.perf_counter()
    if done and console is not None:
        console.print(f"resume: {len(done)} of {len(images)} results are complete and kept")

    def summary(complete: bool) -> dict:
        return {"reference": str(reference), "reference_mode": reference_mode, "jobs": jobs, "threads": budget(),
                "scheduler": scheduler, "n_images": len(images), "n_done": len(rows), "complete": complete,
                "n_failed": len(failures), "n_resumed": len(done), "seconds": round(time.perf_counter() - started, 3),
                "images": [rows[k] for k in sorted(rows)]}

    def write(result) -> None:
        frame = result.index
        image, output = images[frame], outputs[frame]
        if result.field is None:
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
            field.meta[RESUME_KEY] = key(digest)
            field.meta["cluster"] = {"scheduler": scheduler, "chunks_so_far": refiner.chunks_done}
            pending[frame] = (output, frame_row(result, images, outputs, reference))
            try:
                save_result(output, field)
            except Exception:
                # a signal that broke the write (e.g. inside the zip writer) is reported as what it is
                raise_recorded_interrupt()
                raise
            with signals_deferred():
                write_running_summary()
            typer.echo(str(output))
            if console is not None:
                console.print(f"{output}: {rows[frame]['n_valid']} of {field.valid.size} points valid, "
                              f"{result.seconds:.2f} s")
            return
        rows[frame] = frame_row(result, images, outputs, reference)
        with signals_deferred():
            write_running_summary()

    def write_running_summary() -> None:
        # the summary lists a frame exactly when its file was written, also when interrupted
        for frame, (output, row) in list(pending.items()):
            if output in written_outputs():
                rows[frame] = row
                del pending[frame]
        _replace_text(summary_path, json.dumps(summary(complete=False), indent=2) + "\n")

    pending: dict[int, tuple[Path, dict]] = {}
    refiner = ChunkRefiner(None)
    if len(done) < len(images):
        try:
            with connect(scheduler, jobs=jobs, threads=threads, report=_report(quiet)) as client:
                refiner.client = client
                _measure_frames(client, refiner, reference, reference_image.data, images, options,
                                reference_mode=reference_mode,
                                mask=None if mask_image is None else mask_image.data, write=write, done=done,
                                quiet=quiet)
        except KeyboardInterrupt:
            # a signal between a frame's rename and its summary line: the summary is still told
            if (pending or rows) and summary_path.parent.is_dir():
                with signals_deferred():
                    write_running_summary()
            raise
    with atomic_outputs([summary_path]) as (temporary,):
        temporary.write_text(json.dumps(summary(complete=True), indent=2) + "\n")
    typer.echo(str(summary_path))
    if failures:
        fail(f"{len(failures)} of {len(images)} images could not be measured (listed above); "
             f"the other results are in {folder}.")
