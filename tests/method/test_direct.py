"""Direct Level 3: Eq. 4 coefficients from the predicted error."""

from __future__ import annotations

import numpy as np

from flexpath.method.direct import direct_feedforward
from flexpath.method.feedforward import preview_regressors
from flexpath.method.optimize import predict_error_change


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
    r = direct_feedforward([(A, h, e)], preview_regressors(q_d, 15), np.zeros((15, 6)), weights=np.ones(len(q_d)), rho=1e-10)
    dq_fit = np.einsum("kji,ij->kj", preview_regressors(q_d, 15), r)
    resid = e - predict_error_change(A, h, dq_fit)
    assert np.sqrt(np.mean(resid**2)) < 1e-3 * np.sqrt(np.mean(e**2))


def test_joint_that_does_not_move_keeps_its_prior():
    q_d, A, h = _problem()
    e = np.random.default_rng(1).standard_normal((len(q_d), 2)) * 1e-3
    r0 = np.full((15, 6), 0.01)
    r = direct_feedforward([(A, h, e)], preview_regressors(q_d, 15), r0, weights=np.ones(len(q_d)), rho=1e-4)
    np.testing.assert_allclose(r[:, 3], r0[:, 3], atol=1e-9)
    assert np.all(np.isfinite(r))


def test_direct_recovers_a_scheduled_controller():
    # basis [φ, φ ψ̃] with a known ψ̃: both halves of θ are recovered from the error alone
    q_d, A, h = _problem()
    n = len(q_d)
    psi = np.column_stack([0.3 * np.sin(0.7 * np.arange(n) * 0.012 + j) for j in range(6)])
    phi = preview_regressors(q_d, 15)
    basis = np.concatenate([phi, phi * psi[:, :, None]], axis=2)
    theta_true = np.zeros((30, 6))
    theta_true[0] = [0.3, 0.25, 0.2, 0.0, 0.15, 0.1]
    theta_true[15] = [0.2, -0.1, 0.1, 0.0, 0.05, 0.0]  # s(1, j)
    e = predict_error_change(A, h, np.einsum("kjp,pj->kj", basis, theta_true))
    theta = direct_feedforward([(A, h, e)], basis, np.zeros((30, 6)), weights=np.ones(n), rho=1e-12)
    resid = e - predict_error_change(A, h, np.einsum("kjp,pj->kj", basis, theta))
    assert np.sqrt(np.mean(resid**2)) < 1e-3 * np.sqrt(np.mean(e**2))
    # without the scheduled columns the same error cannot be explained
    r = direct_feedforward([(A, h, e)], phi, np.zeros((15, 6)), weights=np.ones(n), rho=1e-12)
    resid_plain = e - predict_error_change(A, h, np.einsum("kjp,pj->kj", phi, r))
    assert np.sqrt(np.mean(resid_plain**2)) > 0.05 * np.sqrt(np.mean(e**2))


