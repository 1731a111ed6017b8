"""A second plant on another engine: an elastic-joint cell simulated in MuJoCo.

:class:`MujocoPlant` implements :class:`flexpath.plant.Plant` like
:class:`flexpath.twin.plant.TwinPlant`, but shares with it only the robot
file's kinematics and inertias (and the simulated laser tracker).  Its
physics, gears and servo are written here, independently, so that a
controller learnt on it shows that learning is not tuned to one simulator.
It needs the optional extra ``pip install -e '.[mujoco]'`` (PyPI ``mujoco``).

The cell
--------
*Mechanics (MuJoCo).*  The MJCF is built from the Pinocchio model of the
robot file (:func:`build_mjcf`; DH or URDF alike): one body per link with its
joint placement, hinge axis and inertia, a TCP site, gravity from the robot
file.  Each joint ``j`` has a second degree of freedom: a rotor body on the
world (the reduced elastic-joint model: no gyroscopic coupling; hinge, ``armature`` = the motor and gear-input inertia reflected to the joint
``B_j``, joint units) with MuJoCo's dry friction (``frictionloss`` = motor-side
Coulomb friction) and viscous ``damping``.  Motor angle ``θ_j`` and link angle
``q_j`` are coupled by the gear, a fixed tendon of length ``Δ_j = θ_j − q_j``.

*Gear (harmonic-drive-like).*  Torque ``τ_s(Δ) + τ_h + d·Δ̇``:

* hardening spring, stiffness rising threefold from zero to rated torque
  ``τ_r``, then constant::

      τ_s = k0·Δ + k3·Δ³                 |Δ| ≤ Δ_r,  k3 = 2·k0 / (3·Δ_r²),  Δ_r = 3·τ_r / (5·k0)
      τ_s = ±(τ_r + 3·k0·(|Δ| − Δ_r))     beyond       (dτ_s/dΔ = k0·(1 + 2Δ²/Δ_r²) ∈ [k0, 3·k0])

  re-linearised every servo tick ``n``: MuJoCo's tendon spring carries
  ``k_t(Δ_n)·Δ`` (so the stiff part follows ``Δ`` within the tick's
  sub-steps), the offset ``τ_s(Δ_n) + τ_h − k_t·Δ_n`` is applied to link
  and rotor (``qfrc_applied``) for the tick;
* hysteresis: a Prandtl (elastic–perfectly-plastic) element in parallel,
  ``τ_h ← clip(τ_h + σ·dΔ, −h, h)`` per tick, amplitude ``h`` 2 % of ``τ_r``;
  while it sticks its stiffness ``σ`` goes into the tendon too (held apart,
  a stiff element updated once a tick would pump energy into the gear mode);
* damping ``d = 2ζ·√(k0·μ)`` (tendon damping), ``μ`` the two-mass reduced
  inertia; MuJoCo steps ``substeps`` times a tick, enough for the fastest
  gear mode (``ω·dt ≤ 0.8``);
* gravity from MuJoCo, less the robot file's A2 balancer (``balancer_a2`` of
  the A2 gravity torque, updated once a cycle); a little white motor-torque
  noise makes runs scatter (ISO 9283 repeatability ≈ 0.04 mm on ``reference``).

*Servo* (own implementation, at the robot file's servo rate, 1 kHz):

* fine interpolation: cubic Hermite (Catmull-Rom) through the commands with
  one command of look-ahead — the segment ``c_{k−1} → c_k`` is played in the
  cycle after ``c_{k+1}`` arrived (``v_set`` its derivative);
* encoders: ``q_enc = quant(θ − Δ_mast + offset)``, quantum ``2π/(counts·ratio)``;
  ``Δ_mast`` the static deflection at the mastering pose (encoders zeroed there);
* position P loop with 70 % velocity feed-forward:
  ``v_ref = Kp·(q_set − q_enc) + 0.7·v_set``;
* velocity PI loop on a filtered velocity: ``v_f ← v_f + α·((q_enc − q_enc⁻)/dt − v_f)``,
  ``τ = Kv·(e_v + ω_i·∫e_v)``, ``e_v = v_ref − v_f``, integrator held while saturated;
* one tick of delay (the torque computed at tick ``n`` acts from tick ``n+1``),
  torque limit ``±torque_limit``.  ``Kv`` is the velocity bandwidth times the
  motor-plus-link inertia at the mastering pose, capped where the motor alone
  (``Kv/B``) would cross over too late for the delay.

Defaults (:class:`MujocoCellParams`, factors on the robot file): gear
stiffness ``0.6·K → 1.8·K`` (``K`` = ``gear_stiffness``) from zero to rated
torque ``τ_r = 0.5·torque_limit``; hysteresis ``h = 0.02·τ_r``, ``σ = 0.5·k0``;
``ζ = 0.05``; rotors twice the file's ``motor_inertia`` (so that the delayed
velocity loop can be stiff enough); friction ``0.8×`` Coulomb, ``1.2×``
viscous; ``ω_v = 120`` rad/s, motor crossover ≤ 350 rad/s, ``ω_i = 15`` rad/s,
velocity filter 400 Hz, ``Kp = min(40/s, 0.35 × Kv/(B + M_jj))``.

*Tracker:* the simulated laser tracker of :mod:`flexpath.twin.tracker` (own
frame and clock), calibrated once on the ``calibration`` path like a cell.

The true TCP ``x_arm`` is the MuJoCo site, registered to the encoder frame
over the static poses of the ``calibration`` path (as a static calibration
of a measuring device would); ``q_arm`` the link angles.
"""

