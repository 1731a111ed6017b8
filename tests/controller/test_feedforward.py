"""Tests of Level 3: the feedforward controller of Eq. 4, its fit, limits and file."""

from __future__ import annotations

import json

import numpy as np
import pytest

from flexpath.conventions import CYCLE_FAST_S, CYCLE_S, DEG_TO_RAD
from flexpath.method.excitation import excitation
from flexpath.method.feedforward import ControllerError, preview_regressors
from flexpath.controller.feedforward import FeedforwardController
from flexpath.controller.fit import fit_feedforward
from flexpath.robot.limits import KR6_LIMITS, JointLimits

N_D = 15


def true_r() -> np.ndarray:
    """A lead of ≈2–3.5 cycles per joint, spread over the preview, (15, 6)."""
    i = np.arange(1, N_D + 1)
    r = np.stack([np.exp(-0.5 * ((i - 2.0 - 0.3 * j) / 1.2) ** 2) for j in range(6)], axis=1)
    return r / r.sum(axis=0)


MID_KR6 = 0.5 * (KR6_LIMITS.lower + KR6_LIMITS.upper)  # centre of each joint's range


def sine_path(n: int, *, amp=0.8, f_hz=0.3, phase=0.0) -> np.ndarray:
    """Oscillation about the middle of the KR6 ranges, from rest, (n, 6) rad.

    Joint j: ``amp · (1 − cos(2π f_j t)) / 2 · (−1)^j`` with ``f_j = f_hz (1 + 0.15 j + phase)``.
    """
    t = np.arange(n) * CYCLE_S
    f = f_hz * (1.0 + 0.15 * np.arange(6) + phase)
    sign = (-1.0) ** np.arange(6)
    return MID_KR6 + sign * amp * 0.5 * (1.0 - np.cos(2 * np.pi * f * t[:, None]))


