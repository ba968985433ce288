"""The CSV table of score runs (schema ``dicpipe.table/2``): one row per report.

:func:`flatten_report` turns a report of :func:`dicpipe.score.report.score_field` into
one row with fixed columns (:data:`TABLE_COLUMNS`) whatever the method and strain files,
so one table holds every run of a batch; :func:`check_table` checks before any work that
rows can be appended to a file, and :func:`append_row` appends one, under a lock, all or
nothing.
"""

from __future__ import annotations

import contextlib
import csv
import io
import math
import os
from pathlib import Path
from typing import Any, Iterable

from dicpipe.choices import STRAIN_METHODS
from dicpipe.errors import OutputError, ParameterError
from dicpipe.io.atomic import make_folder, signals_deferred
from dicpipe.score.metrics import E2E_STATS, ERROR_STATS
from dicpipe.score.report import RUN_PARAMETERS, STRAIN_COMPONENTS

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX: no lock
    fcntl = None

#: Schema name of the table that :func:`append_row` writes (the columns of :data:`TABLE_COLUMNS`).
TABLE_SCHEMA = "dicpipe.table/2"
#: Statistics of each strain component in the table (error, strain units).
TABLE_STRAIN_STATS = ("bias", "mae", "std", "rms", "max")
COST_KEYS = ("seconds_per_point", "seconds_per_subset", "total_seconds", "mean_iterations")
NOISE_KEYS = ("sigma", "predicted_std_u", "predicted_std_v", "ratio_u", "ratio_v")


def _table_columns() -> tuple[str, ...]:
    columns = ["label", *RUN_PARAMETERS, "n_points", "n_valid", "n_scored", "n_invalid", "n_excluded"]
    for comp in ("u", "v"):
        columns += [f"displacement.{comp}.{stat}" for stat in ERROR_STATS]
    columns += [f"displacement.e2e.{stat}" for stat in E2E_STATS]
    columns += ["e2e_mean", "e2e_std"]
    for method in STRAIN_METHODS:
        columns.append(f"strain.{method}.window")
        for comp in STRAIN_COMPONENTS:
            columns += [f"strain.{method}.{comp}.{stat}" for stat in TABLE_STRAIN_STATS]
    columns += [f"cost.{key}" for key in COST_KEYS]
    columns += [f"noise.{key}" for key in NOISE_KEYS]
    columns.append("truth")
    return tuple(columns)


#: The fixed columns of a score table, whatever the method and the strain files: ``label``
#: (free text, ``score --label``), the run parameters, the point counts, every displacement
#: statistic, ``e2e_mean``/``e2e_std`` (aliases for plots), for EVERY strain method of
#: :data:`dicpipe.strain.STRAIN_METHODS` its window and the statistics of exx, eyy, gxy (empty
#: cells where that method was not scored), the cost, the noise bound and the truth's description.
TABLE_COLUMNS = _table_columns()


def flatten_report(report: dict[str, Any], *, label: str | None = None) -> dict[str, Any]:
    """One row of the table: a value (or None) for each of :data:`TABLE_COLUMNS`, in that order.

    Parameters
    ----------
    report : dict
        A report of :func:`score_field`.
    label : str, optional
        Free text for the ``label`` column (e.g. the variant of a study); one line.

    Raises
    ------
    ParameterError
        If the label holds a line break, or the report has two strain fields of one method
        (the table has one set of columns per strain method).
    """
    if label is not None and ("\n" in label or "\r" in label):
        msg = "The label must be one line of text (it holds a line break)."
        raise ParameterError(msg)
    row: dict[str, Any] = dict.fromkeys(TABLE_COLUMNS)
    row["label"] = label if label else None
    for key in RUN_PARAMETERS:
        row[key] = report.get("run", {}).get(key)
    for key in ("n_points", "n_valid", "n_scored", "n_invalid", "n_excluded"):
        row[key] = report.get(key)
    for comp in ("u", "v"):
        for stat in ERROR_STATS:
            row[f"displacement.{comp}.{stat}"] = report["displacement"][comp][stat]
    for stat in E2E_STATS:
        row[f"displacement.e2e.{stat}"] = report["displacement"]["e2e"][stat]
    # short aliases used by plots, like the paper's figure axes
    row["e2e_mean"] = report["displacement"]["e2e"]["mean"]
    row["e2e_std"] = report["displacement"]["e2e"]["std"]
    for key, entry in report.get("strain", {}).items():
        if f"strain.{key}.window" not in row:
            methods = ", ".join(sorted({name.split(".")[1] for name in TABLE_COLUMNS if name.startswith("strain.")}))
            msg = (f"A table row has one set of strain columns per method ({methods}), so the strain field "
                   f"'{key}' has no column; score at most one strain file per method in a run that appends "
                   f"to a table (use --label to tell the runs apart).")
            raise ParameterError(msg)
        row[f"strain.{key}.window"] = entry.get("window")
        for comp in STRAIN_COMPONENTS:
            for stat in TABLE_STRAIN_STATS:
                row[f"strain.{key}.{comp}.{stat}"] = entry[comp][stat]
    cost = report.get("cost") or {}
    for key in COST_KEYS:
        row[f"cost.{key}"] = cost.get(key)
    noise = report.get("noise") or {}
    for key in NOISE_KEYS:
        row[f"noise.{key}"] = noise.get(key)
    row["truth"] = (report.get("truth") or {}).get("description")
    return row


