"""Initial guesses: a global seed search and reliability-guided propagation.

When the displacement is larger than the search radius, a per-point search around
zero finds nothing. Then one well-textured *seed* point is searched over the whole
deformed image (one ``cv2.matchTemplate`` call, with a window wider than the subset so
that the peak is unique; :func:`global_seed` reports the next-best place's ZNCC), and
the solution grows outwards from it: each newly reached point starts from its most reliable solved neighbour (the one
with the highest ZNCC), its displacement carried over with the neighbour's gradients,
``u = u_nb + dudx (x - x_nb) + dudy (y - y_nb)`` (likewise ``v``). This is the
reliability-guided DIC of Pan (2009), run in *waves*: all points of the current
frontier (unsolved points next to a solved one, 4-neighbours on the grid) are solved in
one vectorised call, then the next frontier is formed. Points that are never reached
keep the status ``NO_INITIAL_GUESS``; a point that failed is retried once, from another
solved neighbour, when the front has stopped. (The seeded strategy confirms each seed by
the points grown from it and seeds again among unreached points:
:mod:`dicpipe.correlate.guesses.seeded`.)

References
----------
B. Pan, "Reliability-guided digital image correlation for image deformation measurement",
Applied Optics 48 (2009) 1535-1542, doi:10.1364/AO.48.001535.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from dicpipe.correlate.zncc import fit_peak
from dicpipe.fields import Status

# solve(flat_indices, initial (K, P)) -> (params (K, P), zncc (K,), status (K,), iterations (K,))
Solver = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]

# A whole-image peak counts as a match only when it exceeds every other place of the deformed
# image by this much (the seeds of dicpipe.correlate.guesses.seeded, the background probes of
# dicpipe.correlate.grid.find_background).
SEED_MIN_PEAK_GAP = 0.1

# 4-neighbours on the grid: (row offset, column offset).
_NEIGHBOURS = ((-1, 0), (1, 0), (0, -1), (0, 1))


@dataclass(frozen=True)
class SeedResult:
    """Displacement of one point from a search over the whole deformed image."""

    index: int
    u: float
    v: float
    zncc: float
    ok: bool
    second_zncc: float = float("nan")
    window_size: int = 0


def choose_seed_candidates(x: np.ndarray, y: np.ndarray, candidates: np.ndarray, texture: np.ndarray,
                           *, roi: tuple[int, int, int, int], seed_point: tuple[float, float] | None = None,
                           count: int = 5) -> list[int]:
    """Flat indices of up to ``count`` seed points, in order of preference.

    With ``seed_point``, the measurable grid points nearest to it come first. Otherwise
    the well-textured points (subset grey-level standard deviation in the upper quartile
    of the measurable points) nearest to the ROI's centre.

    Parameters
    ----------
    x, y : ndarray, any shape
        Grid point positions.
    candidates : ndarray of bool
        Points that may be measured.
    texture : ndarray of float
        Subset grey-level standard deviation at each point (NaN where unknown).
    roi : tuple of int
        ``(x0, y0, x1, y1)``.
    seed_point : tuple of float, optional
        ``(x, y)`` of a user-chosen seed.
    count : int
        How many candidates to return.
    """
    flat_candidates = np.flatnonzero(np.asarray(candidates).ravel())
    if flat_candidates.size == 0:
        return []
    px = np.asarray(x, dtype=float).ravel()[flat_candidates]
    py = np.asarray(y, dtype=float).ravel()[flat_candidates]
    if seed_point is not None:
        cx, cy = float(seed_point[0]), float(seed_point[1])
        pool = np.arange(flat_candidates.size)
    else:
        x0, y0, x1, y1 = roi
        cx, cy = (x0 + x1 - 1) / 2.0, (y0 + y1 - 1) / 2.0
        values = np.asarray(texture, dtype=float).ravel()[flat_candidates]
        threshold = np.nanpercentile(values, 75) if np.isfinite(values).any() else -np.inf
        pool = np.flatnonzero(values >= threshold)
        if pool.size == 0:
            pool = np.arange(flat_candidates.size)
    distance = (px[pool] - cx) ** 2 + (py[pool] - cy) ** 2
    order = pool[np.argsort(distance, kind="stable")]
    return [int(flat_candidates[i]) for i in order[:count]]


def global_seed(reference: np.ndarray, deformed: np.ndarray, x: int, y: int, *, subset_size: int,
                index: int = -1, window_size: int | None = None) -> SeedResult:
    """Search one reference window over the whole deformed image (``TM_CCOEFF_NORMED``).

    The window is centred on the seed point and is ``window_size`` px wide (at least the
    subset; shrunk to the largest odd side that fits in the reference image). A window
    larger than the subset makes the whole-image peak unique: on the paper's 2000 px
    binary speckle images a 21 px subset matches 93 places of its own image at ZNCC
    > 0.99, a 63 px window only its own place (second peak 0.65;
    ``benchmarks/bench_correlate.py --section seeded``). The cost of one call is the
    same for any window size (OpenCV correlates in the Fourier domain).

    The integer peak is refined by the quadratic 3 x 3 fit of Basic DIC
    (:func:`dicpipe.correlate.zncc.fit_peak`); a peak on the image border is kept at
    integer precision. ``second_zncc`` is the highest score outside a box of the
    window's half side around the peak: a small gap to ``zncc`` flags an ambiguous seed.

    Parameters
    ----------
    reference, deformed : ndarray of float32, shape (H, W)
    x, y : int
        The seed point; its subset must lie inside the reference image.
    subset_size : int
        Odd subset side (px).
    index : int
        The point's flat index on the grid, carried into the result.
    window_size : int, optional
        Side of the searched window (px); None: the subset.

    Returns
    -------
    SeedResult
        ``u, v`` (px), the peak ZNCC, the second peak's ZNCC, the window side used, and
        ``ok`` (False if nothing could be evaluated).
    """
    import cv2  # OpenCV deferred: the CLI's --help and usage errors load no numerical library

    height, width = reference.shape
    wanted = max(int(subset_size), int(window_size or subset_size))
    fits = 2 * min(x, y, width - 1 - x, height - 1 - y) + 1
    side = max(int(subset_size), min(wanted, fits))
    half = side // 2
    template = np.ascontiguousarray(reference[y - half:y + half + 1, x - half:x + half + 1], dtype=np.float32)
    scores = cv2.matchTemplate(np.ascontiguousarray(deformed, dtype=np.float32), template,
                               cv2.TM_CCOEFF_NORMED)
    scores = np.where(np.isfinite(scores), scores, -np.inf)
    peak_row, peak_col = np.unravel_index(int(np.argmax(scores)), scores.shape)
    peak = float(scores[peak_row, peak_col])
    if not np.isfinite(peak):
        return SeedResult(index=index, u=float("nan"), v=float("nan"), zncc=float("nan"), ok=False,
                          window_size=side)
    u = float(peak_col + half - x)
    v = float(peak_row + half - y)
    if 0 < peak_row < scores.shape[0] - 1 and 0 < peak_col < scores.shape[1] - 1:
        offset_x, offset_y, ok = fit_peak(scores[None, peak_row - 1:peak_row + 2, peak_col - 1:peak_col + 2])
        if ok[0]:
            u += float(offset_x[0])
            v += float(offset_y[0])
    exclude = max(half, 2)
    scores[max(peak_row - exclude, 0):peak_row + exclude + 1, max(peak_col - exclude, 0):peak_col + exclude + 1] = -np.inf
    second = float(np.max(scores)) if np.isfinite(np.max(scores)) else float("nan")
    return SeedResult(index=index, u=u, v=v, zncc=peak, ok=True, second_zncc=second, window_size=side)


def propagated_guess(params: np.ndarray, x: np.ndarray, y: np.ndarray, target: np.ndarray,
                      source: np.ndarray) -> np.ndarray:
    """Initial parameters at ``target`` points carried over from ``source`` neighbours."""
    initial = params[source].copy()
    if initial.shape[1] >= 6:
        dx = (x[target] - x[source]).astype(np.float64)
        dy = (y[target] - y[source]).astype(np.float64)
        # [u, v, dudx, dudy, dvdx, dvdy]
        initial[:, 0] += initial[:, 2] * dx + initial[:, 3] * dy
        initial[:, 1] += initial[:, 4] * dx + initial[:, 5] * dy
    return initial


def _has_other_solved_neighbour(solved: np.ndarray, last_source: np.ndarray) -> np.ndarray:
    """True where a solved 4-neighbour exists other than the point's ``last_source`` (flat index)."""
    n_rows, n_cols = solved.shape
    index = np.arange(solved.size).reshape(solved.shape)
    padded_solved = np.pad(solved, 1, constant_values=False)
    padded_index = np.pad(index, 1, constant_values=-1)
    found = np.zeros(solved.shape, bool)
    for dr, dc in _NEIGHBOURS:
        neighbour_solved = padded_solved[1 + dr:1 + dr + n_rows, 1 + dc:1 + dc + n_cols]
        neighbour_index = padded_index[1 + dr:1 + dr + n_rows, 1 + dc:1 + dc + n_cols]
        found |= neighbour_solved & (neighbour_index != last_source)
    return found


