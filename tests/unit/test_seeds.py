"""Initial guesses: seed choice, the global seed search and wave propagation (Pan 2009)."""

from __future__ import annotations

import numpy as np

from dicpipe.correlate.seeds import choose_seed_candidates, global_seed, propagate
from dicpipe.fields import Status
from tests._patterns import blob_pattern


def blob_image(shape, *, shift=(0.0, 0.0), seed=0, sigma=2.0, density=0.05):
    """Closed-form Gaussian-blob speckle; ``shift`` moves every blob by (u, v) px (exact)."""
    return blob_pattern(shape, shift=shift, seed=seed, sigma=sigma, density=density).astype(np.float32)


def test_seed_candidates_prefer_a_given_point_then_texture_near_the_centre():
    y, x = np.mgrid[0:100:10, 0:100:10]
    candidates = np.ones(x.shape, bool)
    texture = np.ones(x.shape)
    texture[5, 5] = 0.1  # the grid point nearest the centre (50, 50) is poorly textured
    chosen = choose_seed_candidates(x, y, candidates, texture, roi=(0, 0, 100, 100))
    assert x.ravel()[chosen[0]] != 50 or y.ravel()[chosen[0]] != 50
    first = chosen[0]
    assert abs(x.ravel()[first] - 49.5) <= 10 and abs(y.ravel()[first] - 49.5) <= 10
    given = choose_seed_candidates(x, y, candidates, texture, roi=(0, 0, 100, 100), seed_point=(71, 18))
    assert (x.ravel()[given[0]], y.ravel()[given[0]]) == (70, 20)
    candidates[:] = False
    assert choose_seed_candidates(x, y, candidates, texture, roi=(0, 0, 100, 100)) == []


def test_global_seed_finds_a_large_shift():
    reference = blob_image((200, 220), seed=4)
    deformed = blob_image((200, 220), shift=(23.4, -17.3), seed=4)
    seed = global_seed(reference, deformed, 110, 100, subset_size=31, index=7)
    # integer-peak ZNCC measured 0.982 (the shift is 0.4 px off the integer grid)
    assert seed.ok and seed.index == 7 and seed.zncc > 0.95
    # quadratic 3 x 3 fit of the full-image peak: measured errors 0.0054 / 0.0003 px
    np.testing.assert_allclose([seed.u, seed.v], [23.4, -17.3], rtol=0, atol=0.05)


def test_propagation_carries_gradients_and_reaches_every_connected_candidate():
    # A linear field u = 2 + 0.01 x - 0.02 y, v = -1 + 0.03 x + 0.005 y on a 12 x 15 grid.
    y, x = np.mgrid[0:120:10, 0:150:10]
    gradient = np.array([0.01, -0.02, 0.03, 0.005])

    def truth(px, py):
        return np.stack([2 + 0.01 * px - 0.02 * py, -1 + 0.03 * px + 0.005 * py,
                         *[np.full(np.shape(px), g) for g in gradient]], axis=-1)

    guesses = {}

    def solve(index, initial):
        guesses.update({int(i): row.copy() for i, row in zip(index, initial)})
        return truth(x.ravel()[index], y.ravel()[index]), np.full(index.size, 0.99), \
            np.zeros(index.size, np.int8), np.ones(index.size)

    candidates = np.ones(x.shape, bool)
    candidates[:, 7] = False              # a wall of unmeasurable points ...
    candidates[0, 7] = True               # ... with one gap in it
    candidates[11, 14] = True
    solved = np.zeros(x.shape, bool)
    solved[6, 2] = True
    params = np.full(x.shape + (6,), np.nan)
    params[6, 2] = truth(x[6, 2], y[6, 2])
    zncc = np.full(x.shape, np.nan); zncc[6, 2] = 1.0
    status = np.full(x.shape, int(Status.NO_INITIAL_GUESS), np.int8); status[6, 2] = Status.OK
    iterations = np.zeros(x.shape, np.int16)
    attempted = ~candidates | solved
    seen = []
    waves = propagate(x, y, candidates=candidates, solved=solved, attempted=attempted, params=params,
                      zncc=zncc, status=status, iterations=iterations, solve=solve,
                      progress=lambda done, total: seen.append((done, total)))
    assert solved[candidates].all() and not solved[~candidates].any()
    assert np.all(status[candidates] == Status.OK)
    assert np.all(status[~candidates] == Status.NO_INITIAL_GUESS)
    # each guess is the neighbour's solution carried over with its gradients: exact for a linear field
    for index, guess in guesses.items():
        np.testing.assert_allclose(guess, truth(x.ravel()[index], y.ravel()[index]), rtol=0, atol=1e-12)
    assert waves > 10 and seen[-1] == (int(candidates.sum()), int(candidates.sum()))


