"""Static compensation: the arm's pose-dependent error at rest, from the calibration poses.

Eq. 4 answers to the desired *motion* (differences of ``q_d``); at rest its
command is ``q_d`` itself.  But at rest the arm is not where its encoders
say: each gear carries the gravity torque ``g_j(q)`` and deflects by
``g_j / K_j``, and each joint's zero was set (mastering) under another load.
The static registration of the measuring device (:mod:`flexpath.measure.calibrate`)
absorbs the rigid part of this; what is left shows in the calibration's
per-pose residuals::

    r_i = R a_i + p − b_i        (registered device − encoder TCP at pose i, m)

and in every path error — on the KR6 twin 0.087 mm rms on ``reference``,
most of what the learned controller of Eq. 4 leaves there, and all of a
path with exact stops.

Coarse model (the paper's spirit: what the nominal robot type already gives,
coefficients from measurements) — per joint a static compliance ``κ_j`` and a
zero offset ``o_j``::

    δ_j(q) = κ_j g_j(q) + o_j                     (rad; g from the nominal rigid-body model)

Commanding ``q + δ(q)`` moves the registered arm by ``J_p(q) δ(q)`` to first
order, which should cancel ``r_i``, so (:func:`fit_static`)::

    min_{κ, o}  Σ_i ‖ r_i + J_p(q_i) δ(q_i) ‖²  +  λ ‖ S (κ, o) ‖²

``S`` scales each coefficient by the norm of its column (λ = 10⁻³ relative);
a joint whose gravity torque over the poses is below 1 % of the largest
joint's keeps ``κ_j = 0``, and so does a coefficient whose column is below
10⁻³ of the largest of its kind (A6's zero when the TCP is on its axis).  The fit is kept only if it predicts the poses it
did not see clearly better than no compensation: its leave-one-out rms must
be below half the residual rms (both stored with it).  The half is a rule
from five twins — KR6 0.23, its variant 3 0.33, UR3 0.36, Kinova Jaco 0.42
kept and better on their paths; UR5 0.64, worse on its paths (−84 → −76 %
on ``reference``), dropped — not a measured need.

Applied (:meth:`StaticCompensation.offsets`) as ``w(k) δ(q_d(k))``: ``w``
rises from 0 to 1 (raised cosine) over the path's initial standstill (over
:data:`RAMP_S` when it starts moving at once), so that the first command is
``q_d(0)`` — where the robot stands.  ``O(N)``: one gravity torque per
sample.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
from numpy.typing import ArrayLike

from ..conventions import N_JOINTS

__all__ = ["StaticCompensation", "StaticFitError", "fit_static", "ramp_in", "RAMP_S", "STATIC_FEATURE"]

log = logging.getLogger(__name__)

#: Name of the static model in the controller file.
STATIC_FEATURE: str = "gravity_torque"

#: Ramp of the static compensation when a path starts moving at once, s.
RAMP_S: float = 0.25

#: Relative ridge of the fit (of each coefficient's column norm squared).
RIDGE: float = 1e-3

#: A joint whose rms gravity torque over the poses is below this fraction of the largest joint's
#: keeps κ = 0 (no gravity load to identify a compliance from).
MIN_TORQUE_FRACTION: float = 0.01

#: A coefficient whose column norm is below this fraction of the largest of its kind stays 0.
MIN_COLUMN_FRACTION: float = 1e-3

#: The fit is kept only if its leave-one-out rms is below this fraction of the residual rms.
KEEP_FRACTION: float = 0.5

#: Fewest calibration poses the fit accepts (12 coefficients from 3 equations per pose).
MIN_POSES: int = 8


class StaticFitError(ValueError):
    """The calibration poses cannot give a static compensation (too few, no joint angles)."""


@dataclass(frozen=True)
class StaticCompensation:
    """``δ_j(q) = κ_j g_j(q) + o_j`` (module docstring).

    Attributes
    ----------
    compliance : (6,) ndarray
        ``κ_j``, rad/(N·m): the static compliance the poses show (gear and
        balancer together).
    offset : (6,) ndarray
        ``o_j``, rad: the joint zero offsets the poses show.
    quality : dict
        Figures of the fit: poses, residual rms before/after, leave-one-out.
    """

    compliance: np.ndarray
    offset: np.ndarray
    quality: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("compliance", "offset"):
            v = np.array(getattr(self, name), dtype=float).reshape(-1)
            if v.shape != (N_JOINTS,) or not np.all(np.isfinite(v)):
                raise ValueError(f"StaticCompensation: {name} must be six finite numbers, got {v!r}")
            v.flags.writeable = False
            object.__setattr__(self, name, v)
        object.__setattr__(self, "quality", dict(self.quality))

    def offsets(self, q_desired: ArrayLike, kinematics, cycle_s: float) -> np.ndarray:
        """The static part of the commands, ``w(k) δ(q_d(k))`` (N, 6), rad.

        ``kinematics`` must give ``gravity_torque(q)`` (the nominal
        :class:`~flexpath.robot.RobotModel`).
        """
        qd = np.asarray(q_desired, dtype=float)
        if kinematics is None or not hasattr(kinematics, "gravity_torque"):
            raise ValueError("this controller compensates the static sag: pass kinematics= (the nominal "
                             "RobotModel of the robot type) to compute the gravity torques for the path")
        g = np.array([kinematics.gravity_torque(q) for q in qd]) if qd.shape[0] else np.zeros((0, N_JOINTS))
        return ramp_in(qd, cycle_s)[:, None] * (g * self.compliance + self.offset)

    def to_dict(self) -> dict[str, Any]:
        """The ``"static"`` block of the controller file."""
        return {"feature": STATIC_FEATURE, "compliance_rad_per_nm": self.compliance.tolist(),
                "offset_rad": self.offset.tolist(), "quality": self.quality}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], *, source: str = "controller") -> "StaticCompensation":
        """Read the ``"static"`` block; ``ValueError`` naming ``source`` and the field."""
        if not isinstance(d, Mapping):
            raise ValueError(f"{source}: field 'static' must be an object (or null)")
        if d.get("feature") != STATIC_FEATURE:
            raise ValueError(f"{source}: field 'static.feature' is {d.get('feature')!r}; this flexpath knows "
                             f"{STATIC_FEATURE!r}")
        out = {}
        for key, name in (("compliance_rad_per_nm", "compliance"), ("offset_rad", "offset")):
            v = d.get(key)
            try:
                arr = np.array(v, dtype=float)
            except (TypeError, ValueError):
                arr = None
            if (arr is None or arr.shape != (N_JOINTS,) or not np.all(np.isfinite(arr))
                    or any(isinstance(x, bool) for x in (v or []))):
                raise ValueError(f"{source}: field 'static.{key}' is {v!r}; write six finite numbers")
            out[name] = arr
        q = d.get("quality", {})
        return cls(quality=q if isinstance(q, Mapping) else {}, **out)


def ramp_in(q_desired: np.ndarray, cycle_s: float) -> np.ndarray:
    """``w(k)``: 0 → 1 (raised cosine) over the initial standstill of ``q_desired`` (N,)."""
    n = q_desired.shape[0]
    w = np.ones(n)
    if n == 0:
        return w
    moved = np.any(np.abs(q_desired - q_desired[0]) > 1e-9, axis=1)
    k0 = int(np.argmax(moved)) if moved.any() else n
    if k0 < 2:
        k0 = min(n, max(2, int(round(RAMP_S / cycle_s))))
    k = np.arange(k0)
    w[:k0] = 0.5 - 0.5 * np.cos(np.pi * k / k0)
    return w


def fit_static(calibration, kinematics) -> StaticCompensation:
    """Fit ``κ, o`` to the static residuals of a calibration (module docstring).

    Parameters
    ----------
    calibration : Calibration
        With :attr:`~flexpath.measure.Calibration.pose_residuals_m` and
        :attr:`~flexpath.measure.Calibration.poses_q_rad` (made by
        :func:`flexpath.measure.calibrate_static` from a joint log).
    kinematics : RobotModel
        Nominal model of the robot type (``jacobians``, ``gravity_torque``).

    Returns
    -------
    StaticCompensation
        ``quality["kept"]`` is False (and κ = o = 0) when the fit predicts the
        poses it did not see no better than :data:`KEEP_FRACTION` of no
        compensation.

    Raises
    ------
    StaticFitError
        Without joint angles of the poses, or with fewer than :data:`MIN_POSES`.
    """
    r = np.asarray(calibration.pose_residuals_m, float).reshape(-1, 3)
    q = np.asarray(calibration.poses_q_rad, float).reshape(-1, N_JOINTS)
    if q.shape[0] == 0 or q.shape[0] != r.shape[0]:
        raise StaticFitError("the calibration has no joint angles of its poses (a file written before flexpath "
                             "kept them): calibrate again (flexpath calibrate) to fit the static compensation")
    if q.shape[0] < MIN_POSES:
        raise StaticFitError(f"the calibration has {q.shape[0]} poses; the static compensation needs at least "
                             f"{MIN_POSES} (the built-in calibration path holds 14)")
    J = kinematics.jacobians(q)[:, :3, :]  # (P, 3, 6)
    g = np.array([kinematics.gravity_torque(qq) for qq in q])  # (P, 6), N·m
    g_rms = np.sqrt(np.mean(g**2, axis=0))
    loaded = g_rms >= MIN_TORQUE_FRACTION * g_rms.max()
    # columns: J[:, :, j] g_j (compliance of loaded joints), then J[:, :, j] (offsets)
    cols = [J[:, :, j] * g[:, j, None] for j in range(N_JOINTS) if loaded[j]] + [J[:, :, j] for j in range(N_JOINTS)]
    A = np.stack([c.reshape(-1) for c in cols], axis=1)  # (3P, n)
    b = -r.reshape(-1)
    scale = np.linalg.norm(A, axis=0)
    # a coefficient the poses cannot see (e.g. A6's zero with the TCP on its axis) stays 0
    n_k = int(loaded.sum())
    seen = np.ones(A.shape[1], bool)
    for grp in (slice(0, n_k), slice(n_k, None)):
        seen[grp] = scale[grp] > MIN_COLUMN_FRACTION * scale[grp].max()
    scale[~seen] = 1.0

    def solve(rows: np.ndarray) -> np.ndarray:
        As = A[rows][:, seen] / scale[seen]
        th = np.zeros(A.shape[1])
        th[seen] = np.linalg.solve(As.T @ As + RIDGE * np.eye(As.shape[1]), As.T @ b[rows]) / scale[seen]
        return th

    theta = solve(np.ones(A.shape[0], bool))
    # leave-one-out: each pose predicted by the fit to the others
    loo = np.empty_like(r)
    for i in range(q.shape[0]):
        rows = np.ones((q.shape[0], 3), bool)
        rows[i] = False
        th = solve(rows.reshape(-1))
        loo[i] = r[i] + (A[3 * i:3 * i + 3] @ th)
    rms = lambda e: float(np.sqrt(np.mean(np.sum(np.asarray(e).reshape(-1, 3) ** 2, axis=1))))  # noqa: E731
    before, after, after_loo = rms(r), rms(r + (A @ theta).reshape(-1, 3)), rms(loo)
    kept = after_loo < KEEP_FRACTION * before
    kappa = np.zeros(N_JOINTS)
    kappa[loaded] = theta[:loaded.sum()]
    offset = theta[loaded.sum():]
    quality = {"poses": int(q.shape[0]), "residual_rms_mm": before * 1e3, "fit_rms_mm": after * 1e3,
               "leave_one_out_rms_mm": after_loo * 1e3, "kept": bool(kept)}
    if not kept:
        log.warning("static compensation dropped: it predicts unseen calibration poses at %.3f mm rms, not "
                    "clearly better than none (%.3f mm)", after_loo * 1e3, before * 1e3)
        kappa[:] = 0.0
        offset = np.zeros(N_JOINTS)
    else:
        log.info("static compensation: calibration residuals %.3f → %.3f mm rms (leave-one-out %.3f mm)",
                 before * 1e3, after * 1e3, after_loo * 1e3)
    if not (math.isfinite(after) and np.all(np.isfinite(theta))):  # pragma: no cover - defensive
        raise StaticFitError("the static compensation fit is not finite")
    return StaticCompensation(compliance=kappa, offset=offset, quality=quality)
