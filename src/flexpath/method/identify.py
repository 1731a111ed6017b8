"""Level 1: identify a coarse joint model (Lange & Hirzinger 1999, §2.1, Eq. 1).

The robot with its own cascaded controller is modelled per joint as a
linear, position-independent, decoupled, time-discrete impulse-response
model from the command ``q_c`` to the measured motor angle ``q``.

Chosen form ("deviation", unit DC gain)
----------------------------------------
Eq. 1 with the point of linearisation at the current command,
``q0(k, j) = q_c(k, j)``, plus a bias ``b_j``::

    q(k+1) − q_c(k) = Σ_{i=1}^{n_s−1} g_i · (q_c(k−i) − q_c(k)) + b        (Eq. 1)

(the ``i = 0`` term of Eq. 1 multiplies ``q_c(k) − q0(k) = 0`` and drops
out).  Written as an FIR from the commands of the ``n_s`` previous cycles::

    q(k) = Σ_{i=1}^{n_s} h_i · q_c(k−i) + b,
    h_1 = 1 − Σ_{i=1}^{n_s−1} g_i,   h_{i+1} = g_i,   so  Σ_i h_i = 1,

and for changes of the commands (what Level 2 needs, Eq. 3)::

    δq(k) = Σ_{i=1}^{n_s} h_i · δq_c(k−i),         G_i = diag(h_i over joints).

Why this form:

* **DC gain 1 is built in.**  The robot's position loop tracks constant
  commands without steady-state error (integral action in the velocity
  loop), so a resting robot stands where it is commanded up to a small
  offset, the bias ``b``.  A free DC gain can only be told from the bias
  when the joint travels far during the run; on a joint that barely moves
  the two are confounded, and the resulting DC-gain error turns every radian
  travelled on a later path into free-run error.
* **Small regressors.**  The differences ``q_c(k−i) − q_c(k)`` are of the
  size of the motion within ``n_s`` cycles (mrad) and carry exactly the
  information that is there; on absolute angles the ``n_s`` regressors are
  all ≈ the same 1 rad (condition number of the regressor matrix 4e5 for
  the deviation form against 1e6 for the free FIR in the comparison below).
* **It is an FIR**: there is no measured-output term, so the one-step and
  the free-run predictions *coincide* (no :meth:`JointModel.one_step`;
  :class:`ModelQuality` reports both figures, which are equal), and the
  lifted system of Level 2 is exactly banded.
* The sum of the taps is pinned, so ``n_s − 1`` coefficients and a bias
  are estimated per joint (``n_s`` parameters).

Alternatives compared on synthetic data (FIR plant with unit DC gain, bias
and 1e-5 rad noise; smooth ±1 rad joint motion plus the default excitation;
2500 samples; free-run rms on a held-out run): deviation form 1.05e-5 rad,
free FIR with bias on absolute angles 1.05e-5 rad, increment form
``Δq(k+1) = Σ h_i Δq_c(k+1−i)`` 1.3e-5–2.3e-5 rad (it has no bias and
integrates its errors in free run).  The price of the constraint: with a
plant DC gain of 1.002 the deviation form is off by 2e-3 rad while the free
FIR still fits.  It is accepted because a robot whose position loop closes
on the very encoders we read has DC gain 1 by construction; a violation
would show at once in the held-out :meth:`JointModel.quality`.

Accuracy to expect: the band-limited default excitation (0.5–6 Hz) pins the
frequency response in that band (error ≈1e-3 in ``|H(f)|`` terms), not the
individual taps (≈1e-2–1e-1); broadband excitation recovers the taps to
<1e-3.  Level 2 should keep its corrections where the model is known.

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
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from flexpath.conventions import N_JOINTS, check_cycle
from flexpath.method.rls import RecursiveLeastSquares

logger = logging.getLogger(__name__)

__all__ = ["FORM_DEVIATION", "JointModel", "ModelQuality", "identify"]

#: Name of the model form implemented here (see the module docstring).
FORM_DEVIATION: str = "deviation-unit-dc"

#: Default number of impulse-response coefficients at 12 ms (paper: n_s = 10).
DEFAULT_N_S: int = 10

#: Default standard deviation of the measurement noise ``v`` (rad): encoder
#: noise plus what the coarse linear model cannot explain.
DEFAULT_MEASUREMENT_NOISE: float = 1e-4

#: Default random-walk standard deviation of each ``g_i`` per sample
#: (dimensionless): about 3e-5 of drift over a 1000-cycle run; 1e-5 already
#: costs 10–50 % in held-out prediction on a smooth path (jitter of the
#: end-of-run estimate along the path-speed direction).
DEFAULT_PROCESS_NOISE: float = 1e-6

#: Default random-walk standard deviation of the bias per sample (rad).
DEFAULT_BIAS_NOISE: float = 1e-7

#: Default prior standard deviations of ``g_i`` (dimensionless) and ``b`` (rad).
DEFAULT_PRIOR_STD: float = 1.0
DEFAULT_PRIOR_BIAS_STD: float = 1e-2


def _joint_array(value: ArrayLike, name: str) -> np.ndarray:
    a = np.broadcast_to(np.asarray(value, dtype=float), (N_JOINTS,)).copy()
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: must be finite, got {a}")
    return a


def _check_signal(a: ArrayLike, name: str, *, allow_nan: bool = False) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != N_JOINTS:
        raise ValueError(f"{name}: shape {arr.shape}, expected (N, {N_JOINTS}) rad, time first")
    if not allow_nan and not np.all(np.isfinite(arr)):
        k = int(np.argwhere(~np.isfinite(arr))[0, 0])
        raise ValueError(f"{name}: non-finite value at sample {k}; commands must be finite")
    return arr


def _sample_mask(mask: ArrayLike | None, n: int) -> np.ndarray:
    """Broadcast a ``(N,)`` or ``(N, 6)`` bool mask (True = use) to ``(N, 6)``."""
    if mask is None:
        return np.ones((n, N_JOINTS), dtype=bool)
    m = np.asarray(mask, dtype=bool)
    if m.shape == (n,):
        m = m[:, None]
    if m.shape not in ((n, 1), (n, N_JOINTS)):
        raise ValueError(f"mask: shape {m.shape}, expected ({n},) or ({n}, {N_JOINTS})")
    return np.broadcast_to(m, (n, N_JOINTS)).copy()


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


@dataclass(frozen=True, eq=False)
class ModelQuality:
    """Prediction error of a joint model on a (held-out) run.

    Attributes
    ----------
    one_step_rms : (6,) ndarray
        RMS of ``q − q̂`` with one-step prediction, rad.  Equal to
        ``free_run_rms`` for the FIR form (no measured-output term).
    free_run_rms : (6,) ndarray
        RMS of ``q − q̂`` with the prediction from commands only, rad.
    free_run_max : (6,) ndarray
        Maximum of ``|q − q̂|`` in free run, rad.
    n_samples : (6,) ndarray of int
        Samples evaluated per joint (the first ``n_s`` are warm-up).
    """

    one_step_rms: np.ndarray
    free_run_rms: np.ndarray
    free_run_max: np.ndarray
    n_samples: np.ndarray

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable dict (lists per joint, rad)."""
        return {
            "one_step_rms_rad": [float(v) for v in self.one_step_rms],
            "free_run_rms_rad": [float(v) for v in self.free_run_rms],
            "free_run_max_rad": [float(v) for v in self.free_run_max],
            "n_samples": [int(v) for v in self.n_samples],
        }


