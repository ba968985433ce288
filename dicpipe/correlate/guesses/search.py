"""Initial guesses from an integer ZNCC search around one uniform displacement (Basic DIC).

:func:`start` searches the candidates within ``search_radius`` of a uniform guess (zero
for a pair; the seed's displacement after a seeded start) and keeps the result unless the
search fails (peak on the window's edge or ZNCC below the threshold) at more than
``fallback_fraction`` of the points whose whole window lies in the image: then the motion
is larger than the window and the caller falls back to another strategy. Extended DIC
searches every ``search_stride``-th point in x and y and refines every candidate within
``stride`` grid steps from the nearest searched one.

References
----------
D. J. Chen et al., Applied Optics 32 (1993) 1839, doi:10.1364/AO.32.001839 (Basic DIC).
"""

from __future__ import annotations

import time

import numpy as np

from dicpipe.correlate.guesses.state import GuessState
from dicpipe.correlate.nearest import nearest_marked
from dicpipe.correlate.zncc import basic_dic
from dicpipe.fields import Status

# Extended DIC searches every 3rd point in x and y for its initial guesses (benchmarks/bench_correlate.py).
DEFAULT_EXTENDED_SEARCH_STRIDE = 3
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
    """Extended DIC: refine every candidate within ``stride`` grid steps of a searched point.

    Each starts from the nearest searched point's displacement (gradients zero).
    """
    found = searched[state.flat_status[searched] == Status.OK]
    if stride == 1:
        targets = sources = found
    elif found.size:
        found_grid = np.zeros(state.grid.shape, bool)
        found_grid.ravel()[found] = True
        nearest = nearest_marked(found_grid, stride)
        targets = np.flatnonzero((state.candidates & (nearest >= 0)).ravel())
        sources = nearest.ravel()[targets]
    else:
        targets = sources = np.zeros(0, np.int64)
    if targets.size:
        initial = np.zeros((targets.size, state.n_params))
        initial[:, :2] = state.flat_params[sources, :2]
        state.store(targets, state.solve(targets, initial, state.progress.stage(1)))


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
