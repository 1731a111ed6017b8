"""The training driver on the twin: error falls, external mode, rollback."""

from __future__ import annotations

from dataclasses import replace as dc_replace

import numpy as np
import pytest

from flexpath.studies.compare import compare
from flexpath.training.driver import train
from flexpath.training.settings import TrainSettings
from flexpath.training import driver as train_module
from flexpath.studies.twin import train_twin
from flexpath.paths import load_path
from flexpath.twin.plant import TwinPlant


@pytest.fixture(scope="module")
def external_result():
    return train_twin("kr6", "reference", mode="external", seed=4)


def test_internal_mode_error_falls_over_iterations():
    result, _ = train_twin("kr6", "reference", mode="internal", seed=2,
                           settings=TrainSettings(mode="internal", max_iterations=3))
    errs = [h.error_rms_mm for h in result.history]
    assert errs[1] < 0.5 * errs[0]
    assert result.tracker_runs == 0


def test_external_mode_uses_at_most_two_tracker_runs_and_beats_standard(external_result):
    result, path = external_result
    assert result.tracker_runs <= 2
    cmp_ = compare(result.controller, "kr6", path, seed=99)
    assert cmp_.reduction["desired_arm"] > 0.75
    assert cmp_.controller.desired_arm.rms_mm < cmp_.standard.desired_arm.rms_mm


def test_external_controller_generalises_to_other_path_and_robot(external_result):
    result, _ = external_result
    assert compare(result.controller, "kr6", "circles", seed=5).reduction["desired_arm"] > 0.65
    assert compare(result.controller, "kr6:variant=3", "reference", seed=5).reduction["desired_arm"] > 0.6


def test_rollback_on_a_wrong_model(monkeypatch):
    """A model that predicts the opposite response drives the error up: the driver rolls back."""
    real_solve = train_module.solve_terms

    def inverted(terms, **kw):
        # the lifted model with G_i → −G_i: the optimal change flips sign
        return -real_solve(terms, **kw)

    monkeypatch.setattr(train_module, "solve_terms", inverted)
    plant = TwinPlant("kr6", seed=1)
    path = load_path("reference", plant.nominal_model)
    res = train(plant, path, plant.nominal_model,
                settings=TrainSettings(mode="internal", max_iterations=6, level3="fit"),
                rng=np.random.default_rng(0))
    assert res.rolled_back
    assert res.controller.is_standard
    assert any("rolled back" in m for m in res.messages)


def test_controller_file_round_trip(external_result, tmp_path):
    from flexpath.method.feedforward import ControllerError
    from flexpath.controller.feedforward import FeedforwardController

    result, _ = external_result
    f = tmp_path / "ctrl.json"
    result.controller.save(f)
    back = FeedforwardController.load(f, expect_cycle_s=0.012)
    np.testing.assert_array_equal(back.r, result.controller.r)
    assert back.trained_on["mode"] == "external"
    assert back.trained_on["created"].endswith("+00:00")  # the file format's creation stamp, UTC
    assert "fit_rms_rad" in back.model_quality and "held_out" in back.model_quality
    with pytest.raises(ControllerError):
        FeedforwardController.load(f, expect_cycle_s=0.004)


class _Spy:
    """A plant that remembers the commands and the external flag of every run."""

    def __init__(self, plant):
        self.plant = plant
        self.runs = []

    def run(self, path, q_command=None, *, external=False):
        self.runs.append((np.array(q_command), external))
        return self.plant.run(path, q_command, external=external)


def test_only_the_first_run_is_excited_and_the_controller_feeds_the_gear_deflection():
    spy = _Spy(TwinPlant("kr6", seed=3))
    kin = spy.plant.nominal_model
    path = load_path("reference", kin)
    res = train(spy, path, kin, settings=TrainSettings(max_iterations=3), rng=np.random.default_rng(0))
    assert res.controller.elastic and not res.controller.scheduled  # the defaults
    np.testing.assert_allclose(res.controller.gear_compliance, 1 / kin.params.arr("joints", "gear_stiffness"))
    (q0, ext0), later = spy.runs[0], spy.runs[1:]
    assert ext0 and np.abs(q0 - path.q).max() > 1e-4  # measured and excited
    assert later and res.tracker_runs == sum(ext for _, ext in spy.runs) <= 2
    def rough(q_c):  # rms of the third difference of the correction: the excitation's fingerprint
        return np.sqrt(np.mean(np.diff(q_c - path.q, 3, axis=0) ** 2))

    for q_c, _ in later:
        # a clean run: no excitation left in it (the servo model's friction term steps where a joint
        # reverses: ≈ 0.16 of the excited run; excited runs ≈ 0.9)
        assert rough(q_c) < 0.3 * rough(q0)
    plain = train(_Spy(TwinPlant("kr6", seed=3)), path, kin,
                  settings=TrainSettings(max_iterations=1, schedule=False), rng=np.random.default_rng(0))
    assert not plain.controller.scheduled