def test_pairwise_gram_equals_the_full_response_matrix():
    """The Gram matrix built per joint pair equals ``Cᵀ W C`` of the explicit response matrix."""
    q_d, A, h = _problem(n=300)
    rng = np.random.default_rng(7)
    phi = preview_regressors(q_d, 15)
    basis = np.concatenate([phi, phi * rng.uniform(-0.3, 0.3, (len(q_d), 6, 1))], axis=2)
    e = rng.standard_normal((len(q_d), 2)) * 1e-3
    e[::17] = np.nan  # masked samples
    w = np.where(np.arange(len(q_d)) % 5 == 0, 0.0, 1.0)
    joint = (np.broadcast_to(0.3 * np.eye(6), (len(q_d), 6, 6)), h, rng.standard_normal((len(q_d), 6)) * 1e-3)
    terms = [(A, h, e), joint]
    theta = direct_feedforward(terms, basis, np.zeros((30, 6)), weights=w, rho=1e-2)  # well conditioned
    # reference: every column's response written out, the normal equations formed densely
    n, n_p = len(q_d), 30
    G = np.zeros((6 * n_p, 6 * n_p))
    b = np.zeros(6 * n_p)
    for A_t, h_t, e_t in terms:
        ok = np.all(np.isfinite(e_t), axis=1) & (w > 0)
        C = np.zeros((6 * n_p, n, A_t.shape[1]))
        for j in range(6):
            for i in range(n_p):
                dq = np.zeros((n, 6))
                dq[:, j] = basis[:, j, i]
                C[n_p * j + i] = predict_error_change(A_t, h_t, dq)
        Cw = C * np.where(ok, w, 0.0)[None, :, None]
        G += Cw.reshape(6 * n_p, -1) @ C.reshape(6 * n_p, -1).T
        b += Cw.reshape(6 * n_p, -1) @ np.where(ok[:, None], e_t, 0.0).reshape(-1)
    d = np.sqrt(np.diag(G))
    per_joint = np.maximum([d[n_p * j:n_p * (j + 1)].max() for j in range(6)], 1e-3 * d.max())
    scale = np.repeat(per_joint, n_p)
    ref = np.linalg.solve(G / np.outer(scale, scale) + 1e-2 * np.eye(6 * n_p), b / scale) / scale
    np.testing.assert_allclose(theta, ref.reshape(6, n_p).T, rtol=1e-8, atol=1e-12 * np.abs(ref).max())


def test_command_effect_removes_the_predicted_change():
    """``e − A (h ∗ dq)``: a pure delay of one cycle and an identity Jacobian shift dq by one sample."""
    from flexpath.method.direct import command_effect

    n = 50
    rng = np.random.default_rng(0)
    A = np.zeros((n, 6, 6))
    A[:, np.arange(6), np.arange(6)] = 1.0
    h = np.zeros((3, 6))
    h[0] = 1.0  # the joint follows its command one cycle later
    e = rng.standard_normal((n, 6))
    dq = rng.standard_normal((n, 6))
    (_, _, e2), = command_effect([(A, h, e)], dq)
    np.testing.assert_allclose(e2[1:], e[1:] - dq[:-1])
    np.testing.assert_allclose(e2[0], e[0])


def test_model_prior_keeps_what_the_data_do_not_see_at_the_model():
    from flexpath.method.feedforward import model_inverse_coefficients

    q_d, A, h = _problem()
    n = len(q_d)
    phi = preview_regressors(q_d, 15)
    r_true = np.zeros((15, 6))
    r_true[0] = [0.3, 0.25, 0.2, 0.0, 0.15, 0.1]
    e = predict_error_change(A, h, np.einsum("kji,ij->kj", phi, r_true))
    r_m, M = model_inverse_coefficients(h, n_d=15, cycle_s=0.012, gram=True)
    np.testing.assert_allclose(r_m, model_inverse_coefficients(h, n_d=15, cycle_s=0.012))
    assert np.allclose(M, np.transpose(M, (0, 2, 1))) and np.all(np.linalg.eigvalsh(M) > -1e-12)
    M[5] = 0.0  # A6 without a model prior
    r0 = np.zeros((15, 6))
    plain = direct_feedforward([(A, h, e)], phi, r0, weights=np.ones(n), rho=1e-10)
    kw = dict(weights=np.ones(n), rho=1e-10, metric=M, metric_centre=r_m)
    np.testing.assert_allclose(direct_feedforward([(A, h, e)], phi, r0, metric_weight=0.0, **kw), plain)
    # weak: the data still win where they are (the error is explained) …
    weak = direct_feedforward([(A, h, e)], phi, r0, metric_weight=1e-6, **kw)
    resid = e - predict_error_change(A, h, np.einsum("kji,ij->kj", phi, weak))
    assert np.sqrt(np.mean(resid**2)) < 1e-2 * np.sqrt(np.mean(e**2))
    # … but not where they are not: the unexcited directions moved to the model (nearer r_m in its metric)
    assert np.abs(weak[:, 0] - plain[:, 0]).max() > 1e-3
    for j in (0, 1, 2, 4):
        dist = [float((r[:, j] - r_m[:, j]) @ M[j] @ (r[:, j] - r_m[:, j])) for r in (weak, plain)]
        assert dist[0] < 0.5 * dist[1]
    # strong: the model wins on the joints that have it, a joint without a metric is not touched
    strong = direct_feedforward([(A, h, e)], phi, r0, metric_weight=1e8, **kw)
    np.testing.assert_allclose(strong[:, [0, 1, 2, 4]], r_m[:, [0, 1, 2, 4]], atol=1e-3)
    np.testing.assert_allclose(strong[:, 3], r0[:, 3], atol=1e-9)  # A4 has no data: μ = 0, its ridge prior
    assert np.abs(strong[:, 5] - r_m[:, 5]).max() > 0.01
    # with the floor a joint without data gets the prior of the joint with the most: A4 goes to its model inverse
    floored = direct_feedforward([(A, h, e)], phi, r0, metric_weight=1e-6, metric_floor=1.0, **kw)
    assert np.abs(r_m[:, 3]).max() > 0.1
    np.testing.assert_allclose(floored[:, 3], r_m[:, 3], atol=1e-3 * np.abs(r_m[:, 3]).max())



