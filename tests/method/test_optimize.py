"""Tests of Level 2 (flexpath.method.optimize): the O(N) banded solver against the
dense lifted system of Eq. 3, the lifted operator, and the estimation properties."""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from flexpath.method import optimize
from flexpath.method.optimize import (
    dense_solve,
    lifted_matrix,
    objective,
    predict_error_change,
    solve_commands,
    sparse_solve,
)

REPO = Path(__file__).resolve().parents[2]


def random_problem(
    n: int, p: int, n_s: int, *, rng: np.random.Generator, zero_weights: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """Well-posed random problem: A ~ N(0,1), h in (0.05, 1], e ~ N(0, 1e-3²)."""
    A = rng.standard_normal((n, p, 6))
    h = rng.uniform(0.05, 1.0, (n_s, 6)) / n_s
    e = rng.standard_normal((n, p)) * 1e-3
    w = None
    if zero_weights:
        w = rng.uniform(0.2, 3.0, n)
        w[rng.random(n) < 0.25] = 0.0
        w[n // 3 : n // 3 + 5] = 0.0  # a masked stretch
    return A, h, e, w


def rel_diff(x: np.ndarray, ref: np.ndarray) -> float:
    return float(np.max(np.abs(x - ref)) / np.max(np.abs(ref)))


# --------------------------------------------------------------------------- banded == dense


# every combination at N = 50; at N = 300 every (p, n_s) with lam1 / weights alternating
CASES = list(itertools.product((50,), (2, 3, 6), (1, 3, 10), (0.0, 0.05), (False, True))) + [
    (300, p, n_s, (0.0, 0.05)[k % 2], bool((k // 2) % 2))
    for k, (p, n_s) in enumerate(itertools.product((2, 3, 6), (1, 3, 10)))
]


@pytest.mark.parametrize("n,p,n_s,lam1,zero_weights", CASES)
def test_banded_equals_dense(n, p, n_s, lam1, zero_weights):
    rng = np.random.default_rng(1000 * n + 100 * p + 10 * n_s + int(zero_weights))
    A, h, e, w = random_problem(n, p, n_s, rng=rng, zero_weights=zero_weights)
    x_band = solve_commands(A, h, e, lam0=1e-3, lam1=lam1, weights=w)
    x_dense = dense_solve(A, h, e, lam0=1e-3, lam1=lam1, weights=w)
    assert x_band.shape == (n, 6)
    assert rel_diff(x_band, x_dense) < 1e-10


def test_banded_equals_dense_n1000():
    rng = np.random.default_rng(7)
    A, h, e, w = random_problem(1000, 2, 10, rng=rng, zero_weights=True)
    lam0 = np.array([1e-3, 2e-3, 5e-4, 1e-3, 1e-2, 1e-3])
    lam1 = np.array([0.05, 0.0, 0.1, 0.02, 0.0, 0.3])
    x_band = solve_commands(A, h, e, lam0=lam0, lam1=lam1, weights=w)
    x_dense = dense_solve(A, h, e, lam0=lam0, lam1=lam1, weights=w)
    assert rel_diff(x_band, x_dense) < 1e-10


@pytest.mark.parametrize("p,n_s", list(itertools.product((2, 3, 6), (1, 3, 10))))
def test_banded_equals_sparse_n1000(p, n_s):
    rng = np.random.default_rng(10 * p + n_s)
    A, h, e, w = random_problem(1000, p, n_s, rng=rng, zero_weights=True)
    x_band = solve_commands(A, h, e, lam0=1e-3, lam1=0.05, weights=w)
    x_sparse = sparse_solve(A, h, e, lam0=1e-3, lam1=0.05, weights=w)
    assert rel_diff(x_band, x_sparse) < 1e-10


@pytest.mark.parametrize("n,n_s", [(1, 3), (2, 3), (4, 10), (10, 10), (11, 10)])
def test_short_trajectories(n, n_s):
    """N ≤ n_s (fewer samples than taps) and N = 1 still match the dense system."""
    rng = np.random.default_rng(n + n_s)
    A, h, e, _ = random_problem(n, 3, n_s, rng=rng)
    for lam1 in (0.0, 0.1):
        x_band = solve_commands(A, h, e, lam0=1e-3, lam1=lam1)
        x_dense = dense_solve(A, h, e, lam0=1e-3, lam1=lam1)
        np.testing.assert_allclose(x_band, x_dense, rtol=0, atol=1e-10 * max(np.abs(x_dense).max(), 1e-300))


def test_lam0_zero_allowed_with_smoothness():
    rng = np.random.default_rng(3)
    A, h, e, w = random_problem(120, 2, 3, rng=rng, zero_weights=True)
    lam0 = np.array([0.0, 1e-3, 0.0, 1e-3, 1e-3, 0.0])
    x_band = solve_commands(A, h, e, lam0=lam0, lam1=0.1, weights=w)
    x_dense = dense_solve(A, h, e, lam0=lam0, lam1=0.1, weights=w)
    assert rel_diff(x_band, x_dense) < 1e-8


def test_assembly_independent_of_chunking():
    rng = np.random.default_rng(4)
    A, h, e, w = random_problem(100, 3, 4, rng=rng, zero_weights=True)
    w = np.ones(100) if w is None else w
    l0 = np.full(6, 1e-3)
    l1 = np.full(6, 0.1)
    ST = optimize._gram_time_last(A, w, h.shape[0] + 1)
    ref = optimize._assemble_banded(ST, h, l0, l1, n=100)
    for chunk in (1, 7, 33, 100, 1000):
        ab = optimize._assemble_banded(ST, h, l0, l1, n=100, chunk=chunk)
        np.testing.assert_allclose(ab, ref, rtol=1e-13, atol=1e-15 * np.abs(ref).max())


# --------------------------------------------------------------------------- masking


def test_nan_in_e_is_a_zero_weight():
    rng = np.random.default_rng(5)
    A, h, e, _ = random_problem(200, 2, 5, rng=rng)
    missing = rng.random(200) < 0.2
    e_nan = e.copy()
    e_nan[missing, rng.integers(0, 2, missing.sum())] = np.nan
    A_nan = A.copy()
    A_nan[np.flatnonzero(missing)[:3]] = np.nan  # a Jacobian without data does not matter
    w = np.where(missing, 0.0, 1.0)
    x_nan = solve_commands(A_nan, h, e_nan, lam0=1e-3, lam1=0.01)
    x_w = solve_commands(A, h, np.where(missing[:, None], 0.0, e), lam0=1e-3, lam1=0.01, weights=w)
    assert np.all(np.isfinite(x_nan))
    np.testing.assert_allclose(x_nan, x_w, rtol=1e-12, atol=1e-15)
    # and masking really changes the answer
    x_all = solve_commands(A, h, e, lam0=1e-3, lam1=0.01)
    assert rel_diff(x_nan, x_all) > 1e-2


def test_weights_scale_like_repeated_samples():
    """w_k = 2 is the same as the sample counted twice (objective doubles)."""
    rng = np.random.default_rng(6)
    A, h, e, _ = random_problem(80, 3, 3, rng=rng)
    w = np.full(80, 2.0)
    x1 = solve_commands(A, h, e, lam0=2e-3, lam1=0.2, weights=w)
    x2 = solve_commands(A, h, e, lam0=1e-3, lam1=0.1)
    np.testing.assert_allclose(x1, x2, rtol=1e-10, atol=1e-14)


# --------------------------------------------------------------------------- lifted operator


def dense_lifted_reference(A: np.ndarray, h: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """Eq. 3 written out sample by sample with explicit G_i = diag(h_i)."""
    n, p, _ = A.shape
    out = np.zeros((n, p))
    for k in range(n):
        for i in range(1, h.shape[0] + 1):
            if k - i >= 0:
                out[k] += A[k] @ np.diag(h[i - 1]) @ dq[k - i]
    return out


@pytest.mark.parametrize("n,p,n_s", [(40, 2, 1), (40, 3, 3), (40, 6, 10), (5, 2, 10)])
def test_predict_error_change_equals_lifted_product(n, p, n_s):
    rng = np.random.default_rng(n + p + n_s)
    A, h, _, _ = random_problem(n, p, n_s, rng=rng)
    dq = rng.standard_normal((n, 6))
    ref = dense_lifted_reference(A, h, dq)
    np.testing.assert_allclose(predict_error_change(A, h, dq), ref, rtol=1e-12, atol=1e-14)
    L = lifted_matrix(A, h)
    assert L.shape == (n * p, 6 * n)
    np.testing.assert_allclose((L @ dq.ravel()).reshape(n, p), ref, rtol=1e-12, atol=1e-14)


def test_causal_structure():
    """e(k) depends only on Δq_c(k−1) … Δq_c(k−n_s)."""
    rng = np.random.default_rng(8)
    n, p, n_s = 60, 2, 4
    A, h, _, _ = random_problem(n, p, n_s, rng=rng)
    dq = rng.standard_normal((n, 6))
    base = predict_error_change(A, h, dq)
    for m in (0, 17, n - 3, n - 1):
        for j in range(6):
            pert = dq.copy()
            pert[m, j] += 1.0
            changed = np.flatnonzero(np.any(np.abs(predict_error_change(A, h, pert) - base) > 1e-12, axis=1))
            expected = np.arange(m + 1, min(m + n_s, n - 1) + 1)
            np.testing.assert_array_equal(changed, expected)
    # the same pattern in the sparse lifted matrix: block (k, m) ≠ 0 only for 1 ≤ k − m ≤ n_s
    L = lifted_matrix(A, h).tocoo()
    lag = L.row // p - L.col // 6
    assert lag.min() == 1 and lag.max() == n_s


# --------------------------------------------------------------------------- estimation properties


def test_solution_is_the_minimiser_of_the_objective():
    rng = np.random.default_rng(9)
    A, h, e, w = random_problem(150, 3, 5, rng=rng, zero_weights=True)
    opts = dict(lam0=np.linspace(1e-4, 1e-3, 6), lam1=np.linspace(0.0, 0.1, 6), weights=w)
    x = solve_commands(A, h, e, **opts)
    j0 = objective(A, h, e, x, **opts)
    for _ in range(5):
        v = rng.standard_normal(x.shape) * np.abs(x).max() * 1e-2
        jp = objective(A, h, e, x + v, **opts)
        jm = objective(A, h, e, x - v, **opts)
        assert jp > j0 and jm > j0
        # zero gradient: the first-order term (jp − jm)/2 vanishes against the quadratic one
        assert abs(jp - jm) <= 1e-6 * (jp + jm - 2 * j0)


def test_residual_decreases_as_lam0_goes_to_zero():
    rng = np.random.default_rng(10)
    A, h, _, _ = random_problem(200, 3, 3, rng=rng)
    dq_true = rng.standard_normal((200, 6)) * 1e-3
    e = predict_error_change(A, h, dq_true)  # consistent: an exact solution exists
    lams = 10.0 ** np.arange(0, -9, -1)
    residuals, norms = [], []
    for lam0 in lams:
        x = solve_commands(A, h, e, lam0=lam0)
        residuals.append(np.sum((e - predict_error_change(A, h, x)) ** 2))
        norms.append(np.linalg.norm(x))
    assert np.all(np.diff(residuals) < 0)
    assert np.all(np.diff(norms) > 0)  # Tikhonov: the price is a larger modification
    assert residuals[-1] < 1e-10 * residuals[0]


def test_recovers_known_commands():
    """p = 6, invertible A_k, minimum-phase h: small λ0 gives back Δq_c, except the
    never-observed last sample, which the prior sets to 0."""
    rng = np.random.default_rng(11)
    n, n_s = 400, 10
    A = np.eye(6) + 0.2 * rng.standard_normal((n, 6, 6))
    h = 0.5 ** np.arange(n_s)[:, None] * rng.uniform(0.5, 1.0, (1, 6))  # h_1 dominates: minimum phase
    t = np.arange(n)
    dq_true = 1e-3 * np.sin(2 * np.pi * t[:, None] / rng.uniform(30, 90, 6) + rng.uniform(0, 6, 6))
    e = predict_error_change(A, h, dq_true)
    x = solve_commands(A, h, e, lam0=1e-12)
    assert np.max(np.abs(x[:-1] - dq_true[:-1])) < 1e-6 * np.max(np.abs(dq_true))
    assert np.max(np.abs(x[-1])) < 1e-12


def test_regularisation_smooths_noisy_errors():
    """The estimation reading: with noisy e the regularised estimate (smoothness
    prior) is closer to the truth than the exact solution of Eq. 3, which
    amplifies the noise through the inverse of the lag filter."""
    rng = np.random.default_rng(12)
    n, n_s = 600, 10
    A = np.eye(6) + 0.1 * rng.standard_normal((n, 6, 6))
    i = np.arange(1, n_s + 1)[:, None]
    h = i * np.exp(-i / 2.0)
    h = np.broadcast_to(h / h.sum(), (n_s, 6)).copy()
    t = np.arange(n)
    dq_true = 1e-3 * np.sin(2 * np.pi * t[:, None] / rng.uniform(60, 150, 6) + rng.uniform(0, 6, 6))
    e = predict_error_change(A, h, dq_true) + rng.normal(0.0, 1e-5, (n, 6))
    x_exact = solve_commands(A, h, e, lam0=1e-12)
    x_est = solve_commands(A, h, e, lam0=1e-6, lam1=1e-2)
    err_exact = np.sqrt(np.mean((x_exact[: n - n_s] - dq_true[: n - n_s]) ** 2))
    err_est = np.sqrt(np.mean((x_est[: n - n_s] - dq_true[: n - n_s]) ** 2))
    assert err_est < 0.5 * err_exact


# --------------------------------------------------------------------------- input checks


def test_refuses_nonpositive_lam0_without_smoothness():
    rng = np.random.default_rng(13)
    A, h, e, _ = random_problem(20, 2, 3, rng=rng)
    with pytest.raises(ValueError, match="lam0 must be > 0"):
        solve_commands(A, h, e, lam0=0.0)
    with pytest.raises(ValueError, match=r"joints \[2\]"):
        solve_commands(A, h, e, lam0=[1, 1, 0, 1, 1, 1], lam1=0.0)
    with pytest.raises(ValueError, match=r"joints \[2\]"):
        solve_commands(A, h, e, lam0=[1, 1, 0, 1, 1, 1], lam1=[1, 1, 0, 1, 1, 1])
    with pytest.raises(ValueError, match=">= 0"):
        solve_commands(A, h, e, lam0=-1e-3, lam1=1.0)
    with pytest.raises(ValueError, match="lam1"):
        solve_commands(A, h, e, lam0=1e-3, lam1=-1.0)
    with pytest.raises(ValueError, match=r"shape \(6,\)"):
        solve_commands(A, h, e, lam0=np.ones(5))
    for solver in (dense_solve, sparse_solve):
        with pytest.raises(ValueError, match="lam0 must be > 0"):
            solver(A, h, e, lam0=0.0)


def test_shape_and_value_errors_say_what_is_expected():
    rng = np.random.default_rng(14)
    A, h, e, _ = random_problem(20, 2, 3, rng=rng)
    with pytest.raises(ValueError, match=r"A: expected shape \(N, p, 6\)"):
        solve_commands(A[:, :, :5], h, e, lam0=1e-3)
    with pytest.raises(ValueError, match=r"h: expected shape \(n_s, 6\)"):
        solve_commands(A, h[:, :3], e, lam0=1e-3)
    with pytest.raises(ValueError, match=r"e: expected shape \(N, p\) = \(20, 2\)"):
        solve_commands(A, h, e[:10], lam0=1e-3)
    with pytest.raises(ValueError, match="weights: expected shape"):
        solve_commands(A, h, e, lam0=1e-3, weights=np.ones(19))
    with pytest.raises(ValueError, match="weights: must be finite and >= 0"):
        solve_commands(A, h, e, lam0=1e-3, weights=-np.ones(20))
    A_bad = A.copy()
    A_bad[4, 0, 0] = np.nan
    with pytest.raises(ValueError, match=r"A: NaN or inf at samples \[4\]"):
        solve_commands(A_bad, h, e, lam0=1e-3)
    with pytest.raises(ValueError, match=r"dq_c: expected shape"):
        predict_error_change(A, h, np.zeros((20, 5)))


# --------------------------------------------------------------------------- benchmark CLI


def test_benchmark_cli_writes_json(tmp_path):
    out = tmp_path / "bench.json"
    cmd = [
        sys.executable, "-m", "benchmarks", "optimizer",
        "--optimizer-sizes", "100,300", "--optimizer-dense-max-n", "300",
        "--repeats", "1", "--json", str(out),
    ]  # fmt: skip
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text())
    res = data["optimizer"]
    for key in ("speedup_vs_dense_n2000", "max_rel_diff", "scaling_exponent", "n50000_s", "rows"):
        assert key in res
    assert [r["n"] for r in res["rows"]] == [100, 300]
    assert res["max_rel_diff"] < 1e-6
    assert data["environment"]["blas_threads_env"]["OPENBLAS_NUM_THREADS"] is not None
    bad = subprocess.run(
        [sys.executable, "-m", "benchmarks", "no-such-benchmark"], cwd=REPO, capture_output=True, text=True
    )
    assert bad.returncode != 0 and "unknown benchmark" in bad.stderr


def test_solve_terms_equals_dense_sum_of_terms():
    """Two terms with their own taps: banded solution = dense stacked solution."""
    from flexpath.method.optimize import lifted_matrix, solve_terms

    rng = np.random.default_rng(11)
    n = 120
    A1, A2 = rng.standard_normal((n, 2, 6)), rng.standard_normal((n, 1, 6))
    h1 = np.abs(rng.standard_normal((4, 6))); h1 /= h1.sum(0)
    h2 = rng.standard_normal((6, 6)) * 0.3
    e1, e2 = rng.standard_normal((n, 2)), rng.standard_normal((n, 1))
    w1 = rng.uniform(0, 2, n); w1[::7] = 0
    lam0, lam1 = 1e-3, 0.05
    x = solve_terms([(A1, h1, e1, w1), (A2, h2, e2, None)], lam0=lam0, lam1=lam1)
    L1 = lifted_matrix(A1, h1).toarray()
    L2 = lifted_matrix(A2, h2).toarray()
    W1 = np.repeat(w1, 2)
    D = np.eye(6 * n) - np.eye(6 * n, k=-6)
    M = L1.T @ (W1[:, None] * L1) + L2.T @ L2 + lam0 * np.eye(6 * n) + lam1 * D.T @ D
    b = L1.T @ (W1 * e1.ravel()) + L2.T @ e2.ravel()
    ref = np.linalg.solve(M, b).reshape(n, 6)
    assert np.max(np.abs(x - ref)) / np.max(np.abs(ref)) < 1e-9
