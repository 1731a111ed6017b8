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

from flexpath.controller.feedforward import FeedforwardController, _check_joint_signal
from flexpath.controller.fileformat import _finite_or_none
from flexpath.conventions import N_JOINTS, check_cycle
from flexpath.method import feedforward as eq4
from flexpath.method.feedforward import SCHEDULE_FEATURES, ControllerError, controller_target
from flexpath.method.joint_model import sample_mask
from flexpath.method.rls import RecursiveLeastSquares
from flexpath.method.servo import ServoModel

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
    n_d: int = eq4.DEFAULT_N_D,
    mask: ArrayLike | None = None,
    measurement_noise: ArrayLike = DEFAULT_MEASUREMENT_NOISE,
    process_noise: float = 0.0,
    prior_std: float = DEFAULT_PRIOR_STD,
    prior: FeedforwardController | None = None,
    trained_on: Mapping[str, Any] | None = None,
    model_quality: Mapping[str, Any] | None = None,
    scheduled: bool = False,
    kinematics: "Kinematics | None" = None,
    feature: str = eq4.SCHEDULE_FEATURE,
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
        Also fit the lever-arm schedule ``s(i, j)`` (:mod:`flexpath.method.feedforward`); its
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
        Also fit the main-axis coupling ``c(i, j)`` (A2 ↔ A3,
        :mod:`flexpath.method.feedforward`).
    coupling_prior_std : float, optional
        ``σ_r`` of the coupling coefficients (default ``prior_std``): smaller
        holds them nearer their prior (0) where the training path moves A2 and
        A3 together and cannot tell a joint's own preview from its partner's.
    gear_compliance : (6,) array_like, optional
        ``κ_e = K⁻¹``, rad/N·m: fit Eq. 4 on ``q̃_d = q_d + κ_e ∘ τ(q_d)``
        (the gear deflection of the desired motion, :mod:`flexpath.method.feedforward`;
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
    qd, qc_opt, n_d, sigma_v = _checked_signals(q_desired, q_command_opt, n_d, measurement_noise)
    _check_settings(prior_std, process_noise, prior, n_d, cycle_s, feature)
    theta0 = _prior_mean(prior, n_d, scheduled=scheduled, feature=feature, coupled=coupled)
    _check_models(prior, scheduled=scheduled, kinematics=kinematics, gear_compliance=gear_compliance, servo=servo)
    use = _used_samples(mask, qd.shape[0])
    qt = _controller_target(qd, target, kinematics=kinematics, cycle_s=cycle_s, gear_compliance=gear_compliance,
                            servo=servo)
    phi, sched = _regressors(qd, qt, use, n_d, prior=prior, scheduled=scheduled, kinematics=kinematics,
                             feature=feature, clip=clip, coupled=coupled)
    # y_k = q_c*(k) − u(k), NaN where the sample is not used
    y = np.where(use, qc_opt - qt, np.nan)
    P0 = _prior_covariance(theta0.shape[1], n_d, prior_std, coupled=coupled, coupling_prior_std=coupling_prior_std)
    theta = _ridge_solve(phi, y, theta0, P0, sigma_v, process_noise)
    return _controller(theta, phi, y, n_d, cycle_s=cycle_s, sched=sched, scheduled=scheduled, coupled=coupled,
                       trained_on=trained_on, model_quality=model_quality, gear_compliance=gear_compliance,
                       servo=servo)


def _checked_signals(q_desired: ArrayLike, q_command_opt: ArrayLike, n_d: int,
                     measurement_noise: ArrayLike) -> tuple[np.ndarray, np.ndarray, int, np.ndarray]:
    """``q_d``, ``q_c*`` (same shape, at least ``2 n_d`` samples), ``n_d`` and ``σ_v`` per joint, checked."""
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
    return qd, qc_opt, n_d, sigma_v


def _check_settings(prior_std: float, process_noise: float, prior: FeedforwardController | None, n_d: int,
                    cycle_s: float, feature: str) -> None:
    """Refuse ``σ_r <= 0``, a negative process noise, a prior of another size or cycle, an unknown feature."""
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


def _prior_mean(prior: FeedforwardController | None, n_d: int, *, scheduled: bool, feature: str,
                coupled: bool) -> np.ndarray:
    """``θ0`` (6, P): the prior's ``[r, s, c]`` per joint (0 = the standard controller), refusing to drop a block."""
    n_par = n_d * (1 + bool(scheduled) + bool(coupled))
    theta0 = np.zeros((N_JOINTS, n_par))
    if prior is None:
        return theta0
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
    return theta0


def _check_models(prior: FeedforwardController | None, *, scheduled: bool, kinematics: "Kinematics | None",
                  gear_compliance: ArrayLike | None, servo: ServoModel | None) -> None:
    """Refuse a fit that lacks the kinematics it needs or would drop the prior's gear or servo model."""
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


def _used_samples(mask: ArrayLike | None, n: int) -> np.ndarray:
    """``(n, 6)`` bool: the samples (per joint) the fit may use, from ``mask`` of shape (n,) or (n, 6)."""
    try:
        return sample_mask(mask, n)
    except ValueError as exc:
        raise ControllerError(str(exc)) from None


def _controller_target(qd: np.ndarray, target: np.ndarray | None, *, kinematics: "Kinematics | None",
                       cycle_s: float, gear_compliance: ArrayLike | None, servo: ServoModel | None) -> np.ndarray:
    """``u``: what Eq. 4 acts on (:func:`controller_target`; ``q_d`` without models), or the ``target`` given."""
    if target is None:
        return controller_target(qd, kinematics=kinematics, cycle_s=cycle_s, gear_compliance=gear_compliance,
                                 servo=servo)
    if np.shape(target) != qd.shape:
        raise ControllerError(f"fit_feedforward: target has shape {np.shape(target)}, q_desired {qd.shape}")
    return np.asarray(target, dtype=float)


def _schedule_range(qd: np.ndarray, use: np.ndarray, prior: FeedforwardController | None, *,
                    kinematics: "Kinematics", feature: str, clip: bool) -> tuple[np.ndarray, Any, np.ndarray]:
    """``(ψ̄, bounds or None, ψ̃)``: the prior's ``ψ̄`` and range, or the mean and range over the used samples."""
    if prior is not None and prior.scheduled:
        # the prior's (r, s) only mean the same controller with its own ψ̄ and range
        return prior.psi_ref, prior.psi_bounds, prior.schedule(qd, kinematics=kinematics)
    # ψ̄_j = mean of ψ_j over the samples used,  ψ̃_j = (ψ_j − ψ̄_j) / max(ψ̄_j, ψ_floor)
    psi = eq4.schedule_values(kinematics, qd, feature)
    psi_ref = np.array([psi[use[:, j], j].mean() if use[:, j].any() else psi[:, j].mean()
                        for j in range(N_JOINTS)])
    psi_t = eq4._relative_schedule(psi, psi_ref, feature)
    bounds = np.array([[psi_t[use[:, j], j].min() if use[:, j].any() else 0.0,
                        psi_t[use[:, j], j].max() if use[:, j].any() else 0.0]
                       for j in range(N_JOINTS)]).T if clip else None
    return psi_ref, bounds, psi_t


def _regressors(qd: np.ndarray, qt: np.ndarray, use: np.ndarray, n_d: int, *,
                prior: FeedforwardController | None, scheduled: bool, kinematics: "Kinematics | None",
                feature: str, clip: bool, coupled: bool) -> tuple[np.ndarray, dict[str, Any]]:
    """The regressors ``(N, 6, P)`` in the layout of ``theta`` and the schedule's fields (empty if not scheduled)."""
    # φ_k = [u(k+i) − u(k)]_{i=1..n_d}
    phi0 = phi = eq4.preview_regressors(qt, n_d)
    sched: dict[str, Any] = {}
    if scheduled:
        # [φ_i, φ_i ψ̃] with ψ̄ = mean squared lever arm over the samples used
        psi_ref, bounds, psi_t = _schedule_range(qd, use, prior, kinematics=kinematics, feature=feature, clip=clip)
        phi = np.concatenate([phi, phi * psi_t[:, :, None]], axis=2)
        sched["psi_ref"] = psi_ref
        sched["psi_bounds"] = bounds
        sched["feature"] = feature
    if coupled:
        # the partner's preview φ_i,P(j) for A2 and A3 (zero columns elsewhere: those c stay at the prior)
        phi = np.concatenate([phi, eq4.coupled_regressors(phi0)], axis=2)
    return phi, sched


def _prior_covariance(n_par: int, n_d: int, prior_std: float, *, coupled: bool,
                      coupling_prior_std: float | None) -> np.ndarray:
    """The diagonal of ``P0``: ``σ_r²`` per coefficient, ``σ_c²`` on the coupling block when given."""
    # P0 = diag(σ_r², …, σ_r², [σ_c², …, σ_c²])
    P0 = np.full(n_par, prior_std**2)
    if coupled and coupling_prior_std is not None:
        if not (coupling_prior_std > 0 and math.isfinite(coupling_prior_std)):
            raise ControllerError(f"coupling_prior_std must be > 0, got {coupling_prior_std!r}")
        P0[-n_d:] = coupling_prior_std**2
    return P0


def _ridge_solve(phi: np.ndarray, y: np.ndarray, theta0: np.ndarray, P0: np.ndarray, sigma_v: np.ndarray,
                 process_noise: float) -> np.ndarray:
    """``θ̂`` (6, P) of the Kalman filter over all samples (a ridge towards ``θ0`` for ``process_noise = 0``)."""
    # θ̂ = argmin Σ_k (y_k − φ_kᵀθ)² / σ_v²  +  (θ − θ0)ᵀ P0⁻¹ (θ − θ0)   per joint
    # (process_noise = 0; otherwise θ may drift as a random walk of variance Q per sample)
    rls = RecursiveLeastSquares(
        N_JOINTS, P0.shape[0], theta0=theta0, P0=P0, r=sigma_v**2, Q=process_noise**2
    )
    rls.fit(phi, y)
    return rls.theta


def _fit_quality(phi: np.ndarray, y: np.ndarray, theta: np.ndarray,
                 model_quality: Mapping[str, Any] | None) -> tuple[dict[str, Any], np.ndarray]:
    """``model_quality`` plus ``fit_rms_rad`` and ``fit_n_samples`` per joint, and the rms itself."""
    # e_k = y_k − φ_kᵀθ̂,   rms_j = √(Σ_k e_kj² / n_j) over the n_j samples used
    resid = y - np.einsum("kjn,jn->kj", phi, theta)
    cnt = np.isfinite(resid).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        fit_rms = np.sqrt(np.nansum(resid**2, axis=0) / cnt)
    quality = dict(model_quality or {})
    quality["fit_rms_rad"] = [float(v) for v in fit_rms]
    quality["fit_n_samples"] = [int(c) for c in cnt]
    return quality, fit_rms


def _controller(theta: np.ndarray, phi: np.ndarray, y: np.ndarray, n_d: int, *, cycle_s: float,
                sched: dict[str, Any], scheduled: bool, coupled: bool, trained_on: Mapping[str, Any] | None,
                model_quality: Mapping[str, Any] | None, gear_compliance: ArrayLike | None,
                servo: ServoModel | None) -> FeedforwardController:
    """The controller of the fitted ``θ̂ = [r, s, c]`` with its fit quality, models and provenance."""
    r = theta.T[:n_d]  # (n_d, 6)
    if scheduled:
        sched["s"] = theta.T[n_d:2 * n_d]
    if coupled:
        cpl = theta.T[-n_d:].copy()
        cpl[:, np.asarray(eq4.COUPLED_PARTNER) < 0] = 0.0
        sched["coupling"] = cpl
    quality, fit_rms = _fit_quality(phi, y, theta, model_quality)
    info = dict(trained_on or {})
    info.setdefault("created", datetime.now(timezone.utc).isoformat(timespec="seconds"))
    logger.info(
        "fitted feedforward controller n_d=%d on %d samples; fit rms %s rad",
        n_d, y.shape[0], np.array2string(fit_rms, precision=2),
    )
    return FeedforwardController(
        cycle_s=cycle_s, n_d=n_d, r=r, trained_on=info, model_quality=_finite_or_none(quality), **sched,
        gear_compliance=None if gear_compliance is None else np.asarray(gear_compliance, dtype=float),
        servo=servo,
    )
