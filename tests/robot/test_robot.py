"""Robot parameters, kinematics and the elastic simulator."""

from __future__ import annotations

import numpy as np
import pytest

from flexpath.conventions import DEG_TO_RAD
from flexpath.robot.model import RobotModel, dh_transform
from flexpath.robot.params import RobotSpecError, load_robot
from flexpath.twin.dynamics import (
    gear_deflection,
    mastering_offset,
    motor_angles,
    net_gravity,
    simulate,
    static_equilibrium,
    wrist_coupling,
)


@pytest.fixture(scope="module")
def kr6():
    p = load_robot("kr6")
    return p, RobotModel.from_params(p)


def _dh_fk(p, q):
    kin = p.section("kinematics")
    T = np.eye(4)
    for i in range(6):
        theta = kin["sign"][i] * q[i] + kin["offset_deg"][i] * DEG_TO_RAD
        T = T @ dh_transform(theta, kin["d"][i], kin["a"][i], kin["alpha_deg"][i] * DEG_TO_RAD)
    tool = np.eye(4)
    tool[:3, 3] = kin["tool"]
    return T @ tool


@pytest.mark.parametrize("q_deg", [
    [0, -90, 90, 0, 0, 0], [0, -90, 90, 0, 90, 0], [30, -60, 100, 20, 50, -40],
    [-120, -20, 40, 170, -100, 300], [10, -150, 150, -300, 120, 5],
])
def test_kinematics_match_hand_computed_dh(kr6, q_deg):
    p, m = kr6
    q = np.asarray(q_deg, float) * DEG_TO_RAD
    x, R = m.fk(q)
    T = _dh_fk(p, q)
    np.testing.assert_allclose(x, T[:3, 3], atol=1e-12)
    np.testing.assert_allclose(R, T[:3, :3], atol=1e-12)


def test_home_pose_is_the_kuka_l_pose(kr6):
    # A2 = -90 (upper arm up), A3 = +90 (forearm forward): TCP ahead at elbow height
    _, m = kr6
    x, _ = m.fk(np.array([0, -90, 90, 0, 0, 0]) * DEG_TO_RAD)
    np.testing.assert_allclose(x, [0.26 + 0.67 + 0.115 + 0.1, 0.0, 0.675 + 0.68 - 0.035], atol=1e-12)


def test_jacobian_matches_finite_differences(kr6):
    _, m = kr6
    q = np.array([20, -50, 95, 10, 60, -30]) * DEG_TO_RAD
    J = m.jacobian(q)
    eps = 1e-7
    for j in range(6):
        dq = np.zeros(6)
        dq[j] = eps
        fd = (m.fk(q + dq)[0] - m.fk(q - dq)[0]) / (2 * eps)
        np.testing.assert_allclose(J[:3, j], fd, atol=1e-7)
    np.testing.assert_allclose(m.jacobians(q[None])[0], J, atol=1e-12)


def test_static_hold_deflects_by_the_gear_law(kr6):
    p, m = kr6
    p = p.updated({"noise": {"disturbance_torque": [0.0] * 6, "encoder_noise_counts": 0.0}})
    K = p.arr("joints", "gear_stiffness")
    q_c = np.array([0, -60, 100, 0, 50, 0]) * DEG_TO_RAD
    N = 150  # 1.8 s at rest
    res = simulate(p, m, np.tile(q_c, (N, 1)), 0.012, rng=np.random.default_rng(1))
    q_arm = res.q_arm[-1]
    theta = res.theta[-1]
    tau = net_gravity(m, p, q_arm)
    # the kr6's wrist motors are coupled, q = C θ: the gears twist by θ − C⁻¹ q and carry Cᵀ τ
    C, _ = wrist_coupling(p)
    np.testing.assert_allclose(theta - np.linalg.solve(C, q_arm), gear_deflection(p, C.T @ tau),
                               rtol=2e-3, atol=1e-6)  # ~ 2 counts
    # the default kr6's gears stiffen with torque: below the knee (A2, A3 here) they are softer than
    # gear_stiffness, the tangent stiffness at the knee, and sag more than τ / K
    assert np.all(np.abs(tau[1:3]) < p.arr("joints", "stiffness_knee_torque")[1:3])
    assert np.all(np.abs(theta - q_arm)[1:3] > 1.2 * np.abs(tau / K)[1:3])
    # the A2 and A3 gears carry load, so they really deflect
    assert abs(theta[1] - q_arm[1]) > 1e-4 and abs(theta[2] - q_arm[2]) > 1e-4
    # the robot stands still where it was commanded (measured, up to noise)
    np.testing.assert_allclose(res.q_motor[-1], q_c, atol=5 * p.encoder_resolution.max())