@dataclass(frozen=True, eq=False)
class JointModel:
    """Identified per-joint impulse-response models (Eq. 1), deviation form.

    Attributes
    ----------
    cycle_s : float
        Command cycle the model was identified at, s.
    n_s : int
        Number of impulse-response coefficients.
    h : (n_s, 6) ndarray
        FIR taps ``h_i`` (row ``i−1``) of ``q(k) = Σ_{i=1}^{n_s} h_i q_c(k−i) + b``;
        every column sums to 1.
    bias : (6,) ndarray
        Bias ``b`` per joint, rad.
    form : str
        Model form, :data:`FORM_DEVIATION`.
    covariance : (6, n_s, n_s) ndarray or None
        Covariance of ``θ = [g_1..g_{n_s−1}, b]`` per joint at the end of
        identification (lets :func:`identify` continue from this model).
    residual_rms : (6,) ndarray or None
        RMS one-step residual on the identification data, rad (a first
        value for the noise level assumed by Level 2).
    meta : dict
        Free, JSON-serialisable notes (noise settings, samples used, …).
    """

    cycle_s: float
    n_s: int
    h: np.ndarray
    bias: np.ndarray
    form: str = FORM_DEVIATION
    covariance: np.ndarray | None = None
    residual_rms: np.ndarray | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.form != FORM_DEVIATION:
            raise ValueError(f"JointModel: unknown form {self.form!r}; only {FORM_DEVIATION!r}")
        if int(self.n_s) < 1:
            raise ValueError(f"JointModel: n_s must be >= 1, got {self.n_s}")
        h = np.array(self.h, dtype=float)
        if h.shape != (self.n_s, N_JOINTS):
            raise ValueError(f"JointModel: h has shape {h.shape}, expected ({self.n_s}, {N_JOINTS})")
        b = np.array(self.bias, dtype=float)
        if b.shape != (N_JOINTS,):
            raise ValueError(f"JointModel: bias has shape {b.shape}, expected ({N_JOINTS},)")
        if not (np.all(np.isfinite(h)) and np.all(np.isfinite(b))):
            raise ValueError("JointModel: h and bias must be finite")
        if not np.allclose(h.sum(axis=0), 1.0, atol=1e-9):
            raise ValueError(
                f"JointModel: the taps of each joint must sum to 1 (unit DC gain), got "
                f"{h.sum(axis=0)}"
            )
        h.flags.writeable = False
        b.flags.writeable = False
        object.__setattr__(self, "h", h)
        object.__setattr__(self, "bias", b)
        object.__setattr__(self, "n_s", int(self.n_s))
        object.__setattr__(self, "cycle_s", float(self.cycle_s))
        if self.covariance is not None:
            c = np.array(self.covariance, dtype=float)
            if c.shape != (N_JOINTS, self.n_s, self.n_s):
                raise ValueError(
                    f"JointModel: covariance has shape {c.shape}, expected "
                    f"({N_JOINTS}, {self.n_s}, {self.n_s})"
                )
            c.flags.writeable = False
            object.__setattr__(self, "covariance", c)
        if self.residual_rms is not None:
            rr = np.array(self.residual_rms, dtype=float).reshape(N_JOINTS)
            rr.flags.writeable = False
            object.__setattr__(self, "residual_rms", rr)

    # ------------------------------------------------------------ parameters
    @property
    def g(self) -> np.ndarray:
        """Coefficients ``g_1..g_{n_s−1}`` of Eq. 1 (deviation form), ``(n_s−1, 6)``."""
        return np.array(self.h[1:])

    @property
    def theta(self) -> np.ndarray:
        """Estimator parameters ``[g_1..g_{n_s−1}, b]`` per joint, ``(6, n_s)``."""
        return np.concatenate([self.h[1:].T, self.bias[:, None]], axis=1)

    def fir_taps(self) -> np.ndarray:
        """Taps ``h_i`` of ``δq(k) = Σ_{i=1}^{n_s} h_i δq_c(k−i)``, ``(n_s, 6)``.

        Row ``i−1`` holds ``h_i``; Level 2 builds ``G_i = diag(h_i)`` from it.
        """
        return np.array(self.h)

    @classmethod
    def from_theta(
        cls, theta: ArrayLike, *, cycle_s: float, **kwargs: Any
    ) -> "JointModel":
        """Build from estimator parameters ``θ = [g_1..g_{n_s−1}, b]``, ``(6, n_s)``."""
        th = np.asarray(theta, dtype=float)
        if th.ndim != 2 or th.shape[0] != N_JOINTS:
            raise ValueError(f"theta: shape {th.shape}, expected ({N_JOINTS}, n_s)")
        g = th[:, :-1].T  # (n_s−1, 6)
        # h_1 = 1 − Σ g_i ,  h_{i+1} = g_i
        h = np.concatenate([1.0 - g.sum(axis=0, keepdims=True), g], axis=0)
        return cls(cycle_s=cycle_s, n_s=th.shape[1], h=h, bias=th[:, -1], **kwargs)

    # ------------------------------------------------------------ prediction
    def predict(self, q_command: ArrayLike, *, q_start: ArrayLike | None = None) -> np.ndarray:
        """Free-run prediction of the motor angles from the commands only.

        Parameters
        ----------
        q_command : (N, 6) array_like
            Commands ``q_c``, rad.
        q_start : (6,) array_like, optional
            Motor angles at which the robot rested before ``k = 0``, rad.
            The commands before ``k = 0`` are then ``q_start − b`` (what holds
            the model at rest there).  Default: the robot rested at the
            first command, ``q_c(k < 0) = q_command[0]``.

        Returns
        -------
        (N, 6) ndarray
            Predicted motor angles ``q̂(k)``, rad.

        Notes
        -----
        ``q̂(k) = q_c(k−1) + Σ_{i=1}^{n_s−1} g_i (q_c(k−1−i) − q_c(k−1)) + b``,
        ``O(N·n_s)``.  One-step and free-run predictions coincide for this
        FIR form.
        """
        qc = _check_signal(q_command, "q_command")
        n = qc.shape[0]
        if q_start is None:
            rest = qc[0]
        else:
            rest = np.asarray(q_start, dtype=float).reshape(N_JOINTS) - self.bias
        # commands q_c(−n_s) … q_c(N−2), so that row k of `prev` is q_c(k−1)
        hist = np.concatenate([np.repeat(rest[None], self.n_s, axis=0), qc[:-1]], axis=0)
        prev = hist[self.n_s - 1 : self.n_s - 1 + n]  # q_c(k−1)
        q_hat = prev + self.bias
        for i in range(1, self.n_s):
            # + g_i (q_c(k−1−i) − q_c(k−1))
            q_hat = q_hat + self.h[i] * (hist[self.n_s - 1 - i : self.n_s - 1 - i + n] - prev)
        return q_hat

    def quality(
        self,
        q_command: ArrayLike,
        q_motor: ArrayLike,
        *,
        mask: ArrayLike | None = None,
    ) -> ModelQuality:
        """Prediction errors on a run (ideally one not used for identification).

        Parameters
        ----------
        q_command, q_motor : (N, 6) array_like
            Commands and measured motor angles of the run, rad (NaN in
            ``q_motor`` = missing).
        mask : (N,) or (N, 6) bool array_like, optional
            True where ``q_motor`` may be used.

        Returns
        -------
        ModelQuality
            RMS and max errors per joint over ``k ≥ n_s`` (the first ``n_s``
            samples depend on the assumed rest before the run and are
            skipped), rad.
        """
        qc = _check_signal(q_command, "q_command")
        q = _check_signal(q_motor, "q_motor", allow_nan=True)
        if q.shape != qc.shape:
            raise ValueError(f"q_motor {q.shape} and q_command {qc.shape} differ in shape")
        use = _sample_mask(mask, q.shape[0]) & np.isfinite(q)
        use[: self.n_s] = False
        err = np.where(use, q - self.predict(qc), 0.0)
        cnt = use.sum(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            rms = np.sqrt((err**2).sum(axis=0) / cnt)
        mx = np.where(cnt > 0, np.abs(err).max(axis=0), np.nan)
        return ModelQuality(one_step_rms=rms.copy(), free_run_rms=rms, free_run_max=mx, n_samples=cnt)

    # ----------------------------------------------------------------- dicts
    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable dict (taps per row ``i``, bias in rad)."""
        return {
            "form": self.form,
            "cycle_s": self.cycle_s,
            "n_s": self.n_s,
            "h": self.h.tolist(),
            "bias_rad": self.bias.tolist(),
            "residual_rms_rad": None if self.residual_rms is None else self.residual_rms.tolist(),
            "meta": dict(self.meta),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "JointModel":
        """Inverse of :meth:`to_dict` (the covariance is not stored)."""
        try:
            return cls(
                cycle_s=float(d["cycle_s"]),
                n_s=int(d["n_s"]),
                h=np.asarray(d["h"], dtype=float),
                bias=np.asarray(d["bias_rad"], dtype=float),
                form=str(d.get("form", FORM_DEVIATION)),
                residual_rms=d.get("residual_rms_rad"),
                meta=dict(d.get("meta", {})),
            )
        except KeyError as exc:
            raise ValueError(
                f"JointModel.from_dict: field {exc.args[0]!r} missing; expected "
                "form, cycle_s, n_s, h, bias_rad"
            ) from None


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
    sigma_v = _joint_array(measurement_noise, "measurement_noise")
    if np.any(sigma_v <= 0):
        raise ValueError("measurement_noise must be > 0 (rad)")
    if process_noise < 0 or bias_noise < 0 or prior_std <= 0 or prior_bias_std <= 0:
        raise ValueError("noise and prior standard deviations must be >= 0 (priors > 0)")

    # Prior θ0, P0: from the previous model or neutral (q(k+1) = q_c(k)).
    var_prior = np.r_[np.full(n_s - 1, prior_std**2), prior_bias_std**2]
    if prior is not None:
        if prior.n_s != n_s or abs(prior.cycle_s - cycle_s) > 1e-9 or prior.form != FORM_DEVIATION:
            raise ValueError(
                f"prior model has n_s={prior.n_s}, cycle {prior.cycle_s * 1e3:g} ms, form "
                f"{prior.form!r}; identification asks for n_s={n_s}, {cycle_s * 1e3:g} ms, "
                f"{FORM_DEVIATION!r}; pass a matching prior or prior=None"
            )
        theta0 = prior.theta
        P0 = prior.covariance if prior.covariance is not None else var_prior
    else:
        theta0 = np.zeros((N_JOINTS, n_s))
        P0 = var_prior
    Q = np.r_[np.full(n_s - 1, process_noise**2), bias_noise**2]
    rls = RecursiveLeastSquares(N_JOINTS, n_s, theta0=theta0, P0=P0, r=sigma_v**2, Q=Q)

    # y_k = q(k+1) − q_c(k),  φ_k = [q_c(k−i) − q_c(k)]_{i=1..n_s−1} ⧺ [1],  k = n_s−1 … N−2
    phi = _deviation_regressors(qc, n_s)[n_s - 1 : n - 1]
    y = q[n_s:] - qc[n_s - 1 : n - 1]
    use = _sample_mask(mask, n)[n_s:] & np.isfinite(y)
    y = np.where(use, y, np.nan)
    rls.fit(phi, y)

    theta = rls.theta
    resid = y - np.einsum("kjn,jn->kj", phi, theta)
    cnt = np.isfinite(resid).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        residual_rms = np.sqrt(np.nansum(resid**2, axis=0) / cnt)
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
