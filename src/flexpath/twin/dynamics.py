"""The digital twin's dynamics: elastic joints under a KRC-like cascaded controller.

Plant (reduced flexible-joint model, Spong), all joint quantities on the arm
side of the gears, motor angle ``θ``, link angle ``q``::

    M(q) q̈ + C(q, q̇) q̇ + g(q) = τ_s + τ_b                             (link, Pinocchio)
    B θ̈ = τ_m − τ_s − F_c tanh(θ̇ / ε) − F_v θ̇ + τ_d                    (motor, ε: friction_eps)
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
              Hermite segment with backward-difference tangents, or (look-ahead,
              ``cubic_lookahead``) one command held back: a cubic Hermite from
              q_c(k−2) at t_k to q_c(k−1) at t_{k+1} with central-difference
              tangents (C¹, one command cycle later; see :meth:`ElasticTwin._references`)
    v_ref = K_p (q_ref − θ_m)                                   position P loop
    e_v   = v_ref − θ̇_m,  θ̇_m = (θ_m − θ_m,prev) f_s
    τ_m   = clip(B ω_v (e_v + ω_i ∫ e_v dt), ±τ_max)            velocity PI loop, torque limit

The command sent in cycle ``k`` is reached by the interpolator at ``t_{k+1}``
(with the look-ahead at ``t_{k+2}``): the measured ``q(k+1)`` depends on
``q_c(k), q_c(k−1), …`` as in Eq. 1.

Integration
-----------
The torque ``τ_m + τ_d`` and the Coulomb term (at the tick's start velocity)
are held over a servo tick; the tick is cut into ``substeps`` steps of
``h``, chosen by :func:`flexpath.robot.stability.check_dynamics` from the
highest mode (``controller.substeps`` overrides it).  Each step treats the
gear spring–damper and the viscous friction *implicitly* (trapezoidal rule),
the rigid-body terms explicitly::

    τ̄_s = K Δ + Ĉ (Δ̇ + Δ̇'),   Ĉ = D/2 + hK/4,   Δ = θ − q     (mean spring torque over the step)
    B (θ̇' − θ̇) = h (u − τ̄_s − F_v (θ̇ + θ̇')/2),   u = τ_m + τ_d − F_c tanh(θ̇/ε)
    M(q) (q̇' − q̇) = h (τ_b + τ̄_s − C q̇ − g)
    θ' = θ + h (θ̇ + θ̇')/2,   q' = q + h (q̇ + q̇')/2

Eliminating ``θ̇'`` (``P = 1/(B + hF_v/2 + hĈ)``, ``G = Ĉ (1 − PhĈ)``)::

    θ̂ = P ((B − hF_v/2) θ̇ + h (u − KΔ − ĈΔ̇))                 (motor velocity, link held)
    (M + hG) ã = τ_b + KΔ + ĈΔ̇ + Ĉ θ̂ − G q̇ − C q̇ − g          (one ABA with armature hG)
    q̇' = q̇ + h ã,   θ̇' = θ̂ + PhĈ q̇'

so a step costs one articulated-body solve on the model with the diagonal
"armature" ``hG`` — no matrix inversion — and is A-stable on the spring–
damper: a stiff gear on a light link cannot make it diverge, the step only
sets the accuracy (frequency warping ``(ωh)²/12``).

*Fast path* (default, ``linearise=True``): the rigid-body terms vary slowly
against the servo loop, so over a window of ``LINEARISE_S`` (two 12 ms cycles,
six 4 ms cycles) they are linearised about the state predicted for the
window's middle, ``q* = q + q̇ T_w/2``::

    ã ≈ ã* + ∂ã/∂q (q − q*) + ∂ã/∂q̇ (q̇ − q̇*) + (M + hG)⁻¹ (τ − τ*)    (Pinocchio ABA derivatives)
    g_2(q) ≈ g_2(q*) + ∇g_2 (q − q*)

Then a step is an affine map of ``[θ, q, θ̇, q̇, u, 1]``; the ``substeps``
steps of a tick are composed by repeated squaring, and the controller is folded
in, so that one servo tick is a single 54 × 73 matrix–vector product on a
row ``[z | x]`` of a per-cycle buffer, ``z = [θ, q, θ̇, q̇, ∫e_v, n_prev, n,
tanh-argument, τ/τ_max]`` (encoder counts ``n``; the last slot is output
only) and ``x`` the tick's inputs (fine interpolated reference, disturbance
torque, 1, next encoder constant; the buffer is filled once per cycle), plus
an ``rint`` (quantisation) and a ``tanh`` (friction).  The torque limit is
tested once per cycle: if some tick exceeds it, the cycle is redone from that
tick with the limit (and anti-windup) applied tick by tick — the same run as
testing every tick.  The step map is ``[[A, B], [0, I]]`` over
``[x | u, 1]`` (the inputs are held over the tick), so the squarings make only
its 24 state rows ``[A | B]``, and the window's ``M_b`` and input map come out
of one product ``Tₖ R' = [A_tick | 0] + B_tick R'_u`` (``R'`` maps the buffer's row
to ``[x | u, 1]``; the rows of ``n'`` and of the tanh-argument are scaled copies
of those of ``θ'``, ``θ̇'``).
``tests/twin/test_simulate.py`` checks the fast path
against the nonlinear steps (``linearise=False``, one ABA per step) at a four
times smaller step (within 0.01 mm at the TCP); ``tests/twin/test_twin.py`` checks
that halving the step changes the desired−arm rms by less than 1 %;
``benchmarks/simulator.py`` compares with ``scipy.integrate.solve_ivp``.

Optional physics (issue 25)
---------------------------
Physics real elastic-joint robots show and the learner must not assume; each
a key of the robot file, absent = off — on in the built-in ``kr6`` but for the
wrist coupling's error and the RV main axes (``kr6:physics=plain`` has none) — see the
comments and sources in ``robot/data/kr6.toml``:

* *Stiffening gear* (``joints.stiffness_ratio`` r, ``joints.stiffness_knee_torque`` T_c),
  harmonic-drive-like::

      τ_s(δ) = K_hi δ − (K_hi − K_lo) δ_c tanh(δ/δ_c) + D Δ̇,   k(δ) = K_lo + (K_hi − K_lo) tanh²(δ/δ_c)

  ``K_hi = r K_lo``, ``k(δ_c) = K`` (``gear_stiffness``), ``τ_s(δ_c) = T_c``
  (:func:`~flexpath.robot.stability.gear_spring`); ``r`` one number or one per joint
  (``r = 1``: that joint's gear linear).  *RV main axes* (lost motion, off in ``kr6``,
  its commented example): per-joint ``r`` with the knee at half the lost motion LM,
  ``δ_c = LM/2``, carrying 3 % of the rated torque, so the gear twists LM between
  ``±T_c`` (:func:`flexpath.robot.derive.rv_lost_motion`); the same law and paths.  Static equilibrium,
  mastering and the initial integrator load use the inverse law; modes and
  the step are taken at ``K_hi``.  Exact path: the spring linearised at each
  step's start, ``τ_s ≈ k(Δ_n) Δ + c_n``, ``c_n = τ_s(Δ_n) − k(Δ_n) Δ_n``, in
  the trapezoidal step with ``K → k(Δ_n)`` (``Ĉ``, ``P``, ``G`` and the
  armature follow).  Fast path: the same per *window*, about the deflection
  predicted for its middle, ``Δ* = Δ + Δ̇ T_w/2``: the tangent ``k(Δ*)`` in the
  step rows and armature, the offset ``c*`` on the constant column of the
  step map (the entries they change are, per joint, linear combinations of
  nine features of ``k`` and ``c*``: one tabulated product per window,
  :meth:`ElasticTwin._build_spring_rows`); a window whose tangent is within
  ``TANGENT_TOL`` of the held one on every joint only re-aims ``c*``.
* *Stribeck friction* (``joints.static_friction`` F_s, ``joints.stribeck_velocity`` v_s)::

      F(θ̇) = (F_c + (F_s − F_c) exp(−(θ̇/v_s)²)) tanh(θ̇/ε) + F_v θ̇

  held over the tick like the Coulomb term (``ε`` from ``max(F_c, F_s)``).
  The fast path looks the shape ``F/F̂`` up in a table (:func:`stribeck_table`,
  one ``interp`` per tick instead of the ``tanh``); the exact path evaluates it.
* *Velocity feedforward* (``controller.velocity_feedforward`` k_ff)::

      v_ref = K_p (q_ref − θ_m) + k_ff q̇_ref,   q̇_ref = (q_ref(t_j) − q_ref(t_j−1)) f_s

  folded into the reference input, ``q_ref + (k_ff/K_p) q̇_ref`` (both paths).
* *Filtered velocity measurement, a tick of delay* (``controller.velocity_filter_hz`` f_c,
  ``controller.measurement_delay_ticks``): one more state ``v_f`` (z[54:60])::

      v_f' = a v_f + (1 − a) (θ_m − θ_m,prev) f_s,   a = exp(−2π f_c / f_s)
      e_v = K_p (q_ref − θ_m) − v_f'             (no delay)
      e_v = K_p (q_ref − θ_m,prev) − v_f          (the loops act on the previous tick's measurement)

  linear, so exact in the tick matrix (then nz = 60 states, ``[z | x]`` of 79).
  :func:`~flexpath.robot.stability.servo_loop_modes` models both; with the
  KR6's tuning the delay makes the A1/A2 loops unstable and the robot is refused.
* *Acceleration (torque) feedforward* (``controller.acceleration_feedforward`` k_af)::

      τ_m = clip(B ω_v (e_v + ω_i ∫ e_v dt) + τ_ff, ±τ_max),   τ_ff = k_af J_tune r̈ef
      r̈ef_j = (ṙef_j − ṙef_(j−T)) f_s / T,   ṙef_j = (q_ref(t_j) − q_ref(t_j−1)) f_s

  (``J_tune = B + M_jj(q_M)``, the velocity loop's tuning inertia; ``r̈ef`` the
  fine reference's acceleration averaged over the last command cycle of ``T``
  ticks — the servo-rate second difference of a linear fine interpolation is a
  spike of ``T`` times that at each cycle's first tick).  A function of the
  reference alone: it rides on the disturbance input ``τ_d`` (the plant sees both
  alike, ``u = τ_m + τ_d − …``) and, as six more inputs ``x[19:25]``, on the
  ``τ/τ_max`` slot that the torque limit tests (both paths).
* *Gear hysteresis* (``joints.gear_hysteresis_torque`` H), a Coulomb-like friction
  inside the gear on its deflection rate, internal to it (−τ_h on the motor, +τ_h on
  the link)::

      τ_h = H tanh((θ̇ − q̇) / ε_h),   ε_h = max(FRICTION_EPS, dt H (B + M_jj) / (B M_jj))

  held over the tick like the Coulomb term (:func:`hysteresis_eps`: the held law
  does not chatter on the motor–link inertia in series).  In the step it is an
  input ``u_h`` like the spring offset ``c`` (``b`` gets the columns 31:37); the
  fast path holds ``tanh(δ̇/ε_h)`` in z[48:54], next to the friction's, so that one
  ``tanh`` (or, with Stribeck friction, one ``interp``: :func:`_tanh_table`)
  serves both; τ/τ_max and v_f move to z[54:60], z[60:66].

* *Wrist motor coupling* (``joints.wrist_coupling = [c45, c46, c56]``, KUKA's ``$COUP_COMP``,
  on in ``kr6``, and ``joints.wrist_coupling_error`` e, off there; :func:`wrist_coupling`): the A5/A6
  motors drive through the A4 (A5) axes, ``q = C θ`` for rigid gears, ``C`` unit
  lower-triangular (``C[5,4] = c45``, ``C[6,4] = c46``, ``C[6,5] = c56``, axes A1..A6),
  ``G = C⁻¹``; the true robot's ``c (1 + e)``, the controller's ``Ĉ`` (``c``)::

      δ = θ − G q,   τ_s = K δ + D δ̇ (per gear),   B θ̈ = τ_m − τ_s − F(θ̇) + τ_d,
      M(q) q̈ + C(q, q̇) q̇ + g(q) = Gᵀ τ_s + τ_b
      θ_ref = Ĝ q_ref (per motor, the feedforwards on it),   reported q̂ = Ĉ θ_m

  (:func:`wrist_map`; mastering makes ``q̂ = q_M`` at the mastering pose,
  :func:`mastering_offset`; static equilibrium ``τ_s(θ − G q) = Cᵀ g_net(q)``).
  In the step every gear quantity keeps its per-joint form on the gears'
  link-side angle ``p = G q``; the link torque is ``Gᵀ`` of it and the
  armature ``Gᵀ diag(hG) G`` (no longer diagonal)::

      θ̇' = θ̂ + PhĈ G q̇',   (M + Gᵀ hG G) ã = Gᵀ (KΔ + ĈΔ̇ + Ĉθ̂ − G_s G q̇) + τ_b − C q̇ − g

  (``G_s`` the step constant ``G`` above).  ABA takes the armature's diagonal ``A_d``;
  its off-diagonal ``A_o`` (≤ 4·10⁻⁵ kg·m² on the KR6, against 2–4·10⁻³ on A4–A6) by ``(M + A_d + A_o)⁻¹ = N (M + A_d)⁻¹``,
  ``N = (I + (M + A_d)⁻¹ A_o)⁻¹`` (:meth:`ElasticTwin._coupled_solve`: ``A_o`` is on the wrist
  block only, so a 3 × 3 inverse by Woodbury; exact path: with ``computeMinverse`` per step;
  fast path: on the window's ``Minv``, ``ã*`` and derivatives, the latter to ``O(A_o)``).
  Fast path: the rows of :meth:`_step_rows` on ``[θ, p, θ̇, ṗ, …]`` mapped to
  ``[θ, q, θ̇, q̇, …]`` (:meth:`ElasticTwin._couple_rows`, once, or with each new tangent of
  the stiffening gear: ``G`` fills a few entries beside the per-gear ones); the hysteresis argument
  ``(θ̇ − G q̇)/ε_h``.  Not in :func:`~flexpath.robot.stability.check_dynamics` (its
  modes are per joint; a coupling of ~1 % moves them by ~10⁻⁴).
* *Fine interpolation with look-ahead* (``controller.interpolation = "cubic_lookahead"``;
  ``"linear"`` in the built-in ``kr6``): the servo holds one command back and plays
  a Catmull-Rom segment, ``q_c(k−2)`` at ``t_k`` to ``q_c(k−1)`` at ``t_{k+1}``::

      q_ref = h00 q_c(k−2) + h10 m0 + h01 q_c(k−1) + h11 m1,   s = (j + 1)/T at tick j of cycle k
      m0 = (q_c(k−1) − q_c(k−3))/2,   m1 = (q_c(k) − q_c(k−2))/2       (central differences, per cycle)

  (``h..`` the cubic Hermite basis in ``s``): C¹ at the cycle boundaries, one
  command cycle later than the linear interpolation.  Only the tick references
  change (:meth:`ElasticTwin._references`, both paths, ``run`` and ``step`` alike);
  the velocity and acceleration feedforwards differentiate this reference.

Cost: per servo tick O(54 · 73) flops in 3 numpy calls (O(60 · 79) with the
velocity filter or the gear hysteresis, O(66 · 85) with both, six more columns
with the acceleration feedforward; Stribeck friction: a table ``interp`` for the
``tanh``, with the gear hysteresis for both); per
window one ``computeABADerivatives``, one gravity and one gravity-derivative
call, log2(substeps) products of the step map's 24 state rows (24 × nb by
nb × nb), one 24 × 13 by 13 × (nz + 13) product for the tick matrix's plant rows
and ~15 small operations, on buffers and views made once
(:meth:`ElasticTwin._linearise_buffers`), with the stiffening gear ~15 more (the
tangent) and, when it moved by more than ``TANGENT_TOL``, one 144 × 54 product and
a scatter (the rows).  Per run: the scatter of
all cycles (one ``lfilter`` for the disturbance's low-pass), the static
equilibrium and, once per process, the Stribeck table (with the gear
hysteresis, joined to the ``tanh`` table once).  ``kr6`` on ``reference`` at 12 ms,
:meth:`TwinPlant.simulate`, CPU time, best of 20 on a shared, loaded 2-core machine,
alternating in one process with the code before the window's buffers and views
were made once (:meth:`ElasticTwin._linearise_buffers`): ~88× real time with the
switches off, ~58× with all of them on (``benchmarks/robustness.py``
``changes("all")``, 4 substeps), 1.15× and 1.19× the ~77× and ~49× before, the same
runs bit for bit; ``benchmarks/simulator.py`` (best of 10): 90× and 55× (76× and 47×
before).  The wrist coupling, on in ``kr6`` since, costs ~8 % (best of 6, alternating: ~54×
against ~59× without it; 40× before its rows were filled in place and its armature solve
reduced to the wrist's 3 × 3 block).  The rest, with all on: the ticks ~45 % (four calls each — the product, the
``rint``, the ``interp`` and its copy — a numpy call's own overhead, not its flops, is
most of it), the windows ~40 % (~50 small operations and the three Pinocchio calls),
the run's setup ~10 %.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
import pinocchio as pin
from scipy.signal import lfilter

try:  # the compiled core of numpy.interp (no argument checks: a third of its cost on six values)
    from numpy._core.multiarray import interp as _interp
except ImportError:  # pragma: no cover - other numpy layouts
    _interp = np.interp
_max, _all = np.maximum.reduce, np.logical_and.reduce  # ndarray.max, .all without their Python wrappers

from flexpath.conventions import DEG_TO_RAD, N_JOINTS
from flexpath.robot.model import RobotModel
from flexpath.robot.params import RobotParams, without_payload
from flexpath.robot.stability import check_dynamics, gear_spring, spring_deflection

#: Velocity scale of the smooth Coulomb friction model, rad/s (the least; see :func:`friction_eps`).
FRICTION_EPS = 2e-3
#: Relative change of a stiffening gear's tangent stiffness (every joint's, against its own) below which
#: a window keeps the previous window's step rows and only re-aims the spring's affine offset (fast path).
TANGENT_TOL = 0.05
#: Window over which the fast path holds its linearisation of the rigid-body terms, s
#: (rounded to whole command cycles).
LINEARISE_S = 0.024


def friction_eps(params: RobotParams, servo_rate_hz: float | None = None) -> np.ndarray:
    """Velocity scale ``ε_j`` of each joint's smooth Coulomb friction ``F_c tanh(θ̇/ε)``, rad/s.

    The friction is evaluated at the start of each servo tick and held over
    it; near zero speed its slope ``F_c/ε`` acts as a damper on the motor
    inertia ``B``, which a held (explicit) value integrates without chatter
    only if ``dt F_c / (ε B) ≤ 1``.  So ``ε_j = max(FRICTION_EPS, dt F_c,j / B_j)``
    (``dt`` the servo tick): the friction law resolved at the servo rate.
    """
    f_s = float(servo_rate_hz or params.section("controller")["servo_rate_hz"])
    Fc, B = params.arr("joints", "coulomb_friction"), params.arr("joints", "motor_inertia")
    if "static_friction" in params.section("joints"):  # Stribeck: the slope at rest is F_s / ε
        Fc = np.maximum(Fc, params.arr("joints", "static_friction"))
    return _held_eps(Fc, B, f_s)


def hysteresis_eps(params: RobotParams, link_inertia, servo_rate_hz: float | None = None) -> np.ndarray | None:
    """Velocity scale ``ε_h,j`` of each gear's hysteresis ``H tanh(δ̇/ε_h)``, rad/s (None without it).

    The same rule as :func:`friction_eps` on the gear's own coordinate: the
    hysteresis torque is held over a servo tick and acts on the deflection rate
    ``δ̇ = θ̇ − q̇``, whose inertia is that of motor and link in series,
    ``m = B M_jj / (B + M_jj)`` (``M_jj`` the link inertia at the mastering
    pose, :attr:`~flexpath.robot.stability.DynamicsReport.link_inertia`); near
    ``δ̇ = 0`` its slope ``H/ε_h`` is a damper there, integrated without chatter
    if ``dt H / (ε_h m) ≤ 1``: ``ε_h = max(FRICTION_EPS, dt H / m)``.  (Checked on
    the ``kr6``, joint by joint, the law linearised at ``δ̇ = 0``: the held damper on
    the gear's own mode has a spectral radius of 0.40–0.95 per tick, the sampled
    servo loop with it keeps its 0.988; both turn unstable at ``ε_h / 2``.  ``M_jj``
    varies with the pose: where it is smaller, the margin is less than that 2×.)
    """
    if "gear_hysteresis_torque" not in params.section("joints"):
        return None
    f_s = float(servo_rate_hz or params.section("controller")["servo_rate_hz"])
    B, M = params.arr("joints", "motor_inertia"), np.asarray(link_inertia, float)
    return _held_eps(params.arr("joints", "gear_hysteresis_torque"), B * M / (B + M), f_s)


def _held_eps(force: np.ndarray, inertia: np.ndarray, f_s: float) -> np.ndarray:
    """``max(FRICTION_EPS, F / (m f_s))``: the velocity scale of a smooth ``F tanh(v/ε)`` held over a tick on ``m``."""
    return np.maximum(FRICTION_EPS, force / (inertia * f_s))


def gear_torque(params: RobotParams, dlt: np.ndarray) -> np.ndarray:
    """Gear spring torque ``τ_s(δ)`` at the deflection ``δ = θ − q``, N·m.

    ``K δ`` for a linear gear; the stiffening law of
    :func:`~flexpath.robot.stability.gear_spring` with ``joints.stiffness_ratio``.
    """
    law = gear_spring(params)
    if law is None:
        return params.arr("joints", "gear_stiffness") * dlt
    K_lo, K_hi, d_c = law
    return K_hi * dlt - (K_hi - K_lo) * d_c * np.tanh(dlt / d_c)


def gear_deflection(params: RobotParams, tau: np.ndarray) -> np.ndarray:
    """The deflection ``δ`` at which the gear carries ``τ``: the inverse of :func:`gear_torque`, rad."""
    law = gear_spring(params)
    if law is None:
        return tau / params.arr("joints", "gear_stiffness")
    return spring_deflection(law, tau)


def stribeck_table(params: RobotParams, eps: np.ndarray, *,
                   with_tanh: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Lookup table of the friction shape for the fast path, or None without ``joints.static_friction``.

    The tick loop holds ``a = θ̇/ε + O_j`` (joint ``j``'s offset ``O_j = j · 10⁷``)
    and looks the shape ``φ(a) = F(θ̇) / F̂`` up with one :func:`numpy.interp`
    (one call for the six joints instead of six ufuncs; ``F̂ = max(F_c, F_s)``):
    dense (spacing ≤ 0.004 in ``θ̇/ε``) over ``|θ̇| ≤ max(40 ε, 5 v_s)``, where the
    Stribeck term has fallen below ``e⁻²⁵``, flat (``±F_c/F̂``) beyond.  Returns
    ``(xp, fp, offsets)``, shared — not to be modified: the table of a friction
    law and ``ε`` is built once per process (~10 ms, a tenth of a run; the arrays
    stay writeable, as ``interp`` would copy read-only ones on every call).
    ``with_tanh``: followed by :func:`_tanh_table` (the gear hysteresis's slots; also
    built once).
    """
    if "static_friction" not in params.section("joints"):
        return None
    vs = params.arr("joints", "stribeck_velocity")
    key = b"".join(np.ascontiguousarray(a, float).tobytes() for a in (
        params.arr("joints", "coulomb_friction"), params.arr("joints", "static_friction"), vs, eps))
    if with_tanh:
        table = _STRIBECK_TABLES.get(key + b"tanh")
        if table is None:
            (xs, fs, off), (xt, ft) = stribeck_table(params, eps), _tanh_table()
            table = np.concatenate([xs, xt]), np.concatenate([fs, ft]), np.concatenate([off, np.full(6, 6e7)])
            _STRIBECK_TABLES[key + b"tanh"] = table
        return table
    table = _STRIBECK_TABLES.get(key)
    if table is None:
        xs, fs = [], []
        for j in range(N_JOINTS):
            A = max(40.0, 5.0 * vs[j] / eps[j])
            a = np.linspace(-A, A, int(np.ceil(2 * A / 0.004)) | 1)
            a = np.concatenate([[-4e6], a, [4e6]])
            xs.append(a + j * 1e7)
            fs.append(stribeck_shape(params, eps, a * eps[j], j))
        table = np.concatenate(xs), np.concatenate(fs), np.arange(N_JOINTS) * 1e7
        if len(_STRIBECK_TABLES) >= 16:
            _STRIBECK_TABLES.clear()
        _STRIBECK_TABLES[key] = table
    return table


