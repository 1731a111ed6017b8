r"""The lifted system of Eq. 3 and its reference solves (Lange & Hirzinger 1999, §2.2).

The model
---------
Level 1 gives, per joint ``j``, an impulse response from commanded to measured
(motor-side) angle.  For a *change* of the commands the bias ``q0`` cancels, so a
command modification ``Δq_c = q_c* − q_c`` changes the measured angles by
(``h[i-1]`` is the coefficient of lag ``i``; it equals ``g_j(i-1)`` of Eq. 1)::

    δq(k) = Σ_{i=1}^{n_s} G_i Δq_c(k−i),     G_i = diag(h_i),     Δq_c(k<0) = 0

The cartesian control error of Eq. 2, ``e(k) = Φ(k) J(k) (q_d(k) − q(k))``, is
``p``-dimensional (``p = 2`` in the coordinate system of motion, 3 for position,
6 for the full pose).  With ``A_k = Φ(k) J(k)`` (``p × 6``) the commands
``q_c + Δq_c`` would leave the error ``e(k) − A_k δq(k)``, so the optimal
modification solves the lifted system of Eq. 3 (block row ``k``, ``k = 0..N−1``)::

    e(k) ≈ A_k Σ_{i=1}^{n_s} G_i Δq_c(k−i)              (Eq. 3)
    e    ≈ L Δq_c,   L : (N·p × 6N), block (k, n) = A_k G_{k−n}  for 1 ≤ k−n ≤ n_s

Estimation instead of solving ("inverse Kalman filter")
-------------------------------------------------------
The paper does not solve Eq. 3 exactly but *estimates* ``Δq_c`` with an inverse
Kalman filter, which smooths when ``e`` is noisy.  Read Eq. 3 as a linear
measurement of the unknown ``Δq_c`` with Gaussian noise and put a Gaussian prior
on ``Δq_c``::

    e(k) = A_k Σ_i G_i Δq_c(k−i) + v(k),      v(k) ~ N(0, σ_e² / w_k · I_p)
    Δq_c(k, j)                    ~ N(0, σ_e² / λ0_j)         (size prior)
    Δq_c(k, j) − Δq_c(k−1, j)     ~ N(0, σ_e² / λ1_j)         (smoothness prior)

``w_k ≥ 0`` weights the samples (0 for a missing external measurement: a sample
without measurement carries no information).  The posterior of this
linear-Gaussian problem is Gaussian; its mean (= MAP estimate, = what a Kalman
filter + Rauch–Tung–Striebel smoother over the window state
``[Δq_c(k−1) … Δq_c(k−n_s)]`` returns) minimises ``σ_e² ×`` the negative
log-posterior::

    J(Δq_c) = Σ_k w_k ‖e(k) − A_k Σ_i G_i Δq_c(k−i)‖²
            + Σ_k Δq_c(k)ᵀ Λ0 Δq_c(k)
            + Σ_k (Δq_c(k) − Δq_c(k−1))ᵀ Λ1 (Δq_c(k) − Δq_c(k−1))

with ``Λ0 = diag(λ0_j)``, ``λ0_j = σ_e² / σ_Δq,j²`` (Tikhonov) and
``Λ1 = diag(λ1_j)``; all sums run over ``k = 0..N−1`` with ``Δq_c(−1) = 0``
(the modification starts from rest).  Setting the gradient to zero gives the
normal equations (``W = diag(w_k) ⊗ I_p``, ``D`` the first difference)::

    M Δq_c = b,     M = Lᵀ W L + I_N ⊗ Λ0 + (Dᵀ D) ⊗ Λ1,     b = Lᵀ W e

whose inverse, times ``σ_e²``, is the posterior covariance.

What is here
------------
The input checks shared with the O(N) solver (:mod:`flexpath.method.optimize`),
the lifted operator ``L`` applied in ``O(N · n_s)``
(:func:`predict_error_change`) and built as a sparse matrix
(:func:`lifted_matrix`), the cost ``J`` (:func:`objective`), and two reference
solves of the normal equations: :func:`dense_solve` (the explicit Eq. 3 with
dense LAPACK, ``O(N³)``) and :func:`sparse_solve` (scipy.sparse + SuperLU).
"""

from __future__ import annotations

import logging

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg

from flexpath.conventions import N_JOINTS

__all__ = [
    "dense_solve",
    "lifted_matrix",
    "objective",
    "predict_error_change",
    "sparse_solve",
]

log = logging.getLogger(__name__)

# ---------------------------------------------------------------------------
# input checking
# ---------------------------------------------------------------------------


