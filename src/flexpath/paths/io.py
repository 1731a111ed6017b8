"""User paths: TOML move programs and timed CSV paths; writing planned paths as CSV.

:func:`load_path` takes a *path spec* — what the CLI's path arguments take:

* a built-in name (``reference``, ``circles``, ``calibration``, ``long``, or a
  test path ``vertical_circle``, ``inclined_circle``, ``vertical_loop``,
  ``corners``, ``iso9283``; see :mod:`flexpath.paths.builtin`);
* ``file.toml`` — a move program, planned at full speed like the built-ins;
* ``file.csv`` — a timed TCP path (``t,x,y,z``), followed with its own timing;
* ``file.csv`` with the joints ``t,A1..A6`` — the robot's own joint path (an
  ASPos log, a KUKA.Trace export), see :mod:`flexpath.paths.joints`;
* ``run.h5`` (or a record's CSV form, first line ``# flexpath-record``) — the
  desired joints ``q_desired`` of a run record, e.g. the robot's ``ASPos``
  recorded by ``flexpath rsi serve --record`` without ``--path``.

A ``.csv`` is told apart by its first line and header: ``# flexpath-record``
→ record; a header with ``A1..A6`` and no ``x`` → joint path; otherwise a TCP
path.

TOML move programs are read by :mod:`flexpath.paths.program`.

CSV paths
---------
Header ``t,x,y,z`` (s, m, base frame) and optionally ``qw,qx,qy,qz`` (tool
orientation; default: tool down).  Columns ``q1..q6`` (as written by
:func:`write_path_csv`) are accepted and ignored: the joint angles are
recomputed for the robot at hand.  Lines starting with ``#`` are comments.
Times must increase; a path not starting at ``t = 0`` is shifted to start
there.  The path is resampled to the command cycle with cubic splines
(positions; rotation splines for orientations) — samples already on the
cycle are reproduced exactly — and refused if the robot cannot follow it:
out of reach, beyond a joint range, or faster than a joint's speed limit.
Row numbers in messages are line numbers of the file (1-based).
"""

from __future__ import annotations

import csv
import io as _io
import logging
import math
import os
import tomllib
from pathlib import Path as FsPath

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, RotationSpline

from flexpath.conventions import CYCLE_S, check_cycle
from flexpath.io import atomic_write_text
from flexpath.paths import builtin
from flexpath.paths import ik as _ik
from flexpath.paths import joints as _joints
from flexpath.paths.path import Path, PathError, matrix_from_quaternion, read_path_text
from flexpath.paths.planner import TOOL_DOWN, path_kinematics
from flexpath.paths.program import plan_program

logger = logging.getLogger(__name__)

#: Columns written by :func:`write_path_csv`.
CSV_COLUMNS: tuple[str, ...] = ("t", "x", "y", "z", "qw", "qx", "qy", "qz", "q1", "q2", "q3", "q4", "q5", "q6")


# ==========================================================================
# spec
# ==========================================================================
def load_path(spec: str | os.PathLike[str], model, *, cycle_s: float = CYCLE_S, ik_method: str = "auto") -> Path:
    """Resolve a path spec (built-in name, ``.toml`` program, ``.csv`` path or ``.h5`` record) to a :class:`Path`.

    Parameters
    ----------
    spec : str or PathLike
        See the module docstring.
    model : RobotModel
        Kinematics the path is planned / checked for.
    cycle_s : float
        Command cycle, s (12 ms or 4 ms).
    ik_method : {"auto", "analytic", "numeric"}

    Raises
    ------
    PathError
        Unknown spec, unreadable or invalid file (naming file, row/move and
        column/key), or a path the robot cannot follow.
    """
    cycle_s = check_cycle(cycle_s)
    text = os.fspath(spec)
    if text in builtin.NAMED_PATHS:
        return builtin.builtin_path(text, model, cycle_s=cycle_s)
    file = FsPath(text)
    suffix = file.suffix.lower()
    if suffix not in (".toml", ".csv", ".h5", ".hdf5"):
        raise PathError(f"path spec {text!r}: unknown; use one of {', '.join(builtin.NAMED_PATHS)}, "
                        "a .toml move program, a .csv timed path (t,x,y,z or the joints t,A1..A6) or a "
                        ".h5 run record")
    if not file.is_file():
        raise PathError(f"{file}: path file not found")
    if suffix == ".toml":
        return read_path_toml(file, model, cycle_s=cycle_s, ik_method=ik_method)
    if suffix in (".h5", ".hdf5") or _joints.is_record_csv(file):
        return _joints.read_record_path(file, model, cycle_s=cycle_s)
    if _joints.is_joint_csv(file):
        return _joints.read_joint_path_csv(file, model, cycle_s=cycle_s)
    return read_path_csv(file, model, cycle_s=cycle_s, ik_method=ik_method)