def test_encoder_readings_are_quantised(kr6):
    p, m = kr6
    q_c = np.array([0, -60, 100, 0, 50, 0]) * DEG_TO_RAD
    res = simulate(p, m, np.tile(q_c, (20, 1)), 0.012, rng=np.random.default_rng(2))
    counts = motor_angles(p, res.q_motor) / p.encoder_resolution  # the encoders count the motors' turns
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)


def test_mastering_absorbs_static_deflection_at_the_mastering_pose(kr6):
    p, m = kr6
    q_m = p.arr("kinematics", "mastering_deg") * DEG_TO_RAD
    theta = motor_angles(p, q_m) - mastering_offset(m, p)  # motor angle whose reading is q_m
    q = static_equilibrium(m, p, theta)
    np.testing.assert_allclose(q, q_m, atol=1e-9)


def test_variant_is_deterministic_and_within_tolerances():
    base = load_robot("kr6")
    a, b, c = load_robot("kr6:variant=7"), load_robot("kr6:variant=7"), load_robot("kr6:variant=8")
    assert a.to_toml() == b.to_toml()
    assert a.to_toml() != c.to_toml()
    K0, K = base.arr("joints", "gear_stiffness"), a.arr("joints", "gear_stiffness")
    assert np.all(np.abs(K / K0 - 1) <= 0.15) and np.any(np.abs(K / K0 - 1) > 0.01)
    d0, d = base.arr("kinematics", "d"), a.arr("kinematics", "d")
    assert np.all(np.abs(d - d0) <= 0.0005)
    assert np.all(np.abs(a.encoder_offset) <= 0.01 * DEG_TO_RAD)
    assert a.nominal() is not None and a.nominal().name == "kr6"


def test_user_toml_overrides_a_subset(tmp_path):
    f = tmp_path / "soft.toml"
    f.write_text('base = "kr6"\n[joints]\ngear_stiffness = [5e4, 8e4, 4.5e4, 7.5e3, 6e3, 4e3]\n'
                 'gear_damping = [60, 80, 45, 6, 5, 3]\n')
    p = load_robot(str(f))
    np.testing.assert_allclose(p.arr("joints", "gear_stiffness")[0], 5e4)
    assert p.arr("joints", "motor_inertia")[0] == load_robot("kr6").arr("joints", "motor_inertia")[0]
    assert p.name == "soft"
    p7 = load_robot(f"{f}:variant=3")
    assert p7.arr("joints", "gear_stiffness")[0] != 5e4


@pytest.mark.parametrize("text, needle", [
    ('base = "kr6"\n[joints]\ngear_stiffness = [1, 2, 3]\n', "joints.gear_stiffness"),
    ('base = "kr6"\n[joints]\nstiffness = [1, 2, 3, 4, 5, 6]\n', "unknown key 'joints.stiffness'"),
    ('base = "kr9"\n', "base = 'kr9' is unknown"),
    ('base = "kr6"\n[joints]\ngear_stiffness = [1, 2, 3, 4, 5, -6]\n', "must be > 0"),
    ('base = "kr6"\nurdf = "missing.urdf"\n', "missing.urdf"),
    ('base = "kr6"\n[joints\n', "not valid TOML"),
    ('base = "kr6"\n[inertia]\nmass = [58, 42, 38, 9, 3, -0.6]\n', "'inertia.mass' must be > 0"),
    ('base = "kr6"\n[inertia]\nmass = [58, 42, 0, 9, 3, 0.6]\n', "'inertia.mass' must be > 0"),
    ('base = "kr6"\n[inertia]\nradius = [0.16, -0.09, 0.11, 0.06, 0.05, 0.04]\n', "'inertia.radius' must be ≥ 0"),
    ('base = "kr6"\n[inertia]\npayload_mass = -6.0\n', "'inertia.payload_mass' must be ≥ 0"),
    ('base = "kr6"\n[inertia]\npayload_size = -0.1\n', "'inertia.payload_size' must be ≥ 0"),
])
def test_bad_robot_files_are_refused_naming_file_and_key(tmp_path, text, needle):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(RobotSpecError) as exc:
        load_robot(str(f))
    assert needle in str(exc.value) and "bad.toml" in str(exc.value)


