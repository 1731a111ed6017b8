"""Frame registration of the external device from static poses: still windows, pairing, means, fit.

Conventions and symbols: :mod:`flexpath.method.calibration`.
"""

from __future__ import annotations

import dataclasses
import logging
from typing import Any

import numpy as np

from flexpath.method.calibration import Calibration, CalibrationError
from flexpath.records import TrackerData

_log = logging.getLogger(__name__)


# ---------------------------------------------------------------------------
# Frame registration
# ---------------------------------------------------------------------------


def register_frames(
    p_tracker: np.ndarray,
    p_robot: np.ndarray,
    *,
    min_extent_m: float = 0.05,
    max_rms_residual_m: float = 1e-3,
    meta: dict[str, Any] | None = None,
) -> Calibration:
    """Least-squares rigid registration of device poses to robot poses.

    Parameters
    ----------
    p_tracker : (P, 3) ndarray
        Poses measured by the device (static means), tracker frame, m.
    p_robot : (P, 3) ndarray
        The same poses from the robot, base frame, m.
    min_extent_m : float
        Smallest acceptable rms extent of the pose cloud along its thinnest
        principal axis, m.  Below it the poses are nearly collinear,
        coplanar or too close together: a warning is logged and
        ``poorly_spread`` is set.
    max_rms_residual_m : float
        Above this rms residual a warning suggests checking the pose pairing
        and the robot kinematics, m.
    meta : dict, optional
        Merged into the result's ``meta``.

    Returns
    -------
    Calibration
        ``R``, ``p``, per-pose residuals, ``spread_m``, ``poorly_spread``;
        clock offset and drift 0 (set them with :meth:`Calibration.with_clock`).

    Raises
    ------
    CalibrationError
        Fewer than 3 poses, NaN poses, or (numerically) collinear poses: the
        rotation about their line is then undetermined.

    Notes
    -----
    Kabsch/SVD solution of ``min Σ |R a_i + p − b_i|²`` over proper rotations::

        ā, b̄ = means;  H = Σ (a_i − ā)(b_i − b̄)ᵀ = U S Vᵀ
        R = V diag(1, 1, det(V Uᵀ)) Uᵀ,   p = b̄ − R ā
        residual_i = |R a_i + p − b_i|

    Spread: singular values of the centred robot poses divided by √P are
    the rms extents ``σ_1 ≥ σ_2 ≥ σ_3`` along the principal axes.  Cost O(P).
    """
    a = np.asarray(p_tracker, float)
    b = np.asarray(p_robot, float)
    if a.ndim != 2 or a.shape[1] != 3 or a.shape != b.shape:
        raise CalibrationError(
            f"register_frames needs p_tracker and p_robot of the same shape (P, 3); "
            f"got {a.shape} and {b.shape}"
        )
    n_poses = a.shape[0]
    if n_poses < 3:
        raise CalibrationError(
            f"register_frames got {n_poses} poses; at least 3 non-collinear poses are "
            "needed (10–15 well spread in the workspace are recommended)"
        )
    finite = np.all(np.isfinite(a), axis=1) & np.all(np.isfinite(b), axis=1)
    if not finite.all():
        raise CalibrationError(
            f"poses {np.flatnonzero(~finite).tolist()} contain NaN (no valid device "
            "samples in their window?); drop them before registering"
        )
    a_bar = a.mean(axis=0)
    b_bar = b.mean(axis=0)
    ac = a - a_bar
    bc = b - b_bar
    # σ_1 ≥ σ_2 ≥ σ_3: rms extents along the principal axes
    spread = np.linalg.svd(bc, compute_uv=False) / np.sqrt(n_poses)
    if spread[1] <= 1e-6 * (1.0 + spread[0]):
        raise CalibrationError(
            f"the {n_poses} poses are collinear (rms extents {spread} m): the rotation "
            "about their line is undetermined; add at least one pose off that line "
            "(better: 10–15 poses spread over the workspace in 3-D)"
        )
    # H = Σ (a_i − ā)(b_i − b̄)ᵀ = U S Vᵀ
    H = ac.T @ bc
    U, _, Vt = np.linalg.svd(H)
    V = Vt.T
    # R = V diag(1, 1, det(V Uᵀ)) Uᵀ
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(V @ U.T))])
    R = V @ D @ U.T
    # p = b̄ − R ā
    p = b_bar - R @ a_bar
    # residual_i = |R a_i + p − b_i|
    residuals = np.linalg.norm(a @ R.T + p - b, axis=1)
    poorly = bool(spread[2] < min_extent_m)
    if poorly:
        _log.warning(
            "calibration poses are poorly spread: rms extents %.3f, %.3f, %.3f m "
            "(thinnest below %.3f m: nearly collinear, coplanar or too small); the frame "
            "will extrapolate badly away from them — spread 10–15 poses over the "
            "workspace in 3-D",
            *spread,
            min_extent_m,
        )
    rms = float(np.sqrt(np.mean(residuals**2)))
    if rms > max_rms_residual_m:
        _log.warning(
            "calibration residuals are large (rms %.3f mm over %d poses): the arm's static error "
            "(gravity sag, joint zeros) or a set-up error (robot, tool frame, pairing, units); "
            "flexpath calibrate tells which",
            rms * 1e3,
            n_poses,
        )
    m: dict[str, Any] = {"n_poses": n_poses, "rms_residual_m": rms}
    m.update(meta or {})
    return Calibration(
        R=R, p=p, residuals_m=residuals, spread_m=spread, poorly_spread=poorly, meta=m,
        pose_residuals_m=a @ R.T + p - b,
    )


