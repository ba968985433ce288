"""The state every initial-guess strategy works on: the grid, its arrays and the solver.

A strategy (:mod:`~dicpipe.correlate.guesses.search`, :mod:`~dicpipe.correlate.guesses.seeded`,
:mod:`~dicpipe.correlate.guesses.features`, :mod:`~dicpipe.correlate.guesses.initial_field`)
is a function ``start(state, ...) -> bool``: it solves a first set of points in
``state``'s arrays (``status``, ``params``, ``zncc``, ``iterations``, grid-shaped) and says
whether its start is kept; it writes its ``meta`` entry to ``state.info[name]``. The
driver (:func:`dicpipe.correlate.pipeline.correlate_pair`) then grows the solution by
propagation (:meth:`GuessState.propagate`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from dicpipe.correlate.grid import Grid
from dicpipe.correlate.seeds import propagate
from dicpipe.correlate.zncc import warp_zncc
from dicpipe.fields import Status

# An initial guess (the previous image's solution, the features' affine map) is refined only
# where the deformed image sampled at it correlates with the reference subset at least this
# well (and at least --zncc-threshold): within about half a pixel of the solution on fine
# speckle, where refining it costs no more iterations than refining the integer search's
# guess (docs/failures.md). The check samples every 2nd pixel of the subset.
GUESS_CONFIRM_ZNCC = 0.95
GUESS_CHECK_STEP = 2


class Progress:
    """Maps stage progress onto one ``callback(done, total)`` over the whole run."""

    def __init__(self, callback: Callable[[int, int], None] | None, n_points: int, stages: int):
        self.callback = callback
        self.n_points = max(n_points, 1)
        self.total = self.n_points * stages
        self.offset = 0

    def stage(self, index: int, start: float = 0.0, stop: float = 1.0) -> Callable[[int, int], None] | None:
        """The callback of stage ``index``, or of the part ``start .. stop`` (fractions) of it."""
        if self.callback is None:
            return None
        base = index * self.n_points

        def report(done: int, total: int) -> None:
            fraction = start + (stop - start) * (done / total if total else 1.0)
            # never move backwards (a later stage may restart its own count)
            self.offset = max(self.offset, min(base + int(round(fraction * self.n_points)), self.total))
            self.callback(self.offset, self.total)

        return report

    def finish(self) -> None:
        if self.callback is not None:
            self.callback(self.total, self.total)


def empty_work(whole_image_searches: int = 0) -> dict:
    """``meta["work"]``: the work really done, rejected and discarded attempts included."""
    return {"point_solves": 0, "iterations": 0, "points_searched": 0, "points_seeded": 0,
            "points_from_features": 0, "points_propagated": 0, "guesses_checked": 0, "guesses_rejected": 0,
            "whole_image_searches": whole_image_searches}


@dataclass
class GuessState:
    """The images, the grid, the solution so far and the bookkeeping of one correlation.

    Attributes
    ----------
    reference, deformed : ndarray of float32
        The (prefiltered) images.
    border : int
        The prefilter's radius (:func:`dicpipe.correlate.grid.prefilter_radius`).
    grid : Grid
    candidates : ndarray of bool, grid shape
        The points to measure (status OK after the checks).
    texture : ndarray of float, grid shape
        Subset grey-level standard deviation (seed choice).
    options : CorrelateOptions
    resolved : dict
        The options with the other modules' defaults filled in (``meta["options"]``).
    solver : BasicSolver or ExtendedSolver
        :mod:`dicpipe.correlate.solvers`.
    mask : ndarray or None
    progress : Progress
    status, params, zncc, iterations : ndarray
        The solution, grid-shaped (``params`` with a last axis of ``solver.n_params``).
    work, timings, info : dict
        ``meta["work"]``, ``meta["timings"]`` and the strategies' meta entries
        (``search``, ``seed``, ``initial_field``, ``features``).
    waves : int
        Propagation waves run so far.
    """

    reference: np.ndarray
    deformed: np.ndarray
    border: int
    grid: Grid
    candidates: np.ndarray
    texture: np.ndarray
    options: object
    resolved: dict
    solver: object
    mask: np.ndarray | None
    progress: Progress
    status: np.ndarray
    work: dict
    timings: dict
    info: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.n_params = self.solver.n_params
        self.extended = self.solver.extended
        self.params = np.full(self.grid.shape + (self.n_params,), np.nan)
        self.zncc = np.full(self.grid.shape, np.nan)
        self.iterations = np.zeros(self.grid.shape, np.int16)
        self.candidate_index = np.flatnonzero(self.candidates.ravel())
        self.n_candidates = int(self.candidate_index.size)
        self.flat_x, self.flat_y = self.grid.x.ravel(), self.grid.y.ravel()
        self.flat_status = self.status.ravel()
        self.flat_params = self.params.reshape(-1, self.n_params)
        self.flat_zncc = self.zncc.ravel()
        self.confirm_zncc = max(self.options.zncc_threshold, GUESS_CONFIRM_ZNCC)
        self.info.setdefault("search", {"method": None, "stride": None, "failed_fraction": [], "centre": []})
        for name in ("seed", "initial_field", "features"):
            self.info.setdefault(name, None)
        self.timings["basic_search"] = 0.0
        self.timings["refinement"] = 0.0
        self.waves = 0          # propagation waves run (meta["propagation_waves"])
        self.seeder = None      # the seeded strategy's rounds (dicpipe.correlate.guesses.seeded)

    def solve(self, index: np.ndarray, initial: np.ndarray, report=None):
        """The solver at the flat indices ``index``, counted in ``work``."""
        result = self.solver(index, initial, report)
        self.work["point_solves"] += int(index.size)
        self.work["iterations"] += int(np.sum(result[3]))
        return result

    def store(self, index: np.ndarray, result) -> None:
        """Write a solver's ``(params, zncc, status, iterations)`` at the flat indices ``index``."""
        p, z, s, it = result
        self.flat_params[index], self.flat_zncc[index], self.flat_status[index] = p, z, s
        self.iterations.ravel()[index] = it

    def unsolve_candidates(self) -> None:
        """Every candidate back to NO_INITIAL_GUESS (parameters and ZNCC NaN; iterations kept)."""
        self.flat_status[self.candidate_index] = Status.NO_INITIAL_GUESS
        self.flat_zncc[self.candidate_index] = np.nan
        self.flat_params[self.candidate_index] = np.nan

    def reset_candidates(self) -> None:
        """Every candidate unsolved, its iterations zero."""
        self.unsolve_candidates()
        self.iterations.ravel()[self.candidate_index] = 0

    def solve_points(self, index: np.ndarray, initial: np.ndarray, *, reset: bool = True) -> None:
        """Solve the points ``index`` from ``initial`` (with ``reset``, all other candidates unsolved)."""
        tick = time.perf_counter()
        if reset:
            self.reset_candidates()
        if index.size:
            self.store(index, self.solve(index, initial, self.progress.stage(0)))
        self.timings["refinement"] += time.perf_counter() - tick

    def check_guesses(self, index: np.ndarray, initial: np.ndarray) -> np.ndarray:
        """True where an initial guess is worth refining: its warp's ZNCC reaches ``confirm_zncc``.

        The deformed image sampled at the guessed warp (:func:`~dicpipe.correlate.zncc.warp_zncc`,
        every ``GUESS_CHECK_STEP``-th pixel of the subset) against the reference subset.
        """
        tick = time.perf_counter()
        scores = warp_zncc(self.reference, self.deformed, self.flat_x[index], self.flat_y[index], initial,
                           subset_size=self.options.subset_size, sample_step=GUESS_CHECK_STEP)
        confirmed = scores >= self.confirm_zncc
        self.work["guesses_checked"] += int(index.size)
        self.work["guesses_rejected"] += int(np.count_nonzero(~confirmed))
        self.timings["guess_check"] = self.timings.get("guess_check", 0.0) + time.perf_counter() - tick
        return confirmed

    def solved(self) -> np.ndarray:
        return self.status == Status.OK

    def propagate(self, solved: np.ndarray, attempted: np.ndarray) -> int:
        """Reliability-guided propagation (:func:`~dicpipe.correlate.seeds.propagate`) from ``solved``.

        Returns the number of waves (0 when nothing is solved).
        """
        tick = time.perf_counter()
        waves = 0
        if solved.any():
            self.solver.prepare_for_propagation()
            waves = propagate(self.grid.x, self.grid.y, candidates=self.candidates, solved=solved,
                              attempted=attempted, params=self.params, zncc=self.zncc, status=self.status,
                              iterations=self.iterations, solve=self._propagation_solve,
                              layers=self.options.propagation_layers or (3 if self.extended else 1),
                              progress=self.progress.stage(1))
        self.timings["propagation"] = self.timings.get("propagation", 0.0) + time.perf_counter() - tick
        return waves

    def propagate_from_solved(self) -> int:
        """Propagation from the points solved now; the failed ones get one more try from a neighbour."""
        solved = self.solved()
        return self.propagate(solved, ~self.candidates | solved)

    def _propagation_solve(self, index: np.ndarray, initial: np.ndarray):
        self.work["points_propagated"] += int(index.size)
        return self.solve(index, initial)