def test_pose_rows_are_the_first_order_change_of_the_pose_error():
    """frame="pose": e = [x_d − x; L log(R_d Rᵀ)] and A = [J_v; L J_ω], so e(q + δ) ≈ e(q) − A δ."""
    from dataclasses import replace as dc_replace

    from flexpath.training.errors import cartesian_error

    plant = TwinPlant("kr6", seed=0)
    kin = plant.nominal_model
    path = load_path("reference", kin)
    rec = plant.run(path)
    delta = np.random.default_rng(4).standard_normal((path.n, 6)) * 1e-4  # rad
    q2 = rec.q_motor + delta
    rec2 = dc_replace(rec, q_motor=q2, x_motor=kin.fk_many(q2))
    e1, A = cartesian_error(rec, kin, mode="internal", frame="pose", pose_length_m=0.5)
    e2, _ = cartesian_error(rec2, kin, mode="internal", frame="pose", pose_length_m=0.5)
    assert e1.shape == (path.n, 6) and A.shape == (path.n, 6, 6)
    pred = e1 - np.einsum("kpj,kj->kp", A, delta)
    change = np.abs(e2 - e1).max()
    assert np.abs(e2 - pred).max() < 1e-2 * change  # second-order remainder only
    with pytest.raises(ValueError, match="orientation"):
        TrainSettings(mode="external", frame="pose")


def test_learn_step_continues_from_the_scheduled_controller_that_ran(external_result):
    from dataclasses import replace as dc_replace

    from flexpath.method.feedforward import ControllerError
    from flexpath.training.driver import learn_step

    result, path = train_twin("kr6", "reference", mode="external", seed=4,
                              settings=TrainSettings(schedule=True, max_iterations=2))
    # a controller whose ψ̄ is not the path's mean: the next one must keep it, not recompute it
    ctrl = dc_replace(result.controller, psi_ref=1.1 * result.controller.psi_ref)
    plant = TwinPlant("kr6", seed=8)
    kin = plant.nominal_model
    rec = plant.run(path, ctrl.apply(path.q, limits=kin.limits, kinematics=kin))
    fit = learn_step(path, kin, rec, settings=TrainSettings(mode="internal", level3="fit", schedule=True),
                     model=result.model, current=ctrl).controller
    # an enormous ridge keeps the direct refinement at its prior: the fit of q_c*
    out = learn_step(path, kin, rec, settings=TrainSettings(mode="internal", direct_ridge=1e12, schedule=True),
                     model=result.model, current=ctrl).controller
    for c in (fit, out):
        np.testing.assert_array_equal(c.psi_ref, ctrl.psi_ref)
        np.testing.assert_array_equal(c.psi_bounds, ctrl.psi_bounds)
    np.testing.assert_allclose(out.theta, fit.theta, atol=1e-6 * np.abs(fit.theta).max())
    assert np.abs(fit.theta - ctrl.theta).max() > 1e-3  # the fit did learn something
    with pytest.raises(ControllerError, match="schedule = True"):
        learn_step(path, kin, rec, settings=TrainSettings(mode="internal", schedule=False),
                   model=result.model, current=ctrl)


