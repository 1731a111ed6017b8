"""Tests of the static compensation (gear sag and joint zeros from the calibration poses)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from flexpath.conventions import CYCLE_S
from flexpath.learn import TrainSettings, train_twin
from flexpath.learn.feedforward import ControllerError, FeedforwardController
from flexpath.learn.static import RAMP_S, StaticCompensation, StaticFitError, fit_static, ramp_in
from flexpath.measure import Calibration
from flexpath.paths import load_path
from flexpath.robot import RobotModel, load_robot


@pytest.fixture(scope="module")
def kr6():
    return RobotModel.from_params(load_robot("kr6"))


def calibration_poses(model) -> np.ndarray:
    path = load_path("calibration", model, cycle_s=CYCLE_S)
    return np.array([path.q[int(round(0.5 * (a + b) / CYCLE_S))] for a, b in path.meta["holds"]])


def synthetic_calibration(model, kappa, offset, noise_m=0.0, seed=0) -> Calibration:
    """Residuals of an arm whose static error is −J (κ g + o) (+ noise), at the calibration poses."""
    q = calibration_poses(model)
    J = model.jacobians(q)[:, :3, :]
    g = np.array([model.gravity_torque(qq) for qq in q])
    r = -np.einsum("kij,kj->ki", J, g * kappa + offset)
    r += noise_m * np.random.default_rng(seed).standard_normal(r.shape)
    return Calibration(R=np.eye(3), p=np.zeros(3), residuals_m=np.linalg.norm(r, axis=1),
                       pose_residuals_m=r, poses_q_rad=q)


KAPPA = np.array([0.0, 8e-7, 7e-6, 0.0, 0.0, 0.0])  # rad/(N·m): A2 with its balancer, A3
OFFSET = np.array([2e-5, 1.7e-4, 7e-4, 1e-5, -4.4e-4, 0.0])  # rad


def test_fit_recovers_compliance_and_offsets(kr6):
    st = fit_static(synthetic_calibration(kr6, KAPPA, OFFSET, noise_m=5e-6), kr6)
    assert st.quality["kept"]
    np.testing.assert_allclose(st.compliance[1:3], KAPPA[1:3], rtol=0.1)
    np.testing.assert_allclose(st.offset[:5], OFFSET[:5], atol=6e-5)
    assert st.offset[5] == 0.0  # A6's zero: the TCP is on its axis, the poses cannot see it
    assert st.quality["fit_rms_mm"] < 0.2 * st.quality["residual_rms_mm"]
    assert st.quality["leave_one_out_rms_mm"] < 0.3 * st.quality["residual_rms_mm"]


def test_fit_of_noise_is_dropped(kr6):
    st = fit_static(synthetic_calibration(kr6, np.zeros(6), np.zeros(6), noise_m=5e-5, seed=3), kr6)
    assert not st.quality["kept"]
    assert not np.any(st.compliance) and not np.any(st.offset)


def test_fit_needs_the_poses(kr6):
    cal = synthetic_calibration(kr6, KAPPA, OFFSET)
    old = Calibration(R=cal.R, p=cal.p, residuals_m=cal.residuals_m)  # a file written before the poses
    with pytest.raises(StaticFitError, match="no joint angles of its poses"):
        fit_static(old, kr6)
    few = Calibration(R=cal.R, p=cal.p, pose_residuals_m=cal.pose_residuals_m[:5], poses_q_rad=cal.poses_q_rad[:5])
    with pytest.raises(StaticFitError, match="needs at least 8"):
        fit_static(few, kr6)


def test_ramp_starts_at_zero_over_the_standstill():
    q = np.zeros((100, 6))
    q[30:, 1] = np.linspace(1e-3, 0.1, 70)
    w = ramp_in(q, CYCLE_S)
    assert w[0] == 0.0 and np.all(np.diff(w) >= 0) and np.all(w[30:] == 1.0)
    moving = np.cumsum(np.ones((100, 6)), axis=0) * 1e-3
    w = ramp_in(moving, CYCLE_S)
    k = int(round(RAMP_S / CYCLE_S))
    assert w[0] == 0.0 and w[k - 1] < 1.0 and np.all(w[k:] == 1.0)


def test_controller_applies_and_stores_the_static_part(kr6, tmp_path):
    st = StaticCompensation(compliance=KAPPA, offset=OFFSET, quality={"kept": True})
    ctrl = FeedforwardController(cycle_s=CYCLE_S, n_d=15, r=np.zeros((15, 6)), static=st)
    assert not ctrl.is_standard
    path = load_path("reference", kr6, cycle_s=CYCLE_S)
    qc = ctrl.apply(path.q, limits=kr6.limits, kinematics=kr6)
    np.testing.assert_array_equal(qc[0], path.q[0])  # the robot stands at q_d(0)
    g = np.array([kr6.gravity_torque(q) for q in path.q[-5:]])
    np.testing.assert_allclose(qc[-5:] - path.q[-5:], g * KAPPA + OFFSET, atol=1e-12)
    with pytest.raises(ControllerError, match="pass kinematics="):
        ctrl.apply(path.q, limits=kr6.limits)
    f = ctrl.save(tmp_path / "c.json")
    doc = json.loads(f.read_text())
    assert doc["version"] == 4 and doc["static"]["feature"] == "gravity_torque"
    back = FeedforwardController.load(f)
    np.testing.assert_array_equal(back.static.compliance, KAPPA)
    np.testing.assert_array_equal(back.apply(path.q, limits=kr6.limits, kinematics=kr6), qc)
    doc["version"] = 3
    (tmp_path / "v3.json").write_text(json.dumps(doc))
    with pytest.raises(ControllerError, match="'static' is set but version 3"):
        FeedforwardController.load(tmp_path / "v3.json")
    doc["version"] = 4
    doc["static"]["offset_rad"] = [0.0] * 5
    (tmp_path / "bad.json").write_text(json.dumps(doc))
    with pytest.raises(ControllerError, match="static.offset_rad"):
        FeedforwardController.load(tmp_path / "bad.json")


def test_calibration_file_keeps_the_poses(kr6, tmp_path):
    cal = synthetic_calibration(kr6, KAPPA, OFFSET)
    cal.to_toml(tmp_path / "t.toml")
    back = Calibration.from_toml(tmp_path / "t.toml")
    np.testing.assert_allclose(back.pose_residuals_m, cal.pose_residuals_m)
    np.testing.assert_allclose(back.poses_q_rad, cal.poses_q_rad)
    old = Calibration(R=cal.R, p=cal.p, residuals_m=cal.residuals_m)
    old.to_toml(tmp_path / "old.toml")
    assert "poses" not in (tmp_path / "old.toml").read_text()
    assert Calibration.from_toml(tmp_path / "old.toml").poses_q_rad.shape == (0, 6)
    text = (tmp_path / "t.toml").read_text().replace("q_rad = [", "q_rad = [[1.0, 2.0], ", 1)
    (tmp_path / "bad.toml").write_text(text)
    with pytest.raises(ValueError, match="poses.q_rad"):
        Calibration.from_toml(tmp_path / "bad.toml")


def test_twin_training_compensates_the_static_error():
    """The corners path (exact stops) is mostly static error: trained on reference, with and without."""
    from flexpath.evaluate.compare import compare

    on, _ = train_twin("kr6", "reference", seed=0)
    off, _ = train_twin("kr6", "reference", seed=0, settings=TrainSettings(static=False))
    assert on.controller.static is not None and off.controller.static is None
    q = on.controller.static.quality
    assert q["kept"] and q["poses"] == 14 and q["leave_one_out_rms_mm"] < 0.5 * q["residual_rms_mm"]
    red_on = compare(on.controller, "kr6", "corners", seed=100).reduction["desired_arm"]
    red_off = compare(off.controller, "kr6", "corners", seed=100).reduction["desired_arm"]
    assert red_on > red_off + 0.10, (red_on, red_off)
