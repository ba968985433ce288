"""Running dicpipe on a Dask cluster: sequences, large pairs and batches of command lines.

``dicpipe correlate ... --scheduler local|tcp://HOST:PORT`` and ``dicpipe batch CASES.txt
--scheduler ...`` run their work on `Dask distributed <https://distributed.dask.org>`_
(docs/cluster.md): a ``LocalCluster`` of ``--jobs`` worker processes, or a scheduler with
workers on other machines that see the same files.

What runs where:

- ``fixed`` and ``every:N`` sequences: one task per image (:func:`measure_frame`); the
  workers read the images themselves, by path. The client receives the fields, writes the
  result files atomically in frame order as they arrive and rewrites ``sequence.json``
  after each one, so an interrupted run leaves complete files and a summary of what is
  done (``--resume`` then measures the rest, fixed mode). In ``every:N`` mode the images
  measured against one reference run at the same time; the next reference's total field
  (:func:`~dicpipe.correlate.sequence.accumulate`) is composed on the client.
- ``incremental`` sequences and single pairs: each image depends on the previous one, so
  the points of one pair are split into chunks instead (:class:`ChunkRefiner`): every
  large IC-GN refinement of :func:`~dicpipe.correlate.pipeline.correlate_pair` becomes one
  task per chunk of points, with the two images and the options. The IC-GN result of a
  point does not depend on the other points of its call (:mod:`dicpipe.correlate.icgn`), so
  the fields are identical to a serial run.
- Frames distributed are measured as with ``--jobs N``: none is seeded by its predecessor
  (the seed is used only where the search around zero fails, docs/failures.md).

A worker that dies is replaced (a ``LocalCluster``'s nanny restarts it) and the scheduler
runs its tasks again elsewhere; a task that kills workers repeatedly fails only its frame.

``dask`` and ``distributed`` are imported inside the functions on purpose: ``--help`` and
usage errors stay fast without them (tests/unit/test_startup.py), and the extra
``dicpipe[cluster]`` is needed only to run on a cluster.

References
----------
M. Rocklin, "Dask: Parallel computation with blocked algorithms and task scheduling",
Proceedings of the 14th Python in Science Conference (2015) 126-132,
doi:10.25080/Majora-7b98e3ed-013.
"""

from __future__ import annotations

import contextlib
import os
import re
import shlex
import subprocess
import sys
import threading
import time
import uuid
from collections import OrderedDict
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, Iterator, Sequence

import numpy as np

from dicpipe.errors import DicpipeError, ParameterError
from dicpipe.io.atomic import signals_deferred

#: Seconds the client waits for a scheduler to answer before it gives up.
CONNECT_TIMEOUT_SECONDS = 3.0
#: A refinement call with fewer points than twice this runs on the client; a chunk has at least this many.
MIN_CHUNK_POINTS = 256
#: Chunks per worker of one refinement call (a few, so that a slow or lost worker delays little).
CHUNKS_PER_WORKER = 4

SCHEDULER_HELP = ("local (a cluster of --jobs worker processes on this machine, --threads threads each) or "
                  "tcp://HOST:PORT of a running Dask scheduler (docs/cluster.md)")
_ADDRESS = re.compile(r"^(tcp|tls)://[A-Za-z0-9_.\-\[\]:]+:\d{1,5}$")


class ClusterError(DicpipeError):
    """The cluster cannot be used (no scheduler answers, dask is not installed)."""


def check_scheduler(text: str) -> str:
    """``local`` or a scheduler address ``tcp://HOST:PORT``, else :class:`ParameterError`."""
    value = str(text).strip()
    if value == "local" or _ADDRESS.match(value):
        return value
    msg = f"--scheduler must be {SCHEDULER_HELP}, not {text!r}."
    raise ParameterError(msg)


def _import_distributed():
    try:
        import distributed
    except ImportError:
        msg = ("--scheduler needs Dask distributed, which is not installed; install it with "
               "pip install 'dicpipe[cluster]'.")
        raise ClusterError(msg) from None
    return distributed


