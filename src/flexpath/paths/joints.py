"""The robot's own path: joint-space CSV files and run records as path specs.

On a real cell the robot interpolates its own KRL program with its own
planner (acceleration, jerk, approximate positioning, override), so its
setpoints differ from any path flexpath plans.  The path it really runs is
read from what the robot reports: the ``ASPos`` of an RSI log, a KUKA.Trace
export of the axis setpoints, or a run record of ``flexpath rsi serve``
(whose ``q_desired`` is the ``ASPos`` the robot sent).  The TCP path follows
from the nominal forward kinematics.

Joint CSV (``t,A1..A6``)
------------------------
::

    # units: s, deg                  optional comment: time unit (s | ms), joint unit (deg | rad)
    t,A1,A2,A3,A4,A5,A6
    0.000,10.0,-80.0,95.0,0.0,40.0,0.0
    0.012,10.001,-80.002,95.003,0.0,40.0,0.0
    …

* Lines starting with ``#`` are comments; a comment ``units: T, J`` (or
  ``units=T,J``) gives the time unit ``s``/``ms`` and the joint unit
  ``deg``/``rad``.
* Separator ``,``, ``;`` or a tab (detected from the header line); with
  ``;`` or a tab a decimal comma (``12,5``) is accepted.
* The header names the columns, case-insensitive, each with an optional unit
  ``t[ms]``, ``t (s)``, ``t_ms``, ``A1[deg]``, ``A1 [°]``, ``A1_rad``:
  the time ``t``, ``time``, ``timestamp``, ``zeit`` or ``ipoc`` (the RSI
  millisecond counter, in ms); the joints ``A1..A6``, also written
  ``ASPos.A1`` / ``ASPos_A1`` (an RSI log).  Other columns (``AIPos.A1``,
  torques …) are ignored.
* Units: a unit in the column names wins, then the ``units`` comment;
  without either the time is in seconds and the joints in degrees (what an
  ASPos log and a KUKA.Trace export give).  A median time step above 0.1 s
  is refused (the time is in ms: say so).
* Every cell of the used columns must be a finite number, the times must
  increase; a path not starting at ``t = 0`` is shifted to start there.

Resampling to the cycle — the rules of the joint-log importer
(:mod:`flexpath.cell.logs.joint_log`): sample ``k`` is at ``t0 + k·T`` (``t0``
the first stamp).  A file with one row per cycle (median step = the cycle
±2 %, every stamp within 0.3 cycles of its cycle, no two rows on one cycle)
is *snapped*: each row is the sample of its nearest cycle, exactly (a file
on the cycle grid reads back bit for bit); at most
:data:`MAX_MISSING_CYCLES` missing cycles in a row are bridged by a cubic
spline through the cycles present, a longer gap is refused.  Any other file
(another rate, uneven stamps) is *interpolated*: a cubic spline through the
rows, evaluated on the cycle grid (linear for two rows).  The grid runs from
0 to the last stamp; a final partial cycle holds the last row.

Run records
-----------
``run.h5`` (:func:`flexpath.records.load_h5`) or its CSV form (a file whose
first line is ``# flexpath-record …``, :func:`flexpath.records.read_csv`):
the record's ``q_desired`` on its cycle grid, resampled by the rules above
when the record's cycle differs from the one asked for.

Checks
------
Joint range (rows of the file, then the resampled path) and joint speed
(the step per cycle of the resampled path, as the robot sees it), each
refused with the file, the row (line number, 1-based), the time and the
joint: ``"ride.csv: row 418 (t = 4.944 s): A5 = 131.2° beyond its limit +130°"``.
"""

from __future__ import annotations

import logging
import math
import os
import re
from pathlib import Path as FsPath

import numpy as np
from scipy.interpolate import CubicSpline

from flexpath.conventions import CYCLE_S, DEG_TO_RAD, N_JOINTS, RAD_TO_DEG, check_cycle
from flexpath.io import atomic_write_text
from flexpath.paths.ik import limit_message
from flexpath.paths.path import Path, PathError, read_path_text
from flexpath.paths.planner import path_kinematics
from flexpath.records import RecordError, load_h5, read_csv

logger = logging.getLogger(__name__)

__all__ = ["read_joint_path_csv", "read_record_path", "joint_path", "write_joint_path_csv", "is_joint_csv",
           "is_record_csv", "resample_to_cycle", "MAX_MISSING_CYCLES", "JOINT_CSV_COLUMNS"]

