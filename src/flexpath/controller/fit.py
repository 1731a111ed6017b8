"""Level 3's fit: the coefficients of Eq. 4 from the optimal commands of Level 2.

The equations of the controller are in :mod:`flexpath.method.feedforward`; this module fits
them and returns a :class:`flexpath.controller.feedforward.FeedforwardController`.

Fitting (:func:`fit_feedforward`)
---------------------------------
The ``r(i, j)`` are fitted to the optimal commands ``q_c*`` of Level 2 with
the recursive Kalman filter of :mod:`flexpath.method.rls`, per joint::

    y_k = q_c*(k) − q_d(k),   φ_k = [q_d(k+i) − q_d(k)]_{i=1..n_d},   θ = r(·, j)

**Regularisation.**  On a smooth path the ``n_d`` regressors are nearly
collinear (all ≈ ``i·T·q̇_d``), and a joint that barely moves has almost no
regressor energy; plain least squares then blows up ``r``.  The filter's
prior ``θ ~ N(r0, σ_r² I)`` (``r0`` = the previous controller, or 0 = the
standard controller) is a ridge: the estimate minimises::

    Σ_k (y_k − φ_kᵀθ)² / σ_v²  +  ‖θ − r0‖² / σ_r²

i.e. ridge regression with ``λ = (σ_v / σ_r)²`` towards ``r0``: directions in
which the training path's regressor energy is well below ``λ`` stay at the
prior.  ``σ_v`` is ``measurement_noise`` (what Eq. 4 cannot reproduce of
``q_c*``), ``σ_r`` is ``prior_std``; lower ``prior_std`` for a stronger
ridge.

"""

from __future__ import annotations

import logging

import math
from datetime import datetime, timezone
from typing import TYPE_CHECKING, Any, Mapping

import numpy as np
from numpy.typing import ArrayLike

from flexpath.conventions import N_JOINTS, check_cycle
from flexpath.method.rls import RecursiveLeastSquares
from flexpath.method.servo import ServoModel
from flexpath.controller.feedforward import FeedforwardController, _check_joint_signal, _finite_or_none
from flexpath.method.feedforward import COUPLED_PARTNER, ControllerError, DEFAULT_N_D, SCHEDULE_FEATURE, SCHEDULE_FEATURES, _relative_schedule, controller_target, coupled_regressors, preview_regressors, schedule_values

if TYPE_CHECKING:
    from flexpath.plant import Kinematics

logger = logging.getLogger(__name__)


#: Default standard deviation of what Eq. 4 cannot reproduce of ``q_c*``, rad.
DEFAULT_MEASUREMENT_NOISE: float = 1e-4

#: Default prior standard deviation of each ``r(i, j)`` (ridge, see module docs).
DEFAULT_PRIOR_STD: float = 0.5


