"""Score a displacement field (and strain fields) against the truth: the report.

:func:`score_field` evaluates the truth at the exact measurement points of a
result, computes the error statistics of :mod:`dicpipe.score.metrics` for u, v,
the end-to-end error and each strain field, reads the cost from the result's meta
and, given the reference image, the noise-limited displacement std
(:mod:`dicpipe.score.noise`). The report is a JSON-ready dict, schema
``dicpipe.score/1``; :mod:`dicpipe.score.table` turns it into one row of a CSV table
for parameter sweeps. :func:`summarise_field` gives the statistics of a result
without a truth.
"""

from __future__ import annotations

import json
import math
from typing import Any, Iterable

import numpy as np

from dicpipe import __version__
from dicpipe.errors import SidecarError
from dicpipe.fields import DisplacementField, StrainField
from dicpipe.score.metrics import ERROR_STATS, end_to_end_statistics, error_statistics, status_counts, status_legend
from dicpipe.score.noise import estimate_noise_from_pair, estimate_noise_sigma, predicted_displacement_std
from dicpipe.score.truth import Truth, _meta_size, truth_summary
from dicpipe.strain import compute_strain

SCORE_SCHEMA = "dicpipe.score/1"
STRAIN_COMPONENTS = ("exx", "eyy", "gxy")
RUN_PARAMETERS = ("image_width", "image_height", "subset_size", "step", "method", "interpolation", "noise_sigma")


def _meta_value(meta: dict, *keys: str) -> Any:
    """The first of ``keys`` found in meta or in its ``parameters``/``options``/``settings`` dicts."""
    sources = [meta] + [meta[k] for k in ("parameters", "params", "options", "settings", "config")
                        if isinstance(meta.get(k), dict)]
    for key in keys:
        for source in sources:
            if key in source and source[key] is not None:
                return source[key]
    return None


