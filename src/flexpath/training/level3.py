"""Level 3 of one training step: Eq. 4 fitted to Level 2's optimum and refined on the metric.

::

    q̃_d  = q_d + K⁻¹ τ(q_d)                  the target Eq. 4 acts on (``gear_deflection``; with
                                             ``servo_model`` the servo model's inverse along it)
    FF    ← fit of Eq. 4 to q_c* − δ(q_d)     (recursive Kalman filter, from the controller that ran)
    r_j   = r_m,j                             joints the path barely moves (``model_inverse_below_deg``)
    Δr    = argmin Σ_terms ‖W^½ (e − L Φ Δr)‖² + ρ ‖D (r0 + Δr − r_p)‖² + Σ_j μ_j ‖r_j − r_m,j‖²_M_j
                                             (``level3 = "direct"``, :mod:`flexpath.method.direct`)

with ``r0`` the coefficients of the controller that ran, ``r_p`` the fit, and ``r_m``, ``M`` the
inverse of each joint's identified response on broad-band motion and its metric
(:func:`model_inverse`): the model prior holds the directions the training path does not excite.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from flexpath.controller.feedforward import FeedforwardController
from flexpath.controller.fit import fit_feedforward
from flexpath.conventions import N_JOINTS, RAD_TO_DEG
from flexpath.method.direct import command_effect, direct_feedforward
from flexpath.method.elastic import arm_taps
from flexpath.method.feedforward import ControllerError, controller_target, model_inverse_coefficients
from flexpath.method.servo import ServoModel, ServoModelError, identify_servo, load_torque
from flexpath.evaluate.metrics import motion_mask
from flexpath.paths.path import Path
from flexpath.training.settings import TrainSettings


def fit_level3(s: TrainSettings, path: Path, kinematics, terms: list, w3: list, q_ff: np.ndarray,
               q_star: np.ndarray, *, h: np.ndarray, compliance, current: FeedforwardController | None,
               id_runs, static, static_q: np.ndarray | None, mask: np.ndarray,
               trained_on: dict | None) -> FeedforwardController:
    """Level 3 once: the controller of Eq. 4 for Level 2's optimum ``q_star`` (N, 6).

    Parameters
    ----------
    s : TrainSettings
        Settings at the path's cycle.
    path : Path
    kinematics : RobotModel
        Nominal kinematics of the robot type.
    terms, w3 : list
        Level 2's error terms of the run and their Level-3 weights
        (:class:`~flexpath.training.errors.ErrorTerms`).
    q_ff : (N, 6) ndarray
        The commands of the controller that ran, without excitation.
    q_star : (N, 6) ndarray
        Level 2's optimal commands.
    h : (n_s, 6) ndarray
        Motor-side taps of the joint model.
    compliance : Compliance or None
    current : FeedforwardController or None
        The controller that ran (prior of the fit and linearisation point of
        the refinement).
    id_runs : tuple of (q_command, q_motor)
        The runs of this step's identification (the servo model is identified
        on the first).
    static : StaticCompensation or None
        The new controller's static compensation; ``static_q`` its offsets on
        ``path.q``.
    mask : (N,) bool ndarray
        The moving samples.
    trained_on : dict or None

    Returns
    -------
    FeedforwardController

    Raises
    ------
    ControllerError
        ``current`` is not a controller of the structure the settings learn.
    """
    cycle = path.cycle_s
    check_current(s, current)
    has_servo = current is not None and current.servo is not None
    servo = None
    if s.servo_model:
        # identified once, on the first excited run; later steps keep the controller's
        servo = current.servo if has_servo else identify_servo_run(kinematics, id_runs, cycle)
    ctrl, target = _fit(s, path, kinematics, q_star, static_q, current, servo, mask, trained_on)
    if static is not None:
        ctrl = replace(ctrl, static=static)
    still = np.zeros(N_JOINTS, dtype=bool)
    if s.model_inverse_below_deg > 0:
        still = still_joints(path.q, mask, s.model_inverse_below_deg)
    r_m, grams, moving = model_inverse(s, h, compliance, still, cycle, servo)
    if np.any(still):
        ctrl = _hold_still(ctrl, still, r_m, s.n_d)
    if s.level3 == "direct":
        ctrl = ctrl.with_theta(_refine_direct(s, path, kinematics, ctrl, current, terms, w3, q_ff, target,
                                              mask, still, (r_m, grams, moving)))
    return ctrl


def shrink(ctrl: FeedforwardController, path: Path, kinematics, ridge: float) -> FeedforwardController:
    """Eq. 4's coefficients shrunk towards zero where the training path barely determines them.

    Per joint ``j``, with ``Φ_j`` the controller's own regressors on the moving
    samples of the training path (:meth:`FeedforwardController.basis`: the
    preview differences of its target, the schedule and coupling blocks when it
    has them) and ``G_j = Φ_jᵀ Φ_j``::

        θ_j ← (G_j + λ̄_j I)⁻¹ G_j θ_j,      λ̄_j = ridge · tr(G_j) / P

    — the ridge least-squares refit of the controller to its own commands on
    that path.  A direction the path excites well (eigenvalue of ``G_j`` ≫ λ̄)
    keeps its coefficient; one it barely excites, where Level 3's model prior
    and the direct refinement left it, goes to zero, and the controller's
    commands on the training path change by little.  ``ridge = 0`` returns
    ``ctrl``.  ``O(N P²)`` per joint.
    """
    if not ridge > 0:
        return ctrl
    phi = ctrl.basis(path.q, kinematics=kinematics)  # (N, 6, P), on the controller's target
    moving = motion_mask(path.x, path.cycle_s)
    theta = ctrl.theta.copy()
    for j in range(N_JOINTS):
        A = phi[moving, j, :]
        G = A.T @ A
        tr = float(np.trace(G))
        if tr > 0:
            theta[:, j] = np.linalg.solve(G + ridge * tr / G.shape[0] * np.eye(G.shape[0]), G @ theta[:, j])
    return ctrl.with_theta(theta)


def check_current(s: TrainSettings, current) -> None:
    """Refuse to learn from a run of ``current`` when it is no controller or one of another structure.

    Raises
    ------
    ControllerError
        ``current`` is path mode's commands, or its preview, schedule,
        coupling, gear deflection or servo model are not what ``s`` learns
        (the message names the settings that would match).
    """
    if current is not None and not isinstance(current, FeedforwardController):
        raise ControllerError(f"the run was made with {type(current).__name__} (flexpath refine), not a controller; "
                              "a controller learns from runs of a controller or of the standard one")
    has_servo = current is not None and current.servo is not None
    if current is not None and (current.n_d != s.n_d or (current.scheduled and not s.schedule)
                                or (current.scheduled and current.feature != s.schedule_feature)
                                or (current.coupled and not s.coupling)
                                or (current.elastic and not s.gear_deflection)
                                or (has_servo and not s.servo_model)):
        raise ControllerError(
            f"the run was made with a controller of n_d = {current.n_d}"
            f"{f' scheduled on {current.feature}' if current.scheduled else ''}"
            f"{' with the A2/A3 coupling' if current.coupled else ''}"
            f"{' with the gear deflection' if current.elastic else ''}"
            f"{' with a servo model' if has_servo else ''}; learning from it needs settings "
            f"with n_d = {current.n_d}"
            f"{f', schedule = True, schedule_feature = {current.feature!r}' if current.scheduled else ''}"
            f"{', coupling = True' if current.coupled else ''}"
            f"{', gear_deflection = True' if current.elastic else ''}"
            f"{', servo_model = True' if has_servo else ''}")


def _fit(s: TrainSettings, path: Path, kinematics, q_star: np.ndarray, static_q: np.ndarray | None,
         current: FeedforwardController | None, servo: ServoModel | None, mask: np.ndarray,
         trained_on: dict | None) -> tuple[FeedforwardController, np.ndarray]:
    """The fit of Eq. 4 to ``q_c* − δ(q_d)`` and the target it acts on."""
    cycle = path.cycle_s
    wanted = (s.schedule, s.schedule_feature if s.schedule else None, s.coupling, s.gear_deflection, s.servo_model)
    # the recursive Kalman filter continues from the controller that ran (its ψ̄ and range too)
    prior = current if current is not None and current.structure == wanted else None
    # Eq. 4 is fitted to what the static compensation leaves of q_c*
    q_fit = q_star if static_q is None else q_star - static_q
    kappa = gear_compliance(kinematics) if s.gear_deflection else None
    # what Eq. 4 acts on, once for the fit, the refinement's basis and its command change
    target = controller_target(path.q, kinematics=kinematics, cycle_s=cycle, gear_compliance=kappa, servo=servo)
    ctrl = fit_feedforward(path.q, q_fit, n_d=s.n_d, cycle_s=cycle, mask=mask, trained_on=trained_on,
                           scheduled=s.schedule, kinematics=kinematics, prior=prior,
                           feature=s.schedule_feature, clip=s.schedule_clip, coupled=s.coupling,
                           coupling_prior_std=s.coupling_prior_std, gear_compliance=kappa, servo=servo,
                           target=target)
    return ctrl, target


def _hold_still(ctrl: FeedforwardController, still: np.ndarray, r_m: np.ndarray, n_d: int) -> FeedforwardController:
    """``ctrl`` with the ``still`` joints at their model inverse ``r_m`` (unscheduled, uncoupled)."""
    # joints the training path barely moves: the model inverse, held there while the other
    # joints are refined (they answer to the error with it in place)
    theta_m = ctrl.theta.copy()
    theta_m[:, still] = 0.0
    theta_m[:n_d, still] = r_m[:, still]
    return ctrl.with_theta(theta_m)


def _run_theta(ctrl: FeedforwardController, current: FeedforwardController | None, n_d: int) -> np.ndarray:
    """The coefficients of the controller that ran, shaped like ``ctrl.theta`` (zero: the standard one)."""
    theta_run = np.zeros_like(ctrl.theta)
    if current is not None:
        theta_run[:n_d] = current.r
        if current.scheduled:
            theta_run[n_d:2 * n_d] = current.s
        if current.coupled:
            theta_run[-n_d:] = current.coupling
    return theta_run


def _refine_direct(s: TrainSettings, path: Path, kinematics, ctrl: FeedforwardController,
                   current: FeedforwardController | None, terms: list, w3: list, q_ff: np.ndarray,
                   target: np.ndarray, mask: np.ndarray, still: np.ndarray, inverse) -> np.ndarray:
    """``level3 = "direct"``: the coefficients refined on the predicted error of Eq. 3."""
    # refine the fit on the predicted error of Eq. 3: linearised about the controller that
    # ran (its commands produced e), ridge towards the fit of q_c*, model prior towards r_m
    theta_run = _run_theta(ctrl, current, s.n_d)
    # (the metric's own term at full weight, the others only as a weak regulariser)
    weighted = [(np.sqrt(w) * A_t, h_t, np.sqrt(w) * e_t) for (A_t, h_t, e_t), w in zip(terms, w3) if w > 0]
    # what the new controller commands at the run's coefficients against what ran: a static
    # compensation the run did not carry (offline training with a calibration) or a target the run's
    # controller did not have (the first step: the gear deflection, the servo model's inverse) — the
    # refinement sees the error they leave, not the part they remove
    dq_s = ctrl.with_theta(theta_run).commands(path.q, kinematics=kinematics, target=target) - q_ff
    if np.any(np.abs(dq_s) > 1e-12):
        weighted = command_effect(weighted, dq_s)
    return level3_direct(s, path, kinematics, ctrl, weighted, theta_run, mask, still, inverse, target=target)


def still_joints(q_desired: np.ndarray, mask: np.ndarray, below_deg: float) -> np.ndarray:
    """Joints whose range on the moving samples of a path is below ``below_deg``, (6,) bool.

    The joints Level 3 holds at the inverse of their identified response
    (``TrainSettings.model_inverse_below_deg``); none if nothing moves or
    ``below_deg <= 0``.
    """
    q = np.asarray(q_desired, float)[np.asarray(mask, bool)]
    if below_deg <= 0 or q.shape[0] == 0:
        return np.zeros(N_JOINTS, dtype=bool)
    return np.ptp(q, axis=0) * RAD_TO_DEG < below_deg


def level3_ridge(s: TrainSettings, ctrl: FeedforwardController, still: np.ndarray) -> np.ndarray:
    """Ridge of Level 3's direct refinement per coefficient, shaped like ``ctrl.theta``.

    ``direct_ridge`` everywhere, ``coupling_ridge`` on the coupling rows of a
    coupled controller, and 10⁸ on the still joints (:func:`still_joints`),
    which holds them at their model inverse.
    """
    rho = np.full(ctrl.theta.shape, s.direct_ridge)
    if ctrl.coupled:
        rho[-s.n_d:] = s.coupling_ridge
    rho[:, still] = 1e8
    return rho


def level3_direct(s: TrainSettings, path: Path, kinematics, ctrl: FeedforwardController, weighted: list,
                  theta_run: np.ndarray, mask: np.ndarray, still: np.ndarray, inverse,
                  target: np.ndarray | None = None) -> np.ndarray:
    """Level 3's direct refinement of ``ctrl`` (the fit of ``q_c*``, still joints at their model inverse).

    ``weighted``: the error terms at their Level-3 weights, measured with the
    commands of ``theta_run``; ``inverse``: :func:`model_inverse`'s
    ``(r_m, M, moving)``; ``target``: ``ctrl.target(path.q)`` when already
    computed.  The ridge (:func:`level3_ridge`) pulls towards ``ctrl``, the
    model prior (:func:`model_prior_metric`) the moving joints towards
    ``r_m``; the still joints keep ``ctrl``'s coefficients exactly.
    Returns the coefficients, shaped like ``ctrl.theta``.
    """
    r_m, grams, moving = inverse
    psi = ctrl.schedule(path.q, kinematics=kinematics)  # once, for the basis and the model prior
    metric, centre = (model_prior_metric(ctrl, r_m, grams, psi, mask, moving) if np.any(moving)
                      else (None, None))
    theta = direct_feedforward(weighted, ctrl.basis(path.q, kinematics=kinematics, schedule=psi, target=target),
                               theta_run,
                               weights=mask.astype(float), rho=level3_ridge(s, ctrl, still), prior=ctrl.theta,
                               metric=metric, metric_centre=centre, metric_weight=s.model_prior,
                               metric_floor=s.model_prior_floor)
    theta[:, still] = ctrl.theta[:, still]  # exactly (the ridge of 10⁸ held them to ~1e-8)
    return theta


def identify_servo_run(kinematics, id_runs, cycle: float) -> ServoModel:
    """The servo model (:mod:`flexpath.method.servo`) identified on the first run of ``id_runs``.

    Raises
    ------
    ValueError
        No run with excitation to identify it from, or the run does not show
        the cascade (the message says what to change).
    """
    if not id_runs:
        raise ValueError("the servo model is identified on a run with excitation: give id_runs, or set "
                         "TrainSettings(servo_model=False)")
    q_c, q_m = id_runs[0]
    try:
        return identify_servo(q_c, q_m, load_torque(kinematics, q_m, cycle), cycle)
    except ServoModelError as exc:
        raise ValueError(f"{exc}; or set TrainSettings(servo_model=False)") from None


def gear_compliance(kinematics) -> np.ndarray:
    """``K⁻¹`` of the robot type's gears (6,), rad/N·m, from its robot file (``joints.gear_stiffness``).

    Raises
    ------
    ValueError
        ``kinematics`` carries no robot file (not a RobotModel), or its gear
        stiffnesses are not all finite and > 0.
    """
    params = getattr(kinematics, "params", None)
    if params is None or not hasattr(params, "arr"):
        raise ValueError("gear_deflection needs the nominal RobotModel of the robot type (its robot file's "
                         "joints.gear_stiffness) as kinematics; pass one or set TrainSettings(gear_deflection=False)")
    K = params.arr("joints", "gear_stiffness")
    if K.shape != (N_JOINTS,) or not np.all(np.isfinite(K)) or np.any(K <= 0):
        raise ValueError(f"robot {getattr(params, 'name', '?')!r}: joints.gear_stiffness must be {N_JOINTS} finite "
                         f"values > 0 N·m/rad for the gear deflection, got {K}; fix the robot file or set "
                         "TrainSettings(gear_deflection=False)")
    return 1.0 / K


def model_inverse(s: TrainSettings, h: np.ndarray, compliance, still: np.ndarray,
                  cycle: float, servo: ServoModel | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Level 1's response inverted on broad-band motion, for Level 3: ``(r_m, M, moving)``.

    ``r_m`` (n_d, 6) and the metrics ``M`` (6, n_d, n_d) of
    :func:`~flexpath.method.feedforward.model_inverse_coefficients`, computed for the
    ``still`` joints and, with the model prior (``level3 = "direct"``,
    ``model_prior > 0``), for the ``moving`` ones (the others); zero elsewhere.
    The taps are arm-side (:func:`~flexpath.method.elastic.arm_taps`) with the
    identified compliance, motor-side without one (internal mode) or with
    ``gear_deflection`` (the controller's target already holds the arm's
    deflection, so Eq. 4 inverts the motors' response); a still
    joint's compliance cannot be identified on the path (no acceleration to
    fit it from), so it gets ``c_j = 0`` rather than a fitted noise.  With a
    ``servo`` model ``r_m = 0`` on the joints it identified (the target is
    already its inverse there; the metric ``M`` stays).
    """
    moving = ~still if s.level3 == "direct" and s.model_prior > 0 else np.zeros(N_JOINTS, dtype=bool)
    if not np.any(still | moving):
        return np.zeros((s.n_d, N_JOINTS)), np.zeros((N_JOINTS, s.n_d, s.n_d)), moving
    arm = compliance is not None and not s.gear_deflection
    h_m = arm_taps(h, np.where(still, 0.0, compliance.c), cycle) if arm else h
    r_m, grams = model_inverse_coefficients(h_m, n_d=s.n_d, cycle_s=cycle, joints=still | moving, gram=True)
    if servo is not None:
        # the target is already the servo model's inverse there: Eq. 4 adds only what it leaves
        r_m[:, servo.identified] = 0.0
    return r_m, grams, moving