def fit_feedforward(
    q_desired: ArrayLike,
    q_command_opt: ArrayLike,
    *,
    cycle_s: float,
    n_d: int = DEFAULT_N_D,
    mask: ArrayLike | None = None,
    measurement_noise: ArrayLike = DEFAULT_MEASUREMENT_NOISE,
    process_noise: float = 0.0,
    prior_std: float = DEFAULT_PRIOR_STD,
    prior: FeedforwardController | None = None,
    trained_on: Mapping[str, Any] | None = None,
    model_quality: Mapping[str, Any] | None = None,
    scheduled: bool = False,
    kinematics: "Kinematics | None" = None,
    feature: str = SCHEDULE_FEATURE,
    clip: bool = True,
    coupled: bool = False,
    coupling_prior_std: float | None = None,
    gear_compliance: ArrayLike | None = None,
    servo: ServoModel | None = None,
    target: np.ndarray | None = None,
) -> FeedforwardController:
    """Fit the ``r(i, j)`` of Eq. 4 to optimal commands with a recursive Kalman filter.

    Parameters
    ----------
    q_desired : (N, 6) array_like
        Desired joint angles of the training path, rad.
    q_command_opt : (N, 6) array_like
        Optimal commands ``q_c*`` from Level 2, rad.
    cycle_s : float
        Command cycle, s.
    n_d : int
        Preview length (15 at 12 ms).
    mask : (N,) or (N, 6) bool array_like, optional
        True where a sample may be used (e.g. False where ``q_c*`` is unreliable).
    measurement_noise : float or (6,) array_like
        ``σ_v``: standard deviation of what Eq. 4 cannot reproduce of
        ``q_c*``, rad.
    process_noise : float
        Random-walk standard deviation of each ``r(i, j)`` per sample; 0
        (default) for constant parameters, solved in one batch (the same
        result as the recursion).
    prior_std : float
        ``σ_r``: prior standard deviation of each ``r(i, j)`` around the prior
        mean; the ridge ``λ = (σ_v/σ_r)²`` (see the module docstring).
    prior : FeedforwardController, optional
        Previous controller: its ``r`` (and ``s``) are the prior mean (default
        0, the standard controller).  Must have the same ``n_d`` and cycle; a
        scheduled prior keeps its ``ψ̄`` and range, and needs ``scheduled``.
    trained_on : mapping, optional
        ``robot``, ``path``, ``mode`` …; ``created`` (UTC now) is added if absent.
    model_quality : mapping, optional
        Figures to keep with the controller; ``fit_rms_rad`` (per joint rms of
        ``q_c* −`` Eq. 4 on the training path) and ``fit_n_samples`` are added.
    scheduled : bool
        Also fit the lever-arm schedule ``s(i, j)`` (module docstring); its
        ``ψ̄`` is the mean squared lever arm over the used samples, its
        bounds the range of ``ψ̃`` over them.
    kinematics : RobotModel, optional
        Nominal kinematics (needed when ``scheduled``).
    feature : str
        Schedule feature (:data:`SCHEDULE_FEATURES`), when ``scheduled``.
    clip : bool
        Clip ``ψ̃`` to the training path's range on other paths (store the
        bounds); False = the schedule is extrapolated linearly.
    coupled : bool
        Also fit the main-axis coupling ``c(i, j)`` (A2 ↔ A3, module docstring).
    coupling_prior_std : float, optional
        ``σ_r`` of the coupling coefficients (default ``prior_std``): smaller
        holds them nearer their prior (0) where the training path moves A2 and
        A3 together and cannot tell a joint's own preview from its partner's.
    gear_compliance : (6,) array_like, optional
        ``κ_e = K⁻¹``, rad/N·m: fit Eq. 4 on ``q̃_d = q_d + κ_e ∘ τ(q_d)``
        (the gear deflection of the desired motion, module docstring;
        ``y_k = q_c*(k) − q̃_d(k)``, ``φ_k`` from ``q̃_d``) and keep ``κ_e``
        with the controller.  Needs ``kinematics``.
    servo : ServoModel, optional
        The identified servo model (:mod:`flexpath.method.servo`): fit Eq. 4
        on its inverse along ``q̃_d`` (:func:`controller_target`) and keep it
        with the controller.  Needs ``kinematics``.
    target : (N, 6) ndarray, optional
        :func:`controller_target` of ``q_desired`` with these ``gear_compliance``
        and ``servo`` when already computed.

    Returns
    -------
    FeedforwardController

    Notes
    -----
    ``O(N·n_d²)`` for all six joints (``O(N·(2 n_d)²)`` when scheduled).
    """
    cycle_s = check_cycle(cycle_s)
    qd = _check_joint_signal(q_desired, "q_desired")
    qc_opt = _check_joint_signal(q_command_opt, "q_command_opt")
    if qd.shape != qc_opt.shape:
        raise ControllerError(f"q_desired {qd.shape} and q_command_opt {qc_opt.shape} differ in shape")
    n_d = int(n_d)
    if n_d < 1:
        raise ControllerError(f"n_d must be >= 1, got {n_d}")
    n = qd.shape[0]
    if n < 2 * n_d:
        raise ControllerError(f"training path too short: {n} samples for n_d = {n_d}; need >= {2 * n_d}")
    sigma_v = np.broadcast_to(np.asarray(measurement_noise, dtype=float), (N_JOINTS,))
    if not np.all(np.isfinite(sigma_v)) or np.any(sigma_v <= 0):
        raise ControllerError(f"measurement_noise must be finite and > 0 rad, got {sigma_v}")
    if not (prior_std > 0 and math.isfinite(prior_std)) or process_noise < 0:
        raise ControllerError("prior_std must be > 0 and process_noise >= 0")
    if prior is not None:
        if prior.n_d != n_d or abs(prior.cycle_s - cycle_s) > 1e-9:
            raise ControllerError(
                f"prior controller has n_d={prior.n_d} at {prior.cycle_s * 1e3:g} ms; the fit asks "
                f"for n_d={n_d} at {cycle_s * 1e3:g} ms; pass a matching prior or prior=None"
            )
    if feature not in SCHEDULE_FEATURES:
        raise ControllerError(f"fit_feedforward: schedule feature {feature!r} unknown; use one of "
                              f"{', '.join(SCHEDULE_FEATURES)}")
    n_par = n_d * (1 + bool(scheduled) + bool(coupled))
    theta0 = np.zeros((N_JOINTS, n_par))
    if prior is not None:
        if prior.scheduled and not (scheduled and prior.feature == feature):
            raise ControllerError(
                f"fit_feedforward: the prior controller is scheduled on {prior.feature!r} but the fit asks for "
                f"{'scheduled=False' if not scheduled else repr(feature)}; its s would be dropped — fit with "
                "the prior's schedule (scheduled=True, feature=, kinematics=) or pass prior=None"
            )
        if prior.coupled and not coupled:
            raise ControllerError("fit_feedforward: the prior controller is coupled but coupled=False; its "
                                  "coupling would be dropped — fit with coupled=True or pass prior=None")
        theta0[:, :n_d] = prior.r.T
        if scheduled and prior.scheduled:
            theta0[:, n_d:2 * n_d] = prior.s.T
        if coupled and prior.coupled:
            theta0[:, -n_d:] = prior.coupling.T
    if scheduled and kinematics is None:
        raise ControllerError("fit_feedforward: scheduled=True needs kinematics= (the nominal RobotModel)")
    if prior is not None and prior.elastic and gear_compliance is None:
        raise ControllerError("fit_feedforward: the prior controller feeds the gear deflection forward but no "
                              "gear_compliance is given; its r act on q̃_d — pass the prior's gear_compliance "
                              "or prior=None")
    if prior is not None and prior.servo is not None and servo is None:
        raise ControllerError("fit_feedforward: the prior controller has a servo model but no servo is given; "
                              "its r act on the model's inverse — pass the prior's servo or prior=None")
    if (gear_compliance is not None or servo is not None) and kinematics is None:
        raise ControllerError("fit_feedforward: gear_compliance and servo need kinematics= (the nominal RobotModel)")

    if mask is None:
        use = np.ones((n, N_JOINTS), dtype=bool)
    else:
        m = np.asarray(mask, dtype=bool)
        if m.shape == (n,):
            m = m[:, None]
        if m.shape not in ((n, 1), (n, N_JOINTS)):
            raise ControllerError(f"mask: shape {m.shape}, expected ({n},) or ({n}, {N_JOINTS})")
        use = np.broadcast_to(m, (n, N_JOINTS))

    # y_k = q_c*(k) − u(k),  φ_k = [u(k+i) − u(k)]_{i=1..n_d}   (u: controller_target, q_d without models)
    if target is None:
        qt = controller_target(qd, kinematics=kinematics, cycle_s=cycle_s, gear_compliance=gear_compliance,
                               servo=servo)
    elif np.shape(target) != qd.shape:
        raise ControllerError(f"fit_feedforward: target has shape {np.shape(target)}, q_desired {qd.shape}")
    else:
        qt = np.asarray(target, dtype=float)
    phi0 = phi = preview_regressors(qt, n_d)
    sched: dict[str, Any] = {}
    if scheduled:
        # [φ_i, φ_i ψ̃] with ψ̄ = mean squared lever arm over the samples used
        if prior is not None and prior.scheduled:
            # the prior's (r, s) only mean the same controller with its own ψ̄ and range
            psi_ref, bounds = prior.psi_ref, prior.psi_bounds
            psi_t = prior.schedule(qd, kinematics=kinematics)
        else:
            psi = schedule_values(kinematics, qd, feature)
            psi_ref = np.array([psi[use[:, j], j].mean() if use[:, j].any() else psi[:, j].mean()
                                for j in range(N_JOINTS)])
            psi_t = _relative_schedule(psi, psi_ref, feature)
            bounds = np.array([[psi_t[use[:, j], j].min() if use[:, j].any() else 0.0,
                                psi_t[use[:, j], j].max() if use[:, j].any() else 0.0]
                               for j in range(N_JOINTS)]).T if clip else None
        phi = np.concatenate([phi, phi * psi_t[:, :, None]], axis=2)
        sched["psi_ref"] = psi_ref
        sched["psi_bounds"] = bounds
        sched["feature"] = feature
    if coupled:
        # the partner's preview φ_i,P(j) for A2 and A3 (zero columns elsewhere: those c stay at the prior)
        phi = np.concatenate([phi, coupled_regressors(phi0)], axis=2)
    y = np.where(use, qc_opt - qt, np.nan)
    P0 = np.full(n_par, prior_std**2)
    if coupled and coupling_prior_std is not None:
        if not (coupling_prior_std > 0 and math.isfinite(coupling_prior_std)):
            raise ControllerError(f"coupling_prior_std must be > 0, got {coupling_prior_std!r}")
        P0[-n_d:] = coupling_prior_std**2
    rls = RecursiveLeastSquares(
        N_JOINTS, n_par, theta0=theta0, P0=P0, r=sigma_v**2, Q=process_noise**2
    )
    rls.fit(phi, y)
    r = rls.theta.T[:n_d]  # (n_d, 6)
    if scheduled:
        sched["s"] = rls.theta.T[n_d:2 * n_d]
    if coupled:
        cpl = rls.theta.T[-n_d:].copy()
        cpl[:, np.asarray(COUPLED_PARTNER) < 0] = 0.0
        sched["coupling"] = cpl

    resid = y - np.einsum("kjn,jn->kj", phi, rls.theta)
    cnt = np.isfinite(resid).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        fit_rms = np.sqrt(np.nansum(resid**2, axis=0) / cnt)
    quality = dict(model_quality or {})
    quality["fit_rms_rad"] = [float(v) for v in fit_rms]
    quality["fit_n_samples"] = [int(c) for c in cnt]
    info = dict(trained_on or {})
    info.setdefault("created", datetime.now(timezone.utc).isoformat(timespec="seconds"))
    logger.info(
        "fitted feedforward controller n_d=%d on %d samples; fit rms %s rad",
        n_d, n, np.array2string(fit_rms, precision=2),
    )
    return FeedforwardController(
        cycle_s=cycle_s, n_d=n_d, r=r, trained_on=info, model_quality=_finite_or_none(quality), **sched,
        gear_compliance=None if gear_compliance is None else np.asarray(gear_compliance, dtype=float),
        servo=servo,
    )
