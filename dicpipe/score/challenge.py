"""DIC Challenge metrics: noise floor, bias, spatial resolution on the Star images, MEI.

The DIC Challenge 2.0 "Star" images (Reu et al. 2022) impose a vertical sinusoid whose
period grows linearly with the column::

    p(x) = p0 + slope * x                                   (px)
    displacement stars (1, 2, 5):  v = A cos(2 pi (y - y0) / p(x)),            A = 0.5 px
    strain stars (3, 4, 6):        v = (A p(x) / 2 pi) sin(2 pi (y - y0) / p(x)),
                                   dv/dy = A cos(2 pi (y - y0) / p(x)),        A = 0.05

so the quantity ``q`` that is scored (``v`` for a displacement star, ``dv/dy`` for a
strain star) is ``A cos(2 pi (y - y0) / p(x))`` in both cases, and its true amplitude
along the centre row ``y = y0`` is ``A`` at every column. A subset (or a strain window)
of finite size attenuates short periods; the curve of measured over true amplitude
against the period, read from large periods toward small, falls below 1.

What is computed here (:func:`star_amplitude_curve`, :func:`spatial_resolution`,
:func:`star_challenge`):

* **measured amplitude** at each grid column ``x_j``: the least-squares amplitude
  ``a_j = sum(q c) / sum(c^2)``, ``c = cos(2 pi (y - y0) / p(x))``, over the valid
  points of that column within a quarter period of the centre row
  (``|y - y0| <= band * p(x_j)``, ``band = 0.25`` by default: the crest of the wave,
  where ``c`` goes from 1 to 0). With one point on the centre row this is the value
  there; more rows average the noise. Optionally the amplitudes are averaged over
  ``smooth`` neighbouring columns.
* **spatial resolution**: scanning the columns from the largest period toward the
  smallest, the period at which ``a_j / A`` first falls below ``threshold`` (0.9: the
  Challenge's 10 % amplitude loss), linearly interpolated between the last column at
  or above it and the first below it. None when the curve never falls below the
  threshold (the resolution is finer than the smallest period measured) or is below it
  already at the largest period.
* **noise floor**: the standard deviation of ``q`` measured on a pair of images of the
  same pattern without motion (Star 2's noise-floor image against its reference), or,
  when no such pair is given, the standard deviation of the residual ``q - a_j c`` of
  the per-column fits over the columns of the largest periods (``p >= 0.8 p_max``),
  where attenuation is small; the report says which.
* **MEI** (metrological efficiency indicator): ``noise floor x spatial resolution``
  for a displacement star (px x px), ``noise floor x spatial resolution^2`` for a
  strain star (strain x px^2). Both products are, to first order, independent of the
  subset or window size for a given method and images (the displacement noise of a
  subset of side d falls as 1/d, the strain noise as 1/d^2, and the resolution grows as
  d), so a smaller MEI means a better compromise between noise and resolution
  (Grédiac, Blaysat & Sur, Exp. Mech. 57 (2017) 871, doi:10.1007/s11340-017-0279-x;
  adopted by the DIC Challenge 2.0). This is the definition implemented; the
  Challenge's own processing (which noise image, which rows) may differ in detail.

:func:`noise_floor_block` gives the Challenge 1.0 style bias and noise floor of a
result whose truth is a rigid shift (Sample 3's zero-shift frame, or a noise-floor pair).

References
----------
P.L. Reu et al., "DIC Challenge 2.0: Developing Images and Guidelines for Evaluating
Accuracy and Resolution of 2D Analyses: Focus on the Metrological Efficiency Indicator",
Exp. Mech. 62 (2022) 639-654, doi:10.1007/s11340-021-00806-6.
P.L. Reu et al., "DIC Challenge: Developing Images and Guidelines for Evaluating Accuracy
and Resolution of 2D Analyses", Exp. Mech. 58 (2018) 1067-1099, doi:10.1007/s11340-017-0349-0.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np

from dicpipe.errors import ParameterError
from dicpipe.fields import DisplacementField, StrainField
from dicpipe.score.report import displacement_errors
from dicpipe.score.truth import _meta_size
from dicpipe.strain import compute_strain

CHALLENGE_NAMES = ("star-displacement", "star-strain", "noise-floor")
# period laws of the Star images by image width, as published with the DIC Challenge 2.0 Star images
# (Reu et al. 2022, the module references)
STAR_PERIOD_LAWS = {2000: (10.0, 0.07), 4000: (10.0, 0.0725)}
STAR_AMPLITUDES = {"displacement": 0.5, "strain": 0.05}
LARGE_PERIOD_FRACTION = 0.8

MEI_DEFINITIONS = {
    "displacement": "mei = noise_floor (px) x spatial_resolution_px (px); units px^2",
    "strain": "mei = noise_floor (strain) x spatial_resolution_px^2 (px^2); units px^2",
}


@dataclass(frozen=True)
class StarSpec:
    """The imposed field of a DIC Challenge 2.0 Star image and how to read it.

    Attributes
    ----------
    kind : {"displacement", "strain"}
        The scored quantity is ``v`` (displacement star) or ``dv/dy`` (strain star).
    amplitude : float
        True amplitude ``A`` of that quantity (0.5 px; 0.05).
    period_offset, period_slope : float
        ``p(x) = period_offset + period_slope * x`` (px).
    centre_row : float
        ``y0``, the row of the wave's crest (250 for the 501-row Stars).
    band : float
        Rows within ``band * p(x)`` of ``y0`` enter each column's amplitude fit.
    threshold : float
        Amplitude ratio that defines the spatial resolution (0.9).
    smooth : int
        Number of neighbouring grid columns whose amplitudes are averaged (1: none).
    """

    kind: Literal["displacement", "strain"]
    amplitude: float
    period_offset: float = 10.0
    period_slope: float = 0.07
    centre_row: float = 250.0
    band: float = 0.25
    threshold: float = 0.9
    smooth: int = 1

    def period(self, x: np.ndarray) -> np.ndarray:
        """The local period ``p(x)`` (px)."""
        return self.period_offset + self.period_slope * np.asarray(x, dtype=np.float64)

    def truth(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The true scored quantity ``A cos(2 pi (y - y0) / p(x))`` at the points."""
        return self.amplitude * np.cos(2.0 * np.pi * (np.asarray(y, float) - self.centre_row) / self.period(x))


