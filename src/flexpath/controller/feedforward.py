"""The feedforward controller of Eq. 4 as data: its coefficients, its models, its limits, its file.

The equations it evaluates are in :mod:`flexpath.method.feedforward`; its fit is
:func:`flexpath.controller.fit.fit_feedforward`.

Safety (:meth:`FeedforwardController.apply`)
--------------------------------------------
A command trajectory is refused with :class:`ControllerError` if it leaves
the joint position limits, exceeds a joint's maximum speed (the robot is
assumed to stand at ``q_d[0]`` before the first command), or if the
correction ``|q_c − q_d|`` exceeds the correction limit.  The default
correction limit, 5° per joint, is what a lead of ≈30 ms (the lag of a
KRC-class position loop, a little over two cycles) needs at the main axes'
156 °/s, and far more than a sane controller needs at the wrist; a blown-up
``r`` shows up as corrections of tens of degrees and is stopped by it.

File format (:meth:`FeedforwardController.save` / :meth:`~FeedforwardController.load`)
---------------------------------------------------------------------------------------
A small JSON file::

    {"format": "flexpath-controller", "version": 2, "cycle_s": 0.012,
     "n_d": 15, "joints": 6, "r": [[r(1,1) … r(1,6)], …, [r(n_d,1) … r(n_d,6)]],
     "schedule": {"feature": "tcp_lever_arm_squared", "psi_ref_m2": [ψ̄_1 … ψ̄_6],
                  "s": [[s(1,1) … s(1,6)], …], "bounds": [[ψ̃_min …], [ψ̃_max …]] | null},
     "coupling": [[c(1,1) … c(1,6)], …] | null,
     "trained_on": {"robot": …, "path": …, "mode": …, "created": …},
     "model_quality": {…}}

``r`` (and ``s``) are stored row ``i`` = preview step ``i``, column = joint, as
``(n_d, 6)`` arrays.  ``schedule`` is absent (or ``null``) for a plain Eq. 4
controller; version 1 files (no schedule) are still read.

Versions: a controller with the lever-arm schedule (or none) and no
coupling is written as version 2, readable by every flexpath since the
schedule; one with another schedule feature (``"joint_inertia"``; its
``psi_ref_m2`` then holds ``ψ̄`` in the feature's unit) or a ``coupling`` is
written as version 3, which older readers refuse with "written by a newer
flexpath; upgrade flexpath"; one with a static compensation (``"static":
{"feature": "gravity_torque+placements", "compliance_rad_per_nm": [κ_1 … κ_6],
"offset_rad": [o_1 … o_6], "placements_m": {"A2.x": β, …}, "frame": [t, ω],
"quality": {…}}``, :mod:`flexpath.method.static`)
as version 4, so that no older reader drops it silently.  A file of a
lower version with another feature, a coupling or a static block is
refused as edited.  Written atomically
(:func:`flexpath.io.atomic_write_text`).
``elastic`` (version 5: ``"elastic": {"model": "rigid_body_dynamics",
"gear_compliance_rad_per_nm": [κ_1 … κ_6]}``) carries the gear
deflection of the desired motion; version 4 readers refuse it.
``servo`` (version 6: ``"servo": {"model": "cascade_p_pi", "terms": [...],
"friction_speed_rad_s": ε, "cycle_s": T, "coef": [[c_1 … c_6] per joint],
"quality": {…}}``, :meth:`flexpath.method.servo.ServoModel.to_dict`) carries
the identified servo cascade; version 5 readers refuse it.
"""

from __future__ import annotations

import logging

import json
import math
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping

import numpy as np
from numpy.typing import ArrayLike

from flexpath.conventions import CYCLE_S, DEG_TO_RAD, N_JOINTS, RAD_TO_DEG
from flexpath.io import atomic_write_text
from flexpath.robot.limits import JointLimits
from flexpath.robot.params import same_robot_type
from flexpath.method.servo import ServoModel, ServoModelError
from flexpath.method.static import StaticCompensation
from flexpath.method.feedforward import COUPLED_PARTNER, ControllerError, DEFAULT_N_D, ELASTIC_MODEL, SCHEDULE_FEATURE, SCHEDULE_FEATURES, _relative_schedule, controller_target, coupled_regressors, preview_regressors, schedule_values

if TYPE_CHECKING:
    from flexpath.plant import Kinematics
from flexpath.method.static import StaticFitError
from flexpath.method.static import fit_static

logger = logging.getLogger(__name__)


#: ``"format"`` field of a controller file.
FORMAT_NAME: str = "flexpath-controller"

#: ``"version"`` field of the controller files this code writes for a plain or lever-arm
#: scheduled controller without coupling (see the module docstring: version 3 otherwise).
FORMAT_VERSION: int = 2

#: Version of the files with another schedule feature or a main-axis coupling.
FORMAT_VERSION_FEATURES: int = 3

#: Version of the files with a static compensation (:mod:`flexpath.method.static`).
FORMAT_VERSION_STATIC: int = 4

#: Version of the files with the gear deflection of the desired motion (``elastic``).
FORMAT_VERSION_ELASTIC: int = 5

#: Version of the files with an identified servo model (``servo``, :mod:`flexpath.method.servo`).
FORMAT_VERSION_SERVO: int = 6

#: Versions this code reads (1: no lever-arm schedule; 3: other features, coupling; 4: static; 5: elastic;
#: 6: servo model).
READ_VERSIONS: tuple[int, ...] = (1, 2, 3, 4, 5, 6)

