"""Correlation: measure displacement between a reference and a deformed image.

- :mod:`~dicpipe.correlate.grid`: points of interest (pure geometry);
- :mod:`~dicpipe.correlate.zncc`: Basic DIC (integer ZNCC search, quadratic peak fit);
- :mod:`~dicpipe.correlate.interp` and :mod:`~dicpipe.correlate.icgn`: Extended DIC;
- :mod:`~dicpipe.correlate.seeds`: initial guesses (global seed, reliability-guided propagation);
- :mod:`~dicpipe.correlate.pipeline`: :func:`correlate_pair`, all of it from two arrays.
- :mod:`~dicpipe.correlate.features`: a global affine initial guess from matched ORB keypoints;
- :mod:`~dicpipe.correlate.sequence`: :func:`correlate_sequence` (fixed, incremental, every:N) and
  :func:`accumulate` (increments composed back to the first reference).
"""

from dicpipe.correlate.pipeline import CorrelateOptions, correlate_pair

__all__ = ["CorrelateOptions", "correlate_pair"]