def _format_cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ""
    return str(value)


def _csv_line(cells: Iterable[Any]) -> str:
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\n").writerow(list(cells))
    return buffer.getvalue()


def _header_problem(path: Path, first_line: str) -> str | None:
    """None if ``first_line`` is the header of :data:`TABLE_COLUMNS`, else the error sentence."""
    existing = next(csv.reader([first_line])) if first_line.strip() else []
    if existing == list(TABLE_COLUMNS):
        return None
    missing = [c for c in TABLE_COLUMNS if c not in existing]
    extra = [c for c in existing if c not in TABLE_COLUMNS]
    if missing:
        detail = f"it lacks {', '.join(missing[:3])}{', ...' if len(missing) > 3 else ''}"
    elif extra:
        detail = f"it has other columns ({', '.join(extra[:3])})"
    else:
        detail = "its columns are in another order"
    return (f"Table {path} does not have the columns of a dicpipe score table ({TABLE_SCHEMA}: {detail}, "
            f"e.g. it was written by an older dicpipe); append to a new table.")


def check_table(path: str | os.PathLike) -> None:
    """Check, before any work, that rows can be appended to ``path`` (new, empty or a score table).

    Raises
    ------
    OutputError
        If the file exists with another header, or is not a readable file.
    """
    path = Path(path)
    if not path.exists():
        return
    try:
        with open(path, newline="", encoding="utf-8") as handle:
            first = handle.readline()
    except (OSError, UnicodeDecodeError) as exc:
        msg = f"Cannot append to table {path}: {getattr(exc, 'strerror', None) or exc}."
        raise OutputError(msg) from None
    if first:
        problem = _header_problem(path, first)
        if problem:
            raise OutputError(problem)


def append_row(path: str | os.PathLike, row: dict[str, Any]) -> None:
    """Append one row (of :func:`flatten_report`) to a CSV table; a new or empty file gets the header.

    Every table has the same columns, :data:`TABLE_COLUMNS`, so rows of any method, strain
    files and label go into one table. The file is locked (``fcntl.flock``, POSIX) while it
    is checked and written, so that runs in a shell loop or in parallel do not interleave
    or duplicate the header.

    Raises
    ------
    OutputError
        If the file's header is not :data:`TABLE_COLUMNS` (e.g. a table of an older dicpipe),
        the row has a column that the table lacks, or the file cannot be written.
    """
    path = Path(path)
    unknown = [c for c in row if c not in TABLE_COLUMNS]
    if unknown:
        msg = (f"Cannot append to table {path}: the row has columns that a score table does not have "
               f"({', '.join(unknown[:3])}); make rows with flatten_report.")
        raise OutputError(msg)
    line = _csv_line(_format_cell(row.get(c)) for c in TABLE_COLUMNS)
    header = _csv_line(TABLE_COLUMNS)
    try:
        make_folder(path.parent)
        for _ in range(_OPEN_ATTEMPTS):
            existed = path.exists()
            with open(path, "a+b", buffering=0) as handle:
                if fcntl is not None:
                    fcntl.flock(handle.fileno(), fcntl.LOCK_EX)
                try:
                    if not _is_the_file_at(handle, path):
                        continue  # removed (or replaced) while this run waited for the lock: open it again
                    _append_locked(handle, path, header, line, new_file=not existed)
                    return
                finally:
                    if fcntl is not None:
                        fcntl.flock(handle.fileno(), fcntl.LOCK_UN)
        msg = f"Cannot append to table {path}: it was removed or replaced {_OPEN_ATTEMPTS} times while this run waited."
        raise OutputError(msg)
    except OSError as exc:
        msg = f"Cannot append to table {path}: {exc.strerror or exc}; the table is as it was."
        raise OutputError(msg) from None


# Times a run opens the table again when another run removed it while this one waited for its lock
# (a run whose first row could not be written removes the table it created).
_OPEN_ATTEMPTS = 5


def _is_the_file_at(handle, path: Path) -> bool:
    """True if ``path`` still names the file that ``handle`` holds open."""
    try:
        on_disk = os.stat(path)
    except FileNotFoundError:
        return False
    held = os.fstat(handle.fileno())
    return (on_disk.st_dev, on_disk.st_ino) == (held.st_dev, held.st_ino)


def _append_locked(handle, path: Path, header: str, line: str, *, new_file: bool) -> None:
    """Write the header if the (locked, unbuffered) table is empty, then the row; all or nothing.

    If a write fails (a full disk) or is interrupted, the file is cut back to its length
    before, so that no half row (or half header) stays; a file this call created is removed.
    """
    handle.seek(0)
    first = handle.readline().decode("utf-8", errors="replace")
    if first and (problem := _header_problem(path, first)):
        raise OutputError(problem)
    before = handle.seek(0, os.SEEK_END)
    data = ((header if before == 0 else "") + line).encode("utf-8")
    with signals_deferred():
        try:
            written = 0
            while written < len(data):
                written += handle.write(data[written:])
        except BaseException:
            os.ftruncate(handle.fileno(), before)
            if new_file and before == 0:
                with contextlib.suppress(OSError):
                    path.unlink()
            raise


__all__ = ["TABLE_COLUMNS", "TABLE_SCHEMA", "append_row", "check_table", "flatten_report"]
