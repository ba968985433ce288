"""Error statistics of a measured field against the truth at the same points.

Definitions (the DISTRESS paper's "average error" is the mean absolute error; its
end-to-end point error is ``E = sqrt(eu^2 + ev^2)``):

- ``bias``: signed mean of the error ``measured - true``;
- ``mae``: mean absolute error;
- ``std``: standard deviation of the error (population, ddof = 0);
- ``rms``: root mean square error, ``sqrt(bias^2 + std^2)``;
- ``max``: largest absolute error;
- ``p95``: 95th percentile of the absolute error (linear interpolation).

References
----------
G. M. Hassan, A. V. Dyskin, C. K. MacNish, "A Comparative Study of Techniques of
Distant Reconstruction of Displacement Fields by using DISTRESS Simulator" (eq. e2e).
P. L. Reu et al., "DIC Challenge: Developing Images and Guidelines for Evaluating
Accuracy and Resolution of 2D Analyses", Exp. Mech. 58 (2018) 1067-1099,
doi:10.1007/s11340-017-0349-0 (bias, standard deviation and RMS of the error).
"""

from __future__ import annotations

import numpy as np

from dicpipe.fields import STATUS_DESCRIPTIONS, Status

ERROR_STATS = ("bias", "mae", "std", "rms", "max", "p95")
E2E_STATS = ("mean", "std", "rms", "max")


def error_statistics(error: np.ndarray) -> dict[str, float | None]:
    """Statistics of a 1-D array of errors (finite values only).

    Parameters
    ----------
    error : ndarray
        ``measured - true`` at the scored points.

    Returns
    -------
    dict
        ``bias, mae, std, rms, max, p95`` (None for every key when there is no point).

    Examples
    --------
    >>> error_statistics(np.array([0.1, -0.1, 0.3]))["mae"]
    0.16666666666666666
    """
    error = np.asarray(error, dtype=np.float64).ravel()
    error = error[np.isfinite(error)]
    if error.size == 0:
        return {key: None for key in ERROR_STATS}
    absolute = np.abs(error)
    return {
        "bias": float(error.mean()),
        "mae": float(absolute.mean()),
        "std": float(error.std()),
        "rms": float(np.sqrt(np.mean(error * error))),
        "max": float(absolute.max()),
        "p95": float(np.percentile(absolute, 95)),
    }


def end_to_end_statistics(error_u: np.ndarray, error_v: np.ndarray) -> dict[str, float | None]:
    """Mean, std, RMS and max of the end-to-end point error ``sqrt(eu^2 + ev^2)``.

    Points where either component is not finite are left out.
    """
    error_u = np.asarray(error_u, dtype=np.float64).ravel()
    error_v = np.asarray(error_v, dtype=np.float64).ravel()
    ok = np.isfinite(error_u) & np.isfinite(error_v)
    if not ok.any():
        return {key: None for key in E2E_STATS}
    e2e = np.hypot(error_u[ok], error_v[ok])
    return {
        "mean": float(e2e.mean()),
        "std": float(e2e.std()),
        "rms": float(np.sqrt(np.mean(e2e * e2e))),
        "max": float(e2e.max()),
    }


def status_counts(status: np.ndarray, mask: np.ndarray | None = None) -> dict[str, int]:
    """Count points per :class:`~dicpipe.fields.Status` name (only codes that occur).

    Unknown codes are counted as ``"code_<n>"``.
    """
    codes = np.asarray(status).ravel()
    if mask is not None:
        codes = codes[np.asarray(mask, dtype=bool).ravel()]
    counts: dict[str, int] = {}
    for code, count in zip(*np.unique(codes, return_counts=True)):
        try:
            name = Status(int(code)).name
        except ValueError:
            name = f"code_{int(code)}"
        counts[name] = int(count)
    return counts


def status_legend(names) -> dict[str, str]:
    """One-line descriptions of the given status names (for a report)."""
    legend = {}
    for name in names:
        try:
            legend[name] = STATUS_DESCRIPTIONS[Status[name]]
        except KeyError:
            legend[name] = "unknown status code"
    return legend
