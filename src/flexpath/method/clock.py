"""The external device's clock against the robot's: offset and drift from a smooth motion; samples to the robot cycle.

On the robot side of the clock fit
----------------------------------
The robot TCP available at every cycle is ``x = f(q)`` from the
*motor-side* encoders.  The arm side, which the device sees, deflects from
it (``Δx = x_a − x``, Eq. 7).  The part of ``Δx`` along the direction of
motion is indistinguishable from a time shift: it biases the offset by
about ``Σ v·Δx / Σ |v|²``.  For a quasi-static deflection proportional to
the acceleration (``Δx = −C a``) the bias vanishes for a motion that starts
and ends at rest (``Σ v·a = Δ(|v|²)/2 = 0``); a deflection that lags the
acceleration by ``τ_d`` leaves a bias of about
``τ_d · C · Σ|a|² / Σ|v|²``, which grows with the curvature of the path.
Use a large, smooth motion (moderate ``|a|/|v|``) for the clock fit, not
the small fast circle.  :func:`estimate_clock` fits only the along-track
component of the misfit by default (the normal components carry no
first-order information on the time shift, only deflection and noise) and
a constant 3-D bias (calibration and gravity-sag errors) jointly with the
clock.  ``tests/method/test_measure.py`` measures the bias.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from typing import Any, Iterator, Literal

import numpy as np
from scipy.interpolate import CubicSpline

from flexpath.method.calibration import Calibration, CalibrationError
from flexpath.method.servo import motion_torques_along
from flexpath.records import TrackerData

_log = logging.getLogger(__name__)


# ---------------------------------------------------------------------------
# Clock
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class ClockEstimate:
    """Result of :func:`estimate_clock`; unpacks as ``offset_s, drift = est``.

    Attributes
    ----------
    offset_s : float
        Device clock reading at robot time 0, s.
    drift : float
        Relative rate error of the device clock, dimensionless.
    offset_std_s : float
        Standard error of ``offset_s`` from the fit's noise alone, s (does
        not include the bias from the deflection, see the module notes).
    drift_std : float
        Standard error of ``drift`` (0 if it was fixed).
    drift_fitted : bool
        Whether the drift was estimated or held fixed.
    rms_m : float
        rms misfit of the device samples after the fit, m.
    n_samples : int
        Device samples used.
    components : str
        ``"along"`` or ``"all"`` (see :func:`estimate_clock`).
    bias_m : (3,) tuple of float
        Constant position bias fitted with the clock (device − robot), m.
    ambiguous : bool
        Another shift within the search window fits almost as well (misfit
        variance < 4× the best): the motion repeats itself (e.g. circles),
        and the offset may be off by a period.  A warning is logged.
    """

    offset_s: float
    drift: float
    offset_std_s: float
    drift_std: float
    drift_fitted: bool
    rms_m: float
    n_samples: int
    components: str
    bias_m: tuple[float, float, float]
    ambiguous: bool

    def __iter__(self) -> Iterator[float]:
        yield self.offset_s
        yield self.drift

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of all fields."""
        return dataclasses.asdict(self)


