"""Column mapping: which column of a log is the time, the joints, X/Y/Z, and in which units.

A ``columns.toml`` file describes the joint log and the tracker export; any
key may be left out (then it is detected from the header or inferred from
the data, and the report says so)::

    [joints]                    # the robot controller's joint log
    separator = ","             # ",", ";", "\\t" or " " (whitespace); default: detected
    decimal = "."               # "." or ","
    skip_rows = 0               # lines to skip before the header
    header = true               # false: no header line, select columns by number (1-based)
    time = "t_ms"               # column name or number
    time_unit = "ms"            # "s" or "ms"
    columns = ["A1", "A2", "A3", "A4", "A5", "A6"]
    unit = "deg"                # "deg" or "rad"
    t0 = 0.0                    # time stamp (time_unit) of the first command; default: first row
    resample = "auto"           # "auto", "snap" (one row per command cycle) or "interpolate"
    resolution = 0.001          # with unit = "inc": joint degrees per increment (one number or six)
    commands = ["…", …]         # KUKA.Trace: the 6 commanded-position channels (checked against the commands)
    byte_order = "little"       # KUKA.Trace / DIAdem: override the header's byte order ("little", "big")
    stamps = "header"           # ROS 2 bag: "header" (the messages' header stamps) or "receive" (bag times)

    [tracker]                   # the tracker export, in its own frame and clock
    separator = ";"
    time = "time_ms"
    time_unit = "ms"
    columns = ["X", "Y", "Z"]
    unit = "mm"                 # "m" or "mm"
    valid = "status"            # optional: a status column ...
    valid_values = [1]          # ... and the values that mean "sample valid"

For a KUKA.Trace / DIAdem export ``time`` and ``columns`` name channels (key
200 of the header), for a ROS 2 bag ``columns`` names the six joints in
``JointState.name`` (see :mod:`flexpath.cell.logs.diadem`, :mod:`flexpath.cell.logs.rosbag`).

Detected without a mapping (case-insensitive, with an optional unit suffix
``_ms``, ``_deg``, ``[mm]``, ``(rad)``, ``[°]`` …): time ``t``, ``time``,
``timestamp``, ``stamp``; joints ``A1..A6``, ``q1..q6``, ``J1..J6``,
``joint1..6``, ``joint_1..6``, ``axis1..6``, ``q_motor_1..6``; tracker
``x, y, z``, ``pos_x, pos_y, pos_z``; status ``valid``, ``status``.
"""

from __future__ import annotations

import os
import re
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from flexpath.cell.logs.table import LogError, Table

__all__ = ["LogFormat", "ColumnMap", "Columns", "resolve_columns", "split_unit",
           "JOINT_UNITS", "POSITION_UNITS", "TIME_UNITS"]

JOINT_UNITS: tuple[str, ...] = ("rad", "deg")
#: Joint units a mapping may name: also increments (with ``resolution``).
MAPPED_JOINT_UNITS: tuple[str, ...] = ("rad", "deg", "inc")
BYTE_ORDERS: tuple[str, ...] = ("little", "big")
STAMP_SOURCES: tuple[str, ...] = ("header", "receive")
POSITION_UNITS: tuple[str, ...] = ("m", "mm")
TIME_UNITS: tuple[str, ...] = ("s", "ms")
RESAMPLE_MODES: tuple[str, ...] = ("auto", "snap", "interpolate")

_UNIT_ALIASES = {"°": "deg", "degree": "deg", "degrees": "deg", "grad": "deg", "rad": "rad", "deg": "deg",
                 "mm": "mm", "m": "m", "ms": "ms", "s": "s", "sec": "s", "msec": "ms"}
_UNIT_RE = re.compile(
    r"^(?P<core>.*?)(?:\s*[\[\(]\s*(?P<br>[^\]\)]+?)\s*[\]\)]|[_\s](?P<suf>ms|msec|s|sec|mm|m|deg|rad|°))$",
    re.IGNORECASE,
)


def split_unit(name: str) -> tuple[str, str | None]:
    """``"t_ms"`` → ``("t", "ms")``, ``"X [mm]"`` → ``("x", "mm")``, ``"A1"`` → ``("a1", None)``.

    The core is lower-cased; the unit is normalised to ``s, ms, m, mm, rad,
    deg`` (``°`` → ``deg``) or None.
    """
    text = name.strip()
    m = _UNIT_RE.match(text)
    if m:
        unit = (m.group("br") or m.group("suf") or "").strip().lower()
        if unit in _UNIT_ALIASES and m.group("core").strip():
            return m.group("core").strip().lower(), _UNIT_ALIASES[unit]
    return text.lower(), None