def parse_challenge(spec: str, *, image_width: int | None = None) -> tuple[str, StarSpec | None]:
    """Read a ``--challenge`` option: a name and optional ``key=value`` settings.

    ``star-displacement`` or ``star-strain`` (settings ``amplitude, p0, slope, y0, band,
    threshold, smooth``; the period law defaults to the Star images' law for the image
    width, 2000 or 4000 px) or ``noise-floor`` (no settings).

    Returns
    -------
    (name, StarSpec or None)

    Raises
    ------
    ParameterError
        For an unknown name or key, a value that is not a number, or a star whose period
        law cannot be told from the image width.
    """
    parts = [p.strip() for p in str(spec).split(",") if p.strip()]
    name = parts[0].lower() if parts else ""
    if name not in CHALLENGE_NAMES:
        msg = f"Unknown --challenge {spec!r}: use one of {', '.join(CHALLENGE_NAMES)} (star-* may add ,key=value)."
        raise ParameterError(msg)
    settings: dict[str, float] = {}
    keys = {"amplitude": "amplitude", "p0": "period_offset", "slope": "period_slope", "y0": "centre_row",
            "band": "band", "threshold": "threshold", "smooth": "smooth"}
    for part in parts[1:]:
        key, sep, value = part.partition("=")
        key = key.strip().lower()
        if name == "noise-floor" or not sep or key not in keys:
            allowed = "no settings" if name == "noise-floor" else ", ".join(keys)
            msg = f"Bad --challenge setting {part!r} for {name}: it takes {allowed} (key=value)."
            raise ParameterError(msg)
        try:
            settings[keys[key]] = float(value)
        except ValueError:
            msg = f"--challenge setting {key}={value!r} is not a number."
            raise ParameterError(msg) from None
    if name == "noise-floor":
        return name, None
    kind = "displacement" if name == "star-displacement" else "strain"
    if "period_offset" not in settings or "period_slope" not in settings:
        law = STAR_PERIOD_LAWS.get(int(image_width)) if image_width else None
        if law is None:
            msg = (f"--challenge {name}: the period law of a {image_width or 'unknown'} px wide image is not known; "
                   f"give it, e.g. {name},p0=10,slope=0.07.")
            raise ParameterError(msg)
        settings.setdefault("period_offset", law[0])
        settings.setdefault("period_slope", law[1])
    settings.setdefault("amplitude", STAR_AMPLITUDES[kind])
    smooth = settings.pop("smooth", 1.0)
    if smooth < 1 or smooth != int(smooth):
        msg = f"--challenge smooth={smooth:g}: give a whole number of columns >= 1."
        raise ParameterError(msg)
    star = StarSpec(kind=kind, smooth=int(smooth), **settings)
    if not (0 < star.band <= 0.5) or not (0 < star.threshold < 1) or star.amplitude == 0:
        msg = "--challenge: band must be in (0, 0.5], threshold in (0, 1) and amplitude non-zero."
        raise ParameterError(msg)
    return name, star


