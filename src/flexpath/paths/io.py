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

TOML move programs
------------------
::

    name = "my path"                    # optional, default: the file name
    description = "…"                   # optional
    start = [1.05, -0.45, 0.70]         # TCP start point, m, base frame (required)
    orientation = [0.0, 1.0, 0.0, 0.0]  # optional start tool orientation (qw, qx, qy, qz);
                                        # default: tool pointing down
    q_seed_deg = [0, -60, 100, 0, 50, 0]  # optional: configuration to start near, degrees
    total_s = 600.0                     # optional: pad the final standstill to this duration

    [limits]                            # optional, any subset (defaults: PlannerLimits)
    v_max = 2.0          # m/s          a_max = 6.0      # m/s² (tangential)
    j_max = 40.0         # m/s³         a_normal_max = 6.0  # m/s² (centripetal)
    j_normal_max = 150.0 # m/s³         w_max = 3.5      # rad/s (tool rotation)
    blend = 0.02         # m (default round-over distance)
    standstill_before = 0.3   # s       standstill_after = 0.6  # s

    [[move]]
    type = "LIN"                        # LIN, CIRC, CIRCLE or WAIT (any case)
    to = [1.05, 0.05, 0.70]
    blend = 0.02                        # optional: round-over at 'to', m (0 = exact stop)
    v_max = 1.5                         # optional: speed limit of this move, m/s
    orientation = [0.0, 1.0, 0.0, 0.0]  # optional: tool orientation at 'to'

    [[move]]
    type = "CIRC"                       # arc from the current point through 'via' to 'to'
    via = [0.90, 0.60, 0.70]
    to = [0.75, 0.45, 0.70]

    [[move]]
    type = "CIRCLE"                     # circle from the current point, counter-clockwise
    center = [1.01, 0.05, 0.70]         # about 'normal'
    normal = [0.0, 0.0, 1.0]
    turns = 1.0                         # optional, default 1
    # radius = 0.04, start_angle_deg = 0.0   optional pair: checked against the current point

    [[move]]
    type = "WAIT"                       # exact stop and hold
    time = 1.0                          # s

Errors name the file, the move (1-based, as ``move 3 (CIRC)``) and the key.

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
from importlib import resources
from pathlib import Path as FsPath
from typing import Any

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, RotationSpline

from ..conventions import CYCLE_S, DEG_TO_RAD, check_cycle
from ..io import atomic_write_text
from . import ik as _ik
from . import joints as _joints
from .path import Path, PathError, read_path_text, matrix_from_quaternion
from .planner import TOOL_DOWN, Circ, Circle, Lin, PlannerLimits, Wait, path_kinematics, plan_path

logger = logging.getLogger(__name__)

__all__ = ["load_path", "read_path_toml", "plan_program", "parse_program", "read_path_csv", "write_path_csv",
           "builtin_program", "CSV_COLUMNS"]

#: Columns written by :func:`write_path_csv`.
CSV_COLUMNS: tuple[str, ...] = ("t", "x", "y", "z", "qw", "qx", "qy", "qz", "q1", "q2", "q3", "q4", "q5", "q6")

_MOVE_KEYS = {
    "LIN": ({"to"}, {"blend", "v_max", "orientation"}),
    "CIRC": ({"via", "to"}, {"blend", "v_max", "orientation"}),
    "CIRCLE": ({"center", "normal"}, {"turns", "radius", "start_angle_deg", "blend", "v_max", "orientation"}),
    "WAIT": ({"time"}, set()),
}
_TOP_KEYS = {"name", "description", "start", "orientation", "q_seed_deg", "total_s", "limits", "move"}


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
    from . import builtin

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


def plan_program(data: dict[str, Any], model, *, cycle_s: float = CYCLE_S, where: str = "program",
                 default_name: str = "path", ik_method: str = "auto", extra_meta: dict[str, Any] | None = None) -> Path:
    """Plan a parsed TOML program (a dict) at full speed; errors are prefixed with ``where``."""
    prog = parse_program(data, where=where)
    meta = {"source_kind": "toml", "description": prog["description"]}
    if extra_meta:
        meta.update(extra_meta)
    return plan_path(prog["start"], prog["moves"], model, name=prog["name"] or default_name,
                     limits=prog["limits"], cycle_s=cycle_s, orientation=prog["orientation"],
                     q_seed=prog["q_seed"], total_s=prog["total_s"], ik_method=ik_method, source=where, meta=meta)


