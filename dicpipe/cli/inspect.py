"""Inspect a speckle image before correlating it: speckle size, contrast, aliasing, noise.

Prints the speckle size (autocorrelation width), the contrast (mean intensity gradient,
SSSIG), the share of spectral energy near Nyquist and whether --prefilter-sigma auto
would prefilter, the noise estimate, the subset size that reaches --target-std px of
random error and the noise floor predicted at --subset-size, each with its reason.
With a DEFORMED image its noise is estimated too and the larger one is used.
The report is JSON (-o, or --json on stdout); the summary goes to stderr.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from dicpipe.cli._common import JsonOption, OverwriteOption, QuietOption, handle_errors, stderr_console


def _print_summary(report: dict, console) -> None:
    size = report["speckle_size_px"]
    contrast = report["contrast"]
    aliasing = report["aliasing"]
    noise = report["noise"]
    subset = report["recommended_subset"]
    floor = report["noise_floor"]
    console.print(f"speckle size: {size['mean']:.3g} px (autocorrelation full width at half maximum; "
                  f"x {size['x']:.3g}, y {size['y']:.3g})")
    console.print(f"contrast: grey-level std {contrast['grey_level_std']:.4g}, mean intensity gradient "
                  f"{contrast['mean_intensity_gradient']:.4g} per px, SSSIG at subset {contrast['sssig_subset_size']} "
                  f"x {contrast['sssig_x_median']:.4g} / y {contrast['sssig_y_median']:.4g} (median)")
    console.print(f"aliasing: {aliasing['reason']}")
    console.print(f"noise: sigma {noise['sigma']:.3g} grey levels ({noise['note']})")
    if subset["subset_size"] is None:
        console.print(f"subset for {subset['target_std']:g} px: none; {subset['reason']}")
    else:
        console.print(f"subset for {subset['target_std']:g} px: {subset['subset_size']} px "
                      f"(predicted std {subset['std_p90']:.3g} px at 90 % of the subsets; {subset['reason']})")
    console.print(f"noise floor at subset {floor['subset_size']}: {floor['std_median']:.3g} px median, "
                  f"{floor['std_p90']:.3g} px at 90 % of the subsets ({floor['reason']})")


@handle_errors
def command(
    reference: Annotated[Path, typer.Argument(help="Reference image (TIFF, PNG, BMP, JPEG).")],
    deformed: Annotated[Optional[Path], typer.Argument(
        help="Deformed image, same size (optional): its noise is estimated too.")] = None,
    target_std: Annotated[float, typer.Option(
        metavar="PX", help="Target random error of the displacement, px, for the recommended subset.")] = 0.01,
    subset_size: Annotated[int, typer.Option(
        metavar="PX", help="Subset side, px (odd), at which the noise floor and SSSIG are reported.")] = 31,
    output: Annotated[Optional[Path], typer.Option("--output", "-o", help="Report to write (JSON).")] = None,
    json_output: JsonOption = False,
    overwrite: OverwriteOption = False,
    quiet: QuietOption = False,
) -> None:
    from dicpipe.errors import ParameterError
    from dicpipe.io.inputs import check_input_file

    check_input_file(reference)
    if deformed is not None:
        check_input_file(deformed)
    if not (target_std > 0 and target_std < float("inf")):
        msg = f"--target-std must be a positive number of px, not {target_std!r}."
        raise ParameterError(msg)
    if subset_size < 3 or subset_size % 2 == 0:
        msg = f"--subset-size must be an odd whole number >= 3, not {subset_size}."
        raise ParameterError(msg)
    import json

    from dicpipe.inspect import inspect_images
    from dicpipe.io.atomic import atomic_outputs, check_outputs
    from dicpipe.io.images import read_image

    if output is not None:
        check_outputs([output], overwrite=overwrite, inputs=[reference, deformed])
    ref = read_image(reference)
    defo = read_image(deformed) if deformed is not None else None
    if defo is not None and defo.data.shape != ref.data.shape:
        msg = (f"The images differ in size: reference {ref.data.shape[1]} x {ref.data.shape[0]} px, "
               f"deformed {defo.data.shape[1]} x {defo.data.shape[0]} px; they must be the same.")
        raise ParameterError(msg)
    if min(ref.data.shape) < subset_size:
        msg = (f"The image ({ref.data.shape[1]} x {ref.data.shape[0]} px) is smaller than the "
               f"{subset_size} px subset; give a smaller --subset-size.")
        raise ParameterError(msg)
    report = inspect_images(ref.data, None if defo is None else defo.data, target_std=target_std,
                            subset_size=subset_size)
    report["inputs"] = {"reference": {"path": str(reference), "sha256": ref.sha256}}
    if defo is not None:
        report["inputs"]["deformed"] = {"path": str(deformed), "sha256": defo.sha256}
    text = json.dumps(report, indent=2, allow_nan=True) + "\n"
    if output is not None:
        with atomic_outputs([output]) as (tmp,):
            tmp.write_text(text, encoding="utf-8")
    if json_output:
        typer.echo(text, nl=False)
    if not quiet:
        _print_summary(report, stderr_console())