#: Columns written by :func:`write_joint_path_csv` (with ``# units: s, deg``).
JOINT_CSV_COLUMNS: tuple[str, ...] = ("t", "A1", "A2", "A3", "A4", "A5", "A6")

#: Missing cycles in a row that snapping bridges (as the joint-log importer).
MAX_MISSING_CYCLES: int = 2

#: A median time step above this (in the file's time unit read as s) means the unit is wrong.
MAX_MEDIAN_STEP_S: float = 0.1

_RECORD_MAGIC = "# flexpath-record"
_TIME_NAMES = ("t", "time", "timestamp", "zeit", "ipoc")
_UNITS = {"s": "s", "sec": "s", "ms": "ms", "msec": "ms", "deg": "deg", "°": "deg", "degree": "deg",
          "degrees": "deg", "grad": "deg", "rad": "rad"}
_NAME_RE = re.compile(
    r"^(?P<core>.*?)(?:\s*[\[\(]\s*(?P<br>[^\]\)]+?)\s*[\]\)]|[_\s](?P<suf>ms|msec|s|sec|deg|rad|°))$", re.IGNORECASE)
_JOINT_RE = re.compile(r"^(?:aspos[._ ]?)?a([1-6])$")
_UNITS_COMMENT_RE = re.compile(r"units\s*[:=]\s*([a-z°]+)\s*,\s*([a-z°]+)", re.IGNORECASE)


# ==========================================================================
# detection
# ==========================================================================
def _split_name(name: str) -> tuple[str, str | None]:
    """``"A1[deg]"`` → ``("a1", "deg")``; ``"t_ms"`` → ``("t", "ms")``; ``"A1"`` → ``("a1", None)``."""
    text = name.strip().strip('"').strip()
    m = _NAME_RE.match(text)
    if m and m.group("core").strip():
        unit = (m.group("br") or m.group("suf") or "").strip().lower()
        if unit in _UNITS:
            return m.group("core").strip().lower(), _UNITS[unit]
    return text.lower(), None


def _header_line(text: str) -> tuple[int, str] | None:
    for lineno, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if s and not s.startswith("#"):
            return lineno, line
    return None


def _separator(line: str) -> str:
    counts = {sep: line.count(sep) for sep in ("\t", ";", ",")}
    sep = max(counts, key=counts.get)
    return sep if counts[sep] else ","


def _first_line(file: FsPath) -> str:
    try:
        with open(file, encoding="utf-8-sig", errors="replace") as fh:
            return fh.readline()
    except OSError as exc:
        raise PathError(f"{file}: cannot read path file ({exc.strerror})") from None


def is_record_csv(file: str | os.PathLike[str]) -> bool:
    """True if ``file`` is a record written by :func:`flexpath.records.write_csv`."""
    return _first_line(FsPath(file)).startswith(_RECORD_MAGIC)


def is_joint_csv(file: str | os.PathLike[str]) -> bool:
    """True if the header of ``file`` names the joints ``A1..A6`` and no TCP column ``x``."""
    file = FsPath(file)
    try:
        text = file.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError):
        return False
    found = _header_line(text)
    if found is None:
        return False
    cores = [_split_name(c)[0] for c in found[1].split(_separator(found[1]))]
    return "x" not in cores and sum(bool(_JOINT_RE.match(c)) for c in cores) >= 1