def test_failed_points_do_not_propagate():
    y, x = np.mgrid[0:50:10, 0:50:10]
    candidates = np.ones(x.shape, bool)

    def solve(index, initial):
        # the whole column x = 20 fails: nothing beyond it is reached
        code = np.where(x.ravel()[index] == 20, int(Status.LOW_CORRELATION), int(Status.OK)).astype(np.int8)
        return initial, np.full(index.size, 0.9), code, np.zeros(index.size)

    solved = np.zeros(x.shape, bool); solved[2, 0] = True
    params = np.zeros(x.shape + (2,))
    zncc = np.full(x.shape, np.nan); zncc[2, 0] = 1.0
    status = np.full(x.shape, int(Status.NO_INITIAL_GUESS), np.int8); status[2, 0] = Status.OK
    propagate(x, y, candidates=candidates, solved=solved, attempted=solved.copy(), params=params,
              zncc=zncc, status=status, iterations=np.zeros(x.shape, np.int16), solve=solve)
    assert np.all(status[:, :2] == Status.OK)
    assert np.all(status[:, 2] == Status.LOW_CORRELATION)
    assert np.all(status[:, 3:] == Status.NO_INITIAL_GUESS)


def test_layered_waves_carry_exact_guesses_for_a_linear_field_in_fewer_waves():
    y, x = np.mgrid[0:200:10, 0:200:10]

    def truth(px, py):
        px, py = np.asarray(px, float), np.asarray(py, float)
        return np.stack([1 + 0.02 * px - 0.01 * py, 2 - 0.03 * px + 0.015 * py,
                         *[np.full(px.shape, g) for g in (0.02, -0.01, -0.03, 0.015)]], axis=-1)

    def run(layers):
        guesses = {}

        def solve(index, initial):
            guesses.update({int(i): row.copy() for i, row in zip(index, initial)})
            return truth(x.ravel()[index], y.ravel()[index]), np.full(index.size, 0.99), \
                np.zeros(index.size, np.int8), np.ones(index.size)

        solved = np.zeros(x.shape, bool); solved[10, 10] = True
        params = np.full(x.shape + (6,), np.nan); params[10, 10] = truth(x[10, 10], y[10, 10])
        zncc = np.full(x.shape, np.nan); zncc[10, 10] = 1.0
        status = np.full(x.shape, int(Status.NO_INITIAL_GUESS), np.int8); status[10, 10] = Status.OK
        waves = propagate(x, y, candidates=np.ones(x.shape, bool), solved=solved, attempted=solved.copy(),
                          params=params, zncc=zncc, status=status, iterations=np.zeros(x.shape, np.int16),
                          solve=solve, layers=layers)
        assert solved.all()
        for index, guess in guesses.items():
            np.testing.assert_allclose(guess, truth(x.ravel()[index], y.ravel()[index]), rtol=0, atol=1e-12)
        return waves

    # Manhattan distance from (10, 10) to the farthest corner (0, 0) is 20 grid steps
    assert run(1) == 20
    assert run(4) == 5


def test_a_failure_far_from_the_solved_points_gets_one_more_try():
    y, x = np.mgrid[0:50:10, 0:50:10]
    target = 2 * 5 + 4  # grid point (row 2, column 4), 2 steps from the seed at (2, 2)

    def run(layers):
        calls = {"n": 0}

        def solve(index, initial):
            code = np.zeros(index.size, np.int8)
            if target in index and calls["n"] == 0:
                code[list(index).index(target)] = Status.LOW_CORRELATION
                calls["n"] += 1
            return initial, np.full(index.size, 0.9), code, np.zeros(index.size)

        solved = np.zeros(x.shape, bool); solved[2, 2] = True
        status = np.full(x.shape, int(Status.NO_INITIAL_GUESS), np.int8); status[2, 2] = Status.OK
        zncc = np.full(x.shape, np.nan); zncc[2, 2] = 1.0
        propagate(x, y, candidates=np.ones(x.shape, bool), solved=solved, attempted=solved.copy(),
                  params=np.zeros(x.shape + (2,)), zncc=zncc, status=status,
                  iterations=np.zeros(x.shape, np.int16), solve=solve, layers=layers)
        return status.ravel()[target]

    assert run(3) == Status.OK  # failed at layer 2, retried from its solved neighbour
    # failed next to a solved point: retried once the front has stopped, from another neighbour
    assert run(1) == Status.OK


def test_a_point_that_always_fails_is_tried_twice_from_different_neighbours():
    y, x = np.mgrid[0:50:10, 0:50:10]
    target = 2 * 5 + 4
    sources = []

    def solve(index, initial):
        code = np.zeros(index.size, np.int8)
        if target in index:
            code[list(index).index(target)] = Status.LOW_CORRELATION
            sources.append(float(initial[list(index).index(target), 0]))
        result = initial.copy()
        result[:, 0] = index  # a solved point's u names it: a guess carried from it names its source
        return result, np.full(index.size, 0.9), code, np.zeros(index.size)

    solved = np.zeros(x.shape, bool); solved[2, 2] = True
    status = np.full(x.shape, int(Status.NO_INITIAL_GUESS), np.int8); status[2, 2] = Status.OK
    zncc = np.full(x.shape, np.nan); zncc[2, 2] = 1.0
    params = np.zeros(x.shape + (2,))
    params[..., 0] = np.arange(x.size).reshape(x.shape)
    propagate(x, y, candidates=np.ones(x.shape, bool), solved=solved, attempted=solved.copy(),
              params=params, zncc=zncc, status=status, iterations=np.zeros(x.shape, np.int16),
              solve=solve, layers=1)
    assert status.ravel()[target] == Status.LOW_CORRELATION
    assert len(sources) == 2 and sources[0] != sources[1]