#: Default bound on ``|q_c − q_d|`` per joint, rad (5°).
DEFAULT_CORRECTION_LIMIT_RAD: float = 5.0 * DEG_TO_RAD

_JOINT_NAMES = tuple(f"A{j + 1}" for j in range(N_JOINTS))


def _check_joint_signal(a: ArrayLike, name: str) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != N_JOINTS or arr.shape[0] < 1:
        raise ControllerError(f"{name}: shape {arr.shape}, expected (N, {N_JOINTS}) rad, time first")
    bad = ~np.isfinite(arr)
    if np.any(bad):
        k, j = (int(v) for v in np.argwhere(bad)[0])
        raise ControllerError(f"{name}: non-finite value at sample {k}, joint {_JOINT_NAMES[j]}")
    return arr


def _field_needs_version(source: str, field: str, what: str, version: int, needed: int) -> None:
    """Refuse a field that files of ``version`` cannot hold (an edited file), naming the file, field and fix."""
    if version < needed:
        raise ControllerError(f"{source}: field {field!r} is set but version {version} files have no {what}; "
                              f"the file was edited — set version {needed} or restore it")


def _finite_or_none(obj: Any) -> Any:
    """Copy of a JSON-like object with NaN/inf floats replaced by None."""
    if isinstance(obj, Mapping):
        return {str(k): _finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite_or_none(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _finite_or_none(obj.tolist())
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def check_commands(q_desired: np.ndarray, q_command: np.ndarray, *, limits: JointLimits,
                   correction_limit_rad: ArrayLike = DEFAULT_CORRECTION_LIMIT_RAD, cycle_s: float) -> None:
    """Refuse a command trajectory that is unsafe to send.

    Parameters
    ----------
    q_desired, q_command : (N, 6) ndarray
        Desired joint angles and the commands for them, rad.
    limits : JointLimits
        Position and speed limits of the robot.
    correction_limit_rad : float or (6,) array_like
        Bound on ``|q_c − q_d|`` per joint, rad.
    cycle_s : float
        Command cycle, s.

    Raises
    ------
    ControllerError
        A command leaves ``[limits.lower, limits.upper]``, moves faster than
        ``limits.max_speed`` (the robot stands at ``q_desired[0]`` before
        ``k = 0``), or corrects by more than the correction limit; the message
        names the first such sample, its time, the joint and the limit.
    """
    qd, qc = q_desired, _check_joint_signal(q_command, "q_command")
    lower, upper, vmax = (
        np.broadcast_to(np.asarray(a, dtype=float), (N_JOINTS,))
        for a in (limits.lower, limits.upper, limits.max_speed)
    )
    climit = np.broadcast_to(np.asarray(correction_limit_rad, dtype=float), (N_JOINTS,))
    if not np.all(np.isfinite(climit)) or np.any(climit < 0):
        raise ControllerError(f"correction_limit_rad must be finite and >= 0, got {climit}")
    # speed from the rest pose q_d[0] into the first command, then cycle to cycle
    speed = np.abs(np.diff(np.vstack([qd[:1], qc]), axis=0)) / cycle_s
    corr = np.abs(qc - qd)
    checks = (
        ("below", qc < lower),
        ("above", qc > upper),
        ("speed", speed > vmax),
        ("correction", corr > climit),
    )
    bad_any = np.zeros_like(qc, dtype=bool)
    for _, b in checks:
        bad_any |= b
    if not np.any(bad_any):
        return
    k = int(np.flatnonzero(bad_any.any(axis=1))[0])
    n_bad = int(bad_any.any(axis=1).sum())
    for kind, b in checks:
        if np.any(b[k]):
            j = int(np.flatnonzero(b[k])[0])
            break
    where = f"sample {k} (t = {k * cycle_s:.3f} s), joint {_JOINT_NAMES[j]}"
    if kind == "below":
        what = (
            f"command {qc[k, j]:.5f} rad ({qc[k, j] * RAD_TO_DEG:.3f}°) is below the lower "
            f"joint limit {lower[j]:.5f} rad ({lower[j] * RAD_TO_DEG:.2f}°)"
        )
        fix = "move the path away from the joint limit"
    elif kind == "above":
        what = (
            f"command {qc[k, j]:.5f} rad ({qc[k, j] * RAD_TO_DEG:.3f}°) is above the upper "
            f"joint limit {upper[j]:.5f} rad ({upper[j] * RAD_TO_DEG:.2f}°)"
        )
        fix = "move the path away from the joint limit"
    elif kind == "speed":
        what = (
            f"command speed {speed[k, j]:.4f} rad/s ({speed[k, j] * RAD_TO_DEG:.2f}°/s) exceeds "
            f"the maximum joint speed {vmax[j]:.4f} rad/s ({vmax[j] * RAD_TO_DEG:.2f}°/s)"
        )
        fix = "plan the path with a speed reserve for the corrections (e.g. 95 % of max speed)"
    else:
        what = (
            f"correction |q_c − q_d| = {corr[k, j]:.5f} rad ({corr[k, j] * RAD_TO_DEG:.3f}°) "
            f"exceeds the correction limit {climit[j]:.5f} rad ({climit[j] * RAD_TO_DEG:.2f}°)"
        )
        fix = (
            "check the controller (r may be ill-conditioned: refit with a smaller prior_std) "
            "or raise correction_limit_rad for this joint"
        )
    raise ControllerError(
        f"commands refused at {where}: {what}; {n_bad} of {qc.shape[0]} samples violate a "
        f"limit; {fix}"
    )



@dataclass(frozen=True, eq=False)
class FeedforwardController:
    """The feedforward controller of Eq. 4.

    Attributes
    ----------
    cycle_s : float
        Command cycle the controller was trained at, s.
    n_d : int
        Preview length, cycles.
    r : (n_d, 6) ndarray
        ``r(i, j)`` in row ``i−1``, column ``j`` (dimensionless).
    trained_on : dict
        ``robot``, ``path``, ``mode`` (e.g. ``"internal"`` or ``"external"``
        measurements), ``created`` (UTC, ISO 8601) …; JSON-serialisable.
    model_quality : dict
        Figures of the models and fit it came from (e.g.
        :meth:`ModelQuality.to_dict` plus ``fit_rms_rad``).
    s : (n_d, 6) ndarray or None
        Lever-arm schedule of the coefficients (see the module docstring);
        None = plain Eq. 4.
    psi_ref : (6,) ndarray or None
        ``ψ̄``: the squared lever arms the schedule is relative to, m².
    psi_bounds : (2, 6) ndarray or None
        Lower and upper bound of ``ψ̃`` (the training path's range); None =
        not clipped.
    feature : str
        The schedule feature (:data:`SCHEDULE_FEATURES`; used when ``s`` is set).
    coupling : (n_d, 6) ndarray or None
        ``c(i, j)`` of the main-axis coupling (module docstring); None = none.
    static : StaticCompensation or None
        The static compensation ``δ(q_d)`` added to the commands (gear sag
        under gravity and joint zero offsets, fitted to the calibration
        poses: :mod:`flexpath.method.static`); None = none.
    gear_compliance : (6,) ndarray or None
        ``κ_e = K⁻¹`` of the gear deflection of the desired motion, rad/N·m
        (module docstring: Eq. 4 acts on ``q̃_d = q_d + κ_e ∘ τ(q_d)``); None =
        on ``q_d``.
    servo : ServoModel or None
        The identified servo cascade (:mod:`flexpath.method.servo`): Eq. 4 acts
        on its inverse along ``q̃_d`` (:meth:`target`); None = on ``q̃_d``.
    """

    cycle_s: float
    n_d: int
    r: np.ndarray
    trained_on: dict[str, Any] = field(default_factory=dict)
    model_quality: dict[str, Any] = field(default_factory=dict)
    s: np.ndarray | None = None
    psi_ref: np.ndarray | None = None
    psi_bounds: np.ndarray | None = None
    feature: str = SCHEDULE_FEATURE
    coupling: np.ndarray | None = None
    static: StaticCompensation | None = None
    gear_compliance: np.ndarray | None = None
    servo: ServoModel | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.cycle_s, (int, float)) and math.isfinite(self.cycle_s)
                and self.cycle_s > 0):
            raise ControllerError(f"FeedforwardController: cycle_s must be > 0 s, got {self.cycle_s!r}")
        n_d = int(self.n_d)
        if n_d < 1 or n_d != self.n_d:
            raise ControllerError(f"FeedforwardController: n_d must be an integer >= 1, got {self.n_d!r}")
        r = np.array(self.r, dtype=float)
        if r.shape != (n_d, N_JOINTS):
            raise ControllerError(
                f"FeedforwardController: r has shape {r.shape}, expected (n_d, 6) = ({n_d}, {N_JOINTS})"
            )
        if not np.all(np.isfinite(r)):
            raise ControllerError("FeedforwardController: r contains non-finite values")
        r.flags.writeable = False
        object.__setattr__(self, "r", r)
        if (self.s is None) != (self.psi_ref is None):
            raise ControllerError("FeedforwardController: give both s and psi_ref (a schedule) or neither")
        if self.s is not None:
            sch = np.array(self.s, dtype=float)
            pref = np.array(self.psi_ref, dtype=float)
            if sch.shape != (n_d, N_JOINTS) or pref.shape != (N_JOINTS,):
                raise ControllerError(
                    f"FeedforwardController: s has shape {sch.shape} and psi_ref {pref.shape}, "
                    f"expected ({n_d}, {N_JOINTS}) and ({N_JOINTS},)"
                )
            if not (np.all(np.isfinite(sch)) and np.all(np.isfinite(pref)) and np.all(pref >= 0)):
                raise ControllerError("FeedforwardController: s and psi_ref must be finite, psi_ref >= 0")
            sch.flags.writeable = False
            pref.flags.writeable = False
            object.__setattr__(self, "s", sch)
            object.__setattr__(self, "psi_ref", pref)
        if self.psi_bounds is not None:
            bnd = np.array(self.psi_bounds, dtype=float)
            if (self.s is None or bnd.shape != (2, N_JOINTS) or not np.all(np.isfinite(bnd))
                    or np.any(bnd[0] > bnd[1])):
                raise ControllerError(
                    f"FeedforwardController: psi_bounds must be finite (2, {N_JOINTS}) [lower; upper] with "
                    f"lower <= upper, and needs a schedule (s, psi_ref); got shape {bnd.shape}"
                )
            bnd.flags.writeable = False
            object.__setattr__(self, "psi_bounds", bnd)
        if self.feature not in SCHEDULE_FEATURES:
            raise ControllerError(f"FeedforwardController: schedule feature {self.feature!r} unknown; use one of "
                                  f"{', '.join(SCHEDULE_FEATURES)}")
        if self.coupling is not None:
            cpl = np.array(self.coupling, dtype=float)
            if cpl.shape != (n_d, N_JOINTS) or not np.all(np.isfinite(cpl)):
                raise ControllerError(f"FeedforwardController: coupling must be finite ({n_d}, {N_JOINTS}), "
                                      f"got shape {cpl.shape}")
            if np.any(cpl[:, np.asarray(COUPLED_PARTNER) < 0]):
                raise ControllerError("FeedforwardController: coupling is only defined for A2 and A3; the other "
                                      "joints' columns must be 0")
            cpl.flags.writeable = False
            object.__setattr__(self, "coupling", cpl)
        if self.static is not None and not isinstance(self.static, StaticCompensation):
            raise ControllerError("FeedforwardController: static must be a StaticCompensation or None")
        if self.gear_compliance is not None:
            kap = np.array(self.gear_compliance, dtype=float)
            if kap.shape != (N_JOINTS,) or not np.all(np.isfinite(kap)) or np.any(kap < 0):
                raise ControllerError(f"FeedforwardController: gear_compliance must be {N_JOINTS} finite numbers "
                                      f">= 0 rad/N·m, got {self.gear_compliance!r}")
            kap.flags.writeable = False
            object.__setattr__(self, "gear_compliance", kap)
        if self.servo is not None:
            if not isinstance(self.servo, ServoModel):
                raise ControllerError("FeedforwardController: servo must be a ServoModel or None")
            if abs(self.servo.cycle_s - float(self.cycle_s)) > 1e-12:
                raise ControllerError(f"FeedforwardController: the servo model was identified at "
                                      f"{self.servo.cycle_s * 1e3:g} ms, the controller runs at "
                                      f"{self.cycle_s * 1e3:g} ms")
        object.__setattr__(self, "n_d", n_d)
        object.__setattr__(self, "cycle_s", float(self.cycle_s))
        object.__setattr__(self, "trained_on", dict(self.trained_on))
        object.__setattr__(self, "model_quality", dict(self.model_quality))

    # --------------------------------------------------------------- create
    @classmethod
    def standard(cls, *, cycle_s: float = CYCLE_S, n_d: int = DEFAULT_N_D) -> "FeedforwardController":
        """The standard controller: ``r = 0``, so ``q_c = q_d``."""
        return cls(
            cycle_s=cycle_s,
            n_d=n_d,
            r=np.zeros((n_d, N_JOINTS)),
            trained_on={"mode": "standard"},
        )

    @property
    def is_standard(self) -> bool:
        """True if all ``r`` (and ``s``, ``c``) are zero and there is no static compensation."""
        return (not np.any(self.r) and (self.s is None or not np.any(self.s))
                and (self.coupling is None or not np.any(self.coupling)) and self.static is None
                and (self.gear_compliance is None or not np.any(self.gear_compliance)) and self.servo is None)

    @property
    def scheduled(self) -> bool:
        """True if the coefficients follow the lever-arm schedule."""
        return self.s is not None

    @property
    def coupled(self) -> bool:
        """True if A2 and A3 also see each other's preview (main-axis coupling)."""
        return self.coupling is not None

    @property
    def elastic(self) -> bool:
        """True if Eq. 4 acts on the desired motion plus its gear deflection (:meth:`target`)."""
        return self.gear_compliance is not None

    @property
    def structure(self) -> tuple[bool, str | None, bool, bool, bool]:
        """``(scheduled, feature or None, coupled, elastic, servo)``: what must match to continue a fit from it."""
        return (self.scheduled, self.feature if self.scheduled else None, self.coupled, self.elastic,
                self.servo is not None)

    @property
    def theta(self) -> np.ndarray:
        """All coefficients, ``(P, 6)``: ``r``, then ``s`` (if scheduled), then ``c`` (if coupled)."""
        blocks = [self.r] + ([self.s] if self.s is not None else []) + (
            [self.coupling] if self.coupling is not None else [])
        return blocks[0] if len(blocks) == 1 else np.vstack(blocks)

    def with_theta(self, theta: ArrayLike) -> "FeedforwardController":
        """The same controller with other coefficients.

        Parameters
        ----------
        theta : (P, 6) array_like
            Coefficients in the layout of :attr:`theta` (``r`` rows, then ``s``).

        Returns
        -------
        FeedforwardController
        """
        th = np.asarray(theta, dtype=float)
        if th.shape != self.theta.shape:
            raise ControllerError(f"theta has shape {th.shape}, expected {self.theta.shape}")
        n = self.n_d
        new = {"r": th[:n]}
        if self.s is not None:
            new["s"] = th[n:2 * n]
        if self.coupling is not None:
            cpl = th[-n:].copy()
            cpl[:, np.asarray(COUPLED_PARTNER) < 0] = 0.0  # only A2, A3 have a partner
            new["coupling"] = cpl
        return replace(self, **new)

    def schedule(self, q_desired: ArrayLike, *, kinematics: "Kinematics | None" = None) -> np.ndarray | None:
        """The relative lever arms ``ψ̃`` of the schedule along a desired path.

        Parameters
        ----------
        q_desired : (N, 6) array_like
            Desired joint angles, rad.
        kinematics : Kinematics, optional
            Nominal kinematics of the robot type (required when scheduled).

        Returns
        -------
        (N, 6) ndarray or None
            ``ψ̃`` clipped to :attr:`psi_bounds` (dimensionless); None for a
            plain Eq. 4 controller.
        """
        if self.s is None:
            return None
        if kinematics is None:
            what = "TCP lever arms" if self.feature == SCHEDULE_FEATURE else "joint inertias"
            raise ControllerError(
                f"this controller is scheduled on the {what}: pass kinematics= (the nominal "
                "RobotModel of the robot type) to compute them for the path"
            )
        psi = _relative_schedule(schedule_values(kinematics, q_desired, self.feature), self.psi_ref, self.feature)
        if self.psi_bounds is not None:
            psi = np.clip(psi, self.psi_bounds[0], self.psi_bounds[1])
        return psi

    def basis(self, q_desired: ArrayLike, *, kinematics: "Kinematics | None" = None,
              schedule: np.ndarray | None = None, target: np.ndarray | None = None) -> np.ndarray:
        """Regressors of the controller: ``q_c − q_d = Σ_p basis[:, :, p] · theta[p]`` per joint.

        Parameters
        ----------
        q_desired : (N, 6) array_like
            Desired joint angles, rad.
        kinematics : Kinematics, optional
            Nominal kinematics (required when scheduled).
        schedule : (N, 6) ndarray, optional
            ``ψ̃`` along ``q_desired`` when already computed (:meth:`schedule`).
        target : (N, 6) ndarray, optional
            :meth:`target` along ``q_desired`` when already computed.

        Returns
        -------
        (N, 6, P) ndarray
            rad: ``[φ_1 … φ_n_d]`` for Eq. 4, ``[φ_1 … φ_n_d, φ_1 ψ̃ … φ_n_d ψ̃]``
            when scheduled, then the coupling columns ``φ_i,P(j)`` when
            coupled (the layout of :attr:`theta`); the ``φ`` are formed on
            :meth:`target`, so ``q_c − q̃_d`` is what they reproduce.
        """
        qd = np.asarray(q_desired, dtype=float)
        phi = preview_regressors(self._target_or(qd, kinematics, target), self.n_d)
        psi = self.schedule(qd, kinematics=kinematics) if schedule is None or self.s is None else schedule
        blocks = [phi] + ([phi * psi[:, :, None]] if psi is not None else []) + (
            [coupled_regressors(phi)] if self.coupling is not None else [])
        return blocks[0] if len(blocks) == 1 else np.concatenate(blocks, axis=2)

    def target(self, q_desired: ArrayLike, *, kinematics: "Kinematics | None" = None) -> np.ndarray:
        """What Eq. 4 acts on (N, 6) rad: :func:`controller_target` of this controller's models."""
        return controller_target(q_desired, kinematics=kinematics, cycle_s=self.cycle_s,
                                 gear_compliance=self.gear_compliance, servo=self.servo)

    def _target_or(self, qd: np.ndarray, kinematics, target: np.ndarray | None) -> np.ndarray:
        # the target given (computed once by the caller for these models), or computed here
        if target is None:
            return self.target(qd, kinematics=kinematics)
        if np.shape(target) != qd.shape:
            raise ControllerError(f"target has shape {np.shape(target)}, the desired path {qd.shape}")
        return np.asarray(target, dtype=float)

    # ---------------------------------------------------------------- apply
    def _eq4(self, qd: np.ndarray, psi: np.ndarray | None = None) -> np.ndarray:
        # q_c(k) = q_d(k) + Σ_i [r(i) + s(i) ψ̃(k)] (q_d(k+i) − q_d(k)),  O(N·n_d)
        n = qd.shape[0]
        pad = np.concatenate([qd, np.repeat(qd[-1:], self.n_d, axis=0)], axis=0)
        qc = qd.copy()
        partner = np.asarray(COUPLED_PARTNER)
        has = partner >= 0
        for i in range(1, self.n_d + 1):
            coeff = self.r[i - 1] if psi is None else self.r[i - 1] + self.s[i - 1] * psi
            step = pad[i : i + n] - qd
            qc += coeff * step
            if self.coupling is not None:
                # q_c(k, j) += c(i, j) (q_d(k+i, P(j)) − q_d(k, P(j)))
                qc[:, has] += self.coupling[i - 1, has] * step[:, partner[has]]
        return qc

    def for_unit(self, calibration, kinematics: "Kinematics") -> "FeedforwardController":
        """This controller on another unit of its type, with that unit's own static compensation.

        The static compensation is refitted, with the full model (joint terms,
        link lengths, the registration's rigid motion:
        :func:`flexpath.method.static.fit_static`), to the unit's own
        calibration run (static poses measured by the device: ``flexpath
        calibrate`` on that unit); Eq. 4's coefficients stay.  When the fit
        is not kept (it does not predict left-out poses) the controller runs
        without a static compensation — the training unit's zeros are not this
        unit's — and a warning is logged.

        Parameters
        ----------
        calibration : Calibration
            The unit's calibration, with its poses.
        kinematics : RobotModel
            Nominal model of the robot type.

        Raises
        ------
        ControllerError
            The unit is of another robot type, or its calibration has no poses.
        """
        self.check_robot_type(kinematics)
        try:
            st = fit_static(calibration, kinematics, model="full")
        except StaticFitError as exc:
            raise ControllerError(f"unit calibration: {exc}") from None
        if not st.kept:
            logger.warning("the unit's calibration does not give a static compensation (left-out poses %.3f mm "
                           "against %.3f mm without): the controller runs without one",
                           st.quality["leave_one_out_rms_mm"], st.quality["residual_rms_mm"])
        return replace(self, static=st if st.kept else None,
                       trained_on={**self.trained_on, "unit_calibration": dict(st.quality)})

    def static_offsets(self, q_desired: ArrayLike, kinematics: "Kinematics | None") -> np.ndarray:
        """The static part of the commands (N, 6), rad: zeros without a static compensation."""
        qd = np.asarray(q_desired, dtype=float)
        if self.static is None:
            return np.zeros_like(qd)
        try:
            return self.static.offsets(qd, kinematics, self.cycle_s)
        except ValueError as exc:
            raise ControllerError(str(exc)) from None

    def check_robot_type(self, kinematics: "Kinematics | None") -> None:
        """Refuse to run on a robot of another type than the one this controller was trained on.

        ``trained_on["robot_type"]`` is the training robot's
        :attr:`~flexpath.robot.RobotParams.type_id`; files written before it
        was recorded were trained on the built-in ``kr6`` and are taken as such.
        The standard controller runs on any robot.

        Raises
        ------
        ControllerError
            ``kinematics`` (the nominal model of the target robot) is of another type.
        """
        params = getattr(kinematics, "params", None)
        if self.is_standard or params is None or not hasattr(params, "type_id"):
            return
        target = params.type_id
        trained = self.trained_on.get("robot_type")
        if trained is None:
            if target.partition("#")[0] == "kr6" and params.nominal().urdf_path is None:
                return
            trained = "kr6 (a file written before robot types were recorded)"
        if not same_robot_type(trained, target):
            raise ControllerError(
                f"this controller was trained on robot type {trained} (robot "
                f"{self.trained_on.get('robot', '?')!r}) and cannot run on {params.name!r} of type {target}: "
                "train a controller on this robot (flexpath train --robot …)")

    def commands(self, q_desired: ArrayLike, *, kinematics: "Kinematics | None" = None,
                 target: np.ndarray | None = None) -> np.ndarray:
        """The commands of Eq. 4 with the static compensation (N, 6) rad — :meth:`apply` without its checks.

        ``target``: :meth:`target` along ``q_desired`` when already computed.
        """
        qd = _check_joint_signal(q_desired, "q_desired")
        qc = self._eq4(self._target_or(qd, kinematics, target), self.schedule(qd, kinematics=kinematics))
        if self.static is not None:
            qc += self.static_offsets(qd, kinematics)
        return qc

    def apply(
        self,
        q_desired: ArrayLike,
        *,
        limits: JointLimits,
        correction_limit_rad: ArrayLike = DEFAULT_CORRECTION_LIMIT_RAD,
        kinematics: "Kinematics | None" = None,
    ) -> np.ndarray:
        """Commands for a desired path (Eq. 4), refused if they are unsafe.

        Parameters
        ----------
        q_desired : (N, 6) array_like
            Desired joint angles at this controller's cycle, rad.
        limits : JointLimits
            Position and speed limits of the robot that will run the commands.
        correction_limit_rad : float or (6,) array_like
            Bound on ``|q_c − q_d|`` per joint, rad (default 5°).
        kinematics : RobotModel, optional
            Nominal kinematics of the robot type; needed when the controller
            is scheduled (:attr:`scheduled`) to compute the lever arms, and
            when it is :attr:`elastic`, for the torques of the motion.

        Returns
        -------
        (N, 6) ndarray
            Commands ``q_c``, rad.

        Raises
        ------
        ControllerError
            If a command leaves ``[limits.lower, limits.upper]``, moves faster
            than ``limits.max_speed`` (the robot stands at ``q_desired[0]``
            before ``k = 0``), or corrects by more than the correction limit.
            The message names the first such sample, its time, the joint and
            the limit.

        Notes
        -----
        ``O(N·n_d)``, vectorised over samples and joints; a scheduled
        controller adds one TCP Jacobian per sample (``O(N)``, ≈10 µs each),
        an elastic one an RNEA per sample (≈4 µs).
        """
        self.check_robot_type(kinematics)
        qd = _check_joint_signal(q_desired, "q_desired")
        qc = self.commands(qd, kinematics=kinematics)
        check_commands(qd, qc, limits=limits, correction_limit_rad=correction_limit_rad, cycle_s=self.cycle_s)
        return qc

    # ----------------------------------------------------------------- files
    def to_dict(self) -> dict[str, Any]:
        """The JSON document of the file format (see the module docstring)."""
        new = self.coupled or (self.scheduled and self.feature != SCHEDULE_FEATURE)
        doc = {
            "format": FORMAT_NAME,
            "version": (FORMAT_VERSION_SERVO if self.servo is not None
                        else FORMAT_VERSION_ELASTIC if self.elastic
                        else FORMAT_VERSION_STATIC if self.static is not None
                        else FORMAT_VERSION_FEATURES if new else FORMAT_VERSION),
            "cycle_s": self.cycle_s,
            "n_d": self.n_d,
            "joints": N_JOINTS,
            "r": self.r.tolist(),
            "schedule": None if self.s is None else {
                "feature": self.feature,
                "psi_ref_m2": self.psi_ref.tolist(),
                "s": self.s.tolist(),
                "bounds": None if self.psi_bounds is None else self.psi_bounds.tolist(),
            },
        }
        if self.coupled:
            doc["coupling"] = self.coupling.tolist()
        if self.static is not None:
            doc["static"] = _finite_or_none(self.static.to_dict())
        if self.elastic:
            doc["elastic"] = {"model": ELASTIC_MODEL, "gear_compliance_rad_per_nm": self.gear_compliance.tolist()}
        if self.servo is not None:
            doc["servo"] = _finite_or_none(self.servo.to_dict())
        doc["trained_on"] = _finite_or_none(self.trained_on)
        doc["model_quality"] = _finite_or_none(self.model_quality)
        return doc

    @classmethod
    def from_dict(
        cls,
        d: Mapping[str, Any],
        *,
        source: str = "controller",
        expect_cycle_s: float | None = None,
    ) -> "FeedforwardController":
        """Validate a JSON document and build the controller.

        Parameters
        ----------
        d : mapping
            The document (see the module docstring).
        source : str
            Name used in error messages (the file name).
        expect_cycle_s : float, optional
            Refuse a controller trained at another cycle, s.

        Raises
        ------
        ControllerError
            Naming ``source``, the field and the fix.
        """
        if not isinstance(d, Mapping):
            raise ControllerError(f"{source}: top level must be a JSON object, got {type(d).__name__}")
        fmt = d.get("format")
        if fmt != FORMAT_NAME:
            raise ControllerError(
                f"{source}: field 'format' is {fmt!r}, expected {FORMAT_NAME!r}; "
                "this is not a flexpath controller file"
            )
        version = d.get("version")
        if isinstance(version, bool) or version not in READ_VERSIONS:
            hint = (
                "it was written by a newer flexpath; upgrade flexpath"
                if isinstance(version, int) and version > max(READ_VERSIONS)
                else "retrain the controller or convert the file"
            )
            raise ControllerError(
                f"{source}: field 'version' is {version!r}, this flexpath reads versions "
                f"{', '.join(map(str, READ_VERSIONS))}; {hint}"
            )
        for key in ("cycle_s", "n_d", "joints", "r"):
            if key not in d:
                raise ControllerError(f"{source}: field {key!r} missing; expected cycle_s, n_d, joints, r")
        cycle_s = d["cycle_s"]
        if isinstance(cycle_s, bool) or not isinstance(cycle_s, (int, float)) or not (
            math.isfinite(cycle_s) and cycle_s > 0
        ):
            raise ControllerError(f"{source}: field 'cycle_s' is {cycle_s!r}, expected a cycle > 0 in s")
        if expect_cycle_s is not None and abs(cycle_s - expect_cycle_s) > 1e-9:
            raise ControllerError(
                f"{source}: field 'cycle_s' is {cycle_s * 1e3:g} ms but the robot runs at "
                f"{expect_cycle_s * 1e3:g} ms; use a controller trained at {expect_cycle_s * 1e3:g} ms "
                "(a controller's r depend on the cycle)"
            )
        n_d = d["n_d"]
        if isinstance(n_d, bool) or not isinstance(n_d, int) or n_d < 1:
            raise ControllerError(f"{source}: field 'n_d' is {n_d!r}, expected an integer >= 1")
        if d["joints"] != N_JOINTS:
            raise ControllerError(
                f"{source}: field 'joints' is {d['joints']!r}, expected {N_JOINTS}; flexpath "
                f"controls {N_JOINTS}-axis robots"
            )
        try:
            r = np.array(d["r"], dtype=float)
        except (TypeError, ValueError):
            raise ControllerError(
                f"{source}: field 'r' is not a numeric array; expected {n_d} rows of {N_JOINTS} numbers"
            ) from None
        if r.shape != (n_d, N_JOINTS):
            raise ControllerError(
                f"{source}: field 'r' has shape {r.shape}, expected (n_d, joints) = ({n_d}, {N_JOINTS}); "
                "the file is truncated or edited — retrain or restore it"
            )
        if not np.all(np.isfinite(r)):
            i, j = (int(v) for v in np.argwhere(~np.isfinite(r))[0])
            raise ControllerError(
                f"{source}: field 'r' has a non-finite value at row {i} (preview step {i + 1}), "
                f"joint {_JOINT_NAMES[j]}; retrain the controller"
            )
        sched = d.get("schedule")
        if sched is not None:
            _field_needs_version(source, "schedule", "schedule", version, 2)
        s_arr = psi_ref = bounds = None
        feature = SCHEDULE_FEATURE
        if sched is not None:
            known = (SCHEDULE_FEATURE,) if version < 3 else tuple(SCHEDULE_FEATURES)
            if not isinstance(sched, Mapping) or sched.get("feature") not in known:
                raise ControllerError(
                    f"{source}: field 'schedule' must be null or an object with feature "
                    f"{' or '.join(map(repr, known))} (version {version}), psi_ref_m2 and s; retrain the controller"
                )
            feature = sched["feature"]
            try:
                s_arr = np.array(sched["s"], dtype=float)
                psi_ref = np.array(sched["psi_ref_m2"], dtype=float)
            except (KeyError, TypeError, ValueError):
                raise ControllerError(
                    f"{source}: field 'schedule' needs numeric 'psi_ref_m2' ({N_JOINTS} numbers) and "
                    f"'s' ({n_d} rows of {N_JOINTS}); retrain or restore the file"
                ) from None
            if s_arr.shape != (n_d, N_JOINTS) or psi_ref.shape != (N_JOINTS,):
                raise ControllerError(
                    f"{source}: field 'schedule': s has shape {s_arr.shape} and psi_ref_m2 "
                    f"{psi_ref.shape}, expected ({n_d}, {N_JOINTS}) and ({N_JOINTS},); retrain or restore it"
                )
            if not (np.all(np.isfinite(s_arr)) and np.all(np.isfinite(psi_ref)) and np.all(psi_ref >= 0)):
                raise ControllerError(
                    f"{source}: field 'schedule' has non-finite or negative values; retrain the controller"
                )
            if sched.get("bounds") is not None:
                try:
                    bounds = np.array(sched["bounds"], dtype=float)
                except (TypeError, ValueError):
                    bounds = np.full(1, np.nan)
                if bounds.shape != (2, N_JOINTS) or not np.all(np.isfinite(bounds)) or np.any(bounds[0] > bounds[1]):
                    raise ControllerError(
                        f"{source}: field 'schedule.bounds' must be null or [[{N_JOINTS} lower], "
                        f"[{N_JOINTS} upper]] finite numbers with lower <= upper; retrain or restore the file"
                    )
        coupling = d.get("coupling")
        if coupling is not None:
            _field_needs_version(source, "coupling", "coupling", version, FORMAT_VERSION_FEATURES)
            try:
                coupling = np.array(coupling, dtype=float)
            except (TypeError, ValueError):
                coupling = np.full(1, np.nan)
            if coupling.shape != (n_d, N_JOINTS) or not np.all(np.isfinite(coupling)) or np.any(
                    coupling[:, np.asarray(COUPLED_PARTNER) < 0]):
                raise ControllerError(
                    f"{source}: field 'coupling' must be null or {n_d} rows of {N_JOINTS} finite numbers, "
                    "non-zero only for A2 and A3; retrain or restore the file")
        static = d.get("static")
        if static is not None:
            _field_needs_version(source, "static", "static compensation", version, FORMAT_VERSION_STATIC)
            try:
                static = StaticCompensation.from_dict(static, source=source)
            except ValueError as exc:
                raise ControllerError(f"{exc}; retrain or restore the file") from None
        elastic = d.get("elastic")
        kappa = None
        if elastic is not None:
            _field_needs_version(source, "elastic", "gear deflection", version, FORMAT_VERSION_ELASTIC)
            if not isinstance(elastic, Mapping) or elastic.get("model") != ELASTIC_MODEL:
                raise ControllerError(f"{source}: field 'elastic' must be null or an object with model "
                                      f"{ELASTIC_MODEL!r} and gear_compliance_rad_per_nm; retrain the controller")
            try:
                kappa = np.array(elastic["gear_compliance_rad_per_nm"], dtype=float)
            except (KeyError, TypeError, ValueError):
                kappa = np.full(1, np.nan)
            if kappa.shape != (N_JOINTS,) or not np.all(np.isfinite(kappa)) or np.any(kappa < 0):
                raise ControllerError(f"{source}: field 'elastic.gear_compliance_rad_per_nm' must be {N_JOINTS} "
                                      "finite numbers >= 0 (1/gear stiffness, rad/N·m); retrain or restore the file")
        servo = d.get("servo")
        if servo is not None:
            _field_needs_version(source, "servo", "servo model", version, FORMAT_VERSION_SERVO)
            try:
                servo = ServoModel.from_dict(servo)
            except ServoModelError as exc:
                raise ControllerError(f"{source}: field {exc}; retrain or restore the file") from None
            if abs(servo.cycle_s - float(cycle_s)) > 1e-9:
                raise ControllerError(f"{source}: field 'servo.cycle_s' is {servo.cycle_s!r} but the controller's "
                                      f"cycle_s is {cycle_s!r}; retrain or restore the file")
        extras = {}
        for key in ("trained_on", "model_quality"):
            val = d.get(key, {})
            if not isinstance(val, Mapping):
                raise ControllerError(
                    f"{source}: field {key!r} must be a JSON object, got {type(val).__name__}"
                )
            extras[key] = dict(val)
        return cls(cycle_s=float(cycle_s), n_d=n_d, r=r, s=s_arr, psi_ref=psi_ref, psi_bounds=bounds,
                   feature=feature, coupling=coupling, static=static, gear_compliance=kappa, servo=servo, **extras)

    def save(self, path: str | os.PathLike[str], *, overwrite: bool = False) -> Path:
        """Write the controller as JSON, atomically.

        Parameters
        ----------
        path : str or PathLike
            File name (``.json`` by convention); its directory must exist.
        overwrite : bool
            Replace an existing file; without it an existing file is refused
            and left untouched.

        Returns
        -------
        pathlib.Path
            The file written.

        Raises
        ------
        FileExistsError
            ``path`` exists and ``overwrite`` is False.
        """
        text = json.dumps(self.to_dict(), indent=2, allow_nan=False) + "\n"
        out = atomic_write_text(path, text, overwrite=overwrite)
        logger.info("saved controller to %s", out)
        return out

    @classmethod
    def load(
        cls, path: str | os.PathLike[str], *, expect_cycle_s: float | None = None
    ) -> "FeedforwardController":
        """Read a controller file written by :meth:`save`.

        Parameters
        ----------
        path : str or PathLike
            The JSON file.
        expect_cycle_s : float, optional
            Cycle of the robot it will run on, s; a controller trained at
            another cycle is refused.

        Raises
        ------
        ControllerError
            Not JSON, wrong format or version, other cycle, wrong array sizes,
            non-finite values (the message names the file and the field).
        FileNotFoundError
            The file does not exist.
        """
        p = Path(path)
        text = p.read_text(encoding="utf-8")

        def _no_constants(name: str) -> float:
            raise ControllerError(f"{p}: non-finite number {name} in the file; retrain the controller")

        try:
            doc = json.loads(text, parse_constant=_no_constants)
        except json.JSONDecodeError as exc:
            raise ControllerError(
                f"{p}: not valid JSON ({exc.msg} at line {exc.lineno}, column {exc.colno}); "
                "the file is damaged — restore it or retrain"
            ) from None
        return cls.from_dict(doc, source=str(p), expect_cycle_s=expect_cycle_s)