def model_prior_metric(ctrl: FeedforwardController, r_m: np.ndarray, grams: np.ndarray, psi: np.ndarray | None,
                       mask: np.ndarray, joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Metric and centre of Level 3's model prior (:mod:`flexpath.method.direct`), shaped for ``ctrl.theta``.

    For each of ``joints``: the model inverse's metric ``M_j`` on ``r`` and,
    when scheduled, the expectation over the training path's ``ψ̃_j`` of the
    metric of ``r + s ψ̃`` — ``[[M, m₁ M], [m₁ M, m₂ M]]`` with ``m₁ = mean ψ̃_j``
    (0 when ``ψ̄`` is this path's mean) and ``m₂ = mean ψ̃_j²`` — centred at
    ``r_m`` and ``s = 0`` (the inverse is unscheduled); nothing on the coupling
    or on the other joints.
    """
    n_d = ctrl.n_d
    P = ctrl.theta.shape[0]
    metric = np.zeros((N_JOINTS, P, P))
    centre = ctrl.theta.copy()
    for j in np.flatnonzero(joints):
        metric[j, :n_d, :n_d] = grams[j]
        centre[:, j] = 0.0
        centre[:n_d, j] = r_m[:, j]
        if ctrl.scheduled:
            m1, m2 = float(np.mean(psi[mask, j])), float(np.mean(psi[mask, j] ** 2))
            metric[j, :n_d, n_d:2 * n_d] = metric[j, n_d:2 * n_d, :n_d] = m1 * grams[j]
            metric[j, n_d:2 * n_d, n_d:2 * n_d] = m2 * grams[j]
    return metric, centre

