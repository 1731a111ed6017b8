"""The twin's optional physics (issue 25): on by default, each switchable, fast path = nonlinear steps.

The tests switch each on alone on ``kr6:physics=plain`` (the kr6 with all of them off)."""

from __future__ import annotations

import numpy as np
import pytest

from flexpath.conventions import CYCLE_S
from flexpath.paths import load_path
from flexpath.robot.model import RobotModel
from flexpath.robot.params import RobotSpecError, load_robot
from flexpath.robot.stability import check_dynamics, gear_spring
from flexpath.robot import derive
from flexpath.robot.params import KUKA_SWITCHES, OFF_SWITCHES, _builtin_data
from flexpath.twin.dynamics import (
    ElasticTwin,
    gear_deflection,
    gear_torque,
    hysteresis_eps,
    net_gravity,
    simulate,
    static_equilibrium,
    stribeck_shape,
    wrist_coupling,
)
from motions import stepped_q_motor

KNEE = [140.0, 180.0, 90.0, 15.0, 13.0, 8.0]
STIFF = {"joints": {"stiffness_ratio": 2.0, "stiffness_knee_torque": KNEE}}
STRIBECK = {"joints": {"static_friction": [27.0, 33.0, 21.0, 4.5, 3.75, 1.8], "stribeck_velocity": [0.02] * 6}}
SERVO = {"controller": {"velocity_feedforward": [0.5] * 6, "velocity_filter_hz": 250.0}}
HYST_TORQUE = [14.0, 18.0, 9.0, 1.5, 1.3, 0.8]
HYST = {"joints": {"gear_hysteresis_torque": HYST_TORQUE}}
ACCEL = {"controller": {"acceleration_feedforward": [0.5] * 6}}
LOOKAHEAD = {"controller": {"interpolation": "cubic_lookahead"}}
PLAIN = "kr6:physics=plain"
# off in kr6 (commented out in kr6.toml): the wrist motors' coupling, its error on the true robot, RV main axes
CW = [-0.0111, 0.0124, 0.0111]
COUPLING = {"joints": {"wrist_coupling": CW}}
COUPLING_ERR = {"joints": {"wrist_coupling": CW, "wrist_coupling_error": 0.02}}
RV = {"joints": {"stiffness_ratio": [2.79, 4.16, 6.58, 2.0, 2.0, 2.0],
                 "stiffness_knee_torque": [16.8, 21.6, 10.8, 15.0, 13.0, 8.0]}}
KEYS = ("stiffness_ratio", "stiffness_knee_torque", "static_friction", "stribeck_velocity",
        "velocity_feedforward", "velocity_filter_hz", "measurement_delay_ticks", "gear_hysteresis_torque",
        "acceleration_feedforward")


def _merge(*parts):
    out: dict = {}
    for part in parts:
        for sec, kv in part.items():
            out.setdefault(sec, {}).update(kv)
    return out


def _tcp_mm(model, a, b):
    return np.linalg.norm(model.fk_many(a) - model.fk_many(b), axis=1) * 1e3


def test_switches_are_on_in_the_builtin_kr6_and_physics_plain_takes_them_out():
    full = load_robot("kr6")
    all_on = _merge(STIFF, STRIBECK, SERVO, HYST, ACCEL, LOOKAHEAD, COUPLING)
    for sec, kv in all_on.items():  # the built-in kr6 is the plain one with every switch on
        for key, val in kv.items():
            assert full.data[sec][key] == val, (sec, key)
    p = load_robot(PLAIN)
    assert not any(k in p.section("joints") or k in p.section("controller") for k in [*KEYS, "wrist_coupling"])
    assert p.data["controller"]["interpolation"] == "linear"
    assert p.updated(all_on).data == {**full.data, "name": p.data["name"]}
    assert p.type_id == full.type_id
    v = load_robot("kr6:variant=3:physics=plain")  # in any order, with a variant's scatter kept
    assert v.data["joints"]["gear_stiffness"] == load_robot("kr6:physics=plain:variant=3").data["joints"][
        "gear_stiffness"] == load_robot("kr6:variant=3").data["joints"]["gear_stiffness"]
    assert "static_friction" not in v.data["joints"] and v.nominal().data == p.data
    with pytest.raises(RobotSpecError, match="physics must be one of full, plain"):
        load_robot("kr6:physics=none")


def test_a_variant_scatters_the_breakaway_friction_with_the_coulomb_friction():
    nom, v = load_robot("kr6"), load_robot("kr6:variant=3")
    ratio = np.divide(v.data["joints"]["static_friction"], nom.data["joints"]["static_friction"])
    np.testing.assert_allclose(ratio, np.divide(v.data["joints"]["coulomb_friction"],
                                                nom.data["joints"]["coulomb_friction"]), rtol=1e-12)
    assert not np.allclose(ratio, 1.0)


def test_switches_set_to_zero_are_off_bit_for_bit():
    p = load_robot(PLAIN)
    m = RobotModel.from_params(p)
    q = load_path("reference", m).q[:60]
    zero = p.updated({"joints": {"gear_hysteresis_torque": [0.0] * 6},
                      "controller": {"acceleration_feedforward": [0.0] * 6}})
    a, b = (simulate(x, m, q, CYCLE_S, rng=np.random.default_rng(4)) for x in (p, zero))
    np.testing.assert_array_equal(a.q_motor, b.q_motor)
    np.testing.assert_array_equal(a.tau, b.tau)


