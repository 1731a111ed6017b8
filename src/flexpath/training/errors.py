"""The error of a run (Eq. 2 / Eq. 6) and the terms Level 2 minimises.

One run's error, with the selection Φ of :class:`~flexpath.training.settings.TrainSettings`::

    internal: e(k) = Φ (x_d(k) − f(q(k)))          Φ = I₃ (position), T_p(k) (motion frame) or I₆ (pose)
    external: e(k) = T_p(k) (x_d(k) − f(q(k)) − Δx(k))   [+ the encoders' along-track row]
    A_k      = Φ(k) J(q(k))                         (the linearisation of Level 2, Eq. 3)

with Δx = x_a − f(q) of Eq. 7 from a measured run (:func:`measured_offset`), carried to other
runs by the compliance model.  :func:`error_terms` adds the weak joint-space term and the
excitation's predicted effect, and says which taps (motor or arm side) each term is seen through.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from flexpath.conventions import M_TO_MM
from flexpath.evaluate.metrics import motion_frame, motion_mask
from flexpath.method.elastic import Compliance, arm_taps, fit_compliance, resonant_arm_taps, smooth_offset
from flexpath.method.optimize import predict_error_change
from flexpath.paths.path import Path
from flexpath.records import Record
from flexpath.training.settings import TrainSettings

log = logging.getLogger(__name__)


def _tcp_jacobians(kinematics, q: np.ndarray) -> np.ndarray:
    """The translational rows of the TCP Jacobians at ``q`` (N, 3, 6)."""
    return kinematics.jacobians(q)[:, :3, :]


def orientation_error(kinematics, q_desired: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Rotation vectors ``log(R_d Rᵀ)`` (N, 3) from the TCP orientation at ``q`` to that at ``q_desired``, rad.

    Expressed in the base frame, like the angular rows of the TCP Jacobian
    (``LOCAL_WORLD_ALIGNED``): to first order ``e_R ≈ J_ω (q_d − q)``.
    """
    _, R_d = kinematics.fk_many(q_desired, rotations=True)
    _, R = kinematics.fk_many(q, rotations=True)
    return Rotation.from_matrix(np.einsum("kij,klj->kil", R_d, R)).as_rotvec()


