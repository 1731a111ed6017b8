"""Level 3, directly: the coefficients of Eq. 4 that minimise the predicted error.

The paper fits Eq. 4 to the optimal commands ``q_c*`` of Level 2 in joint
space: every joint's misfit counts alike, whether or not it moves the TCP,
and corrections that Eq. 4 cannot express (a joint compensating another
joint's error) are lost in the fit.  Here the same lifted model of Eq. 3 is
used with Eq. 4 as its basis: a change ``Δr`` of the coefficients changes the
commands by ``Δq_c(k, j) = Σ_i Δr(i, j) φ_i,j(k)`` (``φ_i,j(k) = q_d(k+i, j) −
q_d(k, j)``; a scheduled controller adds the columns ``φ_i,j ψ̃_j``, see
:meth:`~flexpath.controller.feedforward.FeedforwardController.basis`), and the
error terms by ``L Φ Δr``, so::

    Δr = argmin Σ_terms ‖W^½ (e − L Φ Δr)‖² + ρ ‖D (r0 + Δr − r_p)‖²

a least-squares problem with ``6 P`` unknowns (``P`` = n_d, or 2 n_d).  ``r0``
are the coefficients of the run (its commands produced ``e``), ``r_p`` the
prior: the paper's Level 3, Eq. 4 fitted to Level 2's optimal commands
``q_c*``.  ``D`` scales each joint's coefficients by the largest column norm
of that joint, so directions the training path does not excite stay at the
fit of ``q_c*``.

Model prior (beyond the paper).  A smooth training path excites only a few
combinations of the ``n_d`` nearly collinear regressors; the uniform ridge
leaves the others where the fit of ``q_c*`` put them, and a path with sharper
motion (``vertical_loop``) sees them.  With ``metric`` the objective gains,
per joint, the inverse of the joint's identified response as a coarse model::

    + Σ_j μ_j (r_j − r_m,j)ᵀ M_j (r_j − r_m,j),
    μ_j = λ max(tr(G_jj), f · max_l tr(G_ll)) / tr(M_j)

``r_m`` and ``M_j`` from :func:`~flexpath.method.feedforward.model_inverse_coefficients`
(``M_j`` = the Gram of the regressors' responses on broad-band motion), ``G_jj``
the joint's block of the error's Gram matrix below, so ``λ``
(``metric_weight``) is relative: where the path's data are strong they win,
elsewhere the model does.  ``f`` (``metric_floor``) keeps a joint that the
path hardly moves from having a prior as weak as its data: with ``f = 0`` a
joint without data has ``μ_j = 0`` and keeps its ridge prior; with ``f = 1``
(the driver's default) every joint's prior weighs ``λ`` times the data of the
joint the path moves most, so such a joint stays at its model inverse.

Cost: the response of joint ``j``'s command to basis column ``i`` is the
joint's FIR taps convolved with it, ``u_ji = h_j ∗ φ_ji`` (``O(N n_s)``); the
error rows see it through the Jacobian, ``A[k, :, j] u_ji(k)``.  So the Gram
matrix is built per joint pair from the weighted Jacobian products
``W_jl(k) = w_k Σ_p A[k, p, j] A[k, p, l]``::

    G_(j,i),(l,m) = Σ_k W_jl(k) u_ji(k) u_lm(k)        b_(j,i) = Σ_k w_k u_ji(k) Σ_p A[k, p, j] e[k, p]

``O(N P²)`` per pair (21 pairs, 6 when ``A`` is diagonal, as in the joint
term), never forming the ``(6P, N p)`` response matrix: linear in N.
"""

from __future__ import annotations

import numpy as np

from flexpath.conventions import N_JOINTS


def command_effect(terms, dq: np.ndarray) -> list:
    """The terms with the predicted effect of a command change ``dq`` (N, 6) removed: ``e − A (h ∗ dq)``.

    For a change that the run did not carry (e.g. a static compensation
    added after it), so that the refinement does not answer to an error that
    change already removes.
    """
    out = []
    for A, h, e in terms:
        u = _responses(h, np.asarray(dq, float)[:, :, None])[:, :, 0]
        out.append((A, h, np.asarray(e, float) - np.einsum("kpj,kj->kp", A, u)))
    return out