@pytest.mark.parametrize("changes, match", [
    ({"joints": {"stiffness_ratio": 0.5, "stiffness_knee_torque": KNEE}}, "must be ≥ 1"),
    ({"joints": {"stiffness_ratio": 2.0}}, "needs 'joints.stiffness_knee_torque'"),
    ({"joints": {"static_friction": [1.0] * 6}}, "go together"),
    ({"controller": {"measurement_delay_ticks": 2}}, "must be 0 or 1"),
    ({"controller": {"velocity_filter_hz": -1.0}}, "must be ≥ 0"),
    ({"joints": {"gear_hysteresis_torque": [1.0] * 5}}, r"'joints.gear_hysteresis_torque' must be 6 values"),
    ({"joints": {"gear_hysteresis_torque": [-1.0] * 6}}, r"'joints.gear_hysteresis_torque' must be ≥ 0"),
    ({"joints": {"gear_hysteresis_torque": HYST_TORQUE[:5] + [80.0]}}, r"below 'joints.torque_limit' .*A6"),
    ({"controller": {"acceleration_feedforward": [-0.5] * 6}}, r"'controller.acceleration_feedforward' must be ≥ 0"),
    ({"controller": {"acceleration_feedforward": 0.5}}, "must be 6 values"),
    ({"joints": {"stiffness_ratio": [2.0] * 5, "stiffness_knee_torque": KNEE}}, "must be a number or 6 values"),
    ({"joints": {"stiffness_ratio": [2.0] * 5 + [0.9], "stiffness_knee_torque": KNEE}}, "must be ≥ 1"),
    ({"joints": {"wrist_coupling": CW[:2]}}, r"'joints.wrist_coupling' must be 3 values \(\[c45, c46, c56\]"),
    ({"joints": {"wrist_coupling": [0.0, 0.3, 0.0]}}, r"must each be within ±0.2"),
    ({"joints": {"wrist_coupling_error": 0.02}}, r"'joints.wrist_coupling_error' needs 'joints.wrist_coupling'"),
    ({"joints": {"wrist_coupling": CW, "wrist_coupling_error": [0.02] * 6}}, r"must be a number or 3 values"),
    ({"joints": {"wrist_coupling": CW, "wrist_coupling_error": 0.5}}, r"within ±0.5"),
    ({"controller": {"interpolation": "lookahead"}},
     r"'controller.interpolation' must be one of 'linear', 'cubic', 'cubic_lookahead', got 'lookahead'"),
])
def test_bad_switch_values_are_refused(changes, match):
    with pytest.raises(RobotSpecError, match=match):
        load_robot(PLAIN).updated(changes)


def test_stiffening_gear_law_matches_its_convention():
    p = load_robot(PLAIN).updated(STIFF)
    K = p.arr("joints", "gear_stiffness")
    K_lo, K_hi, d_c = gear_spring(p)
    np.testing.assert_allclose(K_hi / K_lo, 2.0)
    # gear_stiffness is the tangent stiffness at the knee, where the gear carries the knee torque
    np.testing.assert_allclose(gear_torque(p, d_c), KNEE, rtol=1e-12)
    eps = 1e-9 * d_c
    np.testing.assert_allclose((gear_torque(p, d_c + eps) - gear_torque(p, d_c - eps)) / (2 * eps), K, rtol=1e-5)
    tau = np.array([-900.0, 5.0, 300.0, -40.0, 0.2, 70.0])
    np.testing.assert_allclose(gear_torque(p, gear_deflection(p, tau)), tau, rtol=1e-10, atol=1e-9)
    # the stiffest tangent sets the modes and the step
    m = RobotModel.from_params(p)
    np.testing.assert_allclose(np.array(check_dynamics(p, m).locked_mode_hz),
                               np.array(check_dynamics(load_robot(PLAIN), m).locked_mode_hz) * np.sqrt(K_hi / K))


def test_stribeck_table_of_the_fast_path_is_the_friction_law():
    p = load_robot(PLAIN).updated(STRIBECK)
    tw = ElasticTwin(p, RobotModel.from_params(p), CYCLE_S, rng=np.random.default_rng(0))
    v = np.random.default_rng(1).normal(0.0, 0.05, (200, 6)) * np.array([1, 1, 1, 3, 3, 5])
    xp, fp, off = tw._strib
    looked = np.interp(v / tw.eps + off, xp, fp)
    np.testing.assert_allclose(looked, stribeck_shape(p, tw.eps, v), atol=2e-5)
    # friction at rest rises to F_s, falls back to F_c at speed
    Fhat = np.maximum(p.arr("joints", "coulomb_friction"), p.arr("joints", "static_friction"))
    np.testing.assert_allclose(Fhat * stribeck_shape(p, tw.eps, np.full(6, 1.0)), p.arr("joints", "coulomb_friction"),
                               rtol=1e-6)


