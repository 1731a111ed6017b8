"""Move programs: the TOML format of user paths and of the built-in ones, parsed and planned.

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
"""

from __future__ import annotations

import math
import tomllib
from importlib import resources
from typing import Any

import numpy as np

from flexpath.conventions import CYCLE_S, DEG_TO_RAD
from flexpath.paths.path import Path, PathError
from flexpath.paths.planner import Circ, Circle, Lin, PlannerLimits, Wait, plan_path

_MOVE_KEYS = {
    "LIN": ({"to"}, {"blend", "v_max", "orientation"}),
    "CIRC": ({"via", "to"}, {"blend", "v_max", "orientation"}),
    "CIRCLE": ({"center", "normal"}, {"turns", "radius", "start_angle_deg", "blend", "v_max", "orientation"}),
    "WAIT": ({"time"}, set()),
}
_TOP_KEYS = {"name", "description", "start", "orientation", "q_seed_deg", "total_s", "limits", "move"}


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


def builtin_program(name: str) -> dict[str, Any]:
    """The parsed TOML program of a built-in path stored in ``paths/data``."""
    text = resources.files("flexpath.paths").joinpath("data", f"{name}.toml").read_text(encoding="utf-8")
    return tomllib.loads(text)