def estimate_clock(
    t_robot: np.ndarray,
    x_robot: np.ndarray,
    tracker: TrackerData,
    R: np.ndarray,
    p: np.ndarray,
    *,
    offset_guess_s: float | None = None,
    search_s: float = 0.5,
    grid_step_s: float = 1e-3,
    fit_drift: bool | None = None,
    drift: float = 0.0,
    min_drift_span_s: float = 5.0,
    components: Literal["along", "all"] = "along",
    fit_bias: bool = True,
    min_speed_m_s: float = 0.05,
    max_iter: int = 30,
    q_motor: np.ndarray | None = None,
    model: Any = None,
    static: Calibration | None = None,
) -> ClockEstimate:
    """Estimate the device clock offset (and drift) from a motion run.

    Parameters
    ----------
    t_robot : (N,) ndarray
        Robot-clock time, s.
    x_robot : (N, 3) ndarray
        Robot TCP at each cycle (encoders are good enough), base frame, m.
        Smooth: it is interpolated with a cubic spline.
    tracker : TrackerData
        Device samples of the same run (device clock, tracker frame).
    R, p : (3, 3), (3,) ndarray
        Frame calibration tracker → robot base (m).
    offset_guess_s : float, optional
        Centre of the coarse search, s.  Default: first valid device stamp
        minus ``t_robot[0]`` (right if both recordings start together).
    search_s : float
        Half-width of the coarse search, s.
    grid_step_s : float
        Step of the coarse search, s.
    fit_drift : bool, optional
        Estimate the drift too.  Default: only if the run spans at least
        ``min_drift_span_s``.
    drift : float
        Drift used when it is not fitted (and as the start value).
    min_drift_span_s : float
        See ``fit_drift``, s.
    components : {"along", "all"}
        ``"along"``: fit only the misfit along the direction of motion (the
        only first-order information on a time shift; the normal deflection
        of the arm then does not enter); ``"all"``: all 3 components.
    fit_bias : bool
        Fit a constant 3-D position bias jointly (absorbs calibration and
        gravity-sag errors).
    min_speed_m_s : float
        With ``"along"``, samples slower than this are not used, m/s.
    max_iter : int
        Gauss–Newton iterations.
    q_motor : (N, 6) ndarray, optional
        The encoder joint angles of the run, rad.  With ``model`` the robot
        TCP is moved to the arm side by the predicted gear deflection
        (:func:`gear_deflection_tcp`) before the fit: the deflection under
        the motion's own torques otherwise biases each move's time shift by
        ±0.1 ms, which the drift takes up.
    model : RobotModel, optional
        The nominal robot model (``motion_torques`` and the robot file's
        ``joints.gear_stiffness``); see ``q_motor``.
    static : Calibration, optional
        The static-pose calibration of the same run (:func:`calibrate_static`,
        with ``meta["windows_robot_s"]`` and ``pose_residuals_m``): its pose
        residuals — the arm's pose-dependent static error (gravity sag,
        joint zero errors) — are interpolated along each move between its
        windows and subtracted.  Along the track a static error looks like a
        time shift of ``error / speed``, different on every move.

    Returns
    -------
    ClockEstimate
        Unpacks as ``offset_s, drift``.

    Raises
    ------
    CalibrationError
        Too few overlapping samples, or no motion.

    Notes
    -----
    Device stamps are referred to their centre ``t_c`` (which decorrelates
    offset and drift): the robot time of stamp ``k`` is::

        τ_k = τ_c + (t_dev,k − t_c) / (1 + δ),    offset = t_c − (1 + δ) τ_c

    1. Coarse: ``τ_c`` on a grid, cost = variance over ``k`` of
       ``y_k − X(τ_k)`` (linear interpolation, drift held at ``drift``).
    2. Refine: Gauss–Newton on ``θ = (τ_c, [δ], [b])`` with::

           r_k = t̂_kᵀ (y_k − X(τ_k) − b)    ("along", t̂ = X'/|X'|)
           r_k = y_k − X(τ_k) − b           ("all")
           ∂r/∂τ_c = −X'(τ_k),  ∂r/∂δ = X'(τ_k) (t_dev,k − t_c)/(1 + δ)²,  ∂r/∂b = −I

       (projected on ``t̂_k`` for "along").  Cost O(M) per iteration.

    The encoder TCP lags the arm-side TCP that the device sees; its
    along-track part biases the offset (module notes).
    """
    t_robot = np.asarray(t_robot, float)
    x_robot = np.asarray(x_robot, float)
    if t_robot.ndim != 1 or x_robot.shape != (t_robot.size, 3):
        raise ValueError(
            f"need t_robot (N,) and x_robot (N, 3); got {t_robot.shape} and {x_robot.shape}"
        )
    if components not in ("along", "all"):
        raise ValueError(f"components must be 'along' or 'all', got {components!r}")
    t_dev, y = _device_samples(tracker, R, p)
    if q_motor is not None and model is not None:
        x_robot = x_robot + gear_deflection_tcp(model, t_robot, q_motor)
    static_error = _StaticError.of(static, t_robot, x_robot)
    t_c = float(np.mean(t_dev))
    u = t_dev - t_c
    if offset_guess_s is None:
        offset_guess_s = float(t_dev[0] - float(t_robot[0]))
    if fit_drift is None:
        fit_drift = (u[-1] - u[0]) >= min_drift_span_s
    tau_start, ambiguous = _coarse_search(t_robot, x_robot, y, u, t_c, offset_guess_s=offset_guess_s,
                                          search_s=search_s, grid_step_s=grid_step_s, drift=drift)
    fit = _ClockFit(spline=CubicSpline(t_robot, x_robot, axis=0), y=y, u=u,
                    t0=float(t_robot[0]), t1=float(t_robot[-1]), components=components,
                    min_speed_m_s=min_speed_m_s, fit_drift=fit_drift, fit_bias=fit_bias,
                    static_error=static_error)
    theta_tau, theta_delta, b, J, r = _gauss_newton(fit, tau_start, float(drift), max_iter)
    est = _clock_estimate(fit, J, r, theta_tau, theta_delta, b, t_c, ambiguous)
    _log.info(
        "clock: offset %.6f s ± %.1f µs, drift %.2e, rms misfit %.3f mm (%d samples)",
        est.offset_s, est.offset_std_s * 1e6, est.drift, est.rms_m * 1e3, est.n_samples,
    )
    return est


