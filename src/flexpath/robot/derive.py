"""A robot from its URDF alone: the parameters a URDF does not hold, derived by rules.

A URDF gives the kinematics, the link inertias and the joint position,
velocity and effort limits.  Everything else the twin needs is derived here
from the robot's *own* inertias, by rules calibrated on the built-in KR6 (so
that the rules applied to the KR6 give back ``kr6.toml``).  With
``I_j = M_jj(q_H)`` the link inertia joint ``j`` moves at the home pose
``q_H`` (the diagonal of the joint-space inertia matrix), ``R`` the arm's reach
(:func:`flexpath.paths.workspace.arm_geometry`) and the subscript ``K`` the
KR6's value of the same quantity::

    home pose q_H     tool down at the centre of the placed reference path,
                      the best-conditioned IK solution within the limits
                      (elbow in front and up among near-equals); also the mastering pose
    motor inertia     B_j = (B/I)_K,j · I_j                 same inertia ratio
    locked-motor mode f_j = f_K,j · (R_K / R)^½,            f = √(K/I) / 2π
                      main axes (A1–A3) clipped to 10…25 Hz, wrists to
                      [1.5 · max main, 145 Hz] (the KR6 A6: 143 Hz; keeps
                      the integration step of the KR6, see robot.stability)
    gear stiffness    K_j = I_j (2π f_j)²
    gear damping      D_j = ζ_K,j · 2 √(K_j I_j)            same damping ratio
    torque limit      the URDF's effort; if it gives none,
                      (τ_max/I)_K,j · I_j, at least 2 × the gravity torque at q_H
    friction          F_c,j = (F_c/J)_K,j · J_j,  F_v,j = (F_v/J)_K,j · J_j,
                      J = I + B: the KR6's friction decelerations
    disturbance       d_j = (d/J)_K,j · J_j                 (std, N·m; the KR6's
                      disturbance accelerations)
    speed limit       the URDF's velocity; if it gives none, the KR6's
    servo             the KR6's loop bandwidths (K_p, ω_v, ω_i): the velocity
                      gain is (B_j + I_j) ω_v, tuned on this robot's inertias
    link-length tolerance  ±0.5 mm · R / R_K (the KR6's, relative to the reach)
    gear ratio, encoder counts, encoder noise, disturbance corner, the other
    manufacturing tolerances ([variant]), cycle and servo rate: the KR6's
    weight balancer, tool offset: none (0), unless given; all inertias,
    a payload included, are the URDF's (``[inertia]`` is not used)
    optional physics  on, by :data:`SWITCH_RULES` (comment a key out to switch it off):
                      stiffening gear K_hi/K_lo = 2 with the knee at 10 % of
                      τ_max, Stribeck F_s = 1.5 F_c at 0.02 rad/s, gear hysteresis
                      1 % of τ_max, the servo's velocity and acceleration
                      feedforward 0.5, its velocity filter at f_servo/4
                      for a KUKA robot (its URDF's name or packages say so), the wrist
                      motors' coupling ``joints.wrist_coupling``, on in ``kr6``
                      (:func:`wrist_coupling_rule`); not written (off, as in ``kr6``):
                      RV-gear lost motion on the main axes (:func:`rv_lost_motion`,
                      per-joint ``joints.stiffness_ratio``)

The gear ratio sets only the encoder quantum at the joint,
``2π / (counts · ratio)`` (≈ 6·10⁻⁷ rad), and through it the excitation
amplitude (:class:`LearningScales` ``encoder``: the same number of counts).
A URDF's ``<transmission>`` ``mechanicalReduction`` is not read: vendor files
carry placeholders (the UR5's and UR3's say 1 for gears of ≈ 100:1, which
would make the excitation 155× the KR6's, 7.8° rms); where it is real it
changes little (the Kinova Jaco's 160 on every joint: −2 % excitation against
the KR6's 160, 160, 150).  Set ``[joints] gear_ratio`` to the real ratios if
they are known.

Every derived value is written to the robot file by ``flexpath robot init``
and can be edited there; ``flexpath robot check`` tells which values still
follow these rules and which were given.
"""

from __future__ import annotations

import copy
import json
import logging
import os
import re
import tomllib
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path as FsPath
from typing import Any

import numpy as np
import pinocchio as pin

from flexpath.conventions import DEG_TO_RAD, N_JOINTS, RAD_TO_DEG
from flexpath.io import atomic_path
from flexpath.paths.ik import NumericIK, PathError
from flexpath.paths.workspace import arm_geometry
from flexpath.robot.limits import KR6_LIMITS
from flexpath.robot.model import (CONTINUOUS_RANGE_RAD, DEFAULT_TOOL_FRAMES, TCP_FRAME, RobotModel, check_urdf_inertias,
                                  read_urdf)
from flexpath.robot.params import RobotParams, RobotSpecError, _builtin_data, _validate, load_robot

logger = logging.getLogger(__name__)

#: Band of the locked-motor modes of the main axes (A1–A3), Hz.
MAIN_BAND_HZ: tuple[float, float] = (10.0, 25.0)
#: Highest wrist mode the rule gives, Hz; wrists stay ≥ this factor × the highest main axis.
WRIST_MAX_HZ: float = 145.0
WRIST_OVER_MAIN: float = 1.5

#: Keys derived by the rules, with the rule in words (what ``robot check`` prints).
RULES: dict[tuple[str, str], str] = {
    ("kinematics", "mastering_deg"): "home pose: tool down at the centre of the placed reference path",
    ("joints", "motor_inertia"): "B = (B/I)_KR6 · I",
    ("joints", "gear_stiffness"): "K = I (2π f)², f = f_KR6 (R_KR6/R)^½ in the band",
    ("joints", "gear_damping"): "D = ζ_KR6 · 2√(K I)",
    ("joints", "coulomb_friction"): "F_c = (F_c/J)_KR6 · J, J = I + B",
    ("joints", "viscous_friction"): "F_v = (F_v/J)_KR6 · J",
    ("joints", "torque_limit"): "the URDF's effort",
    ("noise", "disturbance_torque"): "d = (d/J)_KR6 · J",
    ("variant", "link_length_abs"): "the KR6's 0.5 mm · R/R_KR6",
    ("limits", "lower_deg"): "the URDF's lower limit (continuous: −360°)",
    ("limits", "upper_deg"): "the URDF's upper limit (continuous: +360°)",
    ("limits", "max_speed_deg_s"): "the URDF's velocity",
}

