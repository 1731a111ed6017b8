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

The file (:meth:`FeedforwardController.save` / :meth:`~FeedforwardController.load`)
-------------------------------------------------------------------------------
A small versioned JSON file, written atomically; its format, its versions 1–6 and
how an older reader refuses a newer file are in :mod:`flexpath.controller.fileformat`.
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping

import numpy as np
from numpy.typing import ArrayLike

from flexpath.controller.fileformat import read_document, read_fields, to_document, write_document
from flexpath.conventions import CYCLE_S, DEG_TO_RAD, N_JOINTS, RAD_TO_DEG
from flexpath.method.feedforward import (
    COUPLED_PARTNER,
    DEFAULT_N_D,
    SCHEDULE_FEATURE,
    SCHEDULE_FEATURES,
    ControllerError,
    _relative_schedule,
    controller_target,
    coupled_regressors,
    preview_regressors,
    schedule_values,
)
from flexpath.method.servo import ServoModel
from flexpath.method.static import StaticCompensation, StaticFitError, fit_static
from flexpath.robot.limits import JointLimits
from flexpath.robot.params import same_robot_type

if TYPE_CHECKING:
    from flexpath.plant import Kinematics

logger = logging.getLogger(__name__)


#: Default bound on ``|q_c − q_d|`` per joint, rad (5°).
DEFAULT_CORRECTION_LIMIT_RAD: float = 5.0 * DEG_TO_RAD

_JOINT_NAMES = tuple(f"A{j + 1}" for j in range(N_JOINTS))


