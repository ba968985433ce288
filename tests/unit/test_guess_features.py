"""The features strategy (dicpipe/correlate/guesses/features.py): one affine map from ORB keypoints."""

from __future__ import annotations

import numpy as np

from dicpipe.correlate.guesses import features, seeded
from tests.unit._guess_pairs import state

ANGLE = np.deg2rad(25.0)
GRADIENT = [np.cos(ANGLE) - 1.0, -np.sin(ANGLE), np.sin(ANGLE), np.cos(ANGLE) - 1.0]


def test_the_map_solves_a_large_rotation():
    rotated = state("rotation", angle=25.0)
    assert features.start(rotated)
    info = rotated.info["features"]
    assert info["ok"] and info["n_inliers"] >= 100  # measured 1046
    ok = rotated.solved()
    assert ok.sum() >= 0.75 * rotated.n_candidates  # measured 267 of 324: the others left the image
    # IC-GN from the map: measured largest gradient error 1.7e-4
    np.testing.assert_allclose(rotated.params[ok][:, 2:6] - np.array(GRADIENT), 0.0, rtol=0, atol=2e-3)
    assert rotated.work["points_from_features"] == rotated.n_candidates


def test_the_fallback_fills_what_the_seeded_path_left():
    rotated = state("rotation", angle=25.0)
    seeded.start(rotated)
    rotated.waves += rotated.propagate_from_solved()
    seeded.grow(rotated)
    assert not rotated.solved().any()
    assert features.fill(rotated)  # gained more points than were solved before
    info = rotated.info["features"]
    assert info["n_confirmed"] >= 0.75 * rotated.n_candidates and info["n_solved"] == rotated.solved().sum()
    assert rotated.work["guesses_checked"] == rotated.n_candidates


def test_the_map_guess_has_no_gradients_for_basic_dic():
    rotated = state("rotation", method="basic", angle=25.0)
    affine = features.fit_map(rotated)
    initial = features.map_guesses(rotated, affine, rotated.candidate_index[:3])
    assert initial.shape == (3, 2)
    exact = affine.params_at(rotated.flat_x[rotated.candidate_index[:3]], rotated.flat_y[rotated.candidate_index[:3]])
    np.testing.assert_array_equal(initial, exact[:, :2])