def eq4_loop(qd: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Eq. 4 written out sample by sample (reference implementation)."""
    n, n_d = qd.shape[0], r.shape[0]
    qc = np.empty_like(qd)
    for k in range(n):
        for j in range(6):
            acc = qd[k, j]
            for i in range(1, n_d + 1):
                acc += r[i - 1, j] * (qd[min(k + i, n - 1), j] - qd[k, j])
            qc[k, j] = acc
    return qc


WIDE = JointLimits(lower=np.full(6, -10.0), upper=np.full(6, 10.0), max_speed=np.full(6, 100.0))


# -------------------------------------------------------------------- Eq. 4
def test_apply_is_eq4_with_the_path_held_past_its_end():
    rng = np.random.default_rng(0)
    qd = sine_path(120) + 0.01 * rng.standard_normal((120, 6))
    ctrl = FeedforwardController(cycle_s=CYCLE_S, n_d=N_D, r=true_r())
    qc = ctrl.apply(qd, limits=WIDE, correction_limit_rad=1.0)
    np.testing.assert_allclose(qc, eq4_loop(qd, true_r()), atol=1e-14)
    np.testing.assert_array_equal(qc[-1], qd[-1])  # settles on the final pose
    phi = preview_regressors(qd, N_D)
    np.testing.assert_allclose(qc - qd, np.einsum("kjn,nj->kj", phi, true_r()), atol=1e-14)


def test_standard_controller_commands_the_desired_path():
    std = FeedforwardController.standard()
    assert std.is_standard and std.r.shape == (N_D, 6) and std.cycle_s == CYCLE_S
    qd = sine_path(200, amp=0.2)
    np.testing.assert_array_equal(std.apply(qd, limits=KR6_LIMITS), qd)


# ---------------------------------------------------------------------- fit
def test_fit_recovers_known_r():
    rng = np.random.default_rng(1)
    n = 3000
    # a rich desired path: slow motion plus broadband content, so all 15 lags show
    qd = sine_path(n, amp=0.5) + excitation(
        n, CYCLE_S, rng=rng, rms_rad=0.5 * DEG_TO_RAD, band_hz=(0.5, 35.0),
        correction_limit_rad=0.1, max_speed_rad_s=10.0,
    )
    sigma = 1e-6
    q_opt = eq4_loop(qd, true_r()) + sigma * rng.standard_normal(qd.shape)
    ctrl = fit_feedforward(
        qd, q_opt, cycle_s=CYCLE_S, measurement_noise=sigma, prior_std=1.0,
        trained_on={"robot": "synthetic", "path": "sines", "mode": "internal"},
    )
    assert np.abs(ctrl.r - true_r()).max() < 1e-4
    np.testing.assert_allclose(ctrl.model_quality["fit_rms_rad"], sigma, rtol=0.1)
    assert ctrl.trained_on["robot"] == "synthetic" and "created" in ctrl.trained_on


def test_fit_recursive_with_parameter_noise_and_mask():
    rng = np.random.default_rng(2)
    n = 2000
    qd = sine_path(n, amp=0.5) + excitation(
        n, CYCLE_S, rng=rng, rms_rad=0.5 * DEG_TO_RAD, band_hz=(0.5, 35.0),
        correction_limit_rad=0.1, max_speed_rad_s=10.0,
    )
    q_opt = eq4_loop(qd, true_r()) + 1e-6 * rng.standard_normal(qd.shape)
    q_opt[500:700, 1] += 0.05  # a glitch on A2, masked out
    mask = np.ones(qd.shape, dtype=bool)
    mask[500:700, 1] = False
    ctrl = fit_feedforward(
        qd, q_opt, cycle_s=CYCLE_S, measurement_noise=1e-6, prior_std=1.0,
        process_noise=1e-7, mask=mask,
    )
    assert np.abs(ctrl.r - true_r()).max() < 5e-3
    assert ctrl.model_quality["fit_n_samples"][1] == n - 200


def test_ridge_keeps_a_barely_moving_joint_sane():
    rng = np.random.default_rng(3)
    n = 3000
    qd = sine_path(n)
    qd[:, 5] = 0.1 + 1e-4 * np.sin(2 * np.pi * 0.3 * np.arange(n) * CYCLE_S)  # A6 barely moves
    q_opt = eq4_loop(qd, true_r()) + 1e-5 * rng.standard_normal(qd.shape)
    weak = fit_feedforward(qd, q_opt, cycle_s=CYCLE_S, measurement_noise=1e-5, prior_std=1e6)
    ridge = fit_feedforward(qd, q_opt, cycle_s=CYCLE_S, measurement_noise=1e-5)  # default prior_std
    assert np.abs(weak.r[:, 5]).max() > 10.0  # plain least squares blows up
    assert np.abs(ridge.r[:, 5]).max() < 0.3
    # on a path where A6 does move, the blown-up controller is refused, the ridge one not
    other = sine_path(n, amp=0.8, f_hz=0.3, phase=0.2)
    with pytest.raises(ControllerError, match="joint A6.*correction"):
        weak.apply(other, limits=KR6_LIMITS)
    qc = ridge.apply(other, limits=KR6_LIMITS)
    lead_true = eq4_loop(other, true_r()) - other
    assert np.abs((qc - other) - lead_true)[:, :5].max() < 0.02 * np.abs(lead_true).max()


def test_fit_continues_from_a_prior_controller():
    qd = np.zeros((300, 6))
    qd[:, 0] = np.linspace(0, 1, 300)  # only A1 moves
    prior = FeedforwardController(cycle_s=CYCLE_S, n_d=N_D, r=true_r())
    ctrl = fit_feedforward(qd, qd, cycle_s=CYCLE_S, prior=prior)
    np.testing.assert_array_equal(ctrl.r[:, 1:], true_r()[:, 1:])  # no data: the prior stays
    with pytest.raises(ControllerError, match="n_d=10"):
        fit_feedforward(qd, qd, cycle_s=CYCLE_S, n_d=10, prior=prior)


# ------------------------------------------------------------------- limits
def test_apply_refuses_a_command_outside_the_joint_limits():
    # With r ≥ 0 and Σr ≤ 1 the command is a convex combination of future q_d and
    # cannot pass a limit q_d respects; an aggressive lead (Σr = 4) can.
    ctrl = FeedforwardController(cycle_s=CYCLE_S, n_d=N_D, r=4 * true_r())
    t = np.arange(800) * CYCLE_S
    qd = np.tile(MID_KR6, (800, 1))
    qd[:, 2] = 2.55 + 0.12 * 0.5 * (1 - np.cos(2 * np.pi * 1.5 * t))  # A3 up to 153°
    assert qd[:, 2].max() < KR6_LIMITS.upper[2]
    with pytest.raises(ControllerError, match=r"sample \d+ \(t = [\d.]+ s\), joint A3.*upper joint limit"):
        ctrl.apply(qd, limits=KR6_LIMITS)
    FeedforwardController(cycle_s=CYCLE_S, n_d=N_D, r=true_r()).apply(qd, limits=KR6_LIMITS)


def test_apply_refuses_too_fast_commands_and_too_large_corrections():
    ctrl = FeedforwardController(cycle_s=CYCLE_S, n_d=N_D, r=true_r())
    qd = sine_path(1000, amp=0.8, f_hz=0.3)
    qd[:, 4] = 0.8 * (1 - np.cos(2 * np.pi * 0.72 * np.arange(1000) * CYCLE_S))  # A5 at 3.6 rad/s
    limits = JointLimits(KR6_LIMITS.lower, KR6_LIMITS.upper, np.full(6, 10.0))
    limits5 = JointLimits(KR6_LIMITS.lower, KR6_LIMITS.upper,
                          np.r_[np.full(4, 10.0), 3.0, 10.0])
    ctrl.apply(qd, limits=limits, correction_limit_rad=1.0)  # fine
    with pytest.raises(ControllerError, match="joint A5: command speed .* exceeds the maximum"):
        ctrl.apply(qd, limits=limits5, correction_limit_rad=1.0)
    corr = np.abs(ctrl.apply(qd, limits=limits, correction_limit_rad=1.0) - qd).max(axis=0)
    per_joint = corr * 1.01
    per_joint[3] = corr[3] * 0.9  # A4's own, tighter correction limit
    with pytest.raises(ControllerError, match="joint A4: correction"):
        ctrl.apply(qd, limits=limits, correction_limit_rad=per_joint)
    with pytest.raises(ControllerError, match="non-finite"):
        ctrl.apply(np.full((10, 6), np.nan), limits=limits)


# -------------------------------------------------------------------- files
def _trained() -> FeedforwardController:
    return FeedforwardController(
        cycle_s=CYCLE_S, n_d=N_D, r=true_r() + 1e-17,
        trained_on={"robot": "kr6-twin", "path": "reference", "mode": "external",
                    "created": "2024-01-01T00:00:00+00:00"},
        model_quality={"free_run_rms_rad": [1e-5] * 6, "fit_rms_rad": [float("nan")] * 6},
    )


def test_json_round_trip(tmp_path):
    ctrl = _trained()
    path = ctrl.save(tmp_path / "ctrl.json")
    doc = json.loads(path.read_text())
    assert doc["format"] == "flexpath-controller" and doc["version"] == 2 and doc["schedule"] is None
    assert doc["joints"] == 6 and doc["n_d"] == N_D and len(doc["r"]) == N_D
    back = FeedforwardController.load(path, expect_cycle_s=CYCLE_S)
    np.testing.assert_array_equal(back.r, ctrl.r)  # bit-exact
    assert back.cycle_s == ctrl.cycle_s and back.n_d == ctrl.n_d
    assert back.trained_on == ctrl.trained_on
    assert back.model_quality["fit_rms_rad"] == [None] * 6  # NaN is stored as null
    assert list(tmp_path.iterdir()) == [path]  # no temporary file left behind


def test_save_never_overwrites(tmp_path):
    path = tmp_path / "ctrl.json"
    _trained().save(path)
    before = path.read_bytes()
    with pytest.raises(FileExistsError, match="overwrite"):
        FeedforwardController.standard().save(path)
    assert path.read_bytes() == before
    FeedforwardController.standard().save(path, overwrite=True)
    assert FeedforwardController.load(path).is_standard


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda d: d.update(version=7), r"'version' is 7.*upgrade"),
        (lambda d: d.update(version=1, schedule={"feature": "tcp_lever_arm_squared", "psi_ref_m2": [1] * 6,
                                                 "s": d["r"]}), r"version 1 files have no schedule"),
        (lambda d: d.update(schedule={"feature": "tcp_lever_arm_squared", "psi_ref_m2": [1] * 6, "s": [[0] * 6]}),
         r"'schedule': s has shape \(1, 6\)"),
        (lambda d: d.update(schedule={"feature": "payload", "psi_ref_m2": [1] * 6, "s": d["r"]}),
         r"'schedule' must be null"),
        (lambda d: d.update(schedule={"feature": "tcp_lever_arm_squared", "psi_ref_m2": [1] * 6, "s": d["r"],
                                      "bounds": [[0.1] * 6, [-0.1] * 6]}), r"'schedule.bounds'"),
        (lambda d: d.update(format="something-else"), r"'format'"),
        (lambda d: d.update(cycle_s=CYCLE_FAST_S), r"'cycle_s' is 4 ms but the robot runs at 12 ms"),
        (lambda d: d.update(r=d["r"][:-1]), r"'r' has shape \(14, 6\)"),
        (lambda d: d.update(joints=7), r"'joints'"),
        (lambda d: d.pop("n_d"), r"'n_d' missing"),
    ],
)
def test_load_refuses_bad_files(tmp_path, edit, match):
    path = tmp_path / "bad.json"
    doc = _trained().to_dict()
    edit(doc)
    path.write_text(json.dumps(doc))
    with pytest.raises(ControllerError, match=match) as info:
        FeedforwardController.load(path, expect_cycle_s=CYCLE_S)
    assert str(path) in str(info.value)


def test_load_refuses_non_finite_and_broken_json(tmp_path):
    path = tmp_path / "nan.json"
    text = json.dumps(_trained().to_dict()).replace(str(true_r()[3, 2] + 1e-17), "NaN", 1)
    assert "NaN" in text
    path.write_text(text)
    with pytest.raises(ControllerError, match=f"{path}.*non-finite"):
        FeedforwardController.load(path)
    path.write_text('{"format": "flexpath-controller", "version": 1, "r": [1, 2')
    with pytest.raises(ControllerError, match="not valid JSON"):
        FeedforwardController.load(path)


# --------------------------------------------------------- lever-arm schedule
def test_version_1_files_are_still_read(tmp_path):
    doc = _trained().to_dict()
    doc["version"] = 1
    del doc["schedule"]
    path = tmp_path / "v1.json"
    path.write_text(json.dumps(doc))
    back = FeedforwardController.load(path)
    assert not back.scheduled
    np.testing.assert_array_equal(back.r, _trained().r)


class _Lever:
    """Stand-in kinematics whose TCP lever arm about joint j is (1 + 0.5 sin q_j) m."""

    limits = WIDE

    def jacobians(self, Q):
        Q = np.asarray(Q)
        J = np.zeros((Q.shape[0], 6, 6))
        J[:, 0, :] = 1.0 + 0.5 * np.sin(Q)
        return J


def test_scheduled_apply_matches_the_equation_and_needs_kinematics():
    qd = sine_path(500)
    psi_ref = np.full(6, 1.1)
    s_coef = 0.3 * true_r()
    ctrl = FeedforwardController(cycle_s=CYCLE_S, n_d=N_D, r=true_r(), s=s_coef, psi_ref=psi_ref)
    psi = (1.0 + 0.5 * np.sin(qd)) ** 2
    psi_t = (psi - psi_ref) / psi_ref
    want = np.empty_like(qd)
    n = len(qd)
    for k in range(n):
        for j in range(6):
            want[k, j] = qd[k, j] + sum((true_r()[i - 1, j] + s_coef[i - 1, j] * psi_t[k, j])
                                        * (qd[min(k + i, n - 1), j] - qd[k, j]) for i in range(1, N_D + 1))
    np.testing.assert_allclose(ctrl.apply(qd, limits=WIDE, kinematics=_Lever()), want, rtol=0, atol=1e-12)
    with pytest.raises(ControllerError, match="kinematics="):
        ctrl.apply(qd, limits=WIDE)


def test_fit_recovers_a_known_schedule_and_eq4_cannot():
    qd = sine_path(3000, amp=1.2, f_hz=0.25)
    kin = _Lever()
    psi = (1.0 + 0.5 * np.sin(qd)) ** 2
    psi_ref = psi.mean(axis=0)
    s_true = -0.4 * true_r()
    truth = FeedforwardController(cycle_s=CYCLE_S, n_d=N_D, r=true_r(), s=s_true, psi_ref=psi_ref)
    q_opt = truth.apply(qd, limits=WIDE, kinematics=kin)
    fit = fit_feedforward(qd, q_opt, cycle_s=CYCLE_S, scheduled=True, kinematics=kin,
                          measurement_noise=1e-7, prior_std=1e3)
    np.testing.assert_allclose(fit.psi_ref, psi_ref, rtol=1e-12)
    resid = fit.apply(qd, limits=WIDE, kinematics=kin) - q_opt
    plain = fit_feedforward(qd, q_opt, cycle_s=CYCLE_S, measurement_noise=1e-7, prior_std=1e3)
    resid_plain = plain.apply(qd, limits=WIDE) - q_opt
    assert np.sqrt(np.mean(resid**2)) < 1e-6 * np.sqrt(np.mean((q_opt - qd) ** 2))
    assert np.sqrt(np.mean(resid_plain**2)) > 1e-2 * np.sqrt(np.mean((q_opt - qd) ** 2))


def test_schedule_is_not_extrapolated_beyond_the_training_range():
    kin = _Lever()
    train_q = sine_path(2000, amp=0.3, f_hz=0.25)  # small lever-arm changes
    wide_q = sine_path(2000, amp=1.2, f_hz=0.25)  # far larger ones
    q_opt = FeedforwardController(cycle_s=CYCLE_S, n_d=N_D, r=true_r()).apply(train_q, limits=WIDE)
    fit = fit_feedforward(train_q, q_opt + 1e-4 * np.sin(train_q), cycle_s=CYCLE_S, scheduled=True,
                          kinematics=kin)
    psi_train = fit.schedule(train_q, kinematics=kin)
    np.testing.assert_allclose(fit.psi_bounds, [psi_train.min(axis=0), psi_train.max(axis=0)], atol=1e-12)
    psi_wide = fit.schedule(wide_q, kinematics=kin)
    assert np.all(psi_wide >= fit.psi_bounds[0] - 1e-12) and np.all(psi_wide <= fit.psi_bounds[1] + 1e-12)
    raw = (lambda p: (p - fit.psi_ref) / np.maximum(fit.psi_ref, 0.01))((1.0 + 0.5 * np.sin(wide_q)) ** 2)
    assert raw.max() > fit.psi_bounds[1].max() + 0.1  # the wide path does leave the range


def test_scheduled_file_round_trip(tmp_path):
    ctrl = FeedforwardController(cycle_s=CYCLE_S, n_d=N_D, r=true_r(), s=0.1 * true_r(),
                                 psi_ref=np.array([1.1, 0.6, 0.6, 0.04, 0.05, 0.0]),
                                 psi_bounds=np.array([[-0.5] * 6, [0.4] * 6]))
    back = FeedforwardController.load(ctrl.save(tmp_path / "s.json"))
    assert back.scheduled
    np.testing.assert_array_equal(back.psi_bounds, ctrl.psi_bounds)
    np.testing.assert_array_equal(back.s, ctrl.s)
    np.testing.assert_array_equal(back.psi_ref, ctrl.psi_ref)
    np.testing.assert_array_equal(back.theta, np.vstack([ctrl.r, ctrl.s]))


def test_a_scheduled_prior_keeps_its_reference_and_range():
    kin = _Lever()
    qd = sine_path(2000, amp=0.8, f_hz=0.25)
    prior = FeedforwardController(cycle_s=CYCLE_S, n_d=N_D, r=true_r(), s=-0.3 * true_r(),
                                  psi_ref=np.full(6, 2.0), psi_bounds=np.array([[-0.2] * 6, [0.3] * 6]))
    q_prior = prior.apply(qd, limits=WIDE, kinematics=kin)
    # a fit to the prior's own commands with a tight prior is the prior itself
    fit = fit_feedforward(qd, q_prior, cycle_s=CYCLE_S, scheduled=True, kinematics=kin, prior=prior,
                          prior_std=1e-6)
    np.testing.assert_array_equal(fit.psi_ref, prior.psi_ref)
    np.testing.assert_array_equal(fit.psi_bounds, prior.psi_bounds)
    np.testing.assert_allclose(fit.apply(qd, limits=WIDE, kinematics=kin), q_prior, atol=1e-9)
    with pytest.raises(ControllerError, match="scheduled=True"):
        fit_feedforward(qd, q_prior, cycle_s=CYCLE_S, prior=prior)


def test_lever_arm_of_a1_is_the_tcp_distance_from_the_vertical_axis():
    from flexpath.method.feedforward import lever_arms
    from flexpath.robot.model import RobotModel
    from flexpath.robot.params import load_robot

    model = RobotModel.from_params(load_robot("kr6"))
    Q = np.deg2rad([[10, -80, 95, 20, 60, 30], [-40, -60, 70, -50, 45, 100], [90, -100, 120, 0, 30, -45]])
    X = model.fk_many(Q)
    psi = lever_arms(model, Q)
    np.testing.assert_allclose(psi[:, 0], X[:, 0] ** 2 + X[:, 1] ** 2, rtol=1e-12)  # A1 = the base z axis
    np.testing.assert_allclose(psi[:, 5], 0.0, atol=1e-20)  # the TCP lies on the A6 axis


def test_basis_times_theta_is_the_correction_of_apply():
    kin = _Lever()
    qd = sine_path(600, amp=1.0)
    for ctrl in (FeedforwardController(cycle_s=CYCLE_S, n_d=N_D, r=true_r()),
                 FeedforwardController(cycle_s=CYCLE_S, n_d=N_D, r=true_r(), s=-0.4 * true_r(),
                                       psi_ref=np.full(6, 1.2), psi_bounds=np.array([[-0.3] * 6, [0.5] * 6]))):
        corr = np.einsum("kjp,pj->kj", ctrl.basis(qd, kinematics=kin), ctrl.theta)
        np.testing.assert_allclose(qd + corr, ctrl.apply(qd, limits=WIDE, kinematics=kin), atol=1e-13)


def test_robot_type_is_compared_by_its_hash_not_its_name(tmp_path):
    """The same robot under another name keeps its controller; another robot does not."""
    from dataclasses import replace

    from flexpath.robot.model import RobotModel
    from flexpath.robot.params import load_robot

    kr6 = load_robot("kr6")
    ctrl = replace(FeedforwardController(cycle_s=CYCLE_S, n_d=N_D, r=true_r()),
                   trained_on={"robot": "kr6", "robot_type": kr6.type_id})
    same = tmp_path / "cell_3_arm.toml"  # the KR6 under the cell's own name
    same.write_text('base = "kr6"\nname = "cell 3 arm"\n')
    other = tmp_path / "longer.toml"
    other.write_text('base = "kr6"\n[kinematics]\nd = [0.675, 0.0, 0.0, -0.72, 0.0, -0.12]\n')
    m_same = RobotModel.from_params(load_robot(str(same)))
    assert m_same.type_id != kr6.type_id  # the names differ …
    ctrl.check_robot_type(m_same)  # … the robot does not
    ctrl.check_robot_type(RobotModel.from_params(load_robot(f"{same}:variant=4")))
    with pytest.raises(ControllerError, match=r"trained on robot type kr6#\w+ .* cannot run on 'longer'"):
        ctrl.check_robot_type(RobotModel.from_params(load_robot(str(other))))
    # a file from before robot types were recorded is a kr6 controller
    old = replace(ctrl, trained_on={"robot": "kr6"})
    old.check_robot_type(RobotModel.from_params(kr6))