# ---------------------------------------------------------------------------
# Static poses: windows, pairing, means
# ---------------------------------------------------------------------------

#: Joint stillness threshold for creeping joints, relative to the speed of the motion between the poses
#: (:func:`calibrate_static`): 2 % of ~1 rad/s lets a wrist creep of several mrad/s count as still.
RELATIVE_STILL: float = 0.02


def static_windows(
    t: np.ndarray,
    signal: np.ndarray,
    *,
    max_speed: float,
    valid: np.ndarray | None = None,
    lag_s: float = 0.2,
    min_duration_s: float = 0.5,
    trim_s: float = 0.1,
) -> np.ndarray:
    """Time windows in which a signal stands still.

    Works for a robot joint log (``signal`` = ``q_motor`` (N, 6) rad,
    ``max_speed`` in rad/s), a robot TCP (m, m/s) or the device samples
    (``valid`` marks dropouts, which do not split a window).

    Parameters
    ----------
    t : (N,) ndarray
        Time stamps, s, increasing (any clock).
    signal : (N, D) ndarray
        The signal; its speed is measured with the Euclidean norm.
    max_speed : float
        A sample is still if the signal's mean speed over ``lag_s`` around
        it is below this, signal units per s.
    valid : (N,) bool ndarray, optional
        False for samples to ignore (NaN rows are ignored anyway).
    lag_s : float
        Span of the centred difference that measures the speed, s.  Longer
        spans average out measurement noise.
    min_duration_s : float
        Shortest window kept (after trimming), s.
    trim_s : float
        Shrink each still segment by this much at both ends (settling), s.

    Returns
    -------
    (P, 2) ndarray
        ``[start, end]`` of each window, s, on the clock of ``t``.

    Notes
    -----
    Speed at sample ``k`` over the valid samples only::

        v_k = |s_{k+h} − s_{k−h}| / (t_{k+h} − t_{k−h}),   h = round(lag_s / 2Δt)
    """
    t = np.asarray(t, float)
    s = np.asarray(signal, float)
    if s.ndim == 1:
        s = s[:, None]
    if t.ndim != 1 or s.shape[0] != t.size:
        raise ValueError(f"need t (N,) and signal (N, D); got {t.shape} and {s.shape}")
    ok = np.all(np.isfinite(s), axis=1)
    if valid is not None:
        ok &= np.asarray(valid, bool)
    idx = np.flatnonzero(ok)
    if idx.size < 3:
        return np.zeros((0, 2))
    tt = t[idx]
    ss = s[idx]
    dt = float(np.median(np.diff(tt)))
    h = max(1, int(round(lag_s / (2.0 * dt))))
    still = np.zeros(tt.size, dtype=bool)
    if tt.size > 2 * h:
        # v_k = |s_{k+h} − s_{k−h}| / (t_{k+h} − t_{k−h})
        v = np.linalg.norm(ss[2 * h :] - ss[: -2 * h], axis=1) / (tt[2 * h :] - tt[: -2 * h])
        still[h:-h] = v < max_speed
    edges = np.diff(np.r_[0, still.astype(np.int8), 0])
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1) - 1
    w = np.c_[tt[starts] + trim_s, tt[ends] - trim_s]
    return w[(w[:, 1] - w[:, 0]) >= min_duration_s]


