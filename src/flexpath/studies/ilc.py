r"""P-type iterative learning control: the textbook baseline flexpath is compared with.

What a user would try first on a repeated path (Arimoto's P-type ILC, in the
form of the survey by Bristow, Tharayil & Alleyne 2006): run the path, take the
measured error of the run, add a multiple of it to the commands, run again.  No
model, no identification, one run per update.

Update law (run ``j``, sample ``k``)::

    q_c,j(k)     = q_d(k) + Δq_j(k),        Δq_0 = 0 (standard controller)
    Δq_{j+1}(k)  = Q[ Δq_j(k) + L · ê_j(k + λ) ]                       (P-type with shift λ)

* ``L`` — the learning gain (scalar or one per joint);
* ``λ`` — the time shift ("lead", cycles): the command of cycle ``k`` is
  reached at ``t_{k+1}`` (one cycle of relative degree), so the textbook law
  uses ``ê(k + 1)``; a larger lead compensates part of the servo lag;
* ``Q`` — optional zero-phase low-pass (Butterworth, forward–backward
  ``filtfilt``, cut-off ``q_filter_hz``), the textbook cure for the slow
  high-frequency divergence of plain P-type ILC; ``Q = 1`` without it;
* ``Δq`` is bounded by ``correction_limit_deg`` per joint and ``q_c`` by the
  joint limits, as the learned controller's corrections are.

The joint-space error ``ê_j`` — what the update "sees" — comes in two kinds:

``measurement="external"`` (default; the information flexpath's external
mode uses, but measured on **every** run, where flexpath measures one or two
runs)::

    e_x(k) = T_pᵀ T_p (x_d − x_ext)  +  t tᵀ (x_d − f(q))       normal part: tracker,
                                                                  along-track: encoders
    ê(k)   = J⁺ (e_x − J e_q) + e_q,      e_q = q_d − q,   J⁺ = Jᵀ (J Jᵀ + δ² I)⁻¹

``T_p`` (2 × 3) spans the plane normal to the desired motion (Eq. 5–6),
``t`` is the direction of motion, ``J`` the (3 × 6) TCP position Jacobian of
the nominal kinematics at the measured ``q``.  The along-track error comes from
the encoders for the same reason as in the paper: a clock skew between robot
and tracker is an along-track error.  ``ê`` is the joint error whose
projection onto the measured directions equals the cartesian error and which
equals the encoder error ``q_d − q`` in the directions the tracker does not see
(``ê = J⁺ e_x + (I − J⁺J) e_q``).  Missing tracker samples take the deformation
``x_ext − f(q)`` interpolated over the gap.

``measurement="encoder"``: ``ê = q_d − q`` (joint-space ILC on the encoders;
it removes the servo lag but cannot see the gear deflection).

Cost: one plant run and O(N) arithmetic per update (plus O(N) Jacobians).

References: S. Arimoto, S. Kawamura, F. Miyazaki, "Bettering operation of
robots by learning", J. Robotic Systems 1(2), 1984; D. A. Bristow, M. Tharayil,
A. G. Alleyne, "A survey of iterative learning control", IEEE Control Systems
Magazine 26(3), 2006.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
from scipy import signal

from flexpath.conventions import DEG_TO_RAD, M_TO_MM, N_JOINTS
from flexpath.evaluate.metrics import motion_frame, motion_mask, path_metrics
from flexpath.paths.path import Path
from flexpath.plant import Plant
from flexpath.records import Record
from flexpath.robot.derive import KR6_CORRECTION_LIMIT_DEG, correction_limits_deg
from flexpath.robot.limits import limit_value, per_joint_limit

log = logging.getLogger(__name__)

__all__ = ["IlcRun", "IlcResult", "IlcSettings", "joint_error", "p_type_ilc", "ilc_update"]

MEASUREMENTS = ("external", "encoder")

#: Damping δ of the pseudo-inverse J⁺ = Jᵀ (J Jᵀ + δ² I)⁻¹, m/rad (negligible away
#: from singularities, where the singular values of the KR6 position Jacobian are 0.1–1 m/rad).
DLS_DAMPING: float = 1e-3

#: Order of the Butterworth Q-filter (applied forward and backward: zero phase, order doubled).
Q_FILTER_ORDER: int = 2


@dataclass(frozen=True)
class IlcSettings:
    """Hyper-parameters of the P-type ILC (the "algorithm" object).

    Attributes
    ----------
    gain : float or (6,) array
        Learning gain ``L`` (dimensionless: rad of command per rad of error).
    lead : int
        Time shift ``λ`` of the error, cycles (1 = the plant's relative degree).
    q_filter_hz : float or None
        Cut-off of the zero-phase Q-filter, Hz; None = no filter (``Q = 1``).
    measurement : {"external", "encoder"}
        Which error the update uses (see the module docstring).
    correction_limit_deg : float or tuple of 6 float
        Bound on |Δq|, deg, one for all joints or one per joint (the robot
        type's own, :func:`flexpath.robot.derive.correction_limits_deg`, when
        :func:`p_type_ilc` is given None; 5° on the KR6).
    """

    gain: float | tuple[float, ...] = 0.5
    lead: int = 1
    q_filter_hz: float | None = None
    measurement: str = "external"
    correction_limit_deg: float | tuple[float, ...] = 5.0

    def __post_init__(self) -> None:
        if self.measurement not in MEASUREMENTS:
            raise ValueError(f"measurement {self.measurement!r} is unknown; use 'external' or 'encoder'")
        g = np.atleast_1d(np.asarray(self.gain, dtype=float))
        if g.shape not in ((1,), (N_JOINTS,)) or not np.all(np.isfinite(g)):
            raise ValueError(f"gain must be a finite scalar or 6 values (one per joint), got {self.gain!r}")
        if int(self.lead) != self.lead or self.lead < 0:
            raise ValueError(f"lead must be a whole number of cycles >= 0, got {self.lead!r}")
        if self.q_filter_hz is not None and not self.q_filter_hz > 0:
            raise ValueError(f"q_filter_hz must be > 0 Hz or None (no filter), got {self.q_filter_hz!r}")
        lim = per_joint_limit(self.correction_limit_deg, "correction_limit_deg")
        if not isinstance(self.correction_limit_deg, (int, float)):
            object.__setattr__(self, "correction_limit_deg", tuple(float(v) for v in lim))

    @property
    def gain_vector(self) -> np.ndarray:
        """``L`` as a (6,) array."""
        return np.broadcast_to(np.asarray(self.gain, dtype=float), (N_JOINTS,)).copy()

    def to_dict(self) -> dict[str, Any]:
        g = self.gain
        return {"gain": list(g) if isinstance(g, tuple) else float(g), "lead": int(self.lead),
                "q_filter_hz": self.q_filter_hz, "measurement": self.measurement,
                "correction_limit_deg": limit_value(self.correction_limit_deg)}


@dataclass(frozen=True)
class IlcRun:
    """One run of the ILC (errors in mm, rms over the motion mask of the path).

    Attributes
    ----------
    run : int
        0 for the first run (standard controller, ``Δq = 0``).
    measured_rms_mm : float
        rms of the error the update used, 2-DOF normal to the motion: tracker
        (``external``) or encoder TCP (``encoder``) against the desired path.
    desired_arm_rms_mm, desired_arm_max_mm : float or None
        Table-1 ``desired − arm`` of the run (the twin's true arm when the
        record carries it, else the tracker); None when neither is there.
    desired_motor_rms_mm : float
        Table-1 ``desired − motor`` of the run.
    correction_rms_deg : float
        rms of ``Δq`` over all joints and samples of this run's commands, deg.
    """

    run: int
    measured_rms_mm: float
    desired_arm_rms_mm: float | None
    desired_arm_max_mm: float | None
    desired_motor_rms_mm: float
    correction_rms_deg: float

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class IlcResult:
    """Outcome of :func:`p_type_ilc`.

    Attributes
    ----------
    settings : IlcSettings
    runs : tuple of IlcRun
        One per plant run, in order.
    commands : tuple of (N, 6) ndarray
        The commands of each run, rad (``commands[0]`` = the desired path).
    q_command : (N, 6) ndarray
        The commands learned from all runs (for the next run), rad.
    tracker_runs, encoder_runs : int
        Plant runs with and without the external device.
    """

    settings: IlcSettings
    runs: tuple[IlcRun, ...]
    commands: tuple[np.ndarray, ...] = field(repr=False)
    q_command: np.ndarray = field(repr=False)
    tracker_runs: int = 0
    encoder_runs: int = 0

    @property
    def history(self) -> np.ndarray:
        """``desired − arm`` rms of each run, mm (NaN where unknown)."""
        return np.array([np.nan if r.desired_arm_rms_mm is None else r.desired_arm_rms_mm for r in self.runs])

    def to_dict(self) -> dict[str, Any]:
        return {"settings": self.settings.to_dict(), "runs": [r.to_dict() for r in self.runs],
                "tracker_runs": self.tracker_runs, "encoder_runs": self.encoder_runs}


# --------------------------------------------------------------------------
# the error the update sees
# --------------------------------------------------------------------------


def _fill_gaps(d: np.ndarray) -> np.ndarray:
    """Linear interpolation of NaN rows of ``d`` (N, 3) over the gaps (held at the ends)."""
    ok = np.all(np.isfinite(d), axis=1)
    if ok.all():
        return d
    if not ok.any():
        raise ValueError("x_external has no valid sample in this run; check the tracker (line of sight, calibration)")
    k = np.arange(d.shape[0])
    return np.stack([np.interp(k, k[ok], d[ok, i]) for i in range(d.shape[1])], axis=1)


def joint_error(record: Record, kinematics, *, measurement: str = "external",
                T_p: np.ndarray | None = None, damping: float = DLS_DAMPING) -> np.ndarray:
    """Joint-space error ``ê`` (N, 6) rad of one run, as the P-type update sees it.

    Parameters
    ----------
    record : Record
        The run; ``external`` needs ``x_external`` (NaN = missing sample).
    kinematics : RobotModel
        Nominal kinematics of the robot type: ``jacobians(Q) -> (N, 6, 6)``
        (rows ``[v; ω]``, only the position rows are used).
    measurement : {"external", "encoder"}
    T_p : (N, 2, 3) ndarray, optional
        Motion frame of the desired path (computed if not given).
    damping : float
        δ of the damped pseudo-inverse, m/rad.

    Returns
    -------
    e_hat : (N, 6) ndarray, rad

    Notes
    -----
    ``external``: ``e_x = T_pᵀT_p (x_d − x_ext) + t tᵀ (x_d − f(q))`` and
    ``ê = J⁺ (e_x − J e_q) + e_q`` with ``e_q = q_d − q``; ``encoder``:
    ``ê = e_q``.  Cost O(N).
    """
    # e_q = q_d − q
    e_q = record.q_desired - record.q_motor
    if measurement == "encoder":
        return e_q
    if measurement != "external":
        raise ValueError(f"measurement {measurement!r} is unknown; use 'external' or 'encoder'")
    if record.x_external is None:
        raise ValueError("measurement='external' needs runs with x_external; run the plant with external=True")
    if T_p is None:
        T_p = motion_frame(record.x_desired, record.cycle_s)
    # normal part from the tracker, along-track part from the encoders
    dx = _fill_gaps(record.x_external - record.x_motor)        # deformation x_ext − f(q)
    diff = record.x_desired - record.x_motor                    # x_d − f(q)
    P_n = np.einsum("kpi,kpj->kij", T_p, T_p)                   # T_pᵀ T_p
    # e_x = T_pᵀT_p (x_d − x_ext) + t tᵀ (x_d − f(q)) = (x_d − f(q)) − T_pᵀT_p Δx
    e_x = diff - np.einsum("kij,kj->ki", P_n, dx)
    J = kinematics.jacobians(record.q_motor)[:, :3, :]
    # ê = J⁺ (e_x − J e_q) + e_q,   J⁺ = Jᵀ (J Jᵀ + δ² I)⁻¹
    r = e_x - np.einsum("kij,kj->ki", J, e_q)
    JJt = np.einsum("kij,klj->kil", J, J) + damping**2 * np.eye(3)
    y = np.linalg.solve(JJt, r[:, :, None])[:, :, 0]
    return np.einsum("kji,kj->ki", J, y) + e_q


def _measured_rms_mm(record: Record, T_p: np.ndarray, mask: np.ndarray, measurement: str) -> float:
    x = record.x_motor if measurement == "encoder" else _fill_gaps(record.x_external - record.x_motor) + record.x_motor
    e = np.einsum("kpi,ki->kp", T_p, record.x_desired - x)[mask]
    return float(np.sqrt(np.mean(np.sum(e**2, axis=1)))) * M_TO_MM


# --------------------------------------------------------------------------
# the update
# --------------------------------------------------------------------------


def ilc_update(delta_q: np.ndarray, e_hat: np.ndarray, *, settings: IlcSettings, cycle_s: float) -> np.ndarray:
    """One P-type update ``Δq ← Q[Δq + L ê(k + λ)]``, bounded by the correction limit.

    Parameters
    ----------
    delta_q : (N, 6) ndarray
        Correction of the run just made, rad.
    e_hat : (N, 6) ndarray
        Its joint-space error (:func:`joint_error`), rad.
    settings : IlcSettings
    cycle_s : float
        Command cycle, s (for the Q-filter's cut-off).

    Returns
    -------
    (N, 6) ndarray
        The correction for the next run, rad.
    """
    n = e_hat.shape[0]
    lam = int(settings.lead)
    # ê(k + λ), the last value held past the end
    shifted = e_hat[np.minimum(np.arange(n) + lam, n - 1)]
    # Δq + L ê(k + λ)
    new = delta_q + settings.gain_vector * shifted
    if settings.q_filter_hz is not None:
        nyquist = 0.5 / cycle_s
        if settings.q_filter_hz >= nyquist:
            raise ValueError(f"q_filter_hz = {settings.q_filter_hz:g} Hz is not below the Nyquist frequency "
                             f"{nyquist:g} Hz of the {cycle_s * 1e3:g} ms cycle; lower it or use None")
        b, a = signal.butter(Q_FILTER_ORDER, settings.q_filter_hz, fs=1.0 / cycle_s)
        # Q[·]: zero-phase (forward–backward) low-pass
        new = signal.filtfilt(b, a, new, axis=0)
    lim = np.asarray(settings.correction_limit_deg, float) * DEG_TO_RAD
    return np.clip(new, -lim, lim)


def p_type_ilc(plant: Plant, path: Path, kinematics, *, gain: float | tuple[float, ...] = 0.5,
               runs: int = 10, lead: int = 1, q_filter_hz: float | None = None,
               measurement: str = "external", correction_limit_deg: float | tuple[float, ...] | None = None,
               on_run: Callable[[IlcRun], None] | None = None) -> IlcResult:
    """Run ``runs`` iterations of P-type ILC on ``plant`` along ``path``.

    Parameters
    ----------
    plant : Plant
        Executes commands (twin, RSI robot, log replay).
    path : Path
        The path to learn (desired TCP and joint angles at the plant's cycle).
    kinematics : RobotModel
        Nominal kinematics of the robot type (TCP Jacobians, joint limits).
    gain, lead, q_filter_hz, measurement, correction_limit_deg
        See :class:`IlcSettings`.
    runs : int
        Plant runs (the first with ``Δq = 0``); each ``external`` run uses the
        tracker.
    on_run : callable, optional
        Called with each :class:`IlcRun`.

    Returns
    -------
    IlcResult
        ``runs[j]`` is run ``j``; ``q_command`` the commands learned from all
        of them.

    Notes
    -----
    There is no randomness in the method itself (no excitation): the only
    scatter is the plant's, seeded there.

    Examples
    --------
    >>> from flexpath.twin.plant import TwinPlant
    >>> from flexpath.paths import load_path
    >>> plant = TwinPlant("kr6", seed=0)                                    # doctest: +SKIP
    >>> path = load_path("reference", plant.nominal_model)                  # doctest: +SKIP
    >>> res = p_type_ilc(plant, path, plant.nominal_model, gain=0.5, runs=8) # doctest: +SKIP
    >>> res.history                                                          # doctest: +SKIP
    """
    if correction_limit_deg is None:
        params = getattr(kinematics, "params", None)
        if params is None:
            correction_limit_deg = KR6_CORRECTION_LIMIT_DEG
        else:
            correction_limit_deg = limit_value(correction_limits_deg(params.nominal()))
    if not isinstance(correction_limit_deg, (int, float)):
        correction_limit_deg = tuple(float(v) for v in correction_limit_deg)
    settings = IlcSettings(gain=gain if np.ndim(gain) == 0 else tuple(float(g) for g in gain), lead=lead,
                           q_filter_hz=q_filter_hz, measurement=measurement,
                           correction_limit_deg=correction_limit_deg)
    if runs < 1:
        raise ValueError(f"runs must be >= 1, got {runs}")
    cycle = path.cycle_s
    limits = kinematics.limits
    T_p = motion_frame(path.x, cycle)
    mask = motion_mask(path.x, cycle)
    external = settings.measurement == "external"
    delta_q = np.zeros_like(path.q)
    history: list[IlcRun] = []
    commands: list[np.ndarray] = []
    for j in range(runs):
        # q_c,j = q_d + Δq_j, within the joint limits
        q_c = np.clip(path.q + delta_q, limits.lower, limits.upper)
        rec = plant.run(path, q_c, external=external)
        commands.append(q_c)
        e_hat = joint_error(rec, kinematics, measurement=settings.measurement, T_p=T_p)
        metrics = path_metrics(rec, mask=mask)
        info = IlcRun(
            run=j,
            measured_rms_mm=_measured_rms_mm(rec, T_p, mask, settings.measurement),
            desired_arm_rms_mm=None if metrics.desired_arm is None else metrics.desired_arm.rms_mm,
            desired_arm_max_mm=None if metrics.desired_arm is None else metrics.desired_arm.max_mm,
            desired_motor_rms_mm=metrics.desired_motor.rms_mm,
            correction_rms_deg=float(np.sqrt(np.mean((q_c - path.q) ** 2))) / DEG_TO_RAD,
        )
        history.append(info)
        if on_run is not None:
            on_run(info)
        log.info("ILC run %d: measured rms %.3f mm", j, info.measured_rms_mm)
        # Δq_{j+1} = Q[Δq_j + L ê_j(k + λ)]  (Δq_j as actually run, after the joint limits)
        delta_q = ilc_update(q_c - path.q, e_hat, settings=settings, cycle_s=cycle)
    q_next = np.clip(path.q + delta_q, limits.lower, limits.upper)
    n_ext = runs if external else 0
    return IlcResult(settings=settings, runs=tuple(history), commands=tuple(commands), q_command=q_next,
                     tracker_runs=n_ext, encoder_runs=runs - n_ext)
