"""Initial guesses from seeds searched over the whole deformed image, grown by propagation.

When the displacement is larger than the search window, one well-textured seed point is
searched over the whole deformed image (:func:`~dicpipe.correlate.seeds.global_seed`), solved,
and accepted only when clearly correlated; the solution then grows from it by
reliability-guided propagation. A field close to uniform (a large rigid motion) is found
fastest by one search centred on the seed's displacement (:func:`start`). Propagation stops
at points it cannot solve (a region of low correlation, a discontinuity, a wrong seed):
:func:`grow` seeds again among the points never reached, each seed passing the same rules
and confirmed by its neighbours (a wrong seed solves itself but not its neighbours).

References
----------
B. Pan, Applied Optics 48 (2009) 1535, doi:10.1364/AO.48.001535 (reliability-guided DIC).
"""

from __future__ import annotations

import time

import numpy as np

from dicpipe.correlate.guesses import search
from dicpipe.correlate.guesses.state import GuessState
from dicpipe.correlate.seeds import SEED_MIN_PEAK_GAP, choose_seed_candidates, global_seed
from dicpipe.fields import Status
from dicpipe.settings import DEFAULT_SEED_ZNCC

SEED_TRIES = 5
# A seed's whole-image integer peak must pass --zncc-threshold and its own ZNCC after Basic or
# Extended DIC must reach this: unrelated speckle images reach 0.87 (integer) and 0.98 (IC-GN,
# subset 21, a degenerate warp) at single points (bench_correlate --section threshold).
SEED_MIN_ZNCC = DEFAULT_SEED_ZNCC  # the default of --seed-zncc-threshold, declared in dicpipe.settings
# The seed's whole-image search uses a window of this many subsets' side (at least the
# subset): a 21 px subset of the paper's binary speckles matches many places (bench_correlate
# --section seeded); and its peak must exceed every other place by SEED_MIN_PEAK_GAP.
SEED_WINDOW_FACTOR = 3
# Seeding rounds: after the first propagation, seed again among the points never reached
# while more than this fraction of the measurable points is unreached.
SEED_ROUNDS = 4
# A seed is kept when at least this many points are solved from it (or all that remain).
SEED_MIN_CONFIRMED = 3
RESEED_MIN_FRACTION = 0.05


class Seeder:
    """The seeds tried so far and their record (``meta["seed"]["tries"]``)."""

    def __init__(self, state: GuessState) -> None:
        self.state = state
        self.tried: set[int] = set()
        self.tries: list[dict] = []
        options = state.options
        self.min_zncc = SEED_MIN_ZNCC if options.seed_zncc_threshold is None else options.seed_zncc_threshold

    def whole_image_match(self, index: int):
        """The seed point's whole-image peak, a large window first, then the subset; None if none passes.

        A large window's peak must stand out (unique); under a large strain it decorrelates:
        then the subset itself (a wrong peak there stalls propagation, and the next seeding
        round starts elsewhere). A strained subset's peak is a ridge, so the gap rule would
        reject true seeds at the subset size (OpenCorr 45 % tension).
        """
        state, subset = self.state, self.state.options.subset_size
        x, y = int(state.flat_x[index]), int(state.flat_y[index])
        for window in dict.fromkeys((SEED_WINDOW_FACTOR * subset, subset)):
            state.work["whole_image_searches"] += 1
            seed = global_seed(state.reference, state.deformed, x, y, subset_size=subset, index=index,
                               window_size=window)
            entry = {"x": x, "y": y, "window_size": seed.window_size, "zncc": float(seed.zncc) if seed.ok else None,
                     "second_zncc": float(seed.second_zncc) if np.isfinite(seed.second_zncc) else None}
            self.tries.append(entry)
            if not seed.ok or not seed.zncc >= state.options.zncc_threshold:
                # the seed's whole-image integer peak must itself pass the threshold
                entry["status"] = "LOW_CORRELATION"
            elif (seed.window_size > subset and np.isfinite(seed.second_zncc)
                  and seed.second_zncc > seed.zncc - SEED_MIN_PEAK_GAP):
                # another place of the deformed image matches about as well: ambiguous
                entry["status"] = "AMBIGUOUS"
            else:
                return seed, entry
        return None

    def solve_seed(self, index: int, seed, entry: dict) -> tuple[int, int] | None:
        """Solve the seed point from its whole-image peak; its rounded displacement if accepted."""
        state = self.state
        initial = np.zeros((1, state.n_params))
        initial[0, :2] = seed.u, seed.v
        if not state.extended:
            # Basic DIC at the seed from the rounded global peak.
            initial[0, :2] = np.rint(initial[0, :2])
        idx = np.array([index])
        p, z, s, it = result = state.solve(idx, initial)
        entry.update({"u": float(seed.u), "v": float(seed.v), "status": Status(int(s[0])).name})
        state.store(idx, result)
        if s[0] == Status.OK and not z[0] >= max(state.options.zncc_threshold, self.min_zncc):
            # A seed starts everything: accept only a clearly correlated one.
            s = np.array([Status.LOW_CORRELATION], np.int8)
            state.flat_status[idx] = s
            entry["status"] = Status.LOW_CORRELATION.name
        entry["zncc_solved"] = None if not np.isfinite(z[0]) else float(z[0])
        if s[0] == Status.OK:
            return int(np.rint(p[0, 0])), int(np.rint(p[0, 1]))
        return None

    def seed(self, pool: np.ndarray) -> tuple[int, int] | None:
        """Try up to ``SEED_TRIES`` seeds among the points ``pool``; the first accepted one is kept.

        Returns the accepted seed's rounded displacement, or None. Rejected seeds stay
        unsolved (NO_INITIAL_GUESS or their solver status) and may be reached later.
        """
        state = self.state
        seeds = choose_seed_candidates(state.grid.x, state.grid.y, pool, state.texture, roi=state.grid.roi,
                                       seed_point=state.options.seed_point if not self.tried else None,
                                       count=SEED_TRIES)
        for index in seeds:
            self.tried.add(index)
            match = self.whole_image_match(index)
            if match is not None:
                found = self.solve_seed(index, *match)
                if found is not None:
                    return found
        return None

    def confirm_round(self, before: np.ndarray) -> bool:
        """Keep the points solved since ``before`` only if the seed's neighbours confirm it.

        A wrong seed (a false whole-image peak) solves itself but not its neighbours: then
        it, and every point attempted from it, is set back to NO_INITIAL_GUESS.
        """
        state = self.state
        candidates, status = state.candidates, state.status
        changed = candidates & (status != before)
        grown = changed & (status == Status.OK)
        others = int(np.count_nonzero(candidates & (before == Status.NO_INITIAL_GUESS))) - 1
        if np.count_nonzero(grown) - 1 >= min(SEED_MIN_CONFIRMED, others):
            return True
        status[changed] = Status.NO_INITIAL_GUESS
        state.params[changed] = np.nan
        state.zncc[changed] = np.nan
        state.iterations[changed] = 0
        return False