def test_level3_weights_and_ridge_change_the_predicted_normal_error(external_result):
    """Level 3 answers to the error normal to the motion (``direct_along_weight`` 0, a small ``direct_ridge``).

    From the final measured check run: the default refinement predicts a smaller normal error on the
    training path than one that also answers to the along-track error, or one held near the fit of
    q_c* by a larger ridge — each would give the same controller if its setting were ignored.
    """
    from flexpath.conventions import DEG_TO_RAD
    from flexpath.training.driver import learn_step
    from flexpath.training.errors import error_terms
    from flexpath.method.optimize import predict_error_change

    result, path = external_result
    kin = TwinPlant("kr6", seed=4).nominal_model
    chk, s = result.check_record, result.settings
    assert chk is not None
    assert s.direct_along_weight == 0.0 and s.direct_ridge <= 1e-6

    def q_of(ctrl):
        return ctrl.apply(path.q, limits=kin.limits, correction_limit_rad=s.correction_limit_deg * DEG_TO_RAD,
                          kinematics=kin)

    q_run = q_of(result.controller)
    et = error_terms(path, kin, chk, result.model.fir_taps(), settings=s, delta_x=result.delta_x,
                     compliance=result.compliance, delta_x_q=result.delta_x_q)
    A_n, h_n, e_n = et.terms[0]
    ok = et.weights > 0

    def predicted_mm(settings):
        st = learn_step(path, kin, chk, settings=settings, q_ff=q_run, model=result.model, delta_x=result.delta_x,
                        compliance=result.compliance, delta_x_q=result.delta_x_q, current=result.controller)
        e = e_n - predict_error_change(A_n, h_n, q_of(st.controller) - q_run)
        return float(np.sqrt(np.mean(np.sum(e[ok] ** 2, axis=1)))) * 1e3

    default = predicted_mm(s)
    along = predicted_mm(dc_replace(s, direct_along_weight=1.0))
    ridge = predicted_mm(dc_replace(s, direct_ridge=1e-2))
    assert default < 0.97 * along
    assert default < 0.97 * ridge
    assert default <= 1.01 * et.rms_mm  # and no loss against the controller that ran


def test_convergence_takes_a_small_rise_as_converged_and_a_large_second_rise_as_divergence():
    from flexpath.training.driver import convergence

    assert convergence(0.1022, 0.1023, 0, tol=0.02) == ("converged", 1)  # +0.1 %: scatter at the floor
    assert convergence(0.1000, 0.0990, 0, tol=0.02) == ("converged", 0)  # −1 %
    assert convergence(0.1000, 0.0990, 1, tol=0.02) == ("continue", 0)  # −1 % right after a real rise: no floor
    assert convergence(1.50, 1.51, 1, tol=0.02) == ("diverged", 2)  # +50 % then +0.7 %: roll back
    assert convergence(0.2452, 0.1022, 0, tol=0.02) == ("continue", 0)  # still learning
    assert convergence(0.10, 0.11, 0, tol=0.02) == ("continue", 1)  # a real rise: once is allowed
    assert convergence(0.11, 0.12, 1, tol=0.02) == ("diverged", 2)  # twice in a row: roll back
    assert convergence(0.11, 0.12, 1, tol=0.0) == ("diverged", 2)  # tol = 0: every rise counts


def test_training_converges_at_the_floor_with_its_final_check():
    """Seed 3 reaches its floor and the next run changes it by less than the tolerance: converged, checked."""
    twin = TwinPlant("kr6", seed=3)
    path = load_path("reference", twin.nominal_model)
    res = train(twin, path, twin.nominal_model, settings=TrainSettings(), rng=np.random.default_rng([3, 1]))
    assert res.converged and not res.rolled_back
    assert res.tracker_runs == 2 and res.check_record is not None
    errs = [h.error_rms_mm for h in res.history]
    assert abs(errs[-1] - errs[-2]) <= TrainSettings().tol * errs[-2]  # the run that stopped it: at the floor
    assert errs[-1] < 0.2 * errs[0]


def test_still_joints_are_those_moving_less_than_the_threshold_on_the_moving_samples():
    from flexpath.training.level3 import still_joints

    q = np.zeros((10, 6))
    q[:, 0] = np.linspace(0.0, np.radians(30.0), 10)  # A1 30°
    q[:, 4] = np.linspace(0.0, np.radians(9.0), 10)  # A5 9°
    q[0, 3] = np.radians(40.0)  # A4 moves only on a sample outside the mask
    mask = np.ones(10, dtype=bool)
    mask[0] = False
    assert still_joints(q, mask, 15.0).tolist() == [False, True, True, True, True, True]
    assert not still_joints(q, mask, 0.0).any()
    assert not still_joints(q, np.zeros(10, dtype=bool), 15.0).any()  # nothing moves: nothing held
