"""The maps of a score run: the measured fields, their errors against the truth, the strain.

Which maps, with which titles, statistics and colour kinds; each is drawn by
:func:`dicpipe.drawing.maps.render_map` over the reference image.
"""

from __future__ import annotations

from typing import Iterable

import numpy as np

from dicpipe.drawing.maps import render_map
from dicpipe.fields import DisplacementField, StrainField
from dicpipe.score.report import STRAIN_COMPONENTS, displacement_errors, strain_errors, strain_key


def _stats_line(errors: np.ndarray, units: str, scale: float = 1.0) -> str:
    finite = errors[np.isfinite(errors)] * scale
    if finite.size == 0:
        return "no scored point"
    return (f"mean {finite.mean():.3g}, mean abs {np.abs(finite).mean():.3g}, std {finite.std():.3g}, "
            f"max abs {np.abs(finite).max():.3g} {units}  ({finite.size} points)")


def render_score_maps(result: DisplacementField, truth, *, strains: Iterable[StrainField] = (),
                      reference_image: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """All the maps of a score run: u, v, their errors, e2e, and strain with its error.

    Parameters
    ----------
    result : DisplacementField
    truth : Truth
        As for :func:`dicpipe.score.report.score_field`.
    strains : iterable of StrainField
    reference_image : ndarray, optional

    Returns
    -------
    dict of str to ndarray
        ``u, v, error_u, error_v, error_e2e``, and per strain field
        ``strain_<method>_<exx|eyy|gxy>`` and ``strain_error_<method>_<...>``
        (the error maps only when the truth knows its gradients). BGR uint8.
    """
    errors = displacement_errors(result, truth)
    valid = np.asarray(result.valid, bool)
    common = dict(x=result.x, y=result.y, reference_image=reference_image)
    maps = {
        "u": render_map(result.u, valid, title="u: measured displacement along x (px)", units="px",
                        subtitle=f"{int(valid.sum())} valid points; truth: {truth.description}", **common),
        "v": render_map(result.v, valid, title="v: measured displacement along y, down (px)", units="px",
                        subtitle=f"{int(valid.sum())} valid points; truth: {truth.description}", **common),
        "error_u": render_map(errors["eu"], errors["scored"], title="error in u: measured - true (px)",
                              units="px", kind="diverging", subtitle=_stats_line(errors["eu"], "px"), **common),
        "error_v": render_map(errors["ev"], errors["scored"], title="error in v: measured - true (px)",
                              units="px", kind="diverging", subtitle=_stats_line(errors["ev"], "px"), **common),
        "error_e2e": render_map(errors["e2e"], errors["scored"],
                                title="end-to-end error sqrt(eu^2 + ev^2) (px)", units="px", kind="sequential",
                                subtitle=_stats_line(errors["e2e"], "px"), **common),
    }
    names = {"exx": "exx = du/dx", "eyy": "eyy = dv/dy", "gxy": "gxy = du/dy + dv/dx (engineering)"}
    taken: set[str] = set()
    for strain in strains:
        key = strain_key(strain, taken)
        taken.add(key)
        strain_err = strain_errors(strain, truth)
        common_s = dict(x=strain.x, y=strain.y, reference_image=reference_image)
        for comp in STRAIN_COMPONENTS:
            maps[f"strain_{key}_{comp}"] = render_map(
                getattr(strain, comp) * 1e6, strain.valid, title=f"strain {names[comp]}, method {key}",
                units="microstrain", subtitle=f"window {strain.meta.get('window')}; small strain, image axes",
                **common_s)
            if strain_err is not None:
                maps[f"strain_error_{key}_{comp}"] = render_map(
                    strain_err[comp] * 1e6, np.isfinite(strain_err[comp]),
                    title=f"error in {comp}: measured - true, method {key}", units="microstrain",
                    kind="diverging", subtitle=_stats_line(strain_err[comp], "microstrain", 1e6), **common_s)
    return maps


def render_field_maps(result: DisplacementField, *, strains: Iterable[StrainField] = (),
                      reference_image: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Maps of the measured fields alone (no truth): ``u, v`` and each strain's components.

    For real experiments without ground truth (``dicpipe score RESULT --truth none --maps DIR``).

    Returns
    -------
    dict of str to ndarray
        ``u, v`` and ``strain_<method>_<exx|eyy|gxy>``, BGR uint8.
    """
    valid = np.asarray(result.valid, bool)
    common = dict(x=result.x, y=result.y, reference_image=reference_image)
    subtitle = f"{int(valid.sum())} valid of {valid.size} points; no truth"
    maps = {
        "u": render_map(result.u, valid, title="u: measured displacement along x (px)", units="px",
                        subtitle=subtitle, **common),
        "v": render_map(result.v, valid, title="v: measured displacement along y, down (px)", units="px",
                        subtitle=subtitle, **common),
    }
    names = {"exx": "exx = du/dx", "eyy": "eyy = dv/dy", "gxy": "gxy = du/dy + dv/dx (engineering)"}
    taken: set[str] = set()
    for strain in strains:
        key = strain_key(strain, taken)
        taken.add(key)
        for comp in STRAIN_COMPONENTS:
            maps[f"strain_{key}_{comp}"] = render_map(
                getattr(strain, comp) * 1e6, strain.valid, title=f"strain {names[comp]}, method {key}",
                units="microstrain", subtitle=f"window {strain.meta.get('window')}; small strain, image axes",
                x=strain.x, y=strain.y, reference_image=reference_image)
    return maps


__all__ = ["render_field_maps", "render_score_maps"]
