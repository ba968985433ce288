"""One thread budget for everything a command computes with: OpenCV, BLAS/OpenMP and numba.

Each of these libraries starts, by default, one thread per core; several of them in one
process, or several processes (a shell loop with ``xargs -P``, ``--jobs``), then run
many more threads than there are cores, and every one of them slows down. A budget of
N threads bounds each library to N threads: they run one after another inside a
command (a remap, then a matrix product, then a compiled loop), so the command uses at
most N cores at a time. ``dicpipe COMMAND --threads N`` sets it for the whole command
(default: the cores this process may use, :func:`available_cores`); ``--jobs J`` gives
each of J worker processes ``max(1, N // J)`` (:func:`worker_threads`).

How a budget reaches each library (:func:`thread_budget`):

- the environment variables :data:`THREAD_VARIABLES` (and, in a process that runs one
  command, :data:`NUMBA_VARIABLE`) are set first; a library reads them when it loads,
  which is the only reliable way for some BLAS builds and the way a library that loads
  later in the command (the CLI loads NumPy, SciPy, OpenCV and numba only when a
  command runs its work) and a worker process get the budget;
- libraries loaded already are limited in place: BLAS and OpenMP pools through
  threadpoolctl (``threadpool_limits``), OpenCV by ``cv2.setNumThreads``, numba by
  ``numba.set_num_threads`` (at most the pool numba started with).

Code that imports one of these libraries lazily inside a command may call
:func:`apply_budget` right after the import, and :func:`budget` tells the budget in
force (None outside one): e.g. a numba kernel module does ``import numba`` then
``dicpipe.threads.apply_budget()``.

This module imports nothing heavy, so that a worker process can set its budget (as its
initializer) before it loads NumPy.

References
----------
threadpoolctl, https://github.com/joblib/threadpoolctl (BSD-3-Clause): finds the BLAS
and OpenMP libraries loaded in the process and sets their thread counts.
"""

from __future__ import annotations

import contextlib
import numbers
import os
import sys
from typing import Callable, Iterator

from dicpipe.errors import ParameterError

#: Read by OpenMP (``OMP_NUM_THREADS``), OpenBLAS, MKL and OpenCV's own thread pool when each
#: library loads.
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OPENCV_FOR_THREADS_NUM")
#: numba's: it fixes the size of numba's pool for the life of the process, so it is set only
#: in a process that runs one command (:func:`dedicate_process`) or one budget (a worker).
NUMBA_VARIABLE = "NUMBA_NUM_THREADS"


class _Budget:
    """One budget in force: its thread count and the calls that undo its limits."""

    def __init__(self, threads: int):
        self.threads = threads
        self.undo: list[Callable[[], None]] = []


_budgets: list[_Budget] = []  # the budgets in force, innermost last
_dedicated = False  # True: this process runs one command and ends (the console script)


