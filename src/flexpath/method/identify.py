"""Level 1: identify a coarse joint model (Lange & Hirzinger 1999, §2.1, Eq. 1).

The model, its deviation form with unit DC gain and the reasons for it are in
:mod:`flexpath.method.joint_model`; per joint::

    q(k+1) − q_c(k) = Σ_{i=1}^{n_s−1} g_i · (q_c(k−i) − q_c(k)) + b        (Eq. 1)
    q(k)            = Σ_{i=1}^{n_s} h_i · q_c(k−i) + b,   Σ_i h_i = 1

:class:`JointModel`, :class:`ModelQuality` and :data:`FORM_DEVIATION` are
importable from here as well.

Estimation
----------
A recursive Kalman filter (:class:`~flexpath.method.rls.RecursiveLeastSquares`)
with parameter noise, as in the paper: the parameters follow a slow random
walk so the model may drift over a run and across runs (continue from a
``prior`` model).  Per joint::

    y_k = q(k+1) − q_c(k)
    φ_k = [q_c(k−1) − q_c(k), …, q_c(k−n_s+1) − q_c(k), 1]
    θ   = [g_1, …, g_{n_s−1}, b]

Only samples with the full command history inside the run are used
(``k ≥ n_s − 1``); NaN or masked motor angles are skipped.  Smooth paths
need stochastic excitation on the commands
(:func:`flexpath.method.excitation.excitation`).
"""

from __future__ import annotations

import logging

import numpy as np
from numpy.typing import ArrayLike

from flexpath.conventions import N_JOINTS, check_cycle
from flexpath.method.joint_model import (
    FORM_DEVIATION,
    JointModel,
    ModelQuality,
    _check_signal,
    sample_mask,
)
from flexpath.method.rls import RecursiveLeastSquares

logger = logging.getLogger(__name__)

__all__ = ["FORM_DEVIATION", "JointModel", "ModelQuality", "identify"]

#: Default number of impulse-response coefficients at 12 ms (paper: n_s = 10).
DEFAULT_N_S: int = 10

#: Default standard deviation of the measurement noise ``v`` (rad): encoder
#: noise plus what the coarse linear model cannot explain.
DEFAULT_MEASUREMENT_NOISE: float = 1e-4

#: Default random-walk standard deviation of each ``g_i`` per sample
#: (dimensionless): about 3e-5 of drift over a 1000-cycle run.  Ten times more
#: already costs held-out prediction on a smooth path (the end-of-run estimate
#: jitters along the path-speed direction).
DEFAULT_PROCESS_NOISE: float = 1e-6

#: Default random-walk standard deviation of the bias per sample (rad).
DEFAULT_BIAS_NOISE: float = 1e-7

#: Default prior standard deviations of ``g_i`` (dimensionless) and ``b`` (rad).
DEFAULT_PRIOR_STD: float = 1.0
DEFAULT_PRIOR_BIAS_STD: float = 1e-2


def _joint_array(value: ArrayLike, name: str) -> np.ndarray:
    """A scalar or per-joint value as a finite ``(6,)`` float array."""
    a = np.broadcast_to(np.asarray(value, dtype=float), (N_JOINTS,)).copy()
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: must be finite, got {a}")
    return a


def _deviation_regressors(q_command: np.ndarray, n_s: int) -> np.ndarray:
    """Regressors of the deviation form for predicting ``q(k+1)``, ``k = 0..N−1``.

    Commands before ``k = 0`` are taken equal to ``q_command[0]`` (robot at
    rest).  Returns ``(N, 6, n_s)``: ``q_c(k−i) − q_c(k)`` for
    ``i = 1..n_s−1``, then the bias regressor 1.
    """
    n = q_command.shape[0]
    pad = np.concatenate([np.repeat(q_command[:1], n_s - 1, axis=0), q_command], axis=0)
    phi = np.empty((n, N_JOINTS, n_s))
    for i in range(1, n_s):
        # q_c(k−i) − q_c(k)
        phi[:, :, i - 1] = pad[n_s - 1 - i : n_s - 1 - i + n] - q_command
    phi[:, :, n_s - 1] = 1.0
    return phi