_TIME_NAMES = ("t", "time", "timestamp", "stamp", "zeit", "t_robot", "t_dev")
_JOINT_PATTERNS = ("a{j}", "q{j}", "j{j}", "joint{j}", "joint_{j}", "joint {j}", "axis{j}", "axis_{j}",
                   "axis {j}", "q_motor_{j}", "q_{j}", "theta{j}")
_XYZ_PATTERNS = ("{a}", "pos_{a}", "pos{a}", "{a}_pos", "position_{a}", "tcp_{a}")
_VALID_NAMES = ("valid", "status", "ok", "state")


@dataclass(frozen=True)
class LogFormat:
    """How one log file is laid out (one table of ``columns.toml``).

    Attributes
    ----------
    separator : str or None
        ``","``, ``";"``, ``"\\t"``, ``" "`` (whitespace); None = detect.
    decimal : str
        ``"."`` or ``","``.
    skip_rows : int
        Lines before the header.
    header : bool
        The file has a header line.
    time : str or int or None
        Time column, by name or 1-based number; None = detect.
    time_unit : str or None
        ``"s"`` or ``"ms"``; None = from the column name, else inferred.
    columns : tuple of (str or int), or None
        The 6 joint columns or the 3 X/Y/Z columns; None = detect.
    unit : str or None
        ``"rad"``/``"deg"`` (joints) or ``"m"``/``"mm"`` (tracker); None =
        from the column names, else inferred.
    t0 : float or None
        Joint log: time stamp (in ``time_unit``) at which the first command
        was sent; None = the first row.
    resample : str
        Joint log: ``"auto"``, ``"snap"`` or ``"interpolate"`` (see
        :func:`flexpath.cell.logs.resample_joints`).
    valid : str or int or None
        Tracker: a status column; None = detect (``valid``/``status``), and
        without one every finite row is valid.
    valid_values : tuple of float
        Tracker: status values that mean valid.
    resolution : tuple of 6 float or None
        Joints with ``unit = "inc"``: joint degrees per increment, per axis.
    commands : tuple of 6 str or None
        KUKA.Trace: the commanded-position channels; None = detect.
    byte_order : str or None
        DIAdem: ``"little"`` or ``"big"``; None = the header's (key 112).
    stamps : str
        ROS 2 bag: ``"header"`` (default) or ``"receive"`` time stamps.
    """

    separator: str | None = None
    decimal: str = "."
    skip_rows: int = 0
    header: bool = True
    time: str | int | None = None
    time_unit: str | None = None
    columns: tuple[str | int, ...] | None = None
    unit: str | None = None
    t0: float | None = None
    resample: str = "auto"
    valid: str | int | None = None
    valid_values: tuple[float, ...] = (1.0,)
    resolution: tuple[float, ...] | None = None
    commands: tuple[str, ...] | None = None
    byte_order: str | None = None
    stamps: str = "header"


_COMMON_KEYS = {"separator", "decimal", "skip_rows", "header", "time", "time_unit", "columns", "unit"}
_KEYS = {"joints": _COMMON_KEYS | {"t0", "resample", "resolution", "commands", "byte_order", "stamps"},
         "tracker": _COMMON_KEYS | {"valid", "valid_values", "byte_order", "stamps"}}


@dataclass(frozen=True)
class ColumnMap:
    """The contents of a ``columns.toml`` mapping file (see the module docstring)."""

    joints: LogFormat = field(default_factory=LogFormat)
    tracker: LogFormat = field(default_factory=LogFormat)
    source: str | None = None

    @classmethod
    def from_toml(cls, file: str | os.PathLike[str]) -> "ColumnMap":
        """Read and check a mapping file.

        Raises
        ------
        FileNotFoundError
            No such file.
        LogError
            Not TOML, an unknown table or key, or a value of the wrong kind;
            the message names the key and lists what is allowed.
        """
        path = Path(file)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such mapping file")
        try:
            doc = tomllib.loads(path.read_text(encoding="utf-8"))
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise LogError(f"{path}: not a valid TOML file ({exc})") from None
        return cls.from_dict(doc, source=str(path))

    @classmethod
    def from_dict(cls, doc: dict[str, Any], *, source: str = "mapping") -> "ColumnMap":
        """Build from a parsed TOML document (see :meth:`from_toml`)."""
        unknown = set(doc) - set(_KEYS)
        if unknown:
            raise LogError(f"{source}: unknown table [{sorted(unknown)[0]}]; use [joints] and [tracker]")
        out = {}
        for kind in ("joints", "tracker"):
            table = doc.get(kind, {})
            if not isinstance(table, dict):
                raise LogError(f"{source}: '{kind}' must be a table ([{kind}])")
            out[kind] = _parse_format(table, kind, source)
        return cls(joints=out["joints"], tracker=out["tracker"], source=source)


