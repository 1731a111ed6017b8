"""Safety limits: the integer limiter, ramps, plan checks, clamping to the robot's limits."""

from __future__ import annotations

import numpy as np
import pytest

from flexpath.conventions import CYCLE_S, RAD_TO_DEG
from flexpath.method.feedforward import ControllerError
from flexpath.controller.feedforward import FeedforwardController
from flexpath.cell.rsi import (
    CorrectionLimiter,
    RsiContext,
    SafetyError,
    SafetyLimits,
    StreamPlan,
    check_stream,
    ramp_profile,
)

from rsi_fixtures import learned_controller, make_path, robot


def test_limiter_never_exceeds_its_bounds():
    rng = np.random.default_rng(3)
    lim = SafetyLimits(max_correction_deg=[5, 4, 3, 2, 1, 0.5], max_rate_deg_s=[50, 40, 30, 20, 10, 5])
    q = 1e-6
    L = CorrectionLimiter(lim, cycle_s=CYCLE_S, quantum_deg=q)
    c_max = np.array(L.c_max)
    d_max = np.array(L.d_max)
    assert np.all(c_max * q <= lim.max_correction_deg) and np.all(d_max * q <= lim.max_rate_deg_s * CYCLE_S)
    prev = np.zeros(6, dtype=np.int64)
    for i in range(3000):
        # wild targets: far beyond the bounds, jumping every cycle
        want = (rng.standard_normal(6) * 2e7 * (1 + (i % 7 == 0) * 100)).astype(np.int64).tolist()
        out = np.array(L.step(want))
        assert np.all(np.abs(out) <= c_max)
        assert np.all(np.abs(out - prev) <= d_max)
        prev = out
    assert L.clipped_rate > 0 and L.clipped_magnitude > 0


def test_limiter_passes_reachable_targets_unchanged():
    lim = SafetyLimits(max_correction_deg=5.0, max_rate_deg_s=50.0)
    L = CorrectionLimiter(lim, cycle_s=CYCLE_S, quantum_deg=1e-6)
    t = np.arange(300) * CYCLE_S
    wants = np.rint(np.outer(np.sin(2 * np.pi * 0.5 * t), [4, -3, 2, 1, -1, 0.5]) / 1e-6).astype(int)
    outs = np.array([L.step(w.tolist()) for w in wants])
    np.testing.assert_array_equal(outs, wants)
    assert L.clipped_rate == 0 and L.clipped_magnitude == 0


def test_ramp_profile():
    s = ramp_profile(200, 20)
    assert s[0] == 0 and s[-1] == 0 and np.all((s >= 0) & (s <= 1))
    assert np.all(np.diff(s[:21]) > 0) and np.all(s[20:180] == 1) and np.all(np.diff(s[179:]) < 0)
    np.testing.assert_allclose(s, s[::-1])
    # a smooth (raised-cosine) start: the first steps are small
    assert s[1] < 0.01
    short = ramp_profile(15, 20)  # shorter than two ramps: never reaches 1, still symmetric
    assert short.max() < 1 and short[0] == 0 and np.allclose(short, short[::-1])
    assert np.all(ramp_profile(10, 0) == 1)


def test_check_stream_refuses_what_would_be_clipped():
    lim = SafetyLimits(max_correction_deg=5.0, max_rate_deg_s=50.0)
    T = CYCLE_S
    ok = np.zeros((100, 6))
    ok[:, 2] = np.minimum(np.arange(100) * 50 * T, 5.0)  # exactly at the rate, then at the bound
    check_stream(ok, lim, T, quantum_deg=1e-6)
    too_big = ok.copy()
    too_big[60, 2] = 5.01
    with pytest.raises(SafetyError, match=r"sample 60 .*A3.*5\.0100°"):
        check_stream(too_big, lim, T, quantum_deg=1e-6)
    too_fast = np.zeros((10, 6))
    too_fast[0, 5] = 50 * T * 1.1  # the first step counts from no correction
    with pytest.raises(SafetyError, match=r"rate at sample 0 .*A6"):
        check_stream(too_fast, lim, T, quantum_deg=1e-6)


def test_limits_validate_and_clamp_to_the_robot():
    with pytest.raises(SafetyError, match="max_rate_deg_s"):
        SafetyLimits(max_correction_deg=5.0, max_rate_deg_s=[50, 50, 50, 0, 50, 50])
    with pytest.raises(SafetyError, match="fade_s"):
        SafetyLimits(max_correction_deg=5.0, max_rate_deg_s=50.0, fade_s=-1.0)
    ctx = RsiContext(max_deg=np.array([1.0, 10, 10, 10, 10, 10]), source="ctx")
    np.testing.assert_allclose(SafetyLimits.for_corrections().within(ctx).max_correction_deg, [1, 5, 5, 5, 5, 5])
    none = RsiContext(max_deg=np.array([0.0, 10, 10, 10, 10, 10]), source="ctx")
    with pytest.raises(SafetyError, match="no correction on A1"):
        SafetyLimits.for_corrections().within(none)


