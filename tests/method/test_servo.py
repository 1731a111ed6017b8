"""The servo model (flexpath.method.servo): identified from one run, checked against the twin's own controller."""

from __future__ import annotations

import json

import numpy as np
import pytest

from flexpath.conventions import CYCLE_S
from flexpath.method.excitation import excitation
from flexpath.controller.feedforward import FeedforwardController
from flexpath.controller.fileformat import FORMAT_VERSION_SERVO
from flexpath.method.feedforward import ControllerError
from flexpath.method.servo import TERMS, ServoModel, ServoModelError, identify_servo, load_torque
from flexpath.paths import load_path
from flexpath.twin.plant import TwinPlant


@pytest.fixture(scope="module")
def run():
    """One run of ``reference`` on the twin with the 0.5–6 Hz training excitation, and its servo model."""
    plant = TwinPlant("kr6", seed=4)
    kin = plant.nominal_model
    path = load_path("reference", kin)
    q_c = path.q + excitation(path.n, CYCLE_S, rng=np.random.default_rng(4))
    rec = plant.run(path, q_c)
    servo = identify_servo(q_c, rec.q_motor, load_torque(kin, rec.q_motor, CYCLE_S), CYCLE_S)
    return {"plant": plant, "kin": kin, "path": path, "q_c": q_c, "rec": rec, "servo": servo}


def test_identification_finds_the_twins_own_loop_gains(run):
    """The twin's controller (robot file: K_p = 50 1/s, ω_i = 12 rad/s) is never read by the identification."""
    params = run["plant"].params
    kp, wi = params.arr("controller", "position_gain"), params.arr("controller", "velocity_integral")
    par, ok = run["servo"].parameters(), run["servo"].identified
    assert ok.all()  # A4 stands still on reference; the excitation alone moves it
    main = [0, 1, 2]
    np.testing.assert_allclose(np.array(par["position_gain_1_s"])[main], kp[main], rtol=0.1)
    np.testing.assert_allclose(np.array(par["integral_rad_s"])[main], wi[main], rtol=0.2)
    # the load gain b = 1 / (K_p J ω_v), J the motor plus the link inertia the loop was tuned for
    J = params.arr("joints", "motor_inertia") + np.asarray(run["plant"].dynamics.link_inertia)
    b = 1.0 / (kp * J * params.arr("controller", "velocity_bandwidth"))
    np.testing.assert_allclose(np.array(par["load_gain_rad_per_nm"])[main], b[main], rtol=0.35)
    q = run["servo"].quality
    assert all(f < 0.15 * e for f, e in zip(q["fit_rms_rad"], q["error_rms_rad"]))  # A4 0.10, the others ≤ 0.02


def test_the_inverse_solves_the_models_relation_exactly(run):
    servo, kin = run["servo"], run["kin"]
    th = run["path"].q
    load = load_torque(kin, th, CYCLE_S)
    q_c = servo.inverse(th, load)
    # y(k) = q_ref(t_k) − θ(k) with q_ref(t_k) = q_c(k−1) must satisfy the identified relation
    y = np.vstack([th[:1], q_c[:-1]]) - th
    v = np.gradient(th, CYCLE_S, axis=0)
    a = np.gradient(v, CYCLE_S, axis=0)
    c = servo.coef
    rhs = (c[:, 0] * v + c[:, 1] * np.cumsum(y, axis=0) * CYCLE_S + c[:, 2] * (th - th[0]) + c[:, 3] * a
           + c[:, 4] * (load - load[0]) + c[:, 5] * np.tanh(v / 2e-3))
    np.testing.assert_allclose(y[1:], rhs[1:], rtol=0, atol=1e-12)
    # a joint the model does not hold (all its coefficients 0): the wanted angle, one cycle ahead
    coef = servo.coef.copy()
    coef[3] = 0.0
    partial = ServoModel(cycle_s=CYCLE_S, coef=coef)
    assert partial.identified.tolist() == [True, True, True, False, True, True]
    q_p = partial.inverse(th, load)
    np.testing.assert_array_equal(q_p[:-1, 3], th[1:, 3])
    np.testing.assert_array_equal(q_p[:, [0, 1, 2, 4, 5]], q_c[:, [0, 1, 2, 4, 5]])


def test_its_commands_make_the_twins_motors_follow_another_path(run):
    """Identified on reference, inverted along circles: the motors follow far better than with q_c = θ_d."""
    plant, kin, servo = TwinPlant("kr6", seed=9), run["kin"], run["servo"]
    path = load_path("circles", kin)
    theta_d = path.q
    err = {}
    for what, q_c in (("plain", theta_d), ("servo", servo.inverse(theta_d, load_torque(kin, theta_d, CYCLE_S)))):
        rec = plant.run(path, q_c)
        err[what] = np.sqrt(np.mean((rec.q_motor - theta_d) ** 2, axis=0))
    assert np.all(err["servo"] < 0.15 * err["plain"]), err