#: The optional physics the learner must not assume (issue 25's switches; sources in ``kr6.toml``),
#: with the rule that derives each from the robot's own values.  ``robot init`` writes them on — as in
#: ``kr6.toml`` — with the values the rule gives; comment a line out to switch it off.  The keys are
#: :data:`flexpath.robot.params.PHYSICS_SWITCHES`.  The seventh switch, the fine interpolation with
#: look-ahead, is ``controller.interpolation``'s value, the KR6's ``"cubic_lookahead"``.
SWITCH_RULES: dict[tuple[str, str], str] = {
    ("joints", "stiffness_ratio"): "2: a harmonic drive's stiffness K3/K1 ≈ 1.8–2.0 (Harmonic Drive catalogues)",
    ("joints", "stiffness_knee_torque"): "10 % of the torque limit (between T1 and T2 of a gear of that size)",
    ("joints", "static_friction"): "F_s = 1.5 F_c (breakaway over Coulomb friction)",
    ("joints", "stribeck_velocity"): "0.02 rad/s at the joint",
    ("joints", "gear_hysteresis_torque"): "1 % of the torque limit (a harmonic drive's hysteresis loss 1–2 %)",
    ("controller", "velocity_feedforward"): "0.5 of the interpolated speed (our choice; not published)",
    ("controller", "acceleration_feedforward"): "0.5 of J_tune q̈_ref (our choice; not published)",
    ("controller", "velocity_filter_hz"): "a quarter of the servo rate (250 Hz at 1 kHz)",
}


def physics_switches(data: dict[str, Any]) -> dict[tuple[str, str], Any]:
    """The values :data:`SWITCH_RULES` give for a robot's parameter tables (``RobotParams.data``).

    Applied to the built-in KR6 they give the commented examples of ``kr6.toml``.
    """
    jt, ctl = data["joints"], data["controller"]
    tau = np.asarray(jt["torque_limit"], float)
    return {
        ("joints", "stiffness_ratio"): 2.0,
        ("joints", "stiffness_knee_torque"): _r(0.1 * tau, 3),
        ("joints", "static_friction"): _r(1.5 * np.asarray(jt["coulomb_friction"], float), 3),
        ("joints", "stribeck_velocity"): [0.02] * N_JOINTS,
        ("joints", "gear_hysteresis_torque"): _r(0.01 * tau, 3),
        ("controller", "velocity_feedforward"): [0.5] * N_JOINTS,
        ("controller", "acceleration_feedforward"): [0.5] * N_JOINTS,
        ("controller", "velocity_filter_hz"): _r(float(ctl["servo_rate_hz"]) / 4.0, 3)[0],
    }


#: Nabtesco's lost-motion band: the torsion between the mid-points of the hysteresis curve within ±3 % of
#: the rated torque (RV-E catalogue, "lost motion ≤ 1 arcmin" for the RV-20E/40E/80E/110E)
RV_LOST_MOTION_BAND = 0.03
#: RV-E: the peak (acceleration/braking) torque is 2.5 × the rated torque (RV-20E/40E/80E/110E: rated
#: 167/412/784/1078 N·m); the joint's torque limit is taken as that peak
RV_PEAK_OVER_RATED = 2.5


def rv_lost_motion(gear_stiffness, torque_limit, *, lost_motion_arcmin: float = 1.0,
                   band: float = RV_LOST_MOTION_BAND,
                   peak_over_rated: float = RV_PEAK_OVER_RATED) -> tuple[np.ndarray, np.ndarray]:
    """``(stiffness_ratio, stiffness_knee_torque)`` of RV (cycloidal) main-axis gears with lost motion LM.

    Nabtesco's lost motion is the torsion angle between the mid-points of the
    hysteresis curve within ``±τ_LM``, ``τ_LM = band · T_R`` (3 % of the rated torque
    ``T_R = τ_max / 2.5``): a soft zone of total width LM about zero torque, the
    rated rigidity beyond.  On the stiffening law of
    :func:`flexpath.robot.stability.stiffening_law` (``k(δ) = K_lo + (K_hi − K_lo)
    tanh²(δ/δ_c)``, ``k(δ_c) = K`` = ``gear_stiffness``, ``τ_s(δ_c) = T_c``) the rule
    puts the knee at the band's edge, ``δ_c = LM/2`` with ``T_c = τ_LM``, so the
    twin's gear twists by exactly LM between ``−τ_LM`` and ``+τ_LM``, and
    ``gear_stiffness`` keeps its meaning (the tangent at the knee).  With
    ``ρ = K LM / (2 τ_LM)`` (the knee's secant over its tangent, inverted) the ratio is::

        r = 1 + (ρ − 1) / (tanh²1 − ρ (1 − tanh 1))

    ``ρ ≤ 1``: a gear this stiff has no lost motion left to show (``r = 1``, linear);
    ``ρ ≥ tanh²1 / (1 − tanh 1) ≈ 2.43``: the law cannot put a knee of tangent ``K``
    at LM/2 (ValueError).  The rated rigidity ``K_hi = r K_lo`` comes out at
    1.37–1.55 × ``gear_stiffness`` for the KR6's A1–A3 (1 arcmin).  Applied to the
    built-in KR6 (A1–A3; A4–A6 keep their harmonic drives, ratio 2 with the knee at
    10 % of τ_max) it gives the commented example "RV main axes, harmonic-drive wrist"
    of ``kr6.toml``.
    """
    K = np.asarray(gear_stiffness, float)
    tau_lm = band * np.asarray(torque_limit, float) / peak_over_rated
    lm = np.radians(lost_motion_arcmin / 60.0)
    t1 = np.tanh(1.0)
    rho = K * lm / (2.0 * tau_lm)
    if np.any(rho >= t1 * t1 / (1.0 - t1)):
        raise ValueError(f"lost motion {lost_motion_arcmin:g} arcmin is too much for gears this stiff "
                         f"(K LM / 2τ_LM = {np.max(rho):.3g} ≥ {t1 * t1 / (1.0 - t1):.3g})")
    ratio = np.where(rho > 1.0, 1.0 + (rho - 1.0) / (t1 * t1 - rho * (1.0 - t1)), 1.0)
    return ratio, tau_lm