# ==========================================================================
# joint CSV
# ==========================================================================
def read_joint_path_csv(file: str | os.PathLike[str], model, *, cycle_s: float = CYCLE_S) -> Path:
    """Read the robot's own joint path (``t,A1..A6``, format in the module docstring).

    Parameters
    ----------
    file : str or PathLike
        The joint CSV (an ASPos log, a KUKA.Trace export …).
    model : RobotModel
        Nominal kinematics (TCP path) and limits (checks).
    cycle_s : float
        Command cycle, s (12 ms or 4 ms).

    Returns
    -------
    Path
        ``q`` from the file on the cycle grid, ``x``, ``R`` = fk(q);
        ``meta["source_kind"] = "joints"``.

    Raises
    ------
    PathError
        One line naming the file, the row (and column or joint): unreadable
        file, missing or doubled column, a cell that is not a finite number,
        times not increasing, a gap too long to bridge, a joint beyond its
        range or speed.
    """
    file = FsPath(file)
    cycle_s = check_cycle(cycle_s)
    text = read_path_text(file)
    expected = "expected the header t,A1,A2,A3,A4,A5,A6 (s and degrees unless the names or a '# units: s, deg' " \
               "comment say otherwise)"
    comment_units: tuple[str, str] | None = None
    lines = text.splitlines()
    found = _header_line(text)
    if found is None:
        raise PathError(f"{file}: empty; {expected} and one row per sample")
    header_line, header = found
    for lineno, line in enumerate(lines[:header_line - 1], start=1):
        m = _UNITS_COMMENT_RE.search(line)
        if m:
            tu, ju = (_UNITS.get(v.lower()) for v in m.groups())
            if tu not in ("s", "ms") or ju not in ("deg", "rad"):
                raise PathError(f"{file}: row {lineno}: units comment {m.group(0)!r}; write "
                                "'# units: s, deg' (time s or ms, joints deg or rad)")
            comment_units = (tu, ju)
    sep = _separator(header)
    names = [c.strip() for c in header.split(sep)]
    split = [_split_name(c) for c in names]
    # -- columns -------------------------------------------------------------
    time_cols = [i for i, (core, _) in enumerate(split) if core in _TIME_NAMES]
    if not time_cols:
        raise PathError(f"{file}: row {header_line}: no time column (t, time, timestamp or ipoc); {expected}")
    if len(time_cols) > 1:
        raise PathError(f"{file}: row {header_line}: two time columns {names[time_cols[0]]!r} and "
                        f"{names[time_cols[1]]!r}; keep one")
    it = time_cols[0]
    joint_cols: dict[int, int] = {}
    for i, (core, _) in enumerate(split):
        m = _JOINT_RE.match(core)
        if not m:
            continue
        j = int(m.group(1)) - 1
        if j in joint_cols:
            raise PathError(f"{file}: row {header_line}: columns {names[joint_cols[j]]!r} and {names[i]!r} "
                            f"both name A{j + 1}; keep one")
        joint_cols[j] = i
    for j in range(N_JOINTS):
        if j not in joint_cols:
            raise PathError(f"{file}: row {header_line}: column 'A{j + 1}' missing; {expected}")
    ij = [joint_cols[j] for j in range(N_JOINTS)]
    ignored = [names[i] for i in range(len(names)) if i != it and i not in ij]
    # -- units ---------------------------------------------------------------
    time_unit = split[it][1] or ("ms" if split[it][0] == "ipoc" else None) or \
        (comment_units[0] if comment_units else "s")
    if time_unit not in ("s", "ms"):
        raise PathError(f"{file}: row {header_line}: column {names[it]!r}: time unit {time_unit!r}; use s or ms")
    units = {split[i][1] for i in ij} - {None}
    if len(units) > 1:
        raise PathError(f"{file}: row {header_line}: the joint columns name different units "
                        f"({', '.join(sorted(units))}); give all in deg or all in rad")
    joint_unit = units.pop() if units else (comment_units[1] if comment_units else "deg")
    if joint_unit not in ("deg", "rad"):
        raise PathError(f"{file}: row {header_line}: joint unit {joint_unit!r}; use deg or rad")
    # -- rows ------------------------------------------------------------------
    decimal_comma = sep in (";", "\t")
    used = [it, *ij]
    col_names = [names[i] for i in used]
    data: list[list[float]] = []
    rows: list[int] = []
    for lineno in range(header_line + 1, len(lines) + 1):
        line = lines[lineno - 1]
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        cells = line.split(sep)
        if len(cells) < max(used) + 1:
            raise PathError(f"{file}: row {lineno}: {len(cells)} values, the header has {len(names)} columns")
        vals = []
        for c, i in enumerate(used):
            cell = cells[i].strip().strip('"')
            try:
                v = float(cell.replace(",", ".") if decimal_comma else cell)
            except ValueError:
                raise PathError(f"{file}: row {lineno}, column {col_names[c]!r}: {cell!r} is not a number") from None
            if not math.isfinite(v):
                raise PathError(f"{file}: row {lineno}, column {col_names[c]!r}: {cell!r} is not finite; "
                                "a path needs every sample (cut the run or fill the row)")
            vals.append(v)
        data.append(vals)
        rows.append(lineno)
    if len(data) < 2:
        raise PathError(f"{file}: {len(data)} sample(s); a joint path needs at least 2 rows after the header")
    table = np.asarray(data)
    t = table[:, 0] * (1e-3 if time_unit == "ms" else 1.0)
    q = table[:, 1:] * (DEG_TO_RAD if joint_unit == "deg" else 1.0)
    step = np.diff(t)
    if np.any(step <= 0):
        r = int(np.argmax(step <= 0)) + 1
        raise PathError(f"{file}: row {rows[r]}, column {names[it]!r}: t = {table[r, 0]:g} {time_unit} is not after "
                        f"the previous row's {table[r - 1, 0]:g} {time_unit}; times must increase (one recording "
                        "per file)")
    med = float(np.median(step))
    if med > MAX_MEDIAN_STEP_S:
        raise PathError(f"{file}: column {names[it]!r}: median time step {med:g} s; a joint path needs a sample "
                        f"every cycle or faster — if the time is in ms, name the column 't[ms]' or add "
                        "'# units: ms, deg'")
    if joint_unit == "deg" and not units and comment_units is None and np.nanmax(np.abs(q)) < 2 * np.pi * DEG_TO_RAD:
        logger.warning("%s: joint unit not given: read as degrees (all values within ±6.3°: if they are "
                       "radians, name the columns A1[rad] … or add '# units: s, rad')", file)
    rows_a = np.asarray(rows)
    _check_rows_in_range(q, rows_a, t - t[0], model.limits, where=f"{file}: ")
    shift = float(t[0])
    if shift != 0.0:
        logger.info("%s: joint path starts at t = %g s; shifted to start at 0", file, shift)
    qk, info = resample_to_cycle(t - shift, q, cycle_s, rows=rows_a, where=f"{file}: ")
    row_of_k = info.pop("_row_of_k")
    meta = {"source": str(file), "source_kind": "joints", "rows": int(len(rows)), "time_shift_s": shift,
            "units": [time_unit, joint_unit], "ignored_columns": ignored, **info}
    return joint_path(qk, model, cycle_s=cycle_s, name=file.stem, where=f"{file}: ", rows=row_of_k, meta=meta)


