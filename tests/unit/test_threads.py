"""One thread budget: OpenCV, BLAS/OpenMP and numba bounded together; --jobs divides it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor

import cv2
import numpy as np
import pytest
import scipy.linalg  # noqa: F401  (SciPy's own BLAS, loaded like the pipeline loads it)
from threadpoolctl import threadpool_info

from dicpipe import threads
from dicpipe.errors import ParameterError

numba = pytest.importorskip("numba")


def _state() -> dict:
    """The thread counts of every library in this process."""
    # numba first: its first call starts its threading layer, which may load an OpenMP library that
    # threadpoolctl then lists (run alone, with NUMBA_NUM_THREADS other than the BLAS's count, the
    # state before a block lacked it and the state after had it)
    numba_threads = numba.get_num_threads()
    return {"blas": sorted({lib["num_threads"] for lib in threadpool_info()}), "cv2": cv2.getNumThreads(),
            "numba": numba_threads, "budget": threads.budget(),
            "env": {name: os.environ.get(name) for name in threads.THREAD_VARIABLES}}


def test_a_budget_bounds_every_library_inside_the_block_and_is_undone_after():
    before = _state()
    with threads.thread_budget(1) as budget:
        inside = _state()
    assert budget == 1
    assert inside["blas"] == [1]
    assert len(threadpool_info()) >= 2  # NumPy's and SciPy's OpenBLAS at least (OpenCV has its own)
    assert inside["cv2"] == 1 and inside["numba"] == 1 and inside["budget"] == 1
    assert set(inside["env"].values()) == {"1"}
    assert _state() == before


def test_a_budget_of_none_keeps_the_budget_in_force_else_the_available_cores():
    with threads.thread_budget(None) as outer:
        assert outer == threads.available_cores()
    with threads.thread_budget(1):
        with threads.thread_budget(None) as inner:
            assert inner == 1
        assert threads.budget() == 1
    assert threads.budget() is None


def test_available_cores_are_the_affinity_of_this_process():
    assert threads.available_cores() == len(os.sched_getaffinity(0))


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2"])
def test_a_budget_must_be_a_whole_number_of_at_least_one(bad):
    with pytest.raises(ParameterError, match=r"^--threads must be a whole number >= 1"):
        with threads.thread_budget(bad):
            pass
    assert threads.budget() is None
    with pytest.raises(ParameterError, match="--jobs"):
        threads.worker_threads(bad if bad != "2" else 0)


def test_a_numpy_integer_is_a_whole_number():
    with threads.thread_budget(np.int64(1)) as budget:
        assert budget == 1 and type(budget) is int
    assert threads.worker_threads(np.int32(2)) == max(1, threads.available_cores() // 2)


@pytest.mark.parametrize(("budget", "jobs", "each"), [(2, 1, 2), (2, 2, 1), (2, 3, 1), (5, 2, 2), (8, 4, 2)])
def test_jobs_divide_the_budget_among_the_workers(budget, jobs, each):
    with threads.thread_budget(budget):
        assert threads.worker_threads(jobs) == each


def test_outside_a_budget_jobs_divide_the_available_cores():
    assert threads.worker_threads(1) == threads.available_cores()
    assert threads.worker_threads(10_000) == 1


def test_apply_budget_reaches_a_library_changed_inside_the_block_and_is_undone_with_it():
    before = cv2.getNumThreads()
    with threads.thread_budget(1):
        cv2.setNumThreads(2)  # as a library loaded inside the block with its own default would be
        threads.apply_budget()
        assert cv2.getNumThreads() == 1
    assert cv2.getNumThreads() == before
    threads.apply_budget()  # outside a budget: nothing to do
    assert cv2.getNumThreads() == before


def _worker_state() -> dict:
    import cv2 as worker_cv2
    import numba as worker_numba
    from threadpoolctl import threadpool_info as worker_info

    return {"blas": sorted({lib["num_threads"] for lib in worker_info()}), "cv2": worker_cv2.getNumThreads(),
            "numba_pool": worker_numba.config.NUMBA_NUM_THREADS, "numba": worker_numba.get_num_threads(),
            "budget": threads.budget()}


def test_a_worker_started_with_its_share_has_it_in_every_library():
    # the way correlate_sequence starts its workers: initializer=set_thread_budget, spawn
    import multiprocessing

    with threads.thread_budget(2):
        share = threads.worker_threads(2)
        with ProcessPoolExecutor(max_workers=1, initializer=threads.set_thread_budget, initargs=(share,),
                                 mp_context=multiprocessing.get_context("spawn")) as pool:
            state = pool.submit(_worker_state).result()
    assert share == 1
    assert state == {"blas": [1], "cv2": 1, "numba_pool": 1, "numba": 1, "budget": 1}


_BEFORE_NUMPY = """
import json, sys
from dicpipe import threads
threads.dedicate_process()
with threads.thread_budget(1):
    assert "numpy" not in sys.modules
    import numpy, scipy.linalg, cv2, numba
    from threadpoolctl import threadpool_info
    state = {"blas": sorted({lib["num_threads"] for lib in threadpool_info()}), "n_blas": len(threadpool_info()),
             "cv2": cv2.getNumThreads(), "numba_pool": numba.config.NUMBA_NUM_THREADS}