def rv_main_axes_example(data: dict[str, Any]) -> dict[tuple[str, str], list[float]]:
    """The commented ``kr6.toml`` example "RV main axes, harmonic-drive wrist" from a robot's tables.

    A1–A3: :func:`rv_lost_motion` at 1 arcmin; A4–A6: the harmonic drive of
    :data:`SWITCH_RULES` (ratio 2, knee at 10 % of the torque limit).  Rounded to
    3 significant digits, as written.
    """
    jt = data["joints"]
    tau = np.asarray(jt["torque_limit"], float)
    ratio, knee = rv_lost_motion(np.asarray(jt["gear_stiffness"], float)[:3], tau[:3])
    return {("joints", "stiffness_ratio"): _r(np.concatenate([ratio, [2.0] * 3]), 3),
            ("joints", "stiffness_knee_torque"): _r(np.concatenate([knee, 0.1 * tau[3:]]), 3)}


def kuka_wrist_coupling(gear_ratio) -> list[float]:
    """``[c45, c46, c56]`` (KUKA's ``$COUP_COMP``, joint units) of a KUKA-style wrist with these gear ratios.

    The KR16 C2's machine data (``$COUP_COMP``: c45 = −49/3350, c46 = 11022/309875,
    c56 = 124/3885; ``$RAT_MOT_AX`` A4–A6 −76.67/75.96/−27.75) give per unit of
    ``1/ratio`` of the driven axis ``κ45 = c45 r5 = −1.11`` and ``κ56 = c56 r6 = +0.886``;
    A6's motor shaft passes through A4 ahead of A6's reduction, so ``c46 − c45 c56 =
    1/r6`` (that identity holds on the four robots whose machine data we read).  The
    rule: ``c45 = −1.11/r5``, ``c56 = 0.886/r6``, ``c46 = 1/r6 + c45 c56``.  For the KR6's
    100/100/80: ``[−0.0111, 0.0124, 0.0111]`` (``kr6.toml``'s).  ``robot init`` writes it
    for a KUKA robot other than a KR AGILUS (:func:`wrist_coupling_rule`).
    """
    r = np.asarray(gear_ratio, float)
    c45, c56 = -1.11 / r[4], 0.886 / r[5]
    return _r([c45, 1.0 / r[5] + c45 * c56, c56], 3)


#: A KR AGILUS wrist's coupling ``[c45, c46, c56]``: the KR6 R900 C4SR's published ``$machine.dat``
#: (``$COUP_COMP[5,6]`` = −43/1760, the others 0; source in ``kr6.toml``).
AGILUS_WRIST_COUPLING: tuple[float, float, float] = (0.0, 0.0, -0.02443)


def urdf_robot_name(urdf: str | os.PathLike[str]) -> str:
    """The URDF's ``<robot name>`` (its file name without one)."""
    return ET.parse(urdf).getroot().get("name") or FsPath(urdf).stem


def wrist_coupling_rule(urdf: str | os.PathLike[str], gear_ratio) -> tuple[list[float] | None, str]:
    """``(joints.wrist_coupling or None, why)`` that ``robot init`` writes for a URDF robot.

    A URDF does not say where the wrist motors sit, so the make decides: KUKA
    puts the A5/A6 motors in the forearm, driving through the wrist axes (its
    machine data's ``$COUP_COMP``; the other makes' URDFs at hand — UR, ABB,
    FANUC, Franka — carry no such table, and a coupled wrist of another make is
    written by hand).  A robot is taken for a KUKA when its ``<robot name>``
    starts with ``kr`` and a number or names ``kuka``, or its mesh packages
    (``package://…``) do.  A KR AGILUS (``agilus`` in them, or a KR 6 / KR 10
    R700…R1100 name, or ``sixx``) gets :data:`AGILUS_WRIST_COUPLING`; another
    KUKA :func:`kuka_wrist_coupling` of its gear ratios.
    """
    text = FsPath(urdf).read_text(encoding="utf-8", errors="replace").lower()
    packages = " ".join(sorted(set(re.findall(r"package://([^/\"']+)", text))))
    name = urdf_robot_name(urdf).lower()
    kuka = "kuka" in name or "kuka" in packages or re.match(r"kr_?\d", name) is not None
    if not kuka:
        return None, "not a KUKA robot by its URDF's name and packages; write a coupled wrist by hand"
    agilus = ("agilus" in packages or "agilus" in name or "sixx" in name
              or re.search(r"kr_?(6|10)_?r(700|900|1100)", name) is not None)
    if agilus:
        return list(AGILUS_WRIST_COUPLING), "a KR AGILUS wrist, the KR6 R900 C4SR's machine data"
    return kuka_wrist_coupling(gear_ratio), "a KUKA wrist, the KR16's couplings per gear ratio"


@dataclass(frozen=True)
class KR6Reference:
    """The KR6's per-joint ratios the rules carry over (computed from ``kr6.toml``)."""

    inertia: np.ndarray
    reach: float
    motor_ratio: np.ndarray
    mode_hz: np.ndarray
    damping_ratio: np.ndarray
    torque_per_inertia: np.ndarray
    coulomb_per_inertia: np.ndarray
    viscous_per_inertia: np.ndarray
    disturbance_per_inertia: np.ndarray
    max_speed: np.ndarray


@lru_cache(maxsize=1)
def kr6_reference() -> KR6Reference:
    """The ratios of the built-in KR6 at its mastering pose."""
    p = load_robot("kr6")
    m = RobotModel.from_params(p)
    inertia = np.diag(m.mass_matrix(p.arr("kinematics", "mastering_deg") * DEG_TO_RAD))
    j = p.section("joints")
    K, D, tau = (np.asarray(j[k], float) for k in ("gear_stiffness", "gear_damping", "torque_limit"))
    J = inertia + np.asarray(j["motor_inertia"], float)
    return KR6Reference(
        inertia=inertia, reach=arm_geometry(m).reach,
        motor_ratio=np.asarray(j["motor_inertia"], float) / inertia,
        mode_hz=np.sqrt(K / inertia) / (2 * np.pi),
        damping_ratio=D / (2 * np.sqrt(K * inertia)),
        torque_per_inertia=tau / inertia,
        coulomb_per_inertia=np.asarray(j["coulomb_friction"], float) / J,
        viscous_per_inertia=np.asarray(j["viscous_friction"], float) / J,
        disturbance_per_inertia=p.arr("noise", "disturbance_torque") / J,
        max_speed=p.limits.max_speed)


