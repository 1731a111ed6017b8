r"""Level 2 — optimal command modification ``Δq_c`` for the training path, in O(N).

Lange & Hirzinger (ICRA 1999), section 2.2, Eq. 2 and Eq. 3.

The problem
-----------
The lifted system of Eq. 3 and its reading as an estimation problem ("inverse
Kalman filter") are set out in :mod:`flexpath.method.lifted`; in short, with
``A_k = Φ(k) J(k)`` (``p × 6``), the Level-1 taps ``G_i = diag(h_i)`` and
sample weights ``w_k ≥ 0``, the estimate minimises ::

    J(Δq_c) = Σ_k w_k ‖e(k) − A_k Σ_{i=1}^{n_s} G_i Δq_c(k−i)‖²       (Eq. 3)
            + Σ_k Δq_c(k)ᵀ Λ0 Δq_c(k)
            + Σ_k (Δq_c(k) − Δq_c(k−1))ᵀ Λ1 (Δq_c(k) − Δq_c(k−1))

through the normal equations (``L`` the lifted matrix of Eq. 3,
``W = diag(w_k) ⊗ I_p``, ``D`` the first difference, ``Δq_c(−1) = 0``)::

    M Δq_c = b,     M = Lᵀ W L + I_N ⊗ Λ0 + (Dᵀ D) ⊗ Λ1,     b = Lᵀ W e

This module solves them in time proportional to the trajectory length ``N``;
the lifted operator, the cost and the reference solves live in
:mod:`flexpath.method.lifted` and are importable from here as well.

Structure and cost
------------------
Unknowns are ordered time-major (``Δq_c(0)`` joints 0..5, then ``Δq_c(1)`` …).
``M`` is block-banded: block ``(m, n)`` is non-zero only if some ``k`` has
``1 ≤ k−m, k−n ≤ n_s``, i.e. ``|m − n| ≤ n_s − 1``, and with
``S_k = w_k A_kᵀ A_k`` (6 × 6)::

    M_{m,m+d} = Σ_{t=d+1}^{n_s} G_t S_{m+t} G_{t−d}
              = Σ_{t=d+1}^{n_s} S_{m+t} ∘ (h_t h_{t−d}ᵀ),      d = 0..n_s−1
    b(n)      = Σ_{t=1}^{n_s} h_t ∘ (w_{n+t} A_{n+t}ᵀ e(n+t))

(``S_k = 0`` for ``k ≥ N``).  The scalar half-bandwidth is
``u = 6 (n_s − 1) + 5`` (at least 11 when ``Λ1 ≠ 0``: ``D ᵀD`` couples
neighbouring samples).  :func:`solve_commands` assembles ``M`` directly in
LAPACK lower band storage (``(u+1) × 6N``) and factors it with a banded
Cholesky: assembly ``O(36 N n_s²)``, factorisation ``O(6N · u²)``,
i.e. ``O(N (6 n_s)²)`` time and ``O(N · 36 n_s)`` memory — proportional to the
trajectory length ``N`` as the paper asks.  :func:`dense_solve` (the explicit
Eq. 3 with dense LAPACK, ``O(N³)``) and :func:`sparse_solve` (scipy.sparse +
SuperLU) solve the same problem and serve as references.

Positive definiteness
---------------------
``λ0_j > 0`` makes ``M`` positive definite whatever the data.  ``λ0_j = 0`` is
accepted only where ``λ1_j > 0``: with the anchor ``Δq_c(−1) = 0`` the matrix
``DᵀD`` is then non-singular, but every unknown that the data do not see — the
last sample ``Δq_c(N−1)`` (no ``e(k)``, ``k ≤ N−1``, depends on it), the
samples feeding only zero-weight rows — is fixed by the smoothness term alone
(held flat), and the conditioning of ``M`` degrades like the square of the
length of such unseen stretches.  Prefer a small ``λ0 > 0``: it pulls unseen
samples to zero.
"""