def _responses(h: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """``u[k, j, i] = Σ_t h[t−1, j] basis[k−t, j, i]`` (t = 1..n_s): (N, 6, P)."""
    n = basis.shape[0]
    u = np.zeros_like(basis)
    for t in range(1, min(h.shape[0], n - 1) + 1):
        u[t:] += h[t - 1][None, :, None] * basis[:-t]
    return u


def direct_feedforward(terms, basis: np.ndarray, r0: np.ndarray, *, weights: np.ndarray,
                       rho: float | np.ndarray = 1e-4, prior: np.ndarray | None = None,
                       metric: np.ndarray | None = None, metric_centre: np.ndarray | None = None,
                       metric_weight: float = 1.0, metric_floor: float = 0.0) -> np.ndarray:
    """Coefficients (P, 6) of the controller minimising the predicted error terms.

    Parameters
    ----------
    terms : list of (A, h, e)
        Error terms as in :func:`flexpath.method.optimize.solve_terms`, measured
        with the commands of ``r0`` (``e`` may hold NaN: masked).
    basis : (N, 6, P) ndarray
        The controller's regressors on the training path
        (:meth:`~flexpath.controller.feedforward.FeedforwardController.basis`), rad.
    r0 : (P, 6) ndarray
        Coefficients that produced the commands of the run
        (:attr:`~flexpath.controller.feedforward.FeedforwardController.theta`).
    weights : (N,) ndarray
        Sample weights (the motion mask).
    rho : float, (P,) or (P, 6) ndarray
        Ridge towards ``prior`` (relative to each joint's largest column norm);
        an array gives each coefficient row (and joint) its own ridge (e.g. a
        stronger one on the main-axis coupling's columns; a huge one holds a
        joint at its prior while the others answer to the error).
    prior : (P, 6) ndarray, optional
        Centre of the ridge (e.g. the fit of Eq. 4 to Level 2's ``q_c*``);
        default ``r0``.  The error change is always linearised about ``r0``.
    metric : (6, P, P) ndarray, optional
        Per joint, the metric ``M_j`` of the model prior (module docstring);
        a joint whose metric is zero has none.
    metric_centre : (P, 6) ndarray, optional
        Its centre ``r_m`` (default ``r0``).
    metric_weight : float
        ``λ``: the model prior's weight relative to each joint's data.
    metric_floor : float
        ``f``: the data a joint's prior weight is relative to are at least
        ``f`` times those of the joint with the most (module docstring); 0 =
        each joint's own.

    Returns
    -------
    (P, 6) ndarray
    """
    n_p = r0.shape[0]  # P, the coefficients per joint
    npar = N_JOINTS * n_p
    G = np.zeros((npar, npar))
    b = np.zeros(npar)
    cache: list[tuple[np.ndarray, np.ndarray]] = []  # responses per distinct taps
    for A, h, e in terms:
        e = np.asarray(e, dtype=float)
        ok = np.all(np.isfinite(e), axis=1) & (weights > 0)
        w = np.where(ok, weights, 0.0)
        e = np.where(ok[:, None], e, 0.0)
        u = next((u_ for h_, u_ in cache if h_ is h or np.array_equal(h_, h)), None)
        if u is None:
            u = _responses(h, basis)
            cache.append((h, u))
        Aw = A * w[:, None, None]
        # b_(j,i) = Σ_k u_ji(k) Σ_p w_k A[k,p,j] e[k,p]
        g = np.einsum("kpj,kp->kj", Aw, e)
        b += np.einsum("kji,kj->ji", u, g).reshape(-1)
        for j in range(N_JOINTS):
            for m in range(j, N_JOINTS):
                W = np.einsum("kp,kp->k", Aw[:, :, j], A[:, :, m])
                if not np.any(W):
                    continue  # e.g. the joint term: A diagonal
                blk = (u[:, j, :] * W[:, None]).T @ u[:, m, :]
                G[n_p * j:n_p * (j + 1), n_p * m:n_p * (m + 1)] += blk
                if m != j:
                    G[n_p * m:n_p * (m + 1), n_p * j:n_p * (j + 1)] += blk.T
    if metric is not None and metric_weight > 0:
        # + μ_j (r_j − r_m,j)ᵀ M_j (r_j − r_m,j),  μ_j = λ tr(G_jj) / tr(M_j)
        centre = r0 if metric_centre is None else np.asarray(metric_centre, float)
        data = np.array([np.trace(G[n_p * j:n_p * (j + 1), n_p * j:n_p * (j + 1)]) for j in range(N_JOINTS)])
        data = np.maximum(data, metric_floor * data.max())
        for j in range(N_JOINTS):
            sl = slice(n_p * j, n_p * (j + 1))
            tr = np.trace(metric[j])
            if not tr > 0:
                continue
            Mj = metric[j] * (metric_weight * data[j] / tr)
            G[sl, sl] += Mj
            b[sl] += Mj @ (centre[:, j] - r0[:, j])
    dg = np.sqrt(np.maximum(np.diag(G), 0.0)) + 1e-300
    # per-joint scale, floored: a joint the path does not move (tiny regressors)
    # must stay at its prior instead of being blown up to unit scale
    per_joint = np.array([dg[n_p * j:n_p * (j + 1)].max() for j in range(N_JOINTS)])
    per_joint = np.maximum(per_joint, 1e-3 * per_joint.max())
    scale = np.repeat(per_joint, n_p)
    # in y = D (θ − r0):  (G/D² + ρ I) y = b/D + ρ D (prior − r0)
    pull = np.zeros(npar) if prior is None else (np.asarray(prior, float) - r0).T.reshape(-1) * scale
    # parameter index n_p*j + i  ↔  ρ[i, j]
    rho_a = np.asarray(rho, dtype=float)
    rho_p = np.broadcast_to(rho_a[:, None] if rho_a.ndim == 1 else rho_a, (n_p, N_JOINTS)).T.reshape(-1)
    Gs = G / np.outer(scale, scale) + np.diag(rho_p)
    dr = np.linalg.solve(Gs, b / scale + rho_p * pull) / scale
    # parameter index n_p*j + i  →  r[i, j]
    return r0 + dr.reshape(N_JOINTS, n_p).T