def test_model_prior_metric_fits_the_layout_of_theta():
    from flexpath.training.level3 import model_prior_metric
    from flexpath.controller.feedforward import FeedforwardController

    n_d, n = 4, 50
    rng = np.random.default_rng(3)
    z = np.zeros((n_d, 6))
    ctrl = FeedforwardController(cycle_s=0.012, n_d=n_d, r=np.full((n_d, 6), 0.1), s=z + 0.2, psi_ref=np.ones(6),
                                 coupling=z, psi_bounds=None)
    grams = np.stack([np.eye(n_d) * (j + 1) for j in range(6)])
    r_m = rng.standard_normal((n_d, 6))
    psi = 0.5 + rng.standard_normal((n, 6))
    mask = np.ones(n, bool)
    joints = np.array([True, True, True, False, False, True])
    metric, centre = model_prior_metric(ctrl, r_m, grams, psi, mask, joints)
    assert metric.shape == (6, 3 * n_d, 3 * n_d) and centre.shape == ctrl.theta.shape == (3 * n_d, 6)
    m1, m2 = psi.mean(axis=0), (psi**2).mean(axis=0)
    for j in range(6):
        if not joints[j]:
            assert not metric[j].any()
            np.testing.assert_array_equal(centre[:, j], ctrl.theta[:, j])
            continue
        np.testing.assert_allclose(metric[j, :n_d, :n_d], grams[j])
        np.testing.assert_allclose(metric[j, :n_d, n_d:2 * n_d], m1[j] * grams[j])
        np.testing.assert_allclose(metric[j, n_d:2 * n_d, n_d:2 * n_d], m2[j] * grams[j])
        assert not metric[j, 2 * n_d:].any() and not metric[j, :, 2 * n_d:].any()  # not on the coupling
        np.testing.assert_allclose(centre[:n_d, j], r_m[:, j])
        assert not centre[n_d:, j].any()  # s and c centred at 0
        # the metric of r + s ψ̃ averaged over the path: θᵀ metric θ = mean_k (r + s ψ̃_k)ᵀ M (r + s ψ̃_k)
        th = rng.standard_normal(2 * n_d)
        direct = np.mean([(th[:n_d] + th[n_d:] * p) @ grams[j] @ (th[:n_d] + th[n_d:] * p) for p in psi[:, j]])
        np.testing.assert_allclose(th @ metric[j, :2 * n_d, :2 * n_d] @ th, direct)