from __future__ import annotations

import logging

import numpy as np
import scipy.linalg

from flexpath.conventions import N_JOINTS
from flexpath.method.lifted import (
    _check_lambdas,
    _check_problem,
    dense_solve,
    lifted_matrix,
    objective,
    predict_error_change,
    sparse_solve,
)

__all__ = [
    "solve_commands",
    "dense_solve",
    "sparse_solve",
    "lifted_matrix",
    "predict_error_change",
    "objective",
]

log = logging.getLogger(__name__)

#: Samples ``m`` per assembly chunk: the per-chunk work arrays are
#: ``chunk · 36 · n_s`` doubles (0.7 MB for ``n_s = 10``), small enough to stay
#: in cache; the band matrix itself is ``6N · 6 n_s`` doubles.
_CHUNK = 256


# ---------------------------------------------------------------------------
# O(N) banded solver
# ---------------------------------------------------------------------------


def _n_block_diagonals(n_s: int, lam1: np.ndarray, n: int) -> int:
    """Number of block diagonals (offsets ``d = 0..n_d−1``) in the lower band."""
    n_d = max(n_s, 2 if np.any(lam1 > 0) else 1)
    return max(1, min(n_d, n))


def _gram_time_last(A: np.ndarray, w: np.ndarray, n_pad: int) -> np.ndarray:
    r"""``S_k = w_k A_kᵀ A_k`` as ``(36, N + n_pad)``, time last, zero-padded.

    ``ST[6i + j, k] = S_k[i, j]`` for ``k < N`` and 0 beyond: the layout the
    assembly reads (long contiguous time runs).
    """
    n, p, _ = A.shape
    AT = np.ascontiguousarray(A.transpose(1, 2, 0))  # (p, 6, N)
    ST = np.zeros((N_JOINTS, N_JOINTS, n + n_pad))
    for c in range(p):
        # S_k += w_k a_c a_cᵀ   (a_c = row c of A_k)
        ST[:, :, :n] += (AT[c, :, None, :] * w) * AT[c, None, :, :]
    return ST.reshape(N_JOINTS * N_JOINTS, n + n_pad)


def _assemble_banded(
    ST: np.ndarray,
    h: np.ndarray,
    lam0: np.ndarray,
    lam1: np.ndarray,
    *,
    n: int,
    chunk: int = _CHUNK,
    regularise: bool = True,
) -> np.ndarray:
    r"""Normal matrix ``M`` in LAPACK lower band storage, transposed.

    Parameters
    ----------
    ST : (36, N + n_s + 1) ndarray
        ``S_k = w_k A_kᵀ A_k`` from :func:`_gram_time_last` (zero for ``k ≥ N``).
    h : (n_s, 6) ndarray
    lam0, lam1 : (6,) ndarray
    n : int
        Number of samples ``N``.
    chunk : int
        Samples ``m`` per vectorised step.

    Returns
    -------
    abT : (6N, 6 n_d) ndarray, C order
        ``abT[6m + i, r] = M[6m + i + r, 6m + i]``; ``abT.T`` is the
        Fortran-ordered lower band array that :func:`scipy.linalg.solveh_banded`
        takes (no copy).

    Notes
    -----
    For each pair ``x = (i, j)`` of joints the block entries are a short
    correlation along time, computed for a chunk of samples as one batched
    matrix product (36 products of ``(n_d × n_s) @ (n_s × chunk)``)::

        M_{m,m+d}[i, j] = Σ_{t=d+1}^{n_s} K[x, d, t] S_{m+t}[i, j],
        K[x, d, t]      = h_t[i] h_{t−d}[j]
    """
    n_s = h.shape[0]
    n_d = _n_block_diagonals(n_s, lam1, n)
    width = N_JOINTS * n_d  # u + 1
    if ST.shape[1] < n + n_s + 1:
        raise ValueError("internal: ST must be zero-padded by n_s + 1 samples")
    abT = np.zeros((n * N_JOINTS, width))
    ab3 = abT.reshape(n, N_JOINTS, width)  # ab3[m, i, r] = M[6m + i + r, 6m + i]
    K = _tap_products(h, n_d)
    window = np.empty((N_JOINTS * N_JOINTS, n_s, chunk))
    for m0 in range(0, n, chunk):
        _assemble_chunk(ab3, ST, K, window, m0, min(n, m0 + chunk))
    if not regularise:  # lam1 only sized the band (a further term of solve_terms)
        return abT
    _add_regulariser(ab3, lam0, lam1, n)
    return abT