def _check_rows_in_range(q: np.ndarray, rows: np.ndarray, t: np.ndarray, limits, *, where: str) -> None:
    lower, upper = np.asarray(limits.lower, float), np.asarray(limits.upper, float)
    bad = (q < lower - 1e-9) | (q > upper + 1e-9)
    if bad.any():
        r = int(np.argmax(bad.any(axis=1)))
        j = int(np.argmax(bad[r]))
        bound = upper[j] if q[r, j] > upper[j] else lower[j]
        raise PathError(f"{where}row {rows[r]} (t = {t[r]:.3f} s): {limit_message(j, q[r, j], bound)}; "
                        "is it the robot's path in this robot's axis convention?")


def resample_to_cycle(t: np.ndarray, q: np.ndarray, cycle_s: float, *, rows: np.ndarray | None = None,
                      where: str = "") -> tuple[np.ndarray, dict]:
    """Samples ``q`` (M, 6) at stamps ``t`` (from 0, increasing) → the cycle grid ``k·T``.

    Snap or interpolate by the rules of the module docstring (those of
    :func:`flexpath.cell.logs.resample_joints` in ``"auto"`` mode).

    Returns
    -------
    q : (n, 6) ndarray
        On the grid ``k·T``, ``k = 0 … n−1``, up to the last stamp (a final
        partial cycle holds the last sample).
    info : dict
        ``resample`` (``"snap"``/``"interpolate"``), ``max_jitter_ms``,
        ``bridged_cycles``, ``_row_of_k`` (the file row nearest each cycle).

    Raises
    ------
    PathError
        A gap longer than :data:`MAX_MISSING_CYCLES` cycles in a snapped file.
    """
    t = np.asarray(t, float)
    q = np.asarray(q, float)
    rows = np.arange(1, t.size + 1) if rows is None else np.asarray(rows)
    T = float(cycle_s)
    t_end = float(t[-1])
    # rel = t / T: cycle k sits at rel = k
    rel = t / T
    k_near = np.rint(rel).astype(int)
    jitter = np.abs(rel - k_near)
    step = float(np.median(np.diff(t)))
    snap = (abs(step - T) <= 0.02 * T and float(jitter.max()) <= 0.3
            and np.unique(k_near).size == k_near.size)
    info: dict = {"resample": "snap" if snap else "interpolate"}
    if snap:
        n = int(k_near[-1]) + 1
        out = np.full((n, q.shape[1]), np.nan)
        out[k_near] = q
        row_of_k = np.zeros(n, int)
        row_of_k[k_near] = rows
        info["max_jitter_ms"] = float(jitter.max() * T * 1e3)
        present = np.zeros(n, bool)
        present[k_near] = True
        missing = ~present
        if missing.any():
            edges = np.diff(np.r_[0, missing.astype(np.int8), 0])
            starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
            for a, b in zip(starts, stops):  # cycles a … b−1 missing, row_of_k[a−1] and row_of_k[b] exist
                if b - a > MAX_MISSING_CYCLES:
                    raise PathError(f"{where}rows {row_of_k[a - 1]}–{row_of_k[b]}: {b - a} cycles missing "
                                    f"(t = {a * T:.4g} … {(b - 1) * T:.4g} s); at most {MAX_MISSING_CYCLES} are "
                                    "bridged — record every cycle, or give the file at its own rate with exact "
                                    "time stamps")
                row_of_k[a:b] = row_of_k[a - 1]
            kk = np.flatnonzero(present)
            fill = np.flatnonzero(missing)
            out[fill] = CubicSpline(kk, out[kk], axis=0)(fill) if kk.size >= 3 else \
                np.column_stack([np.interp(fill, kk, out[kk, j]) for j in range(q.shape[1])])
            logger.info("%s%d missing cycle(s) bridged by a cubic spline", where, int(missing.sum()))
        info["bridged_cycles"] = int(missing.sum())
    else:
        n = int(math.floor(t_end / T + 1e-9)) + 1
        if t_end - (n - 1) * T > 1e-9 * max(1.0, t_end):
            n += 1
        tau = np.minimum(np.arange(n) * T, t_end)
        if t.size >= 3:
            out = CubicSpline(t, q, axis=0)(tau)
        else:
            out = np.column_stack([np.interp(tau, t, q[:, j]) for j in range(q.shape[1])])
        idx = np.clip(np.searchsorted(t, tau), 0, t.size - 1)
        prev = np.clip(idx - 1, 0, t.size - 1)
        row_of_k = np.where(np.abs(t[prev] - tau) < np.abs(t[idx] - tau), rows[prev], rows[idx])
        info["rate_hz"] = 1.0 / step
        info["bridged_cycles"] = 0
        logger.info("%sresampled from %.4g Hz to the %g ms cycle by a cubic spline", where, 1.0 / step, T * 1e3)
    info["_row_of_k"] = row_of_k
    return out, info


