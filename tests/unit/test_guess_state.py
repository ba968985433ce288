"""The state the strategies share (dicpipe/correlate/guesses/state.py): the guess check, propagation."""

from __future__ import annotations

import numpy as np

from dicpipe.fields import Status
from tests.unit._guess_pairs import state


def test_the_guess_check_confirms_the_motion_and_rejects_a_pixel_off():
    small = state("translation", u=1.3, v=-0.6)
    index = small.candidate_index[small.n_candidates // 2:][:20]
    exact = np.zeros((index.size, small.n_params))
    exact[:, :2] = 1.3, -0.6
    assert small.check_guesses(index, exact).all()
    off = exact.copy()
    off[:, 0] += 1.0
    assert not small.check_guesses(index, off).any()
    assert small.work["guesses_checked"] == 40 and small.work["guesses_rejected"] == 20


def test_propagation_from_one_point_reaches_the_whole_grid():
    small = state("translation", u=1.3, v=-0.6)
    small.reset_candidates()
    centre = small.candidate_index[small.n_candidates // 2]
    initial = np.zeros((1, small.n_params))
    initial[0, :2] = 1.0, -1.0
    small.solve_points(np.array([centre]), initial, reset=False)
    assert small.flat_status[centre] == Status.OK
    waves = small.propagate_from_solved()
    ok = small.solved()
    # the same points as the search solves (measured 306 of 324: the others leave the image)
    assert waves > 1 and ok.sum() >= 0.9 * small.n_candidates
    np.testing.assert_allclose(small.params[ok][:, :2] - [1.3, -0.6], 0.0, rtol=0, atol=0.01)
    assert small.work["points_propagated"] == small.work["point_solves"] - 1