def _number_or_none(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def truth_strain(values, measure: str = "small") -> dict[str, np.ndarray] | None:
    """``exx, eyy, gxy`` of a :class:`~dicpipe.score.truth.TruthValues` (None without gradients).

    ``measure``: the strain file's (``meta["measure"]``), so that a Green-Lagrange or Hencky
    file is scored against the same measure of the truth (dicpipe.strain.strain_of_measure).
    """
    if values.gradients is None:
        return None
    g = values.gradients
    if measure != "small":
        from dicpipe.strain import strain_of_measure

        exx, eyy, gxy = strain_of_measure(measure, g["dudx"], g["dudy"], g["dvdx"], g["dvdy"])
        return {"exx": exx, "eyy": eyy, "gxy": gxy}
    return {"exx": g["dudx"], "eyy": g["dvdy"], "gxy": g["dudy"] + g["dvdx"]}


def displacement_errors(result: DisplacementField, truth: Truth) -> dict[str, np.ndarray]:
    """Per-point errors ``eu, ev, e2e`` (NaN where not scored) and the truth ``u, v``.

    The truth is evaluated at the result's exact point positions ``(x, y)``.
    """
    values = truth.evaluate(result.x, result.y)
    scored = np.asarray(result.valid, bool) & np.isfinite(result.u) & np.isfinite(result.v)
    scored &= np.isfinite(values.u) & np.isfinite(values.v)
    eu = np.where(scored, result.u - values.u, np.nan)
    ev = np.where(scored, result.v - values.v, np.nan)
    return {"eu": eu, "ev": ev, "e2e": np.hypot(eu, ev), "u_true": values.u, "v_true": values.v,
            "scored": scored, "values": values}


def strain_errors(strain: StrainField, truth: Truth) -> dict[str, np.ndarray] | None:
    """Per-point strain errors ``exx, eyy, gxy`` against the truth's analytic strain (None if unknown)."""
    if not truth.has_gradients:
        return None
    true = truth_strain(truth.evaluate(strain.x, strain.y), strain.meta.get("measure", "small"))
    if true is None:
        return None
    out = {}
    for name in STRAIN_COMPONENTS:
        measured = getattr(strain, name)
        ok = np.asarray(strain.valid, bool) & np.isfinite(measured) & np.isfinite(true[name])
        out[name] = np.where(ok, measured - true[name], np.nan)
        out[f"{name}_true"] = true[name]
    return out


def _strain_stats(errors: np.ndarray) -> dict[str, float | None]:
    stats = error_statistics(errors)
    for key in ("bias", "mae", "std", "rms", "max", "p95"):
        stats[f"{key}_microstrain"] = None if stats[key] is None else stats[key] * 1e6
    return stats


def _cost(result: DisplacementField) -> dict[str, float | None]:
    meta = result.meta
    timings = meta.get("timings") if isinstance(meta.get("timings"), dict) else {}
    merged = {**meta, **timings}
    n_points = int(result.x.size)
    # dicpipe correlate writes timings.total (s, the whole correlation) and timings.per_point
    # (total / measurable points, i.e. per subset correlated)
    total = _number_or_none(_meta_value(merged, "total", "correlation_seconds", "total_seconds", "seconds",
                                        "elapsed_seconds"))
    seconds_per_subset = _number_or_none(_meta_value(merged, "seconds_per_subset", "per_point", "time_per_point"))
    seconds_per_point = _number_or_none(_meta_value(merged, "seconds_per_point"))
    if seconds_per_point is None and total is not None and n_points:
        seconds_per_point = total / n_points
    if seconds_per_point is None:
        seconds_per_point = seconds_per_subset
    if seconds_per_subset is None:
        seconds_per_subset = seconds_per_point
    mean_iterations = _number_or_none(_meta_value(merged, "mean_iterations"))
    valid = np.asarray(result.valid, bool)
    if mean_iterations is None and valid.any() and np.any(result.iterations[valid] > 0):
        mean_iterations = float(np.mean(result.iterations[valid]))
    return {"seconds_per_point": seconds_per_point, "seconds_per_subset": seconds_per_subset,
            "total_seconds": total, "mean_iterations": mean_iterations}


def strain_key(strain: StrainField, taken: set[str]) -> str:
    """The report key of a strain field: its method, made unique among ``taken``."""
    base = str(strain.meta.get("method") or "strain")
    key = base
    if key in taken and strain.meta.get("window"):
        key = f"{base}-w{strain.meta['window']}"
    index = 2
    while key in taken:
        key = f"{base}-{index}"
        index += 1
    return key


def score_field(result: DisplacementField, truth: Truth, *, strains: Iterable[StrainField] = (),
                reference_image: np.ndarray | None = None, deformed_image: np.ndarray | None = None,
                noise_sigma: float | None = None) -> dict[str, Any]:
    """Score a measured displacement field (and strain fields) against the truth.

    Parameters
    ----------
    result : DisplacementField
        The measurement; only points with ``valid`` and finite ``u, v`` are scored.
    truth : Truth
        Evaluated at the result's exact point positions (:mod:`dicpipe.score.truth`).
    strains : iterable of StrainField
        Strain fields to score (keyed by their meta's method). When the result has
        Extended DIC gradients and no strain field of method ``gradients`` is given,
        the raw gradients are scored too, as ``strain.gradients``.
    reference_image, deformed_image : ndarray, optional
        The images; the reference gives the predicted noise floor of u and v.
    noise_sigma : float, optional
        Image noise std (grey levels). Default: the truth's camera noise (sidecar),
        else estimated from the images (:func:`~dicpipe.score.noise.estimate_noise_sigma`).

    Returns
    -------
    dict
        The report (schema ``dicpipe.score/1``): ``n_points, n_valid, n_scored,
        n_invalid, n_excluded, invalid_by_status, excluded``,
        ``displacement.{u,v}.{bias,mae,std,rms,max,p95}``,
        ``displacement.e2e.{mean,std,rms,max}``, ``strain.<method>.<component>``
        (the same statistics, also in microstrain), ``cost``, ``noise``, ``truth``,
        ``run`` and ``notes``.

    Raises
    ------
    SidecarError
        If the truth was made for images of another size than the result's, or does
        not cover the points.

    References
    ----------
    Hassan, Dyskin & MacNish (DISTRESS): mean absolute error, its std and the
    end-to-end point error. Reu et al., Exp. Mech. 58 (2018) 1067,
    doi:10.1007/s11340-017-0349-0.
    """
    _check_image_size(result, truth, reference_image)
    notes: list[str] = list(truth.notes)
    errors = displacement_errors(result, truth)
    valid = np.asarray(result.valid, bool)
    scored = errors["scored"]
    invalid_by_status = _invalid_by_status(result)
    report: dict[str, Any] = {
        "schema": SCORE_SCHEMA,
        "dicpipe_version": __version__,
        "truth": truth_summary(truth),
        "run": _run_parameters(result, truth, noise_sigma),
        "n_points": int(result.x.size),
        "n_valid": int(valid.sum()),
        "n_scored": int(scored.sum()),
        "n_invalid": int((~valid).sum()),
        "n_excluded": int((valid & ~scored).sum()),
        "invalid_by_status": invalid_by_status,
        "excluded": _excluded_counts(result, scored),
        "status_legend": status_legend(list(invalid_by_status)),
        "displacement": {
            "u": error_statistics(errors["eu"][scored]),
            "v": error_statistics(errors["ev"][scored]),
            "e2e": end_to_end_statistics(errors["eu"][scored], errors["ev"][scored]),
        },
    }
    if not scored.any():
        notes.append("no point could be scored: every statistic is null")
    report["strain"] = _score_strains(result, truth, list(strains), notes)
    report["cost"] = _cost(result)
    report["noise"] = _noise_report(result, truth, scored, report, reference_image, deformed_image,
                                    noise_sigma, notes)
    if report["noise"] and report["run"]["noise_sigma"] is None:
        report["run"]["noise_sigma"] = report["noise"]["sigma"]
    report["notes"] = notes
    return report


def _check_image_size(result: DisplacementField, truth: Truth, reference_image: np.ndarray | None) -> None:
    """Refuse a truth made for images of another size than the result's (SidecarError)."""
    result_size = _meta_size(result.meta)
    if result_size is None and reference_image is not None:
        result_size = (int(reference_image.shape[1]), int(reference_image.shape[0]))
    if truth.image_size and result_size and tuple(truth.image_size) != tuple(result_size):
        msg = (f"The result was measured on {result_size[0]} x {result_size[1]} px images but the truth "
               f"({truth.description}) is for {truth.image_size[0]} x {truth.image_size[1]} px images; "
               f"give the sidecar of the images that were correlated.")
        raise SidecarError(msg)


def _invalid_by_status(result: DisplacementField) -> dict[str, int]:
    """Counts of the invalid points by status; invalid but flagged OK (a file from another tool): unflagged."""
    invalid_by_status = status_counts(result.status, ~np.asarray(result.valid, bool))
    if "OK" in invalid_by_status:
        invalid_by_status["unflagged"] = invalid_by_status.pop("OK")
    return invalid_by_status


def _excluded_counts(result: DisplacementField, scored: np.ndarray) -> dict[str, int]:
    """Why valid points were not scored: a NaN displacement, or a truth that is not finite there."""
    valid = np.asarray(result.valid, bool)
    excluded: dict[str, int] = {}
    if (valid & ~scored).any():
        nan_measure = valid & ~(np.isfinite(result.u) & np.isfinite(result.v))
        nan_truth = valid & ~nan_measure & ~scored
        if nan_measure.any():
            excluded["valid_but_nan_displacement"] = int(nan_measure.sum())
        if nan_truth.any():
            excluded["truth_not_finite"] = int(nan_truth.sum())
    return excluded


def _score_strains(result: DisplacementField, truth: Truth, strain_list: list[StrainField],
                   notes: list[str]) -> dict[str, Any]:
    """The report's ``strain`` block: the statistics of each strain field, keyed by :func:`strain_key`.

    The result's own Extended DIC gradients are scored too (``gradients``) when no strain
    field of that method is given; notes say so, or why nothing was scored.
    """
    if not truth.has_gradients:
        if strain_list or result.gradients is not None:
            notes.append("strain not scored: the truth gives no gradients")
        return {}
    if result.gradients is not None and not any(s.meta.get("method") == "gradients" for s in strain_list):
        strain_list.insert(0, compute_strain(result, method="gradients"))
        notes.append("strain.gradients: the result's own Extended DIC gradients, raw")
    block: dict[str, Any] = {}
    for strain in strain_list:
        key = strain_key(strain, set(block))
        strain_err = strain_errors(strain, truth)
        entry: dict[str, Any] = {name: _strain_stats(strain_err[name]) for name in STRAIN_COMPONENTS}
        entry["n_scored"] = int(np.isfinite(strain_err["exx"]).sum())
        entry["window"] = strain.meta.get("window")
        block[key] = entry
    return block


def _run_parameters(result: DisplacementField, truth: Truth, noise_sigma: float | None) -> dict[str, Any]:
    meta = result.meta
    size = _meta_size(meta) or truth.image_size or (None, None)
    sigma = noise_sigma if noise_sigma is not None else truth.noise_sigma
    return {
        "image_width": size[0],
        "image_height": size[1],
        "subset_size": _meta_value(meta, "subset_size"),
        "step": _meta_value(meta, "step"),
        "method": _meta_value(meta, "method"),
        "interpolation": _meta_value(meta, "interpolation"),
        "noise_sigma": sigma,
    }


def _noise_report(result, truth, scored, report, reference_image, deformed_image, noise_sigma, notes):
    if reference_image is None:
        return None
    subset = _number_or_none(_meta_value(result.meta, "subset_size"))
    if subset is None:
        notes.append("noise bound not computed: the result's meta gives no subset_size")
        return None
    if noise_sigma is not None:
        sigma, source = float(noise_sigma), "given"
    elif truth.noise_sigma is not None:
        sigma, source = float(truth.noise_sigma), "sidecar camera noise"
    else:
        pair = None
        if deformed_image is not None and deformed_image.shape == reference_image.shape:
            pair = estimate_noise_from_pair(reference_image, deformed_image, result.x[scored], result.y[scored],
                                            result.u[scored], result.v[scored], subset_size=int(subset),
                                            gradients=None if result.gradients is None else
                                            {k: g[scored] for k, g in result.gradients.items()})
        if pair is not None:
            sigma = pair
            source = ("estimated from the registered pair (residual of a grey-level fit over the subsets, "
                      "median; an upper estimate)")
        else:
            sigma = estimate_noise_sigma(reference_image)
            source = ("estimated from the reference image alone (Immerkaer's Laplacian difference, median; "
                      "fine speckle makes it an upper estimate)")
    entry: dict[str, Any] = {"sigma": sigma, "sigma_source": source, "subset_size": int(subset)}
    if sigma <= 0 or not scored.any():
        entry.update(predicted_std_u=None, predicted_std_v=None, ratio_u=None, ratio_v=None)
        return entry
    std_u, std_v = predicted_displacement_std(reference_image, result.x[scored], result.y[scored],
                                              subset_size=int(subset), noise_sigma=sigma)
    pred_u = float(np.sqrt(np.nanmean(std_u ** 2))) if np.isfinite(std_u).any() else None
    pred_v = float(np.sqrt(np.nanmean(std_v ** 2))) if np.isfinite(std_v).any() else None
    meas_u = report["displacement"]["u"]["std"]
    meas_v = report["displacement"]["v"]["std"]
    entry.update(
        predicted_std_u=pred_u, predicted_std_v=pred_v,
        ratio_u=meas_u / pred_u if pred_u and meas_u is not None else None,
        ratio_v=meas_v / pred_v if pred_v and meas_v is not None else None,
        definition="predicted std = sqrt(2) sigma / sqrt(sum over the subset of (df/dx)^2) for u, (df/dy)^2 for v; "
                   "RMS over the scored points; ratio = measured std / predicted (Pan et al. 2010, "
                   "doi:10.1016/j.optlaseng.2009.08.010)",
    )
    return entry


def _finite_or_none(value: Any) -> Any:
    if isinstance(value, dict):
        return {key: _finite_or_none(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_or_none(item) for item in value]
    if isinstance(value, (np.floating, np.integer)):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def report_to_json(report: dict[str, Any]) -> str:
    """The report as strict JSON text (a non-finite number becomes null), with a final newline."""
    return json.dumps(_finite_or_none(report), indent=2, allow_nan=False, default=str) + "\n"


def report_rows(report: dict[str, Any]) -> list[tuple[str, ...]]:
    """Rows ``(quantity, bias, mae, std, rms, max, p95)`` of formatted numbers, for a table on stderr.

    Displacement rows are in px; strain rows (``exx <method>``...) in microstrain; the
    end-to-end row gives mean, std, rms and max in the mae, std, rms and max columns.
    """

    def fmt(value, scale=1.0):
        if value is None:
            return "-"
        value = value * scale
        return f"{value:.0f}" if 1e3 <= abs(value) < 1e6 else f"{value:.3g}"

    rows = []
    for comp in ("u", "v"):
        s = report["displacement"][comp]
        rows.append((f"{comp} px", *(fmt(s[k]) for k in ERROR_STATS)))
    e = report["displacement"]["e2e"]
    rows.append(("e2e px", "-", fmt(e["mean"]), fmt(e["std"]), fmt(e["rms"]), fmt(e["max"]), "-"))
    for method, entry in report.get("strain", {}).items():
        for comp in STRAIN_COMPONENTS:
            s = entry[comp]
            rows.append((f"{comp} {method}", *(fmt(s[k], 1e6) for k in ERROR_STATS)))
    return rows


# --------------------------------------------------------------------------- without a truth


def _value_statistics(values: np.ndarray) -> dict[str, float | None]:
    values = np.asarray(values, float)
    values = values[np.isfinite(values)]
    if values.size == 0:
        return {"mean": None, "std": None, "min": None, "max": None, "p05": None, "p95": None}
    return {"mean": float(values.mean()), "std": float(values.std(ddof=1)) if values.size > 1 else None,
            "min": float(values.min()), "max": float(values.max()),
            "p05": float(np.percentile(values, 5)), "p95": float(np.percentile(values, 95))}


def summarise_field(result: DisplacementField, *, strains: Iterable[StrainField] = ()) -> dict[str, Any]:
    """Statistics of the measured values themselves, for a result without a truth (``--truth none``).

    Parameters
    ----------
    result : DisplacementField
    strains : iterable of StrainField

    Returns
    -------
    dict
        Schema ``dicpipe.score/1`` with ``truth`` null: ``n_points, n_valid, n_invalid,
        invalid_by_status``, ``fields.u|v.{mean, std, min, max, p05, p95}`` over the valid
        points (px), ``fields.strain.<method>.<exx|eyy|gxy>`` (strain), ``cost``, ``run``
        and ``notes``. Nothing is an error: there is no truth to compare with.
    """
    valid = np.asarray(result.valid, bool)
    ok = valid & np.isfinite(result.u) & np.isfinite(result.v)
    invalid_by_status = _invalid_by_status(result)
    fields: dict[str, Any] = {"u": _value_statistics(result.u[ok]), "v": _value_statistics(result.v[ok]),
                              "strain": {}}
    taken: set[str] = set()
    for strain in strains:
        key = strain_key(strain, taken)
        taken.add(key)
        good = np.asarray(strain.valid, bool)
        fields["strain"][key] = {name: _value_statistics(getattr(strain, name)[good]) for name in STRAIN_COMPONENTS}
        fields["strain"][key]["window"] = strain.meta.get("window")
    size = _meta_size(result.meta) or (None, None)
    run = {"image_width": size[0], "image_height": size[1], "subset_size": _meta_value(result.meta, "subset_size"),
           "step": _meta_value(result.meta, "step"), "method": _meta_value(result.meta, "method"),
           "interpolation": _meta_value(result.meta, "interpolation"), "noise_sigma": None}
    return {
        "schema": SCORE_SCHEMA, "dicpipe_version": __version__, "truth": None, "run": run,
        "n_points": int(result.x.size), "n_valid": int(valid.sum()), "n_invalid": int((~valid).sum()),
        "invalid_by_status": invalid_by_status, "status_legend": status_legend(list(invalid_by_status)),
        "fields": fields, "cost": _cost(result),
        "notes": ["no truth (--truth none): the statistics are of the measured values, not of errors"],
    }


__all__ = ["RUN_PARAMETERS", "SCORE_SCHEMA", "STRAIN_COMPONENTS", "displacement_errors", "report_rows",
           "report_to_json", "score_field", "strain_errors", "strain_key", "summarise_field", "truth_strain"]
