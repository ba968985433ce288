"""One score run, as ``dicpipe score`` does it: check the outputs, score, write the report, maps, table row.

:func:`run_score` checks every output before any work, reads the result, the strain
files, the images (``--images`` or the paths in the result's meta) and the truth, makes
the report (:func:`dicpipe.score.report.score_field`, plus the DIC Challenge block of
:func:`dicpipe.score.challenge.score_challenge`), and writes the report, the maps and
the table row, each atomically. With the truth ``none`` it gives the statistics of the
measured values (:func:`dicpipe.score.report.summarise_field`) and their maps instead.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional, Sequence

from dicpipe.drawing.maps import write_png
from dicpipe.drawing.star_curve import render_star_curve
from dicpipe.errors import ParameterError
from dicpipe.fields import DisplacementField, StrainField
from dicpipe.io.atomic import atomic_outputs, check_output_folder, check_outputs, refuse_inputs_as_outputs
from dicpipe.io.fieldfiles import load_result, load_strain
from dicpipe.io.images import read_image, sha256_file
from dicpipe.score.challenge import score_challenge
from dicpipe.score.maps import render_field_maps, render_score_maps
from dicpipe.score.report import report_to_json, score_field, summarise_field
from dicpipe.units import add_lengths_in_unit, scale_of
from dicpipe.score.table import append_row, check_table, flatten_report
from dicpipe.score.truth import image_paths, read_truth, truth_input_paths


@dataclass(frozen=True)
class ScoreRun:
    """What a score run made.

    Attributes
    ----------
    report : dict
        The report (schema ``dicpipe.score/1``); ``report["truth"]`` is None for the truth ``none``.
    text : str
        The report as strict JSON text (what ``--output`` holds and ``--json`` prints).
    written : list of str
        What was written, one phrase each (``"12 maps in DIR"``, a path, ``"a row in TABLE"``).
    """

    report: dict[str, Any]
    text: str
    written: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class _Images:
    """The reference and deformed images found for a result, where they came from, and notes."""

    reference: Any = None
    deformed: Any = None
    source: str | None = None
    notes: tuple[str, ...] = ()

    def data(self, which: str):
        image = getattr(self, which)
        return image.data if image is not None else None


def run_score(result: Path, truth: str, *, output: Optional[Path] = None, strain: Sequence[Path] = (),
              append: Optional[Path] = None, label: Optional[str] = None, maps: Optional[Path] = None,
              images: Optional[tuple[Path, Path]] = None, noise_sigma: Optional[float] = None,
              challenge: Optional[str] = None, noise_floor: Optional[Path] = None,
              overwrite: bool = False, image_scale: Optional[dict] = None) -> ScoreRun:
    """Score a result file against a truth and write what was asked for.

    Parameters
    ----------
    result : Path
        Result file (.npz) of ``dicpipe correlate``.
    truth : str
        A sidecar, ``NAME:key=value,...``, ``table:FILE.csv[,...]`` (:func:`dicpipe.score.truth.read_truth`),
        or ``none`` (no scoring: statistics and maps of the measured fields).
    output : Path, optional
        The report to write (JSON).
    strain : sequence of Path
        Strain files to score.
    append, label : optional
        A CSV table to add one row to (:mod:`dicpipe.score.table`), and the row's label.
    maps : Path, optional
        Folder for PNG maps of the fields and errors.
    images : (Path, Path), optional
        Reference and deformed images; default the paths in the result's meta, if their
        checksums are the ones recorded at correlation time.
    noise_sigma : float, optional
        Image noise std (grey levels) for the noise bound.
    challenge : str, optional
        DIC Challenge metrics (:func:`dicpipe.score.challenge.parse_challenge`).
    noise_floor : Path, optional
        With a star challenge: the result of a noise-floor pair.
    overwrite : bool
        Replace existing output files.
    image_scale : dict, optional
        A scale (:func:`dicpipe.units.resolve_scale`) for a result made without one: the
        report's displacement figures are then also given in its unit (``in_unit``).

    Returns
    -------
    ScoreRun

    Raises
    ------
    DicpipeError
        A one-sentence error for bad input or an output that cannot be written; every
        output is checked before any work, so nothing is half-written.
    """
    strain = list(strain)
    _check_outputs_first(result, truth, output=output, strain=strain, append=append, label=label, maps=maps,
                         images=images, noise_floor=noise_floor, overwrite=overwrite)
    measured = load_result(result)
    strains = [load_strain(path) for path in strain]
    noise_field = load_result(noise_floor) if noise_floor is not None else None  # checked before any work
    found = find_images(result, measured.meta, images)
    if truth.strip().lower() == "none":
        if append is not None or noise_floor is not None:
            msg = "--append and --noise-floor need a truth: give --truth, not none."
            raise ParameterError(msg)
        return _summarise(result, measured, strains, found, output=output, maps=maps, overwrite=overwrite,
                          challenge=challenge, image_scale=image_scale)
    report, truth_model = _score_report(result, measured, strains, found, truth=truth, strain_paths=strain,
                                        noise_sigma=noise_sigma, challenge=challenge, noise_floor=noise_floor,
                                        noise_field=noise_field)
    add_lengths_in_unit(report, scale_of(measured.meta, image_scale))
    text = report_to_json(report)
    row = flatten_report(report, label=label) if append is not None else None  # its errors before any file
    written = []
    if maps is not None:
        pictures = render_score_maps(measured, truth_model, strains=strains, reference_image=found.data("reference"))
        if "curve" in report.get("challenge", {}):
            pictures["challenge_star"] = render_star_curve(report["challenge"])
        written.append(write_maps(pictures, maps, overwrite=overwrite))
    if output is not None:
        _write_text(output, text)
        written.append(str(output))
    if append is not None:
        append_row(append, row)
        written.append(f"a row in {append}")
    return ScoreRun(report=report, text=text, written=written)


def _check_outputs_first(result: Path, truth: str, *, output, strain, append, label, maps, images, noise_floor,
                         overwrite) -> None:
    """Refuse, before any work, outputs that cannot be written or are inputs, and a label without a table."""
    inputs = [result, *strain, noise_floor, *(images or ()), *truth_input_paths(truth)]
    if output is not None:
        check_outputs([output], overwrite=overwrite, inputs=inputs)
    if maps is not None:
        check_output_folder(maps, "--maps")
    if label is not None and append is None:
        msg = "--label tags a row of a table: give it with --append TABLE.csv."
        raise ParameterError(msg)
    if append is not None:
        refuse_inputs_as_outputs([append], [*inputs, output])
        check_table(append)


def _score_report(result_path: Path, measured: DisplacementField, strains: list[StrainField], found: _Images, *,
                  truth: str, strain_paths: list[Path], noise_sigma, challenge, noise_floor, noise_field):
    """The report against the truth, with its challenge block and inputs; and the truth read."""
    reference = found.reference
    image_size = (reference.shape[1], reference.shape[0]) if reference is not None else None
    truth_model = read_truth(truth, result_meta=measured.meta, image_size=image_size)
    report = score_field(measured, truth_model, strains=strains, reference_image=found.data("reference"),
                         deformed_image=found.data("deformed"), noise_sigma=noise_sigma)
    report["notes"].extend(found.notes)
    if challenge is not None:
        report["challenge"] = score_challenge(challenge, measured, truth=truth_model, strains=strains,
                                              noise_result=noise_field,
                                              image_width=image_size[0] if image_size else None)
        if noise_floor is not None:
            report["challenge"]["noise_floor_result"] = {"path": str(noise_floor), "sha256": sha256_file(noise_floor)}
    elif noise_floor is not None:
        msg = "--noise-floor is used only with --challenge star-displacement or star-strain."
        raise ParameterError(msg)
    report["inputs"] = {
        "result": {"path": str(result_path), "sha256": sha256_file(result_path)},
        "strain": [{"path": str(p), "sha256": sha256_file(p)} for p in strain_paths],
        "images": ({"source": found.source, "reference": reference.path,
                    "deformed": found.deformed.path if found.deformed is not None else None}
                   if reference is not None else None),
    }
    return report, truth_model


def _summarise(result_path: Path, measured: DisplacementField, strains: list[StrainField], found: _Images, *,
               output, maps, overwrite, challenge, image_scale=None) -> ScoreRun:
    """The truth ``none``: statistics of the measured values and maps of the fields, nothing scored."""
    if challenge is not None:
        msg = "--challenge needs a truth: give --truth (e.g. the star's expression), not none."
        raise ParameterError(msg)
    report = summarise_field(measured, strains=strains)
    report["notes"].extend(found.notes)
    add_lengths_in_unit(report, scale_of(measured.meta, image_scale))
    report["inputs"] = {
        "result": {"path": str(result_path), "sha256": sha256_file(result_path)},
        "images": ({"source": found.source, "reference": found.reference.path}
                   if found.reference is not None else None),
    }
    text = report_to_json(report)
    written = []
    if maps is not None:
        pictures = render_field_maps(measured, strains=strains, reference_image=found.data("reference"))
        written.append(write_maps(pictures, maps, overwrite=overwrite))
    if output is not None:
        _write_text(output, text)
        written.append(str(output))
    return ScoreRun(report=report, text=text, written=written)


def _write_text(path: Path, text: str) -> None:
    with atomic_outputs([path]) as (tmp,):
        tmp.write_text(text, encoding="utf-8")


def write_maps(pictures: dict, folder: Path, *, overwrite: bool) -> str:
    """Write each picture as ``folder/<name>.png`` atomically; return what was written."""
    targets = [folder / f"{name}.png" for name in pictures]
    check_outputs(targets, overwrite=overwrite)
    with atomic_outputs(targets) as temporaries:
        for picture, tmp in zip(pictures.values(), temporaries):
            write_png(tmp, picture)
    return f"{len(targets)} maps in {folder}"


def _recorded_sha256(meta: dict, role: str) -> str | None:
    inputs = meta.get("inputs")
    if isinstance(inputs, dict) and isinstance(inputs.get(role), dict):
        value = inputs[role].get("sha256")
        return value if isinstance(value, str) else None
    return None


def _recorded_image_files(result_path: Path, meta: dict) -> list[Path | None]:
    """The reference and deformed files named in the meta, as given or beside the result (None: not found)."""
    found = []
    for recorded in image_paths(meta):
        path = None
        if recorded:
            for candidate in (Path(recorded), result_path.parent / recorded, result_path.parent / Path(recorded).name):
                if candidate.is_file():
                    path = candidate
                    break
        found.append(path)
    return found


def find_images(result_path: Path, meta: dict, images: Optional[tuple[Path, Path]]) -> _Images:
    """The reference and deformed images: ``images``, else the meta's paths if they exist.

    Images found through the meta whose checksum differs from the one recorded at
    correlation time are not used (a note says so).
    """
    if images:
        return _Images(read_image(images[0]), read_image(images[1]), "--images")
    found = _recorded_image_files(result_path, meta)
    if found[0] is None:
        return _Images()
    loaded = []
    notes = []
    for role, path in zip(("reference", "deformed"), found):
        image = read_image(path) if path is not None else None
        expected = _recorded_sha256(meta, role)
        if image is not None and expected and image.sha256 != expected:
            notes.append(f"the {role} image {path} is not the one that was correlated (sha256 differs): not used")
            image = None
        loaded.append(image)
    if loaded[0] is None:
        return _Images(notes=tuple(notes))
    return _Images(loaded[0], loaded[1], "the result's meta", tuple(notes))


__all__ = ["ScoreRun", "find_images", "run_score", "write_maps"]
