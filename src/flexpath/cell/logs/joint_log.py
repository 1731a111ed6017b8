"""Robot joint logs: read, check, resample onto the command cycle, write.

A joint log is what the robot controller records: a time stamp and the six
measured (motor-side, joint units) angles per row, in degrees or radians, at
the command cycle or at any other rate, possibly with jitter in the stamps.

Checks (each reported with its rows, see :class:`flexpath.cell.logs.LogReport`)
-------------------------------------------------------------------------
* rows with missing or non-numeric values — dropped (their cycles become a
  gap);
* rows out of order — sorted, if the time goes back by at most 3 median
  steps; a larger jump back (two recordings in one file, a clock reset)
  refuses the file;
* duplicated time stamps — the repeated row is dropped if it holds the same
  angles; different angles under one stamp refuse the file (the time column
  lacks resolution or has the wrong unit);
* gaps — reported here; :func:`resample_joints` bridges at most
  ``max_missing_cycles`` missing command cycles in a row (a lost log row) by
  a cubic spline through the neighbouring cycles and refuses longer gaps:
  encoder data is never invented over a real gap;
* coverage — the log must span every command cycle of the run.

Resampling (:func:`resample_joints`)
------------------------------------
``t0`` is the log time stamp at which command 0 was sent (default: the
first row), so cycle ``k`` is at log time ``t0 + k·T``.  ``"snap"`` assigns
each row to the nearest cycle ``k = round((t − t0)/T)`` — right for a
controller that logs once per interpolation cycle with some jitter in the
*stamps* (the sample itself belongs to the cycle); ``"interpolate"`` fits a
cubic spline through the samples at their stamps and evaluates it at
``t0 + k·T`` — right for a log at another rate.  ``"auto"`` snaps when the
median step is the cycle (±2 %), no stamp is more than 0.3 cycles from its
cycle and no two rows fall on one cycle; otherwise it interpolates.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from scipy.interpolate import CubicSpline

from flexpath.cell.logs.mapping import LogFormat, resolve_columns
from flexpath.cell.logs.table import LogError, LogReport, _Issues, format_rows, read_table
from flexpath.conventions import DEG_TO_RAD, N_JOINTS, RAD_TO_DEG
from flexpath.io import atomic_write_text

logger = logging.getLogger(__name__)

__all__ = ["JointLog", "read_joint_log", "check_joint_samples", "resample_joints", "write_joint_log",
           "follow_check", "DEFAULT_MAX_MISSING_CYCLES"]

#: Missing command cycles in a row that :func:`resample_joints` bridges (linearly).
DEFAULT_MAX_MISSING_CYCLES: int = 2

#: A backward time step larger than this many median steps refuses the file.
MAX_BACKWARD_STEPS: float = 3.0

#: Largest rms difference (after the best lag) between log and commands, rad (2°).
MAX_FOLLOW_RMS_RAD: float = 2.0 * DEG_TO_RAD


@dataclass(frozen=True)
class JointLog:
    """A checked joint log: valid rows sorted by time, in SI units.

    Attributes
    ----------
    t : (M,) ndarray
        Time stamps on the controller's clock, s, strictly increasing.
    q : (M, 6) ndarray
        Measured joint angles, rad.
    rows : (M,) ndarray of int
        Line number of each sample in the file.
    report : LogReport
        What was found (and done) while reading.
    """

    t: np.ndarray
    q: np.ndarray
    rows: np.ndarray
    report: LogReport

    @property
    def median_step_s(self) -> float:
        """Median time step, s."""
        return float(np.median(np.diff(self.t)))


def _infer_time_unit(t: np.ndarray, *, duration_s: float | None) -> tuple[str, str]:
    span = float(np.nanmax(t) - np.nanmin(t))
    if duration_s:
        ratio = span / duration_s
        if 0.5 < ratio < 2.0:
            return "s", f"the stamps span {span:g}, like the run's {duration_s:g} s"
        if 500.0 < ratio < 2000.0:
            return "ms", f"the stamps span {span:g}, 1000× the run's {duration_s:g} s"
    step = float(np.nanmedian(np.diff(np.sort(t))))
    if step >= 0.5:
        return "ms", f"the median step is {step:g} (a step of ≥ 0.5 s is not a log rate)"
    return "s", f"the median step is {step:g}"


def _infer_joint_unit(q: np.ndarray, q_reference: np.ndarray | None) -> tuple[str, str]:
    if q_reference is not None:
        scores = {}
        for unit, scale in (("rad", 1.0), ("deg", DEG_TO_RAD)):
            qs = q * scale
            scores[unit] = float(np.sum(np.abs(qs.mean(axis=0) - q_reference.mean(axis=0))
                                        + np.abs(np.ptp(qs, axis=0) - np.ptp(q_reference, axis=0))))
        unit = min(scores, key=scores.get)
        return unit, (f"means and ranges match the commands in {unit} "
                      f"(mismatch {scores[unit]:.3g} rad vs {scores['deg' if unit == 'rad' else 'rad']:.3g} rad)")
    if np.nanmax(np.abs(q)) > 2 * np.pi + 0.5:
        return "deg", "values beyond ±2π"
    return "rad", "all values within ±2π (set unit = \"deg\" in the mapping if they are degrees)"


def read_joint_log(
    file: str | os.PathLike[str],
    *,
    fmt: LogFormat | None = None,
    q_reference: np.ndarray | None = None,
    duration_s: float | None = None,
    fmt_source: str = "the mapping",
) -> JointLog:
    """Read a robot joint log (CSV) and check it row by row.

    Parameters
    ----------
    file : str or PathLike
        The log: a time column and six joint columns (see
        :mod:`flexpath.cell.logs.mapping` for detected names and the mapping).
    fmt : LogFormat, optional
        The ``[joints]`` table of the column mapping.
    q_reference : (N, 6) ndarray, optional
        The commands of the run, rad: used to tell degrees from radians
        when neither the mapping nor the header says.
    duration_s : float, optional
        Duration of the run, s: used to tell ms from s likewise.

    Returns
    -------
    JointLog

    Raises
    ------
    LogError
        Unreadable table, missing columns, fewer than 10 valid rows, a large
        jump back in time, or different angles under one time stamp.
    """
    fmt = fmt or LogFormat()
    table = read_table(file, separator=fmt.separator, decimal=fmt.decimal, skip_rows=fmt.skip_rows,
                       header=fmt.header)
    issues = _Issues(table.file, table.issues)
    cols = resolve_columns(table, fmt, "joints", fmt_source=fmt_source)
    return check_joint_samples(
        table.values[:, cols.time], table.values[:, list(cols.values)], table.rows, issues=issues,
        n_rows=table.n, names=[table.header[i] for i in cols.values], time_name=table.header[cols.time],
        time_unit=fmt.time_unit or cols.time_unit, unit=fmt.unit or cols.unit, q_reference=q_reference,
        duration_s=duration_s, info={"columns": list(cols.names)}, resolution_deg=fmt.resolution)


def check_joint_samples(
    t: np.ndarray,
    q: np.ndarray,
    rows: np.ndarray,
    *,
    issues: _Issues,
    n_rows: int,
    names: list[str],
    time_name: str = "time",
    time_unit: str | None = None,
    unit: str | None = None,
    q_reference: np.ndarray | None = None,
    duration_s: float | None = None,
    info: dict[str, Any] | None = None,
    noun: str = "row",
    resolution_deg: tuple[float, ...] | np.ndarray | None = None,
) -> JointLog:
    """The checks every joint log goes through, whatever its file format.

    The CSV reader, the DIAdem (KUKA.Trace) reader and the ROS 2 bag reader
    each hand their raw samples here, so that NaN samples, disorder,
    duplicated stamps, gaps and units are judged by the same rules (see the
    module docstring).

    Parameters
    ----------
    t : (M,) ndarray
        Raw time stamps in ``time_unit`` (NaN = missing).
    q : (M, 6) ndarray
        Raw joint values in ``unit`` (NaN = missing).
    rows : (M,) ndarray of int
        The position of each sample in its file (line, sample or message
        number, 1-based), for the messages.
    issues : _Issues
        Collects the findings (may hold the parser's already).
    n_rows : int
        Samples read from the file.
    names : list of str
        The six signals' names in the file (for the messages).
    time_unit, unit : str, optional
        ``"s"``/``"ms"`` and ``"rad"``/``"deg"``/``"inc"``; None = infer (reported).
    q_reference, duration_s :
        As in :func:`read_joint_log`.
    info : dict, optional
        Facts for the report (columns, channels, topic …).
    noun : str
        What a sample is called in the messages (``"row"``, ``"sample"``, ``"message"``).
    resolution_deg : sequence of 6 float, optional
        With ``unit = "inc"``: joint degrees per increment of each axis.

    Returns
    -------
    JointLog
    """
    fr = partial(format_rows, noun=noun)
    t = np.asarray(t, float)
    q = np.asarray(q, float)
    rows = np.asarray(rows, int)
    if q.ndim != 2 or q.shape[1] != N_JOINTS:
        raise issues.refuse("columns", [], f"{q.shape[1] if q.ndim == 2 else 0} joint signals; a joint log needs "
                            f"exactly {N_JOINTS} (A1..A6)", n_rows=n_rows)
    # -- samples with missing values ---------------------------------------
    bad = ~np.isfinite(t) | ~np.all(np.isfinite(q), axis=1)
    if bad.any():
        which = sorted({names[j] for j in np.flatnonzero((~np.isfinite(q[bad])).any(axis=0))}
                       | ({time_name} if (~np.isfinite(t[bad])).any() else set()))
        issues.add("nan", rows[bad], f"{fr(rows[bad])}: missing or non-finite values in "
                   f"{', '.join(which)}; dropped (their cycles count as a gap)")
        t, q, rows = t[~bad], q[~bad], rows[~bad]
    if t.size < 10:
        raise issues.refuse("coverage", rows, f"only {t.size} valid {noun}s; a joint log needs one {noun} per "
                            "command cycle of the run", n_rows=n_rows)
    # -- units -------------------------------------------------------------
    info = dict(info or {})
    if time_unit is None:
        time_unit, why = _infer_time_unit(t, duration_s=duration_s)
        issues.add("unit", [], f"time unit not given: read as {time_unit} ({why}); set time_unit in the mapping "
                   "to be sure")
    t = t * (1e-3 if time_unit == "ms" else 1.0)
    if unit == "inc":
        if resolution_deg is None:
            raise issues.refuse("unit", [], f"{', '.join(names)} are in increments; give the joint degrees per "
                                "increment (resolution = … in the [joints] table of the mapping, --map)",
                                n_rows=n_rows)
        res = np.broadcast_to(np.asarray(resolution_deg, float), (N_JOINTS,))
        q = q * res
        unit = "deg"
        info["increment_deg"] = res.tolist()
    if unit is None:
        unit, why = _infer_joint_unit(q, q_reference)
        issues.add("unit", [], f"joint unit not given: read as {unit} ({why}); set unit in the mapping to be sure")
    q = q * (DEG_TO_RAD if unit == "deg" else 1.0)
    info.update(time_unit=time_unit, unit="inc" if "increment_deg" in info else unit)
    # -- order -------------------------------------------------------------
    t, q, rows = _fix_order(t, q, rows, issues, n_rows=n_rows, what="joint", noun=noun)
    # -- duplicates --------------------------------------------------------
    dup = np.flatnonzero(np.diff(t) <= 0.0) + 1
    if dup.size:
        same = np.all(q[dup] == q[dup - 1], axis=1)
        if not same.all():
            k = int(dup[~same][0])
            raise issues.refuse(
                "duplicate", rows[dup[~same]],
                f"{fr(np.r_[rows[k - 1], rows[dup[~same]]])}: the same time stamp "
                f"{t[k]:.6g} s with different joint angles; the time column has too little resolution "
                "or the wrong unit — log the time with ≥ 1 ms resolution (set time_unit in the mapping) "
                f"or remove the repeated {noun}s", n_rows=n_rows, info=info)
        issues.add("duplicate", rows[dup], f"{fr(rows[dup])}: repeated time stamps with the same "
                   "angles; dropped")
        keep = np.ones(t.size, bool)
        keep[dup] = False
        t, q, rows = t[keep], q[keep], rows[keep]
    # -- gaps (bridged or refused when resampling) -------------------------
    step = float(np.median(np.diff(t)))
    big = np.flatnonzero(np.diff(t) > 1.5 * step)
    if big.size:
        around = np.unique(np.r_[rows[big], rows[big + 1]])
        widths = t[big + 1] - t[big]
        issues.add("gap", around, f"{fr(around)}: {big.size} gap(s) in the time stamps (≈ "
                   f"{int(np.sum(np.round(widths / step) - 1))} missing {noun}s, longest {widths.max():.4g} s)")
    info.update(median_step_s=step, rate_hz=1.0 / step)
    if noun != "row":
        info["sample_noun"] = noun
    report = issues.report(n_rows, t.size, info)
    return JointLog(t=t, q=q, rows=rows, report=report)


def _fix_order(t: np.ndarray, values: np.ndarray, rows: np.ndarray, issues: _Issues, *, n_rows: int,
               what: str, extra: np.ndarray | None = None, noun: str = "row"):
    """Sort samples that are a little out of order; refuse a large jump back in time."""
    dt = np.diff(t)
    back = np.flatnonzero(dt < 0)
    if not back.size:
        return (t, values, rows) if extra is None else (t, values, rows, extra)
    pos = dt[dt > 0]
    step = float(np.median(pos)) if pos.size else 0.0
    worst = int(back[np.argmin(dt[back])])
    if -dt[worst] > MAX_BACKWARD_STEPS * step:
        raise issues.refuse(
            "time_jump", (rows[worst + 1],),
            f"{noun} {rows[worst + 1]}: time goes back by {-dt[worst]:.4g} s (from {t[worst]:.6g} to "
            f"{t[worst + 1]:.6g} s): two recordings in one file or a clock reset; keep one recording "
            f"(cut the file at {noun} {rows[worst + 1]})", n_rows=n_rows)
    order = np.argsort(t, kind="stable")
    moved = rows[back + 1]
    issues.add("out_of_order", moved, f"{format_rows(moved, noun=noun)}: {what} {noun}s out of time order; sorted")
    out = (t[order], values[order], rows[order])
    return out if extra is None else (*out, extra[order])


def resample_joints(
    log: JointLog,
    *,
    n: int,
    cycle_s: float,
    t0_s: float | None = None,
    mode: str = "auto",
    max_missing_cycles: int = DEFAULT_MAX_MISSING_CYCLES,
) -> tuple[np.ndarray, LogReport]:
    """The joint log on the command cycle: ``q(k)`` at log time ``t0 + k·T``, ``k = 0 … n−1``.

    Parameters
    ----------
    log : JointLog
        From :func:`read_joint_log`.
    n : int
        Number of command cycles of the run.
    cycle_s : float
        Command cycle ``T``, s.
    t0_s : float, optional
        Log time of command 0, s; default the first row's stamp.
    mode : {"auto", "snap", "interpolate"}
        See the module docstring.
    max_missing_cycles : int
        Longest run of missing cycles bridged (by a cubic spline through the
        cycles present in snap mode, by the spline through the samples in
        interpolate mode; by holding the first/last sample at the ends of the
        run).

    Returns
    -------
    q : (n, 6) ndarray
        Joint angles at the command cycles, rad.
    report : LogReport
        ``log.report`` with the resampling's findings and ``info["resample"]``.

    Raises
    ------
    LogError
        The log does not cover the run, or a gap longer than
        ``max_missing_cycles`` cycles lies inside the run.
    """
    if mode not in ("auto", "snap", "interpolate"):
        raise ValueError(f"mode {mode!r} is unknown; use 'auto', 'snap' or 'interpolate'")
    issues = _Issues(Path(log.report.file), log.report.issues)
    info = dict(log.report.info)
    fr = partial(format_rows, noun=info.get("sample_noun", "row"))
    t0 = float(log.t[0]) if t0_s is None else float(t0_s)
    # cycle k sits at log time t0 + k·T:  rel = (t − t0) / T
    rel = (log.t - t0) / cycle_s
    info["t0_s"] = t0
    end = n - 1
    span_ok = (rel[0] <= max_missing_cycles + 0.5) and (rel[-1] >= end - max_missing_cycles - 0.5)
    if not span_ok:
        raise issues.refuse(
            "coverage", (log.rows[0], log.rows[-1]),
            f"the log covers {log.t[0] - t0:.4g} … {log.t[-1] - t0:.4g} s after the first command but the "
            f"run needs 0 … {end * cycle_s:.4g} s ({n} cycles of {cycle_s * 1e3:g} ms); log the whole run, "
            "or set t0 (the log time of the first command) in the mapping",
            n_rows=log.report.n_rows, info=info)
    inside = (rel > -0.5) & (rel < end + 0.5)
    # snap: k = round((t − t0) / T), jitter = |rel − k| in cycles
    k_near = np.round(rel).astype(int)
    jitter = np.abs(rel - k_near)
    step = np.median(np.diff(log.t))
    if mode == "auto":
        unique = np.unique(k_near[inside]).size == int(inside.sum())
        on_cycle = abs(step - cycle_s) <= 0.02 * cycle_s
        mode = "snap" if (on_cycle and unique and (jitter[inside].max() <= 0.3)) else "interpolate"
    info["resample"] = mode
    q = np.full((n, N_JOINTS), np.nan)
    if mode == "snap":
        sel = inside
        k = k_near[sel]
        if np.unique(k).size != k.size:
            dup = log.rows[sel][np.r_[False, np.diff(k) == 0]]
            raise issues.refuse("jitter", dup, f"{fr(dup)}: two rows fall on one command cycle; "
                                "the log is not one row per cycle — use resample = \"interpolate\"",
                                n_rows=log.report.n_rows, info=info)
        q[k] = log.q[sel]
        info["max_jitter_ms"] = float(jitter[sel].max() * cycle_s * 1e3)
        if jitter[sel].max() > 0.1:
            issues.add("jitter", [], f"time stamps deviate up to {info['max_jitter_ms']:.3g} ms from the "
                       f"{cycle_s * 1e3:g} ms cycle; rows assigned to the nearest cycle")
        present = np.isfinite(q[:, 0])
        row_of_k = np.zeros(n, int)
        row_of_k[k] = log.rows[sel]
    else:
        spline = CubicSpline(log.t - t0, log.q, axis=0)
        tk = np.arange(n) * cycle_s
        q = spline(np.clip(tk, log.t[0] - t0, log.t[-1] - t0))
        # a cycle is "present" unless it falls in a source gap or outside the log
        idx = np.searchsorted(log.t - t0, tk)
        lo = np.clip(idx - 1, 0, log.t.size - 1)
        hi = np.clip(idx, 0, log.t.size - 1)
        span = (log.t[hi] - log.t[lo]) / cycle_s
        present = (span <= 1.5 * max(step / cycle_s, 1.0)) & (tk >= log.t[0] - t0 - 1e-9) & (tk <= log.t[-1] - t0 + 1e-9)
        row_of_k = log.rows[lo]
        info["rate_hz"] = float(1.0 / step)
    # -- missing cycles: bridge short runs, refuse long ones -----------------
    missing = ~present
    if missing.any():
        edges = np.diff(np.r_[0, missing.astype(np.int8), 0])
        starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
        bridged: list[int] = []
        for a, b in zip(starts, stops):  # cycles a … b−1 missing
            length = b - a
            near = [int(row_of_k[a - 1])] if a > 0 else []
            near += [int(row_of_k[b])] if b < n else []
            if length > max_missing_cycles:
                raise issues.refuse(
                    "gap", near,
                    f"{fr(near)}: {length} command cycles missing (t = {a * cycle_s:.4g} … "
                    f"{(b - 1) * cycle_s:.4g} s); the importer bridges at most {max_missing_cycles} and never "
                    "invents longer stretches of encoder data — log every cycle, or cut the run",
                    n_rows=log.report.n_rows, info=info)
            bridged += near
        ends = [w for w, hit in (("start", missing[0]), ("end", missing[-1])) if hit]
        how = "bridged by a cubic spline" + (f", held at the {' and '.join(ends)} of the run" if ends else "")
        issues.add("gap", sorted(set(bridged)), f"{fr(sorted(set(bridged)))}: {int(missing.sum())} "
                   f"command cycle(s) missing in {starts.size} stretch(es) of at most {max_missing_cycles}; {how}")
        if mode == "snap":
            # a cubic spline through the cycles present, held at the ends of the run
            kk = np.flatnonzero(present)
            fill = np.flatnonzero(missing)
            q[fill] = CubicSpline(kk, q[kk], axis=0)(np.clip(fill, kk[0], kk[-1]))
    info["bridged_cycles"] = int(missing.sum())
    report = issues.report(log.report.n_rows, log.report.n_used, info)
    return q, report


def follow_check(q_motor: np.ndarray, q_command: np.ndarray, *, cycle_s: float, file: str = "joint log",
                 max_lag: int = 10) -> dict[str, Any]:
    """Check that a joint log belongs to a command trajectory.

    The motor angles follow the commands with a lag of a few cycles; this
    finds the integer lag ``L`` (0 … ``max_lag``) that minimises the rms of
    ``q(k) − q_c(k − L)`` over all joints.

    Returns
    -------
    dict
        ``lag_cycles``, ``rms_deg`` (at the best lag), ``rms_deg_per_joint``.

    Raises
    ------
    LogError
        If even the best lag leaves more than 2° rms: wrong unit, column
        order, file or ``t0``.
    """
    n = q_motor.shape[0]
    best = None
    for lag in range(0, min(max_lag, n // 2) + 1):
        d = q_motor[lag:] - q_command[: n - lag]
        rms = float(np.sqrt(np.mean(d**2)))
        if best is None or rms < best[1]:
            best = (lag, rms, np.sqrt(np.mean(d**2, axis=0)))
    lag, rms, per_joint = best
    if rms > MAX_FOLLOW_RMS_RAD:
        worst = int(np.argmax(per_joint))
        raise LogError(
            f"{file}: does not follow the commands: rms difference {rms * RAD_TO_DEG:.3g}° at the best lag "
            f"({lag} cycles), worst joint A{worst + 1} ({per_joint[worst] * RAD_TO_DEG:.3g}°); check the unit "
            "(deg/rad), the column order A1..A6, the time offset t0 and that the log belongs to this run")
    return {"lag_cycles": lag, "lag_ms": lag * cycle_s * 1e3, "rms_deg": rms * RAD_TO_DEG,
            "rms_deg_per_joint": (per_joint * RAD_TO_DEG).tolist()}


def write_joint_log(
    file: str | os.PathLike[str],
    t_s: np.ndarray,
    q_rad: np.ndarray,
    *,
    unit: str = "deg",
    time_unit: str = "ms",
    time_name: str | None = None,
    names: tuple[str, ...] = ("A1", "A2", "A3", "A4", "A5", "A6"),
    separator: str = ",",
    overwrite: bool = False,
) -> Path:
    """Write a joint log as a robot controller would (default ``t_ms,A1,…,A6`` in degrees).

    Parameters
    ----------
    file : str or PathLike
        Target; written atomically, an existing file only with ``overwrite``.
    t_s : (M,) ndarray
        Time stamps, s.
    q_rad : (M, 6) ndarray
        Joint angles, rad (NaN written as an empty cell).
    unit : {"deg", "rad"}
    time_unit : {"ms", "s"}
    time_name : str, optional
        Header of the time column; default ``t_ms`` or ``t``.
    names : tuple of 6 str
        Headers of the joint columns.
    separator : str

    Returns
    -------
    pathlib.Path
    """
    if unit not in ("deg", "rad") or time_unit not in ("ms", "s"):
        raise ValueError("unit must be 'deg' or 'rad' and time_unit 'ms' or 's'")
    t = np.asarray(t_s, float) * (1e3 if time_unit == "ms" else 1.0)
    q = np.asarray(q_rad, float) * (RAD_TO_DEG if unit == "deg" else 1.0)
    tfmt = "%.3f" if time_unit == "ms" else "%.6f"
    qfmt = "%.7f" if unit == "deg" else "%.10f"
    head = separator.join([time_name or ("t_ms" if time_unit == "ms" else "t"), *names])
    lines = [head]
    for tk, qk in zip(t, q):
        cells = [tfmt % tk] + ["" if not np.isfinite(v) else qfmt % v for v in qk]
        lines.append(separator.join(cells))
    return atomic_write_text(file, "\n".join(lines) + "\n", overwrite=overwrite)
