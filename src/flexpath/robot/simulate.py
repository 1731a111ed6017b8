"""The digital twin's dynamics: elastic joints under a KRC-like cascaded controller.

Plant (reduced flexible-joint model, Spong), all joint quantities on the arm
side of the gears, motor angle ``θ``, link angle ``q``::

    M(q) q̈ + C(q, q̇) q̇ + g(q) = τ_s + τ_b                             (link, Pinocchio ``aba``)
    B θ̈ = τ_m − τ_s − F_c tanh(θ̇ / ε) − F_v θ̇ + τ_d                    (motor)
    τ_s = K (θ − q) + D (θ̇ − q̇)                                          (gear spring/damper)
    τ_b = β g_2(q) e_2                                                    (A2 weight balancer)

The encoders are mastered at a reference pose ``q_M`` under load: the
encoder zero absorbs the static deflection there, ``δ_M = −K⁻¹ g_net(q_M)``
with ``g_net = g − τ_b``; a variant adds its own zero errors.

Controller (KRC-like cascade, Figure 2 of the paper), at the servo rate
``f_s`` (1 kHz default) on the *measured* motor angle
``θ_m = quant(θ + δ_enc + n)`` (encoder zero offset ``δ_enc``, noise ``n``,
quantisation to the encoder resolution)::

    q_ref(t)  fine interpolation of the cycle commands q_c(k), causal:
              linear from q_c(k−1) at t_k to q_c(k) at t_{k+1}, or a cubic
              Hermite segment with backward-difference tangents
    v_ref = K_p (q_ref − θ_m)                                   position P loop
    e_v   = v_ref − θ̇_m,  θ̇_m = (θ_m − θ_m,prev) f_s
    τ_m   = clip(B ω_v (e_v + ω_i ∫ e_v dt), ±τ_max)            velocity PI loop, torque limit

The command sent in cycle ``k`` is reached by the interpolator at ``t_{k+1}``:
the measured ``q(k+1)`` depends on ``q_c(k), q_c(k−1), …`` as in Eq. 1.

Integration: semi-implicit (symplectic) Euler with ``substeps`` steps per servo
tick (the torque is held over the tick).  ``tests/test_simulate.py`` checks that
halving the step changes the desired−arm rms by less than 1 %.

Cost: O(N · ticks_per_cycle · substeps) with one ``aba`` call and a few dozen
6-vector numpy operations per step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from ..conventions import DEG_TO_RAD, N_JOINTS
from .model import RobotModel
from .params import RobotParams

#: Velocity scale of the smooth Coulomb friction model, rad/s.
FRICTION_EPS = 2e-3


class SimulationError(RuntimeError):
    """The simulation diverged or was given commands it cannot run."""


@dataclass(frozen=True)
class SimResult:
    """Signals of one simulated run at the command cycle.

    Attributes
    ----------
    q_motor : (N, 6) ndarray
        Measured motor angles (joint units, quantised, with encoder offset), rad,
        sampled at ``t_k`` — what the robot reports.
    q_arm : (N, 6) ndarray
        True arm-side angles at ``t_k``, rad.
    theta : (N, 6) ndarray
        True motor angles at ``t_k``, rad.
    tau : (N, 6) ndarray
        Motor torque (arm side) during the last tick before ``t_k``, N·m.
    saturated : (6,) ndarray of int
        Servo ticks spent at the torque limit, per joint.
    t_fine, q_arm_fine : ndarray or None
        Arm angles at a finer rate (for the external device), if asked for.
    """

    q_motor: np.ndarray
    q_arm: np.ndarray
    theta: np.ndarray
    tau: np.ndarray
    saturated: np.ndarray
    t_fine: np.ndarray | None = None
    q_arm_fine: np.ndarray | None = None


def net_gravity(model: RobotModel, params: RobotParams, q: np.ndarray) -> np.ndarray:
    """Gravity torque the gears carry at ``q``: g(q) minus the A2 balancer, N·m."""
    g = model.gravity_torque(q)
    g[1] *= 1.0 - float(params.section("joints")["balancer_a2"])
    return g


def static_equilibrium(model: RobotModel, params: RobotParams, theta: np.ndarray) -> np.ndarray:
    """Link angles ``q`` at rest for motor angles ``θ``: K (θ − q) = g_net(q)."""
    K = params.arr("joints", "gear_stiffness")
    q = theta.copy()
    for _ in range(8):
        q = theta - net_gravity(model, params, q) / K
    return q


def mastering_offset(model: RobotModel, params: RobotParams) -> np.ndarray:
    """Encoder zero offset from mastering under load: ``δ_M = −K⁻¹ g_net(q_M)``, rad."""
    q_m = params.arr("kinematics", "mastering_deg") * DEG_TO_RAD
    return -net_gravity(model, params, q_m) / params.arr("joints", "gear_stiffness")


class ElasticTwin:
    """The twin's servo loop and elastic dynamics, stepped one command cycle at a time.

    Each cycle ``k``: :meth:`read` returns the encoder reading at ``t_k`` (what
    the robot reports), then :meth:`step` takes the command ``q_c(k)`` and runs
    the servo ticks of ``[t_k, t_{k+1})``.  Batch simulation
    (:func:`simulate`) and the RSI robot endpoint both drive this class, so
    they produce identical runs for identical commands and seeds.

    Parameters
    ----------
    params : RobotParams
        The (possibly variant) robot.
    model : RobotModel
        Its rigid-body model (true kinematics/inertias of this robot).
    cycle_s : float
        Command cycle, s; a whole number of servo ticks.
    rng : numpy.random.Generator
        Source of the run-to-run scatter.
    substeps, servo_rate_hz : optional
        Override the controller table (step-convergence test).
    fine_rate_hz : float, optional
        Also keep the arm angles at this rate (for the external device).

    Attributes
    ----------
    q : (6,) ndarray
        Arm-side (link) angles now, rad — the truth the encoders cannot see.
    theta : (6,) ndarray
        Motor-side angles now (joint units), rad, before encoder offset and
        quantisation.
    tau : (6,) ndarray
        Motor torque commanded in the last servo tick, N·m (after the limit).
    tau_max : (6,) ndarray
        Motor torque limits, N·m (``[joints] torque_limit``).
    """

    def __init__(self, params: RobotParams, model: RobotModel, cycle_s: float, *,
                 rng: np.random.Generator, substeps: int | None = None,
                 servo_rate_hz: float | None = None, fine_rate_hz: float | None = None):
        ctl = params.section("controller")
        self.params, self.model, self.rng = params, model, rng
        self.f_s = float(servo_rate_hz or ctl["servo_rate_hz"])
        self.ticks = int(round(cycle_s * self.f_s))
        if self.ticks < 1 or abs(self.ticks / self.f_s - cycle_s) > 1e-9:
            raise SimulationError(
                f"cycle {cycle_s * 1e3:g} ms is not a whole number of servo ticks at {self.f_s:g} Hz")
        self.cycle_s = cycle_s
        self.nsub = int(substeps or ctl["substeps"])
        self.dt = 1.0 / self.f_s
        self.h = self.dt / self.nsub
        self.cubic = ctl["interpolation"] == "cubic"
        self.K = params.arr("joints", "gear_stiffness")
        self.D = params.arr("joints", "gear_damping")
        B = params.arr("joints", "motor_inertia")
        self.Fc = params.arr("joints", "coulomb_friction")
        self.Fv = params.arr("joints", "viscous_friction")
        self.tau_max = params.arr("joints", "torque_limit")
        self.Kp = params.arr("controller", "position_gain")
        wi = params.arr("controller", "velocity_integral")
        self.wi = wi
        # velocity-loop gain tuned for motor + link inertia at the mastering pose
        q_m = params.arr("kinematics", "mastering_deg") * DEG_TO_RAD
        self.J_tune = B + np.diag(model.mass_matrix(q_m))
        self.Bwv = self.J_tune * params.arr("controller", "velocity_bandwidth")
        self.h_inv_B = self.h / B
        self.res = params.encoder_resolution
        self.inv_res = 1.0 / self.res
        self.offset = params.encoder_offset + mastering_offset(model, params)
        self.beta = float(params.section("joints")["balancer_a2"])
        noise = params.section("noise")
        a = float(np.exp(-2 * np.pi * float(noise["disturbance_corner_hz"]) * self.dt))
        # first-order low-pass over one cycle in matrix form:
        # d_j = a^(j+1) d_(-1) + Σ_{i≤j} a^(j−i) sqrt(1 − a²) w_i
        jj = np.arange(self.ticks)
        self._dist_pow = (a ** (jj + 1))[:, None]
        self._dist_L = np.tril(a ** (jj[:, None] - jj[None, :]).astype(float)) * np.sqrt(1 - a * a)
        self._dist_sigma = params.arr("noise", "disturbance_torque")
        self.enc_counts = float(noise["encoder_noise_counts"])
        self.fine_every = int(round(self.f_s / fine_rate_hz)) if fine_rate_hz else 0
        self.fine: list[np.ndarray] = []
        self.saturated = np.zeros(N_JOINTS, dtype=int)
        # work arrays of the allocation-light loop
        self._meas = np.empty(N_JOINTS)
        self._vel = np.empty(N_JOINTS)
        self._e_v = np.empty(N_JOINTS)
        self._tau_m = np.empty(N_JOINTS)
        self._tau_s = np.empty(N_JOINTS)
        self._tmp = np.empty(N_JOINTS)
        self._acc = np.empty(N_JOINTS)
        self._frac = (np.arange(1, self.ticks + 1) / self.ticks)[:, None]
        self.tick = 0

    def reset(self, q_start: np.ndarray) -> None:
        """Rest at ``q_start`` (measured), link deflected by gravity, integrators loaded."""
        q_start = np.asarray(q_start, dtype=float)
        self.theta = q_start - self.offset
        self.q = static_equilibrium(self.model, self.params, self.theta)
        self.dtheta = np.zeros(N_JOINTS)
        self.dq = np.zeros(N_JOINTS)
        tau_s0 = self.K * (self.theta - self.q)
        self.tau = tau_s0.copy()
        self.integ = tau_s0 / (self.Bwv * self.wi)
        self.meas_prev = np.round((self.theta + self.offset) * self.inv_res) * self.res
        self.cmd_prev = q_start.copy()
        self.cmd_prev2 = q_start.copy()
        self.dist = np.zeros(N_JOINTS)
        self.tick = 0
        self.fine = []
        self.saturated[:] = 0
        self._draw()

    def _draw(self) -> None:
        # scatter of the next cycle: white noise for the disturbance filter, encoder noise (counts)
        w = self.rng.standard_normal((2, self.ticks, N_JOINTS))
        self._dist_cycle = (self._dist_pow * self.dist + self._dist_L @ w[0]) * self._dist_sigma
        self.dist = self._dist_cycle[-1] / np.where(self._dist_sigma > 0, self._dist_sigma, 1.0)
        self._w_enc = w[1] * self.enc_counts
        self._encode(0)

    def _encode(self, j: int) -> None:
        # θ_m = quant(θ + δ_enc + n)
        meas = self._meas
        np.add(self.theta, self.offset, out=meas)
        meas *= self.inv_res
        meas += self._w_enc[j]
        np.rint(meas, out=meas)
        meas *= self.res

    def read(self) -> np.ndarray:
        """Encoder reading at the start of the current cycle, rad (a copy)."""
        return self._meas.copy()

    def _references(self, q_c: np.ndarray) -> np.ndarray:
        p, s = self.cmd_prev, self._frac
        if not self.cubic:
            return p + s * (q_c - p)
        # cubic Hermite from q_c(k-1) to q_c(k), backward-difference tangents
        m0, m1 = p - self.cmd_prev2, q_c - p
        return ((2 * s**3 - 3 * s**2 + 1) * p + (s**3 - 2 * s**2 + s) * m0
                + (-2 * s**3 + 3 * s**2) * q_c + (s**3 - s**2) * m1)

    def step(self, q_c: np.ndarray) -> None:
        """Run the servo ticks of one cycle towards the command ``q_c`` (6,), rad."""
        ref = self._references(q_c)
        theta, q, dtheta, dq = self.theta, self.q, self.dtheta, self.dq
        meas, vel, e_v, tau, tau_m, tau_s, tmp, acc = (
            self._meas, self._vel, self._e_v, self.tau, self._tau_m, self._tau_s, self._tmp, self._acc)
        K, D, Fc, Fv, Kp, wi, Bwv, tau_max = (
            self.K, self.D, self.Fc, self.Fv, self.Kp, self.wi, self.Bwv, self.tau_max)
        h, dt, f_s, h_inv_B, beta = self.h, self.dt, self.f_s, self.h_inv_B, self.beta
        pm, pd = self.model.model, self.model.data
        aba, gravity = pin.aba, pin.computeGeneralizedGravity
        inv_eps = 1.0 / FRICTION_EPS
        offset, inv_res, res, w_enc = self.offset, self.inv_res, self.res, self._w_enc
        integ, meas_prev, dist, fine_every = self.integ, self.meas_prev, self._dist_cycle, self.fine_every
        for j in range(self.ticks):
            if j > 0:
                # θ_m = quant(θ + δ_enc + n)
                np.add(theta, offset, out=meas)
                meas *= inv_res
                meas += w_enc[j]
                np.rint(meas, out=meas)
                meas *= res
            if fine_every and (self.tick + j) % fine_every == 0:
                self.fine.append(q.copy())
            # --- position P loop, velocity PI loop, torque limit ---
            # θ̇_m = (θ_m − θ_m,prev) f_s
            np.subtract(meas, meas_prev, out=vel)
            vel *= f_s
            meas_prev[:] = meas
            # e_v = K_p (q_ref − θ_m) − θ̇_m
            np.subtract(ref[j], meas, out=e_v)
            e_v *= Kp
            e_v -= vel
            # τ_m = clip(B ω_v (e_v + ω_i ∫e_v dt), ±τ_max)
            np.multiply(e_v, dt, out=tmp)
            integ += tmp
            np.multiply(wi, integ, out=tau)
            tau += e_v
            tau *= Bwv
            if (np.abs(tau) > tau_max).any():
                sat = np.abs(tau) > tau_max
                self.saturated += sat
                integ -= np.where(sat, tmp, 0.0)  # anti-windup: undo the step
                np.clip(tau, -tau_max, tau_max, out=tau)
            # plus the band-limited disturbance torque of this tick
            np.add(tau, dist[j], out=tau_m)
            # A2 balancer, held over the tick: τ_b = β g_2(q)
            tau_b = beta * gravity(pm, pd, q)[1]
            # --- coupled motor/link dynamics, semi-implicit Euler ---
            for _ in range(self.nsub):
                # τ_s = K (θ − q) + D (θ̇ − q̇)
                np.subtract(theta, q, out=tau_s)
                tau_s *= K
                np.subtract(dtheta, dq, out=tmp)
                tmp *= D
                tau_s += tmp
                # q̈ = aba(q, q̇, τ_s + τ_b)
                tau_s[1] += tau_b
                ddq = aba(pm, pd, q, dq, tau_s)
                tau_s[1] -= tau_b
                # B θ̈ = τ_m − τ_s − F_c tanh(θ̇/ε) − F_v θ̇
                np.multiply(dtheta, inv_eps, out=acc)
                np.tanh(acc, out=acc)
                acc *= Fc
                acc += tau_s
                np.multiply(Fv, dtheta, out=tmp)
                acc += tmp
                np.subtract(tau_m, acc, out=acc)
                acc *= h_inv_B
                dtheta += acc
                ddq *= h
                dq += ddq
                np.multiply(dtheta, h, out=tmp)
                theta += tmp
                np.multiply(dq, h, out=tmp)
                q += tmp
        self.tick += self.ticks
        self.cmd_prev2 = self.cmd_prev
        self.cmd_prev = np.array(q_c, dtype=float)
        if not np.isfinite(q).all() or np.abs(q - theta).max() > 0.5:
            raise SimulationError(
                f"simulation diverged at t = {self.tick * dt:.3f} s; reduce the integration "
                "step (controller.substeps) or check the parameters")
        self._draw()


def simulate(
    params: RobotParams,
    model: RobotModel,
    q_command: np.ndarray,
    cycle_s: float,
    *,
    rng: np.random.Generator,
    substeps: int | None = None,
    servo_rate_hz: float | None = None,
    fine_rate_hz: float | None = None,
    progress=None,
) -> SimResult:
    """Run joint commands through the elastic twin and its cascaded controller.

    Parameters
    ----------
    params : RobotParams
        The (possibly variant) robot; its controller, joint and noise tables.
    model : RobotModel
        Its rigid-body model (the true kinematics/inertias of this robot).
    q_command : (N, 6) ndarray
        Commands, one per cycle, rad.  The robot rests at ``q_command[0]``
        before the first cycle.
    cycle_s : float
        Command cycle, s; must be a whole number of servo ticks.
    rng : numpy.random.Generator
        Source of the run-to-run scatter (disturbance torque, encoder noise).
    substeps, servo_rate_hz : optional
        Override the controller table (used by the step-convergence test).
    fine_rate_hz : float, optional
        Also return the arm angles at this rate (a divisor of the servo rate).
    progress : callable, optional
        Called as ``progress(done_cycles, total_cycles)`` now and then.

    Returns
    -------
    SimResult

    Notes
    -----
    Cost O(N · ticks · substeps): one ``aba`` call and about forty 6-vector
    numpy operations per step (``benchmarks/simulator.py`` measures it).
    """
    q_command = np.asarray(q_command, dtype=float)
    if q_command.ndim != 2 or q_command.shape[1] != N_JOINTS or q_command.shape[0] < 2:
        raise SimulationError(f"q_command must be (N, 6) with N ≥ 2, got {q_command.shape}")
    if not np.all(np.isfinite(q_command)):
        raise SimulationError("q_command holds non-finite values")
    twin = ElasticTwin(params, model, cycle_s, rng=rng, substeps=substeps,
                       servo_rate_hz=servo_rate_hz, fine_rate_hz=fine_rate_hz)
    twin.reset(q_command[0])
    N = q_command.shape[0]
    out_qm = np.empty((N, N_JOINTS))
    out_qa = np.empty((N, N_JOINTS))
    out_th = np.empty((N, N_JOINTS))
    out_tau = np.empty((N, N_JOINTS))
    report_every = max(1, N // 50)
    for k in range(N):
        out_qm[k] = twin._meas
        out_qa[k] = twin.q
        out_th[k] = twin.theta
        out_tau[k] = twin.tau
        twin.step(q_command[k])
        if progress is not None and (k % report_every == 0 or k == N - 1):
            progress(k + 1, N)
    t_fine = q_arm_fine = None
    if twin.fine_every:
        q_arm_fine = np.array(twin.fine)
        t_fine = np.arange(len(twin.fine)) * twin.fine_every * twin.dt
    return SimResult(out_qm, out_qa, out_th, out_tau, twin.saturated.copy(), t_fine, q_arm_fine)