def available_cores() -> int:
    """The number of cores this process may run on (its CPU affinity), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # no sched_getaffinity (macOS, Windows)
        return max(1, os.cpu_count() or 1)


def check_threads(threads, option: str = "--threads") -> int:
    """``threads`` as an int, or :class:`~dicpipe.errors.ParameterError` unless a whole number >= 1."""
    if isinstance(threads, bool) or not isinstance(threads, numbers.Integral) or threads < 1:
        msg = f"{option} must be a whole number >= 1, not {threads!r}."
        raise ParameterError(msg)
    return int(threads)


def budget() -> int | None:
    """The thread budget in force, or None outside :func:`thread_budget` / :func:`set_thread_budget`."""
    return _budgets[-1].threads if _budgets else None


def worker_threads(jobs: int) -> int:
    """Threads for each of ``jobs`` worker processes: ``max(1, N // jobs)``.

    N is the budget in force, or the available cores outside one.
    """
    total = budget() if budget() is not None else available_cores()
    return max(1, total // check_threads(jobs, "--jobs"))


def dedicate_process() -> None:
    """Declare that this process runs one command and then ends (the ``dicpipe`` console script).

    Its budgets then also set ``NUMBA_NUM_THREADS``, so that numba, loaded later in the
    command, starts no more threads than the budget.
    """
    global _dedicated
    _dedicated = True


def _set_environment(threads: int, *, numba_pool: bool) -> dict[str, str | None]:
    names = THREAD_VARIABLES + ((NUMBA_VARIABLE,) if numba_pool and "numba" not in sys.modules else ())
    saved = {name: os.environ.get(name) for name in names}
    for name in names:
        os.environ[name] = str(threads)
    return saved


def _restore_environment(saved: dict[str, str | None]) -> None:
    for name, value in saved.items():
        if value is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = value


def _loaded_numba():
    """numba if it is imported completely, else None.

    A background thread may be importing it (:mod:`dicpipe.correlate.kernel_loader`): a
    partly initialised module has no ``get_num_threads`` yet, and the thread that runs the
    kernels applies the budget itself once they are loaded (:func:`apply_numba_budget`).
    """
    module = sys.modules.get("numba")
    if module is None or getattr(getattr(module, "__spec__", None), "_initializing", False):
        return None
    return module if hasattr(module, "get_num_threads") and hasattr(module, "config") else None


def _limit_loaded_libraries(threads: int) -> list[Callable[[], None]]:
    """Limit the libraries loaded now to ``threads``; return the calls that undo it."""
    from threadpoolctl import threadpool_limits

    limits = threadpool_limits(limits=threads)  # the BLAS and OpenMP pools loaded in the process
    undo: list[Callable[[], None]] = [limits.restore_original_limits]
    if "cv2" in sys.modules:
        cv2 = sys.modules["cv2"]
        previous_cv2 = cv2.getNumThreads()
        cv2.setNumThreads(threads)
        undo.append(lambda: cv2.setNumThreads(previous_cv2))
    numba = _loaded_numba()
    if numba is not None:
        previous_numba = numba.get_num_threads()
        # numba's pool has the NUMBA_NUM_THREADS threads it started with, no more
        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
        undo.append(lambda: numba.set_num_threads(previous_numba))
    return undo


@contextlib.contextmanager
def thread_budget(threads: int | None = None) -> Iterator[int]:
    """Bound OpenCV, BLAS/OpenMP and numba to ``threads`` threads inside the block.

    Parameters
    ----------
    threads : int or None
        The budget, >= 1. None: the budget in force already (a command run by another
        one, like ``dicpipe demo``), else :func:`available_cores`.

    Yields
    ------
    int
        The budget.

    Raises
    ------
    ParameterError
        If ``threads`` is not a whole number >= 1.

    Notes
    -----
    On exit the environment and the limits set in place (on entry and by
    :func:`apply_budget`) are restored; a BLAS or OpenCV that loaded inside the block
    keeps the thread count it read from the environment.
    """
    if threads is None:
        threads = budget() if budget() is not None else available_cores()
    entry = _Budget(check_threads(threads))
    saved = _set_environment(entry.threads, numba_pool=_dedicated)
    entry.undo = _limit_loaded_libraries(entry.threads)
    _budgets.append(entry)
    try:
        yield entry.threads
    finally:
        _budgets.remove(entry)
        for step in reversed(entry.undo):
            step()
        _restore_environment(saved)


def set_thread_budget(threads: int) -> None:
    """Apply a budget of ``threads`` for the rest of the process (a worker process's initializer).

    Raises
    ------
    ParameterError
        If ``threads`` is not a whole number >= 1.
    """
    entry = _Budget(check_threads(threads))
    _set_environment(entry.threads, numba_pool=True)
    _limit_loaded_libraries(entry.threads)
    _budgets.append(entry)


def apply_budget() -> None:
    """Apply the budget in force to the libraries loaded since it began (no-op outside one).

    For code that imports OpenCV or numba lazily inside a command (e.g. a numba kernel
    module, right after ``import numba``); the limits are undone with the budget's block.
    """
    if _budgets:
        _budgets[-1].undo.extend(_limit_loaded_libraries(_budgets[-1].threads))


def apply_numba_budget() -> None:
    """Apply the budget in force to numba in the calling thread (no-op outside one or before numba loads).

    ``numba.set_num_threads`` is per thread: a kernel module loaded by another thread (a
    background loader) limited only that thread, so the thread that runs the kernels calls
    this before it does.
    """
    numba = _loaded_numba()
    if not _budgets or numba is None:
        return
    target = min(_budgets[-1].threads, numba.config.NUMBA_NUM_THREADS)
    previous = numba.get_num_threads()
    if previous != target:
        numba.set_num_threads(target)
        _budgets[-1].undo.append(lambda: numba.set_num_threads(previous))

