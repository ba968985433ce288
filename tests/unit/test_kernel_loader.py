"""The background kernel loader (dicpipe.correlate.kernel_loader) loads what a refinement uses, and no SciPy."""

from __future__ import annotations

import subprocess
import sys

KERNELS = ("precompute", "warp_positions", "warp_positions_serial", "gauss_newton_update",
           "gauss_newton_update_serial")

SCRIPT = f"""
import sys
import numpy as np
import cv2
from dicpipe.correlate import kernel_loader
from dicpipe.correlate.pipeline import CorrelateOptions, correlate_pair
from dicpipe.correlate.icgn import warm_up_kernels
kernel_loader.start_loading_kernels(warm_up_kernels)
rng = np.random.default_rng(0)
base = cv2.GaussianBlur(rng.random((180, 180)).astype(np.float32), (0, 0), 2) * 4000
field = correlate_pair(base[10:170, 10:170], base[8:168, 11:171], CorrelateOptions())
from dicpipe.correlate import icgn_kernels
print({{name: len(getattr(icgn_kernels, name).signatures) for name in {KERNELS!r}}})
print(round(float(np.nanmedian(field.u)), 4), round(float(np.nanmedian(field.v)), 4))
print("scipy.ndimage" in sys.modules, "scipy.linalg" in sys.modules)
"""


def test_the_warm_up_loads_exactly_the_kernel_signatures_a_refinement_uses():
    # a warm-up whose argument types differed would compile (or load) a second signature of
    # some kernel: the refinement would then pay the load (or a whole compile) itself
    out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, check=True).stdout
    counts, median, modules = out.strip().splitlines()
    assert eval(counts) == dict.fromkeys(KERNELS, 1)  # noqa: S307 - our own printed dict
    assert median == "-1.0 2.0"
    # an Extended DIC run loads neither SciPy's ndimage (the B-spline prefilter is
    # interp.bspline_coefficients) nor scipy.linalg (numba's np.linalg support, unused)
    assert modules == "False False"