def _worker_budget(threads: int) -> None:
    """Set a worker process's thread budget (run on each worker; see dicpipe.threads)."""
    from dicpipe import threads as thread_budgets

    if thread_budgets.budget() != threads:
        thread_budgets.set_thread_budget(threads)


@contextlib.contextmanager
def connect(scheduler: str, *, jobs: int = 1, threads: int | None = None,
            report: Callable[[str], None] | None = None) -> Iterator[object]:
    """A ``distributed.Client`` on a new ``LocalCluster`` or on a running scheduler.

    Parameters
    ----------
    scheduler : str
        ``local`` or ``tcp://HOST:PORT``.
    jobs : int
        ``local``: worker processes.
    threads : int, optional
        Thread budget of each worker (:func:`dicpipe.threads.set_thread_budget`); None:
        ``local`` gives each worker ``max(1, cores // jobs)``, a running cluster keeps its own.
    report : callable, optional
        Called with one line (the dashboard address) once connected.

    Raises
    ------
    ClusterError
        When the scheduler at ``tcp://HOST:PORT`` does not answer within ``CONNECT_TIMEOUT_SECONDS``.
    """
    from dicpipe import threads as thread_budgets

    address = check_scheduler(scheduler)
    jobs = thread_budgets.check_threads(jobs, "--jobs")
    distributed = _import_distributed()

    with contextlib.ExitStack() as stack:
        # a signal while the cluster and the client are made waits until the stack holds them, so that
        # they are closed on the way out (else dask's exit hook met a half-made cluster: a traceback)
        with signals_deferred():
            client, per_worker = _open_client(stack, distributed, address, jobs=jobs, threads=threads)
        if address == "local":
            client.register_worker_callbacks(setup=_local_worker_setup(per_worker))
        elif per_worker is not None:
            client.register_worker_callbacks(setup=_budget_setup(per_worker))
        if report is not None:
            report(f"Dask dashboard: {_dashboard(client)}")
        yield client


def _open_client(stack: contextlib.ExitStack, distributed, address: str, *, jobs: int, threads: int | None):
    """The client of :func:`connect` (on ``stack``) and each worker's thread budget (None: a remote cluster's own)."""
    import logging

    from dicpipe import threads as thread_budgets

    if address == "local":
        per_worker = threads if threads is not None else max(1, thread_budgets.available_cores() // jobs)
        # one task at a time per worker process; its libraries get the thread budget. dask's own log
        # lines stay off stderr, errors too: a worker whose heartbeat met the scheduler closing (an
        # interrupted run, a loaded machine) logged a traceback after the command's sentence; what
        # matters reaches the command as the frame's error (KilledWorker, a task's exception)
        cluster = stack.enter_context(distributed.LocalCluster(
            n_workers=jobs, threads_per_worker=1, processes=True, dashboard_address=":0",
            silence_logs=logging.CRITICAL))
        # no CONNECT_TIMEOUT_SECONDS here: this scheduler has just started in this process, and a
        # loaded machine must not turn a slow first answer into an error (dask's own limit applies)
        return stack.enter_context(distributed.Client(cluster)), per_worker
    try:
        client = distributed.Client(address, timeout=CONNECT_TIMEOUT_SECONDS)
    except (OSError, TimeoutError):
        msg = (f"No Dask scheduler answers at {address} within {CONNECT_TIMEOUT_SECONDS:g} s; "
               f"start one with 'dask scheduler' and workers with 'dask worker {address}', or use "
               f"--scheduler local.")
        raise ClusterError(msg) from None
    return stack.enter_context(client), threads


def _budget_setup(threads: int):
    import functools

    return functools.partial(_worker_budget, threads)


def _let_the_client_stop_this_worker(signum, frame) -> None:
    """SIGINT's handler in a worker of the local cluster: nothing (see :func:`_set_up_local_worker`)."""


def _set_up_local_worker(threads: int) -> None:
    """Set up a worker process of the local cluster: SIGINT passed over, then its thread budget.

    Ctrl-C in a terminal reaches every process of the command's process group, these workers
    too, and each then printed a traceback; the client, interrupted as well, closes the cluster
    and so stops them. A handler that does nothing, not SIG_IGN: the commands a batch runs in
    new processes start with the default handler again, so Ctrl-C stops them as before. Run in
    the worker's main thread (its event loop), where a handler can be set.
    """
    import signal
    import threading

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, _let_the_client_stop_this_worker)
    _worker_budget(threads)