def _tap_products(h: np.ndarray, n_d: int) -> np.ndarray:
    r"""``K[6i + j, d, t-1] = h_t[i] h_{t−d}[j]`` (0 where ``t − d < 1``), shape ``(36, n_d, n_s)``."""
    n_s = h.shape[0]
    # K[i, j, d, t-1] = h_t[i] h_{t−d}[j]   (0 where t − d < 1)
    K = np.zeros((N_JOINTS, N_JOINTS, n_d, n_s))
    for t in range(1, n_s + 1):
        for d in range(min(t, n_d)):
            K[:, :, d, t - 1] = np.outer(h[t - 1], h[t - d - 1])
    return K.reshape(N_JOINTS * N_JOINTS, n_d, n_s)


def _assemble_chunk(ab3: np.ndarray, ST: np.ndarray, K: np.ndarray, window: np.ndarray,
                    m0: int, m1: int) -> None:
    r"""Band rows of samples ``m0 ≤ m < m1``: ``M_{m,m+d} = Σ_t K[·, d, t] S_{m+t}`` (in place)."""
    _, n_d, n_s = K.shape
    width = N_JOINTS * n_d
    mm = m1 - m0
    # window[x, t-1, m] = S_{m0+m+t}[x]
    win = window[:, :, :mm]
    for t in range(1, n_s + 1):
        win[:, t - 1, :] = ST[:, m0 + t : m1 + t]
    # P[x, d, m] = M_{m,m+d}[i, j] = Σ_t K[x, d, t] S_{m+t}[x]
    P = np.matmul(K, win)
    # (i, j, d, m) → (i, c = 6d + j, m)
    Pf = P.reshape(N_JOINTS, N_JOINTS, n_d, mm).transpose(0, 2, 1, 3).reshape(N_JOINTS, width, mm)
    # M[6(m+d)+j, 6m+i] → ab3[m, i, 6d + j − i]  (d = 0: only j ≥ i, the lower triangle)
    for i in range(N_JOINTS):
        ab3[m0:m1, i, : width - i] = Pf[i, i:, :].T


def _add_regulariser(ab3: np.ndarray, lam0: np.ndarray, lam1: np.ndarray, n: int) -> None:
    r"""``M += I_N ⊗ Λ0 + (DᵀD) ⊗ Λ1`` in band storage (in place)."""
    # + I_N ⊗ Λ0 + (DᵀD) ⊗ Λ1   (DᵀD: 2 on the diagonal, 1 for the last sample, −1 off it)
    ab3[:, :, 0] += lam0
    ab3[:-1, :, 0] += 2.0 * lam1
    ab3[-1, :, 0] += lam1
    if n > 1 and np.any(lam1 > 0):
        ab3[:-1, :, N_JOINTS] -= lam1


def _rhs(A: np.ndarray, h: np.ndarray, e: np.ndarray, w: np.ndarray) -> np.ndarray:
    r"""``b = Lᵀ W e`` as ``(N, 6)``: ``b(n) = Σ_t h_t ∘ (w_{n+t} A_{n+t}ᵀ e(n+t))``."""
    n = A.shape[0]
    n_s = h.shape[0]
    # g_k = w_k A_kᵀ e(k)
    g = w[:, None] * np.einsum("kpj,kp->kj", A, e)
    b = np.zeros((n, N_JOINTS))
    for t in range(1, min(n_s, n - 1) + 1):
        b[: n - t] += h[t - 1] * g[t:]
    return b


