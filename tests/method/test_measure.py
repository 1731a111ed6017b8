"""Tests of the external TCP device (trilateration, simulation) and its calibration."""

from __future__ import annotations

import dataclasses
import logging
import os

import numpy as np
import pytest
import tomli_w
from scipy.spatial.transform import Rotation

from flexpath.conventions import CYCLE_S
from flexpath.method.calibration import Calibration, CalibrationError
from flexpath.twin.tracker import TrackerParams, simulate_tracker, trilaterate
from flexpath.method.registration import (
    calibrate_static,
    match_windows,
    register_frames,
    static_means,
    static_windows,
)
from flexpath.method.clock import estimate_clock, to_robot

# --- test motions (analytic, no robot module) ------------------------------

_CENTRE = np.array([1.0, 0.0, 0.8])
_AMP = np.array([0.25, 0.20, 0.12])
_OMEGA = np.array([3.7, 4.3, 5.9])
_PHASE = np.array([0.0, 1.0, 2.0])


def lissajous(t: np.ndarray, deriv: int = 0) -> np.ndarray:
    """Smooth 3-D motion, ≈ 1 m/s rms, ≈ 4.6 m/s² rms; (N, 3) m (or derivatives)."""
    arg = _OMEGA * np.asarray(t)[:, None] + _PHASE
    if deriv == 0:
        return _CENTRE + _AMP * np.sin(arg)
    if deriv == 1:
        return _AMP * _OMEGA * np.cos(arg)
    return -_AMP * _OMEGA**2 * np.sin(arg)


def workspace_points(rng: np.random.Generator, n: int) -> np.ndarray:
    """Random TCPs in a KR6-like region, robot base frame, m."""
    return np.c_[rng.uniform(0.5, 1.4, n), rng.uniform(-0.7, 0.7, n), rng.uniform(0.2, 1.4, n)]


def static_pose_run(poses: np.ndarray, *, hold_s: float = 1.2, move_s: float = 0.8):
    """Robot-cycle time (N,) and TCP (N, 3): min-jerk moves, each pose held ``hold_s``."""
    n_hold = int(round(hold_s / CYCLE_S))
    n_move = int(round(move_s / CYCLE_S))
    parts = []
    for i, pose in enumerate(poses):
        parts.append(np.repeat(pose[None], n_hold, axis=0))
        if i + 1 < len(poses):
            s = np.arange(1, n_move + 1) / n_move
            h = 10 * s**3 - 15 * s**4 + 6 * s**5
            parts.append(pose + h[:, None] * (poses[i + 1] - pose))
    x = np.concatenate(parts)
    return np.arange(len(x)) * CYCLE_S, x


def quiet(params: TrackerParams) -> TrackerParams:
    """Same setup, no noise and no dropouts."""
    return dataclasses.replace(params, distance_noise_m=0.0, dropout_prob=0.0)


# --- trilateration and the simulated device ---------------------------------


def test_trilateration_exact_without_noise():
    rng = np.random.default_rng(0)
    params = TrackerParams()
    x = params.to_tracker_frame(workspace_points(rng, 500))
    for stations in (params.stations_m, rng.uniform(-3, 3, (5, 3))):
        d = np.linalg.norm(x[:, None, :] - stations[None], axis=2)
        assert np.max(np.abs(trilaterate(d, stations) - x)) < 1e-9


def test_trilateration_is_least_squares_with_noise():
    rng = np.random.default_rng(14)
    stations = TrackerParams().stations_robot_m
    stations = np.vstack([stations, [[2.0, 0.0, 2.5]]])  # 5 stations, 2 redundant
    x_true = workspace_points(rng, 200)
    d = np.linalg.norm(x_true[:, None, :] - stations[None], axis=2)
    d += 1e-4 * rng.normal(size=d.shape)
    x = trilaterate(d, stations)
    # normal equations of min Σ (|x − s_i| − d_i)²: Jᵀ r = 0
    diff = x[:, None, :] - stations[None]
    rho = np.linalg.norm(diff, axis=2)
    grad = np.einsum("msi,ms->mi", diff / rho[:, :, None], rho - d)
    assert np.max(np.abs(grad)) < 1e-12
    assert np.max(np.abs(x - x_true)) < 1e-3


