"""Simulated pairs for the initial-guess strategy tests (dicpipe/correlate/guesses/).

Each pair is made once per test session (the simulator is exact and deterministic).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from dicpipe.correlate.pipeline import CorrelateOptions, prepare_guess_state
from dicpipe.simulate.pair import simulate_from_options

WIDTH = 200


@lru_cache(maxsize=None)
def pair(field: str, **params: float) -> tuple[np.ndarray, np.ndarray]:
    """Reference and deformed image (float32) of a ``field`` on a 200 px speckle pattern."""
    simulated = simulate_from_options(width=WIDTH, field=field, field_params=params, speckle_size=0.025,
                              speckle_spacing=0.025, blur_sigma=0.8, seed=3)
    return simulated.reference.astype(np.float32), simulated.deformed.astype(np.float32)


def state(field: str, *, method: str = "extended", step: int = 10, **params: float):
    """A fresh :class:`~dicpipe.correlate.guesses.state.GuessState` of ``pair(field, **params)``."""
    reference, deformed = pair(field, **params)
    options = CorrelateOptions(method=method, step=step, subset_size=21)
    return prepare_guess_state(reference, deformed, options)[0]