def _check_joint_signal(a: ArrayLike, name: str) -> np.ndarray:
    """``a`` as an ``(N, 6)`` finite float array, N >= 1; the error names ``name``, the sample and joint."""
    arr = np.asarray(a, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != N_JOINTS or arr.shape[0] < 1:
        raise ControllerError(f"{name}: shape {arr.shape}, expected (N, {N_JOINTS}) rad, time first")
    bad = ~np.isfinite(arr)
    if np.any(bad):
        k, j = (int(v) for v in np.argwhere(bad)[0])
        raise ControllerError(f"{name}: non-finite value at sample {k}, joint {_JOINT_NAMES[j]}")
    return arr


def _refusal(kind: str, value: float, limit: float) -> tuple[str, str]:
    """What a command of the ``kind`` of violation did and how to fix it: ``(what, fix)``."""
    if kind == "below":
        what = (
            f"command {value:.5f} rad ({value * RAD_TO_DEG:.3f}°) is below the lower "
            f"joint limit {limit:.5f} rad ({limit * RAD_TO_DEG:.2f}°)"
        )
        fix = "move the path away from the joint limit"
    elif kind == "above":
        what = (
            f"command {value:.5f} rad ({value * RAD_TO_DEG:.3f}°) is above the upper "
            f"joint limit {limit:.5f} rad ({limit * RAD_TO_DEG:.2f}°)"
        )
        fix = "move the path away from the joint limit"
    elif kind == "speed":
        what = (
            f"command speed {value:.4f} rad/s ({value * RAD_TO_DEG:.2f}°/s) exceeds "
            f"the maximum joint speed {limit:.4f} rad/s ({limit * RAD_TO_DEG:.2f}°/s)"
        )
        fix = "plan the path with a speed reserve for the corrections (e.g. 95 % of max speed)"
    else:
        what = (
            f"correction |q_c − q_d| = {value:.5f} rad ({value * RAD_TO_DEG:.3f}°) "
            f"exceeds the correction limit {limit:.5f} rad ({limit * RAD_TO_DEG:.2f}°)"
        )
        fix = (
            "check the controller (r may be ill-conditioned: refit with a smaller prior_std) "
            "or raise correction_limit_rad for this joint"
        )
    return what, fix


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
    # (kind, violated, value, limit)
    checks = (
        ("below", qc < lower, qc, lower),
        ("above", qc > upper, qc, upper),
        ("speed", speed > vmax, speed, vmax),
        ("correction", corr > climit, corr, climit),
    )
    bad_any = np.zeros_like(qc, dtype=bool)
    for _, b, _, _ in checks:
        bad_any |= b
    if not np.any(bad_any):
        return
    k = int(np.flatnonzero(bad_any.any(axis=1))[0])
    n_bad = int(bad_any.any(axis=1).sum())
    for kind, b, value, limit in checks:
        if np.any(b[k]):
            j = int(np.flatnonzero(b[k])[0])
            break
    where = f"sample {k} (t = {k * cycle_s:.3f} s), joint {_JOINT_NAMES[j]}"
    what, fix = _refusal(kind, value[k, j], limit[j])
    raise ControllerError(
        f"commands refused at {where}: {what}; {n_bad} of {qc.shape[0]} samples violate a "
        f"limit; {fix}"
    )


def _read_only(a: np.ndarray) -> np.ndarray:
    """``a``, made read-only (the controller's arrays are frozen like the dataclass)."""
    a.flags.writeable = False
    return a


def _checked_r(r: ArrayLike, n_d: int) -> np.ndarray:
    """``r`` as a read-only ``(n_d, 6)`` finite float array."""
    r = np.array(r, dtype=float)
    if r.shape != (n_d, N_JOINTS):
        raise ControllerError(
            f"FeedforwardController: r has shape {r.shape}, expected (n_d, 6) = ({n_d}, {N_JOINTS})"
        )
    if not np.all(np.isfinite(r)):
        raise ControllerError("FeedforwardController: r contains non-finite values")
    return _read_only(r)


def _checked_schedule(s: ArrayLike, psi_ref: ArrayLike, n_d: int) -> tuple[np.ndarray, np.ndarray]:
    """``s`` ``(n_d, 6)`` and ``ψ̄`` ``(6,)``, finite with ``ψ̄ >= 0``, read-only."""
    sch = np.array(s, dtype=float)
    pref = np.array(psi_ref, dtype=float)
    if sch.shape != (n_d, N_JOINTS) or pref.shape != (N_JOINTS,):
        raise ControllerError(
            f"FeedforwardController: s has shape {sch.shape} and psi_ref {pref.shape}, "
            f"expected ({n_d}, {N_JOINTS}) and ({N_JOINTS},)"
        )
    if not (np.all(np.isfinite(sch)) and np.all(np.isfinite(pref)) and np.all(pref >= 0)):
        raise ControllerError("FeedforwardController: s and psi_ref must be finite, psi_ref >= 0")
    return _read_only(sch), _read_only(pref)


def _checked_psi_bounds(psi_bounds: ArrayLike, scheduled: bool) -> np.ndarray:
    """The bounds of ``ψ̃``, ``(2, 6)`` ``[lower; upper]`` finite with lower <= upper, read-only."""
    bnd = np.array(psi_bounds, dtype=float)
    if (not scheduled or bnd.shape != (2, N_JOINTS) or not np.all(np.isfinite(bnd))
            or np.any(bnd[0] > bnd[1])):
        raise ControllerError(
            f"FeedforwardController: psi_bounds must be finite (2, {N_JOINTS}) [lower; upper] with "
            f"lower <= upper, and needs a schedule (s, psi_ref); got shape {bnd.shape}"
        )
    return _read_only(bnd)


def _checked_coupling(coupling: ArrayLike, n_d: int) -> np.ndarray:
    """``c`` ``(n_d, 6)``, finite and zero outside A2 and A3, read-only."""
    cpl = np.array(coupling, dtype=float)
    if cpl.shape != (n_d, N_JOINTS) or not np.all(np.isfinite(cpl)):
        raise ControllerError(f"FeedforwardController: coupling must be finite ({n_d}, {N_JOINTS}), "
                              f"got shape {cpl.shape}")
    if np.any(cpl[:, np.asarray(COUPLED_PARTNER) < 0]):
        raise ControllerError("FeedforwardController: coupling is only defined for A2 and A3; the other "
                              "joints' columns must be 0")
    return _read_only(cpl)


def _checked_gear_compliance(gear_compliance: ArrayLike) -> np.ndarray:
    """``κ_e`` ``(6,)``, finite and >= 0 rad/N·m, read-only."""
    kap = np.array(gear_compliance, dtype=float)
    if kap.shape != (N_JOINTS,) or not np.all(np.isfinite(kap)) or np.any(kap < 0):
        raise ControllerError(f"FeedforwardController: gear_compliance must be {N_JOINTS} finite numbers "
                              f">= 0 rad/N·m, got {gear_compliance!r}")
    return _read_only(kap)


def _check_servo(servo: Any, cycle_s: float) -> None:
    """Refuse a servo model that is not a :class:`ServoModel` identified at the controller's cycle."""
    if not isinstance(servo, ServoModel):
        raise ControllerError("FeedforwardController: servo must be a ServoModel or None")
    if abs(servo.cycle_s - float(cycle_s)) > 1e-12:
        raise ControllerError(f"FeedforwardController: the servo model was identified at "
                              f"{servo.cycle_s * 1e3:g} ms, the controller runs at "
                              f"{cycle_s * 1e3:g} ms")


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
        :meth:`ModelQuality.to_dict <flexpath.method.joint_model.ModelQuality.to_dict>` plus ``fit_rms_rad``).
    s : (n_d, 6) ndarray or None
        Lever-arm schedule of the coefficients (:mod:`flexpath.method.feedforward`);
        None = plain Eq. 4.
    psi_ref : (6,) ndarray or None
        ``ψ̄``: the squared lever arms the schedule is relative to, m².
    psi_bounds : (2, 6) ndarray or None
        Lower and upper bound of ``ψ̃`` (the training path's range); None =
        not clipped.
    feature : str
        The schedule feature (:data:`SCHEDULE_FEATURES`; used when ``s`` is set).
    coupling : (n_d, 6) ndarray or None
        ``c(i, j)`` of the main-axis coupling (:mod:`flexpath.method.feedforward`);
        None = none.
    static : StaticCompensation or None
        The static compensation ``δ(q_d)`` added to the commands (gear sag
        under gravity and joint zero offsets, fitted to the calibration
        poses: :mod:`flexpath.method.static`); None = none.
    gear_compliance : (6,) ndarray or None
        ``κ_e = K⁻¹`` of the gear deflection of the desired motion, rad/N·m
        (:mod:`flexpath.method.feedforward`: Eq. 4 acts on ``q̃_d = q_d + κ_e ∘ τ(q_d)``); None =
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
        object.__setattr__(self, "r", _checked_r(self.r, n_d))
        if (self.s is None) != (self.psi_ref is None):
            raise ControllerError("FeedforwardController: give both s and psi_ref (a schedule) or neither")
        if self.s is not None:
            sch, pref = _checked_schedule(self.s, self.psi_ref, n_d)
            object.__setattr__(self, "s", sch)
            object.__setattr__(self, "psi_ref", pref)
        if self.psi_bounds is not None:
            object.__setattr__(self, "psi_bounds", _checked_psi_bounds(self.psi_bounds, self.s is not None))
        if self.feature not in SCHEDULE_FEATURES:
            raise ControllerError(f"FeedforwardController: schedule feature {self.feature!r} unknown; use one of "
                                  f"{', '.join(SCHEDULE_FEATURES)}")
        if self.coupling is not None:
            object.__setattr__(self, "coupling", _checked_coupling(self.coupling, n_d))
        if self.static is not None and not isinstance(self.static, StaticCompensation):
            raise ControllerError("FeedforwardController: static must be a StaticCompensation or None")
        if self.gear_compliance is not None:
            object.__setattr__(self, "gear_compliance", _checked_gear_compliance(self.gear_compliance))
        if self.servo is not None:
            _check_servo(self.servo, self.cycle_s)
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
        """The JSON document of the file format (:func:`flexpath.controller.fileformat.to_document`)."""
        return to_document(self)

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
            The document (:mod:`flexpath.controller.fileformat`).
        source : str
            Name used in error messages (the file name).
        expect_cycle_s : float, optional
            Refuse a controller trained at another cycle, s.

        Raises
        ------
        ControllerError
            Naming ``source``, the field and the fix.
        """
        return cls(**read_fields(d, source=source, expect_cycle_s=expect_cycle_s))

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
        out = write_document(self.to_dict(), path, overwrite=overwrite)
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
        return cls.from_dict(read_document(path), source=str(Path(path)), expect_cycle_s=expect_cycle_s)