def _columns(x: np.ndarray) -> np.ndarray:
    """Distinct column positions of a grid (median x of each grid column)."""
    x = np.asarray(x, float)
    if x.ndim == 2:
        with np.errstate(all="ignore"):
            return np.nanmedian(np.where(np.isfinite(x), x, np.nan), axis=0)
    return np.unique(x[np.isfinite(x)])


def star_amplitude_curve(x: np.ndarray, y: np.ndarray, values: np.ndarray, valid: np.ndarray,
                         star: StarSpec) -> dict[str, np.ndarray]:
    """Measured against true amplitude of the star's wave at each grid column.

    Parameters
    ----------
    x, y : ndarray
        Point positions, grid arrays of shape ``(n_rows, n_cols)`` (x constant down a column).
    values : ndarray
        The measured quantity at the points: ``v`` for a displacement star, ``dv/dy`` for
        a strain star.
    valid : ndarray of bool
        Points to use (also finite values only).
    star : StarSpec

    Returns
    -------
    dict of ndarray
        Per grid column, sorted by period: ``x, period, true_amplitude, measured_amplitude,
        ratio`` (measured / true; NaN where no point was usable) and ``n_points``;
        ``residual_std`` of the per-column fit at each column (NaN with fewer than 2 points).

    Notes
    -----
    ``measured_amplitude = sum(q c) / sum(c^2)`` with ``c = cos(2 pi (y - y0) / p(x))``
    over the valid points with ``|y - y0| <= band p(x)`` (see the module docstring).
    """
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    q = np.asarray(values, float)
    ok = np.asarray(valid, bool) & np.isfinite(q) & np.isfinite(x) & np.isfinite(y)
    if x.ndim != 2:
        msg = "star_amplitude_curve needs grid arrays (n_rows, n_cols) of x, y and values."
        raise ParameterError(msg)
    columns = _columns(x)
    period = star.period(columns)
    phase = 2.0 * np.pi * (y - star.centre_row) / star.period(x)
    basis = np.cos(phase)
    in_band = ok & (np.abs(y - star.centre_row) <= star.band * star.period(x))
    n_points = in_band.sum(axis=0)
    numerator = np.where(in_band, q * basis, 0.0).sum(axis=0)
    denominator = np.where(in_band, basis * basis, 0.0).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        measured = np.where(denominator > 1e-12, numerator / np.where(denominator > 1e-12, denominator, 1.0), np.nan)
        residual = np.where(in_band, q - measured[None, :] * basis, 0.0)
        residual_std = np.where(n_points >= 2, np.sqrt((residual ** 2).sum(axis=0) / np.maximum(n_points - 1, 1)),
                                np.nan)
    if star.smooth > 1:
        half = star.smooth // 2
        finite = np.isfinite(measured)
        kernel = np.ones(2 * half + 1)
        sums = np.convolve(np.where(finite, measured, 0.0), kernel, mode="same")
        counts = np.convolve(finite.astype(float), kernel, mode="same")
        measured = np.where(finite & (counts > 0), sums / np.maximum(counts, 1), np.nan)
    order = np.argsort(period)
    true_amplitude = np.full(columns.shape, float(star.amplitude))
    return {
        "x": columns[order],
        "period": period[order],
        "true_amplitude": true_amplitude[order],
        "measured_amplitude": measured[order],
        "ratio": measured[order] / star.amplitude,
        "n_points": n_points[order].astype(np.int64),
        "residual_std": residual_std[order],
    }