# ==========================================================================
# records
# ==========================================================================
def read_record_path(file: str | os.PathLike[str], model, *, cycle_s: float = CYCLE_S) -> Path:
    """The desired joints ``q_desired`` of a run record (``.h5`` or its CSV form) as a path.

    A record of ``flexpath rsi serve`` without ``--path`` holds the robot's
    own setpoints (``ASPos``) there.  A record at another cycle is resampled
    by the rules of :func:`resample_to_cycle`.

    Raises
    ------
    PathError
        The file is not a readable record (the record reader's reason), or
        its joints leave the robot's range or speed.
    """
    file = FsPath(file)
    cycle_s = check_cycle(cycle_s)
    try:
        record = read_csv(file) if file.suffix.lower() == ".csv" else load_h5(file)
    except FileNotFoundError:
        raise PathError(f"{file}: record file not found") from None
    except RecordError as exc:
        raise PathError(f"{exc}; a record path spec needs a run record (flexpath rsi serve --record, "
                        "flexpath simulate --out …)") from None
    qd = np.asarray(record.q_desired, float)
    if not np.all(np.isfinite(qd)):
        k = int(np.argmax(~np.all(np.isfinite(qd), axis=1)))
        raise PathError(f"{file}: q_desired of cycle {k} is not finite; the record does not hold a whole path")
    rec_cycle = record.cycle_s
    meta = {"source": str(file), "source_kind": "record", "record_cycle_s": rec_cycle,
            "record_path": record.meta.get("path"), "record_source": record.meta.get("source"),
            "rows": int(record.n), "time_shift_s": 0.0}
    if abs(rec_cycle - cycle_s) < 1e-9:
        row_of_k = np.arange(record.n)
        meta.update(resample="none", bridged_cycles=0)
    else:
        qd, info = resample_to_cycle(np.arange(record.n) * rec_cycle, qd, cycle_s, rows=np.arange(record.n),
                                     where=f"{file}: ")
        row_of_k = info.pop("_row_of_k")
        meta.update(info)
    return joint_path(qd, model, cycle_s=cycle_s, name=file.stem, where=f"{file}: ", rows=row_of_k, meta=meta,
                      row_word="record cycle")