def _local_worker_setup(threads: int):
    import functools

    return functools.partial(_set_up_local_worker, threads)


def _dashboard(client) -> str:
    services = (client.scheduler_info().get("services") or {})
    if "dashboard" not in services:
        return "not served (install bokeh to get it)"
    return str(client.dashboard_link)


# --------------------------------------------------------------------------- frames as tasks

_worker_images: OrderedDict = OrderedDict()
_worker_lock = threading.Lock()
_CACHED_IMAGES = 2


def _cached_image(path: str) -> np.ndarray:
    """An image read by a worker, kept while the same reference serves several frames."""
    from dicpipe.io.images import read_image

    stamp = os.stat(path).st_mtime_ns
    with _worker_lock:
        if (path, stamp) in _worker_images:
            _worker_images.move_to_end((path, stamp))
            return _worker_images[(path, stamp)]
    data = read_image(path).data
    with _worker_lock:
        _worker_images[(path, stamp)] = data
        while len(_worker_images) > _CACHED_IMAGES:
            _worker_images.popitem(last=False)
    return data


@dataclass
class PathLoader:
    """Reads one image by path when called (on whichever process calls it)."""

    path: str

    def __call__(self) -> np.ndarray:
        from dicpipe.io.images import read_image

        return read_image(self.path).data


def measure_frame(reference_path: str, frame_path: str, options, mask) -> tuple:
    """One frame's task on a worker: ``(field, error, seconds)``, as for ``--jobs``.

    The worker reads both images; ``mask`` is an array or None.
    """
    from dicpipe.correlate.sequence import _fixed_worker

    try:
        reference = _cached_image(reference_path)
    except (DicpipeError, OSError) as exc:
        return None, f"its reference {reference_path} cannot be read ({str(exc).rstrip('.')})", 0.0
    return _fixed_worker(reference, PathLoader(frame_path), options, mask)


def _task_error(exc: BaseException) -> str:
    name = type(exc).__name__
    text = str(exc).splitlines()[0].rstrip(".") if str(exc) else ""
    return f"its task failed on the cluster ({name}{': ' + text if text else ''})"


def _accumulated(current_total, relative):
    """The total field of a frame measured against a later reference, with the first reference's counts in meta."""
    from dicpipe.correlate.sequence import _accumulated_meta, accumulate

    field = accumulate(current_total, relative)
    _accumulated_meta(field, relative, current_total)
    return field


class _Reference:
    """The current reference of a sequence on the cluster: its image path, total field and mask."""

    def __init__(self, path: str, options, mask, shape):
        self.path, self.options, self.mask, self.shape = path, options, mask, shape
        self.index = -1
        self.total = None

    def refresh(self, index: int, path: str, total, first_options) -> None:
        from dicpipe.correlate.sequence import _displaced_roi, _material_mask

        self.index, self.path, self.total = index, path, total
        roi = _displaced_roi(total, self.shape, subset_size=first_options.subset_size, step=first_options.step)
        self.options = None if roi is None else replace(first_options, roi=roi, seed_point=None)
        self.mask = _material_mask(total, self.shape, subset_size=first_options.subset_size)