def cartesian_error(record: Record, kinematics, *, mode: str, frame: str = "position",
                    along_track: bool = True, delta_x: np.ndarray | None = None,
                    T_p: np.ndarray | None = None, pose_length_m: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Error ``e`` (N, p) and ``A = Φ J`` (N, p, 6) of Eq. 2 / Eq. 6 for one run.

    Parameters
    ----------
    record : Record
        The run (uses ``x_desired``, ``x_motor``, ``q_motor``; ``q_desired`` for
        ``frame = "pose"``).
    kinematics : RobotModel
        Nominal kinematics of the robot type (TCP Jacobians).
    mode : {"internal", "external"}
    frame : {"position", "motion", "pose"}
        Internal mode's selection Φ (``pose``: 3 position rows, then 3
        orientation rows scaled by ``pose_length_m``).
    along_track : bool
        External mode: add the encoder along-track error as a third row.
    delta_x : (N, 3) ndarray, optional
        External mode: the deformation offset Δx = x_a − f(q) (Eq. 7); NaN = missing.
    T_p : (N, 2, 3) ndarray, optional
        The motion frame of the desired path (computed if not given).
    pose_length_m : float
        Length that turns orientation errors (rad) into TCP displacements (m).

    Returns
    -------
    e : (N, p) ndarray, m — NaN where the external data is missing.
    A : (N, p, 6) ndarray, m/rad.
    """
    if T_p is None:
        T_p = motion_frame(record.x_desired, record.cycle_s)
    if mode == "internal" and frame == "pose":
        # Φ = I₆: [x_d − x; L log(R_d Rᵀ)] and A = [J_v; L J_ω]
        J = kinematics.jacobians(record.q_motor)
        e_R = orientation_error(kinematics, record.q_desired, record.q_motor)
        e = np.concatenate([record.x_desired - record.x_motor, pose_length_m * e_R], axis=1)
        return e, np.concatenate([J[:, :3], pose_length_m * J[:, 3:]], axis=1)
    Jp = _tcp_jacobians(kinematics, record.q_motor)
    diff = record.x_desired - record.x_motor
    if mode == "internal":
        if frame == "position":
            return diff, Jp
        return np.einsum("kpi,ki->kp", T_p, diff), np.einsum("kpi,kij->kpj", T_p, Jp)
    if delta_x is None:
        raise ValueError("external mode needs the deformation offset delta_x (Eq. 7)")
    e_n = np.einsum("kpi,ki->kp", T_p, diff - delta_x)
    A_n = np.einsum("kpi,kij->kpj", T_p, Jp)
    if not along_track:
        return e_n, A_n
    t_dir = np.cross(T_p[:, 0, :], T_p[:, 1, :])  # (n1, n2, t) right-handed: t = n1 × n2
    e_t = np.einsum("ki,ki->k", t_dir, diff)[:, None]
    A_t = np.einsum("ki,kij->kj", t_dir, Jp)[:, None, :]
    return np.concatenate([e_n, e_t], axis=1), np.concatenate([A_n, A_t], axis=1)


@dataclass(frozen=True)
class ErrorTerms:
    """The error terms of Level 2 for one run (see :func:`error_terms`).

    Attributes
    ----------
    terms : list of (A (N, p, 6), h (n_t, 6), e (N, p))
        Each term with the taps of what it measures (arm side for the rows the
        tracker sees, motor side for the encoder rows); ``e`` already has the
        predicted effect of the run's excitation added back.
    level3_weights : list of float
        Weight of each term in the direct refinement of Level 3.
    weights : (N,) ndarray
        Sample weights (the motion mask; 0 where the error is not finite).
    normal_error : (M,) ndarray
        |error normal to the motion| over the weighted samples, m (the
        reported figure).
    """

    terms: list
    level3_weights: list
    weights: np.ndarray
    normal_error: np.ndarray

    @property
    def rms_mm(self) -> float:
        return float(np.sqrt(np.mean(self.normal_error ** 2))) * M_TO_MM


def error_terms(path: Path, kinematics, record: Record, h: np.ndarray, *, settings: TrainSettings,
                delta_x: np.ndarray | None = None, compliance: Compliance | None = None,
                delta_x_q: np.ndarray | None = None, excitation_in_record: np.ndarray | None = None,
                T_p: np.ndarray | None = None, mask: np.ndarray | None = None,
                static_offsets: np.ndarray | None = None) -> ErrorTerms:
    """The error of a run (Eq. 2 / Eq. 6) as the terms Level 2 minimises.

    Parameters
    ----------
    path : Path
    kinematics : RobotModel
        Nominal kinematics (TCP Jacobians).
    record : Record
        The run.
    h : (n_s, 6) ndarray
        Motor-side impulse responses of the joint model.
    settings : TrainSettings
    delta_x, compliance, delta_x_q
        External mode: Δx of Eq. 7, the compliance model and the encoder angles
        of the run Δx was measured in (Δx is carried to ``record`` when that
        is another run and ``settings.carry_offset``).
    excitation_in_record : (N, 6) ndarray, optional
        Excitation in ``record.q_command``: its predicted effect is added back.
    static_offsets : (N, 6) ndarray, optional
        The static compensation ``δ(q_d)`` of the controller being learned
        (:mod:`flexpath.method.static`): the motors are meant to stand off
        ``q_d`` by it, so the encoder along-track row aims at ``x_d + J_p δ``
        instead of removing it.  The weak joint term keeps aiming at ``q_d``
        (see the comment there).

    Returns
    -------
    ErrorTerms
    """
    s = settings.for_cycle(path.cycle_s)
    cycle = path.cycle_s
    external = s.mode == "external"
    if mask is None:
        mask = motion_mask(path.x, cycle)
    if T_p is None:
        T_p = motion_frame(path.x, cycle)
    if (external and s.carry_offset and compliance is not None and delta_x_q is not None
            and delta_x is not None and not np.array_equal(delta_x_q, record.q_motor)):
        # Δx carried from the measured run to this one: the deformation follows its accelerations
        delta_x = compliance.offset_for(delta_x, (delta_x_q, _tcp_jacobians(kinematics, delta_x_q)),
                                        (record.q_motor, _tcp_jacobians(kinematics, record.q_motor)), cycle)
    e, A = cartesian_error(record, kinematics, mode=s.mode, frame=s.frame,
                           along_track=s.along_track, delta_x=delta_x, T_p=T_p, pose_length_m=s.pose_length_m)
    if static_offsets is not None and external and s.along_track:
        e = _along_track_at_static(e, T_p, kinematics, record, static_offsets)
    terms, eps_taps, w3 = _level2_terms(s, path, kinematics, record, A, e, h, compliance)
    if excitation_in_record is not None:
        terms = [(A_t, h_t, e_t + predict_error_change(A_t, h_e, excitation_in_record))
                 for (A_t, h_t, e_t), h_e in zip(terms, eps_taps)]
    e_c = terms[0][2]
    w = mask.astype(float)
    w[~np.all(np.isfinite(e_c), axis=1)] = 0.0
    # reported error: the TCP position normal to the motion, whatever Φ the optimum uses
    e_norm = e_c[:, :2] if (external or s.frame == "motion") else np.einsum("kpi,ki->kp", T_p, e_c[:, :3])
    return ErrorTerms(terms=terms, level3_weights=w3, weights=w,
                      normal_error=np.linalg.norm(e_norm[w > 0], axis=1))


def _along_track_at_static(e: np.ndarray, T_p: np.ndarray, kinematics, record: Record,
                           static_offsets: np.ndarray) -> np.ndarray:
    """External mode's error with the along-track row aimed at ``x_d + J_p δ`` (a copy)."""
    # e_t = t·(x_d + J_p δ − x_motor): the motor TCP is meant to be off the path by J_p δ
    t_dir = np.cross(T_p[:, 0, :], T_p[:, 1, :])
    e = e.copy()
    e[:, 2] += np.einsum("ki,kij,kj->k", t_dir, _tcp_jacobians(kinematics, record.q_motor), static_offsets)
    return e