_STRIBECK_TABLES: dict[bytes, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


def _tanh_table() -> tuple[np.ndarray, np.ndarray]:
    """``tanh`` tabulated at the offset ``6 · 10⁷`` of the Stribeck look-up, for the gear hysteresis's slots.

    With Stribeck friction the fast path looks friction and hysteresis up in one
    :func:`numpy.interp` (:func:`stribeck_table`'s table followed by this one; the
    six hysteresis slots share it): spacing 0.01 over ``|a| ≤ 20`` (linear
    interpolation error ≤ 10⁻⁵ of ``H``), ``±1`` beyond (``tanh 20 = 1 − 10⁻¹⁷``).
    Built once per process; shared.
    """
    if not _TANH_TABLE:
        a = np.concatenate([[-4e6], np.linspace(-20.0, 20.0, 4001), [4e6]])
        _TANH_TABLE.extend([a + 6e7, np.tanh(a)])
    return _TANH_TABLE[0], _TANH_TABLE[1]


_TANH_TABLE: list[np.ndarray] = []


def stribeck_shape(params: RobotParams, eps: np.ndarray, v: np.ndarray, j: int | None = None) -> np.ndarray:
    """``F(θ̇) / F̂``: the friction law ``F = (F_c + (F_s − F_c) e^(−(θ̇/v_s)²)) tanh(θ̇/ε)`` over ``F̂ = max(F_c, F_s)``.

    ``j`` None: ``v`` holds the six joints; else ``v`` is joint ``j``'s velocities.
    """
    sl = slice(None) if j is None else j
    Fc = params.arr("joints", "coulomb_friction")[sl]
    Fs = params.arr("joints", "static_friction")[sl]
    vs = params.arr("joints", "stribeck_velocity")[sl]
    top = np.maximum(np.maximum(Fc, Fs), 1e-300)
    return (Fc + (Fs - Fc) * np.exp(-(v / vs) ** 2)) * np.tanh(v / eps[sl]) / top


def _switch(table: dict, key: str) -> np.ndarray | None:
    """An optional per-joint switch of the robot file: its values, or None if absent or all zero (off)."""
    value = table.get(key)
    if value is None:
        return None
    value = np.asarray(value, float)
    return value if np.any(value) else None


def wrist_coupling(params: RobotParams) -> tuple[np.ndarray, np.ndarray] | None:
    """``(C, Ĉ)``: the true robot's and the controller's wrist coupling ``q = C θ`` (6 × 6), or None when off.

    ``joints.wrist_coupling = [c45, c46, c56]`` is KUKA's ``$COUP_COMP[4,5]``, ``[4,6]``,
    ``[5,6]`` in joint units: ``C`` is the unit lower-triangular matrix with ``C[5,4] = c45``,
    ``C[6,4] = c46``, ``C[6,5] = c56`` (axes numbered A1..A6).  That is what the controller
    knows (``Ĉ``); the true robot's is ``c (1 + e)`` with ``e = joints.wrist_coupling_error``
    (one number or three; 0 when absent).  None without the key or with every ``c`` zero.
    """
    j = params.section("joints")
    c = _switch(j, "wrist_coupling")
    if c is None:
        return None
    err = np.broadcast_to(np.asarray(j.get("wrist_coupling_error", 0.0), float), (3,))
    return _coupling_matrix(c * (1.0 + err)), _coupling_matrix(c)


def _coupling_matrix(c: np.ndarray) -> np.ndarray:
    """The unit lower-triangular ``C`` of ``q = C θ`` from ``[c45, c46, c56]`` (0-based rows/columns 3..5)."""
    C = np.eye(N_JOINTS)
    C[4, 3], C[5, 3], C[5, 4] = c
    return C


def wrist_map(T: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``x @ Tᵀ`` for a unit lower-triangular wrist map ``T`` (``C``, ``Ĉ``, ``G``, ``Ĝ``) on the last axis of ``x``.

    Element by element in a fixed order (``y5 = x5 + T54 x4``, ``y6 = x6 + T64 x4 + T65 x5``),
    so that a cycle's ticks and a run's give the same bits whatever their shape.
    """
    y = np.array(x, dtype=float)
    y[..., 4] += T[4, 3] * y[..., 3]
    y[..., 5] += T[5, 3] * x[..., 3] + T[5, 4] * x[..., 4]
    return y


def motor_angles(params: RobotParams, q: np.ndarray) -> np.ndarray:
    """The controller's motor angles (joint units) for the joint angles ``q`` (…, 6): ``θ = Ĝ q``, ``Ĝ = Ĉ⁻¹``.

    ``q`` itself without a wrist coupling (the same array).
    """
    cp = wrist_coupling(params)
    return q if cp is None else wrist_map(np.linalg.inv(cp[1]), np.asarray(q, float))


def reported_angles(params: RobotParams, theta_m: np.ndarray) -> np.ndarray:
    """The joint angles the controller reports for the (measured) motor angles ``θ_m`` (…, 6): ``q̂ = Ĉ θ_m``."""
    cp = wrist_coupling(params)
    return theta_m if cp is None else wrist_map(cp[1], np.asarray(theta_m, float))


def link_angles(params: RobotParams, theta: np.ndarray) -> np.ndarray:
    """The true robot's link angles of rigid gears at the motor angles ``θ`` (…, 6): ``q = C θ``."""
    cp = wrist_coupling(params)
    return theta if cp is None else wrist_map(cp[0], np.asarray(theta, float))


class SimulationError(RuntimeError):
    """The simulation diverged or was given commands it cannot run."""


@dataclass(frozen=True)
class SimResult:
    """Signals of one simulated run at the command cycle.

    Attributes
    ----------
    q_motor : (N, 6) ndarray
        Measured motor angles (joint units, quantised, with encoder offset), rad,
        sampled at ``t_k`` — what the robot reports (with a wrist coupling the
        controller's ``Ĉ θ_m``).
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
    """Link angles ``q`` at rest for motor angles ``θ``: K (θ − q) = g_net(q).

    With a wrist coupling (:func:`wrist_coupling`, true ``C``, ``G = C⁻¹``): the gears carry
    ``τ_s(θ − G q) = Cᵀ g_net(q)`` (the link sees ``Gᵀ τ_s``), ``q = C (θ − δ)``.
    """
    K = params.arr("joints", "gear_stiffness")
    cp = wrist_coupling(params)
    if cp is not None:
        C = cp[0]
        q = C @ theta
        for _ in range(8):
            q = C @ (theta - gear_deflection(params, C.T @ net_gravity(model, params, q)))
        return q
    q = theta.copy()
    if gear_spring(params) is not None:
        for _ in range(8):
            q_new = theta - gear_deflection(params, net_gravity(model, params, q))
            if np.array_equal(q_new, q):  # a fixed point: the remaining iterations would return it
                break
            q = q_new
        return q
    for _ in range(8):
        q = theta - net_gravity(model, params, q) / K
    return q


def mastering_offset(model: RobotModel, params: RobotParams) -> np.ndarray:
    """Encoder zero offset from mastering under load: ``δ_M = −K⁻¹ g_net(q_M)``, rad (per motor, joint units).

    With a wrist coupling: ``Ĝ q_M − G q_M − δ_M``, ``δ_M = τ_s⁻¹(Cᵀ g_net(q_M))`` — the
    encoders read ``θ_m = Ĝ q_M`` there, so the controller reports ``Ĉ θ_m = q_M`` (a
    coupling error is zeroed at the mastering pose).

    The load is the robot's own weight and its known payload: a payload the
    nominal model does not know (``payload_kg``) was mounted after mastering,
    so its sag shows at the mastering pose too, as on a real robot.
    """
    q_m = params.arr("kinematics", "mastering_deg") * DEG_TO_RAD
    mastered = without_payload(params)
    if mastered is not params:
        model, params = RobotModel.from_params(mastered), mastered
    cp = wrist_coupling(params)
    if cp is not None:  # the zero makes the controller's Ĉ θ_m read q_M there: θ_m = Ĝ q_M, θ = G q_M + δ_M
        C, C_hat = cp
        d_m = gear_deflection(params, C.T @ net_gravity(model, params, q_m))
        return np.linalg.solve(C_hat, q_m) - np.linalg.solve(C, q_m) - d_m
    if gear_spring(params) is not None:
        return -gear_deflection(params, net_gravity(model, params, q_m))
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
        Override the controller table / the derived step (step-convergence test).
    fine_rate_hz : float, optional
        Also keep the arm angles at this rate (for the external device).
    linearise : bool
        True (default): the fast path (rigid-body terms linearised per window,
        one matrix–vector product per tick); False: one nonlinear ABA per
        integration step (the reference the tests compare with).
    dynamics : DynamicsReport, optional
        The robot's :func:`~flexpath.robot.stability.check_dynamics` report, if
        already made (it is made here otherwise).

    Raises
    ------
    DynamicsError
        The robot is not physical or its servo loop is unstable (the report's first problem).

    Attributes
    ----------
    q, theta, dq, dtheta : (6,) ndarray
        Arm-side (link) and motor-side angles and velocities now, rad, rad/s
        (views of the state; copy them to keep them).
    tau : (6,) ndarray
        Motor torque commanded in the last servo tick, N·m (after the limit).
    tau_max : (6,) ndarray
        Motor torque limits, N·m (``[joints] torque_limit``).
    dynamics : DynamicsReport
        Modes, step and servo-loop check of this robot.
    interpolation : str
        The fine interpolation, ``controller.interpolation`` (:meth:`_references`).
    coupling : bool
        Whether the wrist motors are coupled (``joints.wrist_coupling``; :func:`wrist_coupling`).
    cmd_prev, cmd_prev2, cmd_prev3 : (6,) ndarray
        The commands q_c(k−1), q_c(k−2), q_c(k−3) before the next cycle k (the start
        pose after :meth:`reset`); the look-ahead interpolation plays q_c(k−2) → q_c(k−1).
    """

    #: layout of the state vector z (see the module docstring)
    #: θ, q, θ̇, q̇ 0:24 | ∫e_v 24:30 | n_prev 30:36 | n 36:42 | tanh(θ̇/ε) 42:48 | τ/τ_max 48:54 (output only)
    #: [| v_f 54:60]; with gear hysteresis its tanh((θ̇ − q̇)/ε_h) takes 48:54 and the slots after it move by 6
    _X, _I, _NP, _N, _F, _T = slice(0, 24), slice(24, 30), slice(30, 36), slice(36, 42), slice(42, 48), slice(48, 54)

    def __init__(self, params: RobotParams, model: RobotModel, cycle_s: float, *,
                 rng: np.random.Generator, substeps: int | None = None,
                 servo_rate_hz: float | None = None, fine_rate_hz: float | None = None,
                 linearise: bool = True, dynamics=None):
        ctl = params.section("controller")
        self.params, self.model, self.rng = params, model, rng
        self.f_s = float(servo_rate_hz or ctl["servo_rate_hz"])
        self.ticks = int(round(cycle_s * self.f_s))
        if self.ticks < 1 or abs(self.ticks / self.f_s - cycle_s) > 1e-9:
            raise SimulationError(
                f"cycle {cycle_s * 1e3:g} ms is not a whole number of servo ticks at {self.f_s:g} Hz")
        if dynamics is None or abs(dynamics.servo_rate_hz - self.f_s) > 1e-9:
            chk = params if servo_rate_hz is None else params.updated({"controller": {"servo_rate_hz": self.f_s}})
            dynamics = check_dynamics(chk, model)
        dynamics.raise_if_invalid()
        self.dynamics = dynamics
        self.cycle_s = cycle_s
        self.nsub = int(substeps or dynamics.substeps)
        self.linearise = bool(linearise)
        self.dt = 1.0 / self.f_s
        self.h = self.dt / self.nsub
        #: the fine interpolation ("linear", "cubic" or "cubic_lookahead"; :meth:`_references`)
        self.interpolation = str(ctl["interpolation"])
        self.cubic = self.interpolation == "cubic"
        self.lookahead = self.interpolation == "cubic_lookahead"
        self.K = K = params.arr("joints", "gear_stiffness")
        self.D = D = params.arr("joints", "gear_damping")
        self.B = B = params.arr("joints", "motor_inertia")
        self.Fc = params.arr("joints", "coulomb_friction")
        self.Fv = Fv = params.arr("joints", "viscous_friction")
        self.eps = friction_eps(params, self.f_s)
        self.inv_eps = 1.0 / self.eps
        # --- optional physics (absent keys: off, the default; module docstring) ---
        self.spring = gear_spring(params)  # stiffening gear: (K_lo, K_hi, δ_c) or None
        self.kff = _switch(ctl, "velocity_feedforward")
        self.kaf = _switch(ctl, "acceleration_feedforward")  # k_af: torque pre-control, or None
        self.H = _switch(params.section("joints"), "gear_hysteresis_torque")  # gear hysteresis, or None
        # wrist coupling: the true q = C θ (gears' link-side angles G q, G = C⁻¹), the controller's Ĉ, Ĝ
        cp = wrist_coupling(params)
        self.coupling = cp is not None
        if cp is not None:
            self._Cw, self._Cw_hat = cp
            self._Gw, self._Gw_hat = np.linalg.inv(cp[0]), np.linalg.inv(cp[1])
        f_vf = float(ctl.get("velocity_filter_hz", 0.0))
        self.delay = int(ctl.get("measurement_delay_ticks", 0))
        # filtered velocity measurement / a tick of delay: one more state, v_f (z[54:60]); gear hysteresis:
        # its held tanh((θ̇ − q̇)/ε_h) next to the friction's (z[48:54], one nonlinearity call for both: τ/τ_max
        # and v_f move by 6) and its torque u_h on the step (b[31:37]); acceleration feedforward: its torque
        # τ_ff rides on the disturbance input (the plant sees both alike) and, as an input of its own
        # (x[19:25]), on τ/τ_max
        self._vf = f_vf > 0 or self.delay > 0
        self._hs = 48  # the hysteresis slot, with H
        self._ts = 54 if self.H is not None else 48  # τ/τ_max
        self._vs = self._ts + 6  # v_f, with the filter or the delay
        self.nz = self._vs + (6 if self._vf else 0)
        self.nb = 37 if self.H is not None else 31
        self._nl = 12 if self.H is not None else 6  # the slots 42:42+nl through the nonlinearity
        self.nx = 25 if self.kaf is not None else 19  # the tick's inputs x
        self.a_vf = float(np.exp(-2 * np.pi * f_vf / self.f_s)) if f_vf > 0 else 0.0
        # with gear hysteresis: one look-up for friction and hysteresis
        self._strib = stribeck_table(params, self.eps, with_tanh=self.H is not None)
        self._Fhat = self.Fc if self._strib is None else np.maximum(self.Fc, params.arr("joints", "static_friction"))
        self.tau_max = params.arr("joints", "torque_limit")
        self.Kp = params.arr("controller", "position_gain")
        self.wi = params.arr("controller", "velocity_integral")
        # velocity-loop gain tuned for motor + link inertia at the mastering pose
        self.J_tune = B + np.asarray(dynamics.link_inertia)
        self.Bwv = self.J_tune * params.arr("controller", "velocity_bandwidth")
        # τ_ff = k_af J_tune r̈ef,  r̈ef_j = (ṙef_j − ṙef_(j−T)) f_s / T,  ṙef_j = (ref_j − ref_(j−1)) f_s
        self._c_af = None if self.kaf is None else self.kaf * self.J_tune * (self.f_s ** 2 / self.ticks)
        if self.H is not None:
            self.inv_eps_h = 1.0 / hysteresis_eps(params, dynamics.link_inertia, self.f_s)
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
        self._frac = (np.arange(1, self.ticks + 1) / self.ticks)[:, None]
        # --- implicit trapezoidal step on the gear spring-damper (module docstring) ---
        h = self.h
        self._C = Ch = D / 2 + h * K / 4
        self._P = P = 1.0 / (B + h * Fv / 2 + h * Ch)
        self._G = G = Ch * (1.0 - P * h * Ch)
        self._arm_model = pin.Model(model.model)
        self._arm_model.armature = np.asarray(model.model.armature, float) + h * G
        self._arm_data = self._arm_model.createData()
        self._lin_cycles = max(1, int(round(LINEARISE_S / cycle_s)))
        self._build_constant_rows()
        self._half_window = 0.5 * self._lin_cycles * cycle_s
        if self.spring is not None:
            self._build_spring_rows()
        self._linearise_buffers()
        self._z = [self._buf[0, 0:self.nz]]  # the state now: row 0 of the tick buffer (a view)
        self.tick = 0

    # --- state views ------------------------------------------------------
    @property
    def theta(self) -> np.ndarray:
        return self._z[0][0:6]

    @property
    def q(self) -> np.ndarray:
        return self._z[0][6:12]

    @property
    def dtheta(self) -> np.ndarray:
        return self._z[0][12:18]

    @property
    def dq(self) -> np.ndarray:
        return self._z[0][18:24]

    @property
    def tau(self) -> np.ndarray:
        return self._z[0][self._ts:self._ts + 6] * self.tau_max

    @property
    def integ(self) -> np.ndarray:
        """Velocity-loop integrator state ``∫e_v dt`` (view)."""
        return self._z[0][24:30]

    @property
    def meas_prev(self) -> np.ndarray:
        """Encoder reading of the previous servo tick, rad (a copy)."""
        return self._z[0][30:36] * self.res

    # --- linear pieces of one step ----------------------------------------
    def _build_constant_rows(self) -> None:
        """The parts of the step and tick maps that never change (module docstring).

        Step quantities are rows over ``b = [θ, q, θ̇, q̇, u, 1]`` (31; with gear
        hysteresis ``[…, 1, u_h]``, 37); the step map is ``S = S_c + W_c · ã`` with
        ``ã`` the 6 × 31 (37) rows of the (linearised) link acceleration.
        """
        nb = self.nb
        E = []
        for c0 in (0, 6, 12, 18, 24) + ((31,) if self.H is not None else ()):  # θ, q, θ̇, q̇, u (, u_h)
            E.append(np.zeros((6, nb)))
            E[-1][:, c0:c0 + 6] = np.eye(6)
        self._E, self._E_h = E[0:5], (E[5] if self.H is not None else None)
        tau_rows, S_c, W_c = self._step_rows(self.K, self._C, self._P, self._G)
        # S_c (nb rows), the link-torque rows (6) and W_c in one buffer: the stiffening gear's window rows
        # and the wrist coupling's entries are one scatter each
        n_s = (nb + 6) * nb
        flat = self._rows_flat = np.zeros(n_s + nb * 6)
        buf, W_c_buf = flat[0:n_s].reshape(nb + 6, nb), flat[n_s:].reshape(nb, 6)
        buf[0:nb], buf[nb:nb + 6], W_c_buf[:] = S_c, tau_rows, W_c
        self._rows_buf, self._S_c, self._tau_rows, self._W_c = buf, buf[0:nb], buf[nb:nb + 6], W_c_buf
        self._armature0 = np.asarray(self.model.model.armature, float)
        if self.coupling:
            self._build_coupling()
        # controller: e_v = K_p ref + c_n n + c_np n_prev [+ c_vf v_f] ; τ = g_e e_v + B ω_v ω_i ∫e_v
        dt, f_s, Kp, wi, Bwv, res, tmax = self.dt, self.f_s, self.Kp, self.wi, self.Bwv, self.res, self.tau_max
        nz, a = self.nz, self.a_vf
        T, V = slice(self._ts, self._ts + 6), slice(self._vs, self._vs + 6)  # τ/τ_max, v_f
        if not self._vf:
            c_n, c_np, c_vf = -(Kp + f_s) * res, f_s * res, None
        elif self.delay:  # the loops act on the previous tick's reading and filtered velocity
            c_n, c_np, c_vf = np.zeros(N_JOINTS), -Kp * res, -np.ones(N_JOINTS)
        else:  # filtered velocity of this tick: v_f' = a v_f + (1 − a) f_s res (n − n_prev)
            c_n, c_np, c_vf = -Kp * res - (1 - a) * f_s * res, (1 - a) * f_s * res, -a * np.ones(N_JOINTS)
        self._c_n, self._c_np, self._c_vf = c_n, c_np, c_vf
        g_e = Bwv * (1 + wi * dt)
        c_i, cn, cnp, c_r = Bwv * wi, g_e * c_n, g_e * c_np, g_e * Kp
        self._c_r = c_r
        # fixed rows of the tick matrix over z: ∫e_v', n_prev' = n, τ/τ_max [, v_f']
        Mb = np.zeros((nz, nz))
        Mb[24:30, 24:30] = np.eye(6)
        Mb[24:30, 36:42] = np.diag(dt * c_n)
        Mb[24:30, 30:36] = np.diag(dt * c_np)
        Mb[30:36, 36:42] = np.eye(6)
        Mb[T, 24:30] = np.diag(c_i / tmax)
        Mb[T, 36:42] = np.diag(cn / tmax)
        Mb[T, 30:36] = np.diag(cnp / tmax)
        if c_vf is not None:
            Mb[24:30, V] = np.diag(dt * c_vf)
            Mb[T, V] = np.diag(g_e * c_vf / tmax)
            Mb[V, V] = a * np.eye(6)
            Mb[V, 36:42] = np.diag((1 - a) * f_s * res)
            Mb[V, 30:36] = np.diag(-(1 - a) * f_s * res)
        # one column-major array [M_b | 0 | W^T] (nz × (nz + nx)) over the tick buffer's row [z (nz) | x (nx)]:
        # the tick matrix (the τ/τ_max slot is no input) and the per-tick input map W (nx × nz, a view);
        # the rows that follow the plant are written per window
        nx = self.nx
        big = np.zeros((nz, nz + nx), order="F")
        big[:, 0:T.start] = Mb[:, 0:T.start]
        big[:, T.stop:nz] = Mb[:, T.stop:nz]
        self._big, self._W = big, big[:, nz:nz + nx].T
        # R': b = [x, u, 1 (, u_h)] → [z | the inputs ref, τ_d, 1], with u = τ + τ_d − F̂ φ(θ̇) and τ
        # over z (ref enters u through g_e K_p, τ_d with 1), u_h = H φ_h; the encoder constant bypasses the plant
        Rp = np.zeros((nb, nz + 13))
        Rp[0:24, 0:24] = np.eye(24)
        Rp[24:30, 24:30] = np.diag(c_i)
        Rp[24:30, 36:42] = np.diag(cn)
        Rp[24:30, 30:36] = np.diag(cnp)
        Rp[24:30, 42:48] = np.diag(-self._Fhat)
        if c_vf is not None:
            Rp[24:30, V] = np.diag(g_e * c_vf)
        Rp[24:30, nz:nz + 6] = np.diag(c_r)
        Rp[24:30, nz + 6:nz + 12] = np.eye(6)
        Rp[30, nz + 12] = 1.0
        if self.H is not None:
            Rp[31:37, self._hs:self._hs + 6] = np.diag(self.H)
        self._Rp = Rp
        # rows of z that follow the plant (0:24, 36:48 [, 48:54]): x' (24), n' = x'_θ / res, tanh-argument
        # = x'_θ̇ / ε [, hysteresis argument (x'_θ̇ − x'_q̇) / ε_h]
        self._inv_res_c, self._inv_eps_c = self.inv_res[:, None], self.inv_eps[:, None]
        if self.H is not None:
            self._inv_eps_h_c = self.inv_eps_h[:, None]
        # the response of z to u over one tick (τ_d's input columns; zero on the controller rows)
        self._LTu = big[:, nz + 6:nz + 12]
        # per-tick inputs x = [ref (6), τ_d (6), 1, next encoder constant (6) (, τ_ff (6))] → z: U = x W
        W = self._W
        W[0:6, 24:30] = np.diag(dt * Kp)
        W[0:6, T] = np.diag(c_r / tmax)
        W[13:19, 36:42] = np.eye(6)
        if self.kaf is not None:  # τ_ff: its share of τ/τ_max (on the plant it rides on τ_d's columns)
            W[19:25, T] = np.diag(1.0 / tmax)
        self._ones = np.ones((self.ticks, 1))
        # tick buffer of one cycle: row j = [z at tick j | inputs of tick j]; the views the loop uses (the last:
        # the slots through the nonlinearity, friction [and gear hysteresis])
        t, nl = self.ticks, self._nl
        buf = self._buf = np.zeros((t + 1, nz + nx))
        self._rows = [(buf[j], buf[j + 1, 0:nz], buf[j + 1, 36:42], buf[j + 1, 42:42 + nl]) for j in range(t)]
        # and per cycle: the inputs, τ/τ_max of the ticks, the state now and after the cycle
        self._cycle_views = buf[0:t, nz:nz + nx], buf[1:, self._ts:self._ts + 6], buf[0, 0:nz], buf[t, 0:nz]

    def _step_rows(self, K, Ch, P, G, c=None):
        """Link-torque rows and step map ``S_c``, ``W_c`` for the gear spring ``τ_s ≈ K Δ + c``.

        ``K`` the (tangent) stiffness, ``Ch``, ``P``, ``G`` the step constants made
        from it (module docstring), ``c`` the affine offset of a linearised
        nonlinear spring (None: a linear gear); it rides on the constant column 30.
        The gear hysteresis torque ``u_h`` (columns 31:37) is internal to the gear
        like ``c``: on the motor with −1, on the link with +1.
        """
        B, Fv, h, nb = self.B, self.Fv, self.h, self.nb
        E_th, E_q, E_dth, E_dq, E_u = self._E
        col = lambda v: np.asarray(v, float)[:, None]  # noqa: E731 - diagonal scaling of rows
        dlt, ddlt = E_th - E_q, E_dth - E_dq
        # θ̂ = P((B − hF_v/2) θ̇ + h(u [− u_h] − KΔ − c − ĈΔ̇))
        drive = E_u if self._E_h is None else E_u - self._E_h
        th_hat = col(P * (B - h * Fv / 2)) * E_dth + col(P * h) * (drive - col(K) * dlt - col(Ch) * ddlt)
        if c is not None:
            th_hat[:, 30] -= P * h * c
        # τ_link without the balancer: KΔ + c [+ u_h] + ĈΔ̇ + Ĉθ̂ − G q̇
        tau_rows = col(K) * dlt + col(Ch) * ddlt + col(Ch) * th_hat - col(G) * E_dq
        if c is not None:
            tau_rows[:, 30] += c
        if self._E_h is not None:
            tau_rows += self._E_h
        phc = col(P * h * Ch)
        # θ' = θ + h/2 (θ̇ + θ̇'), θ̇' = θ̂ + PhĈ q̇', q̇' = q̇ + h ã, q' = q + h/2 (q̇ + q̇')
        S_c = np.zeros((nb, nb))
        S_c[0:6] = E_th + 0.5 * h * (E_dth + th_hat + phc * E_dq)
        S_c[6:12] = E_q + h * E_dq
        S_c[12:18] = th_hat + phc * E_dq
        S_c[18:24] = E_dq
        S_c[24:nb, 24:nb] = np.eye(nb - 24)
        W_c = np.zeros((nb, 6))
        W_c[0:6] = np.diag(0.5 * h * h * phc[:, 0])
        W_c[6:12] = 0.5 * h * h * np.eye(6)
        W_c[12:18] = np.diag(h * phc[:, 0])
        W_c[18:24] = h * np.eye(6)
        return tau_rows, S_c, W_c

    def _build_spring_rows(self) -> None:
        """Tables and buffers of the stiffening gear's per-window rows (:meth:`_window_rows`).

        The entries of the step map that depend on the tangent ``K`` and offset
        ``c`` — rows ``θ'`` (S_c 0:6) and ``θ̇'`` (S_c 12:18) and the link-torque
        rows, each on ``[θ, q, θ̇, q̇, u, 1]`` of its joint; the diagonals of ``W_c``;
        the armature ``hG``; the coefficients of ``c`` in column 30 (and of the gear
        hysteresis torque ``u_h``, columns 31:37, the same per unit) — are, per
        joint, linear combinations of nine features ``F = [1, K, c] ⊗ [1, P̃, P̃Ĉ]``
        (``P̃ = Ph = 1/((B + hF_v/2)/h + Ĉ)``, ``Ĉ = D/2 + hK/4``, so
        ``Ĉ P̃Ĉ = (D/2) P̃Ĉ + (h/4) P̃ĈK``).  Their coefficients, the formulas of
        :meth:`_step_rows`, are tabulated here: a window is one product ``A F``
        (24 × 6 entries from 9 × 6 features), one scatter and the armature.
        """
        h, d, e = self.h, self.D / 2, self.h / 4
        Bh = (self.B - h * self.Fv / 2) / h
        # features, rows of F: 1, K, c, P̃, P̃K, P̃c, Q = P̃Ĉ, QK, Qc
        _1, _K, _c, _P, _PK, _Pc, _Q, _QK, _Qc = range(9)
        S0, TH, TR = 0, 6, 12  # rows of θ', θ̇', τ_link: + kind 0..5 of [θ, q, θ̇, q̇, u, 1]
        WT, WV, ARM, C_S0, C_TH, C_TR = range(18, 24)
        table = {
            # θ̂ = P̃ [−K, K, (B − hF_v/2)/h − Ĉ, Ĉ, 1, −c];  θ̇' = θ̂ + Q q̇'  (q̇' = q̇ + hã: W_c)
            TH + 0: {_PK: -1.0}, TH + 1: {_PK: 1.0}, TH + 2: {_P: Bh, _Q: -1.0}, TH + 3: {_Q: 2.0},
            TH + 4: {_P: 1.0}, TH + 5: {_Pc: -1.0},
            # θ' = θ + h/2 (θ̇ + θ̂ + Q q̇')
            S0 + 0: {_1: 1.0, _PK: -h / 2}, S0 + 1: {_PK: h / 2},
            S0 + 2: {_1: h / 2, _P: h / 2 * Bh, _Q: -h / 2}, S0 + 3: {_Q: h}, S0 + 4: {_P: h / 2},
            S0 + 5: {_Pc: -h / 2},
            # τ_link = KΔ + c + ĈΔ̇ + Ĉθ̂ − G q̇,  G = Ĉ − Ĉ Q
            TR + 0: {_K: 1.0, _QK: -1.0}, TR + 1: {_K: -1.0, _QK: 1.0},
            TR + 2: {_1: d, _K: e, _Q: Bh - d, _QK: -e},
            TR + 3: {_1: -2 * d, _K: -2 * e, _Q: 2 * d, _QK: 2 * e},
            TR + 4: {_Q: 1.0}, TR + 5: {_c: 1.0, _Qc: -1.0},
            # W_c: θ' and θ̇' on ã; the armature hG
            WT: {_Q: h * h / 2}, WV: {_Q: h},
            ARM: {_1: self._armature0 + h * d, _K: h * e, _Q: -h * d, _QK: -h * e},
            # column 30 per unit c (the offset re-aimed with the held tangent)
            C_S0: {_P: -h / 2}, C_TH: {_P: -1.0}, C_TR: {_1: 1.0, _Q: -1.0},
        }
        A = np.zeros((24, N_JOINTS, 9, N_JOINTS))  # (entry, joint) over (feature, joint)
        jj = np.arange(N_JOINTS)
        for entry, terms in table.items():
            for feature, coef in terms.items():
                A[entry, jj, feature, jj] = coef
        self._A = A.reshape(24 * N_JOINTS, 9 * N_JOINTS)
        self._F = np.zeros((9, N_JOINTS))
        self._F[_1] = 1.0
        self._V = np.zeros((24, N_JOINTS))
        self._ch_coef, self._a_h = (d, e), (self.B + h * self.Fv / 2) / h
        # their entries in the one buffer of S_c, the link-torque rows and W_c (_build_constant_rows)
        nb = self.nb
        n_s = (nb + 6) * nb
        j, kind = np.arange(N_JOINTS), np.arange(6)[:, None]
        col = np.where(kind < 5, 6 * kind + j, 30)  # (kind, joint) → column of b
        at = [(r0 + j) * nb + col for r0 in (0, 12, nb)] + [n_s + (r0 + j) * 6 + j for r0 in (0, 12)]
        self._scatter = np.concatenate([np.broadcast_to(a, (6, 6)) for a in at[:3]] + [np.stack(at[3:])])
        self._c_rows = np.concatenate([j, j + 12, j + nb])
        self._c_flat = self._c_rows * nb + 30  # the same entries of the flat buffer
        # gear hysteresis: its torque u_h_j (column 31 + j) enters the rows θ', θ̇', τ_link as c does, per unit
        self._h_scatter = None if self.H is None else np.concatenate([(r0 + j) * nb + 31 + j for r0 in (0, 12, nb)])
        self._c_coef, self._c_tmp = self._V[C_S0:C_TR + 1], np.empty((3, N_JOINTS))
        # [Δ, Δ*, Δ*/δ_c] from the state's first 24 entries: Δ = θ − q, Δ* = Δ + (θ̇ − q̇) T_w/2
        I, hw = np.eye(N_JOINTS), self._half_window
        K_lo, K_hi, d_c = self.spring
        Gq = self._Gw if self.coupling else I  # Δ = θ − G q with a wrist coupling
        self._dlt_rows = np.block([[I, -Gq, 0 * I, 0 * I], [I, -Gq, hw * I, -hw * Gq]])
        self._dlt_rows = np.vstack([self._dlt_rows, self._dlt_rows[6:12] / d_c[:, None]])
        self._dd = np.empty(18)
        self._law = (K_lo, K_hi - K_lo, K_hi, (K_hi - K_lo) * d_c)
        self._k_held = None

    def _window_rows(self, K, c) -> None:
        """:meth:`_step_rows` for a window's tangent stiffness ``K`` and offset ``c``, in place.

        The entries that depend on them, from the features ``F`` and the table
        ``A`` of :meth:`_build_spring_rows`, scattered into the structurally
        non-zero entries of ``S_c``, the link-torque rows and ``W_c``; also the
        armature ``hG`` and the held tangent.
        """
        F, (d, e) = self._F, self._ch_coef
        F[1], F[2] = K, c
        Ch = d + e * K  # Ĉ
        np.reciprocal(self._a_h + Ch, out=F[3])  # P̃ = P h
        np.multiply(F[0:3], F[3], out=F[3:6])
        np.multiply(F[3:6], Ch, out=F[6:9])
        V = self._V
        np.dot(self._A, F.reshape(-1), out=V.reshape(-1))
        self._rows_flat[self._scatter] = V[0:20]
        if self._h_scatter is not None:
            self._rows_flat[self._h_scatter] = self._c_coef.ravel()
        if self.coupling:  # the rows in link angles and the armature Gᵀ hG G follow
            self._couple_rows()
            self._set_coupled_armature(V[20] - self._armature0)
        else:
            self._arm_model.armature = V[20]
        self._k_held = K.copy()
        self._k_tol = TANGENT_TOL * K
        self._k_gap = self.spring[1] - K  # K_hi − k, for the windows that keep it

    def _build_coupling(self) -> None:
        """Tables of the wrist coupling's step rows, armature and solve; the rows and armature of the linear gear.

        ``G = C⁻¹`` is unit lower-triangular like ``C``: the identity but for its wrist entries
        ``G[4,3], G[5,3], G[5,4]`` (0-based), so each coupled quantity differs from the per-gear one in a
        few entries only (:meth:`_couple_rows`, :meth:`_set_coupled_armature`, :meth:`_coupled_solve`).
        """
        G, nb = self._Gw, self.nb
        n_s = (nb + 6) * nb  # the start of W_c in the rows' flat buffer (_build_constant_rows)
        src, dst, g = [], [], []
        for i, j in ((4, 3), (5, 3), (5, 4)):
            # gear i's entries in the columns p_i, ṗ_i of its θ', θ̇' and gear torque rows, times G[i, j],
            # on q_j, q̇_j
            for r in (i, 12 + i, nb + i):
                for c0 in (6, 18):
                    src.append(r * nb + c0 + i)
                    dst.append(r * nb + c0 + j)
                    g.append(G[i, j])
            for r in (i, 12 + i):  # and in its θ', θ̇' rows of W_c on ã_i
                src.append(n_s + 6 * r + i)
                dst.append(n_s + 6 * r + j)
                g.append(G[i, j])
        self._cpl_src, self._cpl_dst, self._cpl_g = np.array(src), np.array(dst), np.array(g)
        self._GwT = np.ascontiguousarray(G.T)
        # the armature Σ_k hG_k g_kᵀ g_k (g_k the rows of G): diagonal hG · G², off-diagonal hG · O on the
        # wrist block, O_k the wrist part of g_kᵀ g_k with its diagonal zeroed
        self._G2 = G * G
        O = G[:, 3:6, None] * G[:, None, 3:6]
        O[:, [0, 1, 2], [0, 1, 2]] = 0.0
        self._G_off = O.reshape(N_JOINTS, 9)
        self._arm_off_flat = np.empty(9)
        self._arm_off = self._arm_off_flat.reshape(3, 3)  # A_o on the wrist block (a view)
        if self.H is not None:  # the hysteresis argument (θ̇' − G q̇')/ε_h: one product over [θ̇', q̇']
            self._hys_rows = self.inv_eps_h[:, None] * np.hstack([np.eye(N_JOINTS), -G])
        self._couple_rows()
        self._set_coupled_armature(self.h * self._G)

    def _couple_rows(self) -> None:
        """The step rows in link angles with a wrist coupling, in place, from those in the gears' link-side angles.

        :meth:`_step_rows` (and the spring's window rows) are per gear, on
        ``b_p = [θ, p, θ̇, ṗ, u, 1 (, u_h)]`` with ``p = G q``.  On ``b``: the motor
        rows' (θ', θ̇') ``p`` and ``ṗ`` columns times ``G`` (the link rows q', q̇' stay
        ``q + h q̇ (+ h²/2 ã)``), their ``ã`` columns (``W_c``) times ``G``, the gear torque
        rows' ``p``, ``ṗ`` columns times ``G`` (the link torque is ``Gᵀ`` of them,
        :meth:`_linearise`).  Those columns are diagonal per gear and ``G`` the identity
        but for ``G[4,3], G[5,3], G[5,4]``: gear ``i``'s entry stays and, times ``G[i, j]``,
        fills column ``j`` of its row (24 entries, tabulated in :meth:`_build_coupling`; none
        that the spring's window rows write).
        """
        f = self._rows_flat
        f[self._cpl_dst] = f[self._cpl_src] * self._cpl_g

    def _set_coupled_armature(self, hG) -> None:
        """The armature ``Gᵀ diag(hG) G``: its diagonal on the ABA model, the off-diagonal rest kept (``_arm_off``).

        ``Gᵀ diag(hG) G = Σ_k hG_k g_kᵀ g_k`` (``g_k`` the rows of ``G``): the diagonal
        ``hG · G²``; off the diagonal it is non-zero on the wrist block only (``_arm_off``, 3 × 3).
        """
        self._arm_model.armature = self._armature0 + np.dot(hG, self._G2)
        np.dot(hG, self._G_off, out=self._arm_off_flat)

    def _coupled_solve(self, Minv: np.ndarray, acc: np.ndarray) -> None:
        """``ã ← N ã`` in place, ``N = (I + (M + A_d)⁻¹ A_o)⁻¹``: ``(M + A_d + A_o)⁻¹ = N (M + A_d)⁻¹``.

        ``A_o`` the armature's off-diagonal, ``Minv = (M + A_d)⁻¹``.  ``A_o`` lives on the wrist
        block ``w`` (A4..A6): ``I + Minv A_o = I + Y E`` with ``Y = Minv[:, w] A_o[w, w]`` (6 × 3)
        and ``E`` the rows ``w`` of ``I``, so (Woodbury) ``N = I − Y (I + Y_w)⁻¹ E``, ``Y_w = Y[w]``:
        ``N ã = ã − Y (I + Y_w)⁻¹ ã_w``, one 3 × 3 inverse (:func:`_inv_unit3`) for the 6 × 6 one.
        ``ã`` (6,) or (6, m).
        """
        Y = np.dot(Minv[:, 3:6], self._arm_off)
        acc -= np.dot(Y, np.dot(_inv_unit3(Y[3:6]), acc[3:6]))

    def _spring_consts(self, K):
        """Step constants ``Ĉ = D/2 + hK/4``, ``P``, ``G`` for the (tangent) stiffness ``K``."""
        h = self.h
        Ch = self.D / 2 + h * K / 4
        P = 1.0 / (self.B + h * self.Fv / 2 + h * Ch)
        return Ch, P, Ch * (1.0 - P * h * Ch)

    def _tangent(self, dlt):
        """Tangent stiffness ``k`` and offset ``c`` of the stiffening gear at the deflection ``dlt``."""
        K_lo, K_hi, d_c = self.spring
        t = np.tanh(dlt / d_c)
        k = K_lo + (K_hi - K_lo) * t * t
        return k, K_hi * dlt - (K_hi - K_lo) * d_c * t - k * dlt

    def _linearise_buffers(self) -> None:
        """Buffers of :meth:`_linearise` and the views of them, of the state and of the tick matrix it uses.

        Made once (a window is ~50 small operations: views and temporaries made per
        call are a good part of their cost).  The step map ``Tₖ`` (nb × nb) is affine over
        ``b = [x (24) | u, 1 (, u_h)]``, whose inputs are held over the tick: its rows 24: stay
        ``[0 | I]``, so the squarings write only its state rows (two buffers, in turn).  The
        tick matrix's plant rows ``Y = Tₖ[0:24] R'`` are ``[Tₖ[0:24, 0:24] | 0] + Tₖ[0:24, 24:] R'[24:]``
        (``R'[0:24] = [I | 0]``, and ``R'[24:]`` is zero on the first 24 columns; the same
        sums as the full product, whose other terms are exact zeros).
        """
        nb, m, nl, z, big = self.nb, self.nz + 13, self._nl, self._buf[0, 0:self.nz], self._big
        n, sq = self.nsub, 0
        while n > 1 and n % 2 == 0:
            n, sq = n // 2, sq + 1
        Tk = [np.eye(nb), np.eye(nb)]
        last = Tk[sq % 2]  # the buffer that holds the result of the squarings
        acc, T, Y = np.empty((6, nb)), np.empty((6, nb)), np.empty((24, m))
        v = self._lin = SimpleNamespace(
            z24=z[0:24], theta=z[0:6], q=z[6:12], dq=z[18:24], ddq=self._arm_data.ddq,  # (Pinocchio's, a view)
            T=T, T_q=T[1, 6:12], T_1=T[:, 30], acc=acc, acc_q=acc[:, 6:12], acc_v=acc[:, 18:24], acc_1=acc[:, 30],
            S_c24=self._S_c[0:24], W_c24=self._W_c[0:24], Rp_in=self._Rp[24:nb].copy(),
            tau_rows=self._tau_rows,
            Tk=Tk, Tk_rows=[t[0:24] for t in Tk], last_x=last[0:24, 0:24], last_u=last[0:24, 24:nb],
            Y=Y, Y_x=Y[:, 0:24], Y_th=Y[0:6], Y_dth=Y[12:18], Y_dq=Y[18:24],
            big_x=big[0:24, 0:m], big_n=big[36:42, 0:m], big_f=big[42:48, 0:m], big_h=big[48:54, 0:m],
            big_off=big[42:42 + nl, m - 1])
        if self.spring is not None:  # [Δ, Δ*, Δ*/δ_c → tanh] and the tangent
            v.dlt, v.d_s, v.t, v.k = self._dd[0:6], self._dd[6:12], self._dd[12:18], np.empty(6)
        if self.H is not None and self.coupling:  # the rows [θ̇', q̇'] of the hysteresis argument
            v.Y_dv = Y[12:24]

    def _linearise(self) -> None:
        """Affine step map about the state predicted for the middle of the next window; the tick matrix.

        The buffers and views it uses, and how the tick map is composed: :meth:`_linearise_buffers`.
        """
        v = self._lin
        q, dq = v.q, v.dq  # q̇* = q̇ (views of the state, which this does not change)
        pm, pd = self.model.model, self.model.data
        q_s = q + dq * self._half_window
        g = pin.computeGeneralizedGravity(pm, pd, q_s)[1]
        dg = pin.computeGeneralizedGravityDerivatives(pm, pd, q_s)[1]
        if self.spring is not None:
            # stiffening gear: tangent stiffness and offset at the deflection predicted for the window's
            # middle (the law of _tangent): c* = τ_s(Δ*) − k Δ* = (K_hi − k) Δ* − (K_hi − K_lo) δ_c t,
            # t = tanh(Δ*/δ_c)
            np.dot(self._dlt_rows, v.z24, out=self._dd)
            dlt, d_s, t = v.dlt, v.d_s, v.t  # Δ, Δ* = Δ + Δ̇ T_w/2 and Δ*/δ_c (then t = tanh(Δ*/δ_c))
            K_lo, dK, K_hi, dKd_c = self._law
            np.tanh(t, out=t)
            k = np.multiply(t, t, out=v.k)
            k *= dK
            k += K_lo  # K_lo + (K_hi − K_lo) t²
            k_held = self._k_held
            if k_held is not None and _all(np.abs(k - k_held) <= self._k_tol, None):
                # tangent within TANGENT_TOL of the held one: keep it, re-aim the offset at Δ*
                k = k_held
                c = self._k_gap * d_s - dKd_c * t  # K_hi − k held with the tangent
                self._rows_flat[self._c_flat] = np.multiply(self._c_coef, c, out=self._c_tmp).ravel()
            else:  # (with a wrist coupling _window_rows also maps the rows and the armature)
                c = (K_hi - k) * d_s - dKd_c * t
                self._window_rows(k, c)
            tau_s = k * dlt + c
            if self.coupling:  # the link sees Gᵀ τ_s
                tau_s = self._GwT @ tau_s
        elif self.coupling:
            tau_s = self._GwT @ (self.K * (v.theta - self._Gw @ q))
        else:
            tau_s = self.K * (v.theta - q)
        tau_s[1] += self.beta * g
        dadq, dadv, Minv = pin.computeABADerivatives(self._arm_model, self._arm_data, q_s, dq, tau_s)
        ddq = v.ddq
        # ã = ã* + ∂ã/∂q (q − q*) + ∂ã/∂q̇ (q̇ − q̇*) + (M + hG)⁻¹ (τ_link − τ*),  τ_b = β (g_2* + ∇g_2 (q − q*))
        T = v.T
        if self.coupling:  # the link torque rows: Gᵀ of the gear torque rows (_couple_rows)
            np.dot(self._GwT, v.tau_rows, out=T)
        else:
            np.copyto(T, v.tau_rows)
        v.T_q += self.beta * dg
        T[1, 30] += self.beta * (g - dg @ q_s)
        v.T_1 -= tau_s
        acc = np.dot(Minv, T, out=v.acc)
        v.acc_q += dadq
        v.acc_v += dadv
        v.acc_1 += ddq - dadq @ q_s - dadv @ dq
        if self.coupling:  # the armature's off-diagonal Gᵀ hG G: (M + A)⁻¹ = N (M + A_d)⁻¹ on all of ã's rows,
            self._coupled_solve(Minv, acc)  # ã*, its derivatives (to O(A_o)) and (M + A_d)⁻¹
        # the step map's state rows, then the tick's by repeated squaring (rows 24: of the buffers: [0 | I])
        Tk, rows = v.Tk, v.Tk_rows
        np.dot(v.W_c24, acc, out=rows[0])
        rows[0] += v.S_c24
        i, n = 0, self.nsub
        while n > 1 and n % 2 == 0:
            np.dot(rows[i], Tk[i], out=rows[1 - i])
            i, n = 1 - i, n // 2
        Y = v.Y
        if n > 1:  # not a power of two
            Tn = np.linalg.matrix_power(Tk[i], n)
            np.dot(Tn[0:24, 24:], v.Rp_in, out=Y)
            v.Y_x[...] = Tn[0:24, 0:24]
        else:
            np.dot(v.last_u, v.Rp_in, out=Y)
            v.Y_x[...] = v.last_x
        # plant rows 0:24 of z over [z | ref, τ_d, 1]; n' = x'_θ / res, tanh-arg. = x'_θ̇ / ε: scaled copies
        # (and the hysteresis argument, a difference of two)
        v.big_x[...] = Y
        np.multiply(v.Y_th, self._inv_res_c, out=v.big_n)
        np.multiply(v.Y_dth, self._inv_eps_c, out=v.big_f)
        if self.H is not None and self.coupling:  # gear hysteresis argument δ̇'/ε_h = (x'_θ̇ − G x'_q̇) / ε_h
            np.matmul(self._hys_rows, v.Y_dv, out=v.big_h)
        elif self.H is not None:  # δ̇'/ε_h = (x'_θ̇ − x'_q̇) / ε_h
            arg = np.subtract(v.Y_dth, v.Y_dq, out=v.big_h)
            arg *= self._inv_eps_h_c
        if self._strib is not None:  # the joints' offsets into the friction [and hysteresis] table
            v.big_off += self._strib[2]
        self._since_lin = 0

    # --- cycle ----------------------------------------------------------------
    def reset(self, q_start: np.ndarray, *, cycles: int | None = None) -> None:
        """Rest at ``q_start`` (measured), link deflected by gravity, integrators loaded.

        ``cycles``: the number of :meth:`step` calls to come, if known — the
        scatter of all of them is then drawn at once (the same numbers as
        cycle by cycle).
        """
        q_start = np.asarray(q_start, dtype=float)
        z = self._z[0]
        z[:] = 0.0
        # the controller's motor angles of the measured start (Ĝ q_start with a wrist coupling)
        theta = (q_start if not self.coupling else wrist_map(self._Gw_hat, q_start)) - self.offset
        q = static_equilibrium(self.model, self.params, theta)
        z[0:6], z[6:12] = theta, q
        dlt = theta - q if not self.coupling else theta - self._Gw @ q
        tau_s0 = self.K * dlt if self.spring is None else gear_torque(self.params, dlt)
        z[24:30] = tau_s0 / (self.Bwv * self.wi)
        z[self._ts:self._ts + 6] = tau_s0 / self.tau_max
        z[30:36] = np.round((theta + self.offset) * self.inv_res)
        # the commands q_c(k−1), q_c(k−2), q_c(k−3) before the first: at rest at the start pose
        self.cmd_prev = q_start.copy()
        self.cmd_prev2 = q_start.copy()
        self.cmd_prev3 = q_start.copy()
        self._ref_hist = np.tile(q_start, (self.ticks + 1, 1))  # the last T + 1 fine references (τ_ff): at rest
        self._e_last = np.zeros(N_JOINTS)
        if self.spring is not None:  # the first window builds its step rows
            self._k_held = None
        self.tick = 0
        self.fine = []
        self.saturated[:] = 0
        self._since_lin = self._lin_cycles
        self._block = cycles is not None
        self._dist, self._cenc = self._draw(1 + (int(cycles) if self._block else 0))
        self._k = 0
        # encoder reading and friction argument at t_0
        z[36:42] = np.rint(theta * self.inv_res + self._cenc[0])
        z[42:48] = z[12:18] * self.inv_eps
        np.tanh(z[42:48], out=z[42:48])
        if self._strib is not None:
            z[42:48] = stribeck_shape(self.params, self.eps, z[12:18])
        # (the gear hysteresis slot z[48:54], with it: tanh(0) = 0 at rest)

    def _draw(self, m: int) -> tuple[np.ndarray, np.ndarray]:
        """Scatter of the next ``m`` cycles: disturbance torque and encoder constants, (m·ticks, 6) each.

        Per cycle, white noise ``w`` (2, ticks, 6): a first-order low-pass of
        ``w_0`` in matrix form, ``e_j = a^(j+1) e_(-1) + Σ_{i≤j} a^(j−i) sqrt(1 − a²) w_0,i``,
        ``τ_d = σ e``; encoder ``n = rint((θ + δ)/res + c)``, ``c = δ/res + σ_n w_1``.
        """
        w = self.rng.standard_normal((m, 2, self.ticks, N_JOINTS))
        Lw = np.matmul(self._dist_L, w[:, 0])
        # the cycles' last ticks ℓ_c = a^ticks ℓ_(c−1) + Lw_c[−1] by lfilter (the same multiply and add per
        # step as a loop), then every tick from the previous cycle's last: e_c = a^(j+1) ℓ_(c−1) + Lw_c
        a_t = self._dist_pow[-1, 0]
        ends = lfilter([1.0], [1.0, -a_t], Lw[:, -1], axis=0, zi=(a_t * self._e_last)[None])[0]
        e = self._dist_pow * np.concatenate([self._e_last[None], ends[:-1]])[:, None, :] + Lw
        self._e_last = ends[-1]
        dist = (e * self._dist_sigma).reshape(-1, N_JOINTS)
        cenc = (self.offset * self.inv_res + w[:, 1] * self.enc_counts).reshape(-1, N_JOINTS)
        return dist, cenc

    def read(self) -> np.ndarray:
        """Encoder reading at the start of the current cycle, rad (a copy): the joint angles the controller reports.

        With a wrist coupling ``Ĉ θ_m`` (the motors' readings mapped to the joints).
        """
        if self.coupling:
            return wrist_map(self._Cw_hat, self._z[0][36:42] * self.res)
        return self._z[0][36:42] * self.res

    def _references(self, q_c: np.ndarray, p: np.ndarray | None = None, p2: np.ndarray | None = None,
                    p3: np.ndarray | None = None, s: np.ndarray | None = None) -> np.ndarray:
        """Fine interpolation of the ticks of a cycle (or, with broadcast arrays, of many cycles at once).

        Parameters
        ----------
        q_c : ndarray
            The command of this cycle ``k``, q_c(k), rad.
        p, p2, p3 : ndarray, optional
            q_c(k−1), q_c(k−2), q_c(k−3) (default: the commands kept from the
            previous cycles, :attr:`cmd_prev`, :attr:`cmd_prev2`, :attr:`cmd_prev3`).
        s : ndarray, optional
            The ticks' fraction of the cycle, ``s = (j + 1)/T`` for tick ``j`` (default),
            so that ``s = 1`` is the value reached at ``t_{k+1}``.

        Returns
        -------
        ndarray
            The reference at the ticks (broadcast of the arguments), rad.

        Notes
        -----
        With the Hermite basis ``h00 = 2s³ − 3s² + 1``, ``h10 = s³ − 2s² + s``,
        ``h01 = −2s³ + 3s²``, ``h11 = s³ − s²`` and tangents per cycle::

            linear:           q_ref = q_c(k−1) + s (q_c(k) − q_c(k−1))
            cubic:            q_ref = h00 q_c(k−1) + h10 m0 + h01 q_c(k) + h11 m1,
                              m0 = q_c(k−1) − q_c(k−2),  m1 = q_c(k) − q_c(k−1)        (backward differences)
            cubic_lookahead:  q_ref = h00 q_c(k−2) + h10 m0 + h01 q_c(k−1) + h11 m1,
                              m0 = (q_c(k−1) − q_c(k−3)) / 2,  m1 = (q_c(k) − q_c(k−2)) / 2   (central)

        The look-ahead servo holds q_c(k) back as the tangent of the segment
        ``q_c(k−2) → q_c(k−1)`` it plays over ``[t_k, t_{k+1})`` (Catmull-Rom): the
        tangent at a knot is the same in the segments before and after it, so the
        reference is C¹, and it reaches each command one cycle later than the linear
        one.  After :meth:`reset` the commands before the first are the start pose
        (at rest): cycle 0 plays ``q_start → q_start`` with the end tangent
        ``(q_c(0) − q_start)/2`` (zero when the run starts at its first command, as
        :func:`simulate` does), cycle 1 ``q_start → q_c(0)``.
        """
        p = self.cmd_prev if p is None else p
        p2 = self.cmd_prev2 if p2 is None else p2
        s = self._frac if s is None else s
        if self.lookahead:  # q_c(k−2) → q_c(k−1), central-difference tangents
            p3 = self.cmd_prev3 if p3 is None else p3
            return _hermite(s, p2, 0.5 * (p - p3), p, 0.5 * (q_c - p2))
        if not self.cubic:
            return p + s * (q_c - p)
        # cubic Hermite from q_c(k-1) to q_c(k), backward-difference tangents
        return _hermite(s, p, p - p2, q_c, q_c - p)

    def _feedforward(self, refs: np.ndarray, q_c: np.ndarray, p=None, p2=None, p3=None, s=None) -> np.ndarray:
        """The servo's reference with its velocity feedforward: ``ref + (k_ff / K_p) ṙef``.

        ``v_ref = K_p (ref − θ_m) + k_ff ṙef``, ``ṙef = (ref(s) − ref(s − 1/ticks)) f_s`` the
        interpolated reference's speed over the tick — folded into the reference input
        (``p, p2, p3, s`` as in :meth:`_references`).
        """
        if self.kff is None:
            return refs
        s = self._frac if s is None else s
        prev = self._references(q_c, p, p2, p3, s - 1.0 / self.ticks)
        return refs + (self.kff * self.f_s / self.Kp) * (refs - prev)

    def _torque_feedforward(self, refs: np.ndarray) -> np.ndarray | None:
        """The servo's acceleration (torque) feedforward of the ticks of ``refs`` (n, 6), N·m; None when off.

        ``τ_ff = k_af J_tune r̈ef`` with ``r̈ef`` the fine-interpolated reference's
        acceleration averaged over the last command cycle (``T`` ticks), the change of
        its speed ``ṙef`` (backward differences, as the velocity feedforward's) over it::

            r̈ef_j = (ṙef_j − ṙef_(j−T)) f_s / T,   ṙef_j = (ref_j − ref_(j−1)) f_s

        (the mean of the servo-rate second difference over the cycle: on a linear fine
        interpolation that is one spike of T times the mean at each cycle's first tick,
        1.8 kN·m on the KR6's A2 on ``reference``, which a drive would not command).
        The last ``T + 1`` references are kept across cycles.
        """
        if self.kaf is None:
            return None
        t = self.ticks
        r = np.concatenate([self._ref_hist, refs])
        self._ref_hist = r[-(t + 1):].copy()
        v = r[1:] - r[:-1]  # ṙef / f_s of the kept ticks and of refs
        if self.coupling:  # each motor's pre-control on its own reference θ_ref = Ĝ q_ref
            return self._c_af * wrist_map(self._Gw_hat, v[t:] - v[:-t])
        return self._c_af * (v[t:] - v[:-t])

    def _history(self, q_command: np.ndarray) -> tuple[np.ndarray, ...]:
        """The arguments of :meth:`_references` for every cycle of ``q_command`` (N, 6) from now, broadcast.

        ``(q_c(k), q_c(k−1), q_c(k−2), q_c(k−3))`` as (N, 1, 6) each (the commands
        before the first from :attr:`cmd_prev`, …) and the ticks' ``s`` as (1, T, 1):
        ``self._references(*self._history(q))`` is the fine reference of the run, (N, T, 6).
        """
        prev = np.vstack([self.cmd_prev[None], q_command[:-1]])
        prev2 = np.vstack([self.cmd_prev2[None], prev[:-1]])
        prev3 = np.vstack([self.cmd_prev3[None], prev2[:-1]])
        return q_command[:, None, :], prev[:, None, :], prev2[:, None, :], prev3[:, None, :], self._frac[None]

    def run(self, q_command: np.ndarray, *, progress=None) -> np.ndarray:
        """All cycles of ``q_command`` (N, 6) at once, after ``reset(q_command[0], cycles=N)``.

        The same run as N calls of :meth:`step` (bit for bit), with the per-cycle
        bookkeeping done once for the whole run.  Returns the state ``z`` (N, 54)
        at every ``t_k`` (before cycle k; layout in the class docstring).
        """
        q_command = np.asarray(q_command, dtype=float)
        N, t = q_command.shape[0], self.ticks
        if not self._block or self._k + (N + 1) * t > self._dist.shape[0]:
            raise SimulationError("run() needs reset(q_start, cycles=N) with N ≥ the number of commands")
        hist = self._history(q_command)
        refs = self._references(*hist)
        tff = self._torque_feedforward(refs.reshape(N * t, N_JOINTS))
        refs = self._feedforward(refs, *hist)
        if self.coupling:  # the servo loops act on the motors: θ_ref = Ĝ q_ref
            refs = wrist_map(self._Gw_hat, refs)
        X = self._inputs(refs.reshape(N * t, N_JOINTS), self._k, tff) if self.linearise else None
        Z = np.empty((N, self.nz))
        report_every = max(1, N // 50)
        for k in range(N):
            Z[k] = self._z[0]
            if X is None:
                self._step_exact(refs[k], None if tff is None else tff[k * t:(k + 1) * t])
            else:
                self._step_fast(refs[k], X[k * t:(k + 1) * t])
            self._k += t
            self.tick += t
            if progress is not None and (k % report_every == 0 or k == N - 1):
                progress(k + 1, N)
        # the last three commands, for the next run or step: q_c(N−1), q_c(N−2), q_c(N−3)
        self.cmd_prev, self.cmd_prev2, self.cmd_prev3 = (h[-1, 0].copy() for h in hist[0:3])
        bad = ~np.isfinite(Z[:, 0:24]).all(axis=1)
        x = self._z[0][0:24]
        if bad.any() or not math.isfinite(x @ x):
            k = int(np.argmax(bad)) if bad.any() else N
            raise SimulationError(
                f"simulation produced non-finite states at t = {k * self.cycle_s:.3f} s; "
                "check the robot with 'flexpath robot check'")
        return Z

    def step(self, q_c: np.ndarray) -> None:
        """Run the servo ticks of one cycle towards the command ``q_c`` (6,), rad."""
        ref = self._references(q_c)
        tff = self._torque_feedforward(ref)
        ref = self._feedforward(ref, q_c)
        if self.coupling:
            ref = wrist_map(self._Gw_hat, ref)
        if not self._block:  # cycle by cycle: draw the next cycle's scatter now
            t = self.ticks
            d, c = self._draw(1)
            self._dist = np.concatenate([self._dist[-t:], d])
            self._cenc = np.concatenate([self._cenc[-t:], c])
            self._k = 0
        elif self._k + 2 * self.ticks > self._dist.shape[0]:
            raise SimulationError(f"more steps than the {self._dist.shape[0] // self.ticks - 1} cycles given "
                                  "to reset()")
        if self.linearise:
            self._step_fast(ref, tff=tff)
        else:
            self._step_exact(ref, tff)
        self._k += self.ticks
        self.tick += self.ticks
        self.cmd_prev3 = self.cmd_prev2
        self.cmd_prev2 = self.cmd_prev
        self.cmd_prev = np.array(q_c, dtype=float)
        x = self._z[0][0:24]
        if not math.isfinite(x @ x):
            raise SimulationError(
                f"simulation produced non-finite states at t = {self.tick * self.dt:.3f} s; "
                "check the robot with 'flexpath robot check'")

    def _inputs(self, ref: np.ndarray, k: int, tff: np.ndarray | None = None) -> np.ndarray:
        """Per-tick inputs ``[ref, τ_d (+ τ_ff), 1, next encoder constant (, τ_ff)]`` of the ticks from ``k``, (n, nx).

        The torque feedforward ``τ_ff`` acts on the plant as the disturbance does
        (both enter ``u``), and on the ``τ/τ_max`` slot through its own columns.
        """
        n = ref.shape[0]
        ones = self._ones if n == self.ticks else np.ones((n, 1))
        if tff is None:
            return np.concatenate([ref, self._dist[k:k + n], ones, self._cenc[k + 1:k + n + 1]], axis=1)
        return np.concatenate([ref, self._dist[k:k + n] + tff, ones, self._cenc[k + 1:k + n + 1], tff], axis=1)

    def _step_fast(self, ref: np.ndarray, x: np.ndarray | None = None, tff: np.ndarray | None = None) -> None:
        if self._since_lin >= self._lin_cycles:
            self._linearise()
        self._since_lin += 1
        rows, (x_in, tau, z_first, z_last) = self._rows, self._cycle_views
        # row j of the buffer: [z_j | x_j]; z_(j+1) = [M_b 0 W^T] [z_j | x_j], then the encoder
        # quantisation and the friction nonlinearity
        x_in[...] = self._inputs(ref, self._k, tff) if x is None else x
        dot, rint, tanh = self._big.dot, np.rint, np.tanh
        if self._strib is not None:  # Stribeck friction: one table look-up for the six joints [and the hysteresis]
            interp, (xp, fp, _) = _interp, self._strib
            for src, dst, n, f in rows:
                dot(src, dst)  # out=dst, rint(n, out=n): positional (no keyword parsing)
                rint(n, n)
                f[...] = interp(f, xp, fp)  # [...]: a third of the cost of [:]
            tanh = self._strib_shape
        else:
            for src, dst, n, f in rows:
                dot(src, dst)
                rint(n, n)
                tanh(f, f)
        # torque limit: |τ/τ_max| > 1 in some tick → redo from the first such tick, limiting each tick
        r = np.abs(tau)
        if _max(r, None) > 1.0:
            lim = _max(r, 1) > 1.0
            for src, dst, n, f in rows[int(np.argmax(lim)):]:
                dot(src, dst)
                self._limit(src, dst)
                rint(n, out=n)
                tanh(f, out=f)
        if self.fine_every:
            for j in range(-self.tick % self.fine_every, self.ticks, self.fine_every):
                self.fine.append(self._buf[j, 6:12].copy())
        z_first[...] = z_last

    def _strib_shape(self, f: np.ndarray, out: np.ndarray) -> None:
        """The friction nonlinearity of the fast path with Stribeck friction (``tanh`` otherwise)."""
        out[...] = _interp(f, self._strib[0], self._strib[1])

    def _limit(self, za: np.ndarray, zb: np.ndarray) -> None:
        """Torque limit with anti-windup on the tick just computed (``za`` before, ``zb`` after)."""
        r = zb[self._ts:self._ts + 6]
        sat = np.abs(r) > 1.0
        if not sat.any():
            return
        self.saturated += sat
        clipped = np.clip(r, -1.0, 1.0)
        zb[0:self.nz] += self._LTu @ ((clipped - r) * self.tau_max)
        zb[24:30][sat] = za[24:30][sat]  # anti-windup: undo the integrator step
        r[:] = clipped

    def _step_exact(self, ref: np.ndarray, tff: np.ndarray | None = None) -> None:
        """Reference path: the same controller and step, one nonlinear ABA per integration step."""
        z = self._z[0]
        theta, q, dtheta, dq = z[0:6], z[6:12], z[12:18], z[18:24]
        integ, n_prev, n = z[24:30], z[30:36], z[36:42]
        vf = z[self._vs:self._vs + 6] if self._vf else None
        K, Ch, P, G, B, Fv, h = self.K, self._C, self._P, self._G, self.B, self.Fv, self.h
        c = 0.0
        Gw = self._Gw if self.coupling else None
        if Gw is not None and self.spring is None:
            self._set_coupled_armature(h * G)
        pm, pd = self.model.model, self.model.data
        am, ad = self._arm_model, self._arm_data
        k = self._k
        for j in range(self.ticks):
            if self.fine_every and (self.tick + j) % self.fine_every == 0:
                self.fine.append(q.copy())
            # e_v = K_p (q_ref − θ_m) − θ̇_m ;  τ = clip(B ω_v (e_v + ω_i ∫e_v) [+ τ_ff], ±τ_max)
            e_v = self.Kp * ref[j] + self._c_n * n + self._c_np * n_prev
            if vf is not None:  # filtered velocity [of the previous tick]; then this tick's filter step
                e_v += self._c_vf * vf
                vf *= self.a_vf
                vf += ((1.0 - self.a_vf) * self.f_s * self.res) * (n - n_prev)
            integ += e_v * self.dt
            tau = self.Bwv * (e_v + self.wi * integ)
            if tff is not None:
                tau += tff[j]
            sat = np.abs(tau) > self.tau_max
            if sat.any():
                self.saturated += sat
                integ -= np.where(sat, e_v * self.dt, 0.0)
                tau = np.clip(tau, -self.tau_max, self.tau_max)
            z[self._ts:self._ts + 6] = tau / self.tau_max
            n_prev[:] = n
            if self._strib is None:
                u = tau + self._dist[k + j] - self.Fc * np.tanh(dtheta * self.inv_eps)
            else:
                u = tau + self._dist[k + j] - self._Fhat * stribeck_shape(self.params, self.eps, dtheta)
            # gear hysteresis, held like the friction: u_h = H tanh((θ̇ − q̇)/ε_h), −u_h on the motor, +u_h on the link
            # (with a wrist coupling the gear's link side is G q: δ = θ − G q)
            u_h = None if self.H is None else self.H * np.tanh(
                (dtheta - (dq if Gw is None else Gw @ dq)) * self.inv_eps_h)
            for _ in range(self.nsub):
                gq, gdq = (q, dq) if Gw is None else (Gw @ q, Gw @ dq)
                dlt, ddlt = theta - gq, dtheta - gdq
                if self.spring is not None:  # the spring linearised at this step's start: τ_s ≈ k Δ + c
                    K, c = self._tangent(dlt)
                    Ch, P, G = self._spring_consts(K)
                    if Gw is None:
                        am.armature = self._armature0 + h * G
                    else:
                        self._set_coupled_armature(h * G)
                cg = c if u_h is None else c + u_h  # the gear's torque besides K Δ and Ĉ Δ̇ (internal to it)
                th_hat = P * ((B - h * Fv / 2) * dtheta + h * (u - K * dlt - cg - Ch * ddlt))
                tau_l = K * dlt + cg + Ch * ddlt + Ch * th_hat - G * gdq
                if Gw is not None:  # the link sees Gᵀ τ_s
                    tau_l = Gw.T @ tau_l
                tau_l[1] += self.beta * pin.computeGeneralizedGravity(pm, pd, q)[1]
                acc = pin.aba(am, ad, q, dq, tau_l)
                if Gw is not None:  # (M + A_d + A_o) ã = …: ã = N ABA_d (exact)
                    self._coupled_solve(pin.computeMinverse(am, ad, q), acc)
                dq_new = dq + h * acc
                dth_new = th_hat + P * h * Ch * (dq_new if Gw is None else Gw @ dq_new)
                q += 0.5 * h * (dq + dq_new)
                theta += 0.5 * h * (dtheta + dth_new)
                dq[:] = dq_new
                dtheta[:] = dth_new
            n[:] = np.rint(theta * self.inv_res + self._cenc[k + j + 1])
        z[42:48] = np.tanh(dtheta * self.inv_eps) if self._strib is None else \
            stribeck_shape(self.params, self.eps, dtheta)
        if self.H is not None:
            z[48:54] = np.tanh((dtheta - (dq if Gw is None else Gw @ dq)) * self.inv_eps_h)


def _inv_unit3(y: np.ndarray) -> np.ndarray:
    """``(I + y)⁻¹`` of a 3 × 3 ``y``: the adjugate over the determinant, in Python floats.

    (``np.linalg.inv``'s call costs some ten times more at this size.)
    """
    (a, b, c), (d, e, f), (g, h, i) = y.tolist()
    a, e, i = a + 1.0, e + 1.0, i + 1.0
    A, B, C = e * i - f * h, f * g - d * i, d * h - e * g
    r = 1.0 / (a * A + b * B + c * C)
    return np.array([[A * r, (c * h - b * i) * r, (b * f - c * e) * r],
                     [B * r, (a * i - c * g) * r, (c * d - a * f) * r],
                     [C * r, (b * g - a * h) * r, (a * e - b * d) * r]])


def _hermite(s, x0, m0, x1, m1):
    """Cubic Hermite segment from ``x0`` (tangent ``m0``) to ``x1`` (``m1``) at ``s`` ∈ [0, 1], tangents per segment.

    ``x(s) = (2s³ − 3s² + 1) x0 + (s³ − 2s² + s) m0 + (−2s³ + 3s²) x1 + (s³ − s²) m1``
    """
    return ((2 * s**3 - 3 * s**2 + 1) * x0 + (s**3 - 2 * s**2 + s) * m0
            + (-2 * s**3 + 3 * s**2) * x1 + (s**3 - s**2) * m1)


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
    linearise: bool = True,
    dynamics=None,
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
    linearise : bool
        The fast path (default) or the nonlinear reference steps (see :class:`ElasticTwin`).
    dynamics : DynamicsReport, optional
        The robot's :func:`~flexpath.robot.stability.check_dynamics` report, if already made.

    Returns
    -------
    SimResult

    Notes
    -----
    Cost O(N · ticks) matrix–vector products of size 54 (fast path), plus one
    ABA linearisation per window; O(N · ticks · substeps) ABA calls with
    ``linearise=False`` (``benchmarks/simulator.py`` measures it).
    """
    q_command = np.asarray(q_command, dtype=float)
    if q_command.ndim != 2 or q_command.shape[1] != N_JOINTS or q_command.shape[0] < 2:
        raise SimulationError(f"q_command must be (N, 6) with N ≥ 2, got {q_command.shape}")
    if not np.all(np.isfinite(q_command)):
        raise SimulationError("q_command holds non-finite values")
    twin = ElasticTwin(params, model, cycle_s, rng=rng, substeps=substeps, servo_rate_hz=servo_rate_hz,
                       fine_rate_hz=fine_rate_hz, linearise=linearise, dynamics=dynamics)
    N = q_command.shape[0]
    twin.reset(q_command[0], cycles=N)
    Z = twin.run(q_command, progress=progress)
    # the state layout of ElasticTwin: θ 0:6, q 6:12, τ/τ_max from _ts, encoder counts 36:42
    out_qm = Z[:, 36:42] * twin.res
    if twin.coupling:  # what the controller reports: Ĉ θ_m
        out_qm = wrist_map(twin._Cw_hat, out_qm)
    out_qa = Z[:, 6:12].copy()
    out_th = Z[:, 0:6].copy()
    out_tau = Z[:, twin._ts:twin._ts + 6] * twin.tau_max
    t_fine = q_arm_fine = None
    if twin.fine_every:
        q_arm_fine = np.array(twin.fine)
        t_fine = np.arange(len(twin.fine)) * twin.fine_every * twin.dt
    return SimResult(out_qm, out_qa, out_th, out_tau, twin.saturated.copy(), t_fine, q_arm_fine)
