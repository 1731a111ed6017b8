"""Static compensation: the arm's pose-dependent error at rest, from the calibration poses.

Eq. 4 answers to the desired *motion* (differences of ``q_d``); at rest its
command is ``q_d`` itself.  But at rest the arm is not where its encoders
say: each gear carries the gravity torque ``g_j(q)`` and deflects by
``g_j / K_j``, each joint's zero was set (mastering) under another load, and
a unit's link lengths differ from the nominal ones within their tolerance.
The static registration of the measuring device (:mod:`flexpath.method.registration`)
absorbs the best rigid motion over the poses; what is left shows in the
calibration's per-pose residuals::

    r_i = R a_i + p − b_i        (registered device − encoder TCP at pose i, m)

and in every path error — on the KR6 twin 0.087 mm rms on ``reference``,
most of what the learned controller of Eq. 4 leaves there, and all of a
path with exact stops.

Model (the paper's spirit: what the nominal robot type already gives,
coefficients from measurements).  The displacement a static correction must
produce at pose ``q`` is::

    d(q) = Σ_j J_j(q) (κ_j g_j(q) + o_j)          joint terms: static compliance κ, zero offset o
         + Σ_l S_l(q) β_l                          link lengths (RobotModel.placement_sensitivities)
         + t + ω × x(q)                             the rigid motion the registration removed

with ``J_j`` the TCP Jacobian's column, ``g`` the nominal model's gravity
torque and ``S_l`` the TCP displacement per metre of link length ``l`` (the
non-zero components of the joint placements).  The residual it removes is
``r_i = −d(q_i)``, so (:func:`fit_static`)::

    min_θ  Σ_i ‖ r_i + d(q_i; θ) ‖²  +  λ ‖ S θ ‖²           θ = (κ, o, β, t, ω)

``S`` scales each coefficient by the norm of its column (λ = 10⁻³
relative); a joint whose gravity torque over the poses is below 1 % of the
largest joint's keeps ``κ_j = 0``, and so does any coefficient whose column
is below 10⁻³ of the largest of its kind (A6's zero when the TCP is on its
axis).  The fit is kept only if it predicts the poses it did not see clearly
better than no compensation: its leave-one-out rms must be below half the
residual rms (both stored with it; a rule, not a measured need).

Applied (:meth:`StaticCompensation.offsets`) as joint commands::

    δ(q) = κ ⊙ g(q) + o + J_pᵀ (J_p J_pᵀ + μ² I)⁻¹ c(q),    c(q) = Σ_l S_l(q) β_l + t + ω × x(q)

the joint terms directly, the Cartesian ones through the TCP position
Jacobian of all six joints, damped (μ = 0.03 m: near a singularity the gain
stays below 1/(2μ) ≈ 17 rad/m, so 0.1 mm never becomes more than 0.2°),
times ``w(k)``, which rises from 0 to 1 (raised cosine) over the path's
initial standstill, and over at least :data:`RAMP_S` (into the motion when
the standstill is shorter), so that the first command is ``q_d(0)`` — where
the robot stands — and no cycle takes more than a small part of ``δ``.
At the end the commands keep ``δ(q_d(N−1))``: the robot stops with the arm,
not the motors, on the final pose (an RSI session fades the correction
out; a next program that starts from the commanded final pose starts ``δ``
away from it).  ``O(N)``: one gravity torque, one Jacobian and one
forward kinematics per sample.

Two models.  ``model="joints"`` fits the joint terms only: the type's sag
and the mastering offsets, which carry over to other units of the type.
``"full"`` also fits the link lengths and the rigid motion, so it predicts
left-out poses closer, and with the servo model it is training's default
(``TrainSettings.static_model``): it lifts the weak tail of a fleet of other
units of the type, and helps most on robots from a URDF, where the joint
terms alone can fall to the rule above.  Without the servo model it made
Eq. 4 generalise worse.  The link lengths it fits are the
training unit's; another unit's own calibration
(:meth:`~flexpath.controller.feedforward.FeedforwardController.for_unit`,
``--unit-calibration``) puts that unit's full model in their place, from its
own static calibration run (no dynamic run, no training).
"""

from __future__ import annotations

import hashlib
import logging
import math
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
from numpy.typing import ArrayLike

from flexpath.conventions import N_JOINTS

__all__ = ["StaticCompensation", "StaticFitError", "fit_static", "ramp_in", "RAMP_S", "STATIC_FEATURE"]

#: Results of :meth:`StaticCompensation.offsets` kept (least recently used dropped first).
_CACHE_SIZE: int = 4
_CACHE: "OrderedDict[tuple, tuple[Any, np.ndarray]]" = OrderedDict()

log = logging.getLogger(__name__)

#: Name of the static model in the controller file.
STATIC_FEATURE: str = "gravity_torque+placements"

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