def _num(v: Any, what: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise PathError(f"{what} must be a number, got {v!r}")
    if not math.isfinite(v):
        raise PathError(f"{what} must be finite, got {v!r}")
    return float(v)


def _vec(v: Any, n: int, what: str, unit: str) -> list[float]:
    if not isinstance(v, list) or len(v) != n:
        names = "[x, y, z]" if n == 3 else ("[qw, qx, qy, qz]" if n == 4 else f"{n} values")
        raise PathError(f"{what} must be {n} numbers {names}{unit}, got {v!r}")
    return [_num(c, what) for c in v]


def parse_program(data: dict[str, Any], *, where: str = "program") -> dict[str, Any]:
    """Validate a TOML move program; returns ``start``, ``moves``, ``limits`` … ready for :func:`plan_path`.

    Raises
    ------
    PathError
        Naming ``where``, the move index and the key.
    """
    unknown = set(data) - _TOP_KEYS
    if unknown:
        raise PathError(f"{where}: unknown top-level key {sorted(unknown)[0]!r}; known keys: {', '.join(sorted(_TOP_KEYS))}")
    if "start" not in data:
        raise PathError(f"{where}: key 'start' missing: the TCP start point [x, y, z] in m")
    start = _vec(data["start"], 3, f"{where}: 'start'", " in m")
    orientation = None
    if "orientation" in data:
        orientation = _vec(data["orientation"], 4, f"{where}: 'orientation'", "")
        _check_quat(orientation, f"{where}: 'orientation'")
    q_seed = None
    if "q_seed_deg" in data:
        q_seed = np.asarray(_vec(data["q_seed_deg"], 6, f"{where}: 'q_seed_deg'", " in degrees")) * DEG_TO_RAD
    total_s = None if "total_s" not in data else _num(data["total_s"], f"{where}: 'total_s'")
    for key in ("name", "description"):
        if key in data and not isinstance(data[key], str):
            raise PathError(f"{where}: '{key}' must be a string")
    limits = PlannerLimits()
    if "limits" in data:
        lim = data["limits"]
        if not isinstance(lim, dict):
            raise PathError(f"{where}: 'limits' must be a table [limits]")
        known = set(PlannerLimits.__dataclass_fields__)
        bad = set(lim) - known
        if bad:
            raise PathError(f"{where}: [limits] unknown key {sorted(bad)[0]!r}; known keys: {', '.join(sorted(known))}")
        values = {k: _num(v, f"{where}: [limits] '{k}'") for k, v in lim.items()}
        try:
            limits = PlannerLimits(**values)
        except PathError as exc:
            raise PathError(f"{where}: [limits] {exc}") from None
    raw = data.get("move")
    if not isinstance(raw, list) or not raw:
        raise PathError(f"{where}: no moves; add [[move]] tables (type = \"LIN\", to = [x, y, z], …)")
    moves = [_parse_move(m, k, where) for k, m in enumerate(raw, start=1)]
    return {"name": data.get("name"), "description": data.get("description", ""), "start": start,
            "orientation": orientation, "q_seed": q_seed, "total_s": total_s, "limits": limits, "moves": moves}


def _check_quat(q: list[float], what: str) -> None:
    if np.linalg.norm(q) < 1e-9:
        raise PathError(f"{what}: quaternion {q} has zero norm")


def _parse_move(m: Any, k: int, where: str):
    if not isinstance(m, dict):
        raise PathError(f"{where}: move {k} must be a table [[move]]")
    if "type" not in m:
        raise PathError(f"{where}: move {k}: key 'type' missing; use one of {', '.join(_MOVE_KEYS)}")
    kind = m["type"]
    if not isinstance(kind, str) or kind.upper() not in _MOVE_KEYS:
        raise PathError(f"{where}: move {k}: unknown type {kind!r}; use one of {', '.join(_MOVE_KEYS)}")
    kind = kind.upper()
    need, opt = _MOVE_KEYS[kind]
    tag = f"{where}: move {k} ({kind})"
    for key in sorted(need):
        if key not in m:
            raise PathError(f"{tag}: key '{key}' missing")
    extra = set(m) - need - opt - {"type"}
    if extra:
        raise PathError(f"{tag}: unknown key {sorted(extra)[0]!r}; known keys: {', '.join(sorted(need | opt))}")
    opts: dict[str, Any] = {}
    if "blend" in m:
        opts["blend"] = _num(m["blend"], f"{tag}: 'blend'")
    if "v_max" in m:
        opts["v_max"] = _num(m["v_max"], f"{tag}: 'v_max'")
    if "orientation" in m:
        q = _vec(m["orientation"], 4, f"{tag}: 'orientation'", "")
        _check_quat(q, f"{tag}: 'orientation'")
        opts["orientation"] = q
    try:
        if kind == "LIN":
            return Lin(_vec(m["to"], 3, f"{tag}: 'to'", " in m"), **opts)
        if kind == "CIRC":
            return Circ(_vec(m["via"], 3, f"{tag}: 'via'", " in m"), _vec(m["to"], 3, f"{tag}: 'to'", " in m"), **opts)
        if kind == "CIRCLE":
            radius = start = None
            if ("radius" in m) != ("start_angle_deg" in m):
                raise PathError("give both 'radius' and 'start_angle_deg', or neither")
            if "radius" in m:
                radius = _num(m["radius"], f"{tag}: 'radius'")
                start = _num(m["start_angle_deg"], f"{tag}: 'start_angle_deg'") * DEG_TO_RAD
            turns = _num(m.get("turns", 1.0), f"{tag}: 'turns'")
            return Circle(_vec(m["center"], 3, f"{tag}: 'center'", " in m"),
                          _vec(m["normal"], 3, f"{tag}: 'normal'", ""), radius, start, turns, **opts)
        return Wait(_num(m["time"], f"{tag}: 'time'"))
    except PathError as exc:
        msg = str(exc)
        if msg.startswith(where):
            raise
        if msg.startswith(f"{kind}: "):
            msg = msg[len(kind) + 2:]
        raise PathError(f"{tag}: {msg}") from None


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


def builtin_program(name: str) -> dict[str, Any]:
    """The parsed TOML program of a built-in path stored in ``paths/data``."""
    text = resources.files("flexpath.paths").joinpath("data", f"{name}.toml").read_text(encoding="utf-8")
    return tomllib.loads(text)
