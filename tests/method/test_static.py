"""Tests of the static compensation (gear sag and joint zeros from the calibration poses)."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from flexpath.conventions import CYCLE_S
from flexpath.training.settings import TrainSettings
from flexpath.studies.twin import train_twin
from flexpath.method.feedforward import ControllerError
from flexpath.controller.feedforward import FeedforwardController
from flexpath.method.static import RAMP_S, StaticCompensation, StaticFitError, fit_static, ramp_in
from flexpath.method.calibration import Calibration
from flexpath.paths import load_path
from flexpath.robot.model import RobotModel
from flexpath.robot.params import load_robot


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
    assert doc["version"] == 4 and doc["static"]["feature"] == "gravity_torque+placements"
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
    from flexpath.studies.compare import compare

    on, _ = train_twin("kr6", "reference", seed=0)
    off, _ = train_twin("kr6", "reference", seed=0, settings=TrainSettings(static=False))
    assert on.controller.static is not None and off.controller.static is None
    q = on.controller.static.quality
    assert q["kept"] and q["poses"] == 14 and q["leave_one_out_rms_mm"] < 0.5 * q["residual_rms_mm"]
    red_on = compare(on.controller, "kr6", "corners", seed=100).reduction["desired_arm"]
    red_off = compare(off.controller, "kr6", "corners", seed=100).reduction["desired_arm"]
    assert red_on > red_off + 0.10, (red_on, red_off)


def test_placement_sensitivities_are_the_tcp_derivatives(kr6):
    """Each link length's column is d x_tcp / d length (finite differences on the Pinocchio model)."""
    q = calibration_poses(kr6)[:3]
    S = kr6.placement_sensitivities(q)
    labels = kr6.placement_labels()
    assert labels == ["A2.x", "A2.z", "A3.x", "A4.y", "A5.z", "tcp.z"]  # a1, d1, a2, a3, d4, d6 + tool
    m = kr6.model
    for i, lab in enumerate(labels[:-1]):
        j, c = int(lab[1]), "xyz".index(lab[-1])
        t = m.jointPlacements[j].translation.copy()
        x0 = kr6.fk_many(q)
        m.jointPlacements[j].translation = t + 1e-6 * np.eye(3)[c]
        x1 = kr6.fk_many(q)
        m.jointPlacements[j].translation = t
        np.testing.assert_allclose((x1 - x0) / 1e-6, S[:, i], atol=1e-6)


def test_full_model_recovers_a_units_link_lengths(kr6):
    """Residuals of link-length errors (after a registration) are explained by the full model only."""
    from flexpath.method.registration import register_frames

    q = calibration_poses(kr6)
    beta = np.array([4e-4, 0.0, 3e-4, -2e-4, -4e-4, 2e-4])
    x_enc = kr6.fk_many(q)
    x_true = x_enc + np.einsum("kli,l->ki", kr6.placement_sensitivities(q), beta)
    reg = register_frames(x_true, x_enc)
    cal = Calibration(R=reg.R, p=reg.p, pose_residuals_m=reg.pose_residuals_m, poses_q_rad=q)
    joints = fit_static(cal, kr6)
    full = fit_static(cal, kr6, model="full")
    assert full.quality["model"] == "full" and full.quality["kept"]
    assert full.quality["leave_one_out_rms_mm"] < 0.1 * full.quality["residual_rms_mm"]
    assert joints.quality["leave_one_out_rms_mm"] > 3 * full.quality["leave_one_out_rms_mm"]
    # the compensated commands put the (registered) arm on the encoder TCP at poses it did not see
    path = load_path("reference", kr6, cycle_s=CYCLE_S)
    k = np.arange(400, path.n, 40)  # after the ramp-in of the initial standstill
    qd = np.vstack([path.q[:1], path.q[k]])
    dq = full.offsets(path.q, kr6, CYCLE_S)[k]
    x_arm = (kr6.fk_many(qd[1:] + dq) + np.einsum("kli,l->ki", kr6.placement_sensitivities(qd[1:] + dq), beta))
    err = x_arm @ reg.R.T + reg.p - kr6.fk_many(qd[1:])
    before = (kr6.fk_many(qd[1:]) + np.einsum("kli,l->ki", kr6.placement_sensitivities(qd[1:]), beta)) @ reg.R.T \
        + reg.p - kr6.fk_many(qd[1:])
    assert np.sqrt(np.mean(np.sum(err**2, 1))) < 0.1 * np.sqrt(np.mean(np.sum(before**2, 1)))