def test_trilateration_nan_rows_and_bad_stations():
    params = TrackerParams()
    d = np.full((3, 4), 2.0)
    d[1, 2] = np.nan
    x = trilaterate(d, params.stations_m)
    assert np.all(np.isnan(x[1])) and np.all(np.isfinite(x[[0, 2]]))
    flat = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.0]])
    with pytest.raises(ValueError, match="coplanar"):
        trilaterate(np.ones((2, 4)), flat)


def test_position_accuracy_default_noise_is_about_0_1_mm():
    rng = np.random.default_rng(1)
    params = TrackerParams()
    t = np.arange(0.0, 8.0, CYCLE_S)
    data = simulate_tracker(t, lissajous(t), params, rng=rng)
    truth = params.to_tracker_frame(lissajous(params.robot_time(data.t)))
    ok = data.valid
    err = np.linalg.norm(data.xyz[ok] - truth[ok], axis=1)
    rms = np.sqrt(np.mean(err**2))
    assert 0.03e-3 < rms < 0.2e-3
    # and it agrees with the linearised prediction σ_d·sqrt(trace((AᵀA)⁻¹))
    pred = np.sqrt(np.mean(params.predicted_accuracy(lissajous(params.robot_time(data.t[ok]))) ** 2))
    assert rms == pytest.approx(pred, rel=0.1)


def test_simulated_clock_rate_and_frame_without_noise():
    rng = np.random.default_rng(2)
    params = dataclasses.replace(
        quiet(TrackerParams().with_random_setup(rng)), sample_rate_hz=333.0
    )
    t = np.arange(0.0, 3.0, CYCLE_S)
    data = simulate_tracker(t, lissajous(t), params, rng=rng)
    # the device samples on its own clock at its own rate ...
    assert np.allclose(np.diff(data.t), 1.0 / 333.0, atol=1e-9)
    t_true = (data.t - params.clock_offset_s) / (1.0 + params.clock_drift)
    assert t_true[0] >= t[0] - 1e-12 and t_true[-1] <= t[-1] + 1e-12
    assert t_true[0] - t[0] < 1.0 / 333.0 and t[-1] - t_true[-1] < 1.0 / 333.0
    # ... and reports the TCP of the true instant in its own frame
    x_robot = data.xyz @ params.R.T + params.p
    assert np.max(np.abs(x_robot - lissajous(t_true))) < 1e-6
    # with the true calibration, to_robot gives back the TCP on the robot cycle
    cal = Calibration(
        R=params.R, p=params.p, clock_offset_s=params.clock_offset_s, clock_drift=params.clock_drift
    )
    x = to_robot(data, cal, t)
    inside = np.all(np.isfinite(x), axis=1)
    assert inside.sum() >= t.size - 2
    assert np.max(np.abs(x[inside] - lissajous(t[inside]))) < 1e-6


def test_random_setup_keeps_the_stations_in_the_cell():
    rng = np.random.default_rng(3)
    base = TrackerParams()
    other = base.with_random_setup(rng)
    assert np.allclose(other.stations_robot_m, base.stations_robot_m, atol=1e-12)
    assert not np.allclose(other.R, base.R)
    assert other.clock_offset_s != base.clock_offset_s


def test_dropouts_are_masked_and_never_bridged():
    rng = np.random.default_rng(4)
    params = dataclasses.replace(TrackerParams(), dropout_prob=0.01, dropout_mean_s=0.05)
    t = np.arange(0.0, 10.0, CYCLE_S)
    data = simulate_tracker(t, lissajous(t), params, rng=rng)
    lost = ~data.valid
    assert np.all(np.isnan(data.xyz[lost])) and np.all(np.isfinite(data.xyz[~lost]))
    # about p·(1 + L·rate) of the samples are lost (starts plus lengths)
    assert 0.05 < lost.mean() < 0.2
    cal = Calibration(
        R=params.R, p=params.p, clock_offset_s=params.clock_offset_s, clock_drift=params.clock_drift
    )
    x = to_robot(data, cal, t)
    # a robot instant is valid iff its bracketing valid samples are adjacent samples
    tau = params.robot_time(data.t)
    tv = tau[data.valid]
    k = np.searchsorted(tv, t)
    inner = (k > 0) & (k < tv.size)
    gap = np.full(t.size, np.inf)
    gap[inner] = tv[k[inner]] - tv[k[inner] - 1]
    exact = np.isin(t, tv)  # a robot instant that hits a sample exactly
    expect_nan = (gap > 1.5 / params.sample_rate_hz) & ~exact
    got_nan = np.any(np.isnan(x), axis=1)
    assert expect_nan.sum() > 20
    assert np.array_equal(got_nan, expect_nan)
    # what is kept is accurate (interpolated noise ≈ 0.1 mm, no dropout artefacts)
    err = np.linalg.norm(x[~got_nan] - lissajous(t[~got_nan]), axis=1)
    assert np.sqrt(np.mean(err**2)) < 0.15e-3 and err.max() < 0.6e-3
    # a larger max_gap_s bridges short dropouts only
    x_wide = to_robot(data, cal, t, max_gap_s=0.02)
    assert np.array_equal(np.any(np.isnan(x_wide), axis=1), (gap > 0.02) & ~exact)


