"""The initial-field strategy (dicpipe/correlate/guesses/initial_field.py): guesses from fields measured before."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from dicpipe.correlate.guesses import initial_field
from dicpipe.correlate.pipeline import CorrelateOptions, correlate_pair
from tests.unit._guess_pairs import pair, state


def _solution():
    reference, deformed = pair("translation", u=13.4, v=-9.7)
    return correlate_pair(reference, deformed, CorrelateOptions(step=10, subset_size=21))


def test_a_field_that_fits_is_used_and_every_guess_converges_at_once():
    previous = _solution()
    far = state("translation", u=13.4, v=-9.7)
    assert initial_field.start(far, previous)
    info = far.info["initial_field"]
    assert info["used"] and info["checked_all"] and info["solved_fraction"] == 1.0
    assert info["n_confirmed"] == info["n_guessed"] == far.work["points_seeded"] == int(previous.valid.sum())
    assert far.work["iterations"] == far.work["point_solves"]  # the exact solution: one iteration each
    ok = far.solved()
    np.testing.assert_allclose(far.params[ok][:, :2] - [13.4, -9.7], 0.0, rtol=0, atol=0.01)


def test_a_field_that_does_not_fit_is_rejected_before_any_refinement():
    wrong = replace(_solution(), u=_solution().u + 4.0)
    far = state("translation", u=13.4, v=-9.7)
    assert not initial_field.start(far, wrong)
    info = far.info["initial_field"]
    assert info["n_confirmed"] == 0 and not info["used"] and far.work["point_solves"] == 0
    assert np.isnan(far.params).all()


def test_the_next_field_is_tried_where_the_first_is_rejected():
    right = _solution()
    wrong = replace(right, u=right.u + 4.0)
    far = state("translation", u=13.4, v=-9.7)
    assert initial_field.start(far, [wrong, right])
    assert far.info["initial_field"]["confirmed_by_field"] == [0, int(right.valid.sum())]


def test_the_unused_record_has_the_same_keys():
    far = state("translation", u=13.4, v=-9.7)
    initial_field.start(far, _solution())
    assert initial_field.unused_info(far).keys() == far.info["initial_field"].keys()