def _planted_copy_pair():
    """A blob pair (integer shift 13, -11 px) whose centre subset is also planted at the top left."""
    reference = blob_image((240, 240), seed=5)
    deformed = blob_image((240, 240), shift=(13.0, -11.0), seed=5)
    # the deformed image of the reference subset around (120, 120) is at (133, 109); copy it to (40, 40)
    deformed[30:51, 30:51] = deformed[99:120, 123:144]
    return reference, deformed


def test_a_larger_seed_window_makes_an_ambiguous_peak_unique():
    reference, deformed = _planted_copy_pair()
    small = global_seed(reference, deformed, 120, 120, subset_size=21)
    # the subset matches the planted copy exactly as well as its true place: no gap
    assert small.window_size == 21 and small.zncc - small.second_zncc < 0.01
    large = global_seed(reference, deformed, 120, 120, subset_size=21, window_size=63)
    assert large.window_size == 63 and large.zncc > 0.99
    assert large.zncc - large.second_zncc > 0.3  # measured gap 0.6 or more
    np.testing.assert_allclose([large.u, large.v], [13.0, -11.0], rtol=0, atol=0.01)
    # near the border the window shrinks to what fits (at least the subset)
    assert global_seed(reference, deformed, 15, 120, subset_size=21, window_size=63).window_size == 31


def test_a_wrong_seed_that_stalls_propagation_is_followed_by_another_round(monkeypatch):
    import dicpipe.correlate.guesses.seeded as seeded
    import dicpipe.correlate.pipeline as pipeline

    reference, deformed = _planted_copy_pair()
    monkeypatch.setattr(seeded, "SEED_WINDOW_FACTOR", 1)  # subset-size seeds: the first is fooled
    options = pipeline.CorrelateOptions(method="basic", subset_size=21, step=20, initial_guess="seeded",
                                        seed_point=(120, 120))
    field = pipeline.correlate_pair(reference, deformed, options)
    tries = field.meta["seed"]["tries"]
    np.testing.assert_allclose([tries[0]["u"], tries[0]["v"]], [-80.0, -80.0], rtol=0, atol=0.5)  # the copy
    assert field.meta["seed"]["rounds"] >= 2 and field.meta["seed"]["rejected"] == 1
    # the same points as from a unique seed (measured 97 of 121 both ways: the top row and the
    # right column leave the image, the planted copy spoils 3 points)
    monkeypatch.setattr(seeded, "SEED_WINDOW_FACTOR", 3)
    unique = pipeline.correlate_pair(reference, deformed, options)
    assert unique.meta["seed"]["rounds"] == 1 and unique.valid.sum() == 97
    assert abs(int(field.valid.sum()) - int(unique.valid.sum())) <= 2
    # Basic DIC (integer peak + quadratic fit): measured largest error 0.083 px
    np.testing.assert_allclose(field.u[field.valid], 13.0, rtol=0, atol=0.15)
    np.testing.assert_allclose(field.v[field.valid], -11.0, rtol=0, atol=0.15)


def test_paper_2000_subset_21_seeded_path_reaches_the_whole_specimen():
    """The study's report: Basic DIC, subset 21, step 32 left 3838 of 3843 points unreached."""
    from dicpipe.correlate.pipeline import CorrelateOptions, correlate_pair
    from dicpipe.simulate.pair import simulate_from_options

    pair = simulate_from_options(preset="paper-2000", seed=0, blur_sigma=0.0)  # `dicpipe simulate --preset paper-2000`
    field = correlate_pair(pair.reference.astype(np.float32), pair.deformed.astype(np.float32),
                           CorrelateOptions(method="basic", subset_size=21, step=32, initial_guess="seeded"))
    seed = field.meta["seed"]["tries"][0]
    assert seed["window_size"] == 63 and seed["status"] == "OK" and seed["zncc"] - seed["second_zncc"] > 0.3
    # measured: 3829 of 3843 valid (14 FIT_NOT_MAXIMUM), no NO_INITIAL_GUESS, mean error 0.086 px
    assert field.valid.sum() >= 3800 and field.meta["status_counts"]["NO_INITIAL_GUESS"] == 0
    truth = pair.field.evaluate(field.x, field.y)
    error = np.hypot(field.u - truth.u, field.v - truth.v)[field.valid]
    assert np.mean(error) < 0.12