def test_a_controller_with_a_servo_model_is_written_as_version_6_and_edited_files_are_refused(run, tmp_path):
    ctrl = FeedforwardController(cycle_s=CYCLE_S, n_d=15, r=np.zeros((15, 6)), servo=run["servo"],
                                 trained_on={"robot_type": run["plant"].params.type_id})
    assert not ctrl.is_standard and ctrl.structure[-1]
    f = ctrl.save(tmp_path / "c.json")
    doc = json.loads(f.read_text())
    assert doc["version"] == FORMAT_VERSION_SERVO == 6 and doc["servo"]["terms"] == list(TERMS)
    back = FeedforwardController.load(f)
    np.testing.assert_array_equal(back.servo.coef, run["servo"].coef)
    path = run["path"]
    np.testing.assert_allclose(back.apply(path.q, limits=run["kin"].limits, kinematics=run["kin"]),
                               ctrl.apply(path.q, limits=run["kin"].limits, kinematics=run["kin"]), atol=0)
    with pytest.raises(ControllerError, match="kinematics="):
        ctrl.apply(path.q, limits=run["kin"].limits)
    # a target computed once by the caller gives the same commands and basis
    u = ctrl.target(path.q, kinematics=run["kin"])
    np.testing.assert_array_equal(ctrl.commands(path.q, kinematics=run["kin"], target=u),
                                  ctrl.commands(path.q, kinematics=run["kin"]))
    np.testing.assert_array_equal(ctrl.basis(path.q, kinematics=run["kin"], target=u),
                                  ctrl.basis(path.q, kinematics=run["kin"]))
    with pytest.raises(ControllerError, match="target has shape"):
        ctrl.commands(path.q, kinematics=run["kin"], target=u[1:])
    for edit, needle in ((lambda d: d.update(version=5), "'servo' is set but version 5"),
                         (lambda d: d["servo"].update(model="pid"), "servo.model"),
                         (lambda d: d["servo"].update(cycle_s=0.004), "servo.cycle_s"),
                         (lambda d: d["servo"]["coef"][0].__setitem__(1, 1.0), "A1 has integral coefficient"),
                         (lambda d: d["servo"].update(coef=[[0.0] * 5] * 6), "coef must be")):
        bad = json.loads(f.read_text())
        edit(bad)
        with pytest.raises(ControllerError, match=needle):
            FeedforwardController.from_dict(bad, source="c.json")


def test_an_older_reader_refuses_version_6(run, monkeypatch):

    doc = FeedforwardController(cycle_s=CYCLE_S, n_d=15, r=np.zeros((15, 6)), servo=run["servo"]).to_dict()
    monkeypatch.setattr("flexpath.controller.fileformat.READ_VERSIONS", (1, 2, 3, 4, 5))
    with pytest.raises(ControllerError, match="newer flexpath; upgrade"):
        FeedforwardController.from_dict(doc)


def test_identification_refuses_what_it_cannot_use(run):
    q_c, th = run["q_c"], run["rec"].q_motor
    load = load_torque(run["kin"], th, CYCLE_S)
    with pytest.raises(ServoModelError, match="must\\s+all be"):
        identify_servo(q_c, th[:-1], load, CYCLE_S)
    with pytest.raises(ServoModelError, match="too few"):
        identify_servo(q_c[:30], th[:30], load[:30], CYCLE_S)
    bad = th.copy()
    bad[7, 2] = np.nan
    with pytest.raises(ServoModelError, match="non-finite"):
        identify_servo(q_c, bad, load, CYCLE_S)
    still = np.repeat(th[:1], th.shape[0], axis=0)  # nothing moves, nothing commanded
    with pytest.raises(ServoModelError, match="no joint"):
        identify_servo(still, still, np.zeros_like(still), CYCLE_S)
    with pytest.raises(ServoModelError, match="RobotModel"):
        load_torque(object(), th, CYCLE_S)
    with pytest.raises(ServoModelError, match="cycle_s"):
        ServoModel(cycle_s=0.0, coef=run["servo"].coef)


def test_a_joint_whose_loop_is_not_the_cascade_is_left_out(run):
    """A3's motor behind a 2 mrad dead band (backlash, not a P/PI cascade): A3 is not held, the others are."""
    q_c, th = run["q_c"], run["rec"].q_motor.copy()
    out, lagged = th[0, 2], []
    for v in q_c[:, 2]:
        out = v - 2e-3 if v - out > 2e-3 else v + 2e-3 if out - v > 2e-3 else out
        lagged.append(out)
    th[:, 2] = lagged
    servo = identify_servo(q_c, th, load_torque(run["kin"], th, CYCLE_S), CYCLE_S)
    assert servo.identified.tolist() == [True, True, False, True, True, True]
    assert not servo.coef[2].any() and servo.quality["kept"][2] == []
    # A1 and A2 keep the twin's loop (their load sees A3's other motion through M(q))
    par = servo.parameters()
    np.testing.assert_allclose(np.array(par["position_gain_1_s"])[:2], 50.0, rtol=0.1)
    np.testing.assert_allclose(np.array(par["integral_rad_s"])[:2], 12.0, rtol=0.2)


def test_an_imported_runs_excitation_is_recovered_under_a_servo_controller(run):
    """logs.excitation_of on a run made with a servo model (no gear deflection): the model needs the nominal robot."""
    from types import SimpleNamespace

    from flexpath.cell.logs.offline import excitation_of

    kin, path = run["kin"], run["path"]
    ctrl = FeedforwardController(cycle_s=CYCLE_S, n_d=15, r=np.zeros((15, 6)), servo=run["servo"],
                                 trained_on={"robot_type": run["plant"].params.type_id})
    assert not ctrl.elastic and ctrl.servo is not None
    eps = 1e-4 * np.sin(np.linspace(0, 20, path.n))[:, None] * np.ones(6)
    rec = SimpleNamespace(meta={"excitation": True, "controller": ctrl.to_dict(), "robot": "kr6", "path": "reference"},
                          q_desired=path.q, q_command=ctrl.apply(path.q, limits=kin.limits, kinematics=kin) + eps)
    np.testing.assert_allclose(excitation_of(rec, limits=kin.limits), eps, atol=1e-12)
