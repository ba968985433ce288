"""Compute strain from a result file: exx, eyy, gxy (engineering) and exy on the grid.

Methods: differentiate (central differences), smooth-differentiate (the paper's
(2n+1)^2 moving average, then differences), gradients (Extended DIC, raw),
gradients-smoothed, window (least-squares plane over a (2n+1)^2-point window).

Measures (--measure): small (default), green-lagrange (E = (F^T F - I)/2) or log (Hencky,
ln U of the right stretch); the file records its measure and holds the principal strains,
the direction of the larger one and the von Mises equivalent strain too.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from dicpipe.cli._common import (OverwriteOption, QuietOption, ThreadsOption, handle_errors, stderr_console,
                                 with_thread_budget)
from dicpipe.choices import STRAIN_METHODS


@handle_errors
@with_thread_budget
def command(
    result: Annotated[Path, typer.Argument(metavar="RESULT", help="Result file (.npz) written by dicpipe correlate.")],
    output: Annotated[Path, typer.Option("--output", "-o", metavar="PATH", help="Strain file to write (.npz).")],
    method: Annotated[str, typer.Option("--method", "-m", metavar="NAME",
                                        help=f"One of: {', '.join(STRAIN_METHODS)}.")] = "smooth-differentiate",
    window: Annotated[Optional[int], typer.Option(
        "--window", "-w", metavar="N",
        help="Filter / plane window 2n+1 in grid points (odd, >= 3). Default: the odd number nearest "
             "to subset_size / (2 step), at least 3 (the paper's half-subset filter).")] = None,
    measure: Annotated[str, typer.Option(
        "--measure", help="Strain measure: small, green-lagrange or log (Hencky). Use a finite measure "
                          "above a few percent.")] = "small",
    threads: ThreadsOption = None,
    overwrite: OverwriteOption = False,
    quiet: QuietOption = False,
) -> None:
    from dicpipe.io.inputs import check_input_file

    # the same words as load_result's, before NumPy loads: a mistyped path costs no import
    check_input_file(result, "Result file", file_only=False)
    from dicpipe.io.atomic import check_outputs
    from dicpipe.io.fieldfiles import load_result, save_strain
    from dicpipe.io.images import sha256_file
    from dicpipe.strain import compute_strain

    check_outputs([output], overwrite=overwrite, inputs=[result])
    field = load_result(result)
    strain = compute_strain(field, method=method, window=window, measure=measure)
    strain.meta["input"] = {"path": str(result), "sha256": sha256_file(result)}
    save_strain(output, strain)
    if not quiet:
        stderr_console().print(f"{output}: {strain.meta['measure']} strain by {strain.meta['method']} (window {strain.meta['window']}), "
                               f"{int(strain.valid.sum())} of {strain.valid.size} points valid")
