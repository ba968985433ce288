"""Resuming an interrupted sequence: which frames already have a complete result, by content hash.

Each result of ``dicpipe correlate`` on a sequence records ``meta["resume_key"]``, the SHA-256
of what made it: the checksums of the reference, the deformed image and the mask, the
correlation options and the reference mode; for a frame of a video or TIFF stack the deformed
image's checksum is that of ``"<file sha256>#<frame index>"`` (:meth:`dicpipe.io.frames.Frame.identity`),
so the frames of one file have keys of their own. ``--resume`` keeps a frame whose result file
loads (:func:`dicpipe.io.fieldfiles.load_result`) and carries the key the same run would give
it now, and measures the others. Results are written atomically, so a file that exists is
complete; a key that differs means other inputs or options, never a half-written file.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from pathlib import Path
from typing import Any, Sequence

from dicpipe.errors import InputFileError, OutputError
from dicpipe.fields import DisplacementField
from dicpipe.io.fieldfiles import load_result

RESUME_KEY = "resume_key"


def frame_key(*, reference_sha256: str, deformed_sha256: str, mask_sha256: str | None, options: Any,
              reference_mode: str) -> str:
    """The content hash that identifies one frame's result (hex SHA-256).

    Parameters
    ----------
    reference_sha256, deformed_sha256, mask_sha256 : str
        Checksums of the images' bytes (``mask_sha256`` None without a mask).
    options : CorrelateOptions or dict
        The correlation options as given.
    reference_mode : str
        ``fixed``, ``incremental`` or ``every:N``.
    """
    settings = dataclasses.asdict(options) if dataclasses.is_dataclass(options) else dict(options)
    payload = {"reference": reference_sha256, "deformed": deformed_sha256, "mask": mask_sha256,
               "options": settings, "reference_mode": reference_mode}
    text = json.dumps(payload, sort_keys=True, default=str)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def completed_frames(outputs: Sequence[str | os.PathLike], keys: Sequence[str], *,
                     overwrite: bool) -> dict[int, DisplacementField]:
    """The frames whose result exists and carries the expected key: ``{index: field}``.

    Raises
    ------
    OutputError
        If a result exists but is unreadable or was made from other inputs or options, and
        ``overwrite`` is false (with ``overwrite`` it is measured again).
    """
    done: dict[int, DisplacementField] = {}
    for index, (output, key) in enumerate(zip(outputs, keys)):
        output = Path(output)
        if not output.exists():
            continue
        try:
            field = load_result(output)
        except InputFileError as exc:
            if overwrite:
                continue
            msg = f"Cannot resume: {str(exc).rstrip('.')}; pass --overwrite to measure it again."
            raise OutputError(msg) from None
        if field.meta.get(RESUME_KEY) == key:
            done[index] = field
        elif not overwrite:
            msg = (f"Cannot resume: {output} exists from a run with other images or options; pass --overwrite "
                   f"to measure it again, or give another -o folder.")
            raise OutputError(msg)
    return done


def frame_row(result, images: list, outputs: list[Path], reference) -> dict:
    """The ``sequence.json`` row of a frame just measured, or that failed.

    ``result`` is a sequence's frame result (``index``, ``reference``: -1 for the sequence's
    reference or the index of the frame it was measured against, ``seconds``, ``field`` and
    ``error``), from the serial run or the cluster; ``images`` are paths or frames.
    """
    frame = result.index
    row = {"image": str(images[frame]), "file": str(outputs[frame]),
           "reference": str(reference) if result.reference < 0 else str(images[result.reference]),
           "seconds": round(result.seconds, 4)}
    field = result.field
    if field is None:
        return {**row, "status": "error", "error": result.error, "n_valid": 0, "n_points": 0, "mean_iterations": None}
    return {**row, "status": "ok", "n_valid": int(field.meta["n_valid"]), "n_points": int(field.valid.size),
            "mean_iterations": round(float(field.meta.get("mean_iterations", 0.0)), 3),
            "strategy": field.meta.get("initial_guess_strategy")}


def summary_row(field: DisplacementField, image: Path, output: Path, reference: Path) -> dict:
    """The ``sequence.json`` row of a frame kept by ``--resume`` (the same fields as a measured one)."""
    timings = field.meta.get("timings") if isinstance(field.meta.get("timings"), dict) else {}
    seconds = timings.get("total")
    iterations = field.meta.get("mean_iterations")
    return {"image": str(image), "file": str(output), "reference": str(reference),
            "seconds": round(float(seconds), 4) if isinstance(seconds, (int, float)) else None,
            "status": "ok", "n_valid": int(field.valid.sum()), "n_points": int(field.valid.size),
            "mean_iterations": round(float(iterations), 3) if isinstance(iterations, (int, float)) else None,
            "strategy": field.meta.get("initial_guess_strategy"), "resumed": True}