#: Fewest calibration poses the fit accepts.
MIN_POSES: int = 8

#: Damping of the position-Jacobian solve of the Cartesian terms, m.
DAMPING_M: float = 0.03


class StaticFitError(ValueError):
    """The calibration poses cannot give a static compensation (too few, no joint angles)."""


def _vector(v: Any, n: int, name: str) -> np.ndarray:
    arr = np.array(v, dtype=float).reshape(-1)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"StaticCompensation: {name} must be {n} finite numbers, got {v!r}")
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, eq=False)
class StaticCompensation:
    """``δ(q)`` of the module docstring.

    Attributes
    ----------
    compliance : (6,) ndarray
        ``κ_j``, rad/(N·m): the static compliance the poses show (gear and
        balancer together).
    offset : (6,) ndarray
        ``o_j``, rad: the joint zero offsets the poses show.
    placements : dict
        ``β_l`` by :meth:`~flexpath.robot.model.RobotModel.placement_labels` name, m.
    frame : (6,) ndarray
        ``(t, ω)``: the rigid motion the registration removed, m and rad.
    quality : dict
        Figures of the fit: poses, residual rms before/after, leave-one-out.
    """

    compliance: np.ndarray
    offset: np.ndarray
    placements: dict[str, float] = field(default_factory=dict)
    frame: np.ndarray = field(default_factory=lambda: np.zeros(6))
    quality: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "compliance", _vector(self.compliance, N_JOINTS, "compliance"))
        object.__setattr__(self, "offset", _vector(self.offset, N_JOINTS, "offset"))
        object.__setattr__(self, "frame", _vector(self.frame, 6, "frame"))
        pl = {str(k): float(v) for k, v in dict(self.placements).items()}
        if not all(math.isfinite(v) for v in pl.values()):
            raise ValueError("StaticCompensation: placements must be finite")
        object.__setattr__(self, "placements", pl)
        object.__setattr__(self, "quality", dict(self.quality))

    @property
    def kept(self) -> bool:
        """False if the fit was dropped (all terms zero)."""
        return bool(self.quality.get("kept", True))

    def offsets(self, q_desired: ArrayLike, kinematics, cycle_s: float) -> np.ndarray:
        """The static part of the commands, ``w(k) δ(q_d(k))`` (N, 6), rad.

        ``kinematics`` must be the robot type's nominal
        :class:`~flexpath.robot.RobotModel` (gravity torques, Jacobians,
        link-length sensitivities).  ``O(N)``, a few Pinocchio passes per
        sample (0.9 s for the 50 000 samples of ``long`` with the full
        model); training and path mode ask for the same path several times,
        so the last few results are kept (:data:`_CACHE_SIZE`, keyed by the
        compensation, the path's angles, the kinematics object and the cycle).
        """
        qd = np.asarray(q_desired, dtype=float)
        if kinematics is None or not hasattr(kinematics, "gravity_torque"):
            raise ValueError("this controller compensates the static error: pass kinematics= (the nominal "
                             "RobotModel of the robot type) to compute the gravity torques for the path")
        if qd.shape[0] == 0:
            return np.zeros((0, N_JOINTS))
        key = self._cache_key(qd, kinematics, cycle_s)
        if key in _CACHE:
            _CACHE.move_to_end(key)
            return _CACHE[key][1].copy()
        out = self._offsets(qd, kinematics, cycle_s)
        _CACHE[key] = (kinematics, out.copy())  # the reference keeps id(kinematics) from being reused
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
        return out

    def _cache_key(self, qd: np.ndarray, kinematics, cycle_s: float) -> tuple:
        h = hashlib.sha256(np.ascontiguousarray(qd).tobytes())
        for v in (self.compliance, self.offset, self.frame):
            h.update(np.ascontiguousarray(v, dtype=float).tobytes())
        h.update(repr(sorted(self.placements.items())).encode())
        return (h.hexdigest(), qd.shape, id(kinematics), float(cycle_s))

    def _offsets(self, qd: np.ndarray, kinematics, cycle_s: float) -> np.ndarray:
        g = np.array([kinematics.gravity_torque(q) for q in qd])
        delta = g * self.compliance + self.offset
        if self.placements or np.any(self.frame):
            c = self._cartesian(qd, kinematics)
            J = kinematics.jacobians(qd)[:, :3, :]  # position rows, all six joints
            JJ = np.einsum("kij,klj->kil", J, J) + DAMPING_M**2 * np.eye(3)
            delta += np.einsum("kji,kj->ki", J, np.linalg.solve(JJ, c[:, :, None])[:, :, 0])
        return ramp_in(qd, cycle_s)[:, None] * delta

    def _cartesian(self, qd: np.ndarray, kinematics) -> np.ndarray:
        """``c(q)`` (N, 3), m: the link lengths' and the frame's displacement."""
        c = np.zeros((qd.shape[0], 3))
        if self.placements:
            labels = kinematics.placement_labels()
            unknown = [k for k in self.placements if k not in labels]
            if unknown:
                raise ValueError(f"the static compensation names link lengths {unknown} that this robot type's "
                                 f"model does not have ({', '.join(labels)}): it belongs to another robot type")
            beta = np.array([self.placements.get(k, 0.0) for k in labels])
            c += np.einsum("kli,l->ki", kinematics.placement_sensitivities(qd), beta)
        t, w = self.frame[:3], self.frame[3:]
        if np.any(self.frame):
            c += t + np.cross(w, kinematics.fk_many(qd))
        return c

    def to_dict(self) -> dict[str, Any]:
        """The ``"static"`` block of the controller file."""
        return {"feature": STATIC_FEATURE, "compliance_rad_per_nm": self.compliance.tolist(),
                "offset_rad": self.offset.tolist(), "placements_m": dict(self.placements),
                "frame": self.frame.tolist(), "quality": self.quality}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], *, source: str = "controller") -> "StaticCompensation":
        """Read the ``"static"`` block; ``ValueError`` naming ``source`` and the field."""
        if not isinstance(d, Mapping):
            raise ValueError(f"{source}: field 'static' must be an object (or null)")
        if d.get("feature") not in (STATIC_FEATURE, "gravity_torque"):
            raise ValueError(f"{source}: field 'static.feature' is {d.get('feature')!r}; this flexpath knows "
                             f"{STATIC_FEATURE!r}")
        if d.get("feature") == "gravity_torque":  # the joint terms alone (the first files of version 4)
            d = {"frame": [0.0] * 6, **d}
        out: dict[str, Any] = {}
        for key, name, n in (("compliance_rad_per_nm", "compliance", N_JOINTS), ("offset_rad", "offset", N_JOINTS),
                             ("frame", "frame", 6)):
            v = d.get(key)
            try:
                arr = np.array(v, dtype=float)
            except (TypeError, ValueError):
                arr = None
            if (arr is None or arr.shape != (n,) or not np.all(np.isfinite(arr))
                    or any(isinstance(x, bool) for x in (v or []))):
                raise ValueError(f"{source}: field 'static.{key}' is {v!r}; write {n} finite numbers")
            out[name] = arr
        pl = d.get("placements_m", {})
        if not isinstance(pl, Mapping) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in pl.values()):
            raise ValueError(f"{source}: field 'static.placements_m' must map link-length names to finite numbers (m)")
        q = d.get("quality", {})
        return cls(placements=dict(pl), quality=q if isinstance(q, Mapping) else {}, **out)


