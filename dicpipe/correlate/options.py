"""The options of :func:`dicpipe.correlate.pipeline.correlate_pair`, made from the settings registry.

Every field, its default, its help and its check are declared once, in
:data:`dicpipe.settings.CORRELATE`; this module adds what the options do beyond being
values (:meth:`CorrelateOptions.resolved`).
"""

from __future__ import annotations

from dataclasses import asdict

from dicpipe.settings import CORRELATE, DEFAULT_TOLERANCE, options_dataclass


@options_dataclass(CORRELATE)
class CorrelateOptions:
    """Options of :func:`~dicpipe.correlate.pipeline.correlate_pair` (the ``dicpipe correlate`` options, same names).

    Built from :data:`dicpipe.settings.CORRELATE`: the ``options`` and ``library``
    settings, with their defaults; creating one checks every value (one-sentence
    :class:`~dicpipe.errors.ParameterError`), so the kernels trust them.
    """

    def resolved(self) -> dict:
        """The options with the defaults of other modules filled in (for ``meta``)."""
        values = asdict(self)
        if values["interpolation"] is None:
            values["interpolation"] = CORRELATE.default("interpolation")
        if values["tolerance"] is None:
            values["tolerance"] = DEFAULT_TOLERANCE
        if values["curvature_correction"] and values["curvature_window"] is None:
            from dicpipe.correlate.curvature import default_window  # SciPy, loaded only when needed

            values["curvature_window"] = default_window(self.subset_size)
        for key in ("roi", "seed_point"):
            if values[key] is not None:
                values[key] = list(values[key])
        return values
