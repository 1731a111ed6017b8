"""The joint model of Level 1 (Lange & Hirzinger 1999, §2.1, Eq. 1) and its impulse response.

The robot with its own cascaded controller is modelled per joint as a
linear, position-independent, decoupled, time-discrete impulse-response
model from the command ``q_c`` to the measured motor angle ``q``.
:class:`JointModel` holds it, predicts with it and reports its quality;
:func:`flexpath.method.identify.identify` estimates it from a run.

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
  all ≈ the same 1 rad, and the regressor matrix of the free FIR is worse
  conditioned.
* **It is an FIR**: there is no measured-output term, so the one-step and
  the free-run predictions *coincide* (no ``JointModel.one_step``;
  :class:`ModelQuality` reports both figures, which are equal), and the
  lifted system of Level 2 is exactly banded.
* The sum of the taps is pinned, so ``n_s − 1`` coefficients and a bias
  are estimated per joint (``n_s`` parameters).

The alternatives: a free FIR with a bias on absolute angles predicts about as
well where the joints travel far, but confounds gain and bias where they do
not (above); the increment form ``Δq(k+1) = Σ h_i Δq_c(k+1−i)`` has no bias
and integrates its errors in free run.  The price of the constraint: a plant
whose DC gain is not exactly 1 leaves an error proportional to the angle
travelled, which the free FIR would fit.  It is accepted because a robot
whose position loop closes on the very encoders we read has DC gain 1 by
construction; a violation would show at once in the held-out
:meth:`JointModel.quality`.

Accuracy to expect: the band-limited default excitation (0.5–6 Hz) pins the
frequency response in that band much more tightly than the individual taps;
broadband excitation recovers the taps as well.  Level 2 should keep its
corrections where the model is known.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from flexpath.conventions import N_JOINTS

__all__ = ["FORM_DEVIATION", "JointModel", "ModelQuality"]

#: Name of the model form implemented here (see the module docstring).
FORM_DEVIATION: str = "deviation-unit-dc"


def _check_signal(a: ArrayLike, name: str, *, allow_nan: bool = False) -> np.ndarray:
    """A joint signal as a float ``(N, 6)`` array, finite unless ``allow_nan``."""
    arr = np.asarray(a, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != N_JOINTS:
        raise ValueError(f"{name}: shape {arr.shape}, expected (N, {N_JOINTS}) rad, time first")
    if not allow_nan and not np.all(np.isfinite(arr)):
        k = int(np.argwhere(~np.isfinite(arr))[0, 0])
        raise ValueError(f"{name}: non-finite value at sample {k}; commands must be finite")
    return arr


def sample_mask(mask: ArrayLike | None, n: int) -> np.ndarray:
    """Broadcast a ``(N,)`` or ``(N, 6)`` bool mask (True = use) to ``(N, 6)``."""
    if mask is None:
        return np.ones((n, N_JOINTS), dtype=bool)
    m = np.asarray(mask, dtype=bool)
    if m.shape == (n,):
        m = m[:, None]
    if m.shape not in ((n, 1), (n, N_JOINTS)):
        raise ValueError(f"mask: shape {m.shape}, expected ({n},) or ({n}, {N_JOINTS})")
    return np.broadcast_to(m, (n, N_JOINTS)).copy()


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
        identification (lets :func:`~flexpath.method.identify.identify` continue
        from this model).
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
        use = sample_mask(mask, q.shape[0]) & np.isfinite(q)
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