def ramp_in(q_desired: np.ndarray, cycle_s: float) -> np.ndarray:
    """``w(k)``: 0 → 1 (raised cosine) over the initial standstill of ``q_desired``, at least :data:`RAMP_S` (N,)."""
    n = q_desired.shape[0]
    w = np.ones(n)
    if n == 0:
        return w
    moved = np.any(np.abs(q_desired - q_desired[0]) > 1e-9, axis=1)
    k0 = int(np.argmax(moved)) if moved.any() else n
    k0 = min(n, max(k0, 2, int(round(RAMP_S / cycle_s))))
    k = np.arange(k0)
    w[:k0] = 0.5 - 0.5 * np.cos(np.pi * k / k0)
    return w


#: The models :func:`fit_static` fits: the joint terms only, or all of them.
MODELS: tuple[str, ...] = ("joints", "full")


def fit_static(calibration, kinematics, *, model: str = "joints") -> StaticCompensation:
    """Fit ``κ, o`` (``model="joints"``) or ``κ, o, β, t, ω`` (``"full"``) to a calibration's static residuals.

    Parameters
    ----------
    calibration : Calibration
        With :attr:`~flexpath.method.calibration.Calibration.pose_residuals_m` and
        :attr:`~flexpath.method.calibration.Calibration.poses_q_rad` (made by
        :func:`flexpath.method.registration.calibrate_static` from a joint log).
    kinematics : RobotModel
        Nominal model of the robot type.
    model : {"joints", "full"}
        ``"joints"`` (training's default): the type's gear sag and the zero
        offsets — what carries over to other units of the type.  ``"full"``
        (:meth:`~flexpath.controller.feedforward.FeedforwardController.for_unit`):
        also the unit's link lengths and the rigid motion its registration
        removed — exact for the unit it was calibrated on, specific to it.

    Returns
    -------
    StaticCompensation
        ``quality["kept"]`` is False (and every term zero) when the fit
        predicts the poses it did not see no better than
        :data:`KEEP_FRACTION` of no compensation.

    Raises
    ------
    StaticFitError
        Without joint angles of the poses, or with fewer than :data:`MIN_POSES`.
    """
    if model not in MODELS:
        raise ValueError(f"fit_static: model {model!r} unknown; use one of {', '.join(MODELS)}")
    r = np.asarray(calibration.pose_residuals_m, float).reshape(-1, 3)
    q = np.asarray(calibration.poses_q_rad, float).reshape(-1, N_JOINTS)
    if q.shape[0] == 0 or q.shape[0] != r.shape[0]:
        raise StaticFitError("the calibration has no joint angles of its poses (a file written before flexpath "
                             "kept them): calibrate again (flexpath calibrate) to fit the static compensation")
    if q.shape[0] < MIN_POSES:
        raise StaticFitError(f"the calibration has {q.shape[0]} poses; the static compensation needs at least "
                             f"{MIN_POSES} (the built-in calibration path holds 14)")
    n_p = q.shape[0]
    J = kinematics.jacobians(q)[:, :3, :]  # (P, 3, 6)
    g = np.array([kinematics.gravity_torque(qq) for qq in q])  # (P, 6), N·m
    g_rms = np.sqrt(np.mean(g**2, axis=0))
    loaded = g_rms >= MIN_TORQUE_FRACTION * g_rms.max()
    groups = [
        [J[:, :, j] * g[:, j, None] for j in range(N_JOINTS) if loaded[j]],  # κ
        [J[:, :, j] for j in range(N_JOINTS)],  # o
    ]
    labels: list[str] = []
    if model == "full":
        labels = kinematics.placement_labels()
        S = kinematics.placement_sensitivities(q)  # (P, L, 3)
        x = kinematics.fk_many(q)
        eye = np.eye(3)
        groups += [[S[:, l_, :] for l_ in range(len(labels))],  # β
                   [np.broadcast_to(eye[k], (n_p, 3)) for k in range(3)] + [np.cross(eye[k], x) for k in range(3)]]
    sizes = [len(gr) for gr in groups]
    A = np.stack([c.reshape(-1) for gr in groups for c in gr], axis=1)  # (3P, n)
    b = -r.reshape(-1)
    scale = np.linalg.norm(A, axis=0)
    # a coefficient the poses cannot see (e.g. A6's zero with the TCP on its axis) stays 0
    seen = np.ones(A.shape[1], bool)
    start = 0
    for size in sizes:
        grp = slice(start, start + size)
        if size:
            seen[grp] = scale[grp] > MIN_COLUMN_FRACTION * scale[grp].max()
        start += size
    scale[~seen] = 1.0

    def solve(rows: np.ndarray) -> np.ndarray:
        As = A[rows][:, seen] / scale[seen]
        th = np.zeros(A.shape[1])
        th[seen] = np.linalg.solve(As.T @ As + RIDGE * np.eye(As.shape[1]), As.T @ b[rows]) / scale[seen]
        return th

    theta = solve(np.ones(A.shape[0], bool))
    # leave-one-out: each pose predicted by the fit to the others
    loo = np.empty_like(r)
    for i in range(n_p):
        rows = np.ones((n_p, 3), bool)
        rows[i] = False
        loo[i] = r[i] + (A[3 * i:3 * i + 3] @ solve(rows.reshape(-1)))

    def rms(e: np.ndarray) -> float:
        return float(np.sqrt(np.mean(np.sum(np.asarray(e).reshape(-1, 3) ** 2, axis=1))))

    before, after, after_loo = rms(r), rms(r + (A @ theta).reshape(-1, 3)), rms(loo)
    if not (math.isfinite(after) and np.all(np.isfinite(theta))):  # pragma: no cover - defensive
        raise StaticFitError("the static compensation fit is not finite")
    kept = after_loo < KEEP_FRACTION * before
    quality = {"model": model, "poses": int(n_p), "residual_rms_mm": before * 1e3, "fit_rms_mm": after * 1e3,
               "leave_one_out_rms_mm": after_loo * 1e3, "kept": bool(kept)}
    if not kept:
        log.warning("static compensation dropped: it predicts unseen calibration poses at %.3f mm rms, not "
                    "clearly better than none (%.3f mm)", after_loo * 1e3, before * 1e3)
        return StaticCompensation(compliance=np.zeros(N_JOINTS), offset=np.zeros(N_JOINTS), quality=quality)
    log.info("static compensation: calibration residuals %.3f → %.3f mm rms (leave-one-out %.3f mm)",
             before * 1e3, after * 1e3, after_loo * 1e3)
    th = np.split(theta, np.cumsum(sizes)[:-1])
    kappa = np.zeros(N_JOINTS)
    kappa[loaded] = th[0]
    if model == "joints":
        return StaticCompensation(compliance=kappa, offset=th[1], quality=quality)
    return StaticCompensation(compliance=kappa, offset=th[1], placements=dict(zip(labels, th[2].tolist())),
                              frame=th[3], quality=quality)