def test_a_unit_runs_the_controller_with_its_own_calibration(tmp_path, capsys):
    """The weakest unit of the 20-robot fleet: the nominal controller, then with the unit's own static run."""
    from flexpath.cli.main import main
    from flexpath.studies.compare import compare

    res, _ = train_twin("kr6", "reference", seed=0)
    ctrl = res.controller
    plain = compare(ctrl, "kr6:variant=1014", "reference", seed=100)
    unit = compare(ctrl, "kr6:variant=1014", "reference", seed=100, unit_calibration="twin")
    assert unit.standard.desired_arm.rms_mm == plain.standard.desired_arm.rms_mm  # the same standard run
    assert plain.reduction["desired_arm"] < 0.65 and unit.reduction["desired_arm"] > 0.80
    kin = RobotModel.from_params(load_robot("kr6"))
    noise = synthetic_calibration(kin, np.zeros(6), np.zeros(6), noise_m=5e-5, seed=1)
    dropped = ctrl.for_unit(noise, kin)  # a calibration that explains nothing: no static compensation at all
    assert dropped.static is None and not dropped.trained_on["unit_calibration"]["kept"]
    np.testing.assert_array_equal(dropped.r, ctrl.r)
    old = Calibration(R=np.eye(3), p=np.zeros(3))
    with pytest.raises(ControllerError, match="unit calibration: the calibration has no joint angles"):
        ctrl.for_unit(old, kin)
    f = tmp_path / "c.json"
    ctrl.save(f)
    assert main(["evaluate", "--controller", str(f), "--robot", "kr6:variant=1014", "--path", "reference",
                 "--seed", "100", "--unit-calibration", "twin", "--json", "-"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["reduction"]["desired_arm"] == pytest.approx(unit.reduction["desired_arm"], abs=1e-9)


def test_export_for_a_unit_from_its_calibration_files(tmp_path, capsys):
    """A cell's way: the unit's static run → flexpath calibrate → export with --unit-calibration → import."""
    from flexpath.cli.main import main
    from flexpath.records import load_h5
    from flexpath.evaluate.metrics import path_metrics

    res, _ = train_twin("kr6", "reference", seed=0)
    ctrl = tmp_path / "c.json"
    res.controller.save(ctrl)
    d = str(tmp_path)
    cell = ["--robot", "kr6:variant=1014", "--seed", "5"]
    assert main(["export", "--standard", "--path", "calibration", "--out", f"{d}/cal.csv"]) == 0
    assert main(["simulate", "--commands", f"{d}/cal.csv", *cell, "--out-joints", f"{d}/cj.csv",
                 "--out-tracker", f"{d}/ct.csv"]) == 0
    assert main(["calibrate", "--tracker", f"{d}/ct.csv", "--joints", f"{d}/cj.csv", "--out", f"{d}/unit.toml"]) == 0
    assert Calibration.from_toml(f"{d}/unit.toml").poses_q_rad.shape == (14, 6)
    errs = {}
    for name, extra in (("nominal", []), ("unit", ["--unit-calibration", f"{d}/unit.toml"])):
        assert main(["export", "--controller", str(ctrl), "--path", "reference", *extra,
                     "--out", f"{d}/{name}.csv"]) == 0
        side = json.loads((tmp_path / f"{name}.meta.json").read_text())
        assert ("unit_calibration" in json.dumps(side)) == (name == "unit")
        assert side["controller"]["sha256"] == hashlib.sha256(ctrl.read_bytes()).hexdigest()  # the file's
        if name == "unit":  # … and which calibration refitted the embedded controller
            assert side["controller"]["unit_calibration"] == {
                "file": "unit.toml", "sha256": hashlib.sha256((tmp_path / "unit.toml").read_bytes()).hexdigest()}
        assert main(["simulate", "--commands", f"{d}/{name}.csv", *cell, "--out-joints", f"{d}/{name}_j.csv",
                     "--out-tracker", f"{d}/{name}_t.csv"]) == 0
        assert main(["import", "--commands", f"{d}/{name}.csv", "--joints", f"{d}/{name}_j.csv", "--tracker",
                     f"{d}/{name}_t.csv", "--calibration", f"{d}/unit.toml", "--out", f"{d}/{name}.h5"]) == 0
        errs[name] = path_metrics(load_h5(f"{d}/{name}.h5")).desired_external.rms_mm
    capsys.readouterr()
    assert errs["unit"] < 0.5 * errs["nominal"], errs  # measured by the tracker: 0.327 → 0.126 mm


def test_the_ramp_spreads_the_static_part_over_at_least_ramp_s():
    q = np.zeros((100, 6))
    q[2:, 1] = np.linspace(1e-3, 0.1, 98)  # a standstill of two cycles only
    w = ramp_in(q, CYCLE_S)
    k = int(round(RAMP_S / CYCLE_S))
    assert w[0] == 0.0 and np.all(np.diff(w[: k + 1]) > 0) and np.max(np.diff(w)) < 2.5 / k


def test_near_a_singularity_the_cartesian_terms_stay_small(kr6):
    """The arm stretched (A3 close to its singular angle): 0.5 mm of unit geometry is not degrees of command."""
    st = StaticCompensation(compliance=np.zeros(6), offset=np.zeros(6), frame=[5e-4, 0, 0, 0, 0, 0])
    scan = calibration_poses(kr6)[:1].repeat(2001, axis=0)
    scan[:, 2] = np.linspace(-3.0, 3.0, 2001)
    sigma = np.linalg.svd(kr6.jacobians(scan)[:, :3, :3], compute_uv=False)[:, -1]
    a3_sing = scan[np.argmin(sigma), 2]  # the main axes' position Jacobian is singular here (arm stretched)
    assert sigma.min() < 1e-2
    q = scan[:1].repeat(40, axis=0)
    q[:, 2] = a3_sing + np.linspace(-0.05, 0.05, 40)
    d = st.offsets(np.vstack([q[:1], q]), kr6, CYCLE_S)[1:] / ramp_in(np.vstack([q[:1], q]), CYCLE_S)[1:, None]
    assert np.all(np.isfinite(d)) and np.abs(d).max() < np.deg2rad(0.2), np.rad2deg(np.abs(d).max())


def test_offline_training_keeps_no_static_when_told(kr6):
    """train_records with static off or in internal mode does not carry the run's static compensation."""
    from flexpath.training.driver import learn_step
    from flexpath.twin.plant import TwinPlant

    plant = TwinPlant("kr6", seed=2)
    path = load_path("reference", plant.nominal_model, cycle_s=CYCLE_S)
    st = StaticCompensation(compliance=KAPPA, offset=OFFSET)
    ran = FeedforwardController(cycle_s=CYCLE_S, n_d=15, r=np.zeros((15, 6)), static=st,
                                trained_on={"robot_type": plant.params.type_id})
    qc = ran.apply(path.q, limits=plant.params.limits, kinematics=plant.nominal_model)
    rec = plant.run(path, qc)
    for static, carried in (("run", True), (None, False)):
        out = learn_step(path, plant.nominal_model, rec, settings=TrainSettings(mode="internal"),
                         id_runs=((qc, rec.q_motor),), current=ran, static=static)
        assert (out.controller.static is not None) == carried


def test_offsets_are_kept_for_the_same_path_and_recomputed_for_another(kr6):
    """Training asks for the offsets of one path several times: the repeats come from the cache, equal to a
    fresh computation; another path, compensation or kinematics object is computed anew."""
    from flexpath.method import static as st

    comp = StaticCompensation(compliance=KAPPA, offset=OFFSET, placements={"A2.x": 3e-4}, frame=np.full(6, 1e-5))
    path = load_path("reference", kr6, cycle_s=CYCLE_S)
    st._CACHE.clear()
    first = comp.offsets(path.q, kr6, CYCLE_S)
    first[:] = 0.0  # the caller's copy: changing it must not change what the cache gives next
    again = comp.offsets(path.q, kr6, CYCLE_S)
    assert len(st._CACHE) == 1 and np.abs(again).max() > 1e-5
    np.testing.assert_array_equal(again, comp._offsets(path.q, kr6, CYCLE_S))
    other = StaticCompensation(compliance=KAPPA, offset=2 * OFFSET, placements={"A2.x": 3e-4}, frame=np.full(6, 1e-5))
    assert not np.allclose(other.offsets(path.q, kr6, CYCLE_S), again)
    circles = load_path("circles", kr6, cycle_s=CYCLE_S)
    np.testing.assert_array_equal(comp.offsets(circles.q, kr6, CYCLE_S), comp._offsets(circles.q, kr6, CYCLE_S))
    variant = RobotModel.from_params(load_robot("kr6:variant=3"))  # another kinematics object: computed on it
    np.testing.assert_array_equal(comp.offsets(path.q, variant, CYCLE_S), comp._offsets(path.q, variant, CYCLE_S))
    assert not np.array_equal(comp.offsets(path.q, variant, CYCLE_S), again)
    assert len(st._CACHE) == st._CACHE_SIZE