def solve_commands(
    A: np.ndarray,
    h: np.ndarray,
    e: np.ndarray,
    *,
    lam0: float | np.ndarray,
    lam1: float | np.ndarray = 0.0,
    weights: np.ndarray | None = None,
) -> np.ndarray:
    r"""Optimal command modification ``Δq_c`` by banded Cholesky, ``O(N (6 n_s)²)``.

    The MAP estimate of the inverse-Kalman-filter reading of Eq. 3 (see
    :mod:`flexpath.method.lifted`): the minimiser of

    ``J = Σ_k w_k ‖e(k) − A_k Σ_i G_i Δq_c(k−i)‖² + Σ_k Δq_cᵀΛ0Δq_c
    + Σ_k ΔΔq_cᵀ Λ1 ΔΔq_c``.

    Parameters
    ----------
    A : (N, p, 6) ndarray
        ``A_k = Φ(k) J(k)``: rows of the TCP Jacobian selected/rotated into the
        error frame (``p = 2`` motion frame, 3 position, 6 pose), m/rad.
    h : (n_s, 6) ndarray
        Level-1 impulse responses, ``h[i-1, j]`` = coefficient of lag ``i``
        (``G_i = diag(h[i-1])``), dimensionless.
    e : (N, p) ndarray
        Cartesian control error of Eq. 2 / Eq. 6, m (rad for orientation rows).
        Rows containing NaN are treated as missing (weight 0).
    lam0 : float or (6,) ndarray
        ``λ0_j = σ_e²/σ_Δq,j²`` > 0 (Tikhonov prior on ``Δq_c``), m²/rad².
        May be 0 for a joint only where ``lam1 > 0`` (see Notes).
    lam1 : float or (6,) ndarray, optional
        ``λ1_j`` ≥ 0: weight on ``Δq_c(k) − Δq_c(k−1)`` (smoothness), m²/rad².
    weights : (N,) ndarray, optional
        ``w_k`` ≥ 0 per sample (default 1); 0 masks a sample.

    Returns
    -------
    (N, 6) ndarray
        ``Δq_c = q_c* − q_c``, rad.  ``Δq_c(N−1)`` is never observed (it only
        acts after the trajectory); it is 0 when ``λ1 = 0``.

    Raises
    ------
    ValueError
        On shape errors, negative weights, ``lam0 <= 0`` where ``lam1 == 0``,
        or if the normal matrix is numerically not positive definite.

    Notes
    -----
    Normal equations ``M Δq_c = b`` (module docstring) with the block-banded
    ``M`` assembled directly in LAPACK lower band storage from
    ``S_k = w_k A_kᵀA_k`` (``M_{m,m+d} = Σ_t S_{m+t} ∘ h_t h_{t−d}ᵀ``), in
    chunks of 256 samples, then :func:`scipy.linalg.solveh_banded`
    (LAPACK ``pbsv``).  Half-bandwidth ``u = 6 n_s − 1`` (11 if ``n_s = 1`` and
    ``λ1 ≠ 0``).  Cost: assembly ``O(36 N n_s²)``, Cholesky ``O(6N u²)``;
    memory ``6N (u+1)`` doubles (144 MB for ``N = 50 000``, ``n_s = 10``).

    ``λ0_j = 0`` with ``λ1_j > 0`` gives a non-singular but possibly
    ill-conditioned problem: samples that no weighted ``e(k)`` sees (the last
    one, masked stretches) are fixed by smoothness alone.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> A = rng.standard_normal((100, 2, 6)); h = np.full((3, 6), 1 / 3)
    >>> dq = solve_commands(A, h, rng.standard_normal((100, 2)) * 1e-3, lam0=1e-6)
    >>> dq.shape
    (100, 6)
    """
    return solve_terms([(A, h, e, weights)], lam0=lam0, lam1=lam1)


