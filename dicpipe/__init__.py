"""dicpipe: an open, scriptable Digital Image Correlation pipeline.

Stages (each also a file-to-file command of the ``dicpipe`` CLI):

- :func:`simulate_pair` renders speckle image pairs with an exact ground truth
  (the DISTRESS simulator of Hassan, Dyskin & MacNish);
- :func:`correlate_pair` measures displacement (Basic DIC, Extended DIC);
- :func:`compute_strain` turns displacement into strain;
- :func:`score_field` scores a measurement against the truth.

The names are imported on first use, so ``import dicpipe`` stays light.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

_API = {
    "simulate_pair": "dicpipe.simulate",
    "correlate_pair": "dicpipe.correlate",
    "CorrelateOptions": "dicpipe.correlate",
    "compute_strain": "dicpipe.strain",
    "score_field": "dicpipe.score.report",
    "read_truth": "dicpipe.score.truth",
}

__all__ = ["__version__", *_API]


def __getattr__(name: str):
    if name in _API:
        return getattr(importlib.import_module(_API[name]), name)
    msg = f"module 'dicpipe' has no attribute {name!r}"
    raise AttributeError(msg)
