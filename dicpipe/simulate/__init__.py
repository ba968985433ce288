"""The DISTRESS-style simulator: speckle geometry, analytic fields, area-coverage rendering, camera.

Both images of a pair are rendered from the speckle geometry (no image is warped by
interpolation), so the ground truth is exactly the analytic field of
:mod:`dicpipe.simulate.fields`.
"""

from __future__ import annotations

from dicpipe.simulate.fields import FIELD_KEYS, FieldValues, make_field
from dicpipe.simulate.pair import SimulatedPair, dense_truth, minimum_subset_size, simulate_pair
from dicpipe.simulate.presets import PRESETS

__all__ = ["FIELD_KEYS", "FieldValues", "PRESETS", "SimulatedPair", "dense_truth", "make_field",
           "minimum_subset_size", "simulate_pair"]
