"""Tests of flexpath.paths: planner limits, blends, IK, built-in paths, user files."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flexpath.conventions import CYCLE_FAST_S, CYCLE_S, DEG_TO_RAD
from flexpath.paths import (
    BUILTIN_PATHS,
    TOOL_DOWN,
    Circ,
    Circle,
    Lin,
    PathError,
    PlannerLimits,
    Wait,
    load_path,
    plan_path,
    solve_ik,
    write_path_csv,
)
from flexpath.paths.builtin import long_program
from flexpath.paths.ik import AnalyticIK, fk_residuals, make_solver
from flexpath.robot.model import RobotModel
from flexpath.robot.params import load_robot

TOL = 0.01  # relative tolerance of limits measured from samples by finite differences


@pytest.fixture(scope="module")
def model() -> RobotModel:
    return RobotModel.from_params(load_robot("kr6"))


@pytest.fixture(scope="module")
def paths(model):
    return {name: load_path(name, model) for name in ("reference", "circles", "calibration")}


@pytest.fixture(scope="module")
def long_path(model):
    return load_path("long", model)


def sample_kinematics(x: np.ndarray, dt: float):
    """Independent finite-difference kinematics: step speed, a_t, a_n (central), |Δv|/dt."""
    v_step = np.diff(x, axis=0) / dt
    speed = np.linalg.norm(v_step, axis=1)
    acc = np.diff(v_step, axis=0) / dt
    vc = 0.5 * (v_step[1:] + v_step[:-1])
    vn = np.linalg.norm(vc, axis=1)
    moving = vn > 1e-6
    unit = vc[moving] / vn[moving, None]
    a_t = np.einsum("ij,ij->i", acc[moving], unit)
    a_n = np.linalg.norm(acc[moving] - a_t[:, None] * unit, axis=1)
    return speed, a_t, a_n, np.linalg.norm(acc, axis=1)


def robot_file(tmp_path, text: str) -> RobotModel:
    f = tmp_path / "robot.toml"
    f.write_text('base = "kr6"\n' + text)
    return RobotModel.from_params(load_robot(str(f)))


# --------------------------------------------------------------------------
# planner limits
# --------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["reference", "circles", "calibration", "long"])
def test_planner_respects_cartesian_and_joint_limits(paths, long_path, model, name):
    p = long_path if name == "long" else paths[name]
    lim = PlannerLimits()
    speed, a_t, a_n, _ = sample_kinematics(p.x, p.cycle_s)
    assert speed.max() <= lim.v_max * (1 + TOL)
    assert np.abs(a_t).max() <= lim.a_max * (1 + TOL)
    assert a_n.max() <= lim.a_normal * (1 + TOL)
    qd = np.abs(np.diff(p.q, axis=0)) / p.cycle_s
    assert np.all(qd <= model.limits.max_speed * (1 + 1e-3))
    assert np.all(p.q >= model.limits.lower) and np.all(p.q <= model.limits.upper)
    # the speed profile really is at full speed: the binding limit is reached
    reached = {"reference": a_n.max() / lim.a_normal, "circles": speed.max() / 0.8,  # its circles' v_max
               "calibration": np.abs(a_t).max() / lim.a_max, "long": a_n.max() / lim.a_normal}
    assert reached[name] > 0.95
    # standstill before and after
    k0, k1 = round(lim.standstill_before / p.cycle_s), round(lim.standstill_after / p.cycle_s)
    assert np.all(p.x[:k0] == p.x[0]) and np.all(p.x[-k1:] == p.x[-1])
    assert p.meta["limits"]["v_max"] == lim.v_max and p.meta["duration_s"] == pytest.approx(p.n * p.cycle_s)


def test_tighter_limits_and_per_move_speed(model):
    lim = PlannerLimits(v_max=0.8, a_max=3.0, j_max=20.0, a_normal_max=2.0)
    moves = [Lin((1.05, 0.1, 0.75)), Circle((1.0, 0.1, 0.75), (0, 0, 1)),
             Lin((1.05, 0.4, 0.75), v_max=0.3), Lin((0.8, 0.4, 0.75))]
    p = plan_path((1.05, -0.4, 0.75), moves, model, limits=lim)
    speed, a_t, a_n, _ = sample_kinematics(p.x, p.cycle_s)
    assert speed.max() <= 0.8 * (1 + TOL) and speed.max() > 0.7
    assert np.abs(a_t).max() <= 3.0 * (1 + TOL)
    assert a_n.max() <= 2.0 * (1 + TOL)
    # in the middle of the slow move (y in 0.2…0.3 at x = 1.05) the speed is ≤ 0.3 m/s
    mid = (np.abs(p.x[1:, 0] - 1.05) < 1e-6) & (p.x[1:, 1] > 0.2) & (p.x[1:, 1] < 0.3)
    assert mid.sum() > 5 and speed[mid].max() <= 0.3 * (1 + TOL)
    assert p.meta["max_path_jerk_m_s3"] <= 20.0 * (1 + 1e-6)


def test_joint_speed_limits_lower_the_profile(tmp_path, model, paths):
    slow = robot_file(tmp_path, "[limits]\nmax_speed_deg_s = [40.0, 156.0, 156.0, 343.0, 362.0, 659.0]\n")
    p = load_path("reference", slow)
    qd = np.abs(np.diff(p.q, axis=0)) / p.cycle_s
    # the KR6's geometry with a slower A1: the built-in path keeps the 10 % reserve for corrections
    assert qd[:, 0].max() <= 0.9 * 40.0 * DEG_TO_RAD * (1 + 1e-3)
    assert qd[:, 0].max() >= 0.85 * 40.0 * DEG_TO_RAD  # A1 is what limits now
    assert p.n > paths["reference"].n  # slower than with the nominal A1 speed


def test_a_joint_speed_reserve_keeps_every_joint_below_its_share(tmp_path, model, paths):
    from flexpath.paths.program import builtin_program, plan_program

    slow = robot_file(tmp_path, "[limits]\nmax_speed_deg_s = [40.0, 156.0, 156.0, 343.0, 362.0, 659.0]\n")
    prog = builtin_program("reference")
    full = plan_program(prog, slow, where="reference")
    kept = plan_program({**prog, "limits": {"joint_speed_fraction": 0.8}}, slow, where="reference")
    for p, share in ((full, 1.0), (kept, 0.8)):
        qd = np.abs(np.diff(p.q, axis=0)) / p.cycle_s
        assert qd[:, 0].max() <= share * 40.0 * DEG_TO_RAD * (1 + 1e-3)
        assert qd[:, 0].max() >= 0.9 * share * 40.0 * DEG_TO_RAD  # A1 still what limits
        # the meta's ratio is against the robot's own limit, not the reduced one
        assert p.meta["max_joint_speed_ratio"][0] == pytest.approx(qd[:, 0].max() / (40.0 * DEG_TO_RAD))
    assert kept.n > full.n
    # the KR6's nominal reference is not joint-speed bound (A1 at 77 %): the default leaves it as it was
    assert np.array_equal(plan_program(prog, model, where="reference").q, paths["reference"].q)
    with pytest.raises(PathError, match="'joint_speed_fraction' must lie in \\(0, 1\\]"):
        plan_program({**prog, "limits": {"joint_speed_fraction": 1.5}}, slow, where="reference")


def test_small_circle_is_slower_than_the_lines(paths):
    p = paths["reference"]
    speed = np.linalg.norm(np.diff(p.x, axis=0), axis=1) / p.cycle_s
    mid = 0.5 * (p.x[1:] + p.x[:-1])
    in_circle = np.linalg.norm(mid[:, :2] - [1.06, 0.05], axis=1) < 0.041
    on_first_line = (np.abs(mid[:, 0] - 1.10) < 1e-9) & (mid[:, 1] < -0.05)
    assert in_circle.sum() > 20
    v_circle, v_line = speed[in_circle].max(), speed[on_first_line].max()
    assert v_circle < 0.6 * v_line
    # the circle runs near its centripetal limit: v²/ρ close to a_max
    assert speed[in_circle].min() ** 2 / 0.04 > 0.8 * PlannerLimits().a_normal


@pytest.mark.parametrize("blend", [0.005, 0.03])
def test_blends_are_tangent_continuous(model, blend):
    # zig-zag of lines with 90° and 45° corners plus an arc: all blended
    moves = [Lin((1.0, 0.0, 0.75), blend=blend), Lin((1.0, 0.3, 0.75), blend=blend),
             Lin((0.8, 0.5, 0.75), blend=blend), Circ((0.7, 0.3, 0.8), (0.85, 0.1, 0.85), blend=blend),
             Lin((1.1, -0.2, 0.7))]
    p = plan_path((0.8, 0.0, 0.75), moves, model, cycle_s=CYCLE_FAST_S)
    speed, a_t, a_n, acc = sample_kinematics(p.x, p.cycle_s)
    lim = PlannerLimits()
    # no velocity jumps: the velocity changes per step by at most the acceleration limits
    assert acc.max() <= math.hypot(lim.a_max, lim.a_normal) * (1 + TOL)
    # and the path does not stop at the blended corners
    for corner in ([1.0, 0.0, 0.75], [1.0, 0.3, 0.75], [0.8, 0.5, 0.75], [0.85, 0.1, 0.85]):
        k = int(np.argmin(np.linalg.norm(p.x - corner, axis=1)))
        assert np.linalg.norm(p.x[k] - corner) < blend
        assert speed[k] > 0.05
    # accelerations are continuous too (no jumps of more than j·dt plus the normal build-up)
    jump = np.linalg.norm(np.diff(np.diff(p.x, n=2, axis=0), axis=0), axis=1) / p.cycle_s ** 3
    assert jump.max() < 3 * lim.j_normal_max


def test_unblended_corner_is_an_exact_stop(model):
    p = plan_path((0.9, 0.0, 0.75), [Lin((1.1, 0.0, 0.75), blend=0.0), Lin((1.1, 0.2, 0.75))], model)
    k = int(np.argmin(np.linalg.norm(p.x - [1.1, 0.0, 0.75], axis=1)))
    assert np.linalg.norm(p.x[k] - [1.1, 0.0, 0.75]) < 1e-4  # goes right into the corner …
    speed = np.linalg.norm(np.diff(p.x, axis=0), axis=1) / p.cycle_s
    assert speed[k - 1] < 0.02 and speed[k] < 0.02  # … and comes to rest there
    assert np.all(p.x[:, 1] >= 0.0) and np.all(p.x[:, 0] <= 1.1 + 1e-12)  # no round-over


def test_circ_passes_through_via_on_its_circle(model):
    start, via, end = np.array([1.0, -0.2, 0.8]), np.array([1.15, 0.0, 0.8]), np.array([1.0, 0.2, 0.8])
    p = plan_path(start, [Circ(via, end)], model)
    # circumcentre of the three points: (c_x, 0, 0.8) with |start − c| = |via − c|
    cx = (via[0] ** 2 - start[0] ** 2 - start[1] ** 2) / (2 * (via[0] - start[0]))
    r = np.linalg.norm(p.x - [cx, 0.0, 0.8], axis=1)
    assert np.ptp(r) < 1e-9
    assert p.x[:, 0].max() == pytest.approx(via[0], abs=2e-4)
    assert np.allclose(p.x[-1], end, atol=1e-12)


def test_orientation_interpolation(model):
    from scipy.spatial.transform import Rotation

    target = (Rotation.from_euler("z", 40, degrees=True) * Rotation.from_matrix(TOOL_DOWN)).as_matrix()
    lim = PlannerLimits(w_max=1.0)
    p = plan_path((1.0, -0.2, 0.8), [Lin((1.0, 0.2, 0.8), orientation=target)], model, limits=lim)
    assert np.allclose(p.R[-1], target, atol=1e-9)
    assert np.allclose(p.R[0], TOOL_DOWN, atol=1e-12)
    ang = Rotation.from_matrix(np.einsum("nji,njk->nik", p.R[:-1], p.R[1:])).magnitude() / p.cycle_s
    assert ang.max() <= 1.0 * (1 + TOL)
    ep, er = fk_residuals(model, p.q, p.x, p.R)
    assert ep.max() < 1e-9 and er.max() < 1e-9


def test_blended_orientation_changes_are_smooth(model):
    from scipy.spatial.transform import Rotation

    down = Rotation.from_matrix(TOOL_DOWN)
    o1 = (Rotation.from_euler("z", 30, degrees=True) * down).as_matrix()
    o2 = (Rotation.from_euler("x", 15, degrees=True) * down).as_matrix()
    moves = [Lin((1.0, 0.0, 0.8), orientation=o1, blend=0.05), Lin((1.1, 0.2, 0.8), orientation=o2, blend=0.05),
             Lin((0.9, 0.3, 0.8))]
    p = plan_path((1.0, -0.3, 0.8), moves, model, cycle_s=CYCLE_FAST_S)
    rel = Rotation.from_matrix(np.einsum("nji,njk->nik", p.R[:-1], p.R[1:])).as_rotvec()
    w = np.einsum("nij,nj->ni", p.R[:-1], rel) / p.cycle_s  # angular velocity, base frame
    assert np.linalg.norm(w, axis=1).max() <= PlannerLimits().w_max * (1 + TOL)
    # no jumps of the angular velocity (the two moves rotate about nearly opposite axes)
    assert np.linalg.norm(np.diff(w, axis=0), axis=1).max() < 0.5
    assert np.allclose(p.R[-1], o2, atol=1e-9)
    ep, er = fk_residuals(model, p.q, p.x, p.R)
    assert ep.max() < 1e-9 and er.max() < 1e-9


def test_four_ms_cycle_gives_the_same_motion(model, paths):
    fast = load_path("reference", model, cycle_s=CYCLE_FAST_S)
    slow = paths["reference"]
    assert fast.cycle_s == CYCLE_FAST_S
    n = min(slow.n, (fast.n + 2) // 3)
    assert np.allclose(fast.x[::3][:n], slow.x[:n], atol=1e-9)
    ep, er = fk_residuals(model, fast.q, fast.x, fast.R)
    assert ep.max() < 1e-9 and er.max() < 1e-9
    qd = np.abs(np.diff(fast.q, axis=0)) / fast.cycle_s
    assert np.all(qd <= model.limits.max_speed * (1 + 1e-3))


# --------------------------------------------------------------------------
# built-in paths and IK
# --------------------------------------------------------------------------
@pytest.mark.parametrize("name", BUILTIN_PATHS)
def test_builtin_paths_ik_round_trip(paths, long_path, model, name):
    p = long_path if name == "long" else paths[name]
    assert p.q.shape == (p.n, 6) and p.x.shape == (p.n, 3) and p.R.shape == (p.n, 3, 3)
    ep, er = fk_residuals(model, p.q, p.x, p.R)
    assert ep.max() < 1e-9 and er.max() < 1e-9


def test_builtin_durations(paths, long_path):
    assert 5.0 <= paths["reference"].n * CYCLE_S <= 8.0
    assert 6.0 <= paths["circles"].n * CYCLE_S <= 10.0
    assert long_path.n == 50_000
    # "circles" runs its circles faster than "reference" its small one
    ref = paths["reference"]
    v_ref = np.linalg.norm(np.diff(ref.x, axis=0), axis=1) / ref.cycle_s
    small = np.linalg.norm(ref.x[1:, :2] - [1.06, 0.05], axis=1) < 0.041
    circ = paths["circles"]
    v_circ = np.linalg.norm(np.diff(circ.x, axis=0), axis=1) / circ.cycle_s
    vertical = np.abs(np.linalg.norm(circ.x[1:, 1:] - [0.05, 0.90], axis=1) - 0.2) < 1e-9
    assert vertical.sum() > 100 and v_circ[vertical].min() > 1.5 * v_ref[small].max()
    # "reference" makes A1 move a lot
    assert np.ptp(paths["reference"].q[:, 0]) > 45 * DEG_TO_RAD


def test_long_is_deterministic_and_mixed():
    a, b = long_program(), long_program()
    assert a == b
    kinds = {m["type"] for m in a["move"]}
    assert kinds == {"LIN", "CIRC", "CIRCLE", "WAIT"}


def test_calibration_poses_and_holds(paths):
    p = paths["calibration"]
    holds = p.meta["holds"]
    assert len(holds) >= 12
    poses = []
    for start, end in holds:
        k0, k1 = round(start / p.cycle_s), round(end / p.cycle_s)
        assert end - start >= 0.9
        assert np.all(p.x[k0:k1 + 1] == p.x[k0]) and np.all(p.q[k0:k1 + 1] == p.q[k0])
        poses.append(p.x[k0])
    poses = np.array(poses)
    assert np.all(np.ptp(poses, axis=0) >= 0.55)
    sv = np.linalg.svd(poses - poses.mean(0), compute_uv=False)
    assert sv[-1] > 0.1 * sv[0]  # not coplanar
    # outside the holds and standstills the robot moves
    assert p.meta["motion_end_s"] > holds[-2][1]


def test_numeric_ik_matches_analytic(paths, model):
    p = paths["reference"]
    assert isinstance(make_solver(model), AnalyticIK)
    q_num = solve_ik(model, p.x, p.R, method="numeric")
    assert np.abs(q_num - p.q).max() < 1e-8
    ep, er = fk_residuals(model, q_num, p.x, p.R)
    assert ep.max() < 1e-9 and er.max() < 1e-9


def test_numeric_planner_for_non_analytic_robots(model):
    moves = [Lin((1.05, 0.1, 0.75)), Circle((1.0, 0.1, 0.75), (0, 0, 1)), Lin((1.05, 0.3, 0.75))]
    a = plan_path((1.05, -0.2, 0.75), moves, model)
    n = plan_path((1.05, -0.2, 0.75), moves, model, ik_method="numeric")
    assert n.meta["ik"] == "NumericIK" and a.meta["ik"] == "AnalyticIK"
    assert n.n == a.n and np.abs(n.q - a.q).max() < 1e-7


def test_ik_configuration_follows_the_seed(model):
    q = np.array([0.3, -1.0, 1.7, 0.4, 0.9, -0.2])
    x, R = model.fk(q)
    assert np.allclose(solve_ik(model, x[None], R, q_seed=q + 0.05)[0], q, atol=1e-10)
    # the flipped wrist (A4 + π, −A5, A6 + π) reaches the same pose; a seed near it selects it
    flip = q + np.array([0, 0, 0, np.pi, 0, np.pi])
    flip[4] = -q[4]
    sol = solve_ik(model, x[None], R, q_seed=flip)[0]
    assert np.allclose(sol, flip, atol=1e-10)


def test_ik_speed_50k(model, long_path):
    import time

    t0 = time.perf_counter()
    q = solve_ik(model, long_path.x, long_path.R)
    assert time.perf_counter() - t0 < 3.0
    assert np.array_equal(q, long_path.q)


# --------------------------------------------------------------------------
# refusals
# --------------------------------------------------------------------------
def test_unreachable_point_is_refused(model):
    with pytest.raises(PathError, match=r"sample \d+ \(t = [\d.]+ s\) in move 2: target out of reach"):
        plan_path((1.0, 0.0, 0.75), [Lin((1.2, 0.0, 0.75)), Lin((1.9, 0.0, 0.75))], model)
    with pytest.raises(PathError, match=r"sample 2 \(t = 0.024 s\): target out of reach"):
        solve_ik(model, np.array([[1.0, 0, 0.7], [1.1, 0, 0.7], [3.0, 0, 0.7]]), TOOL_DOWN, cycle_s=CYCLE_S)


def test_joint_limit_is_refused(tmp_path):
    narrow = robot_file(tmp_path, "[limits]\nlower_deg = [-20.0, -155.0, -130.0, -350.0, -130.0, -350.0]\n"
                                  "upper_deg = [20.0, 35.0, 154.0, 350.0, 130.0, 350.0]\n")
    with pytest.raises(PathError, match=r"sample \d+ \(t = [\d.]+ s\) in move 1: A1 = 20\.\d+° beyond its limit \+20°"):
        plan_path((1.0, -0.1, 0.75), [Lin((1.0, 0.6, 0.75))], narrow)


def test_wrist_singularity_is_refused(model):
    q = np.deg2rad([0.0, -60.0, 100.0, 0.0, 0.0, 0.0])  # A5 = 0: wrist straight
    x0, R0 = model.fk(q)
    with pytest.raises(PathError, match=r"sample \d+ \(t = [\d.]+ s\) in move 1: A[46] would need .* speed limit"):
        plan_path(x0 - [0, 0.1, 0], [Lin(x0 + [0, 0.1, 0])], model, orientation=R0)


def test_too_fast_csv_path_is_refused(tmp_path):
    model = RobotModel.from_params(load_robot("kr6"))
    f = tmp_path / "fast.csv"
    t = np.arange(0, 0.3, CYCLE_S)
    y = np.linspace(-0.4, 0.4, t.size)  # 0.8 m in 0.3 s across A1
    f.write_text("t,x,y,z\n" + "".join(f"{float(a)!r},1.0,{float(b)!r},0.75\n" for a, b in zip(t, y)))
    # with the tool down A1 = atan2(y, x): the first step faster than 156°/s is the one refused
    k = int(np.argmax(np.abs(np.diff(np.arctan2(y, 1.0))) / CYCLE_S > 156 * DEG_TO_RAD)) + 1
    with pytest.raises(PathError, match=rf"fast\.csv: sample {k} \(t = {k * CYCLE_S:.3f} s\): A1 moves at "
                                        r"[\d.]+°/s, beyond its speed limit 156°/s"):
        load_path(f, model)


def test_bad_geometry_names_the_move(model):
    with pytest.raises(PathError, match=r"move 2 \(CIRC\): .*collinear"):
        plan_path((1.0, 0, 0.7), [Lin((1.1, 0, 0.7)), Circ((1.2, 0, 0.7), (1.3, 0, 0.7))], model)
    with pytest.raises(PathError, match=r"move 1 \(CIRCLE\): starts at"):
        plan_path((1.0, 0, 0.7), [Circle((1.0, 0, 0.7), (0, 0, 1), 0.05, 0.0)], model)
    with pytest.raises(PathError, match=r"move 2 \(LIN\): 'to' equals the current position"):
        plan_path((1.0, 0, 0.7), [Lin((1.1, 0, 0.7)), Lin((1.1, 0, 0.7))], model)


# --------------------------------------------------------------------------
# user files
# --------------------------------------------------------------------------
def test_csv_round_trip(tmp_path, paths, model):
    p = paths["circles"]
    f = tmp_path / "circles.csv"
    write_path_csv(p, f)
    with pytest.raises(FileExistsError):
        write_path_csv(p, f)
    back = load_path(f, model)
    assert back.n == p.n
    assert np.abs(back.x - p.x).max() < 1e-9
    assert np.abs(back.q - p.q).max() < 1e-9
    assert np.allclose(back.R, p.R, atol=1e-12)


def test_csv_resampled_and_shifted(tmp_path, paths, model):
    p = paths["reference"]
    f = tmp_path / "coarse.csv"
    t = p.t[::2] + 5.0  # every second sample, starting at 5 s
    rows = "".join(",".join(repr(float(v)) for v in (a, *xyz)) + "\n" for a, xyz in zip(t, p.x[::2]))
    f.write_text("# a comment\nt,x,y,z\n" + rows)
    back = load_path(f, model)
    assert back.meta["time_shift_s"] == 5.0 and back.meta["resampled"]
    n = min(back.n, p.n)
    assert np.abs(back.x[:n] - p.x[:n]).max() < 2e-4  # cubic through the 24 ms samples
    assert np.abs(back.x[:n:2] - p.x[:n:2]).max() < 1e-12  # the given samples themselves are kept


@pytest.mark.parametrize("body, message", [
    ("t,x,y,z\n0,1.0,0.0,0.75\n0.012,1.0,abc,0.75\n", r"bad\.csv: row 3, column 'y': 'abc' is not a number"),
    ("t,x,z\n0,1.0,0.75\n", r"bad\.csv: column 'y' missing; expected the header t,x,y,z"),
    ("t,x,y,z\n0,1.0,0.0,0.75\n0.012,1.0,0.01,0.75\n0.012,1.0,0.02,0.75\n",
     r"bad\.csv: row 4, column 't': t = 0.012 s is not after the previous row's"),
    ("t,x,y,z\n0,1.0,0.0,0.75\n0.012,1.0,0.01\n", r"bad\.csv: row 3: 3 values, the header has 4 columns"),
    ("t,x,y,z,speed\n0,1,0,0.75,1\n", r"bad\.csv: row 1: unknown column 'speed'"),
    ("t,x,y,z,qw,qx,qy,qz\n0,1,0,0.75,0,1,0,0\n0.012,1,0,0.75,0,0,0,0\n",
     r"bad\.csv: row 3, columns qw\.\.qz: zero quaternion"),
    ("t,x,y,z,qw,qx\n0,1,0,0.75,0,1\n", r"bad\.csv: column 'qy' missing"),
    ("t,x,y,z\n0,1.0,0.0,nan\n0.012,1,0,0.75\n", r"bad\.csv: row 2, column 'z': 'nan' is not finite"),
    ("t,x,y,z\n0,2.0,0.0,0.75\n0.012,2.0,0.0,0.75\n", r"bad\.csv: sample 0 \(t = 0.000 s\): target out of reach"),
])
def test_damaged_csv_is_refused(tmp_path, model, body, message):
    f = tmp_path / "bad.csv"
    f.write_text(body)
    with pytest.raises(PathError, match=message):
        load_path(f, model)


TOML_OK = """
name = "demo"
start = [1.05, -0.3, 0.75]
[limits]
v_max = 1.5
blend = 0.01
[[move]]
type = "LIN"
to = [1.05, 0.0, 0.75]
[[move]]
type = "circle"
center = [1.0, 0.0, 0.75]
normal = [0, 0, 1]
[[move]]
type = "CIRC"
via = [0.95, 0.2, 0.8]
to = [0.85, 0.1, 0.8]
blend = 0.0
[[move]]
type = "WAIT"
time = 0.5
[[move]]
type = "LIN"
to = [0.85, -0.2, 0.8]
v_max = 0.5
"""


def test_toml_program_is_planned_like_the_api(tmp_path, model):
    f = tmp_path / "demo.toml"
    f.write_text(TOML_OK)
    p = load_path(f, model)
    moves = [Lin((1.05, 0.0, 0.75)), Circle((1.0, 0.0, 0.75), (0, 0, 1)),
             Circ((0.95, 0.2, 0.8), (0.85, 0.1, 0.8), blend=0.0), Wait(0.5), Lin((0.85, -0.2, 0.8), v_max=0.5)]
    q = plan_path((1.05, -0.3, 0.75), moves, model, limits=PlannerLimits(v_max=1.5, blend=0.01))
    assert p.name == "demo" and p.n == q.n and np.array_equal(p.x, q.x)
    assert len(p.meta["holds"]) == 1
    a, b = p.meta["holds"][0]
    assert 0.45 <= b - a <= 0.5 and p.meta["source"] == str(f)


@pytest.mark.parametrize("edit, message", [
    (lambda s: s.replace('type = "CIRC"', 'type = "ARC"'), r"demo\.toml: move 3: unknown type 'ARC'"),
    (lambda s: s.replace("via = [0.95, 0.2, 0.8]\n", ""), r"demo\.toml: move 3 \(CIRC\): key 'via' missing"),
    (lambda s: s.replace("to = [1.05, 0.0, 0.75]", "to = [1.05, 0.0]"),
     r"demo\.toml: move 1 \(LIN\): 'to' must be 3 numbers \[x, y, z\] in m"),
    (lambda s: s.replace("time = 0.5", "time = -1"), r"demo\.toml: move 4 \(WAIT\): 'time' must be ≥ 0"),
    (lambda s: s.replace("v_max = 0.5", "vmax = 0.5"), r"demo\.toml: move 5 \(LIN\): unknown key 'vmax'"),
    (lambda s: s.replace("v_max = 1.5", "speed = 1.5"), r"demo\.toml: \[limits\] unknown key 'speed'"),
    (lambda s: s.replace("v_max = 1.5", "v_max = 0"), r"demo\.toml: \[limits\] .*'v_max' must be > 0"),
    (lambda s: s.replace("start = [1.05, -0.3, 0.75]", ""), r"demo\.toml: key 'start' missing"),
    (lambda s: s.replace("to = [0.85, 0.1, 0.8]", "to = [0.85, 0.1, \"x\"]"),
     r"demo\.toml: move 3 \(CIRC\): 'to' must be a number"),
    (lambda s: s + "\n[[move]\n", r"demo\.toml: not valid TOML"),
    (lambda s: s.replace("to = [0.85, -0.2, 0.8]", "to = [2.5, -0.2, 0.8]"),
     r"demo\.toml: sample \d+ \(t = [\d.]+ s\) in move 5: target out of reach"),
])
def test_damaged_toml_is_refused(tmp_path, model, edit, message):
    f = tmp_path / "demo.toml"
    f.write_text(edit(TOML_OK))
    with pytest.raises(PathError, match=message):
        load_path(f, model)


def test_unknown_spec_is_refused(tmp_path, model):
    with pytest.raises(PathError, match="unknown; use one of reference, circles, calibration, long"):
        load_path("referenc", model)
    with pytest.raises(PathError, match="path file not found"):
        load_path(tmp_path / "missing.toml", model)