# --- static poses and frame registration ------------------------------------


def test_register_frames_exact_and_proper_rotation():
    rng = np.random.default_rng(5)
    R = Rotation.random(random_state=rng).as_matrix()
    p = rng.uniform(-2, 2, 3)
    a = rng.uniform(-1, 1, (8, 3))
    b = a @ R.T + p
    cal = register_frames(a, b)
    assert np.allclose(cal.R, R, atol=1e-12) and np.allclose(cal.p, p, atol=1e-12)
    assert np.max(cal.residuals_m) < 1e-12 and cal.residuals_m.shape == (8,)
    # a mirrored point set must still give a proper rotation
    mirrored = register_frames(a * np.array([1, 1, -1]), b)
    assert np.linalg.det(mirrored.R) == pytest.approx(1.0)


def test_registration_recovers_random_frame_from_static_poses():
    rng = np.random.default_rng(6)
    params = TrackerParams().with_random_setup(rng)
    poses = workspace_points(rng, 12)
    t, x_robot = static_pose_run(poses)
    # the arm rings after each stop (10 Hz, 0.3 mm, τ = 0.15 s) while the
    # encoders are already still; the robot TCP has 20 µm repeatability noise
    n_hold, n_move = int(round(1.2 / CYCLE_S)), int(round(0.8 / CYCLE_S))
    x_arm = x_robot.copy()
    for i in range(1, len(poses)):
        k0 = i * (n_hold + n_move)
        s = t[k0 : k0 + n_hold] - t[k0]
        direction = rng.normal(size=3)
        ring = 0.3e-3 * np.exp(-s / 0.15) * np.sin(2 * np.pi * 10 * s)
        x_arm[k0 : k0 + n_hold] += ring[:, None] * direction / np.linalg.norm(direction)
    x_enc = x_robot.copy()
    for i in range(len(poses)):
        k0 = i * (n_hold + n_move)
        x_enc[k0 : k0 + n_hold] += rng.normal(scale=20e-6, size=3)
    data = simulate_tracker(t, x_arm, params, rng=rng)
    cal = calibrate_static(t, x_enc, data)
    assert cal.meta["n_poses"] == 12
    assert not cal.poorly_spread
    assert abs(cal.clock_offset_s - params.clock_offset_s) < 0.02
    # error of the recovered frame at TCPs over the workspace
    x_check = workspace_points(rng, 2000)
    err = np.linalg.norm(cal.to_robot_frame(params.to_tracker_frame(x_check)) - x_check, axis=1)
    assert err.max() < 0.05e-3
    assert cal.rms_residual_m < 0.05e-3


def test_static_means_skip_dropouts_and_windows_survive_them():
    rng = np.random.default_rng(7)
    t = np.arange(0.0, 3.0, 0.004)
    x = np.where((t < 1.0)[:, None], [0.0, 0.0, 0.0], [0.1, 0.2, 0.3]) + 1e-5 * rng.normal(
        size=(t.size, 3)
    )
    valid = np.ones(t.size, bool)
    valid[(t > 2.0) & (t < 2.1)] = False
    x[~valid] = np.nan
    w = static_windows(t, x, valid=valid, max_speed=5e-3, trim_s=0.0, min_duration_s=0.5)
    assert w.shape == (2, 2)  # the dropout at 2.0–2.1 s does not split the second pose
    assert w[1, 0] == pytest.approx(1.1, abs=0.01) and w[1, 1] == pytest.approx(2.9, abs=0.01)
    means = static_means(t, x, w, valid=valid)
    assert np.allclose(means, [[0, 0, 0], [0.1, 0.2, 0.3]], atol=1e-5)


