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
from dicpipe.io.inputs import check_input_file
from dicpipe.units import resolve_scale


def _print_table(report: dict, console) -> None:
    """The report's error table, point counts, cost, noise bound and notes."""
    # deferred: rich's table, and dicpipe.score with NumPy, load only when a report is printed (test_startup.py)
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


def _print_summary(report: dict, console) -> None:
    """--truth none: the statistics of the measured u and v, and the point counts."""
    fields = report["fields"]
    for comp in ("u", "v"):
        s = fields[comp]
        if s["mean"] is not None:
            std = "-" if s["std"] is None else f"{s['std']:.4g}"
            console.print(f"{comp} px: mean {s['mean']:.4g}, std {std}, min {s['min']:.4g}, max {s['max']:.4g}")
    console.print(f"points {report['n_points']}: valid {report['n_valid']}, invalid {report['n_invalid']} (no truth)")


@handle_errors
@with_thread_budget
def command(
    result: Annotated[Path, typer.Argument(help="Result file (.npz) written by dicpipe correlate.")],
    truth: Annotated[str, typer.Option("--truth", "-t", metavar="TRUTH",
                                       help="Sidecar (truth.json), NAME:key=value,..., "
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
        "--images", metavar="REF DEF",
        help="Reference and deformed images (default: the paths in the result's meta).")] = None,
    noise_sigma: Annotated[Optional[float], typer.Option(
        "--noise-sigma", help="Image noise std in grey levels (default: sidecar, else estimated).")] = None,
    challenge: Annotated[Optional[str], typer.Option(
        "--challenge", metavar="NAME",
        help="DIC Challenge metrics: star-displacement, star-strain (optional ,p0=,slope=,"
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
    image_scale = resolve_scale(scale, pixel_size)
    # the same words as load_result's, before NumPy loads: a mistyped path costs no import
    check_input_file(result, "Result file", file_only=False)
    # deferred: NumPy loads only once the command runs, after the thread budget is set (tests/unit/test_startup.py)
    from dicpipe.score import run_score

    run = run_score(result, truth, output=output, strain=strain or [], append=append, label=label, maps=maps,
                    images=images, noise_sigma=noise_sigma, challenge=challenge, noise_floor=noise_floor,
                    overwrite=overwrite, image_scale=image_scale)
    if json_output:
        typer.echo(run.text, nl=False)
    if quiet:
        return
    console = stderr_console()
    if run.report["truth"] is None:
        _print_summary(run.report, console)
    else:
        if not console.is_terminal:
            console.width = 120  # a log file: no need to squeeze the table into 80 columns
        _print_table(run.report, console)
        if "challenge" in run.report:
            _print_challenge(run.report["challenge"], console)
    if run.written:
        console.print("wrote " + "; ".join(run.written))