def _frontier_sources(solved: np.ndarray, open_points: np.ndarray, zncc: np.ndarray, *, layers: int,
                      failed_from: np.ndarray, neighbour_index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The next wave: for each open point near the solved ones, its source point and ring.

    Layer 1: unsolved candidates next to a solved point take its parameters (the solved
    neighbour of highest ZNCC), except from the neighbour ``failed_from`` they already failed
    from once. Layers 2..``layers``: the next ring takes the source of its best
    already-assigned neighbour, extrapolated with the source's gradients.

    Returns ``source_of`` (flat index of the source, -1 where none; the point itself where
    solved) and ``layer_of`` (the ring, 0 outside the wave), grid-shaped.
    """
    n_rows, n_cols = solved.shape
    neighbour_offsets = np.array(_NEIGHBOURS)
    source_of = np.where(solved, np.arange(solved.size).reshape(solved.shape), -1)
    source_quality = np.where(solved, np.nan_to_num(zncc, nan=-1.0), -np.inf)
    layer_of = np.zeros(solved.shape, np.int16)
    for layer in range(1, layers + 1):
        padded = np.pad(source_quality, 1, constant_values=-np.inf)
        neighbour_quality = np.stack([padded[1 + dr:1 + dr + n_rows, 1 + dc:1 + dc + n_cols]
                                      for dr, dc in _NEIGHBOURS])
        if layer == 1:
            # a retried point is not solved again from the neighbour it failed from
            neighbour_quality[(neighbour_index == failed_from[None]) & (failed_from[None] >= 0)] = -np.inf
        best = np.argmax(neighbour_quality, axis=0)
        best_quality = np.take_along_axis(neighbour_quality, best[None], axis=0)[0]
        new = open_points & (source_of < 0) & (best_quality > -np.inf)
        if not new.any():
            break
        rows, cols = np.nonzero(new)
        offsets = neighbour_offsets[best[rows, cols]]
        source_of[rows, cols] = source_of[rows + offsets[:, 0], cols + offsets[:, 1]]
        source_quality[rows, cols] = best_quality[rows, cols]
        layer_of[rows, cols] = layer
    return source_of, layer_of


def propagate(x: np.ndarray, y: np.ndarray, *, candidates: np.ndarray, solved: np.ndarray,
              attempted: np.ndarray, params: np.ndarray, zncc: np.ndarray, status: np.ndarray,
              iterations: np.ndarray, solve: Solver, layers: int = 1,
              progress: Callable[[int, int], None] | None = None) -> int:
    """Grow a solution from its solved points to their neighbours, in waves (Pan 2009).

    Arrays are updated in place. A candidate point is solved from the solved 4-neighbour
    with the highest ZNCC when it first joins the frontier; it becomes a source for its
    own neighbours only if its status is OK. A point that fails is attempted at most once
    more: when the front has stopped and a solved neighbour other than its source exists.

    Parameters
    ----------
    x, y : ndarray of int, shape (n_rows, n_cols)
        Grid positions.
    candidates : ndarray of bool, shape (n_rows, n_cols)
        Points that may be measured.
    solved : ndarray of bool
        Points solved already (sources of the first wave); updated.
    attempted : ndarray of bool
        Points that must not be (re)attempted; updated.
    params : ndarray of float64, shape (n_rows, n_cols, P)
        ``[u, v]`` or ``[u, v, dudx, dudy, dvdx, dvdy, ...]``; updated.
    zncc, status, iterations : ndarray, shape (n_rows, n_cols)
        Updated for every attempted point.
    solve : callable
        ``solve(flat_indices, initial) -> (params, zncc, status, iterations)``.
    layers : int
        Rings of points solved per wave: 1 is Pan's neighbour-by-neighbour growth; more
        layers carry the guess over several grid steps (with the source's gradients) and
        need fewer, larger solver calls. A point that fails with a guess carried over more
        than one step may be tried once more from a closer solved neighbour.
    progress : callable, optional
        ``progress(done, total)``: points attempted out of the candidates.

    Returns
    -------
    int
        The number of waves run.
    """
    n_rows, n_cols = x.shape
    flat_x, flat_y = x.ravel(), y.ravel()
    flat_params = params.reshape(n_rows * n_cols, -1)
    total = int(np.count_nonzero(candidates))
    waves = 0
    tries = np.zeros(x.shape, np.int8)
    last_source = np.full(x.size, -1, np.int64)
    padded_index = np.pad(np.arange(x.size).reshape(x.shape), 1, constant_values=-1)
    neighbour_index = np.stack([padded_index[1 + dr:1 + dr + n_rows, 1 + dc:1 + dc + n_cols]
                                for dr, dc in _NEIGHBOURS])
    while True:
        source_of, layer_of = _frontier_sources(solved, candidates & ~attempted, zncc, layers=layers,
                                                failed_from=np.where(tries == 1, last_source.reshape(x.shape), -1),
                                                neighbour_index=neighbour_index)
        frontier = layer_of > 0
        if not frontier.any():
            # The front has stopped: a point that failed once is retried from a solved
            # 4-neighbour other than the one it was solved from (reached later, e.g. from
            # another side or another seed); a second failure is final.
            retry = candidates & attempted & ~solved & (tries == 1) & _has_other_solved_neighbour(
                solved, last_source.reshape(x.shape))
            if not retry.any():
                break
            attempted[retry] = False
            continue
        target = np.flatnonzero(frontier.ravel())
        source = source_of.ravel()[target]
        last_source[target] = source
        initial = propagated_guess(flat_params, flat_x, flat_y, target, source)
        new_params, new_zncc, new_status, new_iterations = solve(target, initial)
        ok = np.asarray(new_status) == Status.OK
        flat_params[target] = new_params
        zncc.ravel()[target] = new_zncc
        status.ravel()[target] = new_status
        iterations.ravel()[target] = new_iterations
        tries.ravel()[target] += 1
        # A failure next to a solved point waits for a retry from another neighbour; further
        # out (a guess carried over more than one step) it may be tried once more from a
        # closer solved neighbour.
        final = ok | (layer_of.ravel()[target] == 1) | (tries.ravel()[target] >= 2)
        attempted.ravel()[target[final]] = True
        solved.ravel()[target] = ok
        waves += 1
        if progress is not None:
            progress(int(np.count_nonzero(attempted & candidates)), total)
    return waves