def target_modes(reach: float, ref: KR6Reference | None = None) -> np.ndarray:
    """Locked-motor mode per joint (Hz) the rule asks of an arm of this reach (m)."""
    ref = ref or kr6_reference()
    f = ref.mode_hz * np.sqrt(ref.reach / reach)
    f[:3] = np.clip(f[:3], *MAIN_BAND_HZ)
    f[3:] = np.clip(f[3:], WRIST_OVER_MAIN * f[:3].max(), WRIST_MAX_HZ)
    return f


def home_pose(model: RobotModel) -> np.ndarray:
    """The home (and mastering) pose of an arm, rad (see the module docstring).

    Tool down at the centre of the placed ``reference`` loop; of the IK
    solutions from a grid of seeds, those within the joint limits (10° margin)
    whose smallest singular value of the (reach-normalised) Jacobian is at least
    half the best one; of those the one with the highest elbow, then the
    nearest to zero — preferring solutions with the elbow on the side of the
    target (shoulder front).

    Raises
    ------
    RobotSpecError
        No seed reaches the pose within the limits.
    """
    geo = arm_geometry(model)
    x = geo.place(np.array([0.90, 0.0, 0.75]))
    R = np.diag([1.0, -1.0, -1.0])
    lo, hi = model.limits.lower + 10 * DEG_TO_RAD, model.limits.upper - 10 * DEG_TO_RAD
    solver = NumericIK(model)
    grid = np.radians([-135, -90, -45, 0, 45, 90, 135, 180])
    found: list[tuple[float, float, float, np.ndarray]] = []
    scale = np.r_[np.full(3, 1.0 / geo.reach), np.ones(3)]
    seen: list[np.ndarray] = []
    for q2 in grid:
        for q3 in grid[[0, 1, 2, 4, 5, 6, 7]]:
            for q4 in np.radians([-90, 0, 90]):
                for q5 in np.radians([-90, 90]):
                    seed = _into_range(np.array([0.0, q2, q3, q4, q5, 0.0]), lo, hi)
                    try:
                        q = solver.solve(x[None], R[None], q_seed=seed)[0]
                    except PathError:
                        continue
                    # fold the turns of each joint into its limits, if it can be
                    q = q - 2 * np.pi * np.round(q / (2 * np.pi))
                    q = np.where(q > hi, q - 2 * np.pi, np.where(q < lo, q + 2 * np.pi, q))
                    if np.any(q < lo) or np.any(q > hi) or any(np.allclose(q, s, atol=1e-4) for s in seen):
                        continue
                    seen.append(q)
                    J = model.jacobian(q) * scale[:, None]
                    sigma = float(np.linalg.svd(J, compute_uv=False)[-1])
                    model.fk(q)
                    elbow = model.data.oMi[3].translation
                    front = bool(elbow[:2] @ x[:2] > 0.0)
                    found.append((sigma, float(elbow[2]), float(np.linalg.norm(q)), q, front))
    if not found:
        raise RobotSpecError(f"robot {model.params.name!r}: no joint configuration reaches the tool-down "
                             f"pose at ({x[0]:.3f}, {x[1]:.3f}, {x[2]:.3f}) m within the joint limits; "
                             "set kinematics.mastering_deg by hand, or, if the tool frame "
                             f"(tcp_frame = {model.params.data.get('tcp_frame') or 'the default'!r}) is not "
                             "the arm's flange, pass --tcp FRAME to robot init")
    if any(f[4] for f in found):
        found = [f for f in found if f[4]]
    best = max(f[0] for f in found)
    good = [f for f in found if f[0] >= 0.5 * best]
    good.sort(key=lambda f: (-round(f[1], 3), f[2]))
    return good[0][3]


