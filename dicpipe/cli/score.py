"""Score a result against the truth: displacement and strain errors, cost, noise bound.

TRUTH is a simulate sidecar (truth.json), a field description such as
translation:u=0.5,v=0.5 or "expression:u=0.1*sin(x/10),v=0", or a table:
table:truth.csv (u(x) or v(y) columns, or one row per deformed file name).
The report is JSON (-o, or --json on stdout); a table goes to stderr.
--challenge adds DIC Challenge metrics (star-displacement, star-strain: spatial
resolution, noise floor, MEI; noise-floor: bias and std of a rigid motion).
TRUTH none: no scoring, statistics and --maps of the measured fields only.
--append TABLE.csv adds one row to a table whose columns are the same for every
method and strain file (empty cells where absent); --label TEXT tags the row.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from dicpipe.cli._common import (JsonOption, OverwriteOption, QuietOption, ThreadsOption, handle_errors,
                                 stderr_console, with_thread_budget)


def _recorded_sha256(meta: dict, role: str) -> str | None:
    inputs = meta.get("inputs")
    if isinstance(inputs, dict) and isinstance(inputs.get(role), dict):
        value = inputs[role].get("sha256")
        return value if isinstance(value, str) else None
    return None


def _find_images(result_path: Path, meta: dict, images: Optional[tuple[Path, Path]]):
    """The reference and deformed images: --images, else the meta's paths if they exist.

    Returns ``(reference, deformed, source, notes)``; images found through the meta whose
    checksum differs from the one recorded at correlation time are not used.
    """
    from dicpipe.io.images import read_image
    from dicpipe.score.truth import image_paths

    if images:
        return read_image(images[0]), read_image(images[1]), "--images", []
    found = []
    for recorded in image_paths(meta):
        path = None
        if recorded:
            for candidate in (Path(recorded), result_path.parent / recorded, result_path.parent / Path(recorded).name):
                if candidate.is_file():
                    path = candidate
                    break
        found.append(path)
    if found[0] is None:
        return None, None, None, []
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
        return None, None, None, notes
    return loaded[0], loaded[1], "the result's meta", notes


def _print_table(report: dict, console) -> None:
    from rich.table import Table

    from dicpipe.score.report import report_rows

    table = Table(title=f"score: {report['truth']['description']}", title_justify="left",
                  caption="errors = measured - true; displacement in px, strain in microstrain; "
                          "e2e: mean in the mae column", caption_justify="left")
    for column in ("error", "bias", "mae", "std", "rms", "max", "p95"):
        table.add_column(column, justify="left" if column == "error" else "right", no_wrap=column == "error")
    for row in report_rows(report):
        table.add_row(*row)
    console.print(table)
    invalid = ", ".join(f"{k} {v}" for k, v in report["invalid_by_status"].items()) or "none"
    console.print(f"points {report['n_points']}: scored {report['n_scored']}, invalid {report['n_invalid']} "
                  f"({invalid}), excluded {report['n_excluded']}")
    cost = report["cost"]
    if cost["seconds_per_point"] is not None or cost["mean_iterations"] is not None:
        spp = "-" if cost["seconds_per_point"] is None else f"{cost['seconds_per_point'] * 1e3:.3g} ms"
        its = "-" if cost["mean_iterations"] is None else f"{cost['mean_iterations']:.3g}"
        console.print(f"cost: {spp} per point, {its} iterations on average")
    noise = report.get("noise")
    if noise and noise.get("predicted_std_u") is not None:
        console.print(f"noise bound (sigma {noise['sigma']:.3g}, {noise['sigma_source']}): predicted std "
                      f"u {noise['predicted_std_u']:.3g} / v {noise['predicted_std_v']:.3g} px, measured/predicted "
                      f"{noise['ratio_u']:.3g} / {noise['ratio_v']:.3g}")
    for note in report["notes"]:
        console.print(f"note: {note}")


def _print_challenge(block: dict, console) -> None:
    def fmt(value, suffix=""):
        return "-" if value is None else f"{value:.4g}{suffix}"

    if "curve" in block:
        units = " px" if block["kind"] == "displacement" else ""
        console.print(f"challenge {block['name']}: spatial resolution {fmt(block['spatial_resolution_px'], ' px')}, "
                      f"noise floor {fmt(block['noise_floor'], units)}, MEI {fmt(block['mei'], ' px^2')}")
        console.print(f"  noise floor: {block['noise_floor_source']}")
    else:
        console.print(f"challenge {block['name']}: bias u {fmt(block['bias_u'])} / v {fmt(block['bias_v'])} px, "
                      f"noise floor u {fmt(block['noise_floor_u'])} / v {fmt(block['noise_floor_v'])} px")
    for note in block.get("notes", []):
        console.print(f"  note: {note}")


def _write_maps(pictures: dict, folder: Path, *, overwrite: bool) -> str:
    """Write each picture as ``folder/<name>.png`` atomically; return what was written."""
    from dicpipe.io.atomic import atomic_outputs, check_outputs
    from dicpipe.score.maps import write_png

    targets = [folder / f"{name}.png" for name in pictures]
    check_outputs(targets, overwrite=overwrite)
    with atomic_outputs(targets) as temporaries:
        for picture, tmp in zip(pictures.values(), temporaries):
            write_png(tmp, picture)
    return f"{len(targets)} maps in {folder}"


def _without_truth(result_path, field, strains, reference, image_source, image_notes, *, output, maps,
                   json_output, overwrite, quiet, challenge, image_scale=None) -> None:
    """--truth none: statistics of the measured values and maps of the fields, nothing scored."""
    from dicpipe.errors import ParameterError
    from dicpipe.io.atomic import atomic_outputs
    from dicpipe.io.images import sha256_file
    from dicpipe.score.report import report_to_json, summarise_field

    if challenge is not None:
        msg = "--challenge needs a truth: give --truth (e.g. the star's expression), not none."
        raise ParameterError(msg)
    report = summarise_field(field, strains=strains)
    report["notes"].extend(image_notes)
    from dicpipe.units import add_lengths_in_unit, scale_of

    add_lengths_in_unit(report, scale_of(field.meta, image_scale))
    report["inputs"] = {
        "result": {"path": str(result_path), "sha256": sha256_file(result_path)},
        "images": ({"source": image_source, "reference": reference.path} if reference is not None else None),
    }
    text = report_to_json(report)
    written = []
    if maps is not None:
        from dicpipe.score.maps import render_field_maps

        pictures = render_field_maps(field, strains=strains,
                                     reference_image=reference.data if reference is not None else None)
        written.append(_write_maps(pictures, maps, overwrite=overwrite))
    if output is not None:
        with atomic_outputs([output]) as (tmp,):
            tmp.write_text(text, encoding="utf-8")
        written.append(str(output))
    if json_output:
        typer.echo(text, nl=False)
    if not quiet:
        console = stderr_console()
        fields = report["fields"]
        for comp in ("u", "v"):
            s = fields[comp]
            if s["mean"] is not None:
                std = "-" if s["std"] is None else f"{s['std']:.4g}"
                console.print(f"{comp} px: mean {s['mean']:.4g}, std {std}, min {s['min']:.4g}, max {s['max']:.4g}")
        console.print(f"points {report['n_points']}: valid {report['n_valid']}, invalid {report['n_invalid']} (no truth)")
        if written:
            console.print("wrote " + "; ".join(written))


@handle_errors
@with_thread_budget
def command(
    result: Annotated[Path, typer.Argument(help="Result file (.npz) written by dicpipe correlate.")],
    truth: Annotated[str, typer.Option("--truth", "-t", help="Sidecar (truth.json), NAME:key=value,..., "
                                                              "table:FILE.csv[,u=COLUMN][,v=COLUMN], or none "
                                                              "(no scoring: statistics and maps of the fields).")],
    output: Annotated[Optional[Path], typer.Option("--output", "-o", help="Report to write (JSON).")] = None,
    strain: Annotated[Optional[list[Path]], typer.Option("--strain", "-s",
                                                         help="Strain file(s) to score (repeatable).")] = None,
    append: Annotated[Optional[Path], typer.Option(
        "--append", help="Add one row to this CSV table (fixed columns for every method; see README).")] = None,
    label: Annotated[Optional[str], typer.Option(
        "--label", help="Free text for the row's label column with --append (e.g. a study's variant).")] = None,
    maps: Annotated[Optional[Path], typer.Option("--maps", help="Folder for PNG maps of fields and errors.")] = None,
    images: Annotated[Optional[tuple[Path, Path]], typer.Option(
        "--images", help="Reference and deformed images (default: the paths in the result's meta).")] = None,
    noise_sigma: Annotated[Optional[float], typer.Option(
        "--noise-sigma", help="Image noise std in grey levels (default: sidecar, else estimated).")] = None,
    challenge: Annotated[Optional[str], typer.Option(
        "--challenge", help="DIC Challenge metrics: star-displacement, star-strain (optional ,p0=,slope=,"
                            "amplitude=,y0=,band=,threshold=,smooth=) or noise-floor.")] = None,
    noise_floor: Annotated[Optional[Path], typer.Option(
        "--noise-floor", help="With --challenge star-*: result (.npz) of a noise-floor pair (no motion).")] = None,
    json_output: JsonOption = False,
    threads: ThreadsOption = None,
    overwrite: OverwriteOption = False,
    quiet: QuietOption = False,
    scale: Annotated[Optional[Path], typer.Option(
        "--scale", metavar="SCALE.json", help="Scale from dicpipe calibrate (for results made without one): the "
                                              "report gives displacements in its unit too (in_unit).")] = None,
    pixel_size: Annotated[Optional[str], typer.Option(
        "--pixel-size", metavar="LENGTH", help="Or the length of one pixel, e.g. 0.0125mm.")] = None,
) -> None:
    from dicpipe.io.inputs import check_input_file
    from dicpipe.units import resolve_scale

    image_scale = resolve_scale(scale, pixel_size)
    # the same words as load_result's, before NumPy loads: a mistyped path costs no import
    check_input_file(result, "Result file", file_only=False)
    from dicpipe.io.atomic import atomic_outputs, check_outputs
    from dicpipe.io.fieldfiles import load_result, load_strain
    from dicpipe.io.images import sha256_file
    from dicpipe.score.report import append_row, check_table, flatten_report, report_to_json, score_field
    from dicpipe.score.truth import read_truth

    from dicpipe.io.atomic import check_output_folder, refuse_inputs_as_outputs
    from dicpipe.score.truth import truth_input_paths

    inputs = [result, *(strain or []), noise_floor, *(images or ()), *truth_input_paths(truth)]
    if output is not None:
        check_outputs([output], overwrite=overwrite, inputs=inputs)
    if maps is not None:
        check_output_folder(maps, "--maps")
    if label is not None and append is None:
        from dicpipe.errors import ParameterError

        msg = "--label tags a row of a table: give it with --append TABLE.csv."
        raise ParameterError(msg)
    if append is not None:
        refuse_inputs_as_outputs([append], [*inputs, output])
        check_table(append)
    field = load_result(result)
    strains = [load_strain(path) for path in strain or []]
    noise_field = load_result(noise_floor) if noise_floor is not None else None  # checked before any work
    reference, deformed, image_source, image_notes = _find_images(result, field.meta, images)
    if truth.strip().lower() == "none":
        if append is not None or noise_floor is not None:
            from dicpipe.errors import ParameterError

            msg = "--append and --noise-floor need a truth: give --truth, not none."
            raise ParameterError(msg)
        _without_truth(result, field, strains, reference, image_source, image_notes, output=output, maps=maps,
                       json_output=json_output, overwrite=overwrite, quiet=quiet, challenge=challenge,
                       image_scale=image_scale)
        return
    image_size = (reference.shape[1], reference.shape[0]) if reference is not None else None
    truth_model = read_truth(truth, result_meta=field.meta, image_size=image_size)
    report = score_field(field, truth_model, strains=strains,
                         reference_image=reference.data if reference is not None else None,
                         deformed_image=deformed.data if deformed is not None else None,
                         noise_sigma=noise_sigma)
    report["notes"].extend(image_notes)
    from dicpipe.units import add_lengths_in_unit, scale_of

    add_lengths_in_unit(report, scale_of(field.meta, image_scale))
    if challenge is not None:
        from dicpipe.score.challenge import score_challenge

        report["challenge"] = score_challenge(challenge, field, truth=truth_model, strains=strains,
                                              noise_result=noise_field,
                                              image_width=image_size[0] if image_size else None)
        if noise_floor is not None:
            report["challenge"]["noise_floor_result"] = {"path": str(noise_floor), "sha256": sha256_file(noise_floor)}
    elif noise_floor is not None:
        from dicpipe.errors import ParameterError

        msg = "--noise-floor is used only with --challenge star-displacement or star-strain."
        raise ParameterError(msg)
    report["inputs"] = {
        "result": {"path": str(result), "sha256": sha256_file(result)},
        "strain": [{"path": str(p), "sha256": sha256_file(p)} for p in strain or []],
        "images": ({"source": image_source, "reference": reference.path,
                    "deformed": deformed.path if deformed is not None else None} if reference is not None else None),
    }
    text = report_to_json(report)
    row = flatten_report(report, label=label) if append is not None else None  # its errors before any file
    written = []
    if maps is not None:
        from dicpipe.score.maps import render_score_maps

        pictures = render_score_maps(field, truth_model, strains=strains,
                                     reference_image=reference.data if reference is not None else None)
        if "curve" in report.get("challenge", {}):
            from dicpipe.score.challenge import render_star_curve

            pictures["challenge_star"] = render_star_curve(report["challenge"])
        written.append(_write_maps(pictures, maps, overwrite=overwrite))
    if output is not None:
        with atomic_outputs([output]) as (tmp,):
            tmp.write_text(text, encoding="utf-8")
        written.append(str(output))
    if append is not None:
        append_row(append, row)
        written.append(f"a row in {append}")
    if json_output:
        typer.echo(text, nl=False)
    if not quiet:
        console = stderr_console()
        if not console.is_terminal:
            console.width = 120  # a log file: no need to squeeze the table into 80 columns
        _print_table(report, console)
        if "challenge" in report:
            _print_challenge(report["challenge"], console)
        if written:
            console.print("wrote " + "; ".join(written))