def test_an_unphysical_link_inertia_names_the_file_and_link():
    """Past the file checks (e.g. parameters built in code), Pinocchio's refusal names the link."""
    import copy

    from flexpath.robot.params import RobotParams

    p = load_robot("kr6")
    data = copy.deepcopy(p.data)
    data["inertia"]["mass"][3] = -9.0
    with pytest.raises(RobotSpecError, match=r"arm\.toml: the inertia of link A4 is not physical"):
        RobotModel.from_params(RobotParams(name="arm", data=data, source="arm.toml"))


@pytest.mark.parametrize("spec", ["kr7", "kr6:variant=x", "kr6:seed=1", "nofile.toml"])
def test_bad_specs_are_refused(spec):
    with pytest.raises(RobotSpecError):
        load_robot(spec)


def test_urdf_robot_matches_dh_model(tmp_path, kr6):
    """A URDF written from the DH model gives the same kinematics."""
    import pinocchio as pin

    p, m = kr6
    urdf = tmp_path / "arm.urdf"
    links, joints = ['<link name="base"/>'], []
    parent = "base"
    for i in range(1, 7):
        jm = m.model.jointPlacements[i]
        rpy = pin.rpy.matrixToRpy(jm.rotation)
        inert = m.model.inertias[i]
        I = inert.inertia
        links.append(
            f'<link name="l{i}"><inertial><origin xyz="{" ".join(map(repr, inert.lever.tolist()))}"/>'
            f'<mass value="{float(inert.mass)!r}"/><inertia ixx="{float(I[0,0])!r}" ixy="{float(I[0,1])!r}" ixz="{float(I[0,2])!r}" '
            f'iyy="{float(I[1,1])!r}" iyz="{float(I[1,2])!r}" izz="{float(I[2,2])!r}"/></inertial></link>')
        joints.append(
            f'<joint name="A{i}" type="revolute"><parent link="{parent}"/><child link="l{i}"/>'
            f'<origin xyz="{" ".join(map(repr, jm.translation.tolist()))}" rpy="{" ".join(map(repr, rpy.tolist()))}"/>'
            f'<axis xyz="0 0 1"/><limit lower="-6" upper="6" effort="1000" velocity="10"/></joint>')
        parent = f"l{i}"
    fl = m.model.frames[m.model.getFrameId("flange")].placement
    links.append('<link name="tool0"/>')
    rpy = pin.rpy.matrixToRpy(fl.rotation)
    joints.append(f'<joint name="tool0_joint" type="fixed"><parent link="l6"/><child link="tool0"/>'
                  f'<origin xyz="{" ".join(map(repr, fl.translation.tolist()))}" rpy="{" ".join(map(repr, rpy.tolist()))}"/></joint>')
    urdf.write_text('<robot name="arm">' + "".join(links + joints) + "</robot>")
    f = tmp_path / "urdf_robot.toml"
    f.write_text('base = "kr6"\nurdf = "arm.urdf"\n')
    pu = load_robot(str(f))
    mu = RobotModel.from_params(pu)
    q = np.array([30, -60, 100, 20, 50, -40]) * DEG_TO_RAD
    np.testing.assert_allclose(mu.fk(q)[0], m.fk(q)[0], atol=1e-9)
    np.testing.assert_allclose(mu.fk(q)[1], m.fk(q)[1], atol=1e-9)


def test_the_rsi_rate_bound_never_takes_a_larger_share_of_a_joints_speed_than_on_the_kr6():
    from flexpath.robot.derive import LearningScales, learning_scales

    assert np.array_equal(learning_scales("kr6").correction_rate_deg_s, np.full(6, 50.0))
    # a slow arm (36 °/s joints) with a 2.5° correction limit: 10 × limit would be 25 °/s
    slow = LearningScales(correction=(2.5,) * 6, joint_speed=(36.0,) * 3 + (48.0,) * 3)
    rate = slow.correction_rate_deg_s
    assert np.allclose(rate, np.r_[np.full(3, 36.0), np.full(3, 48.0)] * 50.0 / 156.0)
    assert np.all(rate / np.asarray(slow.joint_speed) <= 50.0 / 156.0 + 1e-12)


@pytest.mark.parametrize("bad", ["5", True, [1.0, 2.0], [[5.0] * 6], None, [5.0] * 7])
def test_a_per_joint_limit_takes_one_number_or_six(bad):
    from flexpath.robot.limits import per_joint_limit

    with pytest.raises(ValueError, match="sidecar: "):
        per_joint_limit(bad, "sidecar")
    assert np.array_equal(per_joint_limit(5, "x"), np.full(6, 5.0))