def start(state: GuessState) -> bool:
    """The first seed, and one search centred on its displacement if that search holds. Always kept.

    ``state.info["seed"]`` records the tries; :func:`grow` continues after the first propagation.
    """
    tick = time.perf_counter()
    state.unsolve_candidates()
    seeder = state.seeder = Seeder(state)
    seeder.before = state.status.copy()
    seeder.found = seeder.seed(state.candidates)
    info = state.info["seed"] = {"tries": seeder.tries, "centred_search": False, "rounds": 1}
    state.timings["seed"] = time.perf_counter() - tick
    # A field close to uniform (a large rigid motion) is found fastest by one search
    # centred on the seed's displacement; otherwise the solution grows from the seed.
    if seeder.found is not None and search.start(state, *seeder.found, force=False):
        info["centred_search"] = True
    # Seeds that failed are reached again from their neighbours, with a better guess.
    return True


def grow(state: GuessState) -> None:
    """After the first propagation: confirm the first seed, then seed again among unreached points.

    Up to ``SEED_ROUNDS`` rounds in all, while more than ``RESEED_MIN_FRACTION`` of the
    candidates is unreached; each round's seed is confirmed by its neighbours
    (:meth:`Seeder.confirm_round`). ``state.info["seed"]`` gets ``rounds`` and ``rejected``.
    """
    seeder, info = state.seeder, state.info["seed"]
    info["rejected"] = 0
    if seeder.found is not None and not info["centred_search"] and not seeder.confirm_round(seeder.before):
        info["rejected"] += 1
    for _ in range(SEED_ROUNDS - 1):
        unreached = state.candidates & (state.status == Status.NO_INITIAL_GUESS)
        unreached.ravel()[list(seeder.tried)] = False
        if np.count_nonzero(unreached) <= RESEED_MIN_FRACTION * state.n_candidates:
            break
        tick = time.perf_counter()
        before = state.status.copy()
        found = seeder.seed(unreached)
        state.timings["seed"] += time.perf_counter() - tick
        info["rounds"] += 1
        if found is None:
            break
        solved = state.solved()
        state.waves += state.propagate(solved, ~state.candidates | solved | (state.status != Status.NO_INITIAL_GUESS))
        if not seeder.confirm_round(before):
            info["rejected"] += 1