def test_match_windows_finds_the_shift_and_refuses_too_few():
    robot = np.array([[0.0, 1.0], [2.0, 3.0], [4.5, 5.5], [7.0, 8.0], [9.0, 10.0]])
    device = robot[1:] + 12.345  # the device missed the first pose
    offset, pairs = match_windows(robot, device)
    assert offset == pytest.approx(12.345)
    assert pairs.tolist() == [[1, 0], [2, 1], [3, 2], [4, 3]]
    with pytest.raises(CalibrationError, match="pair only"):
        match_windows(robot[:2], robot[:2] + 1.0)


def test_poorly_spread_poses_warn(caplog):
    rng = np.random.default_rng(8)
    R = Rotation.random(random_state=rng).as_matrix()
    good = workspace_points(rng, 12)
    flat = good.copy()
    flat[:, 2] = 0.8 + rng.normal(scale=1e-3, size=12)  # nearly coplanar
    for b, expect in ((good, False), (flat, True)):
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="flexpath.method.calibrate"):
            cal = register_frames(b @ R, b)
        assert cal.poorly_spread is expect
        assert ("poorly spread" in caplog.text) is expect
    assert cal.spread_m[2] < 2e-3


def test_collinear_or_too_few_poses_refused():
    line = np.outer(np.linspace(0, 1, 6), [1.0, 2.0, 0.5])
    with pytest.raises(CalibrationError, match="collinear"):
        register_frames(line, line + 1.0)
    with pytest.raises(CalibrationError, match="at least 3"):
        register_frames(np.eye(3)[:2], np.eye(3)[:2])


# --- clock ------------------------------------------------------------------


def test_clock_offset_recovered_from_motion_with_elastic_lag():
    rng = np.random.default_rng(9)
    params = dataclasses.replace(
        TrackerParams().with_random_setup(rng), clock_offset_s=0.037, clock_drift=20e-6
    )
    t = np.arange(0.0, 10.0, CYCLE_S)
    x_arm = lissajous(t)
    # encoder TCP: the arm deflects against the (slightly lagged) acceleration,
    # up to ≈ 1 mm: x = x_a + C·a(t − 3 ms), C = 1e-4 s²
    x_enc = x_arm + 1e-4 * lissajous(t - 0.003, deriv=2)
    data = simulate_tracker(t, x_arm, params, rng=rng)
    # a calibrated frame with a small error (≈ 20 µm)
    R_cal = Rotation.from_rotvec([1e-5, -2e-5, 1e-5]).as_matrix() @ params.R
    p_cal = params.p + np.array([10e-6, -15e-6, 5e-6])
    est = estimate_clock(t, x_enc, data, R_cal, p_cal, offset_guess_s=0.037 + 0.3)
    assert abs(est.offset_s - 0.037) < 0.2e-3
    assert est.drift_fitted and abs(est.drift - 20e-6) < 5e-6
    offset, drift = est
    assert (offset, drift) == (est.offset_s, est.drift)
    # the device track on the robot clock then matches the arm to the noise level
    cal = Calibration(R=R_cal, p=p_cal, clock_offset_s=offset, clock_drift=drift)
    x = to_robot(data, cal, t)
    ok = np.all(np.isfinite(x), axis=1)
    assert np.sqrt(np.mean(np.sum((x[ok] - x_arm[ok]) ** 2, axis=1))) < 0.15e-3
    # the coarse search alone would be off by the grid; a 1 ms skew is ≈ 1 mm
    bad = Calibration(R=R_cal, p=p_cal, clock_offset_s=offset + 1e-3, clock_drift=drift)
    xb = to_robot(data, bad, t)
    okb = np.all(np.isfinite(xb), axis=1)
    assert np.sqrt(np.mean(np.sum((xb[okb] - x_arm[okb]) ** 2, axis=1))) > 0.5e-3


