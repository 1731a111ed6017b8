"""Where a robot's built-in paths go: its shoulder point and reach, and the rule that
places and scales the KR6's path programs in the reach of any 6R arm.

The built-in programs (``reference``, ``circles``, ``calibration``, ``long``) are
written for the KR6 (``paths/data``).  For another arm they are moved and scaled,
as a whole, by one documented rule::

    p' = c' + s · (p − c_KR6),        s = R / R_KR6

``c = (0, 0, h)`` is the point of the A1 axis at the height ``h`` of the
shoulder (the origin of joint 2 at ``q = 0``), so the path keeps its distance
from the A1 axis in proportion to the reach — A1 sweeps the same angles as on
the KR6 — and lies in front of the robot on the base's +x axis.
``R`` is the arm's reach from the shoulder to the wrist centre,
``R = |(p₃ − p₂)⊥a₂| + |(p₅ − p₃)⊥a₃|`` (``pⱼ`` the origin of joint ``j``,
``⊥aⱼ`` the part normal to that joint's axis).  For the KR 6/2
``c = (0, 0, 0.675)`` m and ``R = 1.351`` m.

Every length of the program scales with ``s`` (points, radii, blends) and so does
every Cartesian speed, acceleration and jerk limit (the planner defaults
included): the path keeps the KR6's timing, the same joint motion in time, on a
smaller or larger arm.  Orientations (tool down) and rotation rates do not
change.  A robot whose shoulder and reach are within 2 mm of the KR6's keeps the
programs exactly as written.

Base clearance: on a robot whose base stands on the floor (gravity along −z of
the base frame) the placed path is then shifted up, as a whole, until its
lowest TCP point is :data:`BASE_CLEARANCE_M` above the base plane ``z = 0``::

    Δz = max(0, BASE_CLEARANCE_M − min_k z_TCP(k))

(small arms with a low shoulder would otherwise take the scaled
``calibration`` box below the plane the robot stands on, e.g. the UR5 to
z = −0.047 m).  A program of static poses joined by exact-stop lines (only
``LIN`` and ``WAIT`` moves, no blends: ``calibration``) is not shifted:
only its poses below the clearance are raised to it, ``z' = max(z,
BASE_CLEARANCE_M)`` (:func:`raise_poses`) — the poses need only span the
space, and the rest of the box stays where the rule put it, about the
robot's working paths (the UR5's box keeps its full size; lifted as a whole
it fitted only at 90 % and registered the arm frame worse).  The KR6's programs never come near the plane and
are not moved.

Fallbacks, when the robot cannot follow the placed program (out of reach, a
joint limit or speed), tried in this order and the first candidate whose
whole program the planner (IK within the joint limits) accepts is used:

1. the program shrunk about the shoulder, ``shrink`` = 0.9, 0.8, 0.7, 0.6
   (``p' = c' + shrink · s · (p − c_KR6)``);
2. the program shrunk about its own centre ``m`` (the centre of the bounding
   box of its points) and moved by ``d = (d_r u_r + d_z e_z) R``::

       p' = c' + s · (m − c_KR6) + shrink · s · (p − m) + d

   with ``u_r`` the horizontal direction from the A1 axis to the placed
   centre (the base's +x), ``d_r, d_z ∈ {0, ±0.1, ±0.2, ±0.3}`` (nearest
   offsets first; at equal distance radial before vertical, outwards
   before inwards, up before down) for each
   ``shrink`` = 1.0 … 0.6 in turn.  Arms whose joint limits keep the
   elbow away from the shoulder (the Kinova Jaco's A3 ≥ 19°) need the
   path moved outwards, which step 1 cannot do.

``meta["placement"]`` records the candidate used: ``scale`` (``shrink · s``)
and, for a step-2 candidate, ``about = "centre"``, ``offset_m`` (``d``, m)
and ``offset_reach`` (``(d_r, d_z)``).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from flexpath.paths.planner import PlannerLimits

#: The KR 6/2's shoulder point (m) and reach (m), from its DH table.
KR6_SHOULDER = np.array([0.0, 0.0, 0.675])
#: The KR6's joint speed limits, deg/s (DOMAIN §4): its own programs are planned as written only at these.
KR6_JOINT_SPEED_DEG_S = np.array([156.0, 156.0, 156.0, 343.0, 362.0, 659.0])
KR6_REACH = 0.68 + float(np.hypot(0.035, 0.67))

#: Geometry within this distance (m) of the KR6's keeps the programs unchanged.
SAME_AS_KR6_M = 2e-3

#: Lowest height (m) of the TCP above the base plane z = 0 on a placed built-in path of a
#: floor-mounted robot (see the module docstring).
BASE_CLEARANCE_M = 0.05

#: Share of each joint's speed limit a placed built-in path may use (the rest is kept for the
#: corrections of a learned controller; see the module docstring).
PLACED_JOINT_SPEED_FRACTION = 0.9

#: Keys of a move program that hold points (scaled and moved) or lengths/speeds (scaled).
_POINT_KEYS = ("start", "to", "via", "center")
_LENGTH_KEYS = ("blend", "v_max", "radius", "a_max", "j_max", "a_normal_max", "j_normal_max")


@dataclass(frozen=True)
class ArmGeometry:
    """Shoulder point and reach of a 6R arm (see the module docstring).

    Attributes
    ----------
    shoulder : (3,) ndarray
        ``(0, 0, h)``: the A1 axis at shoulder height, m, base frame.
    reach : float
        Shoulder to wrist centre, stretched, m.
    """

    shoulder: np.ndarray
    reach: float

    @property
    def scale(self) -> float:
        """``s = R / R_KR6``."""
        return self.reach / KR6_REACH

    @property
    def same_as_kr6(self) -> bool:
        """True when the KR6's programs are used as written."""
        return (abs(self.reach - KR6_REACH) < SAME_AS_KR6_M
                and float(np.linalg.norm(self.shoulder - KR6_SHOULDER)) < SAME_AS_KR6_M)

    def place(self, p: np.ndarray, *, shrink: float = 1.0, about: np.ndarray | None = None) -> np.ndarray:
        """``c' + s · (m − c_KR6) + shrink · s · (p − m)`` for points (…, 3), m; ``m = about`` (KR6 frame),
        by default the KR6's shoulder ``c_KR6``."""
        m = KR6_SHOULDER if about is None else np.asarray(about, float)
        return self.shoulder + self.scale * (m - KR6_SHOULDER) + shrink * self.scale * (np.asarray(p, float) - m)