def spatial_resolution(period: np.ndarray, ratio: np.ndarray, *, threshold: float = 0.9) -> float | None:
    """The period at which the amplitude ratio first falls below ``threshold``, from large periods down.

    Parameters
    ----------
    period : ndarray
        Periods of the columns (any order).
    ratio : ndarray
        Measured / true amplitude at those periods (NaN columns are skipped).
    threshold : float

    Returns
    -------
    float or None
        The crossing, linearly interpolated in period between the last column at or above
        the threshold and the first below it; None if the ratio is below the threshold
        already at the largest period, or never falls below it.

    Examples
    --------
    >>> spatial_resolution(np.array([10.0, 20.0, 30.0]), np.array([0.5, 0.8, 1.0]))
    25.0
    """
    period = np.asarray(period, float)
    ratio = np.asarray(ratio, float)
    keep = np.isfinite(period) & np.isfinite(ratio)
    period, ratio = period[keep], ratio[keep]
    order = np.argsort(period)[::-1]
    period, ratio = period[order], ratio[order]
    if period.size == 0 or ratio[0] < threshold:
        return None
    below = np.flatnonzero(ratio < threshold)
    if below.size == 0:
        return None
    j = int(below[0])
    p_hi, r_hi, p_lo, r_lo = period[j - 1], ratio[j - 1], period[j], ratio[j]
    t = (r_hi - threshold) / (r_hi - r_lo)
    return float(p_hi + t * (p_lo - p_hi))


def _std(values: np.ndarray) -> float | None:
    values = np.asarray(values, float)
    values = values[np.isfinite(values)]
    return float(np.std(values, ddof=1)) if values.size >= 2 else None


def _star_quantity(result: DisplacementField, star: StarSpec, strain: StrainField | None) -> tuple[np.ndarray,
                                                                                                    np.ndarray, str]:
    if star.kind == "displacement":
        return result.v, np.asarray(result.valid, bool), "v (px), the result's displacement"
    if strain is not None:
        return (strain.eyy, np.asarray(strain.valid, bool),
                f"eyy = dv/dy from the strain file (method {strain.meta.get('method')}, "
                f"window {strain.meta.get('window')})")
    if result.gradients is None or "dvdy" not in result.gradients:
        msg = ("--challenge star-strain needs dv/dy: give a strain file (--strain) or a result of Extended DIC "
               "(which has gradients).")
        raise ParameterError(msg)
    return result.gradients["dvdy"], np.asarray(result.valid, bool), "dv/dy, the result's raw Extended DIC gradients"


def star_challenge(result: DisplacementField, star: StarSpec, *, strain: StrainField | None = None,
                   noise_result: DisplacementField | None = None) -> dict[str, Any]:
    """Spatial resolution, noise floor and MEI of a result on a DIC Challenge 2.0 Star image.

    Parameters
    ----------
    result : DisplacementField
        The measurement on the star pair (a band of rows around ``y0`` is enough).
    star : StarSpec
        The imposed wave (:func:`parse_challenge`).
    strain : StrainField, optional
        For a strain star: the strain whose ``eyy`` is scored (default: the result's
        Extended DIC ``dvdy``).
    noise_result : DisplacementField, optional
        A measurement between two images of the pattern without motion (Star 2's
        noise-floor image against its reference). For a strain star its strain is computed
        with the method and window of ``strain`` (or its raw gradients).

    Returns
    -------
    dict
        The report's ``challenge`` block: ``name, kind, quantity, amplitude, period_law,
        centre_row, band, threshold, smooth, spatial_resolution_px, noise_floor,
        noise_floor_source, mei, mei_definition, curve`` (lists ``x, period,
        true_amplitude, measured_amplitude, ratio, n_points``) and ``notes``.

    Raises
    ------
    ParameterError
        For a strain star without any dv/dy, or no usable point near the centre row.

    References
    ----------
    Reu et al., Exp. Mech. 62 (2022) 639, doi:10.1007/s11340-021-00806-6; Grédiac, Blaysat
    & Sur, Exp. Mech. 57 (2017) 871, doi:10.1007/s11340-017-0279-x.
    """
    values, valid, quantity = _star_quantity(result, star, strain)
    grid_x = strain.x if (strain is not None and star.kind == "strain") else result.x
    grid_y = strain.y if (strain is not None and star.kind == "strain") else result.y
    curve = star_amplitude_curve(grid_x, grid_y, values, valid, star)
    usable = np.isfinite(curve["ratio"])
    if not usable.any():
        msg = (f"No valid point of the result lies within {star.band:g} periods of the star's centre row "
               f"y = {star.centre_row:g}: measure a band of rows around it (e.g. --roi 0,190,W,311).")
        raise ParameterError(msg)
    notes: list[str] = []
    resolution = spatial_resolution(curve["period"], curve["ratio"], threshold=star.threshold)
    periods = curve["period"][usable]
    if resolution is None:
        ratios = curve["ratio"][usable]
        if ratios[np.argmax(periods)] < star.threshold:
            notes.append(f"the amplitude is below {star.threshold:g} of the truth already at the largest period "
                         f"measured ({periods.max():.4g} px): spatial resolution not reached")
        else:
            notes.append(f"the amplitude never falls below {star.threshold:g} of the truth down to the smallest "
                         f"period measured ({periods.min():.4g} px): spatial resolution finer than that")
    noise_floor, noise_source, noise_extra = _star_noise_floor(curve, star, strain, noise_result)
    mei = None
    if noise_floor is not None and resolution is not None:
        mei = noise_floor * resolution if star.kind == "displacement" else noise_floor * resolution ** 2
    block: dict[str, Any] = {
        "name": f"DIC Challenge 2.0 star ({star.kind})",
        "kind": star.kind,
        "quantity": quantity,
        "amplitude": star.amplitude,
        "period_law": f"p(x) = {star.period_offset:g} + {star.period_slope:g} x px",
        "centre_row": star.centre_row,
        "band": star.band,
        "threshold": star.threshold,
        "smooth": star.smooth,
        "spatial_resolution_px": resolution,
        "noise_floor": noise_floor,
        "noise_floor_units": "px" if star.kind == "displacement" else "strain",
        "noise_floor_source": noise_source,
        **noise_extra,
        "mei": mei,
        "mei_definition": MEI_DEFINITIONS[star.kind],
        "spatial_resolution_definition": (
            f"the period at which the measured amplitude (least-squares fit of A cos(2 pi (y - y0)/p(x)) over the "
            f"valid points within {star.band:g} p(x) of y0, per grid column) first falls below {star.threshold:g} "
            f"of the truth, scanning from large periods toward small (Reu et al. 2022)"),
        "curve": {key: [None if not math.isfinite(float(v)) else float(v) for v in curve[key]]
                  for key in ("x", "period", "true_amplitude", "measured_amplitude", "ratio")},
        "notes": notes,
    }
    block["curve"]["n_points"] = [int(n) for n in curve["n_points"]]
    block["spec"] = asdict(star)
    return block