def _parse_format(table: dict[str, Any], kind: str, source: str) -> LogFormat:
    where = f"{source}: [{kind}]"
    unknown = set(table) - _KEYS[kind]
    if unknown:
        raise LogError(f"{where}: unknown key {sorted(unknown)[0]!r}; allowed: {', '.join(sorted(_KEYS[kind]))}")
    fmt = LogFormat()
    changes: dict[str, Any] = {}

    def choice(key: str, allowed: tuple[str, ...]) -> None:
        if key in table:
            val = table[key]
            if not isinstance(val, str) or val.lower() not in allowed:
                raise LogError(f"{where}: {key} = {val!r}; use one of {', '.join(map(repr, allowed))}")
            changes[key] = val.lower()

    def column(val: Any, key: str) -> str | int:
        if isinstance(val, bool) or not isinstance(val, (str, int)) or (isinstance(val, int) and val < 1):
            raise LogError(f"{where}: {key} = {val!r}; give a column name (string) or a number from 1")
        return val

    if "separator" in table:
        sep = table["separator"]
        if sep not in (",", ";", "\t", " "):
            raise LogError(f"{where}: separator = {sep!r}; use \",\", \";\", \"\\t\" or \" \" (whitespace)")
        changes["separator"] = sep
    if "decimal" in table:
        if table["decimal"] not in (".", ","):
            raise LogError(f"{where}: decimal = {table['decimal']!r}; use \".\" or \",\"")
        changes["decimal"] = table["decimal"]
    if "skip_rows" in table:
        val = table["skip_rows"]
        if isinstance(val, bool) or not isinstance(val, int) or val < 0:
            raise LogError(f"{where}: skip_rows = {val!r}; give a number of lines >= 0")
        changes["skip_rows"] = val
    if "header" in table:
        if not isinstance(table["header"], bool):
            raise LogError(f"{where}: header = {table['header']!r}; use true or false")
        changes["header"] = table["header"]
    if "time" in table:
        changes["time"] = column(table["time"], "time")
    choice("time_unit", TIME_UNITS)
    width = 6 if kind == "joints" else 3
    if "columns" in table:
        cols = table["columns"]
        if not isinstance(cols, list) or len(cols) != width:
            what = "the 6 joint columns A1..A6" if kind == "joints" else "the 3 columns X, Y, Z"
            raise LogError(f"{where}: columns = {cols!r}; give a list of {what} (names or numbers)")
        changes["columns"] = tuple(column(c, "columns") for c in cols)
    choice("unit", MAPPED_JOINT_UNITS if kind == "joints" else POSITION_UNITS)
    choice("byte_order", BYTE_ORDERS)
    choice("stamps", STAMP_SOURCES)
    if "resolution" in table:
        val = table["resolution"]
        vals = val if isinstance(val, list) else [val]
        if (len(vals) not in (1, 6) or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0
                                              for v in vals)):
            raise LogError(f"{where}: resolution = {val!r}; give the joint degrees per increment, one positive "
                           "number or a list of six")
        changes["resolution"] = tuple(float(v) for v in (vals * 6 if len(vals) == 1 else vals))
    if "commands" in table:
        cmds = table["commands"]
        if not isinstance(cmds, list) or len(cmds) != 6 or not all(isinstance(c, str) for c in cmds):
            raise LogError(f"{where}: commands = {cmds!r}; give the 6 commanded-position channel names A1..A6")
        changes["commands"] = tuple(cmds)
    if "t0" in table:
        val = table["t0"]
        if isinstance(val, bool) or not isinstance(val, (int, float)):
            raise LogError(f"{where}: t0 = {val!r}; give the time stamp of the first command (time_unit)")
        changes["t0"] = float(val)
    choice("resample", RESAMPLE_MODES)
    if "valid" in table:
        changes["valid"] = column(table["valid"], "valid")
    if "valid_values" in table:
        vals = table["valid_values"]
        if not isinstance(vals, list) or not vals or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
            raise LogError(f"{where}: valid_values = {vals!r}; give a list of numbers, e.g. [1]")
        changes["valid_values"] = tuple(float(v) for v in vals)
    return replace(fmt, **changes)