def _device_samples(tracker: TrackerData, R: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Valid device stamps ``t_dev`` and their positions ``y_k = R x_k + p`` in the robot base frame."""
    R = np.asarray(R, float)
    p = np.asarray(p, float)
    ok = np.asarray(tracker.valid, bool) & np.all(np.isfinite(tracker.xyz), axis=1)
    if ok.sum() < 20:
        raise CalibrationError(
            f"only {int(ok.sum())} valid device samples; record a motion of several seconds"
        )
    t_dev = np.asarray(tracker.t, float)[ok]
    # y_k = R x_k + p
    y = np.asarray(tracker.xyz, float)[ok] @ R.T + p
    return t_dev, y


def _coarse_search(t_robot: np.ndarray, x_robot: np.ndarray, y: np.ndarray, u: np.ndarray, t_c: float, *,
                   offset_guess_s: float, search_s: float, grid_step_s: float,
                   drift: float) -> tuple[float, bool]:
    """Step 1: the best ``τ_c`` on a grid (drift held), and whether a rival shift fits almost as well."""
    t0, t1 = float(t_robot[0]), float(t_robot[-1])
    # --- 1. coarse grid on τ_c (linear interpolation, subsampled) ----------
    sub = np.linspace(0, u.size - 1, min(u.size, 2000)).astype(int)
    tau_c0 = (t_c - offset_guess_s) / (1.0 + drift)
    grid = tau_c0 + np.arange(-search_s, search_s + 0.5 * grid_step_s, grid_step_s)
    costs = np.full(grid.size, np.inf)
    for i, tau_c in enumerate(grid):
        tau = tau_c + u[sub] / (1.0 + drift)
        inside = (tau >= t0) & (tau <= t1)
        if inside.sum() < 0.5 * sub.size:
            continue
        X = np.column_stack([np.interp(tau[inside], t_robot, x_robot[:, j]) for j in range(3)])
        r = y[sub][inside] - X
        costs[i] = np.mean(np.sum((r - r.mean(axis=0)) ** 2, axis=1))
    if not np.isfinite(costs).any():
        raise CalibrationError(
            f"device and robot recordings do not overlap for any offset within "
            f"{offset_guess_s:.3f} ± {search_s} s; pass offset_guess_s (e.g. from "
            "calibrate_static) or widen search_s"
        )
    i_best = int(np.argmin(costs))
    if i_best in (0, grid.size - 1):
        _log.warning(
            "clock offset at the edge of the search window (%.3f ± %.3f s); widen search_s",
            offset_guess_s, search_s,
        )
    return float(grid[i_best]), _has_rival(grid, costs, i_best, grid_step_s, drift)


def _has_rival(grid: np.ndarray, costs: np.ndarray, i_best: int, grid_step_s: float, drift: float) -> bool:
    """Whether another local minimum of the coarse cost is almost as good (warns if so)."""
    # a competing local minimum almost as good as the best one means the
    # motion (nearly) repeats itself within the search window
    fin = np.where(np.isfinite(costs), costs, np.inf)
    is_min = np.r_[False, (fin[1:-1] <= fin[:-2]) & (fin[1:-1] <= fin[2:]), False]
    far = np.abs(np.arange(grid.size) - i_best) * grid_step_s > 0.02
    rivals = np.flatnonzero(is_min & far & (fin < 4.0 * fin[i_best]))
    ambiguous = rivals.size > 0
    if ambiguous:
        i_rival = int(rivals[np.argmin(fin[rivals])])
        _log.warning(
            "clock offset is ambiguous: the misfit at a shift of %+.3f s is almost as "
            "small (%.3g vs %.3g mm rms); the motion repeats itself — use a non-periodic "
            "motion or narrow search_s around a better offset_guess_s",
            (grid[i_best] - grid[i_rival]) * (1.0 + drift),
            np.sqrt(fin[i_rival]) * 1e3,
            np.sqrt(fin[i_best]) * 1e3,
        )
    return ambiguous


@dataclass(frozen=True)
class _ClockFit:
    """What the Gauss–Newton refinement fits: robot TCP spline, device samples and the model's options."""

    spline: CubicSpline
    y: np.ndarray
    u: np.ndarray
    t0: float
    t1: float
    components: str
    min_speed_m_s: float
    fit_drift: bool
    fit_bias: bool
    static_error: "_StaticError | None" = None


def gear_deflection_tcp(model: Any, t_robot: np.ndarray, q_motor: np.ndarray) -> np.ndarray:
    """Arm-side minus encoder TCP predicted from the gears' deflection under the motion's torques, (N, 3) m.

    ``fk(q − K⁻¹ τ) − fk(q)`` with ``τ = M(q) q̈ + C(q, q̇) q̇`` of the nominal
    model (gravity left out: the static sag is in the pose residuals) and
    ``K`` its ``joints.gear_stiffness``; ``q̇``, ``q̈`` by central
    differences at the log's median cycle.  Zeros (with an info line) for a
    model without rigid-body dynamics or gear stiffnesses.
    """
    q = np.asarray(q_motor, float)
    t = np.asarray(t_robot, float)
    zeros = np.zeros((q.shape[0], 3))
    torques = getattr(model, "motion_torques", None)
    params = getattr(model, "params", None)
    try:
        K = np.asarray(params.arr("joints", "gear_stiffness"), float) if params is not None else None
    except (KeyError, ValueError):
        K = None
    if torques is None or K is None or K.shape != (q.shape[1],) or not np.all(np.isfinite(K) & (K > 0)):
        _log.info("clock fit: the robot model has no gear stiffnesses or dynamics; the encoder TCP is used as is")
        return zeros
    if q.shape[0] < 2:
        return zeros  # no cycle to difference at (fewer than 3 samples: motion_torques_along gives zeros)
    cycle_s = float(np.median(np.diff(t)))
    dq = motion_torques_along(torques, q, cycle_s) / K
    if not np.all(np.isfinite(dq)):
        return zeros
    return model.fk_many(q - dq) - model.fk_many(q)


@dataclass(frozen=True)
class _StaticError:
    """The static pose residuals (device − robot) and where the robot TCP was at each pose, for interpolation."""

    windows: np.ndarray  # (P, 2) robot time
    residuals: np.ndarray  # (P, 3) m
    centres: np.ndarray  # (P, 3) robot TCP in each window, m

    @classmethod
    def of(cls, static: Calibration | None, t_robot: np.ndarray, x_robot: np.ndarray) -> "_StaticError | None":
        if static is None:
            return None
        w = np.asarray(static.meta.get("windows_robot_s", []), float).reshape(-1, 2)
        e = np.asarray(static.pose_residuals_m, float).reshape(-1, 3)
        if w.shape[0] < 2 or w.shape[0] != e.shape[0]:
            _log.warning("clock fit: the static calibration has no pose windows matching its residuals; "
                         "the static pose errors are not taken out")
            return None
        order = np.argsort(w[:, 0])
        w, e = w[order], e[order]
        centres = np.column_stack([np.interp(w.mean(axis=1), t_robot, x_robot[:, j]) for j in range(3)])
        return cls(windows=w, residuals=e, centres=centres)

    def at(self, tau: np.ndarray, x: np.ndarray) -> np.ndarray:
        """The static error at robot times ``tau`` (robot TCP ``x`` there), (n, 3) m.

        Inside a window its residual; on the move from pose ``i`` to ``i+1``
        the residuals blended by the progress along the chord,
        ``f = clip((x − c_i)·(c_{i+1} − c_i) / |c_{i+1} − c_i|², 0, 1)``;
        before the first and after the last window theirs.
        """
        w, e, c = self.windows, self.residuals, self.centres
        i = np.clip(np.searchsorted(w[:, 0], tau, side="right") - 1, 0, w.shape[0] - 1)
        out = e[i].copy()
        move = (tau > w[i, 1]) & (i < w.shape[0] - 1)
        if move.any():
            k = np.flatnonzero(move)
            a, b = c[i[k]], c[i[k] + 1]
            chord = b - a
            f = np.einsum("ni,ni->n", x[k] - a, chord) / np.maximum(np.einsum("ni,ni->n", chord, chord), 1e-12)
            f = np.clip(f, 0.0, 1.0)
            out[k] = e[i[k]] + f[:, None] * (e[i[k] + 1] - e[i[k]])
        return out


def _gauss_newton(fit: _ClockFit, theta_tau: float, theta_delta: float,
                  max_iter: int) -> tuple[float, float, np.ndarray, np.ndarray, np.ndarray]:
    """Step 2: Gauss–Newton on ``θ = (τ_c, [δ], [b])``; returns them and the last ``J``, ``r``."""
    dspline = fit.spline.derivative()
    b = np.zeros(3)
    J = r = None
    for _ in range(max_iter):
        r, J = _residuals(fit, dspline, theta_tau, theta_delta, b)
        step = np.linalg.lstsq(J, -r, rcond=None)[0]
        theta_tau += step[0]
        k = 1
        if fit.fit_drift:
            theta_delta += step[1]
            k = 2
        if fit.fit_bias:
            b = b + step[k : k + 3]
        if abs(step[0]) < 1e-10 and (not fit.fit_drift or abs(step[1]) < 1e-12):
            break
    else:
        _log.warning("estimate_clock: Gauss–Newton did not converge in %d iterations", max_iter)
    assert J is not None and r is not None
    return theta_tau, theta_delta, b, J, r


def _residuals(fit: _ClockFit, dspline, theta_tau: float, theta_delta: float,
               b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Residuals ``r`` and Jacobian ``∂r/∂θ`` at ``θ`` ("along": projected on ``t̂``)."""
    u = fit.u
    tau = theta_tau + u / (1.0 + theta_delta)
    use = (tau >= fit.t0) & (tau <= fit.t1)
    Xd = dspline(tau[use])
    if fit.components == "along":
        speed = np.linalg.norm(Xd, axis=1)
        fast = speed >= fit.min_speed_m_s
        sel = np.flatnonzero(use)[fast]
        Xd = Xd[fast]
        that = Xd / speed[fast, None]
    else:
        sel = np.flatnonzero(use)
    if sel.size < 20:
        raise CalibrationError(
            f"only {sel.size} device samples overlap a moving robot; record a motion "
            f"faster than {fit.min_speed_m_s} m/s for several seconds"
        )
    X = fit.spline(tau[sel])
    res = fit.y[sel] - X - b  # (n, 3)
    if fit.static_error is not None:
        res = res - fit.static_error.at(tau[sel], X)
    cols = [-Xd]  # ∂res/∂τ_c
    if fit.fit_drift:
        # ∂res/∂δ = X'(τ) (t_dev − t_c)/(1 + δ)²
        cols.append(Xd * (u[sel] / (1.0 + theta_delta) ** 2)[:, None])
    if fit.fit_bias:
        cols.extend([-np.broadcast_to(e, res.shape) for e in np.eye(3)])
    if fit.components == "along":
        # r = t̂ᵀ res, ∂r/∂θ = t̂ᵀ ∂res/∂θ
        return (np.einsum("ni,ni->n", that, res),
                np.column_stack([np.einsum("ni,ni->n", that, c) for c in cols]))
    return res.ravel(), np.column_stack([c.ravel() for c in cols])


def _clock_estimate(fit: _ClockFit, J: np.ndarray, r: np.ndarray, theta_tau: float, theta_delta: float,
                    b: np.ndarray, t_c: float, ambiguous: bool) -> ClockEstimate:
    """Offset, drift and their standard errors from the converged fit."""
    n_par = 1 + (1 if fit.fit_drift else 0) + (3 if fit.fit_bias else 0)
    dof = max(1, r.size - n_par)
    sigma2 = float(r @ r) / dof
    cov = sigma2 * np.linalg.pinv(J.T @ J)
    # offset = t_c − (1 + δ) τ_c;  ∂/∂τ_c = −(1 + δ),  ∂/∂δ = −τ_c
    g = np.zeros(n_par)
    g[0] = -(1.0 + theta_delta)
    if fit.fit_drift:
        g[1] = -theta_tau
    offset = t_c - (1.0 + theta_delta) * theta_tau
    n_used = int(r.size if fit.components == "along" else r.size // 3)
    rms = float(np.sqrt(np.mean(r**2)))
    return ClockEstimate(
        offset_s=float(offset),
        drift=float(theta_delta),
        offset_std_s=float(np.sqrt(g @ cov @ g)),
        drift_std=float(np.sqrt(cov[1, 1])) if fit.fit_drift else 0.0,
        drift_fitted=bool(fit.fit_drift),
        rms_m=rms,
        n_samples=n_used,
        components=fit.components,
        bias_m=(float(b[0]), float(b[1]), float(b[2])),
        ambiguous=bool(ambiguous),
    )


# ---------------------------------------------------------------------------
# Device samples on the robot frame and clock
# ---------------------------------------------------------------------------


def to_robot(
    tracker: TrackerData,
    calibration: Calibration,
    t_robot: np.ndarray,
    *,
    max_gap_s: float | None = None,
) -> np.ndarray:
    """Device samples in the robot base frame, interpolated to the robot cycle.

    Parameters
    ----------
    tracker : TrackerData
        Raw device samples (device clock, tracker frame).
    calibration : Calibration
        Frame and clock of the device.
    t_robot : (N,) ndarray
        Robot-clock instants wanted, s.
    max_gap_s : float, optional
        Largest spacing (robot time) of the two valid samples bracketing an
        instant for it to be interpolated, s.  Default: 1.5 × the median
        sample interval, so a single lost sample already masks its span.

    Returns
    -------
    (N, 3) ndarray
        TCP in the robot base frame, m; NaN outside the recording and
        wherever the bracketing valid samples are farther apart than
        ``max_gap_s`` (dropouts are never bridged beyond that).

    Notes
    -----
    Valid samples are split into segments at gaps above ``max_gap_s``; each
    segment with ≥ 4 samples is interpolated with a cubic spline (linear for
    2–3 samples), only within its own time span.
    """
    t_robot = np.asarray(t_robot, float)
    out = np.full((t_robot.size, 3), np.nan)
    ok = np.asarray(tracker.valid, bool) & np.all(np.isfinite(tracker.xyz), axis=1)
    if ok.sum() < 2:
        return out
    tau = calibration.robot_time(np.asarray(tracker.t, float)[ok])
    y = calibration.to_robot_frame(np.asarray(tracker.xyz, float)[ok])
    if max_gap_s is None:
        all_tau = calibration.robot_time(np.asarray(tracker.t, float))
        max_gap_s = 1.5 * float(np.median(np.diff(all_tau)))
    cuts = np.flatnonzero(np.diff(tau) > max_gap_s) + 1
    for seg in np.split(np.arange(tau.size), cuts):
        if seg.size < 2:
            continue
        ts, ys = tau[seg], y[seg]
        inside = (t_robot >= ts[0]) & (t_robot <= ts[-1])
        if not inside.any():
            continue
        if seg.size >= 4:
            out[inside] = CubicSpline(ts, ys, axis=0)(t_robot[inside])
        else:
            out[inside] = np.column_stack(
                [np.interp(t_robot[inside], ts, ys[:, j]) for j in range(3)]
            )
    return out