# ==========================================================================
# TOML
# ==========================================================================
def read_path_toml(file: str | os.PathLike[str], model, *, cycle_s: float = CYCLE_S, ik_method: str = "auto") -> Path:
    """Plan the move program of a TOML file (format in the module docstring)."""
    file = FsPath(file)
    text = read_path_text(file, encoding="utf-8")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise PathError(f"{file}: not valid TOML ({exc})") from None
    return plan_program(data, model, cycle_s=cycle_s, where=str(file), default_name=file.stem, ik_method=ik_method)


# ==========================================================================
# CSV
# ==========================================================================
def read_path_csv(file: str | os.PathLike[str], model, *, cycle_s: float = CYCLE_S, ik_method: str = "auto") -> Path:
    """Read a timed TCP path from CSV, resample it to the cycle and solve its joint angles.

    Raises
    ------
    PathError
        Naming the file, row and column: missing/unknown columns, non-numbers,
        non-increasing times, zero quaternions; or naming the sample and time:
        out of reach, beyond a joint range or speed limit.
    """
    file = FsPath(file)
    cycle_s = check_cycle(cycle_s)
    t, x, quat, shift = _read_csv_table(file)
    # resample at t_k = k·cycle over [0, t_end]; a final partial cycle holds the last pose
    t_end = float(t[-1])
    n = int(math.floor(t_end / cycle_s + 1e-9)) + 1
    if t_end - (n - 1) * cycle_s > 1e-9 * max(1.0, t_end):
        n += 1
    tau = np.minimum(np.arange(n) * cycle_s, t_end)
    on_grid = t.shape[0] == n and np.allclose(t, tau, rtol=0, atol=1e-9)
    if on_grid:
        X = x.copy()
    elif t.shape[0] >= 3:
        X = CubicSpline(t, x, axis=0)(tau)
    else:
        X = np.column_stack([np.interp(tau, t, x[:, j]) for j in range(3)])
    if quat is None:
        R = np.broadcast_to(TOOL_DOWN, (n, 3, 3)).copy()
    else:
        Rs = matrix_from_quaternion(quat)
        if on_grid:
            R = Rs
        elif t.shape[0] >= 3:
            R = RotationSpline(t, Rotation.from_matrix(Rs))(tau).as_matrix()
        else:
            R = Rotation.from_matrix(Rs)[np.searchsorted(t, tau, side="right").clip(1, t.size) - 1].as_matrix()
    prefix = f"{file}: "
    try:
        q = _ik.solve_ik(model, X, R, method=ik_method, cycle_s=cycle_s, check_limits=True, check_speeds=True)
    except PathError as exc:
        raise PathError(f"{prefix}{exc}") from None
    kin = path_kinematics(X, cycle_s)
    meta = {
        "kind": "csv",
        "source": str(file),
        "source_kind": "csv",
        "cycle_s": cycle_s,
        "n": int(n),
        "duration_s": float(n * cycle_s),
        "time_shift_s": shift,
        "rows": int(t.shape[0]),
        "resampled": not on_grid,
        "max_speed_m_s": float(kin["speed"].max(initial=0.0)),
        "max_a_tangential_m_s2": float(np.abs(kin["a_tangential"]).max(initial=0.0)),
        "max_a_normal_m_s2": float(kin["a_normal"].max(initial=0.0)),
        "max_joint_speed_ratio": ((np.abs(np.diff(q, axis=0)).max(axis=0, initial=0.0) / cycle_s)
                                  / model.limits.max_speed).tolist(),
        "holds": [],
    }
    return Path(name=file.stem, cycle_s=cycle_s, x=X, R=R, q=q, meta=meta)


