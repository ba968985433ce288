"""The integer-search strategy (dicpipe/correlate/guesses/search.py) on exact simulated pairs."""

from __future__ import annotations

import numpy as np

from dicpipe.correlate.guesses import search
from dicpipe.fields import Status
from tests.unit._guess_pairs import state


def test_a_small_motion_is_found_and_refined():
    small = state("translation", u=1.3, v=-0.6)
    assert search.start(small, force=False)
    assert small.info["search"]["failed_fraction"] == [0.0] and small.info["search"]["centre"] == [[0, 0]]
    ok = small.solved()
    assert ok.sum() >= 0.9 * small.n_candidates  # measured 306 of 324 (the rest leave the image)
    # IC-GN from the integer peak: measured largest error 0.0015 px
    np.testing.assert_allclose(small.params[ok][:, :2] - [1.3, -0.6], 0.0, rtol=0, atol=0.01)
    assert small.work["points_searched"] == small.n_candidates


def test_basic_dic_keeps_the_peak_fit():
    basic = state("translation", method="basic", u=1.3, v=-0.6)
    assert search.start(basic, force=False)
    ok = basic.solved()
    # integer peak + quadratic fit: measured largest error 0.044 px
    np.testing.assert_allclose(basic.params[ok][:, :2] - [1.3, -0.6], 0.0, rtol=0, atol=0.1)
    assert basic.work["point_solves"] == 0  # the search itself solves Basic DIC


def test_a_motion_beyond_the_window_is_refused_without_writing():
    far = state("translation", u=13.4, v=-9.7)
    assert not search.start(far, force=False)
    assert far.info["search"]["failed_fraction"] == [1.0]
    assert np.isnan(far.params).all() and far.work["point_solves"] == 0
    # forced, it is kept although it failed
    assert search.start(far, force=True)
    assert not far.solved().any()
    assert set(np.unique(far.status[far.candidates])) <= {Status.PEAK_ON_SEARCH_EDGE, Status.LOW_CORRELATION,
                                                          Status.NO_INITIAL_GUESS, Status.LEFT_IMAGE}


def test_a_search_centred_on_the_motion_finds_it():
    far = state("translation", u=13.4, v=-9.7)
    assert search.start(far, 13, -10, force=False)
    ok = far.solved()
    assert ok.sum() >= 0.8 * far.n_candidates  # measured 272 of 324: the others left the image
    np.testing.assert_allclose(far.params[ok][:, :2] - [13.4, -9.7], 0.0, rtol=0, atol=0.01)


def test_the_sparse_sample_takes_the_middle_of_each_block():
    index = np.arange(36)  # a 6 x 6 grid
    chosen = np.flatnonzero(search.sparse_sample(index, 6, 3))
    assert chosen.tolist() == [7, 10, 25, 28]  # rows and columns 1 and 4