def match_windows(
    robot_windows: np.ndarray,
    device_windows: np.ndarray,
    *,
    tol_s: float = 0.25,
) -> tuple[float, np.ndarray]:
    """Pair still windows of the robot log with those of the device.

    Parameters
    ----------
    robot_windows : (P, 2) ndarray
        Windows on the robot clock, s.
    device_windows : (Q, 2) ndarray
        Windows on the device clock, s.
    tol_s : float
        Largest mismatch of window centres after the shift, s.

    Returns
    -------
    offset_s : float
        Coarse clock offset (device − robot), s: mean centre difference of
        the pairs (accurate to a few tens of ms).
    pairs : (K, 2) int ndarray
        ``[robot index, device index]`` of each pair, K >= 3.

    Raises
    ------
    CalibrationError
        If fewer than 3 windows can be paired.

    Notes
    -----
    Every difference of a device centre and a robot centre is a candidate
    offset; the one pairing the most windows within ``tol_s`` wins (ties:
    smallest rms mismatch).  Cost O(P²Q²), fine for tens of poses.  The
    drift is negligible at this level (20 ppm · 100 s = 2 ms).
    """
    rw = np.asarray(robot_windows, float).reshape(-1, 2)
    dw = np.asarray(device_windows, float).reshape(-1, 2)
    cr = rw.mean(axis=1)
    cd = dw.mean(axis=1)
    best: tuple[int, float, float, np.ndarray] | None = None
    for o in (cd[None, :] - cr[:, None]).ravel():
        mis = cd[None, :] - (cr[:, None] + o)  # (P, Q)
        j = np.argmin(np.abs(mis), axis=1)
        err = mis[np.arange(cr.size), j]
        hit = np.abs(err) < tol_s
        # one device window per robot window
        _, first = np.unique(j[hit], return_index=True)
        ri = np.flatnonzero(hit)[first]
        count = ri.size
        if count == 0:
            continue
        rms = float(np.sqrt(np.mean(err[ri] ** 2)))
        if best is None or count > best[0] or (count == best[0] and rms < best[1]):
            best = (count, rms, o, np.c_[ri, j[ri]])
    if best is None or best[0] < 3:
        raise CalibrationError(
            f"could pair only {0 if best is None else best[0]} of {cr.size} robot still "
            f"windows with the {cd.size} device still windows; check that the device "
            "recorded the calibration run, and hold each pose still for ≥ 1 s"
        )
    pairs = best[3]
    offset = float(np.mean(cd[pairs[:, 1]] - cr[pairs[:, 0]]))
    return offset, pairs


def static_means(
    t: np.ndarray,
    x: np.ndarray,
    windows: np.ndarray,
    *,
    valid: np.ndarray | None = None,
    min_samples: int = 10,
) -> np.ndarray:
    """Average a signal over time windows (one point per static pose).

    Parameters
    ----------
    t : (M,) ndarray
        Time stamps, s, on the same clock as ``windows``.
    x : (M, 3) ndarray
        Positions (device samples or robot TCP), m.
    windows : (P, 2) ndarray
        ``[start, end]`` of each window, s.
    valid : (M,) bool ndarray, optional
        False for dropouts (NaN rows are skipped anyway).
    min_samples : int
        Windows with fewer valid samples give a NaN row (with a warning).

    Returns
    -------
    (P, 3) ndarray
        Mean position in each window, m.
    """
    t = np.asarray(t, float)
    x = np.asarray(x, float)
    ok = np.all(np.isfinite(x), axis=1)
    if valid is not None:
        ok &= np.asarray(valid, bool)
    w = np.asarray(windows, float).reshape(-1, 2)
    out = np.full((w.shape[0], x.shape[1]), np.nan)
    for i, (t0, t1) in enumerate(w):
        sel = ok & (t >= t0) & (t <= t1)
        if sel.sum() < min_samples:
            _log.warning(
                "static window %d [%.3f, %.3f] s has %d valid samples (< %d): skipped",
                i, t0, t1, int(sel.sum()), min_samples,
            )
            continue
        out[i] = x[sel].mean(axis=0)
    return out


