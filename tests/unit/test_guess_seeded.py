"""The seeded strategy (dicpipe/correlate/guesses/seeded.py): whole-image seeds and propagation."""

from __future__ import annotations

import numpy as np

from dicpipe.correlate.guesses import seeded
from tests.unit._guess_pairs import state


def test_a_seed_finds_a_large_rigid_motion_and_one_centred_search_solves_it():
    far = state("translation", u=13.4, v=-9.7)
    assert seeded.start(far)
    info = far.info["seed"]
    assert info["centred_search"] and info["rounds"] == 1
    first = info["tries"][0]
    assert first["status"] == "OK" and first["window_size"] == seeded.SEED_WINDOW_FACTOR * 21
    # the whole-image peak is unique: measured 0.96 against 0.20 elsewhere
    assert first["zncc"] - first["second_zncc"] > 0.5
    np.testing.assert_allclose([first["u"], first["v"]], [13.4, -9.7], rtol=0, atol=0.05)
    ok = far.solved()
    assert ok.sum() >= 0.8 * far.n_candidates  # measured 272 of 324: the others left the image
    np.testing.assert_allclose(far.params[ok][:, :2] - [13.4, -9.7], 0.0, rtol=0, atol=0.01)
    assert far.info["search"]["centre"] == [[13, -10]]


def test_without_a_match_no_seed_is_accepted_and_rounds_stop():
    rotated = state("rotation", angle=25.0)  # the subset no longer matches anywhere unrotated
    assert seeded.start(rotated)
    assert not rotated.solved().any()
    rotated.waves += rotated.propagate_from_solved()
    seeded.grow(rotated)
    info = rotated.info["seed"]
    assert info["rounds"] == 2 and info["rejected"] == 0  # a second round, with no seed either
    assert len(rotated.seeder.tried) == 2 * seeded.SEED_TRIES
    assert all(entry["status"] != "OK" for entry in info["tries"])


def test_a_seed_that_its_neighbours_do_not_confirm_is_undone():
    far = state("translation", u=13.4, v=-9.7)
    seeder = seeded.Seeder(far)
    far.unsolve_candidates()
    before = far.status.copy()
    index = int(far.candidate_index[far.n_candidates // 2])
    far.status.ravel()[index] = 0  # one point "solved" alone
    far.params.reshape(-1, far.n_params)[index] = 1.0
    assert not seeder.confirm_round(before)
    assert far.status.ravel()[index] == before.ravel()[index] and np.isnan(far.params).all()
