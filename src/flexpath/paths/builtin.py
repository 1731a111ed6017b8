"""Built-in test paths, all planned at full speed (default :class:`PlannerLimits`) with the tool down.

The geometry of the first three lives in TOML move programs in ``paths/data``
(the same format as users' files, see :mod:`flexpath.paths.io`); ``long`` is
generated here from a fixed seed.  Figures below are for the nominal ``kr6``
at the 12 ms cycle (the 4 ms cycle gives the same motion, sampled 3× denser).
For any other arm the same programs are moved and scaled into its reach by
the rule of :mod:`flexpath.paths.workspace` (same timing, lengths × R/R_KR6).

``reference``
    The paper's horizontal reference path (Figure 3): a loop in the plane
    z = 0.75 m — from (1.10, −0.45) a 0.5 m line along +y blends into a full
    small circle of 80 mm diameter (counter-clockwise, tangent to the line),
    runs on 0.35 m, turns back on a half circle of r = 0.2 m, returns 0.85 m
    along −y at x = 0.70 m and turns back to the start (blends 20 mm).  A1
    sweeps 74°.  Length 3.21 m; top speed 1.47 m/s on the lines, 0.47 m/s in
    the small circle (held there by the 6 m/s² centripetal limit); the two
    turns are programmed at ≤ 0.5 m/s so that, as in the paper, the large
    deviations occur in the small circle.  6.7 s (560 cycles) with 0.3 s
    standstill before and 0.6 s after.
``circles``
    The paper's second path: larger horizontal and vertical circles at
    higher speed — a 0.4 m circle in the plane z = 0.70 m and one in the
    vertical plane x = 1.15 m, two turns each at 0.8 m/s (1.7× the small
    circle of ``reference``), joined by 0.3 m lines (blends 30 mm).  Length
    5.93 m; 8.8 s (732 cycles).
``calibration``
    14 static poses — the 8 corners and 6 face centres of the box
    x 0.75…1.35 m, y −0.3…0.3 m, z 0.45…1.05 m (0.6 m in each direction,
    non-coplanar) — each held still for 1.0 s, joined by exact-stop lines at
    full speed.  ``meta["holds"]`` lists the 14 hold windows
    ``[start_s, end_s]``: sample times within which the TCP and the joint
    angles are exactly constant (≥ 0.98 s each; the first one includes the
    initial standstill).  Length 6.31 m; 1.65 m/s top; 26.2 s.
``long``
    Deterministic 10-minute benchmark path (``numpy.random.default_rng(1999)``):
    472 mixed moves (201 lines, 130 arcs, 109 circles, 32 waits) in the box
    x 0.75…1.30 m, y −0.45…0.45 m, z 0.50…1.00 m — lines (random blends
    0–50 mm, some with the tool tilted up to 15° and turned up to 30° about
    the vertical), arcs through random via points, full and partial circles
    of 30–200 mm radius in horizontal and vertical planes, per-move speed
    limits and short waits (which appear in ``meta["holds"]``).  Length
    186.6 m, top speed 1.39 m/s; the motion ends at 590.7 s and the
    standstill is padded to exactly 600 s: 50 000 cycles at 12 ms (150 000
    at 4 ms).  Planning takes about 1.3 s (IK of the 50 000 samples 0.15 s).

Test paths (:data:`TEST_PATHS`)
-------------------------------
Paths no controller is trained on, in planes and places the training paths
do not visit, for measuring how a controller generalises (``python -m
benchmarks generalisation``).  They are accepted wherever a built-in name is
(:data:`NAMED_PATHS`) but are not in :data:`BUILTIN_PATHS`, so that studies
and checks iterating over the built-ins do not grow.  "standard" = the
desired−arm rms / max of the standard controller on the ``kr6`` twin of
seed 100, mm.

``vertical_circle``
    A 0.3 m circle in the vertical plane y = 0.35 m (``circles`` has its
    vertical circle in x = 1.15 m), centre (0.95, 0.35, 0.85): a 0.25 m line
    along +x at z = 0.70 m, two turns at 0.8 m/s, a 0.25 m line out (blends
    30 mm).  A2 and A3 carry the motion.  Length 2.39 m; 0.80 m/s top;
    4.3 s (362 cycles); standard 1.74 / 2.63 mm.
``inclined_circle``
    A 0.3 m circle in a plane tilted 45° about the x axis (normal
    (0, −1, 1)/√2), low on the robot's right, centre (0.95, −0.194, 0.756):
    in along +x at (−0.30, 0.65), two turns at 0.8 m/s, out along +x.
    Length 2.29 m; 0.80 m/s top; 4.2 s (352 cycles); standard 1.74 / 2.66 mm.
``vertical_loop``
    The loop of the generalisation issue: a 0.40 m × 0.30 m rectangle in the
    vertical plane y = −0.40 m (x 0.50…0.90, z 0.55…0.85 m: low and close in,
    A3 up to 143°), its corners arcs of r = 30 mm, all run at 0.6 m/s — the
    program raises the centripetal limit to 12 m/s² and its rate to
    600 m/s³ for this; blends 15 mm.  Length 1.35 m; 0.60 m/s top; 3.6 s
    (303 cycles); standard 1.65 / 6.22 mm.
``corners``
    Sharp corners at full speed, high above the other paths (z = 0.95 m):
    a zig-zag of four 0.25 m legs turning by 106° with 2 mm blends (passed
    at ≈0.05 m/s, held there by the centripetal limit), then
    four 0.3 m lines with exact stops (blend 0) at right-angle corners.
    Length 2.20 m; 0.89 m/s top; 11.9 s (989 cycles); standard
    0.23 / 1.15 mm.
``iso9283``
    The path test of ISO 9283, as its secondary descriptions give it (the
    standard's text is not public), in the diagonal plane C1-C2-C7-C8 of a
    0.5 m test cube centred at (0.95, 0, 0.80): the plane holds the y axis
    and (1, 0, 1)/√2, tilted 45° about y.  A rectangle with exact stops at
    its corners E1…E4 (10 % of the plane's extent in from its corners), then
    the large circle (diameter 80 % of the cube's edge, 0.4 m) and the small
    one (10 % of the large, 40 mm) about the plane's centre, all at full
    speed, then in to the centre.  Length 3.78 m; 1.37 m/s top; 8.3 s
    (693 cycles); standard 1.14 mm rms.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from flexpath.conventions import CYCLE_S, RAD_TO_DEG
from flexpath.paths.path import Path, PathError
from flexpath.paths.program import builtin_program, plan_program
from flexpath.paths.workspace import (
    BASE_CLEARANCE_M,
    KR6_JOINT_SPEED_DEG_S,
    PLACED_JOINT_SPEED_FRACTION,
    arm_geometry,
    base_lift,
    is_pose_program,
    place_program,
    radial_direction,
    raise_poses,
)

logger = logging.getLogger(__name__)

__all__ = ["BUILTIN_PATHS", "TEST_PATHS", "NAMED_PATHS", "builtin_path", "long_program", "LONG_SEED", "LONG_DURATION_S", "LONG_N_MOVES"]

#: The built-in paths proper: what studies, tests and reports iterate over.
BUILTIN_PATHS: tuple[str, ...] = ("reference", "circles", "calibration", "long")

#: Named test paths of the generalisation benchmark (untrained planes, places, corners, ISO 9283's path test);
#: accepted wherever a built-in name is, but not part of :data:`BUILTIN_PATHS`.
TEST_PATHS: tuple[str, ...] = ("vertical_circle", "inclined_circle", "vertical_loop", "corners", "iso9283")

#: Every name accepted by :func:`builtin_path` (and by ``load_path``).
NAMED_PATHS: tuple[str, ...] = BUILTIN_PATHS + TEST_PATHS

LONG_SEED: int = 1999
LONG_DURATION_S: float = 600.0
#: Moves of ``long``: chosen so that the nominal robot needs ~591 s; the rest is standstill.
LONG_N_MOVES: int = 472

#: Workspace box of ``long``: (min, max) of x, y, z, m.
_LONG_BOX = np.array([[0.75, 1.30], [-0.45, 0.45], [0.50, 1.00]])
_TOOL_DOWN_Q = np.array([0.0, 1.0, 0.0, 0.0])  # (qw, qx, qy, qz) of diag(1, −1, −1)


def builtin_path(name: str, model, *, cycle_s: float = CYCLE_S, hold_s: float | None = None) -> Path:
    """Plan the built-in path ``name`` for ``model`` at ``cycle_s``.

    ``hold_s`` (``calibration`` only) sets how long each pose is held, s
    (default 1.0, i.e. holds of ≥ 0.98 s): longer holds give the still-pose
    detection more to work with on a robot whose joints settle or creep
    after a stop (:func:`flexpath.method.registration.calibrate_static`).

    For a robot other than the KR6 the program is first moved and scaled into
    its reach (:mod:`flexpath.paths.workspace`) and started near the robot's
    home pose (``kinematics.mastering_deg``); if the robot cannot follow that
    placement (out of reach, a joint limit or speed), it is shrunk about the
    shoulder point in steps of 10 %, down to 60 %, and then shrunk about its
    own centre and moved radially and vertically by up to ±0.3 R (the
    fallbacks of :mod:`flexpath.paths.workspace`), with a warning.  On a
    floor-mounted robot it is then lifted to keep the TCP
    ``BASE_CLEARANCE_M`` above the base plane (a program of static poses,
    ``calibration``: only its poses below that height are raised).
    ``meta["placement"]`` records the scale and shoulder point used
    (``about``, ``offset_m`` and ``offset_reach`` if moved, ``lift_m`` if
    lifted, ``raised_to_m`` if poses were raised).

    Raises
    ------
    PathError
        Unknown name (listing the known ones), or the robot cannot follow the
        path (a user robot with other kinematics or tighter limits).
    """
    if name not in NAMED_PATHS:
        raise PathError(f"built-in path {name!r} unknown; use one of {', '.join(NAMED_PATHS)}")
    where = f"built-in path {name!r}"
    program = builtin_program(name) if name != "long" else long_program()
    if hold_s is not None:
        program = _with_hold(program, name, hold_s)
    geometry = arm_geometry(model)
    if geometry.same_as_kr6:
        if not np.allclose(model.limits.max_speed * RAD_TO_DEG, KR6_JOINT_SPEED_DEG_S):
            # the KR6's geometry with other joint speeds: keep the corrections' reserve too
            program = {**program, "limits": {**program.get("limits", {})}}
            program["limits"].setdefault("joint_speed_fraction", PLACED_JOINT_SPEED_FRACTION)
        return _plan(name, program, model, cycle_s, where, {})
    home = np.asarray(model.params.section("kinematics")["mastering_deg"], float)
    gravity = model.params.section("kinematics")["gravity"]
    u_r = radial_direction(program, geometry)
    error: PathError | None = None
    for about, shrink, (d_r, d_z) in _candidates():
        offset = (d_r * u_r + d_z * np.array([0.0, 0.0, 1.0])) * geometry.reach
        placed = place_program(program, geometry, shrink=shrink, q_seed_deg=home, about=about, offset=offset)
        meta = {"placement": {"scale": geometry.scale * shrink, "shoulder_m": geometry.shoulder.tolist(),
                              "reach_m": geometry.reach, "rule": "p' = c' + s (p - c_KR6)"}}
        if about == "centre":
            meta["placement"].update(about="centre", offset_m=offset.tolist(),
                                     offset_reach=[float(d_r), float(d_z)])
        try:
            path = _plan(name, placed, model, cycle_s, where, meta)
            lift = base_lift(path.x[:, 2].min(), gravity)
            if lift > 0 and is_pose_program(placed):
                # static poses: raise only those below the clearance (see paths.workspace)
                logger.info("%s: poses below %.2f m raised to it (base clearance)", where, BASE_CLEARANCE_M)
                placed = raise_poses(placed, BASE_CLEARANCE_M)
                meta["placement"]["raised_to_m"] = BASE_CLEARANCE_M
                path = _plan(name, placed, model, cycle_s, where, meta)
            elif lift > 0:
                logger.info("%s: lifted by %.3f m to keep the TCP %.2f m above the base plane", where, lift,
                            BASE_CLEARANCE_M)
                placed = place_program(program, geometry, shrink=shrink, q_seed_deg=home, lift=lift,
                                       about=about, offset=offset)
                meta["placement"]["lift_m"] = lift
                path = _plan(name, placed, model, cycle_s, where, meta)
        except PathError as exc:
            error = exc
            logger.debug("%s at scale %.3f about the %s, offset (%+.1f, %+.1f) R does not fit robot %r (%s)",
                         where, geometry.scale * shrink, about, d_r, d_z, model.params.name, exc)
            continue
        if shrink < 1.0 or about == "centre":
            logger.warning("%s placed at %.0f %% of the placement rule's scale about the %s, moved by "
                           "(%+.1f R radially, %+.1f R up), to fit robot %r", where, 100 * shrink, about, d_r, d_z,
                           model.params.name)
        return path
    raise PathError(f"{where} cannot be placed in the reach of robot {model.params.name!r}, even shrunk to "
                    f"{100 * _SHRINK_STEPS[-1]:.0f} % or moved by up to ±{_OFFSETS[-1]:g} R radially and "
                    f"vertically: {error}")


def _with_hold(program: dict[str, Any], name: str, hold_s: float) -> dict[str, Any]:
    """The program with every WAIT (the poses' holds) lasting ``hold_s``; only for ``calibration``."""
    if name != "calibration":
        raise PathError(f"a hold time is a setting of the built-in path 'calibration' (its poses), not of {name!r}")
    if not (isinstance(hold_s, (int, float)) and np.isfinite(hold_s) and 0.5 <= hold_s <= 60.0):
        raise PathError(f"hold time {hold_s!r} s of the calibration poses: give 0.5 … 60 s (default 1)")
    moves = [{**m, "time": float(hold_s)} if str(m.get("type", "")).upper() == "WAIT" else m
             for m in program["move"]]
    return {**program, "move": moves,
            "description": f"{program.get('description', name)} (holds of {hold_s:g} s)"}


#: Successive shrink factors tried when a placed built-in path does not fit the robot.
_SHRINK_STEPS = (1.0, 0.9, 0.8, 0.7, 0.6)
#: Radial and vertical offsets tried, in units of the reach R (see :mod:`flexpath.paths.workspace`).
_OFFSETS = (0.0, 0.1, 0.2, 0.3)


def _candidates():
    """``(about, shrink, (d_r, d_z))`` in the order tried (see :mod:`flexpath.paths.workspace`)."""
    for shrink in _SHRINK_STEPS:
        yield "shoulder", shrink, (0.0, 0.0)
    steps = sorted({sign * d for d in _OFFSETS for sign in (1, -1)})
    grid = sorted(((d_r, d_z) for d_r in steps for d_z in steps),
                  key=lambda d: (np.hypot(*d), abs(d[1]), -d[0], -d[1]))
    for shrink in _SHRINK_STEPS:
        for d in grid:
            if shrink < 1.0 or d != (0.0, 0.0):
                yield "centre", shrink, d


def _plan(name: str, data: dict[str, Any], model, cycle_s: float, where: str, meta: dict) -> Path:
    if name != "long":
        return plan_program(data, model, cycle_s=cycle_s, where=where, default_name=name,
                            extra_meta={"builtin": name, **meta})
    moves = data["move"]
    while True:
        try:
            return plan_program(data, model, cycle_s=cycle_s, where=where, default_name=name,
                                extra_meta={"builtin": name, "seed": LONG_SEED, "moves": len(moves), **meta})
        except PathError as exc:
            # a slower (user) robot: keep the duration, drop moves from the end
            if "more than total_s" not in str(exc) or len(moves) < 20:
                raise
            logger.warning("%s: this robot is too slow for %d moves in %g s; trying %d", where, len(moves),
                           LONG_DURATION_S, int(len(moves) * 0.97))
            moves = moves[: int(len(moves) * 0.97)]
            data = {**data, "move": moves}


def _in_box(points: np.ndarray, box: np.ndarray = _LONG_BOX) -> bool:
    return bool(np.all(points >= box[:, 0] - 1e-9) and np.all(points <= box[:, 1] + 1e-9))


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _tilted(rng: np.random.Generator) -> list[float]:
    """Tool-down orientation tilted ≤ 15° about a horizontal axis and turned ≤ 30° about z."""
    tilt_axis = np.array([np.cos(a := rng.uniform(0, 2 * np.pi)), np.sin(a), 0.0])
    R = (Rotation.from_rotvec(tilt_axis * np.radians(rng.uniform(0, 15)))
         * Rotation.from_rotvec([0, 0, np.radians(rng.uniform(-30, 30))])
         * Rotation.from_quat([1.0, 0.0, 0.0, 0.0]))  # scipy order (x, y, z, w): diag(1, −1, −1)
    x, y, z, w = R.as_quat()
    return [float(w), float(x), float(y), float(z)]


def long_program(*, seed: int = LONG_SEED, n_moves: int = LONG_N_MOVES,
                 duration_s: float = LONG_DURATION_S) -> dict[str, Any]:
    """The move program of ``long`` (a dict in the TOML program format), deterministic in ``seed``."""
    rng = np.random.default_rng(seed)
    box = _LONG_BOX
    p = np.array([1.05, 0.0, 0.75])
    moves: list[dict[str, Any]] = []
    blends = (0.0, 0.005, 0.01, 0.02, 0.02, 0.05)
    speeds = (None, None, None, 0.3, 0.8, 1.5)
    while len(moves) < n_moves:
        kind = rng.choice(["LIN", "CIRC", "CIRCLE", "WAIT"], p=[0.45, 0.25, 0.22, 0.08])
        mv: dict[str, Any] = {"type": str(kind)}
        if kind == "WAIT":
            mv["time"] = float(np.round(rng.uniform(0.1, 1.0), 3))
            moves.append(mv)
            continue
        if kind == "LIN":
            for _ in range(100):
                q = rng.uniform(box[:, 0], box[:, 1])
                if 0.05 < np.linalg.norm(q - p) < 0.7:
                    break
            mv["to"] = np.round(q, 4).tolist()
            if rng.random() < 0.3:
                mv["orientation"] = _tilted(rng) if rng.random() < 0.6 else _TOOL_DOWN_Q.tolist()
            end = np.asarray(mv["to"])
        elif kind == "CIRC":
            ok = False
            for _ in range(100):
                q = np.round(rng.uniform(box[:, 0], box[:, 1]), 4)
                chord = np.linalg.norm(q - p)
                if not 0.08 < chord < 0.6:
                    continue
                perp = np.cross(q - p, rng.normal(size=3))
                via = np.round(0.5 * (p + q) + _unit(perp) * chord * rng.uniform(0.15, 0.5), 4)
                arc = _arc_points(p, via, q)
                if arc is not None and _in_box(arc):
                    ok = True
                    break
            if not ok:
                continue
            mv["via"], mv["to"] = via.tolist(), q.tolist()
            end = q
        else:  # CIRCLE
            ok = False
            for _ in range(100):
                normal = [np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])][rng.integers(3)]
                r = float(np.round(np.exp(rng.uniform(np.log(0.03), np.log(0.2))), 4))
                ang = rng.uniform(0, 2 * np.pi)
                basis = np.linalg.svd(normal[None, :])[2][1:]
                radial = np.cos(ang) * basis[0] + np.sin(ang) * basis[1]
                c = p - r * radial
                phi = np.linspace(0, 2 * np.pi, 73)
                pts = c + r * (np.cos(phi)[:, None] * basis[0] + np.sin(phi)[:, None] * basis[1])
                if _in_box(pts) and abs(np.linalg.norm(p - c) - r) < 1e-3:
                    ok = True
                    break
            if not ok:
                continue
            turns = float(rng.choice([0.5, 1.0, 1.0, 1.5, 2.0]))
            mv.update(center=c.tolist(), normal=normal.tolist(), turns=turns)
            # where the circle ends
            w = p - c
            w -= (w @ normal) * normal
            rr = np.linalg.norm(w)
            u = w / rr
            v = np.cross(normal, u)
            end = c + rr * (np.cos(2 * np.pi * turns) * u + np.sin(2 * np.pi * turns) * v)
        b = blends[rng.integers(len(blends))]
        if b:
            mv["blend"] = b
        s = speeds[rng.integers(len(speeds))]
        if s is not None:
            mv["v_max"] = s
        moves.append(mv)
        p = np.asarray(end, float)
    return {"name": "long", "description": f"deterministic {duration_s:g} s benchmark path (seed {seed})",
            "start": [1.05, 0.0, 0.75], "total_s": duration_s, "limits": {"blend": 0.02}, "move": moves}


def _arc_points(p0: np.ndarray, via: np.ndarray, p1: np.ndarray, n: int = 49) -> np.ndarray | None:
    u1, u2 = via - p0, p1 - p0
    nv = np.cross(u1, u2)
    if np.linalg.norm(nv) < 1e-9:
        return None
    c = p0 + np.cross(u1 @ u1 * u2 - u2 @ u2 * u1, nv) / (2.0 * (nv @ nv))
    nn = _unit(nv)
    u = _unit(p0 - c)
    v = np.cross(nn, u)
    rho = np.linalg.norm(p0 - c)
    w = p1 - c
    span = np.arctan2(w @ v, w @ u) % (2 * np.pi)
    phi = np.linspace(0, span, n)
    return c + rho * (np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v)