def _into_range(q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Each angle moved by a whole turn into [lo, hi] where that is possible, else clipped."""
    out = q.copy()
    for j in range(q.size):
        for k in (0.0, 1.0, -1.0):
            v = q[j] + 2 * np.pi * k
            if lo[j] <= v <= hi[j]:
                out[j] = v
                break
        else:
            out[j] = np.clip(q[j], lo[j], hi[j])
    return out


@dataclass(frozen=True)
class UrdfRobot:
    """What ``robot init`` found in a URDF and derived from it.

    Attributes
    ----------
    data : dict
        The complete parameter set (the sections of ``kr6.toml``), SI units.
    joints : list of str
        The URDF names of A1..A6.
    locked : dict
        Joints locked, name → value.
    tcp_frame : str or None
    notes : list of str
        What was assumed (continuous joints, missing limits …), one line each.
    """

    data: dict[str, Any]
    joints: list[str]
    locked: dict[str, float]
    tcp_frame: str | None
    notes: list[str] = field(default_factory=list)


def derive_from_urdf(urdf: str | os.PathLike[str], *, tcp: str | None = None,
                     lock: dict[str, float] | None = None, name: str | None = None) -> UrdfRobot:
    """Read ``urdf`` and derive a complete parameter set by the rules of this module.

    Raises
    ------
    RobotSpecError
        The URDF cannot be read, has an unphysical inertia, not six free
        revolute joints, or no such frame ``tcp``.
    """
    urdf = str(FsPath(urdf).resolve())
    if not FsPath(urdf).is_file():
        raise RobotSpecError(f"{urdf}: URDF file not found")
    check_urdf_inertias(urdf)
    ref = kr6_reference()
    data = copy.deepcopy(_builtin_data("kr6"))
    data["name"] = name or FsPath(urdf).stem
    data["description"] = f"6-axis arm from {FsPath(urdf).name}; parameters the URDF lacks derived by flexpath"
    if tcp:
        data["tcp_frame"] = tcp
    data["locked_joints"] = {k: float(v) for k, v in (lock or {}).items()}
    data["kinematics"]["tool"] = [0.0, 0.0, 0.0]
    data["joints"]["balancer_a2"] = 0.0
    probe = RobotParams(name=data["name"], data=data, source=urdf, urdf_path=urdf)
    pm = read_urdf(probe)
    joints = [str(n) for n in pm.names[1:]]
    notes: list[str] = []
    if not tcp:
        tcp = _fallback_tool_frame(pm, notes)
        if tcp:
            data["tcp_frame"] = tcp
    spins = _tool_rotations(pm)
    lower, upper = np.array(pm.lowerPositionLimit), np.array(pm.upperPositionLimit)
    for j in range(N_JOINTS):
        if lower[j] >= upper[j]:
            notes.append(f"A{j + 1} ({joints[j]}): the URDF gives no position range; using ±360°")
            lower[j], upper[j] = -CONTINUOUS_RANGE_RAD, CONTINUOUS_RANGE_RAD
    speed = np.array(pm.velocityLimit)
    missing = speed <= 0
    speed[missing] = ref.max_speed[missing]
    for j in np.flatnonzero(missing):
        notes.append(f"A{j + 1} ({joints[j]}): the URDF gives no velocity limit; using the KR6's "
                     f"{ref.max_speed[j] * RAD_TO_DEG:.0f} °/s")
    continuous = _continuous_joints(urdf)
    for n in continuous:
        if n in joints:
            notes.append(f"A{joints.index(n) + 1} ({n}) is continuous in the URDF: treated as revolute, ±360°")
    data["limits"] = {"lower_deg": _r(lower * RAD_TO_DEG), "upper_deg": _r(upper * RAD_TO_DEG),
                      "max_speed_deg_s": _r(speed * RAD_TO_DEG)}
    _validate(data, urdf)
    model, q_home = _home_with_tool(data, urdf, spins)
    if spins:
        rpy = data["kinematics"]["tool_rpy_deg"]
        frame = tcp or next(n for n in DEFAULT_TOOL_FRAMES if pm.existFrame(n))
        notes.append(f"the z axis of {frame!r} does not point out of the flange along A6: tool_rpy_deg = {rpy} "
                     "turns the TCP frame so that it does (tool down then points the flange down), spun about "
                     "it so that the home pose is within the joint limits")
    data["kinematics"]["mastering_deg"] = _r(q_home * RAD_TO_DEG, 4)
    inertia = np.diag(model.mass_matrix(q_home))

    reach = arm_geometry(model).reach
    effort = np.array(pm.effortLimit)
    gravity = np.abs(model.gravity_torque(q_home))
    no_effort = effort <= 0
    effort[no_effort] = np.maximum(ref.torque_per_inertia[no_effort] * inertia[no_effort],
                                   2.0 * gravity[no_effort])
    for j in np.flatnonzero(no_effort):
        notes.append(f"A{j + 1} ({joints[j]}): the URDF gives no effort limit; derived {effort[j]:.3g} N·m")
    f = target_modes(reach, ref)
    K = inertia * (2 * np.pi * f) ** 2
    jt = data["joints"]
    B = ref.motor_ratio * inertia
    J = inertia + B
    jt["motor_inertia"] = _r(B)
    jt["gear_stiffness"] = _r(K)
    jt["gear_damping"] = _r(ref.damping_ratio * 2 * np.sqrt(K * inertia))
    jt["torque_limit"] = _r(effort)
    jt["coulomb_friction"] = _r(ref.coulomb_per_inertia * J)
    jt["viscous_friction"] = _r(ref.viscous_per_inertia * J)
    data["noise"]["disturbance_torque"] = _r(ref.disturbance_per_inertia * J)
    kr6_tol = float(_builtin_data("kr6")["variant"]["link_length_abs"])
    data["variant"]["link_length_abs"] = _r(kr6_tol * reach / ref.reach)[0]
    for (sec, key), v in physics_switches(data).items():  # the optional physics, sized for this robot
        data[sec][key] = v
    coupling, why = wrist_coupling_rule(urdf, jt["gear_ratio"])
    jt.pop("wrist_coupling", None)  # the KR6's, from the base
    if coupling is not None:
        jt["wrist_coupling"] = coupling
    notes.append(f"wrist motors {'coupled' if coupling else 'not coupled'}: {why}")
    _validate(data, urdf)
    return UrdfRobot(data=data, joints=joints, locked=dict(data["locked_joints"]),
                     tcp_frame=tcp or None, notes=notes)


def _fallback_tool_frame(pm, notes: list[str]) -> str | None:
    """None if the URDF has one of ``DEFAULT_TOOL_FRAMES``, else the last joint's frame (noted).

    Without a tool frame the TCP is the frame of the last joint; the robot file
    names it, so the file says which frame is used, and the note lists the
    URDF's frames on that joint for ``--tcp``.
    """

    own = [f for f in pm.frames if f.type != pin.FrameType.OP_FRAME]  # the URDF's frames, not flexpath's
    if any(str(f.name) in DEFAULT_TOOL_FRAMES for f in own):
        return None
    last = pm.njoints - 1
    used = str(pm.names[last])
    cands = [str(f.name) for f in own if f.parentJoint == last and f.type == pin.FrameType.BODY]
    notes.append(f"the URDF has no tool frame ({', '.join(DEFAULT_TOOL_FRAMES)}): the flange is the frame of "
                 f"the last joint, tcp_frame = {used!r}; frames on it: {', '.join(cands) or 'none'} — "
                 "pass --tcp FRAME for another")
    return used


def _home_with_tool(data: dict[str, Any], urdf: str, spins: list[list[float]]) -> tuple[RobotModel, np.ndarray]:
    """The model of ``data`` and its home pose, with the first of the tool rotations ``spins`` that has one.

    Without ``spins`` the TCP frame is the flange's.  The rotation found is
    left in ``data["kinematics"]["tool_rpy_deg"]``.

    Raises
    ------
    RobotSpecError
        No rotation gives a home pose within the joint limits (:func:`home_pose`).
    """
    *others, last = spins or [None]
    for rpy in others:
        data["kinematics"]["tool_rpy_deg"] = rpy
        model = RobotModel.from_params(RobotParams(name=data["name"], data=data, source=urdf, urdf_path=urdf))
        try:
            return model, home_pose(model)
        except RobotSpecError:
            continue
    if last is not None:
        data["kinematics"]["tool_rpy_deg"] = last
    model = RobotModel.from_params(RobotParams(name=data["name"], data=data, source=urdf, urdf_path=urdf))
    return model, home_pose(model)


def _tool_rotations(pm) -> list[list[float]]:
    """``tool_rpy_deg`` candidates that turn the TCP frame's z onto A6's axis out of the flange; [] if it is.

    Four, spun about that axis by 0°, 180°, 90°, −90°: on an arm whose A6
    turns less than a full turn the spin decides whether tool down is
    within its range.

    The paths orient the TCP frame (tool down: its z along −z of the base), so
    its z must be the flange's normal, the axis of the last joint.  A
    ``tool0`` frame has it (the ROS-Industrial convention); a ROS-Industrial
    ``flange`` frame has x out of the flange instead (FANUC's LR Mate 200iD),
    and the frame of the last joint may have any (Unitree's Z1 turns A6
    about its x, Kinova's j2s6s200 points z into the arm).  Out of the flange is the
    sense pointing away from A5's origin (``+a`` where they coincide).  The
    rotation is the shortest one from ``z`` to that axis, ``R = exp([z × a]
    acos(z·a))``, written as roll-pitch-yaw (:func:`flexpath.robot.model.tool_placement`).
    """
    data = pm.createData()
    q0 = np.zeros(pm.nq)
    pin.computeJointJacobians(pm, data, q0)
    pin.updateFramePlacements(pm, data)
    fid = pm.getFrameId(TCP_FRAME)
    R = data.oMf[fid].rotation
    a = R.T @ data.J[3:, pm.nv - 1]
    a /= np.linalg.norm(a)
    out = R.T @ (data.oMf[fid].translation - data.oMi[pm.njoints - 2].translation)
    if a @ out < -1e-9:
        a = -a
    z = np.array([0.0, 0.0, 1.0])
    if a @ z > 1.0 - 1e-9:
        return []
    axis = np.cross(z, a)
    n = float(np.linalg.norm(axis))
    rot = pin.exp3(axis / n * np.arccos(np.clip(a @ z, -1.0, 1.0))) if n > 1e-12 else \
        pin.exp3(np.array([np.pi, 0.0, 0.0]))
    return [_rpy_deg(rot @ pin.exp3(psi * z)) for psi in np.radians([0.0, 180.0, 90.0, -90.0])]


def _rpy_deg(R: np.ndarray) -> list[float]:
    """Roll, pitch, yaw (deg, 4 decimals) of ``R = Rz(yaw) Ry(pitch) Rx(roll)``; roll 0 at pitch ±90°."""
    if abs(abs(R[2, 0]) - 1.0) < 1e-9:  # pitch ±90°: only yaw ∓ roll is defined
        pitch = -np.sign(R[2, 0]) * np.pi / 2
        rpy = np.array([0.0, pitch, np.arctan2(-R[0, 1], R[1, 1])])
    else:
        rpy = pin.rpy.matrixToRpy(R)
    return [float(np.round(v, 4)) + 0.0 for v in np.degrees(rpy)]


def _continuous_joints(urdf: str) -> list[str]:
    return [j.get("name") for j in ET.parse(urdf).getroot().iter("joint") if j.get("type") == "continuous"]


def _r(v, sig: int = 4) -> list[float]:
    """Values rounded to ``sig`` significant digits (what the robot file shows)."""
    out = []
    for x in np.atleast_1d(np.asarray(v, float)):
        out.append(0.0 if x == 0 else float(f"{x:.{sig}g}"))
    return out


# --------------------------------------------------------------------------
# the robot file
# --------------------------------------------------------------------------
#: What each key of a written robot file is, by section (comment lines above it).
_COMMENTS: dict[str, dict[str, str]] = {
    "kinematics": {
        "tool": "TCP in the flange frame (x, y, z), m; given (default none).",
        "tool_rpy_deg": "TCP frame turned against the flange frame (roll, pitch, yaw about its x, y, z), deg;\n"
                        "derived: its z out of the flange along A6 (the flange frame's z is not).",
        "gravity": "Gravity in the base frame, m/s².",
        "mastering_deg": "Home pose, deg, derived: tool down at the centre of the placed reference path.\n"
                         "Also the mastering pose (encoders zeroed here under load) and the servo-tuning pose.",
    },
    "limits": {
        "lower_deg": "From the URDF (continuous joints: ±360°); narrow them to what the cell allows.",
        "upper_deg": "",
        "max_speed_deg_s": "From the URDF's velocity limits.",
    },
    "joints": {
        "gear_ratio": "Gear ratio (for the encoder resolution and the excitation amplitude): the KR6's;\n"
                      "the URDF's mechanicalReduction is not read (often a placeholder 1).",
        "motor_inertia": "Motor inertia at the arm side, kg·m², derived: B = (B/I)_KR6 · I, I = M_jj(home).",
        "gear_stiffness": "Gear stiffness, N·m/rad, derived: K = I (2π f)², f the locked-motor mode\n"
                          "f_KR6 · (R_KR6/R)^½ (main axes 10–25 Hz, wrists 1.5× main … 145 Hz).",
        "gear_damping": "Gear damping, N·m·s/rad, derived: D = ζ_KR6 · 2√(K I) (the KR6's damping ratios).",
        "coulomb_friction": "Friction at the joint, derived: the KR6's friction per unit of motor + link inertia\n"
                            "(J = B + M_jj(home)): Coulomb N·m, viscous N·m·s/rad.",
        "viscous_friction": "",
        "torque_limit": "Torque limit at the joint, N·m: the URDF's effort.",
        "balancer_a2": "Fraction of the A2 gravity torque a spring balancer carries: none.",
        "encoder_counts_per_rev": "Encoder counts per motor revolution: the KR6's.",
    },
    "controller": {
        "servo_rate_hz": "KRC-like cascade, the KR6's loop bandwidths: P position loop (1/s), PI velocity\n"
                         "loop (rad/s) with gain (B + M_jj(home)) ω_v, i.e. tuned on this robot's inertias.",
        "position_gain": "", "velocity_bandwidth": "", "velocity_integral": "",
        "interpolation": 'Fine interpolation of the cycle commands, the KR6\'s: "cubic_lookahead" (C¹ cubic with one\n'
                         'command of look-ahead, an optional physics: "linear" switches it off; see kr6.toml).',
    },
    "noise": {
        "disturbance_torque": "Run-to-run scatter, derived: disturbance torque std (N·m) = (d/J)_KR6 · J;\n"
                              "corner (Hz) and encoder noise (counts) the KR6's.",
        "disturbance_corner_hz": "", "encoder_noise_counts": "",
    },
    "variant": {
        "gear_stiffness_rel": "Manufacturing tolerances of another unit (FILE.toml:variant=SEED), the KR6's:\n"
                              "relative (±) for stiffness, damping, friction, motor inertia; absolute for\n"
                              "link lengths (m; every non-zero component of the URDF's joint placements;\n"
                              "derived: the KR6's 0.5 mm scaled with the reach) and encoder zeros (deg).",
        "gear_damping_rel": "", "friction_rel": "", "motor_inertia_rel": "", "link_length_abs": "",
        "encoder_offset_abs_deg": "",
    },
}


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, int):
        return str(v)
    x = float(v)
    return repr(float(f"{x:.6g}"))


def robot_file_text(robot: UrdfRobot, *, urdf_ref: str) -> str:
    """The commented robot TOML of ``robot`` (what ``flexpath robot init`` writes)."""
    d = robot.data
    lines = [
        f"# flexpath robot file for {d['name']!r}, written by `flexpath robot init` from {FsPath(urdf_ref).name}.",
        "# Kinematics, link inertias and joint limits come from the URDF; every other value is derived",
        "# from the robot's own inertias by the rules of flexpath.robot.derive (documented per key below).",
        "# Edit any value; `flexpath robot check FILE` says which still follow the rules.",
        "# Units: SI (m, kg, rad, s, N·m), except keys ending in _deg / _deg_s; six values A1..A6.",
        f"# A1..A6 are the URDF joints {', '.join(robot.joints)}.",
    ]
    lines += [f"# note: {n}" for n in robot.notes]
    lines += ["", f"name = {_toml_value(d['name'])}", f"description = {_toml_value(d['description'])}",
              "# Keys not written here (the DH tables and link cylinders, unused with a URDF) come from:",
              'base = "kr6"', f"urdf = {_toml_value(urdf_ref)}"]
    lines.append("# The flange frame of the URDF (the TCP is this frame shifted by kinematics.tool).")
    if robot.tcp_frame:
        lines.append(f"tcp_frame = {_toml_value(robot.tcp_frame)}")
    else:
        lines.append("# tcp_frame = \"tool0\"   # default: tool0, flange, ee_link or tool, else the last joint")
    lines += ["# All inertias are the URDF's ([inertia] of the base is not used): a payload goes into",
              "# the URDF as a link fixed to the tool frame."]
    lines += ["", "# Joints of the URDF held still (a gripper, a redundant axis): name = value (rad or m).",
              "[locked_joints]"]
    lines += [f"{_toml_value(k)} = {_toml_value(v)}" for k, v in robot.locked.items()]
    switches = physics_switches(d)
    for sec, keys in _COMMENTS.items():
        lines += ["", f"[{sec}]"]
        for key, comment in keys.items():
            if key not in d[sec]:
                continue
            lines += [f"# {c}" for c in comment.splitlines()]
            lines.append(f"{key} = {_toml_value(d[sec][key])}")
        on = [(key, v) for (s, key), v in switches.items() if s == sec]
        if on:
            lines.append("# --- Optional physics the learner must not assume: ON (comment a key out to switch it "
                         "off; the values by")
            lines.append("# the rules of flexpath.robot.derive.SWITCH_RULES; what each is and its source: "
                         "kr6.toml) ---")
            for key, v in on:
                lines += [f"# {key}: {SWITCH_RULES[(sec, key)]}", f"{key} = {_toml_value(v)}"]
        if sec == "joints" and "wrist_coupling" in d["joints"]:
            lines += ["# wrist_coupling: the wrist motors' coupling [c45, c46, c56] of a KUKA wrist (KUKA's $COUP_COMP,",
                      "# flexpath.robot.derive.wrist_coupling_rule; the controller compensates it exactly)",
                      f"wrist_coupling = {_toml_value(d['joints']['wrist_coupling'])}"]
    return "\n".join(lines) + "\n"


def init_robot(urdf: str | os.PathLike[str], out: str | os.PathLike[str], *, tcp: str | None = None,
               lock: dict[str, float] | None = None, name: str | None = None,
               overwrite: bool = False) -> tuple[FsPath, UrdfRobot]:
    """Derive a robot from ``urdf`` and write its complete, commented robot file ``out`` (atomically).

    The file refers to the URDF by a path relative to ``out``'s folder when the
    URDF lies inside it, else by its absolute path.  The written file is loaded
    back and validated before it is put in place.
    """
    out = FsPath(out)
    if out.suffix != ".toml":
        raise RobotSpecError(f"{out}: a robot file must end in .toml")
    robot = derive_from_urdf(urdf, tcp=tcp, lock=lock, name=name or out.stem)
    urdf_abs = FsPath(urdf).resolve()
    try:
        urdf_ref = str(urdf_abs.relative_to(out.resolve().parent))
    except ValueError:
        urdf_ref = str(urdf_abs)
    text = robot_file_text(robot, urdf_ref=urdf_ref)

    tomllib.loads(text)  # it must read back
    # Validated under a temporary name next to ``out`` (so a relative URDF
    # path resolves the same); a file that fails leaves ``out`` as it was.
    with atomic_path(out, overwrite=overwrite, suffix=".toml") as tmp:
        tmp.write_text(text, encoding="utf-8")
        try:
            load_robot(str(tmp))
        except RobotSpecError as exc:
            raise RobotSpecError(str(exc).replace(str(tmp), str(out))) from None
    return out, robot


# --------------------------------------------------------------------------
# learning in the robot's own units
# --------------------------------------------------------------------------
#: The KR6's bound on a learned correction |q_c − q_d|, deg, and on its rate, deg/s.
KR6_CORRECTION_LIMIT_DEG: float = 5.0
KR6_CORRECTION_RATE_DEG_S: float = 50.0
#: The KR6's joint speed limits, deg/s; its main axes' (156 °/s) set the rate bound's share 50/156.
KR6_JOINT_SPEED_DEG_S: tuple[float, ...] = tuple(float(v) for v in KR6_LIMITS.max_speed * RAD_TO_DEG)
#: Margin of a joint's correction limit over its own need (see :func:`correction_limits_deg`).
CORRECTION_MARGIN: float = 2.0


def correction_limits_deg(params: RobotParams) -> np.ndarray:
    """Bound on the learned correction ``|q_c − q_d|`` of each joint, deg (5° on every KR6 joint).

    A learned correction makes up, per joint, for the position loop's
    following error and for the gear's elastic deflection; both are bounded
    by the joint's own limits and servo, so the bound is::

        need_j  = q̇_max,j / k_p,j  +  τ_max,j / K_j
        limit_j = min(5°, m · need_j),        m = CORRECTION_MARGIN = 2

    ``q̇_max/k_p`` is the lag of the P position loop (gain ``k_p``, 1/s) at
    the joint's speed limit; ``τ_max/K`` the gear deflection at its torque
    limit (``K`` the gear stiffness); ``m`` covers the dynamic part (the
    feedforward leads the lag and carries the deflection's accelerations:
    the Kinova Jaco's learned corrections on its ``reference`` reach 1.5 ×
    its following error at the path's speed).  5° — the KR6's bound — is the
    most any joint gets: a larger offset means a wrong model, not a lag.

    With ``k_p`` = 50/s on all four (values in degrees; the UR and Kinova ``K`` derived by
    :func:`derive_from_urdf`):

    =======  ==============================  ==============================  ==================
    robot    q̇_max/k_p, A1 … A6               τ_max/K, A1 … A6                limit, A1 … A6
    =======  ==============================  ==============================  ==================
    KR6      3.1  3.1  3.1  6.9  7.2  13.2     0.49 0.43 0.38 0.38 0.41 0.38   5 on every joint
    UR5      3.6  3.6  3.6  3.7  3.7  3.7      0.44 0.36 0.40 0.04 0.05 0.11   5 on every joint
    UR3      2.5  2.5  3.6  3.7  3.7  3.7      3.9  3.8  2.7  1.3  3.8  4.1    5 on every joint
    Kinova   0.72 0.72 0.72 0.96 0.96 0.96     0.55 1.04 0.43 0.19 0.23 1.78   2.5 3.5 2.3 2.3 2.4 5
    =======  ==============================  ==============================  ==================

    The Jaco's main axes move at 36 °/s: the KR6's 5° scaled with that speed
    (1.15°) is below the 1.19° its A4 needs on ``reference``.
    """
    kp = params.arr("controller", "position_gain")
    need = params.limits.max_speed / kp + params.arr("joints", "torque_limit") / params.arr("joints", "gear_stiffness")
    return np.minimum(KR6_CORRECTION_LIMIT_DEG, CORRECTION_MARGIN * need * RAD_TO_DEG)


@dataclass(frozen=True)
class LearningScales:
    """How a robot's units compare with the KR6's, for the learning settings.

    Attributes
    ----------
    lever : float
        ``R / R_KR6``: metres at the TCP per radian at a joint, relative to
        the KR6 (the regularisation weights, in m²/rad², scale with its square;
        tolerances in mm with it).
    speed : float
        Largest ``q̇_max / q̇_max,KR6`` of the main axes A1–A3 (informative).
    mode : float
        Lowest locked-motor mode of A1–A3 at the home pose over the KR6's
        (the upper edge of the excitation band scales with it).
    encoder : float
        Mean encoder quantum of A1–A3 over the KR6's (the excitation
        amplitude scales with it: the same number of encoder counts).
    correction : tuple of 6 float
        Bound on ``|q_c − q_d|`` per joint, deg (:func:`correction_limits_deg`).
    joint_speed : tuple of 6 float
        The robot's joint speed limits ``q̇_max``, deg/s (they cap the rate bound).
    """

    lever: float = 1.0
    speed: float = 1.0
    mode: float = 1.0
    encoder: float = 1.0
    correction: tuple[float, ...] = (KR6_CORRECTION_LIMIT_DEG,) * 6
    joint_speed: tuple[float, ...] = KR6_JOINT_SPEED_DEG_S

    @property
    def correction_limit_deg(self) -> np.ndarray:
        """Bound on ``|q_c − q_d|`` per joint for this robot, (6,) deg (5° on the KR6)."""
        return np.array(self.correction, float)

    @property
    def correction_rate_deg_s(self) -> np.ndarray:
        r"""Bound on the rate of an RSI correction per joint, (6,) deg/s (50 °/s on the KR6).

        .. math:: \dot c_{max,j} = \min\bigl(c_{max,j} / 0.1\,s,\; (50 / 156)\, \dot q_{max,j}\bigr)

        The same time to reach the correction limit as on the KR6 (0.1 s), and
        never a larger share of the joint's own speed limit than the KR6's
        main axes allow (50 of 156 °/s): a correction left running by a dead
        link moves a slow joint no faster, relative to its speed, than the KR6's.
        """
        by_limit = self.correction_limit_deg * (KR6_CORRECTION_RATE_DEG_S / KR6_CORRECTION_LIMIT_DEG)
        by_speed = np.asarray(self.joint_speed, float) * (KR6_CORRECTION_RATE_DEG_S / KR6_JOINT_SPEED_DEG_S[0])
        return np.minimum(by_limit, by_speed)


def learning_scales(spec: str | RobotParams) -> LearningScales:
    """The :class:`LearningScales` of a robot type (its nominal robot; exactly 1 for the KR6)."""
    nominal = load_robot(spec).nominal()
    kr6 = load_robot("kr6")
    model = RobotModel.from_params(nominal)
    geo = arm_geometry(model)
    lever = 1.0 if geo.same_as_kr6 else geo.scale
    speed = float(np.max(nominal.limits.max_speed[:3] / kr6.limits.max_speed[:3]))
    ref = kr6_reference()
    I = np.diag(model.mass_matrix(nominal.arr("kinematics", "mastering_deg") * DEG_TO_RAD))
    f = np.sqrt(nominal.arr("joints", "gear_stiffness") / I) / (2 * np.pi)
    mode = float(f[:3].min() / ref.mode_hz[:3].min())
    if np.allclose(nominal.arr("joints", "gear_stiffness"), kr6.arr("joints", "gear_stiffness")) and \
            np.allclose(I, ref.inertia):
        mode = 1.0
    encoder = float(np.mean(nominal.encoder_resolution[:3]) / np.mean(kr6.encoder_resolution[:3]))
    correction = tuple(float(c) for c in correction_limits_deg(nominal))
    return LearningScales(lever=lever, speed=speed, mode=mode, encoder=encoder, correction=correction,
                          joint_speed=tuple(float(v) for v in nominal.limits.max_speed * RAD_TO_DEG))
