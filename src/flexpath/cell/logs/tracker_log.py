"""Tracker exports: read and check the external device's samples, write them.

A tracker export holds a time stamp on the device's own clock and the TCP
position X/Y/Z in the device's own frame, in m or mm, at the device's own
rate.  Dropouts (lost line of sight) appear as missing rows, empty or NaN
cells, or a status column saying "invalid".

Checks (each reported with its rows)
------------------------------------
* rows without a time stamp — dropped;
* rows without a valid position (NaN, empty, status not valid) — kept as
  dropouts, ``valid = False``;
* rows out of order — sorted (a jump back by more than 3 median steps
  refuses the file);
* duplicated stamps — the first row is kept, the repeats dropped;
* missing rows (a step above 1.5 median steps) — reported as dropouts; they
  stay missing: :func:`flexpath.method.clock.to_robot` leaves ``x_external``
  NaN across them, nothing is invented;
* fewer than 20 valid samples — refused.

Without a unit in the mapping or the header, mm and m are told apart by the
median distance of the samples from the tracker origin (a TCP is neither
20 m nor 2 cm from it); in between the file is refused.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from flexpath.cell.logs.joint_log import _fix_order, _infer_time_unit
from flexpath.cell.logs.mapping import LogFormat, resolve_columns
from flexpath.cell.logs.table import LogReport, _Issues, format_rows, read_table
from flexpath.io import atomic_write_text
from flexpath.records import TrackerData

logger = logging.getLogger(__name__)

__all__ = ["TrackerLog", "read_tracker_log", "check_tracker_samples", "write_tracker_log"]

#: Median distance from the tracker origin above which X/Y/Z are read as mm.
MM_ABOVE: float = 50.0
#: … and below which as m.
M_BELOW: float = 20.0
#: Fewest valid samples a usable tracker export has.
MIN_VALID: int = 20


@dataclass(frozen=True)
class TrackerLog:
    """A checked tracker export.

    Attributes
    ----------
    data : TrackerData
        Device clock (s), tracker frame (m), ``valid``; sorted, unique stamps.
    rows : (M,) ndarray of int
        Line number of each sample.
    report : LogReport
    """

    data: TrackerData
    rows: np.ndarray
    report: LogReport


def read_tracker_log(
    file: str | os.PathLike[str],
    *,
    fmt: LogFormat | None = None,
    duration_s: float | None = None,
    fmt_source: str = "the mapping",
) -> TrackerLog:
    """Read a tracker export (CSV) and check it row by row.

    Parameters
    ----------
    file : str or PathLike
        Time stamp and X/Y/Z per row (see :mod:`flexpath.cell.logs.mapping`).
    fmt : LogFormat, optional
        The ``[tracker]`` table of the column mapping.
    duration_s : float, optional
        Approximate duration of the recording, s (tells ms from s when
        neither the mapping nor the header does).

    Returns
    -------
    TrackerLog

    Raises
    ------
    LogError
        Unreadable table, missing columns, ambiguous unit, a jump back in
        time, or fewer than 20 valid samples.
    """
    fmt = fmt or LogFormat()
    table = read_table(file, separator=fmt.separator, decimal=fmt.decimal, skip_rows=fmt.skip_rows,
                       header=fmt.header)
    issues = _Issues(table.file, table.issues)
    cols = resolve_columns(table, fmt, "tracker", fmt_source=fmt_source)
    valid = None
    info: dict[str, Any] = {"columns": list(cols.names)}
    if cols.valid is not None:
        valid = np.isin(table.values[:, cols.valid], np.asarray(fmt.valid_values, float))
        info["status_column"] = table.header[cols.valid]
    return check_tracker_samples(
        table.values[:, cols.time], table.values[:, list(cols.values)], table.rows, issues=issues,
        n_rows=table.n, names=[table.header[i] for i in cols.values], valid=valid,
        time_unit=fmt.time_unit or cols.time_unit, unit=fmt.unit or cols.unit, duration_s=duration_s, info=info)


def check_tracker_samples(
    t: np.ndarray,
    xyz: np.ndarray,
    rows: np.ndarray,
    *,
    issues: _Issues,
    n_rows: int,
    names: list[str],
    valid: np.ndarray | None = None,
    time_unit: str | None = None,
    unit: str | None = None,
    duration_s: float | None = None,
    info: dict[str, Any] | None = None,
    noun: str = "row",
) -> TrackerLog:
    """The checks every tracker recording goes through, whatever its file format.

    Parameters
    ----------
    t : (M,) ndarray
        Raw device time stamps in ``time_unit`` (NaN = missing).
    xyz : (M, 3) ndarray
        Raw positions in ``unit``, tracker frame (NaN = dropout).
    rows : (M,) ndarray of int
        Line, sample or message number of each sample (1-based).
    issues : _Issues
    n_rows : int
        Samples read.
    names : list of str
        The three position signals' names (messages).
    valid : (M,) ndarray of bool, optional
        The device's own status; None = every finite sample is valid.
    time_unit, unit : str, optional
        ``"s"``/``"ms"`` and ``"m"``/``"mm"``; None = infer (reported).
    duration_s : float, optional
        Approximate duration of the recording (tells ms from s).
    info : dict, optional
        Facts for the report.
    noun : str
        What a sample is called in the messages.

    Returns
    -------
    TrackerLog
    """
    fr = partial(format_rows, noun=noun)
    t = np.asarray(t, float)
    xyz = np.array(xyz, float)
    rows = np.asarray(rows, int)
    info = dict(info or {})
    # -- stamps ------------------------------------------------------------
    no_t = ~np.isfinite(t)
    if no_t.any():
        issues.add("nan", rows[no_t], f"{fr(rows[no_t])}: no time stamp; dropped")
        t, xyz, rows = t[~no_t], xyz[~no_t], rows[~no_t]
        valid = None if valid is None else valid[~no_t]
    if t.size < 2:
        raise issues.refuse("coverage", rows, f"only {t.size} time-stamped {noun}s; nothing to import",
                            n_rows=n_rows)
    ok = np.all(np.isfinite(xyz), axis=1)
    valid = ok if valid is None else (ok & np.asarray(valid, bool))
    if (~valid).any():
        issues.add("dropout", rows[~valid], f"{fr(rows[~valid])}: no valid position "
                   f"({int((~valid).sum())} samples); masked")
    xyz[~valid] = np.nan
    # -- units -------------------------------------------------------------
    if time_unit is None:
        time_unit, why = _infer_time_unit(t, duration_s=duration_s)
        issues.add("unit", [], f"time unit not given: read as {time_unit} ({why}); set time_unit in the mapping "
                   "to be sure")
    t = t * (1e-3 if time_unit == "ms" else 1.0)
    if unit is None:
        if valid.sum() == 0:
            raise issues.refuse("dropout", rows, f"no valid sample in the {noun}s", n_rows=n_rows)
        dist = float(np.median(np.linalg.norm(xyz[valid], axis=1)))
        if dist > MM_ABOVE:
            unit = "mm"
        elif dist < M_BELOW:
            unit = "m"
        else:
            raise issues.refuse(
                "unit", [], f"unit of {', '.join(names)} not given and the "
                f"samples' median distance from the tracker origin ({dist:g}) fits neither m nor mm; set "
                "unit = \"m\" or \"mm\" in the [tracker] table of the mapping", n_rows=n_rows)
        issues.add("unit", [], f"position unit not given: read as {unit} (median distance from the tracker "
                   f"origin {dist:g}); set unit in the mapping to be sure")
    xyz = xyz * (1e-3 if unit == "mm" else 1.0)
    info.update(time_unit=time_unit, unit=unit)
    # -- order and duplicates ---------------------------------------------
    t, xyz, rows, valid = _fix_order(t, xyz, rows, issues, n_rows=n_rows, what="tracker", extra=valid, noun=noun)
    dup = np.flatnonzero(np.diff(t) <= 0.0) + 1
    if dup.size:
        issues.add("duplicate", rows[dup], f"{fr(rows[dup])}: repeated time stamps; the first "
                   "sample of each stamp kept, the repeats dropped")
        keep = np.ones(t.size, bool)
        keep[dup] = False
        t, xyz, rows, valid = t[keep], xyz[keep], rows[keep], valid[keep]
    # -- missing samples ---------------------------------------------------
    step = float(np.median(np.diff(t)))
    gaps = np.flatnonzero(np.diff(t) > 1.5 * step)
    if gaps.size:
        lost = np.round(np.diff(t)[gaps] / step).astype(int) - 1
        around = np.unique(np.r_[rows[gaps], rows[gaps + 1]])
        longest = float(np.max(np.diff(t)[gaps]))
        issues.add("dropout", around, f"{gaps.size} dropouts (missing {noun}s, ≈ {int(lost.sum())} samples, "
                   f"longest {longest * 1e3:.4g} ms) between {fr(around)}; masked, not bridged")
    n_valid = int(valid.sum())
    if n_valid < MIN_VALID:
        raise issues.refuse("dropout", rows[~valid], f"only {n_valid} valid samples; the device lost the "
                            "target for the whole run — repeat the measurement", n_rows=n_rows, info=info)
    expected = (t[-1] - t[0]) / step + 1
    info.update(rate_hz=1.0 / step, n_valid=n_valid,
                dropout_fraction=float(1.0 - n_valid / max(expected, n_valid)))
    data = TrackerData(t=np.ascontiguousarray(t, float), xyz=np.ascontiguousarray(xyz, float),
                       valid=np.ascontiguousarray(valid, bool))
    return TrackerLog(data=data, rows=rows, report=issues.report(n_rows, n_valid, info))


def write_tracker_log(
    file: str | os.PathLike[str],
    data: TrackerData,
    *,
    unit: str = "mm",
    time_unit: str = "ms",
    time_name: str | None = None,
    names: tuple[str, str, str] = ("X", "Y", "Z"),
    separator: str = ",",
    dropouts: str = "omit",
    overwrite: bool = False,
) -> Path:
    """Write device samples as a tracker export (default ``time_ms,X,Y,Z`` in mm).

    Parameters
    ----------
    file : str or PathLike
        Target; written atomically, an existing file only with ``overwrite``.
    data : TrackerData
        Device clock (s) and tracker frame (m).
    unit : {"mm", "m"}
    time_unit : {"ms", "s"}
    time_name : str, optional
        Header of the time column; default ``time_ms`` or ``time``.
    names : tuple of 3 str
    separator : str
    dropouts : {"omit", "empty"}
        Invalid samples as missing rows, or as rows with empty X/Y/Z.

    Returns
    -------
    pathlib.Path
    """
    if unit not in ("mm", "m") or time_unit not in ("ms", "s") or dropouts not in ("omit", "empty"):
        raise ValueError("unit must be 'mm' or 'm', time_unit 'ms' or 's', dropouts 'omit' or 'empty'")
    t = np.asarray(data.t, float) * (1e3 if time_unit == "ms" else 1.0)
    x = np.asarray(data.xyz, float) * (1e3 if unit == "mm" else 1.0)
    valid = np.asarray(data.valid, bool) & np.all(np.isfinite(x), axis=1)
    tfmt = "%.3f" if time_unit == "ms" else "%.6f"
    xfmt = "%.4f" if unit == "mm" else "%.7f"
    lines = [separator.join([time_name or ("time_ms" if time_unit == "ms" else "time"), *names])]
    for tk, xk, ok in zip(t, x, valid):
        if ok:
            lines.append(separator.join([tfmt % tk, *(xfmt % v for v in xk)]))
        elif dropouts == "empty":
            lines.append(separator.join([tfmt % tk, "", "", ""]))
    return atomic_write_text(file, "\n".join(lines) + "\n", overwrite=overwrite)