@pytest.mark.parametrize("changes", [STIFF, _merge(STIFF, HYST)], ids=["stiffening", "stiffening+hysteresis"])
def test_window_rows_of_the_fast_path_are_the_step_rows(changes):
    # the tabulated per-window rows of a stiffening gear (_build_spring_rows) = _step_rows at (k, c);
    # with gear hysteresis also its torque's column u_h (31:37), which enters as c does
    p = load_robot(PLAIN).updated(changes)
    tw = ElasticTwin(p, RobotModel.from_params(p), CYCLE_S, rng=np.random.default_rng(0))
    K_lo, K_hi, _ = tw.spring
    rng = np.random.default_rng(1)
    for _ in range(3):
        k, c = K_lo + (K_hi - K_lo) * rng.random(6), rng.normal(0.0, 50.0, 6)
        tw._window_rows(k, c)
        Ch, P, G = tw._spring_consts(k)
        tau_rows, S_c, W_c = tw._step_rows(k, Ch, P, G, c)
        for got, want in ((tw._S_c, S_c), (tw._tau_rows, tau_rows), (tw._W_c, W_c),
                          (np.asarray(tw._arm_model.armature), tw._armature0 + tw.h * G)):
            np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-15)
        # the re-aimed offset column with the held tangent
        tw._rows_buf[tw._c_rows, 30] = (tw._c_coef * c).ravel()
        np.testing.assert_allclose(tw._S_c, S_c, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(tw._tau_rows, tau_rows, rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("changes, tol_max_mm, tol_rms_mm", [
    (STIFF, 0.03, 0.006),
    (_merge(STRIBECK, SERVO), 0.01, 0.003),
    (_merge(HYST, ACCEL), 0.01, 0.003),
    (LOOKAHEAD, 0.01, 0.002),  # 0.006 / 0.0013 mm measured
    # every switch: the stiffening gear's window tangent with the others (0.050 / 0.007 mm measured without
    # the look-ahead interpolation, 0.015 / 0.003 mm with it)
    (_merge(STIFF, STRIBECK, SERVO, HYST, ACCEL, LOOKAHEAD), 0.07, 0.012),
    # per-joint ratios: RV main axes (lost motion, ratios up to 6.6, the knee at 0.5 arcmin) and harmonic-drive
    # wrist (0.024 / 0.0065 mm measured: the sharper knee the window's tangent follows less closely)
    (RV, 0.04, 0.01),
], ids=["stiffening", "stribeck+servo", "hysteresis+acceleration_ff", "lookahead", "all", "rv_main_axes"])
def test_fast_path_matches_the_nonlinear_steps_with_the_switches_on(changes, tol_max_mm, tol_rms_mm):
    # the exact path uses the true laws (spring re-linearised every step, Stribeck per tick);
    # the fast path the window's tangent spring and the friction table
    p = load_robot(PLAIN).updated(changes)
    m = RobotModel.from_params(p)
    q = load_path("reference", m).q[:300]
    rep = check_dynamics(p, m)
    fine = simulate(p, m, q, CYCLE_S, rng=np.random.default_rng(5), linearise=False, substeps=4 * rep.substeps,
                    dynamics=rep)
    fast = simulate(p, m, q, CYCLE_S, rng=np.random.default_rng(5), dynamics=rep)
    d = _tcp_mm(m, fast.q_arm, fine.q_arm)
    assert d.max() < tol_max_mm and np.sqrt(np.mean(d**2)) < tol_rms_mm, (d.max(), np.sqrt(np.mean(d**2)))
    # and the switches change the run by far more than that
    base = simulate(load_robot(PLAIN), m, q, CYCLE_S, rng=np.random.default_rng(5), linearise=False,
                    substeps=4 * rep.substeps)
    assert _tcp_mm(m, fine.q_arm, base.q_arm).max() > 5 * d.max()


def test_cycle_by_cycle_equals_batch_with_all_switches_on():
    p = load_robot(PLAIN).updated(_merge(STIFF, STRIBECK, SERVO, HYST, ACCEL, LOOKAHEAD))
    m = RobotModel.from_params(p)
    q = load_path("reference", m).q[:120]
    batch = simulate(p, m, q, CYCLE_S, rng=np.random.default_rng(9))
    np.testing.assert_array_equal(stepped_q_motor(p, m, q, CYCLE_S, 9), batch.q_motor)


def test_velocity_feedforward_shrinks_the_servo_lag():
    p0 = load_robot(PLAIN)
    m = RobotModel.from_params(p0)
    q = load_path("reference", m).q[:300]
    lag = []
    for kff in (0.0, 0.5, 1.0):
        p = p0.updated({"controller": {"velocity_feedforward": [kff] * 6}})
        sim = simulate(p, m, q, CYCLE_S, rng=np.random.default_rng(2))
        lag.append(float(np.sqrt(np.mean(_tcp_mm(m, sim.q_motor, q) ** 2))))
    assert lag[2] < lag[1] < lag[0], lag


def _following_error_mm(p, m, q, seed):
    """rms TCP distance of the encoder angles at t_k from the reference there, q_c(k − 1) (reached at t_k), mm."""
    sim = simulate(p, m, q, CYCLE_S, rng=np.random.default_rng(seed))
    return float(np.sqrt(np.mean(_tcp_mm(m, sim.q_motor[1:], q[:-1]) ** 2)))


def test_acceleration_feedforward_cuts_the_following_error_left_by_velocity_feedforward():
    p0 = load_robot(PLAIN)
    m = RobotModel.from_params(p0)
    q = load_path("reference", m).q[:300]
    err = {(kff, kaf): _following_error_mm(p0.updated({"controller": {"velocity_feedforward": [kff] * 6,
                                                                       "acceleration_feedforward": [kaf] * 6}}),
                                           m, q, 2)
           for kff in (0.0, 1.0) for kaf in (0.0, 0.5, 1.0)}
    # with the speed pre-control the torque pre-control takes what the velocity loop's error still holds
    # (0.71 → 0.64 → 0.58 mm measured)
    assert err[1.0, 1.0] < err[1.0, 0.5] < err[1.0, 0.0], err
    assert err[1.0, 1.0] < 0.9 * err[1.0, 0.0], err
    # without it (the KR6 as configured) the P loop's lag ṙef/K_p dominates and the torque pre-control
    # barely moves it — and it grows: in this P–PI cascade e/r = s((1 − k_af)s² + ω_v(s + ω_i)) /
    # (s³ + ω_v(s + ω_i)(s + K_p)), the inertia's s² offsets part of the lag below ω² = 2 ω_v ω_i (9.5 Hz)
    assert err[0.0, 0.0] < err[0.0, 0.5] < err[0.0, 1.0] < 1.01 * err[0.0, 0.0], err


def test_gear_hysteresis_opens_a_loop_in_torque_against_deflection():
    # A2 swung slowly (20°, 0.5 Hz): the deflection beyond the spring's, θ − q − τ_link/K, where τ_link is
    # what the link needs (rigid-body dynamics of the arm's motion + the net gravity): −τ_h/K, negative
    # while the torque rises (δ̇ > 0), positive while it falls — a loop; without hysteresis only D δ̇/K
    p0 = load_robot(PLAIN)
    m = RobotModel.from_params(p0)
    t = np.arange(int(5.0 / CYCLE_S)) * CYCLE_S
    q = np.tile(np.radians([0.0, -90.0, 90.0, 0.0, 90.0, 0.0]), (t.size, 1))
    q[:, 1] += np.radians(20.0) * (1 - np.cos(2 * np.pi * 0.5 * t))
    K = p0.arr("joints", "gear_stiffness")[1]
    width = []
    for p in (p0, p0.updated(HYST)):
        sim = simulate(p, m, q, CYCLE_S, rng=np.random.default_rng(3))
        qa = sim.q_arm
        v = np.gradient(qa, CYCLE_S, axis=0)
        tau = (m.motion_torques(qa, v, np.gradient(v, CYCLE_S, axis=0))
               + np.array([net_gravity(m, p, x) for x in qa]))[:, 1]
        off = (sim.theta - qa)[:, 1] - tau / K
        rising = np.gradient(tau, CYCLE_S) > 0
        keep = t > 1.0  # after the start from rest
        width.append(off[keep & ~rising].mean() - off[keep & rising].mean())
    # the loop's width in deflection (measured: 4.7 µrad without, 37 µrad with; 2H/K = 150 µrad is the
    # width of a gear whose δ̇ stays far above ε_h — here ε_h = 5.2 mrad/s, the law resolved at the servo rate)
    assert width[1] > 20e-6 and width[1] > 5 * abs(width[0]), width
    eps_h = hysteresis_eps(p0.updated(HYST), check_dynamics(p0, m).link_inertia)
    assert 2e-3 <= eps_h[1] < 1e-2
    # neither switch moves the servo loop's check (the feedforward is outside the loop, the hysteresis is left
    # out like the friction): the KR6 with both, and with every switch, is accepted
    assert check_dynamics(p0.updated(_merge(HYST, ACCEL)), m).ok
    assert check_dynamics(p0.updated(_merge(STIFF, STRIBECK, SERVO, HYST, ACCEL)), m).ok


def test_a_tick_of_delay_is_refused_with_the_kr6_tuning():
    # the KR6's velocity loop (tuned on motor + link inertia) has no phase margin left for 1 ms more
    p = load_robot(PLAIN).updated({"controller": {"measurement_delay_ticks": 1}})
    rep = check_dynamics(p, RobotModel.from_params(p))
    assert not rep.ok and "joint A2" in "\n".join(rep.problems) and "unstable" in "\n".join(rep.problems)
    # a filter alone (250 Hz) keeps it stable
    p = load_robot(PLAIN).updated({"controller": {"velocity_filter_hz": 250.0}})
    assert check_dynamics(p, RobotModel.from_params(p)).ok


# --------------------------------------------------------------------------
# fine interpolation with one command of look-ahead (controller.interpolation = "cubic_lookahead")
# --------------------------------------------------------------------------


def _fine_reference(p, m, q):
    """The servo's fine reference of a run of ``q`` from rest at ``q[0]`` (N, T, 6), rad: what run() feeds it."""
    tw = ElasticTwin(p, m, CYCLE_S, rng=np.random.default_rng(0))
    tw.reset(q[0], cycles=q.shape[0])
    return tw._references(*tw._history(q))


def test_lookahead_reference_is_one_cycle_later_than_linear_and_c1():
    p0 = load_robot(PLAIN)
    m = RobotModel.from_params(p0)
    la, lin = p0.updated(LOOKAHEAD), p0
    # a constant-speed ramp: once q_c(k−3) is on it (k ≥ 3) the Catmull-Rom segment is the linear one of the
    # cycle before, tick for tick — the look-ahead reference is the linear one delayed by one command cycle
    ramp = np.radians([0.0, -90.0, 90.0, 0.0, 90.0, 0.0]) + np.outer(np.arange(40), np.radians([0.3, -0.2, 0.25,
                                                                                                0.5, -0.4, 0.6]))
    r_la, r_lin = _fine_reference(la, m, ramp), _fine_reference(lin, m, ramp)
    np.testing.assert_allclose(r_la[3:], r_lin[2:-1], rtol=0, atol=1e-13)
    assert np.abs(r_la[3:] - r_lin[3:]).max() > 0.9 * np.radians(0.6)  # not the linear one of the same cycle
    # the first cycles after reset (rest at the start pose q_c(0) = q_start): cycle 0 holds it, cycle 1 plays
    # q_start → q_c(0) = q_start with the end tangent (q_c(1) − q_start)/2 (a dip of ≤ 4/27 of it), cycle 2
    # reaches q_c(1) at its end
    np.testing.assert_array_equal(r_la[0], np.broadcast_to(ramp[0], r_la[0].shape))
    np.testing.assert_array_equal(r_la[1, -1], ramp[0])
    dip = np.abs(r_la[1] - ramp[0]).max(axis=0)
    assert (dip <= 4 / 27 * 0.5 * np.abs(ramp[1] - ramp[0]) + 1e-15).all() and dip.max() > 0
    np.testing.assert_allclose(r_la[2, -1], ramp[1], rtol=0, atol=1e-15)
    # on 'reference': every knot is reached one cycle later (q_c(k−1) at the end of cycle k), and the
    # reference is C¹: its servo-rate second difference at the cycle boundaries is no larger than inside the
    # cycles (the linear one's steps there: its velocity jumps, 11× more measured)
    q = load_path("reference", m).q[:300]
    r_la, r_lin = _fine_reference(la, m, q), _fine_reference(lin, m, q)
    np.testing.assert_array_equal(r_la[1:, -1], q[:-1])
    np.testing.assert_allclose(r_lin[:, -1], q, rtol=0, atol=1e-15)  # p + 1·(q_c − p): q_c to the last bit

    def second_difference(r):
        a = np.abs(np.diff(r.reshape(-1, 6), 2, axis=0)).max(axis=1)  # a[i] centred on tick i + 1
        at_boundary = (np.arange(a.size) + 2) % r.shape[1] == 0  # tick i + 1 the last of its cycle
        return a[at_boundary].max(), a[~at_boundary].max()

    (b_la, i_la), (b_lin, i_lin) = second_difference(r_la), second_difference(r_lin)
    assert b_la < 1.2 * i_la, (b_la, i_la)
    assert b_lin > 5 * b_la and i_lin < 1e-12, (b_lin, b_la, i_lin)


def test_lookahead_raises_the_following_error_by_a_cycle_of_delay():
    # reference's fast part: the motor lags the command q_c(k − 1) (reached at t_k by the linear fine
    # interpolation) by ~ K_p⁻¹ of its speed; the look-ahead adds a command cycle, 12 ms of it (9.8 → 16.1 mm
    # measured), and its lag behind q_c(k − 2) is the linear one's behind q_c(k − 1)
    p0 = load_robot(PLAIN)
    m = RobotModel.from_params(p0)
    q = load_path("reference", m).q[:300]
    lin = _following_error_mm(p0, m, q, 2)
    la = _following_error_mm(p0.updated(LOOKAHEAD), m, q, 2)
    assert la > 1.4 * lin, (la, lin)
    sim = simulate(p0.updated(LOOKAHEAD), m, q, CYCLE_S, rng=np.random.default_rng(2))
    la_2 = float(np.sqrt(np.mean(_tcp_mm(m, sim.q_motor[2:], q[:-2]) ** 2)))
    assert abs(la_2 - lin) < 0.02 * lin, (la_2, lin)


@pytest.mark.parametrize("how", ["fast", "exact", "stepped"])
def test_lookahead_mode_is_not_ignored_on_any_path(how):
    # on each of the twin's paths the encoder angles with the look-ahead are those of the linear interpolation
    # one cycle later — within a tenth of their difference at the same cycle; ignoring the mode makes them equal
    p0 = load_robot(PLAIN)
    m = RobotModel.from_params(p0)
    q = load_path("reference", m).q[100:190]

    def q_motor(p):
        if how == "stepped":
            return stepped_q_motor(p, m, q, CYCLE_S, 6)
        return simulate(p, m, q, CYCLE_S, rng=np.random.default_rng(6), linearise=how == "fast").q_motor

    lin, la = q_motor(p0), q_motor(p0.updated(LOOKAHEAD))
    same, shifted = _tcp_mm(m, la[20:], lin[20:]), _tcp_mm(m, la[20:], lin[19:-1])
    assert np.sqrt(np.mean(shifted ** 2)) < 0.1 * np.sqrt(np.mean(same ** 2)), (shifted.max(), same.max())


# --------------------------------------------------------------------------
# the wrist motors' coupling (joints.wrist_coupling: on in kr6; its error off) and RV main axes (off)
# --------------------------------------------------------------------------


def test_the_off_switches_are_absent_in_kr6_and_physics_plain_takes_them_out():
    for spec in ("kr6", PLAIN):
        assert not any(key in load_robot(spec).data[sec] for sec, key in OFF_SWITCHES)
    assert all(key in load_robot("kr6").data[sec] for sec, key in KUKA_SWITCHES)
    assert not any(key in load_robot(PLAIN).data[sec] for sec, key in KUKA_SWITCHES)
    assert load_robot("kr6").data["joints"]["stiffness_ratio"] == 2.0  # one number: harmonic-drive-like on all six
    from flexpath.robot.params import plain_physics
    on = load_robot("kr6").updated(COUPLING_ERR)
    assert not any(key in plain_physics(on).data[sec] for sec, key in OFF_SWITCHES)
    assert on.type_id == load_robot("kr6").type_id


def test_the_commented_examples_in_kr6_toml_are_the_rules():
    import re
    from importlib.resources import files

    text = (files("flexpath.robot") / "data" / "kr6.toml").read_text(encoding="utf-8")
    example = {m.group(1): eval(m.group(2)) for m in re.finditer(  # noqa: S307 - our own file's numbers
        r"^# (stiffness_ratio|stiffness_knee_torque|wrist_coupling_error) = (.+)$", text, re.M)}
    example["wrist_coupling"] = eval(re.search(r"^wrist_coupling = (.+)$", text, re.M).group(1))
    assert example["wrist_coupling"] == CW == derive.kuka_wrist_coupling(_builtin_data("kr6")["joints"]["gear_ratio"])
    rv = derive.rv_main_axes_example(_builtin_data("kr6"))
    assert rv == {("joints", "stiffness_ratio"): example["stiffness_ratio"],
                  ("joints", "stiffness_knee_torque"): example["stiffness_knee_torque"]} == \
        {("joints", k): v for k, v in RV["joints"].items()}
    load_robot(PLAIN).updated({"joints": {**RV["joints"], "wrist_coupling": CW, "wrist_coupling_error": 0.02}})
    # the KR16's machine data satisfy the identity the rule uses: c46 − c45 c56 = −1/$RAT_MOT_AX[6]
    c45, c46, c56, r6 = -49 / 3350, 11022 / 309875, 124 / 3885, -27.75
    assert abs((c46 - c45 * c56) + 1 / r6) < 2e-3 * abs(1 / r6)


def test_rv_lost_motion_twists_the_gear_by_lm_within_three_percent_of_rated_torque():
    p = load_robot(PLAIN).updated(RV)
    K, tau_max = p.arr("joints", "gear_stiffness"), p.arr("joints", "torque_limit")
    tau_lm = 0.03 * tau_max / 2.5
    K_lo, K_hi, d_c = gear_spring(p)
    # the exact rule (unrounded): the knee at LM/2 carrying τ_LM, tangent there = gear_stiffness
    ratio, knee = derive.rv_lost_motion(K[:3], tau_max[:3])
    exact = load_robot(PLAIN).updated({"joints": {"stiffness_ratio": list(ratio) + [2.0] * 3,
                                                  "stiffness_knee_torque": list(knee) + KNEE[3:]}})
    lm = gear_deflection(exact, tau_lm) - gear_deflection(exact, -tau_lm)
    np.testing.assert_allclose(np.degrees(lm[:3]) * 60, 1.0, rtol=1e-9)  # Nabtesco's lost motion: 1 arcmin
    assert np.all(lm[:3] > 1.4 * 2 * tau_lm[:3] / K[:3])  # 1.4–1.8× what K alone gives
    # gear_stiffness keeps its meaning: the tangent at the knee torque, per joint
    eps = 1e-9 * d_c
    np.testing.assert_allclose((gear_torque(p, d_c + eps) - gear_torque(p, d_c - eps)) / (2 * eps), K, rtol=1e-5)
    np.testing.assert_allclose(gear_torque(p, d_c), RV["joints"]["stiffness_knee_torque"], rtol=1e-12)
    np.testing.assert_allclose(K_hi / K_lo, RV["joints"]["stiffness_ratio"], rtol=1e-12)
    assert np.all((K_hi[:3] > 1.3 * K[:3]) & (K_hi[:3] < 1.6 * K[:3]))  # the rated rigidity, above gear_stiffness
    with pytest.raises(ValueError, match="too much"):
        derive.rv_lost_motion(K[:3], tau_max[:3], lost_motion_arcmin=3.0)
    # a joint with ratio 1 is the linear gear
    one = load_robot(PLAIN).updated({"joints": {"stiffness_ratio": [2.0, 1.0, 1.0, 1.0, 1.0, 1.0],
                                                "stiffness_knee_torque": KNEE}})
    np.testing.assert_allclose(gear_torque(one, np.full(6, 1e-4))[1:], K[1:] * 1e-4, rtol=1e-12)


def test_rv_lost_motion_lets_a_small_torque_reversal_deflect_the_gear_more():
    # A1 swung ±0.5° at 1 Hz from the mastering pose: its gear torque reverses through zero (no gravity on A1),
    # within the lost-motion band; the deflection swings 1.66× (136 → 225 µrad measured) and the arm's error
    # against the encoder grows (29 → 53 µrad rms)
    p0 = load_robot(PLAIN)
    m = RobotModel.from_params(p0)
    t = np.arange(int(3.0 / CYCLE_S)) * CYCLE_S
    q = np.tile(np.radians([0.0, -90.0, 90.0, 0.0, 90.0, 0.0]), (t.size, 1))
    q[:, 0] += np.radians(0.5) * np.sin(2 * np.pi * t)
    out = {}
    for name, p in (("linear", p0), ("rv", p0.updated(RV))):
        sim = simulate(p, m, q, CYCLE_S, rng=np.random.default_rng(3))
        keep = t > 1.0
        dl = (sim.theta - sim.q_arm)[keep, 0]
        out[name] = (np.ptp(dl), np.ptp(sim.tau[keep, 0]),
                     np.sqrt(np.mean((sim.q_arm[keep, 0] - sim.q_motor[keep, 0]) ** 2)))
    (d0, t0, e0), (d1, t1, e1) = out["linear"], out["rv"]
    # the gear torque swings ±K d0 / 2 ≈ ±11 N·m (the linear run's), inside the ±3 % band (±16.8 N·m); the motor
    # torque (friction, disturbance on top) about the same on both
    assert abs(t1 - t0) < 0.1 * t0, out
    assert d1 > 1.4 * d0, out  # more than τ/K
    assert e1 > 1.4 * e0, out


def test_wrist_coupling_compensated_turns_a4_alone_and_its_error_moves_a5_and_a6():
    # A4 turned 30° from the mastering pose and held.  The controller commands θ = Ĝ q: with Ĉ = C the
    # coupling is kinematically invisible (A5/A6's arm angles as without it, to a few encoder counts: the
    # coupled gear torques); with the true C = Ĉ (1 + ε) the arm moves by (C Ĝ − I) Δq, on A5 ε c45 Δq4
    # (−116 µrad measured and expected) — and the encoders, mapped by Ĉ, do not see it
    p0 = load_robot(PLAIN)
    m = RobotModel.from_params(p0)
    t = np.arange(int(3.0 / CYCLE_S)) * CYCLE_S
    s = np.clip(t / 1.5, 0.0, 1.0)
    q = np.tile(np.radians([0.0, -90.0, 90.0, 0.0, 90.0, 0.0]), (t.size, 1))
    q[:, 3] += np.radians(30.0) * s * s * (3 - 2 * s)
    sims = {name: simulate(p0.updated(ch), m, q, CYCLE_S, rng=np.random.default_rng(1))
            for name, ch in (("plain", {}), ("coupled", COUPLING), ("error", COUPLING_ERR))}
    move = {k: v.q_arm[-1] - v.q_arm[0] for k, v in sims.items()}
    res = p0.encoder_resolution
    assert np.all(np.abs(move["coupled"] - move["plain"])[3:] < 5 * res[3:]), (move["coupled"] - move["plain"]) / res
    C, C_hat = wrist_coupling(p0.updated(COUPLING_ERR))
    want = (C @ np.linalg.inv(C_hat) - np.eye(6)) @ (q[-1] - q[0])
    np.testing.assert_allclose(want[4], 0.02 * CW[0] * np.radians(30.0), rtol=1e-12)
    np.testing.assert_allclose((move["error"] - move["coupled"])[3:], want[3:], rtol=0.03, atol=2 * res[4])
    assert abs(move["error"][4] - move["coupled"][4]) > 50 * res[4]
    # the encoders (what the controller reports) agree in all three runs to a few counts
    enc = {k: v.q_motor[-1] - v.q_motor[0] for k, v in sims.items()}
    assert np.all(np.abs(enc["error"] - enc["coupled"]) < 3 * res) and np.all(np.abs(enc["coupled"] - enc["plain"]) < 5 * res)


def test_wrist_coupling_puts_the_loaded_wrist_axes_torque_on_a4():
    # an off-axis payload loads A5 and A6; the gears carry Cᵀ g (the link sees Gᵀ τ_s): A4's motor holds
    # c45 g5 + c46 g6 more — statically (the reset's equilibrium) and on the running twin at rest
    p0 = load_robot(PLAIN).updated({"inertia": {"payload_com": [0.08, 0.05, 0.06]}})
    p = p0.updated(COUPLING)
    m = RobotModel.from_params(p0)
    q0 = np.radians([0.0, -90.0, 90.0, 30.0, 40.0, 60.0])
    C, _ = wrist_coupling(p)
    tw = ElasticTwin(p, m, CYCLE_S, rng=np.random.default_rng(0))
    tw.reset(q0)
    g = net_gravity(m, p, tw.q)
    np.testing.assert_allclose(gear_torque(p, tw.theta - np.linalg.solve(C, tw.q)), C.T @ g, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(tw.tau, C.T @ g, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(static_equilibrium(m, p, tw.theta), tw.q, rtol=0, atol=1e-12)
    extra = CW[0] * g[4] + CW[1] * g[5]
    assert abs(extra) > 0.04  # N·m
    qh = np.tile(q0, (300, 1))
    a, b = (simulate(x, m, qh, CYCLE_S, rng=np.random.default_rng(2)) for x in (p0, p))
    d = b.tau[-50:, 3].mean() - a.tau[-50:, 3].mean()
    assert abs(d - extra) < 0.15 * abs(extra), (d, extra)  # friction at rest holds a little of it
    # and the encoders (Ĉ θ_m) report the pose as without the coupling (the servo's error, to a count or two)
    res = p0.encoder_resolution
    assert np.all(np.abs(b.q_motor[-20:].mean(0) - a.q_motor[-20:].mean(0)) < 2 * res)


@pytest.mark.parametrize("changes", [_merge(COUPLING_ERR), _merge(COUPLING_ERR, STIFF, HYST, ACCEL)],
                         ids=["coupling", "coupling+stiffening+hysteresis+acceleration_ff"])
def test_fast_path_matches_the_nonlinear_steps_with_the_wrist_coupling(changes):
    # a large coupling error (30 %) makes the coupling's effect visible on 'reference'; its effect on the arm
    # angles (the run with it minus the run without, on each path) is the same on both paths
    big = _merge(changes, {"joints": {"wrist_coupling_error": 0.3}})
    p, p_off = load_robot(PLAIN).updated(big), load_robot(PLAIN).updated(
        {sec: {k: v for k, v in kv.items() if not k.startswith("wrist")} for sec, kv in changes.items()})
    m = RobotModel.from_params(p)
    q = load_path("reference", m).q[:200]
    rep = check_dynamics(p, m)
    runs = {}
    for name, x in (("on", p), ("off", p_off)):
        for lin in (True, False):
            runs[name, lin] = simulate(x, m, q, CYCLE_S, rng=np.random.default_rng(5), linearise=lin,
                                       substeps=None if lin else 4 * rep.substeps, dynamics=None if not lin else rep)
    fast = runs["on", True].q_arm - runs["off", True].q_arm
    exact = runs["on", False].q_arm - runs["off", False].q_arm
    assert np.abs(exact[:, 3:]).max() > 1e-4  # rad: the coupling error's effect
    assert np.abs(fast - exact).max() < 0.03 * np.abs(exact).max(), (np.abs(fast - exact).max(), np.abs(exact).max())
    d = _tcp_mm(m, runs["on", True].q_arm, runs["on", False].q_arm)
    assert d.max() < 0.03 and np.sqrt(np.mean(d ** 2)) < 0.006, (d.max(), np.sqrt(np.mean(d ** 2)))
    # cycle by cycle (the RSI endpoint's path) = batch, and read() reports Ĉ θ_m
    np.testing.assert_array_equal(stepped_q_motor(p, m, q[:60], CYCLE_S, 9),
                                  simulate(p, m, q[:60], CYCLE_S, rng=np.random.default_rng(9)).q_motor)


def test_robot_check_names_the_switches_physics_plain_takes_out(capsys):
    from flexpath.cli.main import main

    assert main(["robot", "check", PLAIN]) == 0
    out = capsys.readouterr().out
    # all but the delay (off in kr6 too), and the wrist coupling
    assert out.count("OFF (the built-in kr6 has it on)") == len(KEYS) - 1 + 1
    assert "joints.wrist_coupling          OFF (the built-in kr6 has it on)" in out
    assert "controller.interpolation       given" in out
    assert main(["robot", "check", "kr6"]) == 0
    assert "OFF" not in capsys.readouterr().out


def test_the_robustness_rows_all_and_all_plus_a_switch_are_the_default_kr6_and_that_switch():
    from benchmarks import robustness as rb

    def switches(p):
        return {(sec, key): p.data[sec].get(key) for sec, key in PHYSICS_KEYS}

    PHYSICS_KEYS = [(sec, key) for sec, kv in rb.changes("all").items() for key in kv]
    plain = load_robot(PLAIN)
    assert switches(plain.updated(rb.changes("all"))) == switches(load_robot("kr6"))
    assert plain.updated(rb.changes("all")).data["controller"]["interpolation"] == "cubic_lookahead"
    both = plain.updated(rb.changes("all+rv_main_axes+wrist_coupling_error"))
    assert both.data["joints"]["stiffness_ratio"] == RV["joints"]["stiffness_ratio"]  # the later part wins
    assert both.data["joints"]["wrist_coupling"] == CW and both.data["joints"]["wrist_coupling_error"] == 0.02
    assert both.data["joints"]["static_friction"] == load_robot("kr6").data["joints"]["static_friction"]
    assert rb.parts("all+wrist_coupling") == [*rb.ALL, "wrist_coupling"]
    with pytest.raises(KeyError):
        rb.changes("all+no_such_switch")