def _merge_terms(terms):
    """Stack the rows of terms that share taps and weights (one banded assembly each)."""
    groups: list[list] = []
    for A, h, e, w in terms:
        h = np.asarray(h, dtype=float)
        for g in groups:
            hg, wg = g[1], g[3]
            same_w = (w is None and wg is None) or (
                w is not None and wg is not None and np.array_equal(np.asarray(w), np.asarray(wg)))
            if hg.shape == h.shape and np.array_equal(hg, h) and same_w:
                g[0].append(np.asarray(A, dtype=float))
                g[2].append(np.asarray(e, dtype=float))
                break
        else:
            groups.append([[np.asarray(A, dtype=float)], h, [np.asarray(e, dtype=float)], w])
    return [(np.concatenate(a, axis=1), h, np.concatenate(e, axis=1), w) for a, h, e, w in groups]


def solve_terms(
    terms: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]],
    *,
    lam0: float | np.ndarray,
    lam1: float | np.ndarray = 0.0,
) -> np.ndarray:
    r"""Like :func:`solve_commands` for a sum of error terms with their own taps.

    Minimises ``Σ_terms Σ_k w_k ‖e(k) − A_k Σ_i G_i Δq_c(k−i)‖² + regularisation``
    where each term ``(A, h, e, weights)`` has its own impulse responses —
    e.g. the motor-side taps for encoder rows and arm-side taps for the rows
    measured at the TCP.  The normal matrix is the sum of the terms' banded
    matrices (taps are zero-padded to a common length), so the cost stays
    ``O(N (6 n_s)²)``.

    Parameters
    ----------
    terms : list of (A, h, e, weights)
        As in :func:`solve_commands`; all with the same ``N``.
    lam0, lam1 : float or (6,) ndarray
        Regularisation, counted once.

    Returns
    -------
    (N, 6) ndarray
    """
    if not terms:
        raise ValueError("solve_terms needs at least one term")
    l0, l1 = _check_lambdas(lam0, lam1)
    terms = _merge_terms(terms)
    n_s = max(np.asarray(t[1]).shape[0] for t in terms)
    abT = b = None
    n = None
    for A, h, e, weights in terms:
        h = np.asarray(h, dtype=float)
        if h.ndim == 2 and h.shape[0] < n_s:
            h = np.vstack([h, np.zeros((n_s - h.shape[0], h.shape[1]))])
        A, h, e, w = _check_problem(A, h, e, weights)
        if n is None:
            n = A.shape[0]
        elif A.shape[0] != n:
            raise ValueError(f"all terms need the same N; got {A.shape[0]} and {n}")
        ST = _gram_time_last(A, w, n_s + 1)
        part = _assemble_banded(ST, h, l0, l1, n=n, regularise=abT is None)
        del ST
        rhs = _rhs(A, h, e, w)
        if abT is None:
            abT, b = part, rhs
        else:
            abT += part
            b += rhs
            del part
    log.debug("solve_terms: %d term(s), N=%d, n_s=%d, band width %d", len(terms), n, n_s, abT.shape[1])
    return _band_cholesky_solve(abT, b, l0).reshape(n, N_JOINTS)


def _band_cholesky_solve(abT: np.ndarray, b: np.ndarray, l0: np.ndarray) -> np.ndarray:
    """Solve ``M x = b`` by banded Cholesky (LAPACK ``pbsv``); ``abT`` and ``b`` are overwritten."""
    try:
        return scipy.linalg.solveh_banded(abT.T, b.ravel(), lower=True, overwrite_ab=True,
                                          overwrite_b=True, check_finite=False)
    except np.linalg.LinAlgError as exc:
        raise ValueError(
            f"normal matrix not positive definite ({exc}); increase lam0 (now {l0.tolist()}) "
            "or check A and h for inf/huge values"
        ) from exc