def calibrate_static(
    t_robot: np.ndarray,
    x_robot: np.ndarray,
    tracker: TrackerData,
    *,
    q_motor: np.ndarray | None = None,
    robot_max_speed: float | None = None,
    device_max_speed_m_s: float = 5e-3,
    min_duration_s: float = 0.5,
    margin_s: float = 0.05,
    min_extent_m: float = 0.05,
    min_poses: int = 3,
    relative_still: float = RELATIVE_STILL,
) -> Calibration:
    """Frame calibration from a run of static poses held ~1 s each.

    Parameters
    ----------
    t_robot : (N,) ndarray
        Robot-clock time of the run, s.
    x_robot : (N, 3) ndarray
        Robot TCP, base frame, m (from the encoders: note that it does not
        contain the static gravity deflection of the arm, which then ends
        up in the calibration and its residuals).
    tracker : TrackerData
        The device samples of the same run.
    q_motor : (N, 6) ndarray, optional
        Joint log used to find the still windows (rad); default: ``x_robot``.
    robot_max_speed : float, optional
        Stillness threshold of the robot signal: default 2e-3 rad/s for
        joints, 2e-3 m/s for the TCP.
    device_max_speed_m_s : float
        Stillness threshold of the device samples, m/s (well above the
        noise: ≈ 0.7 mm/s rms over the 0.2 s difference span).
    min_duration_s : float
        Shortest usable still window, s.
    margin_s : float
        Averaging windows are shrunk by this at both ends, s.
    min_extent_m : float
        Passed to :func:`register_frames`.
    min_poses : int
        Fewest usable poses; fewer raise :class:`CalibrationError` saying
        what to do (the frame needs 3; the static compensation
        :data:`flexpath.method.static.MIN_POSES`).
    relative_still : float
        See the notes, dimensionless.

    Returns
    -------
    Calibration
        Frame from the registration; clock offset from the window pairing
        (coarse, ~10 ms; refine with :func:`estimate_clock`), drift 0.

    Raises
    ------
    CalibrationError
        Fewer than ``min_poses`` poses could be paired and averaged, or the
        registration fails (:func:`register_frames`).

    Notes
    -----
    The device's samples are what "still" means for the frame fit: both
    signals are averaged only where the device is still too.  A robot whose
    joints creep after a stop (friction: a few mrad/s on the wrist) has no
    still window at ``robot_max_speed``; when the robot log has fewer still
    windows than the device data, the joints' threshold is raised to
    ``relative_still`` times the speed of the motion between the poses (the
    90th percentile of the joint speed over the run), at least
    ``robot_max_speed``, and the windows found so are used if they are
    more (a warning names the creep).  Where nothing creeps the windows
    are those of ``robot_max_speed``.
    """
    signal = x_robot if q_motor is None else q_motor
    if robot_max_speed is None:
        robot_max_speed = 2e-3
    rw = static_windows(t_robot, signal, max_speed=robot_max_speed, min_duration_s=min_duration_s)
    dw = static_windows(
        tracker.t,
        tracker.xyz,
        valid=tracker.valid,
        max_speed=device_max_speed_m_s,
        min_duration_s=min_duration_s,
    )
    _log.info("static windows: %d in the robot log, %d in the device data", len(rw), len(dw))
    threshold = robot_max_speed
    if len(rw) < len(dw):
        rw, threshold = _creeping_windows(t_robot, signal, rw, len(dw), robot_max_speed=robot_max_speed,
                                          relative_still=relative_still, min_duration_s=min_duration_s)
    try:
        offset, pairs = match_windows(rw, dw)
    except CalibrationError as exc:
        raise CalibrationError(f"{exc}{_too_few_hint(threshold)}") from None
    # average both signals over the same interval (robot clock)
    lo = np.maximum(rw[pairs[:, 0], 0], dw[pairs[:, 1], 0] - offset) + margin_s
    hi = np.minimum(rw[pairs[:, 0], 1], dw[pairs[:, 1], 1] - offset) - margin_s
    keep = hi - lo > 0.5 * min_duration_s
    w_robot = np.c_[lo, hi][keep]
    b = static_means(t_robot, x_robot, w_robot)
    a = static_means(tracker.t, tracker.xyz, w_robot + offset, valid=tracker.valid)
    good = np.all(np.isfinite(a), axis=1) & np.all(np.isfinite(b), axis=1)
    if int(good.sum()) < min_poses:
        unit = "rad/s" if q_motor is not None else "m/s"
        device = ("; the device saw fewer poses still than the robot held: check that it recorded the whole run "
                  "(line of sight, its start and stop)" if len(dw) < len(rw) else "")
        raise CalibrationError(
            f"only {int(good.sum())} static poses could be paired and averaged ({len(rw)} still windows in the "
            f"robot log at {threshold:.3g} {unit}, {len(dw)} in the device data); the calibration needs at "
            f"least {min_poses}{device}{_too_few_hint(threshold)}"
        )
    meta_still: dict[str, Any] = {}
    if threshold != robot_max_speed:
        meta_still = {"robot_still_threshold": float(threshold)}
    cal = register_frames(
        a[good],
        b[good],
        min_extent_m=min_extent_m,
        meta={
            "method": "static poses",
            "n_robot_windows": len(rw),
            "n_device_windows": len(dw),
            "windows_robot_s": w_robot[good].tolist(),
            **meta_still,
        },
    )
    if q_motor is not None:
        cal = dataclasses.replace(cal, poses_q_rad=static_means(t_robot, q_motor, w_robot)[good])
    return cal.with_clock(offset, 0.0, source="static-window pairing (coarse, ~10 ms)")