def test_path_defaults_cover_the_path_and_the_joint_speeds():
    params, _ = robot()
    path = make_path(CYCLE_S)
    lim = SafetyLimits.for_path(path.q, params.limits.max_speed)
    span = np.max(np.abs(path.q - path.q[0]), axis=0) * RAD_TO_DEG
    np.testing.assert_allclose(lim.max_correction_deg, span + 5.0)
    np.testing.assert_allclose(lim.max_rate_deg_s, params.limits.max_speed * RAD_TO_DEG)


def test_plan_corrections_and_path_streams():
    params, _ = robot()
    path = make_path(CYCLE_S)
    ctrl = learned_controller(CYCLE_S)
    plan = StreamPlan.build(path, ctrl, joint_limits=params.limits)
    m = (plan.q_command - path.q) * RAD_TO_DEG
    np.testing.assert_allclose(plan.total_deg, plan.ramp[:, None] * m, atol=1e-6)
    assert np.abs(plan.total_deg).max() > 0.5  # a real modification …
    assert np.all(plan.total_deg[0] == 0) and np.all(plan.total_deg[-1] == 0)  # … ramped in and out
    pplan = StreamPlan.build(path, ctrl, joint_limits=params.limits, stream="path")
    np.testing.assert_allclose(pplan.total_deg, (path.q - path.q[0]) * RAD_TO_DEG + plan.mod_deg, atol=1e-6)
    np.testing.assert_allclose(pplan.total_deg[-1], (path.q[-1] - path.q[0]) * RAD_TO_DEG, atol=1e-6)


def test_plan_refuses_unsafe_streams():
    params, _ = robot()
    path = make_path(CYCLE_S)
    ctrl = learned_controller(CYCLE_S)
    slow = SafetyLimits.for_corrections(max_rate_deg_s=5.0)
    with pytest.raises(SafetyError, match="rate"):
        StreamPlan.build(path, ctrl, joint_limits=params.limits, limits=slow)
    tight = SafetyLimits.for_corrections(max_correction_deg=0.2)
    with pytest.raises(SafetyError, match="exceeds the bound"):
        StreamPlan.build(path, ctrl, joint_limits=params.limits, limits=tight)
    wild = FeedforwardController(cycle_s=CYCLE_S, n_d=15, r=np.full((15, 6), 3.0))  # a blown-up r
    with pytest.raises(ControllerError):
        StreamPlan.build(path, wild, joint_limits=params.limits)
    with pytest.raises(SafetyError, match="trained at"):
        StreamPlan.build(make_path(0.004), ctrl, joint_limits=params.limits)


def test_plan_of_a_scheduled_controller_needs_the_kinematics():
    params, model = robot()
    path = make_path(CYCLE_S)
    plain = learned_controller(CYCLE_S)
    sched = FeedforwardController(cycle_s=CYCLE_S, n_d=plain.n_d, r=plain.r, s=0.5 * plain.r,
                                  psi_ref=np.array([1.0, 0.6, 0.6, 0.04, 0.05, 0.0]))
    with pytest.raises(ControllerError, match="kinematics="):
        StreamPlan.build(path, sched, joint_limits=params.limits)
    plan = StreamPlan.build(path, sched, joint_limits=params.limits, kinematics=model)
    want = sched.apply(path.q, limits=params.limits, kinematics=model)
    np.testing.assert_array_equal(plan.q_command, want)
    assert np.abs(plan.q_command - StreamPlan.build(path, plain, joint_limits=params.limits).q_command).max() > 1e-6


@pytest.mark.parametrize("prev, want", [(150, 0), (150, 150), (-150, 0), (-150, -300), (150, -150)])
def test_a_total_beyond_the_correction_limit_comes_back_within_the_rate_bound(prev, want):
    """A robot that applied more than the limit (e.g. after a gap) is brought back at ≤ d_max per cycle."""
    from flexpath.cell.rsi.safety import limit_total

    d_max, c_max = [10] * 6, [100] * 6
    total, rate_hit, _ = limit_total([prev] * 6, [want] * 6, d_max, c_max)
    assert rate_hit and total == [prev - 10 if prev > 0 else prev + 10] * 6  # one rate step towards ±c_max
    path = [prev]
    for _ in range(40):
        path.append(limit_total([path[-1]] * 6, [want] * 6, d_max, c_max)[0][0])
    assert max(abs(b - a) for a, b in zip(path, path[1:])) <= 10
    assert path[-1] == max(-100, min(100, want))  # and then held within the limit
