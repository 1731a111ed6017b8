"""Tests of Level 1: the RLS / Kalman estimator, identification, excitation."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from flexpath.conventions import CYCLE_S, DEG_TO_RAD
from flexpath.method.excitation import excitation, fade_window
from flexpath.method.identify import JointModel, identify
from flexpath.method.rls import RecursiveLeastSquares

N_S = 10


# ----------------------------------------------------------------- helpers
def true_taps(n_s: int = N_S) -> np.ndarray:
    """Unit-DC-gain taps of a lagging, slightly oscillating closed loop, (n_s, 6)."""
    k = np.arange(n_s)
    h = np.empty((n_s, 6))
    for j in range(6):
        tau = 0.02 + 0.005 * j
        v = np.exp(-k * CYCLE_S / tau) * (1.0 + 0.3 * np.sin(k + j))
        h[:, j] = v / v.sum()
    return h


TRUE_BIAS = np.array([1e-4, -2e-4, 5e-5, 0.0, 3e-4, -1e-4])


def smooth_path(n: int, rng: np.random.Generator) -> np.ndarray:
    """Slow sinusoidal joint motion of ~0.3–1 rad amplitude, (n, 6) rad."""
    t = np.arange(n) * CYCLE_S
    amp = rng.uniform(0.3, 1.0, 6)
    f = rng.uniform(0.1, 0.4, 6)
    ph = rng.uniform(0.0, 2 * np.pi, 6)
    return amp * (np.sin(2 * np.pi * f * t[:, None] + ph) - np.sin(ph)) + rng.uniform(-1, 1, 6)


def fir_plant(qc, h, b, sigma, rng):
    """q(k) = Σ_{i=1}^{n_s} h_i q_c(k−i) + b + v, at rest at q_c[0] before k = 0."""
    n_s = h.shape[0]
    n = qc.shape[0]
    pad = np.vstack([np.repeat(qc[:1], n_s, axis=0), qc])
    q = np.zeros_like(qc)
    for i in range(1, n_s + 1):
        q += h[i - 1] * pad[n_s - i : n_s - i + n]
    return q + b + sigma * rng.standard_normal(qc.shape)


def freq_response(h: np.ndarray, f_hz: np.ndarray) -> np.ndarray:
    """H(f) = Σ_i h_i e^{−j2πf iT}, (F, 6)."""
    i = np.arange(1, h.shape[0] + 1)
    return np.exp(-2j * np.pi * np.outer(f_hz, i) * CYCLE_S) @ h


# --------------------------------------------------------------------- RLS
def _random_problem(rng, n=400, m=3, p=4):
    Phi = rng.standard_normal((n, m, p)) * rng.uniform(0.1, 10.0, p)
    theta = rng.standard_normal((m, p))
    Y = np.einsum("kmp,mp->km", Phi, theta) + 0.01 * rng.standard_normal((n, m))
    Y[rng.random((n, m)) < 0.1] = np.nan  # missing samples
    return Phi, Y, theta


def test_rls_batch_equals_recursive():
    rng = np.random.default_rng(0)
    Phi, Y, _ = _random_problem(rng)
    kw = dict(theta0=rng.standard_normal((3, 4)), P0=np.array([0.5, 2.0, 1.0, 3.0]), r=[1e-4, 4e-4, 1e-3])
    rec = RecursiveLeastSquares(3, 4, **kw)
    for k in range(Phi.shape[0]):
        rec.update(Phi[k], Y[k])
    bat = RecursiveLeastSquares(3, 4, **kw).fit(Phi, Y)
    np.testing.assert_allclose(bat.theta, rec.theta, rtol=0, atol=1e-10)
    np.testing.assert_allclose(bat.P, rec.P, rtol=0, atol=1e-10)
    np.testing.assert_array_equal(bat.n_updates, rec.n_updates)
    assert np.all(rec.n_updates < Phi.shape[0])  # the NaN samples were skipped


def test_rls_batch_continues_from_state():
    rng = np.random.default_rng(1)
    Phi, Y, theta = _random_problem(rng)
    whole = RecursiveLeastSquares(3, 4, P0=10.0, r=1e-4).fit(Phi, Y)
    split = RecursiveLeastSquares(3, 4, P0=10.0, r=1e-4).fit(Phi[:150], Y[:150])
    for k in range(150, 400):
        split.update(Phi[k], Y[k])
    np.testing.assert_allclose(split.theta, whole.theta, atol=1e-10)
    np.testing.assert_allclose(whole.theta, theta, atol=5e-3)


def test_rls_missing_sample_only_inflates_covariance():
    rls = RecursiveLeastSquares(2, 3, theta0=[1.0, 2.0, 3.0], P0=1.0, r=0.1, Q=0.01)
    e = rls.update(np.ones((2, 3)), np.array([np.nan, 7.0]))
    assert np.isnan(e[0]) and e[1] == pytest.approx(1.0)
    np.testing.assert_array_equal(rls.theta[0], [1.0, 2.0, 3.0])
    np.testing.assert_allclose(rls.P[0], 1.01 * np.eye(3))
    assert not np.allclose(rls.theta[1], [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(rls.n_updates, [0, 1])


def test_rls_parameter_noise_tracks_a_change():
    rng = np.random.default_rng(2)
    n = 2000
    Phi = rng.standard_normal((n, 1, 2))
    theta = np.where(np.arange(n)[:, None] < n // 2, [1.0, -1.0], [1.5, -0.5])  # jump half way
    Y = np.einsum("kp,kp->k", Phi[:, 0], theta)[:, None] + 0.01 * rng.standard_normal((n, 1))
    const = RecursiveLeastSquares(1, 2, P0=10.0, r=1e-4).fit(Phi, Y)
    walk = RecursiveLeastSquares(1, 2, P0=10.0, r=1e-4, Q=1e-4).fit(Phi, Y)
    np.testing.assert_allclose(walk.theta[0], [1.5, -0.5], atol=0.01)
    assert np.abs(const.theta[0] - [1.5, -0.5]).max() > 0.2  # averages both halves


def test_rls_rejects_bad_shapes():
    with pytest.raises(ValueError, match="P0"):
        RecursiveLeastSquares(2, 3, P0=np.ones((4, 4)))
    rls = RecursiveLeastSquares(2, 3)
    with pytest.raises(ValueError, match="expected"):
        rls.update(np.ones((3, 2)), np.ones(2))


# ----------------------------------------------------------- identification
def _run(rng, n, *, sigma, band=(0.5, 6.0), rms=0.02 * DEG_TO_RAD, h=None):
    h = true_taps() if h is None else h
    qc = smooth_path(n, rng) + excitation(n, CYCLE_S, rng=rng, rms_rad=rms, band_hz=band)
    return qc, fir_plant(qc, h, TRUE_BIAS, sigma, rng)


def test_identify_recovers_fir_taps_with_broadband_excitation():
    rng = np.random.default_rng(10)
    qc, q = _run(rng, 4000, sigma=5e-6, band=(0.5, 35.0), rms=0.05 * DEG_TO_RAD)
    model = identify(qc, q, cycle_s=CYCLE_S, measurement_noise=5e-6)
    assert model.fir_taps().shape == (N_S, 6)
    np.testing.assert_allclose(model.fir_taps().sum(axis=0), 1.0, atol=1e-12)
    assert np.abs(model.fir_taps() - true_taps()).max() < 1e-3
    assert np.abs(model.bias - TRUE_BIAS).max() < 1e-6
    # identification recovers the model, so its residual is the plant noise
    np.testing.assert_allclose(model.residual_rms, 5e-6, rtol=0.1)


def test_identify_default_band_in_band_response_and_held_out_quality():
    rng = np.random.default_rng(11)
    sigma = 1e-5
    qc, q = _run(rng, 2500, sigma=sigma)  # default excitation: 0.02° rms, 0.5–6 Hz
    model = identify(qc, q, cycle_s=CYCLE_S, measurement_noise=sigma)
    f = np.linspace(0.0, 6.0, 61)
    err = np.abs(freq_response(model.fir_taps(), f) - freq_response(true_taps(), f))
    assert err.max() < 5e-3  # the response where the excitation and paths live
    qc2, q2 = _run(rng, 2500, sigma=sigma)
    quality = model.quality(qc2, q2)
    np.testing.assert_allclose(quality.free_run_rms, sigma, rtol=0.1)
    np.testing.assert_array_equal(quality.one_step_rms, quality.free_run_rms)  # FIR form
    assert np.all(quality.n_samples == 2500 - N_S)
    d = quality.to_dict()
    assert set(d) == {"one_step_rms_rad", "free_run_rms_rad", "free_run_max_rad", "n_samples"}
    # the neutral model (one-cycle delay) is far worse: the quality figure can tell
    neutral = JointModel.from_theta(np.zeros((6, N_S)), cycle_s=CYCLE_S)
    assert np.all(neutral.quality(qc2, q2).free_run_rms > 10 * sigma)


def test_identify_skips_missing_samples():
    rng = np.random.default_rng(12)
    qc, q = _run(rng, 3000, sigma=5e-6, band=(0.5, 35.0), rms=0.05 * DEG_TO_RAD)
    q[rng.random(q.shape) < 0.05] = np.nan  # encoder dropouts
    q[1000:1200, 2] = 1e3  # garbage on joint A3, masked out
    mask = np.ones(q.shape, dtype=bool)
    mask[1000:1200, 2] = False
    model = identify(qc, q, cycle_s=CYCLE_S, measurement_noise=5e-6, mask=mask)
    assert np.abs(model.fir_taps() - true_taps()).max() < 2e-3
    assert model.meta["n_samples"][2] < model.meta["n_samples"][0]


def test_identify_continuation_equals_joint_batch():
    rng = np.random.default_rng(13)
    qa, ya = _run(rng, 800, sigma=1e-5)
    qb, yb = _run(rng, 900, sigma=1e-5)
    kw = dict(cycle_s=CYCLE_S, measurement_noise=1e-5, process_noise=0.0, bias_noise=0.0)
    a = identify(qa, ya, **kw)
    ab = identify(qb, yb, prior=a, **kw)
    # the same samples in one run; the predictions across the seam are masked
    mask = np.ones(1700, dtype=bool)
    mask[800 : 800 + N_S] = False
    both = identify(np.vstack([qa, qb]), np.vstack([ya, yb]), mask=mask, **kw)
    np.testing.assert_allclose(ab.fir_taps(), both.fir_taps(), atol=1e-9)
    np.testing.assert_allclose(ab.bias, both.bias, atol=1e-12)
    assert ab.meta["continued"] and not a.meta["continued"]


def test_identify_with_parameter_noise_follows_a_drifting_plant():
    rng = np.random.default_rng(14)
    h_new = np.roll(true_taps(), 1, axis=0)  # the loop got one cycle slower
    qc1, q1 = _run(rng, 2500, sigma=1e-5)
    qc2, q2 = _run(rng, 2500, sigma=1e-5, h=h_new)
    qc3, q3 = _run(rng, 2500, sigma=1e-5, h=h_new)  # held out
    old = identify(qc1, q1, cycle_s=CYCLE_S, measurement_noise=1e-5)
    kw = dict(cycle_s=CYCLE_S, measurement_noise=1e-5, prior=old)
    adapt = identify(qc2, q2, process_noise=1e-4, **kw)
    frozen = identify(qc2, q2, process_noise=0.0, bias_noise=0.0, **kw)
    rms_adapt = adapt.quality(qc3, q3).free_run_rms.max()
    rms_frozen = frozen.quality(qc3, q3).free_run_rms.max()
    assert rms_adapt < 5e-5 and rms_adapt < 0.1 * rms_frozen


def test_fir_taps_are_the_response_to_command_changes():
    rng = np.random.default_rng(15)
    h = true_taps()
    model = JointModel(cycle_s=CYCLE_S, n_s=N_S, h=h, bias=TRUE_BIAS)
    qc = smooth_path(200, rng)
    delta = np.zeros_like(qc)
    delta[50] = 1e-3 * np.arange(1, 7)  # δq_c at k = 50 on every joint
    dq = model.predict(qc + delta) - model.predict(qc)
    # δq(k) = Σ_i h_i δq_c(k−i): the impulse response appears at k = 51 … 60
    np.testing.assert_allclose(dq[51 : 51 + N_S], h * delta[50], atol=1e-15)
    assert np.abs(dq[:51]).max() == 0.0 and np.abs(dq[51 + N_S :]).max() < 1e-15
    np.testing.assert_allclose(model.g, h[1:])


def test_predict_rest_and_q_start():
    model = JointModel(cycle_s=CYCLE_S, n_s=N_S, h=true_taps(), bias=TRUE_BIAS)
    qc = np.tile(np.linspace(-1, 1, 6), (30, 1))
    np.testing.assert_allclose(model.predict(qc), qc + TRUE_BIAS, atol=1e-15)  # at rest
    start = qc[0] + 0.01
    q_hat = model.predict(qc, q_start=start)
    np.testing.assert_allclose(q_hat[0], start, atol=1e-15)  # rests at q_start …
    np.testing.assert_allclose(q_hat[-1], qc[-1] + TRUE_BIAS, atol=1e-15)  # … then settles


def test_joint_model_validation_and_dict_round_trip():
    with pytest.raises(ValueError, match="sum to 1"):
        JointModel(cycle_s=CYCLE_S, n_s=N_S, h=0.5 * true_taps(), bias=np.zeros(6))
    model = JointModel(cycle_s=CYCLE_S, n_s=N_S, h=true_taps(), bias=TRUE_BIAS)
    back = JointModel.from_dict(model.to_dict())
    np.testing.assert_array_equal(back.h, model.h)
    np.testing.assert_array_equal(back.bias, model.bias)
    with pytest.raises(ValueError, match="n_s=10"):
        identify(np.zeros((100, 6)), np.zeros((100, 6)), cycle_s=CYCLE_S, n_s=8, prior=model)


# --------------------------------------------------------------- excitation
def test_excitation_rms_spectrum_and_ends():
    n = 6000
    band = (0.5, 6.0)
    rms = 0.02 * DEG_TO_RAD
    e = excitation(n, CYCLE_S, rng=np.random.default_rng(20), rms_rad=rms, band_hz=band)
    assert e.shape == (n, 6)
    inner = fade_window(n, CYCLE_S) >= 1.0
    np.testing.assert_allclose(np.sqrt(np.mean(e[inner] ** 2, axis=0)), rms, rtol=1e-9)
    np.testing.assert_array_equal(e[0], 0.0)
    np.testing.assert_array_equal(e[-1], 0.0)
    # band power: measured fraction inside 0.5–6 Hz equals that of the filter
    f, pxx = signal.welch(e[inner], fs=1 / CYCLE_S, nperseg=1024, axis=0)
    in_band = (f >= band[0]) & (f <= band[1])
    measured = pxx[in_band].sum(axis=0) / pxx.sum(axis=0)
    sos = signal.butter(2, band, btype="bandpass", fs=1 / CYCLE_S, output="sos")
    _, hf = signal.sosfreqz(sos, worN=f, fs=1 / CYCLE_S)
    expected = (np.abs(hf[in_band]) ** 2).sum() / (np.abs(hf) ** 2).sum()
    assert 0.7 < expected < 0.85  # the documented ≈78 %
    np.testing.assert_allclose(measured, expected, atol=0.05)
    assert np.all(pxx[f > 15].sum(axis=0) / pxx.sum(axis=0) < 0.03)
    # joints are independent
    c = np.corrcoef(e[inner].T)
    assert np.abs(c[np.triu_indices(6, 1)]).max() < 0.15


def test_excitation_respects_limits():
    limit = np.deg2rad([0.03, 0.05, 0.05, 1.0, 1.0, 1.0])
    vmax = np.deg2rad([10.0, 10.0, 0.5, 10.0, 10.0, 10.0])
    rms = 0.02 * DEG_TO_RAD
    e = excitation(5000, CYCLE_S, rng=np.random.default_rng(21), rms_rad=rms,
                   correction_limit_rad=limit, max_speed_rad_s=vmax)
    assert np.all(np.abs(e) < limit)
    speed = np.abs(np.diff(np.vstack([np.zeros(6), e, np.zeros(6)]), axis=0)) / CYCLE_S
    assert np.all(speed.max(axis=0) <= vmax * (1 + 1e-12))
    assert speed[:, 2].max() == pytest.approx(vmax[2])  # joint A3 was scaled to its budget
    got = np.sqrt(np.mean(e**2, axis=0))
    assert got[0] < 0.95 * rms  # clipped: A1's limit is only 1.5 × its rms
    np.testing.assert_allclose(got[3:], got[3:].mean(), rtol=0.05)  # untouched joints keep ≈ rms


def test_excitation_is_deterministic_given_rng():
    a = excitation(500, CYCLE_S, rng=np.random.default_rng(7))
    b = excitation(500, CYCLE_S, rng=np.random.default_rng(7))
    c = excitation(500, CYCLE_S, rng=np.random.default_rng(8))
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    with pytest.raises(ValueError, match="Nyquist"):
        excitation(500, CYCLE_S, rng=np.random.default_rng(7), band_hz=(0.5, 50.0))