def _star_noise_floor(curve, star: StarSpec, strain: StrainField | None,
                      noise_result: DisplacementField | None) -> tuple[float | None, str, dict[str, Any]]:
    if noise_result is not None:
        valid = np.asarray(noise_result.valid, bool)
        extra = {"noise_floor_n_points": int(valid.sum())}
        if star.kind == "displacement":
            extra["noise_floor_u"] = _std(noise_result.u[valid])
            extra["noise_bias_u"] = float(np.nanmean(noise_result.u[valid])) if valid.any() else None
            extra["noise_bias_v"] = float(np.nanmean(noise_result.v[valid])) if valid.any() else None
            return (_std(noise_result.v[valid]), "std of v on the noise-floor pair (truth u = v = 0), over its "
                    "valid points", extra)
        if strain is not None:
            noise_strain = compute_strain(noise_result, method=strain.meta.get("method", "gradients"),
                                          window=strain.meta.get("window"))
        else:
            noise_strain = compute_strain(noise_result, method="gradients")
        ok = np.asarray(noise_strain.valid, bool)
        extra["noise_floor_n_points"] = int(ok.sum())
        return (_std(noise_strain.eyy[ok]), "std of eyy on the noise-floor pair (truth 0), same strain method",
                extra)
    usable = np.isfinite(curve["residual_std"])
    if not usable.any():
        return None, "not computed: no column with 2 or more points near the centre row", {}
    large = usable & (curve["period"] >= LARGE_PERIOD_FRACTION * curve["period"][usable].max())
    residual_var = np.nansum(curve["residual_std"][large] ** 2 * (curve["n_points"][large] - 1))
    dof = np.sum(curve["n_points"][large] - 1)
    value = float(np.sqrt(residual_var / dof)) if dof > 0 else None
    return (value, f"std of the residual of the per-column amplitude fits over the columns with p >= "
                   f"{LARGE_PERIOD_FRACTION:g} p_max (no noise-floor pair given)",
            {"noise_floor_n_points": int(np.sum(curve["n_points"][large]))})


