"""Level 3, directly: the coefficients of Eq. 4 that minimise the predicted error.

The paper fits Eq. 4 to the optimal commands ``q_c*`` of Level 2 in joint
space: every joint's misfit counts alike, whether or not it moves the TCP,
and corrections that Eq. 4 cannot express (a joint compensating another
joint's error) are lost in the fit.  Here the same lifted model of Eq. 3 is
used with Eq. 4 as its basis: a change ``Δr`` of the coefficients changes the
commands by ``Δq_c(k, j) = Σ_i Δr(i, j) φ_i,j(k)`` (``φ_i,j(k) = q_d(k+i, j) −
q_d(k, j)``; a scheduled controller adds the columns ``φ_i,j ψ̃_j``, see
:meth:`~flexpath.learn.feedforward.FeedforwardController.basis`), and the
error terms by ``L Φ Δr``, so::

    Δr = argmin Σ_terms ‖W^½ (e − L Φ Δr)‖² + ρ ‖D (Δr)‖²

a least-squares problem with ``6 P`` unknowns (``P`` = n_d, or 2 n_d).  ``D`` scales each joint's
coefficients by the largest column norm of that joint, so directions the
training path does not excite stay near the prior (the fitted ``r``).

Cost: ``L φ`` of one column is a per-joint convolution with the taps
(``O(N n_s)``) times one column of ``A`` (``O(N p)``); the Gram matrix is
``O(N p (6 P)²)``: linear in N.
"""

from __future__ import annotations

import numpy as np

from ..conventions import N_JOINTS


def _column_response(A: np.ndarray, h: np.ndarray, phi: np.ndarray, j: int) -> np.ndarray:
    """``L`` applied to a command change in joint ``j`` only: (N, p)."""
    n = phi.shape[0]
    # δq_j(k) = Σ_i h_i[j] φ(k − i)
    dq = np.zeros(n)
    for i in range(1, min(h.shape[0], n - 1) + 1):
        dq[i:] += h[i - 1, j] * phi[:-i]
    return A[:, :, j] * dq[:, None]


def direct_feedforward(terms, basis: np.ndarray, r0: np.ndarray, *, weights: np.ndarray,
                       rho: float = 1e-4) -> np.ndarray:
    """Coefficients (P, 6) of the controller minimising the predicted error terms.

    Parameters
    ----------
    terms : list of (A, h, e)
        Error terms as in :func:`flexpath.learn.optimize.solve_terms`, measured
        with the commands of ``r0`` (``e`` may hold NaN: masked).
    basis : (N, 6, P) ndarray
        The controller's regressors on the training path
        (:meth:`~flexpath.learn.feedforward.FeedforwardController.basis`), rad.
    r0 : (P, 6) ndarray
        Coefficients that produced the commands of the run
        (:attr:`~flexpath.learn.feedforward.FeedforwardController.theta`).
    weights : (N,) ndarray
        Sample weights (the motion mask).
    rho : float
        Ridge towards ``r0`` (relative to each joint's largest column norm).

    Returns
    -------
    (P, 6) ndarray
    """
    n_p = r0.shape[0]  # P, the coefficients per joint
    Phi = basis
    npar = N_JOINTS * n_p
    G = np.zeros((npar, npar))
    b = np.zeros(npar)
    for A, h, e in terms:
        e = np.asarray(e, dtype=float)
        ok = np.all(np.isfinite(e), axis=1) & (weights > 0)
        w = np.where(ok, weights, 0.0)[:, None]
        e = np.where(ok[:, None], e, 0.0)
        C = np.empty((npar, e.shape[0], e.shape[1]))
        for j in range(N_JOINTS):
            for i in range(n_p):
                C[n_p * j + i] = _column_response(A, h, Phi[:, j, i], j)
        Cw = (C * w[None]).reshape(npar, -1)
        Cf = C.reshape(npar, -1)
        # G = Σ Cᵀ W C ;  b = Σ Cᵀ W e
        G += Cw @ Cf.T
        b += Cw @ e.reshape(-1)
    dg = np.sqrt(np.maximum(np.diag(G), 0.0)) + 1e-300
    # per-joint scale, floored: a joint the path does not move (tiny regressors)
    # must stay at its prior instead of being blown up to unit scale
    per_joint = np.array([dg[n_p * j:n_p * (j + 1)].max() for j in range(N_JOINTS)])
    per_joint = np.maximum(per_joint, 1e-3 * per_joint.max())
    scale = np.repeat(per_joint, n_p)
    Gs = G / np.outer(scale, scale) + rho * np.eye(npar)
    dr = np.linalg.solve(Gs, b / scale) / scale
    # parameter index n_p*j + i  →  r[i, j]
    return r0 + dr.reshape(N_JOINTS, n_p).T