print(json.dumps(state))
"""


def test_libraries_that_load_inside_a_budget_read_it_from_the_environment():
    # the command line's case: the budget is set before NumPy, SciPy, OpenCV and numba load
    completed = subprocess.run([sys.executable, "-c", _BEFORE_NUMPY], capture_output=True, text=True,
                               env={k: v for k, v in os.environ.items() if k not in threads.THREAD_VARIABLES})
    assert completed.returncode == 0, completed.stderr
    state = json.loads(completed.stdout)
    assert state["blas"] == [1] and state["n_blas"] >= 2
    assert state["cv2"] == 1 and state["numba_pool"] == 1


def test_correlate_sequence_gives_each_worker_its_share(monkeypatch):
    from dicpipe.correlate import sequence
    from dicpipe.correlate.pipeline import CorrelateOptions

    started = []

    class RecordingPool:
        """Records how the pool was started and runs the images here, in order."""

        def __init__(self, **kwargs):
            started.append(kwargs)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False

        def submit(self, function, *args):
            from concurrent.futures import Future

            future = Future()
            future.set_result(function(*args))
            return future

    monkeypatch.setattr(sequence, "ProcessPoolExecutor", RecordingPool)
    rng = np.random.default_rng(0)
    reference = cv2.GaussianBlur(rng.random((64, 64)).astype(np.float32), (0, 0), 1.5) * 1000
    frames = [lambda: reference.copy()] * 3
    options = CorrelateOptions(method="basic", subset_size=21, step=16)
    with threads.thread_budget(2):
        results = sequence.correlate_sequence(reference, frames, options, jobs=2)
    assert [r.error for r in results] == [None, None, None]
    assert started[0]["initializer"] is threads.set_thread_budget
    assert started[0]["initargs"] == (1,)
    assert started[0]["max_workers"] == 2


def test_a_budget_leaves_a_numba_that_another_thread_is_still_importing(monkeypatch):
    # the kernel loader imports numba in a background thread; a budget entered meanwhile (the next
    # command in the same process) saw the partly initialised module and failed with AttributeError
    import importlib.machinery
    import sys
    import types

    from dicpipe import threads

    partial = types.ModuleType("numba")
    partial.__spec__ = importlib.machinery.ModuleSpec("numba", None)
    partial.__spec__._initializing = True
    monkeypatch.setitem(sys.modules, "numba", partial)
    with threads.thread_budget(1):
        threads.apply_budget()
        threads.apply_numba_budget()
    assert threads._loaded_numba() is None
