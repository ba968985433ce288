"""Image sequences: one reference, many deformed images, three reference modes.

:func:`correlate_sequence` measures every image of a sequence and calls back with one
:class:`~dicpipe.fields.DisplacementField` per image, all of them on the grid of the
first reference image and relative to it (Lagrangian, docs/conventions.md):

- ``fixed``: each image against the reference;
- ``incremental``: each image against the previous one, the increments accumulated
  back to the first reference (:func:`accumulate`);
- ``every:N``: the reference is refreshed every N images; in between each image is
  measured against the current reference, and accumulated likewise.

Accumulation (updated-reference DIC, e.g. Pan et al. 2012; Zhou et al. 2015). Let
``u_prev`` be the total displacement of the material point ``X`` up to the current
reference image, and ``u_inc`` the displacement measured from the current reference
to the new image, on a grid of points of the current reference. Then

    ``u_total(X) = u_prev(X) + u_inc(X + u_prev(X))``  (likewise ``v``),

with ``u_inc`` interpolated bilinearly on its grid at the displaced position, and the
deformation gradients composed by the chain rule, ``F_total = F_inc(x) F_prev(X)``
with ``F = I + grad u``. A point whose displaced position falls outside the measured
area of the increment (or next to an invalid point of it) is invalid in the total.
Bilinear interpolation reproduces affine fields exactly, so two affine steps compose
to the exact product (tested).

Seeding: each image starts from the previous image's solution (``initial_field`` of
:func:`~dicpipe.correlate.pipeline.correlate_pair`): in fixed mode the previous total,
in the other modes the previous measurement against the same reference or, right after
a refresh, the previous increment; once two are known, first their constant-rate
extrapolation and, where that is rejected, the last solution itself. Each image is searched
first as a pair; only where that search fails (a motion beyond the search radius) do the
seeds replace the pair's global seed search, and a guess is used only where a cheap check
confirms it (the ZNCC of the new image sampled at the guessed warp, before any refinement).
When most guesses are rejected (another load case) the image is measured exactly as a pair,
so seeding never costs more than the search (``meta["work"]`` counts the points seeded,
searched and propagated; docs/failures.md). A background found in an image is reported once
per sequence.

References
----------
B. Pan, D. Wu, Y. Xia, "Incremental calculation for large deformation measurement using
reliability-guided digital image correlation", Optics and Lasers in Engineering 50 (2012)
586-592, doi:10.1016/j.optlaseng.2011.05.005.
Y. Zhou, C. Sun, J. Chen, "Adaptive subset offset for systematic error reduction in
incremental digital image correlation", Optics and Lasers in Engineering 55 (2014) 5-11,
doi:10.1016/j.optlaseng.2013.10.014.
"""

from __future__ import annotations

import math
import multiprocessing
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from typing import Callable, Sequence

import numpy as np

from dicpipe import threads
from dicpipe.errors import DicpipeError, ParameterError
from dicpipe.correlate.grid import background_warning
from dicpipe.correlate.pipeline import CorrelateOptions, check_image, correlate_pair
from dicpipe.correlate.sampling import field_params, grid_axes, sample_field
from dicpipe.fields import GRADIENT_NAMES, DisplacementField, Status

REFERENCE_MODES_HELP = "fixed, incremental or every:N"

# A frame loader returns the image as a 2-D array; it raises DicpipeError for a bad file.
FrameLoader = Callable[[], np.ndarray]


def parse_reference_mode(text: str) -> int | None:
    """The refresh interval of a ``--reference-mode``: None (fixed), 1 (incremental) or N.

    Raises
    ------
    ParameterError
        For anything but ``fixed``, ``incremental`` or ``every:N`` with N >= 1.
    """
    value = str(text).strip().lower()
    if value == "fixed":
        return None
    if value == "incremental":
        return 1
    if value.startswith("every:"):
        number = value[len("every:"):]
        if number.isdigit() and int(number) >= 1:
            return int(number)
    msg = f"--reference-mode must be {REFERENCE_MODES_HELP} (N a whole number >= 1), not {text!r}."
    raise ParameterError(msg)