def _creeping_windows(t: np.ndarray, signal: np.ndarray, rw: np.ndarray, n_device: int, *, robot_max_speed: float,
                      relative_still: float, min_duration_s: float) -> tuple[np.ndarray, float]:
    """The robot's still windows at a threshold relative to the motion, if they are more; and the threshold used."""
    t = np.asarray(t, float)
    s = np.asarray(signal, float).reshape(t.size, -1)
    dt = float(np.median(np.diff(t)))
    h = max(1, int(round(0.2 / (2.0 * dt))))
    if t.size <= 2 * h:
        return rw, robot_max_speed
    v = np.linalg.norm(s[2 * h:] - s[:-2 * h], axis=1) / (t[2 * h:] - t[:-2 * h])
    v = v[np.isfinite(v)]
    if v.size == 0:
        return rw, robot_max_speed
    threshold = max(robot_max_speed, relative_still * float(np.percentile(v, 90)))
    if threshold <= robot_max_speed:
        return rw, robot_max_speed
    rw2 = static_windows(t, s, max_speed=threshold, min_duration_s=min_duration_s)
    if len(rw2) <= len(rw):
        return rw, robot_max_speed
    # how fast the joints move inside the windows now found still (the creep)
    still = np.zeros(t.size, bool)
    for a, b in rw2:
        still |= (t >= a) & (t <= b)
    vk = np.r_[np.full(h, np.nan), np.linalg.norm(s[2 * h:] - s[:-2 * h], axis=1) / (t[2 * h:] - t[:-2 * h]),
               np.full(h, np.nan)]
    creep = float(np.nanmedian(vk[still])) if still.any() else float("nan")
    _log.warning(
        "the joints creep while the device sees the poses still: %d still windows in the robot log at %.3g, "
        "%d at %.3g (2 %% of the motion between the poses; the joints move %.3g there), %d in the device data; "
        "the poses are averaged where the device is still",
        len(rw), robot_max_speed, len(rw2), threshold, creep, n_device,
    )
    return rw2, threshold


def _too_few_hint(threshold: float) -> str:
    """What to do when too few poses are still (the end of a message)."""
    return (f"; hold each pose longer (flexpath export --path calibration --hold-s 2) and, if the joints creep "
            f"after a stop, raise the joints' stillness threshold above their creep (flexpath calibrate "
            f"--still-rad-s, now {threshold:.3g} rad/s; e.g. {max(2 * threshold, 0.02):.3g})")
