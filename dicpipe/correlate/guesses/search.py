"""Initial guesses from an integer ZNCC search around one uniform displacement (Basic DIC).

:func:`start` searches the candidates within ``search_radius`` of a uniform guess (zero
for a pair; the seed's displacement after a seeded start) and keeps the result unless the
search fails (peak on the window's edge or ZNCC below the threshold) at more than
``fallback_fraction`` of the points whose whole window lies in the image: then the motion
is larger than the window and the caller falls back to another strategy. Extended DIC
searches every ``search_stride``-th point in x and y, refines those, and refines every
candidate within ``stride`` grid steps from the nearest refined one's warp.

References
----------
D. J. Chen et al., Applied Optics 32 (1993) 1839, doi:10.1364/AO.32.001839 (Basic DIC).
"""

from __future__ import annotations

import time

import numpy as np

from dicpipe.correlate.guesses.state import GuessState
from dicpipe.correlate.nearest import nearest_marked
from dicpipe.correlate.seeds import propagated_guess
from dicpipe.correlate.zncc import basic_dic
from dicpipe.fields import Status

# Extended DIC searches every 5th point in x and y for its initial guesses; the others start from a
# refined searched point's warp, which holds over that distance (benchmarks/bench_carried_start.py --strides).
DEFAULT_EXTENDED_SEARCH_STRIDE = 5
# Fewer sparse points than this: the search runs at every point.
MIN_SPARSE_POINTS = 50


