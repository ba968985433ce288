"""Initial guesses from one affine map fitted to matched features (ORB keypoints).

:func:`start` gives every candidate the map's guess (``--initial-guess features``);
:func:`fill` is the fallback of ``auto`` after a seeded start that left most points
unsolved (e.g. a large rotation): it tries the map only at the points still unsolved
whose guess passes the cheap check
(:meth:`~dicpipe.correlate.guesses.state.GuessState.check_guesses`); the points already
solved keep their solution. The map itself: :func:`dicpipe.correlate.features.feature_affine`.

References
----------
E. Rublee et al., "ORB: an efficient alternative to SIFT or SURF", ICCV 2011,
doi:10.1109/ICCV.2011.6126544.
"""

from __future__ import annotations

import time

import numpy as np

from dicpipe.correlate.features import AffineGuess, feature_affine
from dicpipe.correlate.guesses.state import GuessState
from dicpipe.fields import Status

# auto: the feature-based affine guess is tried when the seeded path leaves more than this
# fraction of the measurable points unsolved (bench_correlate.py --section features).
FEATURES_FALLBACK_FRACTION = 0.5


def fit_map(state: GuessState) -> AffineGuess:
    """The affine map from features matched in the ROI (and the mask); ``state.info["features"]``."""
    tick = time.perf_counter()
    x0, y0, x1, y1 = state.grid.roi
    region = np.zeros(state.reference.shape, bool)
    region[y0:y1, x0:x1] = True
    if state.mask is not None:
        region &= state.mask != 0
    affine = feature_affine(state.reference, state.deformed, reference_mask=region)
    info = affine.as_meta()
    info["seconds"] = time.perf_counter() - tick
    state.info["features"] = info
    state.timings["features"] = state.timings.get("features", 0.0) + info["seconds"]
    return affine


def map_guesses(state: GuessState, affine: AffineGuess, index: np.ndarray) -> np.ndarray:
    """The map's initial parameters at the flat indices ``index`` (gradients zero for Basic DIC)."""
    initial = np.zeros((index.size, state.n_params))
    used = min(6, state.n_params)
    initial[:, :used] = affine.params_at(state.flat_x[index], state.flat_y[index])[:, :used]
    if not state.extended:
        initial[:, 2:] = 0.0
    return initial


def start(state: GuessState) -> bool:
    """Every candidate from the map (the others unsolved when no map is found). Always kept."""
    affine = fit_map(state)
    if not affine.ok:
        state.reset_candidates()
        return True
    index = state.candidate_index
    state.work["points_from_features"] += int(index.size)
    state.solve_points(index, map_guesses(state, affine, index))
    return True


def fill(state: GuessState) -> bool:
    """The unsolved candidates whose guess from the map is confirmed; then propagation from all.

    Returns True when the points gained outnumber the points solved before (the strategy
    is then reported as ``features``); ``state.info["features"]`` gets ``n_confirmed`` and
    ``n_solved`` (the points gained).
    """
    n_solved = int(np.count_nonzero(state.status == Status.OK))
    pool = state.candidate_index[state.flat_status[state.candidate_index] != Status.OK]
    affine = fit_map(state)
    if not affine.ok:
        return False
    initial = map_guesses(state, affine, pool)
    confirmed = state.check_guesses(pool, initial)
    index, initial = pool[confirmed], initial[confirmed]
    info = state.info["features"]
    info["n_confirmed"] = int(index.size)
    state.work["points_from_features"] += int(index.size)
    state.solve_points(index, initial, reset=False)
    if not info["n_confirmed"]:
        return False
    state.waves += state.propagate_from_solved()
    gained = int(np.count_nonzero(state.status == Status.OK)) - n_solved
    info["n_solved"] = gained
    return gained > n_solved
