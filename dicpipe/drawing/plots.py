"""Line plots of a metric against a parameter from a ``score --append`` table.

Like the figures of the DISTRESS paper (mean end-to-end error against subset size,
one line per image size, error bars from the std): one line per value of the
``by`` column or combination of columns (e.g. image width and label), points sorted
along ``x``, optional error bars from a std column.
matplotlib is an optional dependency (``pip install dicpipe[plot]``).
"""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from dicpipe.errors import InputFileError, ParameterError


@dataclass
class Series:
    """One line of a plot: its label and the x, y and error values (sorted by x)."""

    label: str
    x: np.ndarray
    y: np.ndarray
    yerr: np.ndarray | None
    grouped: bool = False  # the label names a group (--by), so a single line still gets a legend


def read_table(path: str | os.PathLike) -> dict[str, list[str]]:
    """Read a CSV table with a header row into ``{column: [cells]}``."""
    try:
        with open(path, newline="", encoding="utf-8") as handle:
            rows = list(csv.reader(handle))
    except OSError as exc:
        msg = f"Table {path} cannot be read ({exc.strerror or exc})."
        raise InputFileError(msg) from None
    if len(rows) < 2:
        msg = f"Table {path} has no data rows (make one with dicpipe score --append)."
        raise InputFileError(msg)
    header = rows[0]
    columns: dict[str, list[str]] = {name: [] for name in header}
    for row in rows[1:]:
        if len(row) != len(header):
            msg = f"Table {path} has a row with {len(row)} cells under a header of {len(header)}."
            raise InputFileError(msg)
        for name, cell in zip(header, row):
            columns[name].append(cell)
    return columns


def _numbers(columns: dict[str, list[str]], name: str, option: str) -> np.ndarray:
    if name not in columns:
        msg = f"{option} {name!r} is not a column of the table (it has {', '.join(list(columns)[:12])}, ...)."
        raise ParameterError(msg)
    values = []
    for cell in columns[name]:
        try:
            values.append(float(cell) if cell != "" else math.nan)
        except ValueError:
            msg = f"{option} {name!r}: the column holds {cell!r}, which is not a number."
            raise ParameterError(msg) from None
    return np.array(values)


def _group_label(names: tuple[str, ...], values: tuple[str, ...]) -> str:
    """``image width = 500, extended``: each grouping column by its axis label, a text label by its value."""
    parts = []
    for name, value in zip(names, values):
        if name in TEXT_COLUMNS:
            parts.append(value if value != "" else f"(no {name})")
        else:
            parts.append(f"{axis_label(name).split(' (')[0]} = {value}")
    return ", ".join(parts)


def group_series(columns: dict[str, list[str]], *, x: str, y: str, yerr: str | None = None,
                 by: str | Sequence[str] | None = None) -> list[Series]:
    """Split a table into lines: one per value (combination of values) of ``by``; mean of repeated x values.

    Parameters
    ----------
    columns : dict
        The table, as read by :func:`read_table`.
    x, y : str
        Columns of the horizontal and vertical axes (numbers).
    yerr : str, optional
        Column of the error bars.
    by : str or sequence of str, optional
        Grouping column(s): one line per distinct combination of their cells, labelled by the
        combination (e.g. ``("image_width", "label")`` -> "image width = 500, extended").

    Rows with a missing x or y are left out. Repeated (group, x) rows (repeated
    runs) are averaged; their error is the mean of their ``yerr``.
    """
    xs = _numbers(columns, x, "--x")
    ys = _numbers(columns, y, "--y")
    errs = _numbers(columns, yerr, "--yerr") if yerr else None
    names: tuple[str, ...] = () if by is None else (by,) if isinstance(by, str) else tuple(by)
    if len(set(names)) != len(names):
        msg = f"--by names a column twice ({', '.join(names)}); give each grouping column once."
        raise ParameterError(msg)
    for name in names:
        if name not in columns:
            msg = f"--by {name!r} is not a column of the table (it has {', '.join(list(columns)[:12])}, ...)."
            raise ParameterError(msg)
    groups = list(zip(*(columns[name] for name in names))) if names else [()] * xs.size
    series = []
    for group in sorted(set(groups), key=lambda g: tuple((_as_float(v), v) for v in g)):
        pick = np.array([g == group for g in groups]) & np.isfinite(xs) & np.isfinite(ys)
        if not pick.any():
            continue
        unique_x = np.unique(xs[pick])
        mean_y = np.array([ys[pick & (xs == ux)].mean() for ux in unique_x])
        mean_err = None
        if errs is not None:
            mean_err = np.array([np.nanmean(errs[pick & (xs == ux)]) if np.isfinite(errs[pick & (xs == ux)]).any()
                                 else np.nan for ux in unique_x])
        name = _group_label(names, group) if names else y
        series.append(Series(label=name, x=unique_x, y=mean_y, yerr=mean_err, grouped=bool(names)))
    if not series:
        msg = f"No row of the table has numbers in both {x!r} and {y!r}."
        raise ParameterError(msg)
    return series