def sparse_sample(index: np.ndarray, n_cols: int, stride: int) -> np.ndarray:
    """True at the flat grid indices ``index`` on every ``stride``-th row and column (the middle one)."""
    rows, cols = np.divmod(index, n_cols)
    return (rows % stride == stride // 2) & (cols % stride == stride // 2)


def search_stride(state: GuessState) -> tuple[int, np.ndarray]:
    """The stride of the search and which candidates it searches."""
    pool = state.candidate_index
    stride = 1 if not state.extended else (state.options.search_stride or DEFAULT_EXTENDED_SEARCH_STRIDE)
    sparse = sparse_sample(pool, state.grid.shape[1], stride)
    if stride > 1 and np.count_nonzero(sparse) < MIN_SPARSE_POINTS:
        stride, sparse = 1, np.ones(pool.size, bool)
    return stride, sparse


def failed_fraction(state: GuessState, searched: np.ndarray, status: np.ndarray, shift_x: int, shift_y: int) -> float:
    """The fraction of failed searches among those whose whole window lies inside the image.

    Near the border, material that left the image fails the search anyway: that is no
    evidence of a too small window (all points count when no window lies inside).
    """
    failed = np.isin(status, (Status.PEAK_ON_SEARCH_EDGE, Status.LOW_CORRELATION))
    height, width = state.reference.shape
    border = state.border
    reach = state.grid.half + state.options.search_radius
    cx, cy = state.flat_x[searched] + shift_x, state.flat_y[searched] + shift_y
    window_inside = ((cx - reach >= border) & (cx + reach < width - border)
                     & (cy - reach >= border) & (cy + reach < height - border))
    judged = failed[window_inside] if window_inside.any() else failed
    return float(np.mean(judged))


def refine_from_nearest(state: GuessState, searched: np.ndarray, stride: int) -> None:
    """Extended DIC: refine the searched points, then every candidate within ``stride`` grid steps of one.

    The searched points start from their integer search's displacement (gradients zero).
    The others start from the nearest refined searched point's warp, carried to them with
    its gradients (:func:`~dicpipe.correlate.seeds.propagated_guess`, as in reliability-guided
    propagation, Pan 2009): a start within a small fraction of a pixel, which needs fewer
    iterations than the search's (docs/performance.md). A point that fails from it, or that
    has no refined searched point within ``stride`` steps, starts from the nearest searched
    point's search displacement instead.
    """
    found = searched[state.flat_status[searched] == Status.OK]
    if stride == 1 or not found.size:
        _refine_from_search(state, found, found, state.flat_params[found, :2], state.progress.stage(1))
        return
    search_uv = state.flat_params[found, :2].copy()
    near_found = _nearest(state, found, stride)
    targets = np.flatnonzero(state.candidates.ravel() & (near_found >= 0))
    targets = targets[near_found[targets] != targets]  # the searched points are refined first
    share = found.size / (found.size + targets.size)
    _refine_from_search(state, found, found, search_uv, state.progress.stage(1, 0.0, share))
    refined = found[state.flat_status[found] == Status.OK]
    near_refined = _nearest(state, refined, stride)[targets]
    carried = near_refined >= 0
    if np.any(carried):
        index = targets[carried]
        initial = propagated_guess(state.flat_params, state.flat_x, state.flat_y, index, near_refined[carried])
        state.store(index, state.solve(index, initial, state.progress.stage(1, share, 1.0)))
    retry = targets[~carried | (state.flat_status[targets] != Status.OK)]
    if retry.size:
        slot = np.searchsorted(found, near_found[retry])
        _refine_from_search(state, retry, found[slot], search_uv[slot], None)


def _nearest(state: GuessState, index: np.ndarray, stride: int) -> np.ndarray:
    """Per flat grid index, the nearest of the points ``index`` within ``stride`` steps (-1: none)."""
    marked = np.zeros(state.grid.shape, bool)
    marked.ravel()[index] = True
    return nearest_marked(marked, stride).ravel()


def _refine_from_search(state: GuessState, targets: np.ndarray, sources: np.ndarray, source_uv: np.ndarray,
                        report) -> None:
    """Refine ``targets`` from the search displacement ``source_uv`` of their ``sources`` (gradients zero)."""
    if targets.size:
        initial = np.zeros((targets.size, state.n_params))
        initial[:, :2] = source_uv
        state.store(targets, state.solve(targets, initial, report))


def start(state: GuessState, shift_x: int = 0, shift_y: int = 0, *, force: bool) -> bool:
    """Integer search around ``(shift_x, shift_y)``; keep it (and refine) unless it failed.

    Returns True when the search is kept (always with ``force``). The arrays are written
    only then; ``state.info["search"]`` records every search (method, stride, failed
    fraction, centre).
    """
    tick = time.perf_counter()
    options = state.options
    pool = state.candidate_index
    stride, sparse = search_stride(state)
    searched = pool[sparse]
    state.work["points_searched"] += int(searched.size)
    border = state.border
    height, width = state.reference.shape
    basic = basic_dic(state.reference[border:height - border, border:width - border],
                      state.deformed[border:height - border, border:width - border],
                      state.flat_x[searched] - border, state.flat_y[searched] - border,
                      subset_size=options.subset_size, search_radius=options.search_radius,
                      zncc_threshold=options.zncc_threshold, guess_x=np.full(searched.size, shift_x, np.int64),
                      guess_y=np.full(searched.size, shift_y, np.int64), method=options.search_method,
                      progress=state.progress.stage(0))
    state.timings["basic_search"] += time.perf_counter() - tick
    fraction = failed_fraction(state, searched, basic.status, shift_x, shift_y)
    info = state.info["search"]
    info["method"] = basic.method
    info["stride"] = stride
    info["failed_fraction"].append(fraction)
    info["centre"].append([int(shift_x), int(shift_y)])
    if not force and fraction > options.fallback_fraction:
        return False
    state.unsolve_candidates()
    state.flat_status[searched] = basic.status
    state.flat_zncc[searched] = basic.zncc
    state.flat_params[searched, 0] = basic.u
    state.flat_params[searched, 1] = basic.v
    if state.n_params > 2:
        state.flat_params[searched, 2:] = 0.0
    if state.extended:
        tick = time.perf_counter()
        refine_from_nearest(state, searched, stride)
        state.timings["refinement"] += time.perf_counter() - tick
    return True