def identify(
    q_command: ArrayLike,
    q_motor: ArrayLike,
    *,
    cycle_s: float,
    n_s: int = DEFAULT_N_S,
    process_noise: float = DEFAULT_PROCESS_NOISE,
    bias_noise: float = DEFAULT_BIAS_NOISE,
    measurement_noise: ArrayLike = DEFAULT_MEASUREMENT_NOISE,
    prior_std: float = DEFAULT_PRIOR_STD,
    prior_bias_std: float = DEFAULT_PRIOR_BIAS_STD,
    prior: JointModel | None = None,
    mask: ArrayLike | None = None,
) -> JointModel:
    """Identify the joint models of Eq. 1 from one run with a recursive Kalman filter.

    Parameters
    ----------
    q_command : (N, 6) array_like
        Commands sent (including the excitation), rad.
    q_motor : (N, 6) array_like
        Measured motor angles, rad; NaN = missing sample.
    cycle_s : float
        Command cycle of the run, s (one of the supported cycles).
    n_s : int
        Number of impulse-response coefficients (10 at 12 ms).
    process_noise : float
        Random-walk standard deviation of each ``g_i`` per sample
        (dimensionless); 0 for constant parameters (then a batch solve).
    bias_noise : float
        Random-walk standard deviation of the bias per sample, rad.
    measurement_noise : float or (6,) array_like
        Standard deviation of ``v`` (measurement noise plus model error), rad.
    prior_std, prior_bias_std : float
        Prior standard deviations of ``g_i`` and ``b`` (rad) around the prior
        mean (``g = 0``, ``b = 0``: a one-cycle delay) when no ``prior`` model
        with covariance is given.
    prior : JointModel, optional
        Continue from this model: its parameters are the prior mean and its
        covariance (if stored) the prior covariance.  Must have the same
        ``n_s`` and cycle.
    mask : (N,) or (N, 6) bool array_like, optional
        True where ``q_motor`` may be used.

    Returns
    -------
    JointModel
        The filtered estimate at the end of the run, with its covariance.

    Raises
    ------
    ValueError
        On wrong shapes, too short a run, non-finite commands or a prior that
        does not match.

    Notes
    -----
    Samples ``k = n_s−1 … N−2`` predict ``q(k+1)``; ``O(N·n_s²)`` with parameter
    noise (one filter step per sample, all joints at once), one normal
    equation solve without.
    """
    cycle_s = check_cycle(cycle_s)
    qc, q, n_s = _check_run(q_command, q_motor, n_s)
    sigma_v = _check_noise(measurement_noise, process_noise, bias_noise, prior_std, prior_bias_std)
    theta0, P0 = _prior_state(prior, n_s, cycle_s, prior_std, prior_bias_std)
    Q = np.r_[np.full(n_s - 1, process_noise**2), bias_noise**2]
    rls = RecursiveLeastSquares(N_JOINTS, n_s, theta0=theta0, P0=P0, r=sigma_v**2, Q=Q)
    phi, y = _regression_data(qc, q, n_s, mask)
    rls.fit(phi, y)

    theta = rls.theta
    cnt, residual_rms = _residual_rms(phi, y, theta)
    logger.info(
        "identified n_s=%d joint models on %d samples; residual rms %s rad",
        n_s, int(cnt.max()), np.array2string(residual_rms, precision=2),
    )
    meta = {
        "n_samples": [int(c) for c in cnt],
        "process_noise": float(process_noise),
        "bias_noise": float(bias_noise),
        "measurement_noise_rad": [float(s) for s in sigma_v],
        "continued": prior is not None,
    }
    return JointModel.from_theta(
        theta, cycle_s=cycle_s, covariance=rls.P, residual_rms=residual_rms, meta=meta
    )


def _check_run(q_command: ArrayLike, q_motor: ArrayLike, n_s: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Commands, motor angles and ``n_s`` of a run checked for shape and length."""
    qc = _check_signal(q_command, "q_command")
    q = _check_signal(q_motor, "q_motor", allow_nan=True)
    if q.shape != qc.shape:
        raise ValueError(f"q_motor {q.shape} and q_command {qc.shape} differ in shape")
    n_s = int(n_s)
    if n_s < 2:
        raise ValueError(f"n_s must be >= 2, got {n_s}")
    n = qc.shape[0]
    if n < n_s + 2 * n_s:
        raise ValueError(f"run too short: {n} samples for n_s = {n_s}; need at least {3 * n_s}")
    return qc, q, n_s


def _check_noise(measurement_noise: ArrayLike, process_noise: float, bias_noise: float,
                 prior_std: float, prior_bias_std: float) -> np.ndarray:
    """The measurement noise ``σ_v`` per joint, after checking all noise and prior levels."""
    sigma_v = _joint_array(measurement_noise, "measurement_noise")
    if np.any(sigma_v <= 0):
        raise ValueError("measurement_noise must be > 0 (rad)")
    if process_noise < 0 or bias_noise < 0 or prior_std <= 0 or prior_bias_std <= 0:
        raise ValueError("noise and prior standard deviations must be >= 0 (priors > 0)")
    return sigma_v


def _prior_state(prior: JointModel | None, n_s: int, cycle_s: float, prior_std: float,
                 prior_bias_std: float) -> tuple[np.ndarray, np.ndarray]:
    """Prior ``θ0, P0``: from the previous model or neutral (``q(k+1) = q_c(k)``)."""
    var_prior = np.r_[np.full(n_s - 1, prior_std**2), prior_bias_std**2]
    if prior is None:
        return np.zeros((N_JOINTS, n_s)), var_prior
    if prior.n_s != n_s or abs(prior.cycle_s - cycle_s) > 1e-9 or prior.form != FORM_DEVIATION:
        raise ValueError(
            f"prior model has n_s={prior.n_s}, cycle {prior.cycle_s * 1e3:g} ms, form "
            f"{prior.form!r}; identification asks for n_s={n_s}, {cycle_s * 1e3:g} ms, "
            f"{FORM_DEVIATION!r}; pass a matching prior or prior=None"
        )
    return prior.theta, (prior.covariance if prior.covariance is not None else var_prior)


def _regression_data(qc: np.ndarray, q: np.ndarray, n_s: int,
                     mask: ArrayLike | None) -> tuple[np.ndarray, np.ndarray]:
    """Regressors ``φ_k`` and targets ``y_k`` (NaN where unused), ``k = n_s−1 … N−2``."""
    n = qc.shape[0]
    # y_k = q(k+1) − q_c(k),  φ_k = [q_c(k−i) − q_c(k)]_{i=1..n_s−1} ⧺ [1],  k = n_s−1 … N−2
    phi = _deviation_regressors(qc, n_s)[n_s - 1 : n - 1]
    y = q[n_s:] - qc[n_s - 1 : n - 1]
    use = sample_mask(mask, n)[n_s:] & np.isfinite(y)
    y = np.where(use, y, np.nan)
    return phi, y


def _residual_rms(phi: np.ndarray, y: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Samples used and rms one-step residual ``y_k − φ_kᵀ θ`` per joint, rad."""
    resid = y - np.einsum("kjn,jn->kj", phi, theta)
    cnt = np.isfinite(resid).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        residual_rms = np.sqrt(np.nansum(resid**2, axis=0) / cnt)
    return cnt, residual_rms
