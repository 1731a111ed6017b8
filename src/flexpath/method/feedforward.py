"""Level 3: the feedforward controller (Lange & Hirzinger 1999, §2.3, Eq. 4).

The controller cannot see future control errors, only the future desired
path.  Per joint ``j`` it adds a linear combination of the next ``n_d``
changes of the desired angles::

    q_c(k, j) = q_d(k, j) + Σ_{i=1}^{n_d} r(i, j) · (q_d(k+i, j) − q_d(k, j))      (Eq. 4)

``n_d = 15`` (180 ms of preview at 12 ms).  Beyond the end of the path
``q_d`` holds its last sample, so the commands settle on the final pose.
``r = 0`` is the standard controller ``q_c = q_d``.

Lever-arm schedule (beyond the paper)
-------------------------------------
The lag of a joint's servo loop and the deflection of its gear both grow with
the inertia the joint moves, and the KRC's loop gains are fixed.  That inertia
changes along the path with the arm's reach, which Eq. 4 with constant ``r``
cannot follow.  A *scheduled* controller lets the coefficients change with the
squared lever arm of the TCP about each joint axis, a purely kinematic
quantity::

    ψ_j(k) = ‖∂x/∂q_j (q_d(k))‖²                       (m², from the nominal TCP Jacobian)
    ψ̃_j(k) = (ψ_j(k) − ψ̄_j) / max(ψ̄_j, ψ_floor)        (relative change; ψ̄ = training mean)
    ψ̃_j(k) ← clip(ψ̃_j(k), ψ̃_j,min, ψ̃_j,max)          (the range of the training path)
    q_c(k, j) = q_d(k, j) + Σ_{i=1}^{n_d} [r(i, j) + s(i, j) ψ̃_j(k)] · (q_d(k+i, j) − q_d(k, j))

``s = 0`` is Eq. 4.  ``ψ̄`` (``psi_ref``) and the range (``psi_bounds``) are
stored with the controller, so the same ``ψ̃`` is computed on any other path,
and the schedule is never extrapolated beyond the reach the training path
covered (on ``circles``, A3's lever arm spans 8× the range of ``reference``);
applying a scheduled controller needs the robot type's nominal kinematics
(``kinematics=``).  The basis of the
fit is ``[φ_i, φ_i ψ̃]`` per joint (:meth:`FeedforwardController.basis <flexpath.controller.feedforward.FeedforwardController.basis>`).

Other schedule features (``feature``, :data:`SCHEDULE_FEATURES`), in the
same relative form, from the nominal robot type's dynamics (Pinocchio)::

    ψ_j(k) = M_jj(q_d(k))                                ("joint_inertia", kg·m²)

the joint's own inertia, the load its servo loop and its gear carry (the
gear deflection under an acceleration is ``M_jj q̈ / K_j``).  The gravity
stiffness ``∂g_j/∂q_j`` would enter as ``M_jj / (K_j + ∂g_j/∂q_j)``, but on a
KR6-class arm it is below 0.3 % of ``K_j`` (≈450 N·m/rad at A2 against
2.4·10⁵), so it leaves that ratio ∝ ``M_jj`` and is not a feature of its own.

Main-axis coupling (beyond the paper)
-------------------------------------
Eq. 4 is decoupled: joint ``j``'s command sees only its own preview.  The
inertia coupling ``M_23`` makes A2's gear feel A3's acceleration and back, so
the coupled controller adds the partner's preview for A2 and A3::

    q_c(k, j) += Σ_{i=1}^{n_d} c(i, j) · (q_d(k+i, P(j)) − q_d(k, P(j))),   P(A2) = A3, P(A3) = A2

(``c(i, j) = 0`` for the other joints).  The ``c`` start at 0 and the ridges of
the fit (:func:`~flexpath.controller.fit.fit_feedforward`) and of the direct refinement
(:mod:`flexpath.method.direct`) keep them there in the directions the
training path does not excite.  The basis gains the columns
``φ_i,P(j)`` (zero for joints without a partner).

Gear deflection of the desired motion (beyond the paper)
--------------------------------------------------------
To move the arm along ``q_d`` the gears must carry the torques of that motion,
and a gear of stiffness ``K_j`` deflects under them: the *motors* must run
ahead of the arm by ``K⁻¹ τ``.  The nominal robot type gives ``τ`` along any
desired path (Pinocchio's RNEA, gravity left to the static compensation) and
the robot file gives ``K``, so the controller forms the motor angles that put
the rigid arm on ``q_d``::

    τ(k)   = M(q_d) q̈_d + C(q_d, q̇_d) q̇_d          (q̇_d, q̈_d: central differences at the cycle)
    q̃_d(k) = q_d(k) + K⁻¹ τ(k)                     (``target``, κ_e = K⁻¹ = ``gear_compliance``)

and Eq. 4 (with its schedule and coupling) acts on ``q̃_d`` instead of ``q_d``:
``q_c(k) = q̃_d(k) + Σ_i r(i) (q̃_d(k+i) − q̃_d(k))``.  ``κ_e = 0`` is Eq. 4.
This is the exact inverse of the arm on its gears (damping aside: ``D/K`` is
about 1 ms), coupled through ``M(q)`` and changing with the configuration,
which a coefficient fitted on one path cannot be: the ``r`` are left with
the servo loops' lag.  It takes over what the lever-arm schedule followed
(the deflection), and the untrained paths generalise better with it.  ``K`` is the nominal type's — an identified ``c_j/M̄_j``
put A3 at twice its stiffness and the wrist at nonsense.  The basis is
built on ``q̃_d``, so the fit and the direct refinement are unchanged; applying it needs the nominal robot model
(``kinematics=``, for ``M``, ``C``).

Servo model (beyond the paper)
------------------------------
``q̃_d`` is the motor motion that puts the arm on the path; the robot's own
servo loops must still be made to follow it, and what they need changes
with the path as well: the torque the motor delivers to move the arm
(``M(q) q̈``, coupled, changing with the configuration) passes through the
velocity loop's integral action, and friction turns at every reversal.
A controller with a ``servo`` model (:mod:`flexpath.method.servo`, the
cascade identified from the first excited run) lets Eq. 4 act on the
model's inverse along ``q̃_d``::

    u(k) = S⁻¹(q̃_d)(k)      (the commands under which the model's motors follow q̃_d)
    q_c(k) = u(k) + Σ_i r(i) (u(k+i) − u(k))

so ``r = 0`` is the model alone and the fitted ``r`` (model prior 0 on the
joints the model holds) are what it leaves (:func:`controller_target`).
Because the model answers each new path with that path's own configuration,
a controller trained on one path generalises further to untrained ones.

Model inverse for joints the training path does not move (beyond the paper)
---------------------------------------------------------------------------
A joint that barely moves on the training path (A5 sweeps 9° on
``reference``, A4 not at all) gets its ``r(·, j)`` from what Level 2 happened
to ask of it there — partly help for the other joints' TCP error — and that
does not carry over to a path that moves it.  Level 1 identified that joint's
servo response ``h_j`` from the broad-band excitation anyway; its inverse is a
coarse model of what the joint needs on any path
(:func:`model_inverse_coefficients`)::

    r_m(·, j) = argmin_r Σ_k (v(k) − Σ_t h_j,t (v(k−t) + φ_k(v)ᵀ r))² + λ ‖r‖²

over a band-limited random motion ``v`` (0–6 Hz, seeded), ``λ`` = 10⁻⁶ of the
mean regressor energy; ``h_j`` may be the arm-side taps
(:func:`flexpath.method.elastic.arm_taps`).  The driver uses it for the joints
whose range on the training path is below ``model_inverse_below_deg``.

The same regression gives a *metric* for the joints the path does move
(``gram=True``): with ``u_k = [Σ_t h_j,t φ_k−t,i(v)]_i`` the responses of the
regressors on that broad-band motion, ``M_j = mean_k u_k u_kᵀ`` measures how
far other coefficients send the joint's response from the inverse's on *any*
motion in the band, and ``(r − r_m)ᵀ M_j (r − r_m)`` is the prior that keeps
the directions a smooth training path does not excite at the model's inverse
(:mod:`flexpath.method.direct`, ``TrainSettings.model_prior``).
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from flexpath.conventions import N_JOINTS
from flexpath.method.servo import ServoModel, ServoModelError, load_torque, motion_torques_along

if TYPE_CHECKING:
    from flexpath.plant import Kinematics
from scipy.signal import butter, filtfilt, lfilter

logger = logging.getLogger(__name__)

#: The model of the gear deflection in the file (``"elastic.model"``).
ELASTIC_MODEL: str = "rigid_body_dynamics"

#: Name of the (default) lever-arm scheduling feature in the file.
SCHEDULE_FEATURE: str = "tcp_lever_arm_squared"

#: Schedule features and the floor of ``ψ̄`` in their relative schedule ``ψ̃`` (feature units:
#: m² for the lever arm — a 0.1 m lever arm —, kg·m² for the joint inertia).
SCHEDULE_FEATURES: dict[str, float] = {SCHEDULE_FEATURE: 0.01, "joint_inertia": 1e-4}

#: Floor of ``ψ̄`` of the lever-arm schedule, m².
PSI_FLOOR_M2: float = SCHEDULE_FEATURES[SCHEDULE_FEATURE]

#: Partner joint of the main-axis coupling (0-based): A2 ↔ A3; −1 = none.
COUPLED_PARTNER: tuple[int, ...] = (-1, 2, 1, -1, -1, -1)

#: Default preview length (paper: n_d = 15 at 12 ms).
DEFAULT_N_D: int = 15


class ControllerError(ValueError):
    """A controller (in memory or on disk) is invalid, or its commands are unsafe.

    The message names the file or the sample, time and joint, the field or
    limit, and what to do.
    """


def preview_regressors(q_desired: ArrayLike, n_d: int) -> np.ndarray:
    """Regressors of Eq. 4: ``q_d(k+i) − q_d(k)``, ``i = 1..n_d``, held past the end.

    Parameters
    ----------
    q_desired : (N, 6) array_like
        Desired joint angles, rad.
    n_d : int
        Preview length.

    Returns
    -------
    (N, 6, n_d) ndarray
        ``out[k, j, i−1] = q_d(min(k+i, N−1), j) − q_d(k, j)``, rad.
    """
    qd = np.asarray(q_desired, dtype=float)
    n = qd.shape[0]
    # q_d beyond the end holds its last sample
    pad = np.concatenate([qd, np.repeat(qd[-1:], n_d, axis=0)], axis=0)
    phi = np.empty((n, qd.shape[1], n_d))
    for i in range(1, n_d + 1):
        phi[:, :, i - 1] = pad[i : i + n] - qd
    return phi


def lever_arms(kinematics: "Kinematics", q_desired: ArrayLike) -> np.ndarray:
    """Squared lever arms ``ψ_j(k) = ‖∂x/∂q_j‖²`` of the TCP about each joint axis.

    Parameters
    ----------
    kinematics : RobotModel
        Nominal kinematics of the robot type (``jacobians(Q)``: (N, 6, 6),
        linear rows first).
    q_desired : (N, 6) array_like
        Desired joint angles, rad.

    Returns
    -------
    (N, 6) ndarray
        m² (the squared distance of the TCP from joint ``j``'s axis, for a
        revolute joint).
    """
    J = kinematics.jacobians(np.asarray(q_desired, dtype=float))[:, :3, :]
    return np.einsum("kij,kij->kj", J, J)


def schedule_values(kinematics: "Kinematics", q_desired: ArrayLike, feature: str = SCHEDULE_FEATURE) -> np.ndarray:
    """The schedule feature ``ψ_j(k)`` along a desired path, (N, 6).

    Parameters
    ----------
    kinematics : RobotModel
        Nominal model of the robot type; ``"joint_inertia"`` needs its
        ``mass_matrix(q)`` (Pinocchio's CRBA).
    q_desired : (N, 6) array_like
        Desired joint angles, rad.
    feature : str
        One of :data:`SCHEDULE_FEATURES`.

    Returns
    -------
    (N, 6) ndarray
        m² (lever arm) or kg·m² (joint inertia).

    Notes
    -----
    ``O(N)``: one Jacobian or one CRBA per sample (≈30 µs).
    """
    if feature == SCHEDULE_FEATURE:
        return lever_arms(kinematics, q_desired)
    if feature == "joint_inertia":
        mass = getattr(kinematics, "mass_matrix", None)
        if mass is None:
            raise ControllerError("this controller is scheduled on the joint inertias M_jj(q): pass the nominal "
                                  "RobotModel of the robot type as kinematics= (it has mass_matrix)")
        qd = np.asarray(q_desired, dtype=float)
        return np.array([np.diag(mass(q)) for q in qd]).reshape(qd.shape)
    raise ControllerError(f"schedule feature {feature!r} unknown; use one of {', '.join(SCHEDULE_FEATURES)}")


def _relative_schedule(psi: np.ndarray, psi_ref: np.ndarray, feature: str = SCHEDULE_FEATURE) -> np.ndarray:
    # ψ̃_j = (ψ_j − ψ̄_j) / max(ψ̄_j, ψ_floor)
    return (psi - psi_ref) / np.maximum(psi_ref, SCHEDULE_FEATURES[feature])


#: Band and length of the random motion the model inverse is fitted on (seeded, deterministic).
MODEL_INVERSE_BAND_HZ: float = 6.0
MODEL_INVERSE_SAMPLES: int = 6000


def model_inverse_coefficients(h: np.ndarray, *, n_d: int, cycle_s: float, joints: ArrayLike | None = None,
                               gram: bool = False):
    """Eq. 4 coefficients that invert each joint's identified response (module docstring).

    Parameters
    ----------
    h : (n, 6) ndarray
        FIR taps per joint, ``h[t−1]`` = lag ``t`` (Level 1, or the arm-side taps).
    n_d : int
        Preview length.
    cycle_s : float
        Cycle, s.
    joints : (6,) bool array_like, optional
        Compute only these joints' columns (the others stay 0); default all.
        Each column depends on its own joint alone.
    gram : bool
        Also return each joint's metric ``M_j`` (module docstring).

    Returns
    -------
    (n_d, 6) ndarray
        ``r_m``; with ``gram``, ``(r_m, M)`` with ``M`` of shape
        ``(6, n_d, n_d)`` (rad², zero for the joints not computed).

    Notes
    -----
    ``O(M n_d (n + n_d))`` per joint for ``M`` = 6000 samples of the random motion
    (one array operation per tap and joint).
    """
    h = np.asarray(h, dtype=float)
    rng = np.random.default_rng(1999)
    b, a = butter(4, min(MODEL_INVERSE_BAND_HZ * 2.0 * cycle_s, 0.9))
    v = filtfilt(b, a, rng.normal(size=(MODEL_INVERSE_SAMPLES, N_JOINTS)), axis=0)
    v -= v[0]
    phi = preview_regressors(v, n_d)
    warm = 4 * n_d  # leave out the start-up of the filter

    def conv(x: np.ndarray, j: int) -> np.ndarray:
        # Σ_t h_j,t x(k−t), at rest before k = 0 (x: (M,) or (M, n_d), along axis 0)
        return lfilter(np.r_[0.0, h[: x.shape[0] - 1, j]], [1.0], x, axis=0)

    r = np.zeros((n_d, N_JOINTS))
    grams = np.zeros((N_JOINTS, n_d, n_d))
    which = range(N_JOINTS) if joints is None else np.flatnonzero(np.asarray(joints, bool))
    for j in which:
        U = conv(phi[:, j, :], j)[warm:]  # the responses of all n_d regressors at once
        y = (v[:, j] - conv(v[:, j], j))[warm:]
        G = U.T @ U
        grams[j] = G / U.shape[0]  # M_j = mean u uᵀ
        r[:, j] = np.linalg.solve(G + 1e-6 * np.trace(G) / n_d * np.eye(n_d), U.T @ y)
    return (r, grams) if gram else r


def gear_deflection(kinematics: "Kinematics", q_desired: ArrayLike, cycle_s: float,
                    gear_compliance: ArrayLike) -> np.ndarray:
    """How far the gears deflect under the torques of a desired motion, ``K⁻¹ τ``, (N, 6) rad.

    ``τ = M(q_d) q̈_d + C(q_d, q̇_d) q̇_d`` (gravity left out) from the nominal
    robot model, ``q̇_d`` and ``q̈_d`` by central differences at the cycle
    (one-sided at the ends, where the paths stand still); see the module
    docstring.  ``O(N)``, ≈4 µs a sample.

    Raises
    ------
    ControllerError
        ``kinematics`` has no rigid-body dynamics (``motion_torques``).
    """
    return _motion_torques(kinematics, q_desired, cycle_s, "the gear deflection") * np.asarray(gear_compliance,
                                                                                                 dtype=float)


def _motion_torques(kinematics, q_desired: ArrayLike, cycle_s: float, what: str) -> np.ndarray:
    # τ = M q̈ + C q̇ along q_d (servo.motion_torques_along); ``what`` names the model that needs it
    torques = getattr(kinematics, "motion_torques", None)
    if torques is None:
        raise ControllerError(f"this controller feeds {what} forward: pass the nominal RobotModel "
                              "of the robot type as kinematics= (it has motion_torques)")
    return motion_torques_along(torques, q_desired, cycle_s)


def controller_target(q_desired: ArrayLike, *, kinematics: "Kinematics | None", cycle_s: float,
                      gear_compliance: ArrayLike | None = None, servo: ServoModel | None = None) -> np.ndarray:
    """What Eq. 4 acts on, (N, 6) rad.

    ``q_d`` itself; with ``gear_compliance`` the motor angles that put the
    rigid arm on it, ``q̃_d = q_d + κ_e ∘ τ(q_d)`` (module docstring); with a
    ``servo`` model the commands under which the motors follow ``q̃_d``,
    ``S⁻¹(q̃_d)`` (:meth:`~flexpath.method.servo.ServoModel.inverse`, with the
    load of the nominal model along ``q_d``).

    Raises
    ------
    ControllerError
        A model is given and no ``kinematics`` (the nominal RobotModel) to
        compute the torques of the motion with.
    """
    qd = np.asarray(q_desired, dtype=float)
    if gear_compliance is None and servo is None:
        return qd
    if kinematics is None:
        what = "the gear deflection" if servo is None else "the servo model's load"
        raise ControllerError(f"this controller feeds {what} forward: pass kinematics= (the nominal RobotModel "
                              "of the robot type) to compute the torques of the path")
    if servo is None:
        return qd + gear_deflection(kinematics, qd, cycle_s, gear_compliance)
    tau = _motion_torques(kinematics, qd, cycle_s, "the servo model's load")  # once, for the deflection and the load
    qt = qd if gear_compliance is None else qd + tau * np.asarray(gear_compliance, dtype=float)
    try:
        load = load_torque(kinematics, qd, cycle_s, motion=tau)
    except ServoModelError as exc:
        raise ControllerError(str(exc)) from None
    return servo.inverse(qt, load)


def coupled_regressors(phi: np.ndarray) -> np.ndarray:
    """Coupling columns: ``φ_i,P(j)`` for A2 and A3 (the partner's preview), 0 elsewhere; (N, 6, n_d)."""
    out = np.zeros_like(phi)
    for j, p in enumerate(COUPLED_PARTNER):
        if p >= 0:
            out[:, j, :] = phi[:, p, :]
    return out
