"""Initial guesses from fields measured before (a sequence's previous solutions).

Each field is sampled bilinearly at the candidates (:func:`~dicpipe.correlate.sampling.sample_field`)
and each guess is checked cheaply at the new image before it is refined
(:meth:`~dicpipe.correlate.guesses.state.GuessState.check_guesses`): the fields in order,
the next one only where the previous one's guess was rejected. A sample is checked first
(every ``SAMPLE_STRIDE``-th point in x and y); when most of it is rejected (e.g. another
load case) the rest is not checked. The start is kept when at least
``INITIAL_FIELD_MIN_FRACTION`` of the points with a guess have a confirmed one and at least
that fraction of those are solved from it; otherwise the image is measured as a pair.

References
----------
B. Pan, D. Wu, Y. Xia, Optics and Lasers in Engineering 50 (2012) 586,
doi:10.1016/j.optlaseng.2011.05.005 (incremental reliability-guided DIC).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from dicpipe.correlate.guesses.search import MIN_SPARSE_POINTS, sparse_sample
from dicpipe.correlate.guesses.state import GuessState
from dicpipe.correlate.sampling import sample_field
from dicpipe.fields import DisplacementField, Status

# The guesses checked first: every 3rd point in x and y (the search's stride when this was measured).
SAMPLE_STRIDE = 3
# An initial field (the previous image's solution) is kept when at least this fraction of
# the points it gives a guess for are solved from it; otherwise the normal strategy runs.
INITIAL_FIELD_MIN_FRACTION = 0.5


def unused_info(state: GuessState) -> dict:
    """``meta["initial_field"]`` when the fields were not needed (the search held)."""
    return {"n_guessed": 0, "n_confirmed": 0, "confirmed_by_field": [], "checked_all": False,
            "confirm_zncc": state.confirm_zncc, "solved_fraction": 0.0, "used": False}


def choose_guesses(state: GuessState, fields: list[DisplacementField], among: np.ndarray):
    """Per candidate (``among`` them): whether some field gives a guess, and a confirmed one.

    Returns ``guessed``, ``confirmed`` (bool per candidate), the chosen initial parameters
    and the number of guesses each field had confirmed.
    """
    n = state.candidate_index.size
    guessed, confirmed = np.zeros(n, bool), np.zeros(n, bool)
    chosen = np.zeros((n, state.n_params))
    confirmed_by = []
    used = min(6, state.n_params)
    for guess_field in fields:
        todo = np.flatnonzero(among & ~confirmed)
        points = state.candidate_index[todo]
        sampled, sampled_ok, _ = sample_field(guess_field, state.flat_x[points], state.flat_y[points])
        todo = todo[sampled_ok]
        guessed[todo] = True
        initial = np.zeros((todo.size, state.n_params))
        initial[:, :used] = sampled[sampled_ok][:, :used]
        passed = state.check_guesses(state.candidate_index[todo], initial)
        chosen[todo[passed]] = initial[passed]
        confirmed[todo[passed]] = True
        confirmed_by.append(int(np.count_nonzero(passed)))
    return guessed, confirmed, chosen, confirmed_by


def start(state: GuessState, initial_field: DisplacementField | Sequence[DisplacementField]) -> bool:
    """Refine the candidates whose guess from ``initial_field`` is confirmed.

    Writes ``state.info["initial_field"]``; returns its ``used``. When the start is not
    kept no solution from it is left in the arrays (the next strategy starts afresh).
    """
    fields = [initial_field] if isinstance(initial_field, DisplacementField) else list(initial_field)
    sample = sparse_sample(state.candidate_index, state.grid.shape[1], SAMPLE_STRIDE)
    if np.count_nonzero(sample) < MIN_SPARSE_POINTS:
        sample = np.ones(state.candidate_index.size, bool)
    guessed, confirmed, chosen, confirmed_by = choose_guesses(state, fields, sample)
    promising = np.count_nonzero(confirmed) >= max(1.0, INITIAL_FIELD_MIN_FRACTION * np.count_nonzero(guessed))
    if promising and not sample.all():
        guessed, confirmed, chosen, confirmed_by = choose_guesses(state, fields, np.ones(sample.size, bool))
    n_guessed = int(np.count_nonzero(guessed))
    n_confirmed = int(np.count_nonzero(confirmed))
    info = {"n_guessed": n_guessed, "n_confirmed": n_confirmed, "confirmed_by_field": confirmed_by,
            "checked_all": bool(promising or sample.all()), "confirm_zncc": state.confirm_zncc,
            "solved_fraction": 0.0, "used": False}
    state.info["initial_field"] = info
    index = state.candidate_index[confirmed]
    if n_confirmed and n_confirmed >= INITIAL_FIELD_MIN_FRACTION * n_guessed:
        state.solve_points(index, chosen[confirmed])
        state.work["points_seeded"] += n_confirmed
        info["solved_fraction"] = float(np.mean(state.flat_status[index] == Status.OK))
        # the points without a confirmed guess are reached by propagation from the solved ones
        info["used"] = info["solved_fraction"] >= INITIAL_FIELD_MIN_FRACTION
        if not info["used"]:
            state.reset_candidates()
    return info["used"]