from __future__ import annotations

import logging
import math
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from dataclasses import replace as dc_replace

import numpy as np
import pinocchio as pin

from flexpath import __version__
from flexpath.conventions import CYCLE_S, DEG_TO_RAD, N_JOINTS, check_cycle
from flexpath.method.clock import estimate_clock, to_robot
from flexpath.method.registration import calibrate_static, register_frames
from flexpath.paths import load_path
from flexpath.paths.path import Path
from flexpath.records import Record
from flexpath.robot.model import TCP_FRAME, RobotModel
from flexpath.robot.params import RobotParams, load_robot
from flexpath.twin.files import TwinLogs, measured_logs
from flexpath.twin.tracker import TrackerParams, simulate_tracker

log = logging.getLogger(__name__)

#: What to install when MuJoCo is missing.
MISSING_MUJOCO = "flexpath simulate --engine mujoco needs MuJoCo: pip install -e '.[mujoco]'"


def _mujoco():
    """The ``mujoco`` module, or a RuntimeError saying how to install it (the CLI prints it as one line)."""
    try:
        import mujoco  # optional extra "mujoco": the MuJoCo plant only
    except ImportError as exc:
        raise RuntimeError(MISSING_MUJOCO) from exc
    return mujoco


@dataclass(frozen=True)
class MujocoCellParams:
    """The MuJoCo cell's own parameters, as factors on the robot file's values.

    Attributes
    ----------
    stiffness_low : float
        Gear stiffness at zero torque ``k0`` = this × ``joints.gear_stiffness``.
    stiffness_rise : float
        Stiffness at rated torque / at zero torque (harmonic drive: ≈ 3).
    rated_fraction : float
        Rated gear torque ``τ_r`` = this × ``joints.torque_limit``.
    hysteresis_fraction : float
        Dahl hysteresis amplitude ``h`` = this × ``τ_r``.
    hysteresis_stiffness : float
        Dahl initial stiffness ``σ`` = this × ``k0``.
    damping_ratio : float
        Gear damping ``ζ`` of the locked-link two-mass mode.
    motor_inertia : float
        Rotor inertia ``B`` = this × ``joints.motor_inertia``.
    coulomb, viscous : float
        Motor-side friction = this × ``joints.coulomb_friction`` / ``viscous_friction``.
    position_gain : float
        ``Kp``, 1/s (capped at ``position_share`` × the velocity loop's rigid bandwidth).
    position_share : float
        Largest ``Kp`` / rigid velocity bandwidth (a cascade's position loop is the slower one).
    velocity_feedforward : float
        Share of the interpolated speed fed forward to the velocity loop.
    velocity_bandwidth : float
        Rigid velocity-loop bandwidth aimed at, rad/s.
    motor_crossover : float
        Highest crossover of the motor alone, ``Kv/B``, rad/s (the delay's limit).
    velocity_integral : float
        PI corner ``ω_i``, rad/s.
    velocity_filter_hz : float
        Corner of the first-order velocity filter, Hz.
    delay_ticks : int
        Servo ticks between computing a torque and applying it (0: applied in the tick it is computed).
    torque_noise : float
        White motor-torque noise per tick, × ``torque_limit`` (run-to-run scatter).
    max_step_phase : float
        Largest ``ω·dt`` of the fastest gear mode per MuJoCo step (sets the sub-steps).
    """

    stiffness_low: float = 0.6
    stiffness_rise: float = 3.0
    rated_fraction: float = 0.5
    hysteresis_fraction: float = 0.02
    hysteresis_stiffness: float = 0.5
    damping_ratio: float = 0.05
    motor_inertia: float = 2.0
    coulomb: float = 0.8
    viscous: float = 1.2
    position_gain: float = 40.0
    position_share: float = 0.35
    velocity_feedforward: float = 0.7
    velocity_bandwidth: float = 120.0
    motor_crossover: float = 350.0
    velocity_integral: float = 15.0
    velocity_filter_hz: float = 400.0
    delay_ticks: int = 1
    torque_noise: float = 2e-3
    max_step_phase: float = 0.8


# --------------------------------------------------------------------------
# MJCF from the robot's kinematics and inertias
# --------------------------------------------------------------------------

def _fmt(v) -> str:
    return " ".join(f"{float(x):.12g}" for x in np.atleast_1d(v))


def _quat(R: np.ndarray) -> np.ndarray:
    """MuJoCo quaternion ``(w, x, y, z)`` of a rotation matrix."""
    c = pin.Quaternion(np.asarray(R, float)).coeffs()  # (x, y, z, w)
    return np.array([c[3], c[0], c[1], c[2]])


