"""Load the refinement's compiled kernels in the background while the command does other work.

A fresh process pays ``import numba`` and the loading of each cached kernel (numba builds
its typing and lowering registries on the first load) before the first point is refined:
a large part of a command's fixed cost (``benchmarks/bench_startup.py``). That work is
Python holding the GIL, while what Extended DIC does before its refinement (reading the
images, the B-spline prefilter and up-sampled grid, the reference gradients, the integer
search with ``cv2.matchTemplate``) runs mostly in OpenCV and NumPy with the GIL released.
:func:`start_loading_kernels` therefore loads and runs the kernels once, on a tiny
synthetic problem, in a daemon thread; the refinement's own first call then finds them
loaded (numba's dispatcher lock makes it wait if the thread is not done).

The warm-up (:func:`dicpipe.correlate.icgn.warm_up_kernels`, passed in, so that this
module imports nothing of the package) goes through ``refine_points`` itself, so it loads
exactly the kernel signatures a real refinement uses (``tests/unit/test_kernel_loader.py``
checks that no second signature appears). It changes no result: kernels are pure
functions of their arguments. On a machine whose numba cache is empty, the thread
compiles them (the first run's compile then overlaps the search as well).
"""

from __future__ import annotations

import threading
from typing import Callable

_thread: threading.Thread | None = None  # the loader, once started
_lock = threading.Lock()


def _load(warm_up: Callable[[], None]) -> None:
    try:
        warm_up()
    except BaseException:  # noqa: BLE001 - a failed warm-up only means the refinement loads them itself
        pass


def start_loading_kernels(warm_up: Callable[[], None]) -> None:
    """Run ``warm_up`` (:func:`dicpipe.correlate.icgn.warm_up_kernels`) in a daemon thread, once per process."""
    global _thread
    with _lock:
        if _thread is not None:
            return
        _thread = threading.Thread(target=_load, args=(warm_up,), name="dicpipe-kernel-loader", daemon=True)
        _thread.start()


def wait_for_kernels() -> None:
    """Wait until the background load started by :func:`start_loading_kernels` (if any) is done."""
    thread = _thread
    if thread is not None and thread is not threading.current_thread():
        thread.join()
