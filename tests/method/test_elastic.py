"""The compliance model of the measured run: its fit and how it carries Δx to other runs."""

from __future__ import annotations

import numpy as np
import pytest

from flexpath.conventions import CYCLE_S
from flexpath.method.elastic import fit_compliance, smooth_offset
from flexpath.method.excitation import excitation

C_TRUE = np.array([1.6e-4, 1.2e-4, 4e-5, 2e-5, 1e-5, 5e-6])  # s², locked-motor modes 12–70 Hz


def _run(seed: int, n: int = 1500, excite: bool = True):
    """A smooth joint motion (+ 6–25 Hz excitation) and a constant TCP Jacobian."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * CYCLE_S
    q = np.column_stack([0.4 * np.sin(2 * np.pi * (0.4 + 0.1 * j) * t + j) for j in range(6)])
    if excite:
        q = q + excitation(n, CYCLE_S, rng=rng, rms_rad=np.radians(0.05), band_hz=(6.0, 25.0),
                           correction_limit_rad=np.radians(0.2))
    J = np.broadcast_to(np.random.default_rng(99).standard_normal((3, 6)) * 0.8, (n, 3, 6))
    return q, J


def _deformation(q, J, c=C_TRUE):
    # q̈(k) = (q(k) − 2 q(k−1) + q(k−2)) / T², written out here, not taken from the module
    acc = np.zeros_like(q)
    acc[2:] = (q[2:] - 2 * q[1:-1] + q[:-2]) / CYCLE_S**2
    return -np.einsum("kij,kj->ki", J, acc * c)


def test_fit_on_low_passed_encoders_is_unbiased_by_the_excitation():
    q, J = _run(0)
    static = np.array([1e-4, -2e-4, 5e-5])
    # the tracker sees all of the deformation; Δx is reused after the 4 Hz low-pass
    dx = smooth_offset(_deformation(q, J) + static, CYCLE_S, cutoff_hz=4.0)
    good = fit_compliance(q, dx, J, CYCLE_S, cutoff_hz=4.0)
    raw = fit_compliance(q, dx, J, CYCLE_S)  # accelerations with the excitation in them
    main = slice(0, 3)
    np.testing.assert_allclose(good.c[main], C_TRUE[main], rtol=0.05)
    assert good.explained > 0.99
    # the excitation's accelerations are noise in the regressors: c is pulled towards 0
    assert raw.explained < 0.9
    assert np.all(raw.c[main] < 0.8 * C_TRUE[main])


def test_offset_is_carried_to_another_run_by_its_accelerations():
    q0, J = _run(1)
    q1, _ = _run(2, excite=False)
    q1 = 1.3 * q1  # another run: larger accelerations
    static = np.array([3e-4, 1e-4, -1e-4])
    dx0 = smooth_offset(_deformation(q0, J) + static, CYCLE_S, cutoff_hz=4.0)
    dx1 = smooth_offset(_deformation(q1, J) + static, CYCLE_S, cutoff_hz=4.0)
    comp = fit_compliance(q0, dx0, J, CYCLE_S, cutoff_hz=4.0)
    carried = comp.offset_for(dx0, (q0, J), (q1, J), CYCLE_S)
    inner = slice(50, -50)  # away from the filter's end effects
    err_carried = np.sqrt(np.mean((carried - dx1)[inner] ** 2))
    err_constant = np.sqrt(np.mean((dx0 - dx1)[inner] ** 2))
    assert err_carried < 0.05 * err_constant


def test_compliance_is_bounded_by_the_lowest_plausible_mode():
    q, J = _run(3)
    J = J.copy()
    J[:, :, 5] = 1e-9  # joint 6 does not move the TCP: its c is not observable
    dx = smooth_offset(_deformation(q, J), CYCLE_S, cutoff_hz=4.0)
    comp = fit_compliance(q, dx, J, CYCLE_S, cutoff_hz=4.0)
    assert np.all(comp.c <= 1.0 / (2 * np.pi * 2.0) ** 2 + 1e-12)


def _freq_response(taps: np.ndarray, f_hz: float, cycle_s: float) -> np.ndarray:
    """Σ_t taps[t−1] e^{−iωtT} per joint."""
    lags = np.arange(1, taps.shape[0] + 1)
    return np.exp(-2j * np.pi * f_hz * cycle_s * lags) @ taps


def test_resonant_arm_taps_are_the_gear_mode_times_the_motor_response():
    from flexpath.method.elastic import arm_taps, resonant_arm_taps

    T = CYCLE_S
    h = np.zeros((10, 6))
    h[1], h[2] = 0.6, 0.4  # the motor follows the command two to three cycles late
    M, K = np.full(6, 30.0), np.full(6, 1.65e5)  # a 11.8 Hz mode
    w_n = np.sqrt(K[0] / M[0])
    damped = None
    for zeta, ring in ((0.7, 0.5), (0.03, 3.0)):
        D = np.full(6, 2 * zeta * np.sqrt(K[0] * M[0]))
        taps = resonant_arm_taps(h, M, K, D, T, ring_s=ring)
        damped = taps if damped is None else damped
        assert taps.shape == (10 + round(ring / T), 6)
        for f in (0.5, 5.0, 11.0, 20.0):
            z = np.exp(2j * np.pi * f * T)
            s = 2 / T * (z - 1) / (z + 1)  # the bilinear map the taps were discretised with
            G = (D[0] * s + K[0]) / (M[0] * s**2 + D[0] * s + K[0])
            np.testing.assert_allclose(_freq_response(taps, f, T), G * _freq_response(h, f, T),
                                       rtol=2e-3 if zeta > 0.5 else 5e-2)
    # lightly damped: the arm rings at the mode; the quasi-static model only grows like 1 + (f/f_n)²
    f_n = w_n / (2 * np.pi)
    qs = arm_taps(h, M / K, T)
    peak = abs(_freq_response(taps, f_n, T)[0] / _freq_response(h, f_n, T)[0])
    assert peak > 5 and abs(_freq_response(qs, f_n, T)[0] / _freq_response(h, f_n, T)[0]) < 2.1
    # slowly, both models agree: the arm lags the motor by (M/K) q̈ (the damped gear: its response has
    # died out within the taps)
    for f in (0.2, 0.5):
        d_res = _freq_response(damped, f, T) - _freq_response(h, f, T)
        d_qs = _freq_response(qs, f, T) - _freq_response(h, f, T)
        np.testing.assert_allclose(d_res, d_qs, rtol=0.05)
    # a stiff gear is no gear (in the band that matters; its mode is far above the Nyquist frequency)
    stiff = resonant_arm_taps(h, M, 1e6 * K, D, T, ring_s=0.24)
    for f in (0.5, 5.0, 20.0):
        np.testing.assert_allclose(_freq_response(stiff, f, T), _freq_response(h, f, T), atol=1e-3)
    with pytest.raises(ValueError, match="stiffness must be > 0"):
        resonant_arm_taps(h, M, 0 * K, D, T)