def arm_geometry(model) -> ArmGeometry:
    """The shoulder point and reach of ``model`` (a :class:`~flexpath.robot.RobotModel`) at ``q = 0``."""
    pm = model.model
    data = pm.createData()
    q0 = np.zeros(pm.nq)
    pin.computeJointJacobians(pm, data, q0)
    p = [data.oMi[j].translation.copy() for j in range(pm.njoints)]
    axes = [data.J[3:, j - 1] / max(np.linalg.norm(data.J[3:, j - 1]), 1e-12) for j in range(1, pm.njoints)]

    def normal_part(v: np.ndarray, a: np.ndarray) -> np.ndarray:
        return v - (v @ a) * a

    a1, a2, a3 = axes[0], axes[1], axes[2]
    if a1[2] < 0:  # heights count upwards along the A1 axis, whichever way the URDF turns it
        a1 = -a1
    reach = float(np.linalg.norm(normal_part(p[3] - p[2], a2)) + np.linalg.norm(normal_part(p[5] - p[3], a3)))
    return ArmGeometry(shoulder=np.array([0.0, 0.0, float(p[2] @ a1)]), reach=reach)


def on_the_floor(gravity) -> bool:
    """True for a robot whose base stands on the floor: gravity along −z of its base frame."""
    g = np.asarray(gravity, float)
    return bool(g[2] < 0 and abs(g[2]) >= 0.99 * np.linalg.norm(g))


def base_lift(z_min: float, gravity) -> float:
    """``Δz`` (m) that brings a path's lowest TCP height ``z_min`` to the base clearance; 0 if not needed."""
    if not on_the_floor(gravity):
        return 0.0
    return max(0.0, BASE_CLEARANCE_M - float(z_min))


