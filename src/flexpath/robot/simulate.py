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

    q_ref(t)  fine interpolation of the cycle commands q_c(k)
              (linear: from q_c(k−1) at t_k to q_c(k) at t_{k+1})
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
from scipy.signal import lfilter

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


def _interpolate(q_command: np.ndarray, ticks: int, kind: str) -> np.ndarray:
    """Servo references (N·ticks, 6): tick j of cycle k moves towards q_c(k)."""
    prev = np.vstack([q_command[:1], q_command[:-1]])
    s = (np.arange(1, ticks + 1) / ticks)[None, :, None]
    if kind == "linear":
        ref = prev[:, None, :] + s * (q_command - prev)[:, None, :]
    else:  # cubic Hermite through the commands (Catmull-Rom tangents)
        nxt = np.vstack([q_command[1:], q_command[-1:]])
        prev2 = np.vstack([q_command[:1], prev[:-1]])
        m0 = 0.5 * (q_command - prev2)
        m1 = 0.5 * (nxt - prev)
        h00 = 2 * s**3 - 3 * s**2 + 1
        h10 = s**3 - 2 * s**2 + s
        h01 = -2 * s**3 + 3 * s**2
        h11 = s**3 - s**2
        ref = (h00 * prev[:, None, :] + h10 * m0[:, None, :]
               + h01 * q_command[:, None, :] + h11 * m1[:, None, :])
    return ref.reshape(-1, N_JOINTS)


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
    """
    q_command = np.asarray(q_command, dtype=float)
    if q_command.ndim != 2 or q_command.shape[1] != N_JOINTS or q_command.shape[0] < 2:
        raise SimulationError(f"q_command must be (N, 6) with N ≥ 2, got {q_command.shape}")
    if not np.all(np.isfinite(q_command)):
        raise SimulationError("q_command holds non-finite values")
    ctl = params.section("controller")
    j = params.section("joints")
    f_s = float(servo_rate_hz or ctl["servo_rate_hz"])
    ticks = int(round(cycle_s * f_s))
    if ticks < 1 or abs(ticks / f_s - cycle_s) > 1e-9:
        raise SimulationError(f"cycle {cycle_s * 1e3:g} ms is not a whole number of servo ticks at {f_s:g} Hz")
    nsub = int(substeps or ctl["substeps"])
    dt = 1.0 / f_s
    h = dt / nsub
    N = q_command.shape[0]

    K = params.arr("joints", "gear_stiffness")
    D = params.arr("joints", "gear_damping")
    B = params.arr("joints", "motor_inertia")
    Fc = params.arr("joints", "coulomb_friction")
    Fv = params.arr("joints", "viscous_friction")
    tau_max = params.arr("joints", "torque_limit")
    Kp = params.arr("controller", "position_gain")
    wv = params.arr("controller", "velocity_bandwidth")
    wi = params.arr("controller", "velocity_integral")
    res = params.encoder_resolution
    offset = params.encoder_offset + mastering_offset(model, params)
    beta = float(j["balancer_a2"])
    Bwv = B * wv
    inv_B = 1.0 / B

    # references at the servo rate and the run's scatter, precomputed
    ref = _interpolate(q_command, ticks, ctl["interpolation"])
    n_ticks = ref.shape[0]
    noise = params.section("noise")
    corner = float(noise["disturbance_corner_hz"])
    a = np.exp(-2 * np.pi * corner * dt)
    white = rng.standard_normal((n_ticks, N_JOINTS))
    # first-order low-pass, scaled to unit variance: y = a y + sqrt(1 - a²) w
    tau_d = lfilter([np.sqrt(1 - a * a)], [1.0, -a], white, axis=0)
    tau_d *= params.arr("noise", "disturbance_torque")
    enc_noise = rng.standard_normal((n_ticks, N_JOINTS)) * (float(noise["encoder_noise_counts"]) * res)

    # initial state: at rest, motor measured at q_c(0), link deflected by gravity
    theta = q_command[0] - offset
    q = static_equilibrium(model, params, theta)
    theta = np.array(theta, dtype=float)
    q = np.array(q, dtype=float)
    dtheta = np.zeros(N_JOINTS)
    dq = np.zeros(N_JOINTS)
    tau_s0 = K * (theta - q)
    integ = tau_s0 / (Bwv * wi)
    meas_prev = np.round((theta + offset) / res) * res

    out_qm = np.empty((N, N_JOINTS))
    out_qa = np.empty((N, N_JOINTS))
    out_th = np.empty((N, N_JOINTS))
    out_tau = np.empty((N, N_JOINTS))
    saturated = np.zeros(N_JOINTS, dtype=int)
    fine_every = None
    if fine_rate_hz:
        fine_every = int(round(f_s / fine_rate_hz))
        q_fine = np.empty((n_ticks // fine_every + 1, N_JOINTS))
        nf = 0
    pm, pd = model.model, model.data
    aba = pin.aba
    # constants folded for the in-place loop (allocation-light: ~40 numpy
    # calls and one aba per step; see benchmarks/simulator.py)
    inv_res = 1.0 / res
    enc_noise *= inv_res  # in counts
    h_inv_B = h * inv_B
    inv_eps = 1.0 / FRICTION_EPS
    meas = np.empty(N_JOINTS)
    vel = np.empty(N_JOINTS)
    e_v = np.empty(N_JOINTS)
    tau = tau_s0.copy()
    tau_m = np.empty(N_JOINTS)
    tau_s = np.empty(N_JOINTS)
    tmp = np.empty(N_JOINTS)
    acc = np.empty(N_JOINTS)
    tick = 0
    report_every = max(1, N // 50)
    for k in range(N):
        for jt in range(ticks):
            # --- encoder: θ_m = quant(θ + δ_enc + n) ---
            np.add(theta, offset, out=meas)
            meas *= inv_res
            meas += enc_noise[tick]
            np.rint(meas, out=meas)
            meas *= res
            if jt == 0:
                out_qm[k] = meas
                out_qa[k] = q
                out_th[k] = theta
                out_tau[k] = tau
            if fine_every and tick % fine_every == 0:
                q_fine[nf] = q
                nf += 1
            # --- position P loop, velocity PI loop, torque limit ---
            # θ̇_m = (θ_m − θ_m,prev) f_s
            np.subtract(meas, meas_prev, out=vel)
            vel *= f_s
            meas_prev[:] = meas
            # e_v = K_p (q_ref − θ_m) − θ̇_m
            np.subtract(ref[tick], meas, out=e_v)
            e_v *= Kp
            e_v -= vel
            # ∫ e_v dt ;  τ_m = clip(B ω_v (e_v + ω_i ∫e_v), ±τ_max)
            np.multiply(e_v, dt, out=tmp)
            integ += tmp
            np.multiply(wi, integ, out=tau)
            tau += e_v
            tau *= Bwv
            if (np.abs(tau) > tau_max).any():
                sat = np.abs(tau) > tau_max
                saturated += sat
                integ -= np.where(sat, tmp, 0.0)  # anti-windup: undo the step
                np.clip(tau, -tau_max, tau_max, out=tau)
            np.add(tau, tau_d[tick], out=tau_m)
            # A2 balancer, held over the tick: τ_b = β g_2(q)
            tau_b = beta * pin.computeGeneralizedGravity(pm, pd, q)[1]
            # --- coupled motor/link dynamics, semi-implicit Euler ---
            for _ in range(nsub):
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
            tick += 1
        if not np.isfinite(q).all() or np.abs(q - theta).max() > 0.5:
            raise SimulationError(
                f"simulation diverged at cycle {k} (t = {k * cycle_s:.3f} s); "
                "reduce the integration step (controller.substeps) or check the parameters"
            )
        if progress is not None and (k % report_every == 0 or k == N - 1):
            progress(k + 1, N)
    t_fine = q_arm_fine = None
    if fine_every:
        q_arm_fine = q_fine[:nf]
        t_fine = np.arange(nf) * fine_every * dt
    return SimResult(out_qm, out_qa, out_th, out_tau, saturated, t_fine, q_arm_fine)