def correlate_frames(client, reference_path: str, reference: np.ndarray, frame_paths: Sequence[str], options=None,
                     *, reference_mode: str = "fixed", mask: np.ndarray | None = None,
                     on_result: Callable | None = None, progress: Callable[[int, int], None] | None = None,
                     completed: dict | None = None) -> list:
    """Measure a fixed or every:N sequence with one task per frame on a Dask cluster.

    Parameters
    ----------
    client : distributed.Client
    reference_path : str
        The first reference image, read by the workers.
    reference : ndarray
        The same image, read by the client (its shape checks the frames).
    frame_paths : sequence of str
        The deformed images, read by the workers.
    options : CorrelateOptions, optional
    reference_mode : str
        ``fixed`` or ``every:N`` with N >= 2 (incremental: :func:`correlate_sequence_on`).
    mask : ndarray, optional
        Mask of the first reference.
    on_result : callable, optional
        Called with each :class:`~dicpipe.correlate.sequence.FrameResult`, in frame order.
    progress : callable, optional
        ``progress(done, total)`` in frames.
    completed : dict, optional
        Fixed mode: ``{index: field}`` kept from an earlier run (not measured, not passed to
        ``on_result``).

    Returns
    -------
    list of FrameResult
        In frame order, as :func:`~dicpipe.correlate.sequence.correlate_sequence`.
    """
    from dicpipe.correlate.pipeline import CorrelateOptions
    from dicpipe.correlate.sequence import parse_reference_mode

    options = CorrelateOptions() if options is None else options
    refresh = parse_reference_mode(reference_mode)
    if refresh == 1:
        msg = "Incremental sequences run with the points of each pair split into chunks (correlate_sequence_on)."
        raise ParameterError(msg)
    completed = dict(completed or {})
    if completed and refresh is not None:
        msg = f"Completed images can be kept only in fixed mode, not in {reference_mode} mode."
        raise ParameterError(msg)
    if len(frame_paths) == 0:
        msg = "The sequence has no deformed image."
        raise ParameterError(msg)
    mask_future = None if mask is None else client.scatter(np.asarray(mask), broadcast=True, hash=False)
    current = _Reference(str(reference_path), options, mask_future, np.asarray(reference).shape)
    run = _FrameRun(client, current, frame_paths, options, reference_mode, refresh, on_result, progress)
    return run.fixed(completed) if refresh is None else run.every()


class _FrameRun:
    """One :func:`correlate_frames` run: the frames' tasks, and their results emitted in frame order."""

    def __init__(self, client, current, frame_paths, options, reference_mode: str, refresh, on_result, progress):
        self.client, self.current, self.frame_paths, self.options = client, current, frame_paths, options
        self.reference_mode, self.refresh = reference_mode, refresh
        self.on_result, self.progress = on_result, progress
        self.n_frames = len(frame_paths)
        self.results: list = []
        self.futures: dict[int, object] = {}
        self.background = False
        self.since_refresh = 0
        self.frontier = 0

    def submit(self, index: int) -> None:
        current = self.current
        if current.options is None:
            self.futures[index] = None
            return
        self.futures[index] = self.client.submit(measure_frame, current.path, str(self.frame_paths[index]),
                                                 current.options, current.mask,
                                                 key=f"dicpipe-frame-{index}-{uuid.uuid4().hex}", retries=1)

    def outcome(self, index: int) -> tuple:
        future = self.futures[index]
        if future is None:
            return None, "no valid point of the reference grid is left to follow", 0.0
        try:
            return future.result()
        except KeyboardInterrupt:
            raise
        except Exception as exc:  # a worker lost too often, a bug: that frame fails, the others go on
            return None, _task_error(exc), 0.0

    def emit(self, index: int, field, error, seconds) -> None:
        from dicpipe.correlate.sequence import FrameResult, _report_background

        current = self.current
        if field is not None and current.total is not None:
            field = _accumulated(current.total, field)
        if field is not None:
            field.meta["sequence"] = {"index": index, "reference_mode": self.reference_mode,
                                      "reference": current.index, "seeded_from_previous": False, "seed_used": False}
            self.background = _report_background(field, index, self.background)
        result = FrameResult(index=index, field=field, error=error, reference=current.index, seconds=seconds)
        self.results.append(result)
        if self.on_result is not None:
            self.on_result(result)
        if field is not None and self.refresh is not None:
            self.since_refresh += 1
            if self.since_refresh >= self.refresh:
                current.refresh(index, str(self.frame_paths[index]), field, self.options)
                if current.mask is not None:
                    current.mask = self.client.scatter(current.mask, broadcast=True, hash=False)
                self.since_refresh = 0

    def keep(self, index: int, field) -> None:
        """A frame kept from an earlier run (``--resume``): listed, not measured, not passed to ``on_result``."""
        from dicpipe.correlate.sequence import FrameResult

        self.results.append(FrameResult(index=index, field=field, error=None, reference=-1, seconds=0.0))

    def fixed(self, completed: dict) -> list:
        """Fixed mode: every frame's task at once; results emitted in frame order as they arrive."""
        from distributed import as_completed

        to_measure = [index for index in range(self.n_frames) if index not in completed]
        for index in to_measure:
            self.submit(index)
        arrived: dict[int, tuple] = {}
        next_index, done = 0, len(completed)
        index_of = {self.futures[index].key: index for index in to_measure}
        for future in as_completed([self.futures[index] for index in to_measure]):
            index = index_of[future.key]
            arrived[index] = self.outcome(index)
            done += 1
            if self.progress is not None:
                self.progress(done, self.n_frames)
            while next_index < self.n_frames and (next_index in completed or next_index in arrived):
                if next_index in completed:
                    self.keep(next_index, completed[next_index])
                else:
                    self.emit(next_index, *arrived.pop(next_index))
                next_index += 1
        for index in range(next_index, self.n_frames):  # trailing completed frames
            self.keep(index, completed[index])
        return self.results

    def every(self) -> list:
        """every:N: the frames still to measure against the current reference run together."""
        for index in range(self.n_frames):
            while self.frontier < self.n_frames and self.frontier < index + self.refresh - self.since_refresh:
                self.submit(self.frontier)
                self.frontier += 1
            self.emit(index, *self.outcome(index))
            if self.progress is not None:
                self.progress(index + 1, self.n_frames)
        return self.results