def _as_lambda(value: float | np.ndarray, name: str) -> np.ndarray:
    """Return a regularisation weight as a ``(6,)`` float array (checked ≥ 0)."""
    lam = np.asarray(value, dtype=float)
    if lam.ndim == 0:
        lam = np.full(N_JOINTS, float(lam))
    if lam.shape != (N_JOINTS,):
        raise ValueError(
            f"{name}: expected a scalar or shape ({N_JOINTS},) (one per joint), got shape {lam.shape}"
        )
    if not np.all(np.isfinite(lam)) or np.any(lam < 0):
        raise ValueError(f"{name}: weights must be finite and >= 0, got {lam.tolist()}")
    return lam


def _check_lambdas(lam0: float | np.ndarray, lam1: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Check ``λ0``, ``λ1`` and refuse a problem that may be singular."""
    l0 = _as_lambda(lam0, "lam0")
    l1 = _as_lambda(lam1, "lam1")
    bad = np.flatnonzero((l0 <= 0) & (l1 <= 0))
    if bad.size:
        raise ValueError(
            f"lam0 must be > 0 for joints {bad.tolist()} (lam1 is 0 there): without it the "
            "normal equations are singular (p < 6 and the last sample is never observed); "
            "use lam0 = sigma_e**2 / sigma_dq**2 > 0, e.g. 1e-6, or give lam1 > 0 for those joints"
        )
    return l0, l1


def _check_model(A: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    A = np.asarray(A, dtype=float)
    h = np.asarray(h, dtype=float)
    if A.ndim != 3 or A.shape[2] != N_JOINTS or A.shape[0] < 1 or A.shape[1] < 1:
        raise ValueError(
            f"A: expected shape (N, p, {N_JOINTS}) (A_k = Phi(k) J(k), time first), got {A.shape}"
        )
    if h.ndim != 2 or h.shape[1] != N_JOINTS or h.shape[0] < 1:
        raise ValueError(
            f"h: expected shape (n_s, {N_JOINTS}) (h[i-1] = impulse-response coefficient of lag i), "
            f"got {h.shape}"
        )
    if not np.all(np.isfinite(h)):
        raise ValueError("h: impulse response contains NaN or inf")
    return A, h


def _check_problem(
    A: np.ndarray, h: np.ndarray, e: np.ndarray, weights: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Validate shapes; return ``A, h, e, w`` with masked samples zeroed.

    A sample ``k`` is masked (``w_k = 0``) when ``weights[k] == 0`` or any
    component of ``e[k]`` is NaN; masked rows of ``e`` and ``A`` are set to 0 so
    that they contribute nothing (NaN never reaches the solver).
    """
    A, h = _check_model(A, h)
    n, p, _ = A.shape
    e = np.asarray(e, dtype=float)
    if e.shape != (n, p):
        raise ValueError(f"e: expected shape (N, p) = ({n}, {p}) to match A, got {e.shape}")
    if weights is None:
        w = np.ones(n)
    else:
        w = np.asarray(weights, dtype=float)
        if w.shape != (n,):
            raise ValueError(f"weights: expected shape (N,) = ({n},), got {w.shape}")
        if not np.all(np.isfinite(w)) or np.any(w < 0):
            raise ValueError("weights: must be finite and >= 0 (use 0 to mask a sample)")
    missing = ~np.all(np.isfinite(e), axis=1)
    used = (w > 0) & ~missing
    if not np.all(np.isfinite(A[used])):
        bad = np.flatnonzero(used & ~np.all(np.isfinite(A), axis=(1, 2)))
        raise ValueError(
            f"A: NaN or inf at samples {bad[:10].tolist()} that carry weight; "
            "give them weight 0 or fix the Jacobian"
        )
    if np.any(missing & (w > 0)):
        log.debug("optimize: %d samples with NaN in e are masked", int(np.sum(missing & (w > 0))))
    w = np.where(used, w, 0.0)
    e = np.where(used[:, None], e, 0.0)
    A = np.where(used[:, None, None], A, 0.0)
    return A, h, e, w


# ---------------------------------------------------------------------------
# the lifted operator
# ---------------------------------------------------------------------------


def predict_error_change(A: np.ndarray, h: np.ndarray, dq_c: np.ndarray) -> np.ndarray:
    r"""Apply the lifted operator of Eq. 3 in ``O(N · n_s)``.

    Parameters
    ----------
    A : (N, p, 6) ndarray
        ``A_k = Φ(k) J(k)``, m/rad (or rad/rad for orientation rows).
    h : (n_s, 6) ndarray
        Impulse responses, ``h[i-1, j]`` = coefficient of lag ``i`` of joint ``j``.
    dq_c : (N, 6) ndarray
        Command modification ``Δq_c``, rad.

    Returns
    -------
    (N, p) ndarray
        ``L Δq_c``: the modelled change of the cartesian error; the commands
        ``q_c + Δq_c`` are predicted to leave the error ``e − L Δq_c``.

    Notes
    -----
    ::

        u(k)    = Σ_{i=1}^{n_s} h_i ∘ Δq_c(k−i)      (Δq_c(k<0) = 0)
        (LΔq)(k) = A_k u(k)

    Row ``k`` depends only on ``Δq_c(k−n_s) … Δq_c(k−1)`` (causal).
    """
    A, h = _check_model(A, h)
    n = A.shape[0]
    dq_c = np.asarray(dq_c, dtype=float)
    if dq_c.shape != (n, N_JOINTS):
        raise ValueError(f"dq_c: expected shape (N, {N_JOINTS}) = ({n}, {N_JOINTS}), got {dq_c.shape}")
    n_s = h.shape[0]
    # u(k) = Σ_i h_i ∘ Δq_c(k−i)
    u = np.zeros((n, N_JOINTS))
    for i in range(1, min(n_s, n - 1) + 1):
        u[i:] += h[i - 1] * dq_c[: n - i]
    # (LΔq)(k) = A_k u(k)
    return np.einsum("kpj,kj->kp", A, u)


def lifted_matrix(A: np.ndarray, h: np.ndarray) -> scipy.sparse.csr_array:
    r"""The lifted matrix ``L`` of Eq. 3 as a sparse matrix.

    Parameters
    ----------
    A : (N, p, 6) ndarray
        ``A_k = Φ(k) J(k)``.
    h : (n_s, 6) ndarray
        Impulse responses (``h[i-1]`` = lag ``i``).

    Returns
    -------
    scipy.sparse.csr_array, shape (N·p, 6N)
        Row ``k·p + c`` (sample ``k``, error component ``c``), column
        ``n·6 + j`` (sample ``n``, joint ``j``); block ``(k, n)`` is
        ``A_k diag(h_{k−n})`` for ``1 ≤ k − n ≤ n_s``.  ``L.ravel()``-compatible:
        ``(L @ dq_c.ravel()).reshape(N, p) == predict_error_change(A, h, dq_c)``.

    Notes
    -----
    ``N · p · 6 · n_s`` non-zeros; built in ``O(N · p · n_s)``.
    """
    A, h = _check_model(A, h)
    n, p, _ = A.shape
    n_s = h.shape[0]
    rows, cols, vals = [], [], []
    c_idx = np.arange(p)[:, None]
    j_idx = np.arange(N_JOINTS)[None, :]
    for i in range(1, min(n_s, n - 1) + 1):
        k = np.arange(i, n)
        # block (k, k−i) = A_k G_i
        vals.append((A[k] * h[i - 1]).ravel())
        rows.append(np.broadcast_to(k[:, None, None] * p + c_idx, (k.size, p, N_JOINTS)).ravel())
        cols.append(np.broadcast_to((k - i)[:, None, None] * N_JOINTS + j_idx, (k.size, p, N_JOINTS)).ravel())
    shape = (n * p, n * N_JOINTS)
    if not vals:
        return scipy.sparse.csr_array(shape)
    return scipy.sparse.csr_array(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=shape
    )


def objective(
    A: np.ndarray,
    h: np.ndarray,
    e: np.ndarray,
    dq_c: np.ndarray,
    *,
    lam0: float | np.ndarray,
    lam1: float | np.ndarray = 0.0,
    weights: np.ndarray | None = None,
) -> float:
    r"""The cost ``J(Δq_c)`` minimised by :func:`solve_commands`.

    Parameters are those of :func:`solve_commands` plus ``dq_c`` ``(N, 6)`` rad.
    Samples with NaN in ``e`` count with weight 0.

    Notes
    -----
    ::

        J = Σ_k w_k ‖e(k) − (LΔq_c)(k)‖² + Σ_k Δq_c(k)ᵀΛ0Δq_c(k)
          + Σ_k (Δq_c(k) − Δq_c(k−1))ᵀ Λ1 (Δq_c(k) − Δq_c(k−1)),  Δq_c(−1) = 0
    """
    l0 = _as_lambda(lam0, "lam0")
    l1 = _as_lambda(lam1, "lam1")
    A, h, e, w = _check_problem(A, h, e, weights)
    dq_c = np.asarray(dq_c, dtype=float)
    r = e - predict_error_change(A, h, dq_c)
    diff = np.diff(dq_c, axis=0, prepend=np.zeros((1, N_JOINTS)))
    return float(np.sum(w * np.sum(r * r, axis=1)) + np.sum(dq_c**2 @ l0) + np.sum(diff**2 @ l1))


# ---------------------------------------------------------------------------
# reference solvers
# ---------------------------------------------------------------------------


def _regulariser_diagonals(n: int, l0: np.ndarray, l1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Diagonal and (offset 6) off-diagonal of ``I_N ⊗ Λ0 + (DᵀD) ⊗ Λ1``."""
    dtd = np.full(n, 2.0)
    dtd[-1] = 1.0
    diag = (l0[None, :] + dtd[:, None] * l1[None, :]).ravel()
    off = -np.tile(l1, n - 1)
    return diag, off


def dense_solve(
    A: np.ndarray,
    h: np.ndarray,
    e: np.ndarray,
    *,
    lam0: float | np.ndarray,
    lam1: float | np.ndarray = 0.0,
    weights: np.ndarray | None = None,
) -> np.ndarray:
    r"""Reference: the dense lifted system of Eq. 3 solved with dense LAPACK.

    What one writes straight from the paper: build ``L`` (``N·p × 6N``) as a
    dense array, form ``M = LᵀWL + I⊗Λ0 + DᵀD⊗Λ1`` and ``b = LᵀWe``, solve with
    :func:`scipy.linalg.solve` (``assume_a='pos'``, Cholesky).  Same parameters
    and result as :func:`solve_commands`.

    Notes
    -----
    ``O(p N (6N)²)`` to form ``M`` plus ``O((6N)³/3)`` for the Cholesky;
    ``(6N)²`` doubles of memory (1.2 GB at ``N = 2000``).  For tests and
    benchmarks only.
    """
    l0, l1 = _check_lambdas(lam0, lam1)
    A, h, e, w = _check_problem(A, h, e, weights)
    n, p, _ = A.shape
    n_s = h.shape[0]
    # L[k, c, n, j] = (A_k G_{k−n})[c, j]
    L = np.zeros((n, p, n, N_JOINTS))
    for i in range(1, min(n_s, n - 1) + 1):
        k = np.arange(i, n)
        L[k, :, k - i, :] = A[k] * h[i - 1][None, :]
    L = L.reshape(n * p, n * N_JOINTS)
    w_rows = np.repeat(w, p)
    # M = Lᵀ W L + I⊗Λ0 + DᵀD⊗Λ1,   b = Lᵀ W e
    M = L.T @ (w_rows[:, None] * L)
    b = L.T @ (w_rows * e.ravel())
    del L
    diag, off = _regulariser_diagonals(n, l0, l1)
    idx = np.arange(n * N_JOINTS)
    M[idx, idx] += diag
    M[idx[:-N_JOINTS], idx[N_JOINTS:]] += off
    M[idx[N_JOINTS:], idx[:-N_JOINTS]] += off
    x = scipy.linalg.solve(M, b, assume_a="pos", overwrite_a=True, check_finite=False)
    return x.reshape(n, N_JOINTS)


def sparse_solve(
    A: np.ndarray,
    h: np.ndarray,
    e: np.ndarray,
    *,
    lam0: float | np.ndarray,
    lam1: float | np.ndarray = 0.0,
    weights: np.ndarray | None = None,
) -> np.ndarray:
    r"""Reference: Eq. 3 as a scipy.sparse lifted matrix, normal equations by SuperLU.

    ``L`` from :func:`lifted_matrix`, ``M = LᵀWL + I⊗Λ0 + DᵀD⊗Λ1`` in CSC,
    solved with :func:`scipy.sparse.linalg.spsolve` (default COLAMD ordering).
    Same parameters and result as :func:`solve_commands`.
    """
    l0, l1 = _check_lambdas(lam0, lam1)
    A, h, e, w = _check_problem(A, h, e, weights)
    n, p, _ = A.shape
    L = lifted_matrix(A, h)
    w_rows = np.repeat(w, p)
    WL = scipy.sparse.diags_array(w_rows) @ L
    diag, off = _regulariser_diagonals(n, l0, l1)
    if n > 1:
        R = scipy.sparse.diags_array([diag, off, off], offsets=[0, N_JOINTS, -N_JOINTS])
    else:
        R = scipy.sparse.diags_array(diag)
    M = (L.T @ WL + R).tocsc()
    b = WL.T @ e.ravel()
    x = scipy.sparse.linalg.spsolve(M, b)
    return np.asarray(x).reshape(n, N_JOINTS)