def _level2_terms(s: TrainSettings, path: Path, kinematics, record: Record, A: np.ndarray, e: np.ndarray,
                  h: np.ndarray, compliance: Compliance | None) -> tuple[list, list, list]:
    """Level 2's terms ``(A, taps, e)``, the taps the excitation acts through, and Level 3's weights.

    Each term has the taps of what it measures (arm side for the rows the
    tracker sees, motor side for the encoder rows) and its weight in the
    direct refinement of Level 3.
    """
    cycle = path.cycle_s
    if s.mode == "external":
        h_n = arm_response(h, compliance, kinematics, path.q, s, cycle)
        terms = [(A[:, :2], h_n, e[:, :2])]
        # the excitation's effect is removed with the quasi-static arm: the measured Δx is low-passed below
        # the excitation's band, and the resonant arm's modes would add back what Δx never held (with them,
        # an update from an excited run of the standard controller removed hardly any of the true error)
        eps_taps = [h_n if s.arm_model == "quasi_static" or compliance is None else arm_taps(h, compliance.c, cycle)]
        w3 = [1.0]
        if s.along_track:
            terms.append((A[:, 2:], h, e[:, 2:]))
            eps_taps.append(h)
            w3.append(s.direct_along_weight)
    else:
        terms = [(A, h, e)]
        eps_taps = [h]
        w3 = [1.0]
    if s.joint_weight > 0:
        # weak joint-space term: pins the directions the cartesian rows leave free
        mu = np.sqrt(s.joint_weight)
        # (it aims at q_d, not q_d + δ: a regulariser of the directions the path leaves free — aimed at
        # q_d + δ it made the untrained paths worse)
        terms.append((np.broadcast_to(mu * np.eye(6), (path.n, 6, 6)), h, mu * (path.q - record.q_motor)))
        eps_taps.append(h)
        w3.append(s.direct_joint_weight)
    return terms, eps_taps, w3


def arm_response(h: np.ndarray, compliance: Compliance | None, kinematics, q_desired: np.ndarray,
                 s: TrainSettings, cycle: float) -> np.ndarray:
    """Level 2's arm-side taps for the TCP rows (``s.arm_model``), or the motor taps without a compliance.

    ``"resonant"`` needs the robot file's gear stiffness and damping
    (``kinematics.params``) and the nominal joint inertias (``mass_matrix``),
    averaged over every 5th sample of ``q_desired``.
    """
    if compliance is None:
        return h
    if s.arm_model == "quasi_static":
        return arm_taps(h, compliance.c, cycle)
    params = getattr(kinematics, "params", None)
    if params is None or not hasattr(kinematics, "mass_matrix"):
        raise ValueError("arm_model 'resonant' needs the nominal RobotModel of the robot type (its robot file's "
                         "gear stiffness and damping, its joint inertias); use arm_model 'quasi_static'")
    inertia = np.mean([np.diag(kinematics.mass_matrix(q)) for q in np.asarray(q_desired)[::5]], axis=0)
    return resonant_arm_taps(h, inertia, params.arr("joints", "gear_stiffness"), params.arr("joints", "gear_damping"),
                             cycle, ring_s=s.arm_ring_s)


def measured_offset(record: Record, kinematics, path: Path, settings: TrainSettings):
    """Δx of Eq. 7 from a measured run (smoothed), and its compliance model."""
    cycle = path.cycle_s
    dx = smooth_offset(record.x_external - record.x_motor, cycle, cutoff_hz=settings.offset_cutoff_hz)
    comp = None
    if settings.compliance:
        comp = fit_compliance(record.q_motor, dx, _tcp_jacobians(kinematics, record.q_motor), cycle,
                              mask=motion_mask(path.x, cycle), cutoff_hz=settings.offset_cutoff_hz)
        log.info("compliance c = %s s² (explains %.0f %% of Δx)", np.round(comp.c, 7), 100 * comp.explained)
    return dx, comp


def normal_rms_mm(T_p: np.ndarray, mask: np.ndarray, d: np.ndarray) -> float:
    """rms of the part of ``d`` (N, 3) normal to the motion over the masked, finite samples, mm."""
    dn = np.einsum("kpi,ki->kp", T_p, d)
    good = mask & np.all(np.isfinite(dn), axis=1)
    return float(np.sqrt(np.mean(np.sum(dn[good] ** 2, axis=1)))) * M_TO_MM