def joint_axes(model: pin.Model) -> np.ndarray:
    """The hinge axis (6, 3) of each joint in its own frame (any revolute joint type)."""
    data = model.createData()
    q = pin.neutral(model)
    pin.computeJointJacobians(model, data, q)
    out = np.empty((N_JOINTS, 3))
    for j in range(1, N_JOINTS + 1):
        J = pin.getJointJacobian(model, data, j, pin.LOCAL)
        out[j - 1] = J[3:, model.joints[j].idx_v]
    return out


def build_mjcf(model: pin.Model, cell: dict[str, np.ndarray], *, timestep: float) -> str:
    """MJCF text of the elastic-joint arm.

    Parameters
    ----------
    model : pinocchio.Model
        The robot file's rigid-body model (six revolute joints in a chain and a
        ``tcp`` frame): joint placements, axes and link inertias are taken from it.
    cell : dict
        ``armature``, ``frictionloss``, ``damping`` (motor joints) and
        ``gear_damping`` (tendons), six values each.
    timestep : float
        MuJoCo step, s.
    """
    root = ET.Element("mujoco", model="flexpath_elastic_arm")
    ET.SubElement(root, "compiler", angle="radian", autolimits="true", balanceinertia="true")
    opt = ET.SubElement(root, "option", timestep=f"{timestep:.12g}", gravity=_fmt(model.gravity.linear),
                        integrator="implicitfast", solver="PGS", iterations="10")
    ET.SubElement(opt, "flag", contact="disable")
    world = ET.SubElement(root, "worldbody")
    axes = joint_axes(model)
    parent = world
    tcp = model.frames[model.getFrameId(TCP_FRAME)]
    for j in range(1, N_JOINTS + 1):
        M = model.jointPlacements[j]
        body = ET.SubElement(parent, "body", name=f"link{j}", pos=_fmt(M.translation), quat=_fmt(_quat(M.rotation)))
        ET.SubElement(body, "joint", name=f"A{j}", type="hinge", axis=_fmt(axes[j - 1]))
        ine = model.inertias[j]
        mass = max(float(ine.mass), 1e-4)
        I3 = np.asarray(ine.inertia, float) + 1e-6 * np.eye(3)
        ET.SubElement(body, "inertial", pos=_fmt(ine.lever), mass=f"{mass:.12g}",
                      fullinertia=_fmt([I3[0, 0], I3[1, 1], I3[2, 2], I3[0, 1], I3[0, 2], I3[1, 2]]))
        if tcp.parentJoint == j:
            ET.SubElement(body, "site", name="tcp", pos=_fmt(tcp.placement.translation),
                          quat=_fmt(_quat(tcp.placement.rotation)))
        parent = body
    # the rotors: coaxial in effect (reduced model), placed apart on the world, centre of mass on their axis
    for j in range(N_JOINTS):
        rotor = ET.SubElement(world, "body", name=f"rotor{j + 1}", pos=f"0 0 {-1.0 - j:g}")
        ET.SubElement(rotor, "joint", name=f"M{j + 1}", type="hinge", axis="0 0 1",
                      armature=f"{cell['armature'][j]:.12g}", frictionloss=f"{cell['frictionloss'][j]:.12g}",
                      damping=f"{cell['damping'][j]:.12g}")
        ET.SubElement(rotor, "inertial", pos="0 0 0", mass="1e-3", diaginertia="1e-7 1e-7 1e-7")
    tendon = ET.SubElement(root, "tendon")
    for j in range(N_JOINTS):
        gear = ET.SubElement(tendon, "fixed", name=f"gear{j + 1}", stiffness="0",
                             damping=f"{cell['gear_damping'][j]:.12g}", springlength="0")
        ET.SubElement(gear, "joint", joint=f"M{j + 1}", coef="1")
        ET.SubElement(gear, "joint", joint=f"A{j + 1}", coef="-1")
    return ET.tostring(root, encoding="unicode")


# --------------------------------------------------------------------------
# The gear
# --------------------------------------------------------------------------