@dataclass(frozen=True)
class Columns:
    """Resolved column positions of one table (0-based) and units from the header."""

    time: int
    values: tuple[int, ...]
    valid: int | None
    time_unit: str | None
    unit: str | None
    names: tuple[str, ...]

    def to_dict(self) -> dict[str, Any]:
        return {"columns": list(self.names)}


def _find(table: Table, spec: str | int, what: str, fmt_source: str) -> int:
    if isinstance(spec, int):
        if not 1 <= spec <= len(table.header):
            raise LogError(f"{table.file}: {what} column number {spec} is out of range; the file has "
                           f"{len(table.header)} columns ({', '.join(table.header)})")
        return spec - 1
    lowered = [h.lower() for h in table.header]
    if spec.lower() in lowered:
        return lowered.index(spec.lower())
    raise LogError(f"{table.file}: {what} column {spec!r} (from {fmt_source}) not found; the header has "
                   f"{', '.join(table.header)}")


def resolve_columns(table: Table, fmt: LogFormat, kind: str, *, fmt_source: str = "the mapping") -> Columns:
    """Find the time and value columns of a joint log (``kind="joints"``) or tracker export.

    Explicit columns of ``fmt`` win; otherwise the header is searched for the
    names listed in the module docstring.  Units named in the header are
    returned when the mapping does not give them.

    Raises
    ------
    LogError
        A column is missing or the header names different units for the
        joints (or for X/Y/Z); the message shows the header and the mapping
        keys to set.
    """
    parsed = [split_unit(h) for h in table.header]
    cores = [c for c, _ in parsed]
    width = 6 if kind == "joints" else 3
    hint = (f"name the columns in a mapping file ([{kind}] time = \"…\", columns = [...]) "
            f"and pass it with --map")
    # time
    if fmt.time is not None:
        i_t = _find(table, fmt.time, "time", fmt_source)
    else:
        hits = [i for i, c in enumerate(cores) if c in _TIME_NAMES]
        if not hits:
            raise LogError(f"{table.file}: no time column found in the header ({', '.join(table.header)}); "
                           f"expected t, time, t_ms, time_ms …; {hint}")
        i_t = hits[0]
    # values
    if fmt.columns is not None:
        idx = [_find(table, c, kind, fmt_source) for c in fmt.columns]
    else:
        idx = []
        keys = range(1, 7) if kind == "joints" else "xyz"
        patterns = _JOINT_PATTERNS if kind == "joints" else _XYZ_PATTERNS
        for key in keys:
            cands = [p.format(j=key, a=key) for p in patterns]
            found = None
            for cand in cands:
                if cand in cores:
                    found = cores.index(cand)
                    break
            if found is None:
                what = f"joint {key}" if kind == "joints" else f"{key.upper()}"
                raise LogError(f"{table.file}: no column for {what} in the header ({', '.join(table.header)}); "
                               f"expected {'A1..A6, q1..q6 or J1..J6' if kind == 'joints' else 'X, Y, Z'}; {hint}")
            idx.append(found)
    if len(set(idx)) != width or i_t in idx:
        raise LogError(f"{table.file}: the time and {kind} columns must be {width + 1} different columns; "
                       f"got {[table.header[i] for i in [i_t, *idx]]}")
    units = {parsed[i][1] for i in idx}
    if len(units) > 1:
        raise LogError(f"{table.file}: the header names different units for the {kind} columns "
                       f"({', '.join(table.header[i] for i in idx)}); use one unit or set 'unit' in the mapping")
    unit = units.pop()
    allowed = JOINT_UNITS if kind == "joints" else POSITION_UNITS
    if unit is not None and unit not in allowed:
        unit = None
    time_unit = parsed[i_t][1] if parsed[i_t][1] in TIME_UNITS else None
    # status column (tracker only)
    i_v = None
    if kind == "tracker":
        if fmt.valid is not None:
            i_v = _find(table, fmt.valid, "valid", fmt_source)
        else:
            hits = [i for i, c in enumerate(cores) if c in _VALID_NAMES and i not in idx and i != i_t]
            i_v = hits[0] if hits else None
    names = tuple(table.header[i] for i in [i_t, *idx] + ([i_v] if i_v is not None else []))
    return Columns(time=i_t, values=tuple(idx), valid=i_v, time_unit=time_unit, unit=unit, names=names)