# --------------------------------------------------------------------------- the points of one pair in chunks

_worker_pairs: OrderedDict = OrderedDict()
_CACHED_PAIRS = 2


def _worker_pair(token: str, reference: np.ndarray, deformed: np.ndarray, interpolation: str, border: int):
    """The prepared reference and the deformed image's interpolant of one pair, built once per worker."""
    from dicpipe.correlate.icgn import prepare_reference
    from dicpipe.correlate.interp import build_interpolant

    with _worker_lock:
        if token in _worker_pairs:
            return _worker_pairs[token]
    pair = (prepare_reference(reference), build_interpolant(deformed, interpolation).without_border(border))
    with _worker_lock:
        _worker_pairs[token] = pair
        while len(_worker_pairs) > _CACHED_PAIRS:
            _worker_pairs.popitem(last=False)
    return pair


def refine_chunk(token: str, reference: np.ndarray, deformed: np.ndarray, interpolation: str, border: int,
                 x: np.ndarray, y: np.ndarray, initial: np.ndarray, options):
    """One chunk's task on a worker: :func:`~dicpipe.correlate.icgn.refine_points` of its points."""
    from dicpipe.correlate.icgn import refine_points

    prepared, interpolant = _worker_pair(token, reference, deformed, interpolation, border)
    return refine_points(prepared, interpolant, x, y, initial, options)


def _keep(array: np.ndarray) -> np.ndarray:
    return array