def is_pose_program(data: dict[str, Any]) -> bool:
    """True for a move program of static poses: only ``LIN`` and ``WAIT`` moves, every stop exact."""
    moves = data.get("move", [])
    blend0 = float(data.get("limits", {}).get("blend", PlannerLimits().blend))
    return bool(moves) and all(
        str(mv.get("type", "")).upper() == "WAIT"
        or (str(mv.get("type", "")).upper() == "LIN" and float(mv.get("blend", blend0)) == 0.0)
        for mv in moves)


def raise_poses(data: dict[str, Any], z_min: float) -> dict[str, Any]:
    """The pose program ``data`` with every point below ``z_min`` (m) raised to it (``z' = max(z, z_min)``)."""
    out = copy.deepcopy(data)

    def up(p):
        return [float(p[0]), float(p[1]), max(float(p[2]), float(z_min))]

    for key in _POINT_KEYS:
        if key in out:
            out[key] = up(out[key])
    for mv in out.get("move", []):
        for key in _POINT_KEYS:
            if key in mv:
                mv[key] = up(mv[key])
    return out


def program_centre(data: dict[str, Any]) -> np.ndarray:
    """Centre ``m`` of the bounding box of the points of the move program ``data`` (its frame), m."""
    pts = [data[k] for k in _POINT_KEYS if k in data]
    pts += [mv[k] for mv in data.get("move", []) for k in _POINT_KEYS if k in mv]
    p = np.asarray(pts, float).reshape(-1, 3)
    return 0.5 * (p.min(0) + p.max(0))


def radial_direction(data: dict[str, Any], geometry: ArmGeometry) -> np.ndarray:
    """``u_r``: the horizontal unit vector from the A1 axis to the placed centre of ``data`` (+x if on it)."""
    m = geometry.place(program_centre(data))
    h = np.array([m[0], m[1], 0.0])
    n = float(np.linalg.norm(h))
    return h / n if n > 1e-9 else np.array([1.0, 0.0, 0.0])


def place_program(data: dict[str, Any], geometry: ArmGeometry, *, shrink: float = 1.0,
                  q_seed_deg: np.ndarray | None = None, lift: float = 0.0,
                  about: str = "shoulder", offset: np.ndarray | None = None) -> dict[str, Any]:
    """The move program ``data`` moved and scaled into the reach of ``geometry``.

    ``shrink`` (≤ 1) scales it further about the shoulder point
    (``about="shoulder"``) or about the program's centre (``about="centre"``,
    :func:`program_centre`) — the fallbacks when the rule's placement is not
    followable; ``offset`` (3,) m then moves it and ``lift`` (m) shifts it up
    (the base clearance, :func:`base_lift`); ``q_seed_deg`` sets the
    configuration the path starts near (the robot's home pose).
    """
    if about not in ("shoulder", "centre"):
        raise ValueError(f"about must be 'shoulder' or 'centre', not {about!r}")
    s = geometry.scale * shrink
    m = None if about == "shoulder" else program_centre(data)
    up = np.array([0.0, 0.0, float(lift)]) + (np.zeros(3) if offset is None else np.asarray(offset, float))
    out = copy.deepcopy(data)

    def place(p):
        return (geometry.place(p, shrink=shrink, about=m) + up).tolist()

    for key in _POINT_KEYS:
        if key in out:
            out[key] = place(out[key])
    lim = {**{k: v for k, v in PlannerLimits().to_dict().items() if k in _LENGTH_KEYS or k == "blend"},
           **out.get("limits", {})}
    out["limits"] = {k: (float(v) * s if k in _LENGTH_KEYS else v) for k, v in lim.items()}
    out["limits"].setdefault("joint_speed_fraction", PLACED_JOINT_SPEED_FRACTION)
    for mv in out.get("move", []):
        for key in _POINT_KEYS:
            if key in mv:
                mv[key] = place(mv[key])
        for key in _LENGTH_KEYS:
            if key in mv:
                mv[key] = float(mv[key]) * s
    if q_seed_deg is not None:
        out["q_seed_deg"] = [float(v) for v in q_seed_deg]
    return out
