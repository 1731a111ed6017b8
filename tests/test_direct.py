"""Direct Level 3: Eq. 4 coefficients from the predicted error."""

from __future__ import annotations

import numpy as np

from flexpath.learn.direct import direct_feedforward
from flexpath.learn.feedforward import preview_regressors
from flexpath.learn.optimize import predict_error_change


def _problem(n=400, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.012
    q_d = np.column_stack([0.5 * np.sin(1.3 * t + j) for j in range(6)])
    q_d[:, 3] = 0.2  # a joint that does not move
    A = rng.standard_normal((n, 2, 6)) * 0.5
    h = np.zeros((4, 6)); h[0], h[1], h[2], h[3] = 0.4, 0.3, 0.2, 0.1
    return q_d, A, h


def test_direct_recovers_coefficients_that_explain_the_error():
    q_d, A, h = _problem()
    r_true = np.zeros((15, 6))
    r_true[0] = [0.3, 0.25, 0.2, 0.0, 0.15, 0.1]
    r_true[2] = [0.1, 0.05, 0.1, 0.0, 0.05, 0.02]
    dq = np.einsum("kji,ij->kj", preview_regressors(q_d, 15), r_true)
    e = predict_error_change(A, h, dq)  # the error that r_true would remove
    r = direct_feedforward([(A, h, e)], q_d, np.zeros((15, 6)), weights=np.ones(len(q_d)), rho=1e-10)
    dq_fit = np.einsum("kji,ij->kj", preview_regressors(q_d, 15), r)
    resid = e - predict_error_change(A, h, dq_fit)
    assert np.sqrt(np.mean(resid**2)) < 1e-3 * np.sqrt(np.mean(e**2))


def test_joint_that_does_not_move_keeps_its_prior():
    q_d, A, h = _problem()
    e = np.random.default_rng(1).standard_normal((len(q_d), 2)) * 1e-3
    r0 = np.full((15, 6), 0.01)
    r = direct_feedforward([(A, h, e)], q_d, r0, weights=np.ones(len(q_d)), rho=1e-4)
    np.testing.assert_allclose(r[:, 3], r0[:, 3], atol=1e-9)
    assert np.all(np.isfinite(r))