def _read_csv_table(file: FsPath) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, float]:
    text = read_path_text(file)
    rows: list[tuple[int, list[str]]] = []
    for lineno, row in _numbered_rows(text):
        if not row or all(not c.strip() for c in row) or row[0].lstrip().startswith("#"):
            continue
        rows.append((lineno, row))
    expected = "expected the header t,x,y,z[,qw,qx,qy,qz] (s, m)"
    if not rows:
        raise PathError(f"{file}: empty; {expected} and one row per sample")
    header_line, header = rows[0]
    cols = [c.strip().lower() for c in header]
    allowed = {"t", "x", "y", "z", "qw", "qx", "qy", "qz", "q1", "q2", "q3", "q4", "q5", "q6"}
    for c in cols:
        if c not in allowed:
            raise PathError(f"{file}: row {header_line}: unknown column {c!r}; {expected} "
                            "(q1..q6 are accepted and ignored), or a joint path t,A1..A6")
    if len(set(cols)) != len(cols):
        dup = next(c for c in cols if cols.count(c) > 1)
        raise PathError(f"{file}: row {header_line}: column {dup!r} appears twice")
    for c in ("t", "x", "y", "z"):
        if c not in cols:
            raise PathError(f"{file}: column {c!r} missing; {expected}")
    qcols = [c for c in ("qw", "qx", "qy", "qz") if c in cols]
    if qcols and len(qcols) != 4:
        missing = [c for c in ("qw", "qx", "qy", "qz") if c not in cols]
        raise PathError(f"{file}: column {missing[0]!r} missing; give all of qw,qx,qy,qz or none")
    use = ["t", "x", "y", "z"] + qcols
    idx = [cols.index(c) for c in use]
    data = np.empty((len(rows) - 1, len(use)))
    lines = np.empty(len(rows) - 1, int)
    for r, (lineno, row) in enumerate(rows[1:]):
        if len(row) != len(cols):
            raise PathError(f"{file}: row {lineno}: {len(row)} values, the header has {len(cols)} columns")
        lines[r] = lineno
        for c, i in enumerate(idx):
            cell = row[i].strip()
            try:
                val = float(cell)
            except ValueError:
                raise PathError(f"{file}: row {lineno}, column {use[c]!r}: {cell!r} is not a number") from None
            if not math.isfinite(val):
                raise PathError(f"{file}: row {lineno}, column {use[c]!r}: {cell!r} is not finite")
            data[r, c] = val
    if data.shape[0] < 2:
        raise PathError(f"{file}: {data.shape[0]} sample(s); a timed path needs at least 2 rows after the header")
    t = data[:, 0]
    step = np.diff(t)
    if np.any(step <= 0):
        r = int(np.argmax(step <= 0)) + 1
        raise PathError(f"{file}: row {lines[r]}, column 't': t = {t[r]:g} s is not after the previous "
                        f"row's t = {t[r - 1]:g} s; times must increase")
    shift = float(t[0])
    if shift != 0.0:
        logger.info("%s: path starts at t = %g s; shifted to start at 0", file, shift)
        t = t - shift
    quat = None
    if qcols:
        quat = data[:, 4:8]
        norm = np.linalg.norm(quat, axis=1)
        if np.any(norm < 1e-9):
            r = int(np.argmax(norm < 1e-9))
            raise PathError(f"{file}: row {lines[r]}, columns qw..qz: zero quaternion; give a unit quaternion")
    return t, data[:, 1:4], quat, shift


def _numbered_rows(text: str):
    """(line number, cells) for every line of a CSV text (1-based line numbers)."""
    for lineno, line in enumerate(text.splitlines(), start=1):
        yield lineno, next(csv.reader([line])) if line.strip() else []


def write_path_csv(path: Path, file: str | os.PathLike[str], *, overwrite: bool = False) -> FsPath:
    """Write a planned path as CSV: ``t,x,y,z,qw,qx,qy,qz,q1..q6`` (s, m, rad), atomically.

    Values are written with ``repr`` so that :func:`load_path` reads the same
    numbers back.  A ``#`` comment line first records name and cycle.

    Raises
    ------
    FileExistsError
        ``file`` exists and ``overwrite`` is False (nothing is written).
    """
    quat = path.quaternions()
    out = _io.StringIO()
    out.write(f"# flexpath path name={path.name} cycle_s={path.cycle_s!r} n={path.n} units=s,m,rad\n")
    out.write(",".join(CSV_COLUMNS) + "\n")
    t = path.t
    for k in range(path.n):
        vals = [t[k], *path.x[k], *quat[k], *path.q[k]]
        out.write(",".join(repr(float(v)) for v in vals) + "\n")
    return atomic_write_text(file, out.getvalue(), overwrite=overwrite)