def test_clock_all_components_and_fixed_drift():
    rng = np.random.default_rng(10)
    params = dataclasses.replace(TrackerParams(), clock_offset_s=-0.21, clock_drift=0.0)
    t = np.arange(0.0, 4.0, CYCLE_S)
    data = simulate_tracker(t, lissajous(t), params, rng=rng)
    est = estimate_clock(
        t, lissajous(t), data, params.R, params.p, offset_guess_s=0.0, components="all"
    )
    assert not est.drift_fitted and est.drift == 0.0  # 4 s < min_drift_span_s
    assert abs(est.offset_s + 0.21) < 0.05e-3
    assert est.offset_std_s < 20e-6


def test_clock_on_periodic_motion_is_flagged_ambiguous(caplog):
    rng = np.random.default_rng(15)
    params = dataclasses.replace(TrackerParams(), clock_offset_s=0.037)
    t = np.arange(0.0, 6.0, CYCLE_S)
    w = 1.0 / 0.05  # 5 cm circle at 1 m/s: period 0.314 s < search window
    x = _CENTRE + 0.05 * np.c_[np.cos(w * t), np.sin(w * t), 0 * t]
    data = simulate_tracker(t, x, params, rng=rng)
    with caplog.at_level(logging.WARNING, logger="flexpath.method.calibrate"):
        est = estimate_clock(t, x, data, params.R, params.p, offset_guess_s=0.3)
    assert est.ambiguous and "ambiguous" in caplog.text
    # the non-periodic motion is not flagged
    data = simulate_tracker(t, lissajous(t), params, rng=rng)
    assert not estimate_clock(t, lissajous(t), data, params.R, params.p).ambiguous


# --- calibration file -------------------------------------------------------


def _some_calibration(rng: np.random.Generator) -> Calibration:
    b = workspace_points(rng, 10)
    R = Rotation.random(random_state=rng).as_matrix()
    a = (b - 0.3) @ R + rng.normal(scale=1e-5, size=b.shape)
    cal = register_frames(a, b, meta={"device": "sim", "seed": 11})
    return cal.with_clock(0.0371234, 2.1e-5, source="test")


def test_toml_round_trip(tmp_path):
    cal = _some_calibration(np.random.default_rng(11))
    path = tmp_path / "calibration.toml"
    cal.to_toml(path)
    back = Calibration.from_toml(path)
    assert np.array_equal(back.R, cal.R) and np.array_equal(back.p, cal.p)
    assert back.clock_offset_s == cal.clock_offset_s and back.clock_drift == cal.clock_drift
    assert np.array_equal(back.residuals_m, cal.residuals_m)
    assert np.array_equal(back.spread_m, cal.spread_m)
    assert back.poorly_spread == cal.poorly_spread
    assert back.meta == cal.meta and back.meta["clock_source"] == "test"
    assert os.listdir(tmp_path) == ["calibration.toml"]  # no temp file left


def test_damaged_toml_is_refused_naming_the_field(tmp_path):
    cal = _some_calibration(np.random.default_rng(12))
    path = tmp_path / "calibration.toml"
    cal.to_toml(path)
    good = path.read_text()

    path.write_text(good.replace("offset_s =", "offset_x ="))
    with pytest.raises(CalibrationError, match=r"calibration\.toml: field 'clock\.offset_s' missing"):
        Calibration.from_toml(path)

    doc = cal.to_dict()
    doc["frame"]["R"][0][0] += 0.1
    path.write_text(tomli_w.dumps(doc))
    with pytest.raises(CalibrationError, match=r"'frame\.R' is not a proper rotation"):
        Calibration.from_toml(path)

    doc = cal.to_dict()
    doc["frame"]["p"] = [1.0, 2.0]
    path.write_text(tomli_w.dumps(doc))
    with pytest.raises(CalibrationError, match=r"'frame\.p'.*shape \(3,\)"):
        Calibration.from_toml(path)

    path.write_text(good[: len(good) // 2] + "[[[")
    with pytest.raises(CalibrationError, match="not a valid UTF-8 TOML"):
        Calibration.from_toml(path)

    with pytest.raises(CalibrationError, match="not found"):
        Calibration.from_toml(tmp_path / "missing.toml")


def test_failed_write_keeps_the_old_file(tmp_path):
    cal = _some_calibration(np.random.default_rng(13))
    path = tmp_path / "calibration.toml"
    cal.to_toml(path)
    before = path.read_bytes()
    broken = dataclasses.replace(cal, meta={"note": None})
    with pytest.raises(CalibrationError, match="meta.note"):
        broken.to_toml(path)
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["calibration.toml"]