@dataclass(frozen=True)
class Gear:
    """Hardening gear spring of six joints (joint units): ``τ_s(Δ)`` and its tangent stiffness."""

    k0: np.ndarray
    rated: np.ndarray
    rise: float = 3.0

    @property
    def delta_rated(self) -> np.ndarray:
        """Deflection at rated torque, rad."""
        return self.rated * 3.0 / ((self.rise + 2.0) * self.k0)

    def torque(self, delta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(τ_s, dτ_s/dΔ)`` at deflections ``delta`` (…, 6)."""
        dr = self.delta_rated
        k3 = (self.rise - 1.0) * self.k0 / (3.0 * dr * dr)
        a = np.abs(delta)
        inside = a <= dr
        tau_in = self.k0 * delta + k3 * delta ** 3
        tau_out = np.sign(delta) * (self.rated + self.rise * self.k0 * (a - dr))
        k_in = self.k0 + 3.0 * k3 * delta * delta
        return np.where(inside, tau_in, tau_out), np.where(inside, k_in, self.rise * self.k0)

    def torque_one(self, j: int, delta: float) -> tuple[float, float]:
        """``(τ_s, dτ_s/dΔ)`` of joint ``j`` at deflection ``delta``."""
        full = np.zeros(len(self.k0))
        full[j] = delta
        tau, k = self.torque(full)
        return float(tau[j]), float(k[j])

    def deflection(self, tau: np.ndarray) -> np.ndarray:
        """``Δ`` with ``τ_s(Δ) = tau`` (Newton from the linear guess)."""
        tau = np.asarray(tau, float)
        d = tau / self.k0
        for _ in range(30):
            f, k = self.torque(d)
            step = (f - tau) / k
            d = d - step
            if np.all(np.abs(step) < 1e-15):
                break
        return d


# --------------------------------------------------------------------------
# The plant
# --------------------------------------------------------------------------

class MujocoPlant:
    """An elastic-joint cell in MuJoCo with its own servo: a :class:`flexpath.plant.Plant`.

    Parameters
    ----------
    robot : str or RobotParams
        Robot spec (``"kr6"``, a robot file made by ``flexpath robot init``, …):
        only its kinematics, inertias and joint tables are used.
    cycle_s : float
        Command cycle, s.
    seed : int
        Seeds the torque noise and the tracker (one generator for all runs).
    cell : MujocoCellParams, optional
        The cell's own parameters.
    tracker : TrackerParams, optional
        The external device (default: the built-in laser-tracker model).

    Raises
    ------
    RuntimeError
        MuJoCo is not installed (the message says how: :data:`MISSING_MUJOCO`).
    """

    source = "mujoco"

    def __init__(self, robot: str | RobotParams = "kr6", *, cycle_s: float = CYCLE_S, seed: int = 0,
                 cell: MujocoCellParams | None = None, tracker: TrackerParams | None = None, progress=None):
        mj = _mujoco()
        self.params = load_robot(robot)
        self.name = self.params.name
        self.cycle_s = check_cycle(cycle_s)
        self.cell = cell or MujocoCellParams()
        self.model = RobotModel.from_params(self.params)
        nominal = self.params.nominal()
        self.nominal_model = self.model if nominal is self.params else RobotModel.from_params(nominal)
        self.seed = seed
        self.rng = np.random.default_rng([seed, 25])
        self.progress = progress
        self._tracker_params = tracker
        self._calibration = None
        self._registration = None
        self.runs = {"encoder": 0, "external": 0, "calibration": 0}
        self._setup(mj)

    # --- construction -----------------------------------------------------
    def _setup(self, mj) -> None:
        p, c = self.params, self.cell
        jt = p.section("joints")
        ctl = p.section("controller")
        self.servo_dt = 1.0 / float(ctl["servo_rate_hz"])
        self.ticks = round(self.cycle_s / self.servo_dt)
        if abs(self.ticks * self.servo_dt - self.cycle_s) > 1e-9:
            raise ValueError(f"the servo rate {ctl['servo_rate_hz']:g} Hz does not divide the "
                             f"{self.cycle_s * 1e3:g} ms cycle")
        B = c.motor_inertia * np.asarray(jt["motor_inertia"], float)
        k_file = np.asarray(jt["gear_stiffness"], float)
        self.torque_limit = np.asarray(jt["torque_limit"], float)
        self.gear = Gear(k0=c.stiffness_low * k_file, rated=c.rated_fraction * self.torque_limit,
                         rise=c.stiffness_rise)
        self.hyst_h = c.hysteresis_fraction * self.gear.rated
        self.hyst_sigma = c.hysteresis_stiffness * self.gear.k0
        self.resolution = p.encoder_resolution
        # the A2 weight balancer of the robot file (a spring carrying a share of the A2 gravity torque)
        self.balancer = np.zeros(N_JOINTS)
        self.balancer[1] = float(jt.get("balancer_a2", 0.0) or 0.0)
        # the link inertia the servo and the gear damping are sized for: the mastering pose
        q_mast = p.arr("kinematics", "mastering_deg") * DEG_TO_RAD
        Ml = self.model.mass_matrix(q_mast)
        self._link_inertia = Ml
        m_diag = np.diag(Ml)
        m_eff = 1.0 / np.diag(np.linalg.inv(Ml))  # the lightest a joint's link ever looks (coupled modes)
        mu = B * m_eff / (B + m_eff)
        d_gear = 2.0 * c.damping_ratio * np.sqrt(self.gear.k0 * mu)
        omega_max = float(np.max(np.sqrt(c.stiffness_rise * self.gear.k0 / mu)))
        sub = max(1, math.ceil(omega_max * self.servo_dt / c.max_step_phase))
        self.substeps = sub
        cell = {"armature": B, "frictionloss": c.coulomb * np.asarray(jt["coulomb_friction"], float),
                "damping": c.viscous * np.asarray(jt["viscous_friction"], float), "gear_damping": d_gear}
        self.mjcf = build_mjcf(self.model.model, cell, timestep=self.servo_dt / sub)
        self.mj = mj
        self.m = mj.MjModel.from_xml_string(self.mjcf)
        self.d = mj.MjData(self.m)
        self._static = mj.MjData(self.m)
        # the simulation loop relies on the layout of build_mjcf: links qpos/qvel 0..5, rotors 6..11
        for j in range(N_JOINTS):
            for name, at in ((f"A{j + 1}", j), (f"M{j + 1}", N_JOINTS + j)):
                jid = mj.mj_name2id(self.m, mj.mjtObj.mjOBJ_JOINT, name)
                if self.m.jnt_qposadr[jid] != at or self.m.jnt_dofadr[jid] != at:
                    raise RuntimeError(f"MJCF layout: joint {name} is not at coordinate {at}")
        self.site = mj.mj_name2id(self.m, mj.mjtObj.mjOBJ_SITE, "tcp")
        # servo gains
        J = B + m_diag
        self.Kv = np.minimum(c.velocity_bandwidth * J, c.motor_crossover * B)
        rigid = self.Kv / J
        self.Kp = np.minimum(c.position_gain, c.position_share * rigid)
        self.Ki = c.velocity_integral
        self.alpha = 1.0 - math.exp(-2 * math.pi * c.velocity_filter_hz * self.servo_dt)
        # encoder zero: the static deflection at the mastering pose (and a variant's offset)
        self.delta_mast = self.static_deflection(q_mast)
        self.encoder_zero = self.delta_mast - p.encoder_offset

    # --- statics ------------------------------------------------------------
    def gravity_torque(self, q_link: np.ndarray) -> np.ndarray:
        """Gravity torque (6,) on the links at ``q_link``, from MuJoCo (``qfrc_bias`` at rest)."""
        d = self._static
        d.qpos[:] = 0.0
        d.qvel[:] = 0.0
        d.qpos[0:6] = q_link
        self.mj.mj_forward(self.m, d)
        return d.qfrc_bias[0:6].copy()

    def static_deflection(self, q_link: np.ndarray) -> np.ndarray:
        """Gear deflection ``Δ = θ − q`` (6,) that holds the links still at ``q_link`` (the balancer helps A2)."""
        return self.gear.deflection((1.0 - self.balancer) * self.gravity_torque(q_link))

    def static_link(self, theta: np.ndarray) -> np.ndarray:
        """The link angles (6,) at rest when the motors stand at ``theta`` (fixed point of ``q = θ − Δ(g(q))``)."""
        q = np.asarray(theta, float).copy()
        for _ in range(20):
            q_new = theta - self.static_deflection(q)
            if np.max(np.abs(q_new - q)) < 1e-13:
                return q_new
            q = q_new
        return q

    def gear_curve(self, joint: int, torques: np.ndarray, *, settle_s: float = 0.3) -> np.ndarray:
        """Measure joint ``joint``'s gear in MuJoCo: the link's deflection (rad) under each torque of ``torques``.

        Gravity off, the rotors held, the link loaded with ``torques`` (N·m, in
        the order given, so a rising sweep shows the upper branch of the
        hysteresis), the links overdamped, and let
        settle for ``settle_s`` each; the spring and the hysteresis element are
        re-linearised every step as in :meth:`simulate`.  The slope of the
        result is the gear stiffness MuJoCo integrates.
        """
        mj = self.mj
        m = mj.MjModel.from_xml_string(self.mjcf)
        m.opt.gravity[:] = 0.0
        # the links overdamped (joint damping, integrated implicitly; the rotors are held, so it acts on Δ alone):
        # the sweep stays on one branch of the hysteresis
        m.dof_damping[0:6] = 4.0 * np.sqrt(self.gear.rise * self.gear.k0 * np.diag(self._link_inertia))
        d = mj.MjData(m)
        gear, h, sigma = self.gear, self.hyst_h, self.hyst_sigma
        tau_h = np.zeros(N_JOINTS)
        delta_prev = np.zeros(N_JOINTS)
        out = []
        steps = round(settle_s / m.opt.timestep)
        for tau in np.asarray(torques, float):
            for _ in range(steps):
                d.qpos[6:12] = 0.0
                d.qvel[6:12] = 0.0
                delta = d.qpos[6:12] - d.qpos[0:6]
                tau_h = np.clip(tau_h + sigma * (delta - delta_prev), -h, h)
                delta_prev = delta
                ts, kt = gear.torque(delta)
                kt = kt + np.where(np.abs(tau_h) < h, sigma, 0.0)
                m.tendon_stiffness[:] = kt
                rest = delta - (ts + tau_h) / kt
                m.tendon_lengthspring[:, 0] = rest
                m.tendon_lengthspring[:, 1] = rest
                d.qfrc_applied[:] = 0.0
                d.qfrc_applied[joint] = tau
                mj.mj_step(m, d)
            out.append(float(d.qpos[joint] - d.qpos[6 + joint]))
        return np.array(out)

    # --- servo --------------------------------------------------------------
    def setpoints(self, q_command: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fine-interpolated setpoint and its speed at every servo tick, (N·ticks, 6) each.

        Catmull-Rom through the commands with one command of look-ahead: in
        cycle ``k`` (ticks ``k·n … k·n + n − 1``) the segment ``c_{k−2} → c_{k−1}``
        runs (tangents from the neighbouring commands), so that ``c_k`` is the
        look-ahead it needs.
        """
        c = np.asarray(q_command, float)
        n_cmd, n = c.shape[0], self.ticks
        idx = np.clip(np.arange(-3, n_cmd + 1), 0, n_cmd - 1)
        ext = c[idx]  # ext[i] = c_{i-3}
        T = self.cycle_s
        k = np.repeat(np.arange(n_cmd), n)
        s = np.tile(np.arange(n) / n, n_cmd)[:, None]
        p0, p1 = ext[k + 1], ext[k + 2]  # c_{k-2}, c_{k-1}
        m0 = 0.5 * (ext[k + 2] - ext[k])  # (c_{k-1} − c_{k-3}) / 2, per cycle
        m1 = 0.5 * (ext[k + 3] - ext[k + 1])  # (c_k − c_{k-2}) / 2
        s2, s3 = s * s, s * s * s
        q = (2 * s3 - 3 * s2 + 1) * p0 + (s3 - 2 * s2 + s) * m0 + (-2 * s3 + 3 * s2) * p1 + (s3 - s2) * m1
        v = ((6 * s2 - 6 * s) * p0 + (3 * s2 - 4 * s + 1) * m0 + (-6 * s2 + 6 * s) * p1 + (3 * s2 - 2 * s) * m1) / T
        return q, v

    def simulate(self, q_command: np.ndarray) -> dict[str, np.ndarray]:
        """Run ``q_command`` (N, 6): encoder and link angles per cycle, TCP and link angles per servo tick.

        The servo tick is plain Python on floats (a numpy call on six numbers
        costs a microsecond or more, the scalar arithmetic of all six joints
        about as much as three of them); MuJoCo advances the mechanics.  The
        link angles are ``qpos[0:6]``, the rotors ``qpos[6:12]`` (the layout of
        :func:`build_mjcf`).
        """
        mj, m, d = self.mj, self.m, self.d
        q_command = np.asarray(q_command, float)
        n_cmd = q_command.shape[0]
        q_set, v_set = self.setpoints(q_command)
        n_ticks = q_set.shape[0]
        c = self.cell
        # start at rest on the first command: motors where the encoders read it, links sagged, integrators loaded
        theta0 = q_command[0] + self.encoder_zero
        q0 = self.static_link(theta0)
        mj.mj_resetData(m, d)
        d.qpos[6:12] = theta0
        d.qpos[0:6] = q0
        tau_hold = self.gear.torque(theta0 - q0)[0]
        dt = self.servo_dt
        res = self.resolution
        inv_res = (1.0 / res).tolist()
        zero_counts = (self.encoder_zero / res).tolist()
        vel_gain = (res / dt).tolist()  # encoder counts per tick → rad/s
        kp_res = (self.Kp * res).tolist()  # P loop on encoder counts
        Kv = self.Kv.tolist()
        kvki_dt = (self.Kv * self.Ki * dt).tolist()
        lim = self.torque_limit.tolist()
        alpha = self.alpha
        # the position loop's reference plus the velocity feed-forward, and the motor torque noise, per tick
        ref = (self.Kp * q_set + c.velocity_feedforward * v_set).tolist()
        noise = (c.torque_noise * self.torque_limit * self.rng.standard_normal((n_ticks, N_JOINTS))).tolist()
        # gear: τ_s = Δ (k0 + k3 Δ²), tangent k_t = k0 + 3 k3 Δ² (the spring re-linearised every tick)
        gear = self.gear
        dr = gear.delta_rated
        k3 = (gear.rise - 1.0) * gear.k0 / (3.0 * dr * dr)
        k0 = gear.k0.tolist()
        k3x3, k3 = (3.0 * k3).tolist(), k3.tolist()
        dr2 = (dr * dr).tolist()
        hyst_h, sigma = self.hyst_h.tolist(), self.hyst_sigma.tolist()
        integ = tau_hold.tolist()
        pending = [tau_hold.tolist() for _ in range(c.delay_ticks)]
        delayed = c.delay_ticks > 0
        tau_h = [0.0] * N_JOINTS
        delta_prev = (theta0 - q0).tolist()
        count_prev = [float(x) for x in np.floor(theta0 / res - self.encoder_zero / res + 0.5)]
        v_f = [0.0] * N_JOINTS
        counts = np.empty((n_cmd, N_JOINTS))
        q_arm_fine = []
        saturated = [0] * N_JOINTS
        stiff = m.tendon_stiffness
        m.tendon_lengthspring[:] = 0.0  # the tendon spring is k_t·Δ; the rest of the linearisation is applied
        qfrc = d.qfrc_applied
        qpos = d.qpos
        link = qpos[0:6]  # a view
        sub, ticks = self.substeps, self.ticks
        report = max(1, n_ticks // 50)
        step, floor = mj.mj_step, math.floor
        joints = range(N_JOINTS)
        balancer, balance = self.balancer, bool(np.any(self.balancer))
        qfrc[:] = 0.0
        k_t = [0.0] * N_JOINTS
        torque = [0.0] * N_JOINTS
        force = [0.0] * (2 * N_JOINTS)  # applied: links 0..5 (gear offset, balancer), rotors 6..11
        bal = [0.0] * N_JOINTS
        for i in range(n_ticks):
            pos = qpos.tolist()
            ql, th = pos[:6], pos[6:]
            q_arm_fine.append(ql)
            ref_i, noise_i = ref[i], noise[i]
            cnt = [floor(th[j] * inv_res[j] - zero_counts[j] + 0.5) for j in joints]  # encoder counts
            if i % ticks == 0:
                counts[i // ticks] = cnt
                if balance:  # the balancer's torque, updated once a cycle (it follows the slow pose)
                    bal = (balancer * self.gravity_torque(link)).tolist()
            # the tick(s) of delay: the torque of the last tick acts now; none: this tick's, computed
            # below joint by joint before it is applied
            tau_m = pending.pop(0) if delayed else torque
            for j in joints:
                # filtered velocity; P position loop with velocity feed-forward; PI velocity loop
                v = v_f[j] + alpha * ((cnt[j] - count_prev[j]) * vel_gain[j] - v_f[j])
                v_f[j] = v
                count_prev[j] = cnt[j]
                e_v = ref_i[j] - kp_res[j] * cnt[j] - v
                ig = integ[j] + kvki_dt[j] * e_v
                tau = Kv[j] * e_v + ig
                if tau > lim[j]:
                    tau = lim[j]
                    saturated[j] += 1  # the integrator is held
                elif tau < -lim[j]:
                    tau = -lim[j]
                    saturated[j] += 1
                else:
                    integ[j] = ig
                torque[j] = tau
                # the gear: Prandtl hysteresis over the last tick; the spring and the hysteresis element,
                # linearised at Δ, go into the tendon (stiffness k_t [+ σ while the element sticks])
                dl = th[j] - ql[j]
                hj = tau_h[j] + sigma[j] * (dl - delta_prev[j])
                if hj > hyst_h[j]:
                    hj, ks = hyst_h[j], 0.0
                elif hj < -hyst_h[j]:
                    hj, ks = -hyst_h[j], 0.0
                else:
                    ks = sigma[j]
                tau_h[j] = hj
                delta_prev[j] = dl
                d2 = dl * dl
                if d2 <= dr2[j]:
                    ts = dl * (k0[j] + k3[j] * d2)
                    kt = k0[j] + k3x3[j] * d2 + ks
                else:
                    ts, kt = gear.torque_one(j, dl)
                    kt += ks
                k_t[j] = kt
                # gear torque τ_s + τ_h = k_t·Δ (tendon, follows Δ within the tick) + this offset (held)
                off = ts + hj - kt * dl
                force[j] = off + bal[j]
                force[N_JOINTS + j] = tau_m[j] + noise_i[j] - off
            if delayed:
                pending.append(torque[:])
            stiff[:] = k_t
            qfrc[:] = force
            step(m, d, sub)
            if self.progress is not None and i % report == 0:
                self.progress(i / n_ticks, 1.0)
        if not np.all(np.isfinite(d.qpos)):
            raise RuntimeError("the MuJoCo simulation diverged")
        q_motor = counts * res
        q_arm_fine = np.array(q_arm_fine)
        x_fine = self.site_positions(q_arm_fine)
        return {"q_motor": q_motor, "q_arm": q_arm_fine[::ticks].copy(), "x_fine": x_fine, "q_arm_fine": q_arm_fine,
                "t_fine": np.arange(n_ticks) * dt, "saturated": np.array(saturated)}

    def site_positions(self, q_link: np.ndarray) -> np.ndarray:
        """The MuJoCo TCP site (N, 3) for link angles (N, 6) (forward kinematics of the MJCF)."""
        d = self._static
        d.qpos[:] = 0.0
        out = np.empty((q_link.shape[0], 3))
        kin = self.mj.mj_kinematics
        for i in range(q_link.shape[0]):
            d.qpos[0:6] = q_link[i]
            kin(self.m, d)
            out[i] = d.site_xpos[self.site]
        return out

    # --- the Plant protocol ---------------------------------------------------
    def run(self, path: Path, q_command: np.ndarray | None = None, *, external: bool = False) -> Record:
        """Execute ``q_command`` (default: the desired joint path) and record it; see :meth:`flexpath.plant.Plant.run`."""
        if abs(path.cycle_s - self.cycle_s) > 1e-12:
            raise ValueError(f"path {path.name!r} is sampled at {path.cycle_s * 1e3:g} ms but the plant runs at "
                             f"{self.cycle_s * 1e3:g} ms; plan the path at the plant's cycle")
        q_command = path.q if q_command is None else np.asarray(q_command, float)
        if q_command.shape != path.q.shape:
            raise ValueError(f"q_command has shape {q_command.shape}; the path needs {path.q.shape}")
        t0 = time.perf_counter()
        sim = self.simulate(q_command)
        wall = time.perf_counter() - t0
        x_motor = self.nominal_model.fk_many(sim["q_motor"])
        x_true = sim["x_fine"][:: self.ticks]
        x_arm = self.arm_frame(x_true)
        meta = {
            "cycle_s": self.cycle_s, "robot": self.params.name, "path": path.name, "source": self.source,
            "engine": f"mujoco {self.mj.__version__}", "seed": self.seed,
            "run_index": self.runs["encoder"] + self.runs["external"], "flexpath_version": __version__,
            "torque_saturated_ticks": sim["saturated"].tolist(), "substeps": self.substeps,
            "x_arm_frame": "true TCP (MuJoCo site) registered to the encoder frame over static poses",
            "x_real_time": float(q_command.shape[0] * self.cycle_s / wall) if wall > 0 else None,
        }
        tracker = x_external = None
        if external:
            tracker, x_external = self._measure(sim, x_motor)
            self.runs["external"] += 1
            meta["external"] = True
        else:
            self.runs["encoder"] += 1
        t = np.arange(path.n) * self.cycle_s
        return Record(t=t, q_desired=path.q, q_command=q_command, q_motor=sim["q_motor"], x_desired=path.x,
                      x_motor=x_motor, q_arm=sim["q_arm"], x_arm=x_arm, x_external=x_external, tracker=tracker,
                      meta=meta)

    def logs(self, q_command: np.ndarray, *, tracker: bool = True, clock_spread_s: float = 0.2) -> TwinLogs:
        """Run ``q_command`` (N, 6) and record it as a cell would: the encoder log and the device's samples.

        What ``flexpath simulate --engine mujoco --commands …`` writes (the file
        loop on this cell).  The device's clock offset of the run is its own
        plus a uniform draw in ``± clock_spread_s``; its pose in the registered
        frame is the truth a calibration should find (:meth:`TwinLogs.truth`).
        """
        q_command = np.asarray(q_command, float)
        sim = self.simulate(q_command)
        t = np.arange(q_command.shape[0]) * self.cycle_s
        if not tracker:
            self.runs["encoder"] += 1
            return TwinLogs(t=t, q_motor=sim["q_motor"])
        self.runs["external"] += 1
        data, params = self._tracker_run(sim, clock_spread_s)
        return measured_logs(self.arm_frame, t, sim["q_motor"], data, params)

    # --- frames -----------------------------------------------------------------
    def arm_frame(self, x: np.ndarray) -> np.ndarray:
        """True TCP positions (N, 3) in the frame a static calibration registers to the encoders.

        Over the held poses of the ``calibration`` path: this cell's static
        equilibrium (gravity on the hardening gears) against the encoder TCP.
        """
        if self._registration is None:
            path = load_path("calibration", self.nominal_model, cycle_s=self.cycle_s)
            x_true, x_enc = [], []
            for start, end in path.meta["holds"]:
                q_cmd = path.q[round(0.5 * (start + end) / self.cycle_s)]
                q_link = self.static_link(q_cmd + self.encoder_zero)
                x_true.append(self.model.fk(q_link)[0])
                x_enc.append(self.nominal_model.fk(q_cmd)[0])
            cal = register_frames(np.array(x_true), np.array(x_enc), max_rms_residual_m=5e-3)
            self._registration = (cal.R, cal.p)
        R, p = self._registration
        return np.asarray(x, float) @ R.T + p

    # --- external device -----------------------------------------------------------
    @property
    def tracker_params(self) -> TrackerParams:
        """The simulated device (its frame and clock are unknown to the learner)."""
        if self._tracker_params is None:
            self._tracker_params = TrackerParams()
        return self._tracker_params

    def _tracker_run(self, sim: dict, clock_spread_s: float = 0.2):
        """The device's samples of a run and the device of that run (its clock starts anew: ± ``clock_spread_s``)."""
        base = self.tracker_params
        spread = self.rng.uniform(-clock_spread_s, clock_spread_s) if clock_spread_s > 0 else 0.0
        params = dc_replace(base, clock_offset_s=base.clock_offset_s + spread)
        return simulate_tracker(sim["t_fine"], sim["x_fine"], params, rng=self.rng), params

    def _measure(self, sim: dict, x_motor: np.ndarray):
        data = self._tracker_run(sim)[0]
        calib = self.calibration()
        t = np.arange(sim["q_motor"].shape[0]) * self.cycle_s
        offset, drift = estimate_clock(t, x_motor, data, calib.R, calib.p, offset_guess_s=calib.clock_offset_s,
                                       search_s=0.5)
        synced = calib.with_clock(offset, drift, source="estimate_clock")
        return data, to_robot(data, synced, t)

    def calibration(self):
        """The tracker's calibration, made once on the built-in ``calibration`` path (static poses)."""
        if self._calibration is None:
            path = load_path("calibration", self.nominal_model, cycle_s=self.cycle_s)
            sim = self.simulate(path.q)
            data = self._tracker_run(sim)[0]
            x_motor = self.nominal_model.fk_many(sim["q_motor"])
            t = np.arange(path.n) * self.cycle_s
            self._calibration = calibrate_static(t, x_motor, data, q_motor=sim["q_motor"], robot_max_speed=5e-3)
            self.runs["calibration"] += 1
        return self._calibration


def simulate_mujoco(robot: str | RobotParams = "kr6", path: str | Path = "reference", *, cycle_s: float = CYCLE_S,
                    seed: int = 0, q_command: np.ndarray | None = None, external: bool = False,
                    progress=None) -> Record:
    """Plan ``path`` (for the nominal robot) and run it on the MuJoCo cell (standard controller by default).

    Examples
    --------
    >>> from flexpath.twin.mujoco_plant import simulate_mujoco
    >>> rec = simulate_mujoco("kr6", "reference")     # doctest: +SKIP
    """
    plant = MujocoPlant(robot, cycle_s=cycle_s, seed=seed, progress=progress)
    if not isinstance(path, Path):
        path = load_path(path, plant.nominal_model, cycle_s=cycle_s)
    return plant.run(path, q_command, external=external)