def accumulate(previous: DisplacementField, increment: DisplacementField, *, reach: float | None = None
               ) -> DisplacementField:
    """Compose a total field with an increment measured from the displaced configuration.

    ``u_total(X) = u_prev(X) + u_inc(X + u_prev(X))`` (likewise ``v``), the increment
    interpolated bilinearly on its grid (:func:`sample_field`); gradients by the chain
    rule ``F_total = F_inc(x) F_prev(X)``, ``F = I + grad u``.

    Parameters
    ----------
    previous : DisplacementField
        Total displacement from the first reference to the current reference image, on
        the first reference's grid.
    increment : DisplacementField
        Displacement from the current reference image to the new image, on a grid of
        the current reference image.
    reach : float, optional
        Passed to :func:`sample_field`: where a cell of the increment has an invalid
        corner, a valid corner within ``reach`` px gives the value by its shape function.
        None: half the increment's subset (``meta["options"]["subset_size"]``), else 0.

    Returns
    -------
    DisplacementField
        On ``previous``'s grid. Invalid where ``previous`` is, and where the displaced
        position is outside the increment's grid or needs an increment node that was not
        measured (outside its mask or ROI, no texture): ``LEFT_IMAGE``; or needs an
        increment node that failed (that node's status). ``zncc`` and ``iterations`` are the
        increment's at the nearest node. Gradients are present only when both have them.

    Examples
    --------
    >>> import numpy as np
    >>> x, y = np.meshgrid(np.arange(0.0, 50, 10), np.arange(0.0, 50, 10))
    >>> def affine(f11, c):
    ...     g = {"dudx": np.full(x.shape, f11 - 1), "dudy": np.zeros(x.shape),
    ...          "dvdx": np.zeros(x.shape), "dvdy": np.zeros(x.shape)}
    ...     return DisplacementField(x=x, y=y, u=(f11 - 1) * x + c, v=np.zeros(x.shape),
    ...                              valid=np.ones(x.shape, bool), status=np.zeros(x.shape, np.int8),
    ...                              zncc=np.ones(x.shape), iterations=np.zeros(x.shape, np.int16),
    ...                              gradients=g)
    >>> total = accumulate(affine(1.1, 1.0), affine(0.5, 0.0))
    >>> round(float(total.u[0, 2]), 12), round(float(total.gradients["dudx"][0, 2]), 12)  # x' = 0.5 (1.1 X + 1)
    (-8.5, -0.45)
    """
    prev_params = field_params(previous).reshape(-1, 6)
    prev_ok = np.isfinite(prev_params[:, 0])
    px = np.asarray(previous.x, float).ravel()
    py = np.asarray(previous.y, float).ravel()
    sx = np.where(prev_ok, px + prev_params[:, 0], np.nan)
    sy = np.where(prev_ok, py + prev_params[:, 1], np.nan)
    if reach is None:
        subset_size = (increment.meta.get("options") or {}).get("subset_size")
        reach = float(subset_size // 2) if subset_size else 0.0
    inc, inc_ok, inc_status = sample_field(increment, sx, sy, reach=reach)
    ok = prev_ok & inc_ok
    status = np.asarray(previous.status, np.int8).ravel().copy()
    # an increment node that was never measured (outside its mask or ROI, no texture) means the
    # point left the measured area
    inc_status = np.where(np.isin(inc_status, (Status.OUTSIDE_MASK, Status.SUBSET_OUTSIDE_IMAGE,
                                               Status.NO_TEXTURE)), np.int8(Status.LEFT_IMAGE), inc_status)
    status[prev_ok] = inc_status[prev_ok]
    shape = previous.shape
    u = np.where(ok, prev_params[:, 0] + inc[:, 0], np.nan).reshape(shape)
    v = np.where(ok, prev_params[:, 1] + inc[:, 1], np.nan).reshape(shape)
    gradients = None
    if previous.gradients is not None and increment.gradients is not None:
        f_prev = np.eye(2) + prev_params[:, 2:].reshape(-1, 2, 2)
        f_inc = np.eye(2) + inc[:, 2:].reshape(-1, 2, 2)
        g_total = (f_inc @ f_prev - np.eye(2)).reshape(-1, 4)
        gradients = {name: np.where(ok, g_total[:, k], np.nan).reshape(shape)
                     for k, name in enumerate(GRADIENT_NAMES)}
    # nearest node of the increment for the diagnostics
    x0, dx, y0, dy = grid_axes(increment)
    n_rows, n_cols = increment.shape
    col = np.clip(np.rint((np.nan_to_num(sx) - x0) / dx), 0, n_cols - 1).astype(np.int64)
    row = np.clip(np.rint((np.nan_to_num(sy) - y0) / dy), 0, n_rows - 1).astype(np.int64)
    nearest = row * n_cols + col
    zncc = np.where(prev_ok, np.asarray(increment.zncc, float).ravel()[nearest], np.nan).reshape(shape)
    iterations = np.where(prev_ok, np.asarray(increment.iterations).ravel()[nearest], 0).astype(np.int16)
    return DisplacementField(x=np.asarray(previous.x, float), y=np.asarray(previous.y, float), u=u, v=v,
                             valid=ok.reshape(shape), status=status.reshape(shape), zncc=zncc,
                             iterations=iterations.reshape(shape), gradients=gradients,
                             meta=dict(increment.meta))


def extrapolate(older: DisplacementField, newer: DisplacementField) -> DisplacementField:
    """A guess for the next image: ``2 newer - older`` (constant rate), on the same grid.

    Where ``older`` is not valid, ``newer`` itself. Used as an initial field only (the
    normal strategy runs if it fails), so a wrong extrapolation costs time, not accuracy.
    """
    if older.shape != newer.shape or not np.array_equal(older.x, newer.x) or not np.array_equal(older.y, newer.y):
        return newer
    new, old = field_params(newer), field_params(older)
    both = np.isfinite(old[..., 0])
    params = np.where(both[..., None], 2.0 * new - old, new)
    gradients = {name: params[..., 2 + k] for k, name in enumerate(GRADIENT_NAMES)}
    return replace(newer, u=params[..., 0], v=params[..., 1], gradients=gradients, meta={})


def _displaced_roi(total: DisplacementField, image_shape: tuple[int, int], *, subset_size: int,
                   step: int) -> tuple[int, int, int, int] | None:
    """The ROI of the next increment: the box around the valid displaced points, with a margin."""
    valid = np.asarray(total.valid, bool)
    if not valid.any():
        return None
    xs = (total.x + total.u)[valid]
    ys = (total.y + total.v)[valid]
    half = subset_size // 2
    height, width = image_shape
    # A grid line through the first displaced point (its subset inside the box), so that
    # the outermost material points lie on or next to a node.
    layers = -(-half // step)

    def start(first: float) -> int:
        first = int(math.floor(first))
        origin = first - layers * step
        return origin if origin >= 0 else first % step

    x0, y0 = start(xs.min()), start(ys.min())
    x1 = min(int(math.ceil(xs.max())) + half + step + 1, width)
    y1 = min(int(math.ceil(ys.max())) + half + step + 1, height)
    if x1 - x0 < subset_size or y1 - y0 < subset_size:
        return None
    return (x0, y0, x1, y1)


def _material_mask(total: DisplacementField, image_shape: tuple[int, int], *, subset_size: int) -> np.ndarray:
    """Where the measured material of the first reference lies in the current reference.

    The union of the displaced grid cells whose four corners are valid (and of squares of
    one step around isolated valid points), widened by half a subset: the first reference's
    subsets reach that far beyond its outermost points.
    """
    import cv2  # OpenCV deferred: the CLI's --help and usage errors load no numerical library

    height, width = image_shape
    mask = np.zeros((height, width), np.uint8)
    valid = np.asarray(total.valid, bool)
    xs = np.asarray(total.x + np.nan_to_num(total.u), float)
    ys = np.asarray(total.y + np.nan_to_num(total.v), float)
    cell = valid[:-1, :-1] & valid[1:, :-1] & valid[1:, 1:] & valid[:-1, 1:]
    rows, cols = np.nonzero(cell)
    if rows.size:
        quads = np.stack([np.stack([xs[rows, cols], ys[rows, cols]], -1),
                          np.stack([xs[rows, cols + 1], ys[rows, cols + 1]], -1),
                          np.stack([xs[rows + 1, cols + 1], ys[rows + 1, cols + 1]], -1),
                          np.stack([xs[rows + 1, cols], ys[rows + 1, cols]], -1)], axis=1)
        cv2.fillPoly(mask, list(np.rint(quads).astype(np.int32)), 1)
    points_x = np.clip(np.rint(xs[valid]).astype(np.int64), 0, width - 1)
    points_y = np.clip(np.rint(ys[valid]).astype(np.int64), 0, height - 1)
    mask[points_y, points_x] = 1
    half = subset_size // 2
    kernel = np.ones((2 * half + 1, 2 * half + 1), np.uint8)
    return cv2.dilate(mask, kernel) != 0


@dataclass
class FrameResult:
    """The outcome for one image of a sequence.

    Attributes
    ----------
    index : int
        Position of the image in the sequence (0 = first deformed image).
    field : DisplacementField or None
        Total displacement relative to the first reference (None on error).
    error : str or None
        One sentence: why the image could not be measured.
    reference : int
        Index of the image used as its reference (-1: the first reference).
    seconds : float
        Wall time for the image (loading included).
    """

    index: int
    field: DisplacementField | None
    error: str | None
    reference: int
    seconds: float


def _load(loader: FrameLoader, shape: tuple[int, int]) -> np.ndarray:
    image = np.asarray(loader())
    if image.shape != tuple(shape):
        msg = (f"is {image.shape[1] if image.ndim > 1 else '?'} x {image.shape[0]} px but the reference "
               f"is {shape[1]} x {shape[0]} px; all images of a sequence must be the same size")
        raise ParameterError(msg)
    return image


def correlate_frame(reference: np.ndarray, image: np.ndarray, options, *, mask: np.ndarray | None = None,
                    initial_field=None, progress: Callable[[int, int], None] | None = None,
                    refiner: Callable | None = None) -> DisplacementField:
    """One image of a sequence against its reference: :func:`~dicpipe.correlate.pipeline.correlate_pair`.

    The image's own warnings are silenced (the sequence reports a background once). A plain
    function of arrays and options, so that a worker process (or a cluster) can run it.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return correlate_pair(reference, image, options, mask=mask, progress=progress, initial_field=initial_field,
                              refiner=refiner)


def _fixed_worker(reference: np.ndarray, loader: FrameLoader, options, mask) -> tuple:
    started = time.perf_counter()
    try:
        field = correlate_frame(reference, _load(loader, reference.shape), options, mask=mask)
        return field, None, time.perf_counter() - started
    except DicpipeError as exc:
        return None, str(exc).rstrip("."), time.perf_counter() - started


def _report_background(field: DisplacementField, index: int, reported: bool, stacklevel: int = 3) -> bool:
    """Warn about a flagged background once per sequence (the images' own warnings are silenced)."""
    info = field.meta.get("background") or {}
    if reported or not info.get("n_flagged"):
        return reported
    warnings.warn(f"Image {index}: {background_warning(info)}", stacklevel=stacklevel)
    return True


class _Progress:
    """``progress(done, total)`` over the images, each image's points a share of its step."""

    scale = 1000

    def __init__(self, progress: Callable[[int, int], None] | None, n_frames: int) -> None:
        self.progress, self.total = progress, n_frames * self.scale

    def frame(self, index: int) -> Callable[[int, int], None] | None:
        if self.progress is None:
            return None

        def report(done: int, total: int) -> None:
            fraction = done / total if total else 1.0
            self.progress(index * self.scale + int(round(fraction * (self.scale - 1))), self.total)

        return report

    def frame_done(self, index: int) -> None:
        if self.progress is not None:
            self.progress((index + 1) * self.scale, self.total)


def _check_sequence(frames, jobs) -> None:
    if isinstance(jobs, bool) or not isinstance(jobs, (int, np.integer)) or jobs < 1:
        msg = f"--jobs must be a whole number >= 1, not {jobs!r}."
        raise ParameterError(msg)
    if len(frames) == 0:
        msg = "The sequence has no deformed image."
        raise ParameterError(msg)


def _fixed_in_processes(reference: np.ndarray, frames: Sequence[FrameLoader], options, mask, jobs: int,
                        completed: dict, emit: Callable[[FrameResult], None], progress: _Progress) -> None:
    """Fixed mode in ``jobs`` worker processes: the images are independent."""
    # spawn, not fork: a forked child of a process whose OpenCV / BLAS threads hold locks
    # can deadlock (seen here with the fork start method)
    context = multiprocessing.get_context("spawn")
    background_reported = False
    # each worker gets its share of the thread budget before it loads NumPy (dicpipe.threads)
    with ProcessPoolExecutor(max_workers=int(jobs), initializer=threads.set_thread_budget,
                             initargs=(threads.worker_threads(int(jobs)),), mp_context=context) as pool:
        futures = {index: pool.submit(_fixed_worker, reference, loader, options, mask)
                   for index, loader in enumerate(frames) if index not in completed}
        for index in range(len(frames)):
            if index in completed:
                emit(FrameResult(index=index, field=completed[index], error=None, reference=-1, seconds=0.0),
                     callback=False)
                continue
            field, error, seconds = futures[index].result()
            if field is not None:
                field.meta["sequence"] = {"index": index, "reference_mode": "fixed", "reference": -1,
                                          "seeded_from_previous": False, "seed_used": False}
                background_reported = _report_background(field, index, background_reported, stacklevel=4)
            emit(FrameResult(index=index, field=field, error=error, reference=-1, seconds=seconds))
            progress.frame_done(index)


class _References:
    """The current reference of a sequence and the solutions that seed its next image."""

    def __init__(self, reference: np.ndarray, refresh: int | None) -> None:
        self.image = reference          # the current reference image
        self.index = -1                 # its index (-1: the first reference)
        self.total: DisplacementField | None = None   # its total field (None for the first reference)
        self.mask: np.ndarray | None = None           # where the measured material lies in it
        self.refresh = refresh
        self.since_refresh = 0
        self.last_relative: DisplacementField | None = None   # previous measurement against the current reference
        self.last_increment: DisplacementField | None = None  # previous measurement, any reference
        self.last_total: DisplacementField | None = None
        self.before_last: DisplacementField | None = None     # the one before it, against the same reference

    def keep_completed(self, field: DisplacementField) -> None:
        """An image measured in an earlier run: it seeds the next image as it did then."""
        self.before_last = self.last_relative
        self.last_total = self.last_increment = self.last_relative = field

    def frame_inputs(self, options, mask, shape: tuple[int, int]):
        """The options, mask and initial guess of the next image against the current reference."""
        if self.total is None:
            guess = self.last_total if self.refresh is None else self.last_relative
            if guess is not None and self.before_last is not None:
                # the constant-rate guess first, the last solution where it is rejected
                extrapolated = extrapolate(self.before_last, guess)
                guess = guess if extrapolated is guess else [extrapolated, guess]
            return options, mask, guess
        roi = _displaced_roi(self.total, shape, subset_size=options.subset_size, step=options.step)
        if roi is None:
            msg = "no valid point of the reference grid is left to follow"
            raise ParameterError(msg)
        guess = self.last_relative if self.last_relative is not None else (
            self.last_increment if self.refresh == 1 else None)
        return replace(options, roi=roi, seed_point=None), self.mask, guess

    def advance(self, image: np.ndarray, index: int, field: DisplacementField, relative: DisplacementField,
                subset_size: int) -> None:
        """After image ``index``: remember its solution; refresh the reference when due."""
        self.before_last = self.last_relative if self.total is None and self.last_relative is not None else None
        self.last_total = field
        self.last_increment = self.last_relative = relative
        self.since_refresh += 1
        if self.refresh is not None and self.since_refresh >= self.refresh:
            self.image = check_image("deformed", image)
            self.index = index
            self.total = field
            self.mask = _material_mask(field, image.shape, subset_size=subset_size)
            self.since_refresh = 0
            self.last_relative = None


def _accumulated_meta(field: DisplacementField, relative: DisplacementField, first: DisplacementField) -> None:
    """The meta of a total field accumulated from an increment: counts and grid of the first reference."""
    meta = field.meta
    meta["n_valid"] = int(np.count_nonzero(field.valid))
    meta["status_counts"] = {Status(code).name: int(np.count_nonzero(field.status == code)) for code in Status}
    meta["mean_iterations"] = float(np.mean(field.iterations[field.valid])) if field.valid.any() else 0.0
    meta["accumulation"] = {"method": "bilinear", "increment_roi": list(relative.meta["roi"]),
                            "increment_grid_shape": relative.meta["grid_shape"],
                            "increment_n_measurable": relative.meta["n_measurable"],
                            "increment_n_valid": relative.meta["n_valid"],
                            "increment_initial_guess_strategy": relative.meta["initial_guess_strategy"]}
    # the counts and the grid are the first reference's
    meta["n_points"] = int(field.valid.size)
    meta["n_measurable"] = int(first.meta["n_measurable"])
    meta["grid_shape"] = [int(n) for n in field.shape]
    meta["roi"] = list(first.meta.get("roi", meta["roi"]))
    # the options as given (each increment's own ROI is under "accumulation")
    meta["options"] = dict(first.meta.get("options", meta["options"]))
    meta["mask"] = bool(first.meta.get("mask", False))
    meta["accumulation"]["increment_material_mask"] = True


def _measure(references: _References, image: np.ndarray, index: int, options, mask, progress: _Progress,
             refiner: Callable | None = None):
    """Image ``index`` against the current reference: ``(total field, relative field, guess)``."""
    frame_options, frame_mask, guess = references.frame_inputs(options, mask, image.shape)
    relative = correlate_frame(references.image, image, frame_options, mask=frame_mask, initial_field=guess,
                               progress=progress.frame(index), refiner=refiner)
    field = relative if references.total is None else accumulate(references.total, relative)
    return field, relative, guess


def correlate_sequence(reference: np.ndarray, frames: Sequence[FrameLoader], options=None, *,
                       reference_mode: str = "fixed", mask: np.ndarray | None = None, jobs: int = 1,
                       on_result: Callable[[FrameResult], None] | None = None,
                       progress: Callable[[int, int], None] | None = None,
                       completed: dict[int, DisplacementField] | None = None,
                       refiner: Callable | None = None) -> list[FrameResult]:
    """Measure a sequence of images against a reference (fixed, incremental or every:N).

    Parameters
    ----------
    reference : ndarray, shape (H, W)
        The first reference image.
    frames : sequence of callables
        ``frames[k]()`` returns image k (a 2-D array); it may raise
        :class:`~dicpipe.errors.DicpipeError` (an unreadable file), which is reported in
        that image's :class:`FrameResult` and the sequence goes on.
    options : CorrelateOptions, optional
        As for :func:`~dicpipe.correlate.pipeline.correlate_pair`. Its ROI and ``mask``
        apply to the first reference; later references (incremental, every:N) are
        measured in the box around the displaced points of the first reference's grid.
    reference_mode : str
        ``fixed``, ``incremental`` or ``every:N``.
    mask : ndarray, optional
        Mask of the first reference image.
    jobs : int
        Worker processes (fixed mode only; each gets ``max(1, N // jobs)`` of the thread
        budget N in force, :func:`dicpipe.threads.worker_threads`). In
        the other modes the images depend on each other and run one after another (a
        warning says so). With ``jobs > 1`` the images are independent, so none is seeded
        by its predecessor.
    on_result : callable, optional
        Called with each :class:`FrameResult` as soon as it is known (to write it).
    progress : callable, optional
        ``progress(done, total)`` over images and points.
    completed : dict, optional
        Fixed mode: ``{index: field}`` of images measured before (``--resume``). They are not
        measured again, nor passed to ``on_result``, but seed their successors exactly as
        in the run that measured them, so a resumed sequence gives the same fields as one
        that was never interrupted.
    refiner : callable, optional
        Passed to :func:`~dicpipe.correlate.pipeline.correlate_pair` for the images measured
        one after another (each image's points in chunks on a cluster, :mod:`dicpipe.cluster`).

    Returns
    -------
    list of FrameResult
        In the order of ``frames``.
    """
    options = CorrelateOptions() if options is None else options
    refresh = parse_reference_mode(reference_mode)
    _check_sequence(frames, jobs)
    reference = check_image("reference", reference)
    completed = dict(completed or {})
    if completed and refresh is not None:
        msg = (f"Completed images can be kept only in fixed mode; in {reference_mode} mode each image depends "
               f"on the one before.")
        raise ParameterError(msg)
    results: list[FrameResult] = []
    tracker = _Progress(progress, len(frames))

    def emit(result: FrameResult, callback: bool = True) -> None:
        results.append(result)
        if on_result is not None and callback:
            on_result(result)

    if refresh is None and jobs > 1 and len(frames) > 1:
        _fixed_in_processes(reference, frames, options, mask, jobs, completed, emit, tracker)
        return results
    if jobs > 1 and refresh is not None:
        warnings.warn(f"--jobs {jobs} is ignored in {reference_mode} mode: each image depends on the "
                      f"previous one, so the images are measured one after another.", stacklevel=2)
    references = _References(reference, refresh)
    background_reported = False
    for index, loader in enumerate(frames):
        if index in completed:  # kept from an earlier run: it seeds the next image as it did then
            emit(FrameResult(index=index, field=completed[index], error=None, reference=-1, seconds=0.0),
                 callback=False)
            references.keep_completed(completed[index])
            tracker.frame_done(index)
            continue
        started = time.perf_counter()
        try:
            image = _load(loader, reference.shape)
            field, relative, guess = _measure(references, image, index, options, mask, tracker, refiner)
        except DicpipeError as exc:
            emit(FrameResult(index=index, field=None, error=str(exc).rstrip("."), reference=references.index,
                             seconds=time.perf_counter() - started))
            continue
        finally:
            tracker.frame_done(index)
        if references.total is not None:
            _accumulated_meta(field, relative, references.total)
        field.meta["sequence"] = {"index": index, "reference_mode": reference_mode,
                                  "reference": references.index, "seeded_from_previous": guess is not None,
                                  "seed_used": bool((relative.meta.get("initial_field") or {}).get("used"))}
        background_reported = _report_background(relative, index, background_reported)
        emit(FrameResult(index=index, field=field, error=None, reference=references.index,
                         seconds=time.perf_counter() - started))
        references.advance(image, index, field, relative, options.subset_size)
    return results
