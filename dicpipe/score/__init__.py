"""Scoring a measurement against the truth: metrics, truth descriptions, reports, maps.

- :mod:`dicpipe.score.truth`: the truth at the exact measurement points (sidecars,
  named fields, DIC Challenge tables);
- :mod:`dicpipe.score.metrics`: error statistics (bias, MAE, std, RMS, max, p95,
  the end-to-end point error);
- :mod:`dicpipe.score.report`: :func:`score_field`, the report;
- :mod:`dicpipe.score.table`: the CSV table of reports (fixed columns
  :data:`TABLE_COLUMNS` for any method);
- :mod:`dicpipe.score.noise`: the noise-limited displacement std;
- :mod:`dicpipe.score.challenge`: DIC Challenge metrics (star spatial resolution, MEI,
  noise floor);
- :mod:`dicpipe.score.maps`: which maps of fields and errors a score run draws
  (drawn by :mod:`dicpipe.drawing.maps`);
- :mod:`dicpipe.score.run`: :func:`run_score`, one ``dicpipe score`` run (outputs checked
  first, report, maps and table row written).
"""

from __future__ import annotations

from dicpipe.score.report import SCORE_SCHEMA, score_field
from dicpipe.score.run import ScoreRun, run_score
from dicpipe.score.table import TABLE_COLUMNS, TABLE_SCHEMA, append_row, check_table, flatten_report
from dicpipe.score.truth import Truth, TruthValues, affine_truth, read_truth

__all__ = ["SCORE_SCHEMA", "TABLE_COLUMNS", "TABLE_SCHEMA", "ScoreRun", "Truth", "TruthValues", "affine_truth",
           "append_row", "check_table", "flatten_report", "read_truth", "run_score", "score_field"]
