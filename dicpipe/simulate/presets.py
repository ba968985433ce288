"""Presets for ``simulate``: the DISTRESS paper's three image sets, and the option defaults.

``paper-500``, ``paper-1000`` and ``paper-2000`` are the paper's square images of
500, 1000 and 2000 px, with speckle size and spacing ``r_d = r_a = 0.01`` of the
specimen length and the end-loaded cantilever (Hassan, Dyskin & MacNish, DISTRESS).
Explicitly given options override a preset's values; the preset overrides the
defaults.
"""

from __future__ import annotations

from typing import Any, Mapping

from dicpipe.errors import ParameterError

# Every option of simulate_pair that a preset may set, with its default.
DEFAULTS: dict[str, Any] = {
    "width": 500,
    "height": None,  # None: square, the width
    "field": "translation",
    "speckle_size": 0.01,
    "speckle_spacing": 0.01,
}

PRESETS: dict[str, dict[str, Any]] = {
    "paper-500": {"width": 500, "height": 500, "speckle_size": 0.01, "speckle_spacing": 0.01,
                  "field": "cantilever"},
    "paper-1000": {"width": 1000, "height": 1000, "speckle_size": 0.01, "speckle_spacing": 0.01,
                   "field": "cantilever"},
    "paper-2000": {"width": 2000, "height": 2000, "speckle_size": 0.01, "speckle_spacing": 0.01,
                   "field": "cantilever"},
}


def resolve_preset(preset: str | None, given: Mapping[str, Any]) -> dict[str, Any]:
    """Merge defaults, a preset and the explicitly given options (None = not given).

    Raises
    ------
    ParameterError
        For an unknown preset name.
    """
    resolved = dict(DEFAULTS)
    if preset is not None:
        if preset not in PRESETS:
            msg = f"Unknown preset {preset!r}; choose one of {', '.join(PRESETS)}."
            raise ParameterError(msg)
        resolved.update(PRESETS[preset])
    for key, value in given.items():
        if value is not None:
            resolved[key] = value
    if given.get("width") is not None and given.get("height") is None:
        resolved["height"] = None  # a width alone means a square image
    if resolved["height"] is None:
        resolved["height"] = resolved["width"]
    return resolved
