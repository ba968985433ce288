"""The DISTRESS-style simulator: speckle geometry, analytic fields, area-coverage rendering, camera.

Both images of a pair are rendered from the speckle geometry (no image is warped by
interpolation), so the ground truth is exactly the analytic field of
:mod:`dicpipe.simulate.fields`.

The names are imported on first use, so that importing a light submodule (e.g.
:mod:`dicpipe.simulate.presets` for ``dicpipe simulate --help``) loads no SciPy.
"""

from __future__ import annotations

import importlib

_API = {
    "FIELD_KEYS": "dicpipe.simulate.fields",
    "FieldValues": "dicpipe.simulate.fields",
    "make_field": "dicpipe.simulate.fields",
    "SimulatedPair": "dicpipe.simulate.pair",
    "dense_truth": "dicpipe.simulate.pair",
    "minimum_subset_size": "dicpipe.simulate.pair",
    "simulate_pair": "dicpipe.simulate.pair",
    "simulate_from_options": "dicpipe.simulate.pair",
    "SpeckleOptions": "dicpipe.simulate.pair",
    "Camera": "dicpipe.simulate.camera",
    "PRESETS": "dicpipe.simulate.presets",
}

__all__ = sorted(_API)


def __getattr__(name: str):
    if name in _API:
        return getattr(importlib.import_module(_API[name]), name)
    msg = f"module 'dicpipe.simulate' has no attribute {name!r}"
    raise AttributeError(msg)