def noise_floor_block(errors_u: np.ndarray, errors_v: np.ndarray) -> dict[str, Any]:
    """Bias and noise floor of a result whose truth is a rigid motion (Challenge 1.0 style).

    Parameters
    ----------
    errors_u, errors_v : ndarray
        ``measured - true`` at the scored points (NaN elsewhere).

    Returns
    -------
    dict
        ``name, bias_u, bias_v, noise_floor_u, noise_floor_v`` (std, px), ``noise_floor``
        (``sqrt((std_u^2 + std_v^2) / 2)``, px), ``n_points`` and the definition.

    References
    ----------
    Reu et al., Exp. Mech. 58 (2018) 1067, doi:10.1007/s11340-017-0349-0 (Sample 3: bias
    and noise floor on rigid sub-pixel shifts).
    """
    eu = np.asarray(errors_u, float)
    ev = np.asarray(errors_v, float)
    ok = np.isfinite(eu) & np.isfinite(ev)
    std_u, std_v = _std(eu[ok]), _std(ev[ok])
    return {
        "name": "noise floor and bias (rigid motion)",
        "bias_u": float(eu[ok].mean()) if ok.any() else None,
        "bias_v": float(ev[ok].mean()) if ok.any() else None,
        "noise_floor_u": std_u,
        "noise_floor_v": std_v,
        "noise_floor": (math.sqrt((std_u ** 2 + std_v ** 2) / 2.0) if std_u is not None and std_v is not None
                        else None),
        "n_points": int(ok.sum()),
        "definition": "bias = mean of measured - true; noise floor = its std (ddof 1); noise_floor = "
                      "sqrt((std_u^2 + std_v^2)/2), px",
    }


def score_challenge(spec: str, result: DisplacementField, *, truth=None, strains=(),
                    noise_result: DisplacementField | None = None, image_width: int | None = None) -> dict[str, Any]:
    """The report's ``challenge`` block for a ``--challenge`` option (:func:`parse_challenge`).

    Parameters
    ----------
    spec : str
        ``star-displacement[,key=value...]``, ``star-strain[,...]`` or ``noise-floor``.
    result : DisplacementField
    truth : Truth, optional
        Needed by ``noise-floor`` (the rigid motion the errors are taken against).
    strains : iterable of StrainField
        For ``star-strain``: the first one's ``eyy`` is scored (default: the result's gradients).
    noise_result : DisplacementField, optional
        For the stars: the measurement on a noise-floor pair (see :func:`star_challenge`).
    image_width : int, optional
        Width of the correlated images (chooses the Star period law).

    Returns
    -------
    dict
    """
    if image_width is None:
        size = _meta_size(result.meta)
        image_width = size[0] if size else None
    name, star = parse_challenge(spec, image_width=image_width)
    if name == "noise-floor":
        if noise_result is not None:
            msg = "--noise-floor goes with --challenge star-*; for noise-floor, score the noise pair itself."
            raise ParameterError(msg)
        if truth is None:
            msg = "--challenge noise-floor needs a --truth (the rigid motion, e.g. translation:u=0,v=0)."
            raise ParameterError(msg)
        errors = displacement_errors(result, truth)
        return noise_floor_block(errors["eu"][errors["scored"]], errors["ev"][errors["scored"]])
    strain_list = list(strains)
    block = star_challenge(result, star, strain=strain_list[0] if strain_list else None, noise_result=noise_result)
    if truth is not None:
        difference = _truth_difference(truth, result, star)
        block["truth_difference"] = difference
        if difference is None:
            block["notes"].append(f"the --truth gives no {'v' if star.kind == 'displacement' else 'dv/dy'} to "
                                  f"compare with the star's law; the challenge uses the law ({block['period_law']})")
        elif difference > 1e-6 * abs(star.amplitude):
            block["notes"].append(f"the --truth differs from the star's law ({block['period_law']}, amplitude "
                                  f"{star.amplitude:g}) by up to {difference:.3g} at the result's points: check the "
                                  f"--challenge settings")
    return block


def _truth_difference(truth, result: DisplacementField, star: StarSpec) -> float | None:
    """Largest |truth - star law| of the scored quantity over the result's finite points (None if unknown)."""
    finite = np.isfinite(result.x) & np.isfinite(result.y)
    if not finite.any():
        return None
    x, y = result.x[finite], result.y[finite]
    values = truth.evaluate(x, y)
    if star.kind == "displacement":
        quantity = values.v
    elif values.gradients is not None and "dvdy" in values.gradients:
        quantity = values.gradients["dvdy"]
    else:
        return None
    difference = np.abs(np.asarray(quantity, float) - star.truth(x, y))
    return float(np.nanmax(difference)) if np.isfinite(difference).any() else None


__all__ = ["CHALLENGE_NAMES", "MEI_DEFINITIONS", "STAR_PERIOD_LAWS", "StarSpec", "noise_floor_block",
           "parse_challenge", "score_challenge", "spatial_resolution", "star_amplitude_curve", "star_challenge"]