def _as_float(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        return math.inf


FIGURE_FORMATS = ("png", "pdf", "svg")

#: Grouping columns of free text, shown by their value alone in a legend.
TEXT_COLUMNS = ("label", "variant", "method", "interpolation", "strain_method")

#: Axis labels for the usual columns of a score table (others are shown by name).
LABELS = {
    "subset_size": "subset size (px)",
    "step": "step (px)",
    "image_width": "image width (px)",
    "image_height": "image height (px)",
    "noise_sigma": "image noise sigma (grey levels)",
    "e2e_mean": "mean end-to-end error (px)",
    "e2e_std": "std of the end-to-end error (px)",
    "cost.seconds_per_point": "time per point (s)",
    "cost.seconds_per_subset": "time per subset (s)",
    "cost.mean_iterations": "mean iterations",
}


def axis_label(column: str) -> str:
    """A readable axis label for a table column (units where known)."""
    if column in LABELS:
        return LABELS[column]
    parts = column.split(".")
    if column.startswith("displacement.") and len(parts) == 3:
        return f"{parts[2]} of the error in {parts[1]} (px)"
    if column.startswith("strain.") and len(parts) == 4:
        return f"{parts[3]} of the error in {parts[2]}, {parts[1]} (strain)"
    return column


def figure_format(suffix: str) -> str:
    """The figure format from an output suffix (png, pdf or svg)."""
    kind = suffix.lower().lstrip(".")
    if kind not in FIGURE_FORMATS:
        msg = f"Cannot write a figure with the suffix {suffix!r}; name the output .png, .pdf or .svg."
        raise ParameterError(msg)
    return kind


def plain_text(text: str) -> str:
    """``text`` for a matplotlib label as written: each ``$`` escaped, so that no mathtext is parsed.

    Column names and labels come from tables and users; ``"cost $/pt"`` or ``"$x_{"`` would
    otherwise start matplotlib's mathtext and fail to draw.
    """
    return text.replace("$", r"\$")


def plot_series(series: list[Series], *, x_label: str, y_label: str, title: str | None = None,
                log_y: bool = False):
    """Draw the lines with matplotlib (Agg) and return the figure."""
    try:  # deferred: matplotlib is optional, and the other commands' start stays fast (tests/unit/test_startup.py)
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        msg = "dicpipe plot needs matplotlib, which is not installed; install it with: pip install 'dicpipe[plot]'."
        raise ParameterError(msg) from None
    fig, ax = plt.subplots(figsize=(6.4, 4.4), dpi=120)
    markers = "osD^v<>ph*"
    for k, line in enumerate(series):
        ax.errorbar(line.x, line.y, yerr=line.yerr, marker=markers[k % len(markers)], capsize=3, linewidth=1.4,
                    markersize=5, label=plain_text(line.label))
    ax.set_xlabel(plain_text(x_label))
    ax.set_ylabel(plain_text(y_label))
    if log_y:
        ax.set_yscale("log")
    if title:
        ax.set_title(plain_text(title))
    ax.grid(True, alpha=0.3)
    if len(series) > 1 or series[0].grouped:
        ax.legend(frameon=False)
    fig.tight_layout()
    return fig
