"""Level 1, structured: the servo cascade of the robot's own controller, identified from encoder runs.

Eq. 1 models each joint as a linear, decoupled impulse response from command
to motor angle.  It cannot see what changes along a path: the torque the
motor must deliver to move the arm (``M(q) q̈``, coupled, changing with the
configuration), the friction it must overcome.  A coarse model of the
cascade the paper draws in its Figure 2 — a position P loop around a
velocity PI loop around the motor — with the load of the nominal rigid-body
model can.  Per joint, with the motor angle ``θ`` the encoder reads, the
interpolated command ``q_ref`` (the command of cycle ``k − 1`` is reached
at ``t_k``) and the load the gear passes to the motor::

    τ_s = M(θ) θ̈ + C(θ, θ̇) θ̇ + g_net(θ)                 (nominal model; g_net: the A2 balancer deducted)
    v_ref = K_p (q_ref − θ)                              position loop
    τ_m   = J ω_v (e_v + ω_i ∫ e_v),  e_v = v_ref − θ̇     velocity PI loop
    B θ̈  = τ_m − τ_s − F_v θ̇ − F_c sgn θ̇               motor

Eliminating ``e_v`` and integrating once, the tracking error
``y = q_ref − θ`` obeys a relation that is *linear* in six unknowns and a
bias — the servo model's coefficients ``c`` per joint::

    y = c_1 θ̇ + c_2 ∫y dt + c_3 (θ − θ_0) + c_4 θ̈ + c_5 (τ_s − τ_s,0) + c_6 tanh(θ̇ / ε) + c_0

    c_1 = 1/K_p + F_v b,  c_2 = −ω_i,  c_3 = ω_i / K_p,  c_4 = B b,  c_5 = b,  c_6 = F_c b,
    b = 1 / (K_p J ω_v)

so one encoder run with the training excitation identifies them by least
squares (:func:`identify_servo`, ``O(N)``): the gains of the robot's
controller are never needed.  ``ε`` (:data:`FRICTION_SPEED_RAD_S`) makes
the friction's sign smooth.

The inverse (:meth:`ServoModel.inverse`) is the same relation solved for
``y`` along a wanted motor motion ``θ_d``: the commands under which the
motors follow it::

    y(k) = (ρ(k) + c_2 T Σ_{i<k} y(i)) / (1 − c_2 T),   ρ = the other terms at θ_d,
    q_c(k) = θ_d(k+1) + y(k+1)                                    (reached at t_{k+1})

a first-order recursion, stable for ``c_2 < 0``.  The feedforward
controller feeds it the motor motion that puts the elastic arm on the path
(the desired motion plus its gear deflection, ``q̃_d``), so on a new path
both the arm and the servo loops are answered with the configuration that
path has.  Eq. 4's coefficients are then fitted to what is left
(:mod:`flexpath.controller.fit`).

On the twin the identification recovers the servo constants closely, and
the model's commands alone, before Eq. 4 learns anything on top, lower the
desired−arm error more than the Eq. 4 controller trained on the same run.  The two
constants (``ε`` and the identification's low-pass) were chosen the same
way, with the Eq. 4 controller trained on top; the result depends little on
either.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.signal import butter, lfilter, sosfiltfilt

from flexpath.conventions import N_JOINTS

__all__ = ["ServoModel", "ServoModelError", "identify_servo", "load_torque", "motion_torques_along",
           "FRICTION_SPEED_RAD_S", "TERMS", "SERVO_MODEL"]

#: The model of the servo block in a controller file (``"servo.model"``).
SERVO_MODEL: str = "cascade_p_pi"

#: Speed below which the friction's sign is smoothed, ``tanh(θ̇ / ε)``, rad/s (0.11 °/s).
FRICTION_SPEED_RAD_S: float = 2e-3

#: Names of the coefficients ``c_1 … c_6`` (then the bias ``c_0``), as in the file.
TERMS: tuple[str, ...] = ("speed", "integral", "position", "acceleration", "load", "friction")

#: Corner of the low-pass both sides of the identification pass through, Hz (below the arm's modes).
LOWPASS_HZ: float = 5.0

#: Samples left out at each end of a run (its central differences are one-sided there).
_EDGE = 5

#: |t| below which a coefficient of :data:`_OPTIONAL` is not kept (not told from noise on the run).
_T_MIN = 3.0

#: Terms that are dropped when the run does not determine them (the others are the loop itself).
_OPTIONAL = (3, 4, 5)


class ServoModelError(ValueError):
    """A servo model that cannot be identified or used (bad data, unstable, wrong shape)."""


def load_torque(kinematics, q: np.ndarray, cycle_s: float, *, motion: np.ndarray | None = None) -> np.ndarray:
    """Load the gears pass to the motors along a joint motion ``q`` (N, 6), N·m.

    ``M(q) q̈ + C(q, q̇) q̇ + g(q)`` of the nominal rigid-body model, central
    differences at the cycle, the A2 weight balancer of the robot file
    (``joints.balancer_a2``, if any) deducted from the gravity torque.
    ``motion``: ``M q̈ + C q̇`` along ``q`` when already computed (the gear
    deflection's, :func:`flexpath.method.feedforward.gear_deflection`).

    Raises
    ------
    ServoModelError
        ``kinematics`` has no rigid-body dynamics.
    """
    torques = getattr(kinematics, "motion_torques", None)
    gravity = getattr(kinematics, "gravity_torque", None)
    if torques is None or gravity is None:
        raise ServoModelError("the servo model needs the nominal RobotModel of the robot type (its rigid-body "
                              "dynamics) as kinematics")
    q = np.asarray(q, dtype=float)
    if q.shape[0] < 3:
        return np.zeros_like(q)
    if motion is None:
        motion = motion_torques_along(torques, q, cycle_s)
    g = np.array([gravity(qk) for qk in q])
    params = getattr(kinematics, "params", None)
    beta = 0.0
    if params is not None and hasattr(params, "section"):
        beta = float(params.section("joints").get("balancer_a2", 0.0) or 0.0)
    g[:, 1] *= 1.0 - beta
    return motion + g


def motion_torques_along(torques, q: np.ndarray, cycle_s: float) -> np.ndarray:
    """``M(q) q̈ + C(q, q̇) q̇`` (N, 6) along a joint path, ``q̇``, ``q̈`` by central differences at the cycle.

    ``torques``: the nominal model's ``motion_torques(Q, V, A)``.  Zeros for
    a path of fewer than 3 samples.
    """
    q = np.asarray(q, dtype=float)
    if q.shape[0] < 3:
        return np.zeros_like(q)
    v = np.gradient(q, cycle_s, axis=0)
    return torques(q, v, np.gradient(v, cycle_s, axis=0))


def _regressors(theta: np.ndarray, cycle_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    # θ̇, θ̈ (central differences) and the friction's smooth sign tanh(θ̇ / ε)
    v = np.gradient(theta, cycle_s, axis=0)
    a = np.gradient(v, cycle_s, axis=0)
    return v, a, np.tanh(v / FRICTION_SPEED_RAD_S)


@dataclass(frozen=True)
class ServoModel:
    """The identified servo cascade of each joint (module docstring).

    Attributes
    ----------
    cycle_s : float
        Command cycle of the runs it was identified on, s.
    coef : (6, 6) ndarray
        ``c_1 … c_6`` (:data:`TERMS`) per joint, row = joint.
    quality : dict
        Figures of the identification (``fit_rms_rad``, ``error_rms_rad``
        per joint, ``kept`` terms); JSON-serialisable.
    """

    cycle_s: float
    coef: np.ndarray
    quality: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        c = np.array(self.coef, dtype=float)
        if c.shape != (N_JOINTS, len(TERMS)) or not np.all(np.isfinite(c)):
            raise ServoModelError(f"servo model: coef must be finite ({N_JOINTS}, {len(TERMS)}), got shape {c.shape}")
        if not (math.isfinite(self.cycle_s) and self.cycle_s > 0):
            raise ServoModelError(f"servo model: cycle_s must be > 0 s, got {self.cycle_s!r}")
        bad = np.flatnonzero(np.any(c != 0, axis=1) & ~((c[:, 1] < 0) & (c[:, 2] > 0)))
        if bad.size:
            raise ServoModelError(f"servo model: A{bad[0] + 1} has integral coefficient {c[bad[0], 1]:.3g} and "
                                  f"position coefficient {c[bad[0], 2]:.3g} (a cascade with integral action has "
                                  "< 0 and > 0; a joint that was not identified has all six 0)")
        c.flags.writeable = False
        object.__setattr__(self, "coef", c)
        object.__setattr__(self, "cycle_s", float(self.cycle_s))
        object.__setattr__(self, "quality", dict(self.quality))

    @property
    def identified(self) -> np.ndarray:
        """(6,) bool: the joints the model holds (a joint the run did not determine has all coefficients 0)."""
        return np.any(self.coef != 0, axis=1)

    def parameters(self) -> dict[str, list[float]]:
        """The cascade's parameters the coefficients stand for, per joint (module docstring).

        ``integral_rad_s`` (``ω_i``), ``position_gain_1_s`` (``K_p``),
        ``load_gain_rad_per_nm`` (``b``), ``motor_inertia_kgm2`` (``B``) and
        ``coulomb_nm`` (``F_c``); NaN where a term was not kept.
        """
        c = self.coef
        wi = -c[:, 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            kp = np.where(c[:, 2] > 0, wi / c[:, 2], np.nan)
            b = np.where(c[:, 4] != 0, c[:, 4], np.nan)
            return {"integral_rad_s": wi.tolist(), "position_gain_1_s": kp.tolist(),
                    "load_gain_rad_per_nm": b.tolist(), "motor_inertia_kgm2": (c[:, 3] / b).tolist(),
                    "coulomb_nm": (c[:, 5] / b).tolist()}

    def inverse(self, theta_d: np.ndarray, load: np.ndarray) -> np.ndarray:
        """Commands (N, 6) under which the motors follow ``theta_d`` (N, 6), rad (``theta_d`` itself on joints
        not :attr:`identified`).

        Parameters
        ----------
        theta_d : (N, 6) ndarray
            Wanted motor angles at the cycle, rad (at rest at both ends).
        load : (N, 6) ndarray
            Load torque along it (:func:`load_torque`), N·m.

        Notes
        -----
        ``O(N)``: the regressors and one first-order recursion per joint
        (module docstring).  The last command repeats the last wanted angle's.
        """
        th = np.asarray(theta_d, dtype=float)
        n = th.shape[0]
        if n < 3:
            return th.copy()
        v, a, f = _regressors(th, self.cycle_s)
        c = self.coef
        rho = (c[:, 0] * v + c[:, 2] * (th - th[0]) + c[:, 3] * a + c[:, 4] * (load - load[0]) + c[:, 5] * f)
        beta = c[:, 1] * self.cycle_s  # < 0
        y = np.empty_like(th)
        for j in range(N_JOINTS):
            # S(k) = (S(k−1) + ρ(k)) / (1 − β),  y(k) = S(k) − S(k−1)
            g = 1.0 / (1.0 - beta[j])
            s = lfilter([g], [1.0, -g], rho[:, j])
            y[:, j] = np.diff(s, prepend=0.0)
        q_ref = th + y
        return np.vstack([q_ref[1:], q_ref[-1:]])

    def to_dict(self) -> dict[str, Any]:
        """The ``"servo"`` block of a controller file."""
        return {"model": SERVO_MODEL, "terms": list(TERMS), "friction_speed_rad_s": FRICTION_SPEED_RAD_S,
                "cycle_s": self.cycle_s, "coef": self.coef.tolist(), "quality": self.quality}

    @classmethod
    def from_dict(cls, doc: Any, *, where: str = "servo") -> "ServoModel":
        """Read the ``"servo"`` block of a controller file.

        Raises
        ------
        ServoModelError
            The block is not a servo model of this kind, naming the field.
        """
        if not isinstance(doc, dict):
            raise ServoModelError(f"{where}: expected an object, got {type(doc).__name__}")
        if doc.get("model") != SERVO_MODEL:
            raise ServoModelError(f"{where}.model: {doc.get('model')!r} is not {SERVO_MODEL!r}")
        if list(doc.get("terms", [])) != list(TERMS):
            raise ServoModelError(f"{where}.terms: expected {list(TERMS)}, got {doc.get('terms')!r}")
        if doc.get("friction_speed_rad_s") != FRICTION_SPEED_RAD_S:
            raise ServoModelError(f"{where}.friction_speed_rad_s: expected {FRICTION_SPEED_RAD_S}, got "
                                  f"{doc.get('friction_speed_rad_s')!r}")
        try:
            return cls(cycle_s=float(doc["cycle_s"]), coef=np.asarray(doc["coef"], dtype=float),
                       quality=dict(doc.get("quality") or {}))
        except (KeyError, TypeError, ValueError) as exc:
            raise ServoModelError(f"{where}: {exc}") from None


def identify_servo(q_command: np.ndarray, q_motor: np.ndarray, load: np.ndarray, cycle_s: float, *,
                   mask: np.ndarray | None = None, lowpass_hz: float | None = LOWPASS_HZ) -> ServoModel:
    """Identify the servo model from one run (module docstring), by least squares per joint.

    Parameters
    ----------
    q_command : (N, 6) ndarray
        The commands of the run (with the training excitation), rad.
    q_motor : (N, 6) ndarray
        The encoder angles at the cycle, ``q_motor[k]`` read at ``t_k``, rad.
    load : (N, 6) ndarray
        :func:`load_torque` along ``q_motor``, N·m.
    cycle_s : float
        The run's cycle, s.
    mask : (N,) bool ndarray, optional
        Samples to fit (default all; ``_EDGE`` samples at each end are never used).
    lowpass_hz : float or None
        Fit the relation on both sides low-passed (zero-phase Butterworth,
        :data:`LOWPASS_HZ`): a linear relation with constant coefficients
        holds for the filtered signals too, and above the arm's first modes
        the rigid-body load of the motor angles is not the load the gears
        carry.  None: unfiltered.

    Returns
    -------
    ServoModel
        Terms 4–6 (acceleration, load, friction) that the run does not
        determine (|t| < 3) are set to 0 and the others refitted.  A joint
        whose loop comes out without integral action or position gain
        (``c_2 ≥ 0`` or ``c_3 ≤ 0``: the run does not show its cascade, e.g.
        a joint that stands still) is left out — all its coefficients 0,
        ``quality["identified"]`` False — and its commands are Eq. 4's alone.

    Raises
    ------
    ServoModelError
        Shapes differ, data are not finite, or no joint could be identified.
    """
    qc, th, tau = (np.asarray(x, dtype=float) for x in (q_command, q_motor, load))
    n = qc.shape[0]
    if qc.shape != th.shape or th.shape != tau.shape or qc.ndim != 2 or qc.shape[1] != N_JOINTS:
        raise ServoModelError(f"identify_servo: q_command {qc.shape}, q_motor {th.shape} and load {tau.shape} must "
                              f"all be (N, {N_JOINTS})")
    if n < 4 * _EDGE + 20:
        raise ServoModelError(f"identify_servo: {n} samples are too few (a run of seconds is needed)")
    if not (np.all(np.isfinite(qc)) and np.all(np.isfinite(th)) and np.all(np.isfinite(tau))):
        raise ServoModelError("identify_servo: the run has non-finite commands, encoder angles or loads")
    use = np.ones(n, dtype=bool) if mask is None else np.asarray(mask, dtype=bool).copy()
    use[:_EDGE] = use[n - _EDGE:] = False
    y = np.vstack([qc[:1], qc[:-1]]) - th  # q_ref(t_k) = q_c(k−1)
    v, a, f = _regressors(th, cycle_s)
    coef = np.zeros((N_JOINTS, len(TERMS)))
    fit_rms, kept_terms = [], []
    if lowpass_hz is not None:
        sos = butter(4, lowpass_hz, fs=1.0 / cycle_s, output="sos")
    for j in range(N_JOINTS):
        X = np.column_stack([v[:, j], np.cumsum(y[:, j]) * cycle_s, th[:, j] - th[0, j], a[:, j],
                             tau[:, j] - tau[0, j], f[:, j], np.ones(n)])
        yj = y[:, j]
        if lowpass_hz is not None:
            X, yj = sosfiltfilt(sos, X, axis=0), sosfiltfilt(sos, yj)
        X, yj = X[use], yj[use]
        keep = list(range(7))
        while True:  # drop the optional terms the run does not determine, refit (ends: terms only go)
            Xk = X[:, keep]
            scale = np.linalg.norm(Xk, axis=0)
            scale[scale == 0] = 1.0
            sol, *_ = np.linalg.lstsq(Xk / scale, yj, rcond=None)
            sol /= scale
            res = yj - Xk @ sol
            dof = max(1, yj.size - len(keep))
            cov = np.linalg.pinv((Xk / scale).T @ (Xk / scale)) * (res @ res / dof)
            t = np.abs(sol * scale) / np.sqrt(np.maximum(np.diag(cov), 1e-300))
            drop = [keep[i] for i in range(len(keep)) if keep[i] in _OPTIONAL and t[i] < _T_MIN]
            if not drop:
                break
            keep = [k for k in keep if k not in drop]
        full = np.zeros(7)
        full[keep] = sol
        ok = full[1] < 0 and full[2] > 0
        coef[j] = full[:6] if ok else 0.0
        fit_rms.append(float(np.sqrt(np.mean(res ** 2))))
        kept_terms.append([TERMS[k] for k in keep if k < 6] if ok else [])
    identified = np.any(coef != 0, axis=1)
    if not identified.any():
        raise ServoModelError("identify_servo: no joint's run shows the servo cascade (integral action and "
                              "position gain); excite the joints, or run a longer path")
    quality = {"fit_rms_rad": fit_rms, "error_rms_rad": np.sqrt(np.mean(y[use] ** 2, axis=0)).tolist(),
               "kept": kept_terms, "identified": identified.tolist(), "samples": int(use.sum())}
    return ServoModel(cycle_s=cycle_s, coef=coef, quality=quality)