# ==========================================================================
# the path
# ==========================================================================
def joint_path(q: np.ndarray, model, *, cycle_s: float = CYCLE_S, name: str = "joints", where: str = "",
               rows: np.ndarray | None = None, meta: dict | None = None, row_word: str = "row") -> Path:
    """A :class:`Path` from joint angles on the cycle grid: TCP by the nominal forward kinematics.

    Parameters
    ----------
    q : (N, 6) ndarray
        Desired joint angles at ``t_k = k·cycle_s``, rad.
    model : RobotModel
        Nominal kinematics and limits.
    rows : (N,) ndarray of int, optional
        The source row of each sample (for messages); default the sample index.

    Raises
    ------
    PathError
        A sample beyond a joint's range, or a step beyond a joint's speed
        limit (naming ``where``, the row, the time and the joint).
    """
    q = np.ascontiguousarray(q, dtype=float)
    if q.ndim != 2 or q.shape[1] != N_JOINTS or q.shape[0] < 2:
        raise PathError(f"{where}joint path of shape {q.shape}; expected (N ≥ 2, 6)")
    cycle_s = check_cycle(cycle_s)
    rows = np.arange(q.shape[0]) if rows is None else np.asarray(rows)
    lim = model.limits
    t = np.arange(q.shape[0]) * cycle_s
    _check_rows_in_range(q, rows, t, lim, where=where)
    # speed as the robot sees it: the step per cycle
    speed = np.abs(np.diff(q, axis=0)) / cycle_s
    bad = speed > np.asarray(lim.max_speed, float) * (1.0 + 1e-3)
    if bad.any():
        k = int(np.argmax(bad.any(axis=1)))
        j = int(np.argmax(bad[k] * speed[k] / lim.max_speed))
        raise PathError(f"{where}{row_word} {rows[k + 1]} (t = {t[k + 1]:.3f} s): A{j + 1} moves at "
                        f"{speed[k, j] * RAD_TO_DEG:.1f}°/s, beyond its speed limit "
                        f"{lim.max_speed[j] * RAD_TO_DEG:.0f}°/s; is the time unit right (s or ms)?")
    x, R = model.fk_many(q, rotations=True)
    kin = path_kinematics(x, cycle_s)
    info = {
        "kind": "joints",
        "cycle_s": cycle_s,
        "n": int(q.shape[0]),
        "duration_s": float(q.shape[0] * cycle_s),
        "max_speed_m_s": float(kin["speed"].max(initial=0.0)),
        "max_a_tangential_m_s2": float(np.abs(kin["a_tangential"]).max(initial=0.0)),
        "max_a_normal_m_s2": float(kin["a_normal"].max(initial=0.0)),
        "max_joint_speed_ratio": (speed.max(axis=0, initial=0.0) / lim.max_speed).tolist(),
        "holds": [],
    }
    info.update(meta or {})
    for a in (q, x, R):
        a.flags.writeable = False
    return Path(name=name, cycle_s=cycle_s, x=x, R=R, q=q, meta=info)


def write_joint_path_csv(path: Path, file: str | os.PathLike[str], *, unit: str = "deg",
                         overwrite: bool = False) -> FsPath:
    """Write a path's joints as a joint CSV ``t,A1..A6`` (s, degrees by default), atomically.

    Values are written with ``repr``, so :func:`read_joint_path_csv` reads
    the path back to float precision (one rounding of the degree
    conversion).

    Raises
    ------
    FileExistsError
        ``file`` exists and ``overwrite`` is False (nothing is written).
    """
    if unit not in ("deg", "rad"):
        raise ValueError(f"unit {unit!r}: use 'deg' or 'rad'")
    scale = RAD_TO_DEG if unit == "deg" else 1.0
    out = [f"# flexpath joint path name={path.name} cycle_s={path.cycle_s!r} n={path.n}",
           f"# units: s, {unit}", ",".join(JOINT_CSV_COLUMNS)]
    t = path.t
    q = path.q * scale
    for k in range(path.n):
        out.append(",".join(repr(float(v)) for v in (t[k], *q[k])))
    return atomic_write_text(file, "\n".join(out) + "\n", overwrite=overwrite)