class ChunkRefiner:
    """A ``refiner`` for :func:`~dicpipe.correlate.pipeline.correlate_pair`: IC-GN in chunks on a cluster.

    Each refinement call of at least ``2 * min_points`` points whose reference gradients
    cover the whole image (a ``PreparedReference``, as in propagation and for an ROI of a
    quarter of the image or more) is split into chunks, one task each; a worker builds
    the pair's interpolant and reference gradients once, from the two images, with the
    same functions as the client. Smaller calls run on the client. The result is that of
    :func:`~dicpipe.correlate.icgn.refine_points` on all the points at once.

    Parameters
    ----------
    client : distributed.Client
    points_per_chunk : int, optional
        Points per task; None: the call split into ``CHUNKS_PER_WORKER`` tasks per worker,
        each at least ``min_points``.
    min_points : int
        See above.
    on_chunk : callable, optional
        Called with ``(chunks_done, chunks_submitted)`` as chunks finish (a progress count).
    """

    def __init__(self, client, *, points_per_chunk: int | None = None, min_points: int = MIN_CHUNK_POINTS,
                 on_chunk: Callable[[int, int], None] | None = None):
        self.client = client
        self.points_per_chunk = points_per_chunk
        self.min_points = int(min_points)
        self.on_chunk = on_chunk
        self.chunks_submitted = 0
        self.chunks_done = 0

    def __call__(self, reference: np.ndarray, deformed: np.ndarray, interpolation: str, border: int):
        pair: dict = {"token": uuid.uuid4().hex}

        def refine(reference_or_prepared, interpolant, x, y, initial, options, *, progress=None):
            return self._refine(pair, reference, deformed, interpolation, border, reference_or_prepared,
                                interpolant, x, y, initial, options, progress)

        return refine

    def _chunk_size(self, n_points: int) -> int:
        if self.points_per_chunk is not None:
            return max(1, int(self.points_per_chunk))
        workers = max(1, len(self.client.scheduler_info().get("workers", {})))
        return max(self.min_points, -(-n_points // (CHUNKS_PER_WORKER * workers)))

    def _refine(self, pair, reference, deformed, interpolation, border, reference_or_prepared, interpolant,
                x, y, initial, options, progress):
        from distributed import as_completed

        from dicpipe.correlate.icgn import IcgnResult, PreparedReference, refine_points

        n_points = int(np.size(x))
        small = n_points < 2 * self.min_points and self.points_per_chunk is None
        if small or not isinstance(reference_or_prepared, PreparedReference):
            return refine_points(reference_or_prepared, interpolant, x, y, initial, options, progress=progress)
        if "images" not in pair:
            # the images travel in the task graph, so a replaced worker can rebuild them
            pair["images"] = (self.client.submit(_keep, reference, key=f"dicpipe-reference-{pair['token']}"),
                              self.client.submit(_keep, deformed, key=f"dicpipe-deformed-{pair['token']}"))
        reference_future, deformed_future = pair["images"]
        size = self._chunk_size(n_points)
        x, y, initial = np.asarray(x), np.asarray(y), np.asarray(initial)
        starts = list(range(0, n_points, size))
        submitted = []
        for start in starts:
            part = slice(start, start + size)
            future = self.client.submit(refine_chunk, pair["token"], reference_future, deformed_future,
                                        interpolation, border, x[part], y[part], initial[part], options,
                                        key=f"dicpipe-chunk-{uuid.uuid4().hex}", retries=1)
            submitted.append((future, part))
        parts = {future.key: part for future, part in submitted}
        self.chunks_submitted += len(starts)
        n_params = options.n_params
        params = np.full((n_points, n_params), np.nan)
        zncc = np.full(n_points, np.nan)
        iterations = np.zeros(n_points, dtype=np.int64)
        status = np.zeros(n_points, dtype=np.int8)
        done_points = 0
        for future in as_completed([future for future, _ in submitted]):
            part = parts[future.key]
            chunk = future.result()
            params[part], zncc[part], iterations[part], status[part] = (chunk.params, chunk.zncc, chunk.iterations,
                                                                        chunk.status)
            done_points += int(chunk.zncc.size)
            self.chunks_done += 1
            if progress is not None:
                progress(done_points, n_points)
            if self.on_chunk is not None:
                self.on_chunk(self.chunks_done, self.chunks_submitted)
        return IcgnResult(params, zncc, iterations, status)



# --------------------------------------------------------------------------- batches of command lines


@dataclass
class CommandLine:
    """One row of a batch file: its line number and the dicpipe arguments (without ``dicpipe``)."""

    line: int
    args: list[str]

    @property
    def text(self) -> str:
        return shlex.join(["dicpipe", *self.args])


@dataclass
class CommandResult:
    """What one command line of a batch did: exit status, its stdout, the last line of its stderr."""

    row: CommandLine
    returncode: int
    stdout: str
    error: str
    seconds: float


def read_command_lines(path: str | os.PathLike, commands: Sequence[str]) -> list[CommandLine]:
    """The command lines of a batch file: one dicpipe command line per row.

    A row may start with ``dicpipe``; blank rows and rows starting with ``#`` are skipped;
    arguments are split as a POSIX shell splits them (quotes, no expansion).

    Raises
    ------
    ParameterError
        For a row that cannot be split, whose command is not one of ``commands``, or a
        file without any command line.
    """
    rows: list[CommandLine] = []
    text = Path(path).read_text(encoding="utf-8", errors="replace")
    for number, raw in enumerate(text.splitlines(), start=1):
        stripped = raw.strip()
        if not stripped or stripped.startswith("#"):
            continue
        try:
            args = shlex.split(stripped)
        except ValueError as exc:
            msg = f"{path}, line {number}: the command line cannot be split ({exc})."
            raise ParameterError(msg) from None
        if args and args[0] == "dicpipe":
            args = args[1:]
        if not args or args[0] not in commands:
            what = repr(args[0]) if args else "nothing"
            msg = (f"{path}, line {number}: {what} is not a dicpipe command to run in a batch "
                   f"(one of {', '.join(commands)}).")
            raise ParameterError(msg)
        rows.append(CommandLine(number, args))
    if not rows:
        msg = f"{path} holds no command line (one dicpipe command line per row; # starts a comment)."
        raise ParameterError(msg)
    return rows


def run_command_line(args: Sequence[str], cwd: str) -> tuple[int, str, str, float]:
    """Run ``dicpipe ARGS`` in a new process of this Python in ``cwd``: ``(status, stdout, stderr, seconds)``.

    A task of :func:`run_command_lines` (on a worker, whose files are those of the client).
    """
    started = time.perf_counter()
    outcome = subprocess.run([sys.executable, "-m", "dicpipe.cli.main", *args], cwd=cwd, capture_output=True,
                             text=True, check=False)
    return outcome.returncode, outcome.stdout, outcome.stderr, time.perf_counter() - started


def _last_line(text: str) -> str:
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    return lines[-1] if lines else ""


def run_command_lines(rows: Sequence[CommandLine], *, client=None, cwd: str | None = None,
                      on_result: Callable[[CommandResult], None] | None = None,
                      progress: Callable[[int, int], None] | None = None) -> list[CommandResult]:
    """Run command lines one after another, or as tasks on a Dask cluster.

    Parameters
    ----------
    rows : sequence of CommandLine
    client : distributed.Client, optional
        None: the rows run here in order. Otherwise one task per row, as many at once as
        the cluster has worker threads.
    cwd : str, optional
        The folder the command lines run in (default: this process's).
    on_result : callable, optional
        Called with each :class:`CommandResult`, in row order.
    progress : callable, optional
        ``progress(done, total)`` in rows finished.

    Returns
    -------
    list of CommandResult
        In row order.
    """
    cwd = os.getcwd() if cwd is None else cwd
    results: list[CommandResult] = []

    def finish(row: CommandLine, returncode: int, stdout: str, stderr: str, seconds: float) -> None:
        error = "" if returncode == 0 else (_last_line(stderr) or f"exit status {returncode}")
        result = CommandResult(row, returncode, stdout, error, seconds)
        results.append(result)
        if on_result is not None:
            on_result(result)

    if client is None:
        for done, row in enumerate(rows, start=1):
            finish(row, *run_command_line(row.args, cwd))
            if progress is not None:
                progress(done, len(rows))
        return results
    from distributed import as_completed

    futures = [client.submit(run_command_line, row.args, cwd, key=f"dicpipe-batch-{row.line}-{uuid.uuid4().hex}",
                             retries=1) for row in rows]
    position = {future.key: index for index, future in enumerate(futures)}
    arrived: dict[int, tuple] = {}
    next_index = 0
    for done, future in enumerate(as_completed(futures), start=1):
        try:
            arrived[position[future.key]] = future.result()
        except KeyboardInterrupt:
            raise
        except Exception as exc:  # the worker was lost too often
            arrived[position[future.key]] = (1, "", _task_error(exc), 0.0)
        if progress is not None:
            progress(done, len(rows))
        while next_index in arrived:
            finish(rows[next_index], *arrived.pop(next_index))
            next_index += 1
    return results
