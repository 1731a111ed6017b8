"""Calibration of the external TCP device to the robot frame and clock.

Workflow (DOMAIN §2, "Elasticity")
----------------------------------
1. **Frame** — run a path of static poses, each held about 1 s.  Find the
   still segments in the robot log (:func:`static_windows` on the joints)
   and in the device data, pair them (:func:`match_windows`, which also
   gives the clock offset to a few tens of ms), average both signals in
   each pose (:func:`static_means`) and register the two point sets
   (:func:`register_frames`).  :func:`calibrate_static` does all of it.
2. **Clock** — run a smooth motion at speed and estimate the device clock
   offset and drift precisely (:func:`estimate_clock`, ≪ 1 ms).
3. **Use** — :func:`to_robot` maps the device samples of any run to the
   robot frame and to the robot cycle, leaving dropouts as NaN.

Conventions (same as :class:`flexpath.measure.tracker.TrackerParams`)::

    x_robot = R · x_tracker + p
    t_dev   = offset + (1 + drift) · t_robot

Symbols: ``R``, ``p`` tracker → robot base; ``a_i`` pose ``i`` measured by
the device (tracker frame), ``b_i`` the same pose from the robot (base
frame); ``τ`` robot time of a device stamp; ``X(τ)`` the robot TCP
interpolated in time; ``y_k = R x_k + p`` device sample ``k`` in the robot
frame.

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
clock.  ``tests/test_measure.py`` measures the bias.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path as FilePath
from typing import Any, Iterator, Literal

import numpy as np
import tomli_w
from scipy.interpolate import CubicSpline

from ..io import atomic_write_text
from ..records import TrackerData

_log = logging.getLogger(__name__)

#: Identifier written as ``format`` in calibration files.
CALIBRATION_FORMAT: str = "flexpath.calibration"
#: Version of the calibration file layout.
CALIBRATION_VERSION: int = 1


class CalibrationError(ValueError):
    """Calibration impossible, or a calibration file is missing or invalid.

    The message names the file and field (if any) and what to do.
    """


# ---------------------------------------------------------------------------
# The calibration result and its file
# ---------------------------------------------------------------------------


def _frozen_array(a: Any, shape: tuple[int, ...] | None = None) -> np.ndarray:
    arr = np.array(a, dtype=float)
    if shape is not None and arr.shape != shape:
        raise ValueError(f"expected shape {shape}, got {arr.shape}")
    arr.setflags(write=False)
    return arr


def _is_rotation(R: np.ndarray, tol: float = 1e-6) -> bool:
    return (
        R.shape == (3, 3)
        and bool(np.all(np.isfinite(R)))
        and np.allclose(R.T @ R, np.eye(3), atol=tol)
        and np.linalg.det(R) > 0.0
    )


@dataclass(frozen=True, eq=False)
class Calibration:
    """Frame and clock of the external device relative to the robot.

    Attributes
    ----------
    R : (3, 3) ndarray
        Rotation tracker frame → robot base frame (``x_robot = R x_tracker + p``).
    p : (3,) ndarray
        Origin of the tracker frame in the robot base frame, m.
    clock_offset_s : float
        Device clock reading at robot time 0, s.
    clock_drift : float
        Relative rate error of the device clock, dimensionless
        (``t_dev = offset + (1 + drift) t_robot``).
    residuals_m : (P,) ndarray
        Distance between each registered pose and its image, m.
    spread_m : (3,) ndarray
        Principal rms extents of the pose cloud (largest first), m; NaN if
        the calibration was not made by registration.
    poorly_spread : bool
        True if the poses were too flat, too thin or too small
        (see :func:`register_frames`).
    pose_residuals_m : (P, 3) ndarray
        Per pose, the registered device position minus the robot's
        (``R a_i + p − b_i``), m: after the rigid registration, what is left
        is the arm's pose-dependent static error (gear sag under gravity,
        joint zero errors), from which :mod:`flexpath.learn.static` fits its
        compensation; empty when unknown (files written before it).
    poses_q_rad : (P, 6) ndarray
        The encoder joint angles of the poses, rad (empty when unknown).
    meta : dict
        Free metadata (TOML-serialisable values): how the clock was found,
        number of poses, dates, device …
    """

    R: np.ndarray
    p: np.ndarray
    clock_offset_s: float = 0.0
    clock_drift: float = 0.0
    residuals_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    spread_m: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    poorly_spread: bool = False
    meta: dict[str, Any] = field(default_factory=dict)
    pose_residuals_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    poses_q_rad: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))

    def __post_init__(self) -> None:
        R = _frozen_array(self.R)
        if not _is_rotation(R):
            raise ValueError(
                "Calibration.R must be a proper 3×3 rotation (RᵀR = I, det = +1)"
            )
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "p", _frozen_array(self.p, (3,)))
        object.__setattr__(self, "residuals_m", _frozen_array(self.residuals_m).reshape(-1))
        object.__setattr__(self, "spread_m", _frozen_array(self.spread_m, (3,)))
        object.__setattr__(self, "clock_offset_s", float(self.clock_offset_s))
        object.__setattr__(self, "clock_drift", float(self.clock_drift))
        object.__setattr__(self, "poorly_spread", bool(self.poorly_spread))
        object.__setattr__(self, "meta", dict(self.meta))
        res = _frozen_array(self.pose_residuals_m).reshape(-1, 3)
        qs = _frozen_array(self.poses_q_rad).reshape(-1, 6)
        if qs.shape[0] and qs.shape[0] != res.shape[0]:
            raise ValueError(f"Calibration: poses_q_rad has {qs.shape[0]} poses but pose_residuals_m "
                             f"{res.shape[0]}; give both for the same poses (or poses_q_rad empty)")
        object.__setattr__(self, "pose_residuals_m", res)
        object.__setattr__(self, "poses_q_rad", qs)

    # -- use -------------------------------------------------------------

    def to_robot_frame(self, xyz: np.ndarray) -> np.ndarray:
        """Map ``(..., 3)`` tracker-frame positions (m) to the robot base frame (m)."""
        # x_robot = R x_tracker + p
        return np.asarray(xyz, float) @ self.R.T + self.p

    def robot_time(self, t_dev: np.ndarray) -> np.ndarray:
        """Robot-clock time (s) of device stamps ``t_dev`` (s)."""
        # t_robot = (t_dev − offset) / (1 + drift)
        return (np.asarray(t_dev, float) - self.clock_offset_s) / (1.0 + self.clock_drift)

    def with_clock(self, offset_s: float, drift: float, *, source: str = "") -> "Calibration":
        """The same frame with another clock; ``source`` goes to ``meta['clock_source']``."""
        meta = dict(self.meta)
        if source:
            meta["clock_source"] = source
        return dataclasses.replace(
            self, clock_offset_s=float(offset_s), clock_drift=float(drift), meta=meta
        )

    @property
    def rms_residual_m(self) -> float:
        """rms of :attr:`residuals_m`, m (NaN without residuals)."""
        r = self.residuals_m
        return float(np.sqrt(np.mean(r**2))) if r.size else math.nan

    # -- I/O -------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """The TOML document as a dict (lists for arrays)."""
        return {
            "format": CALIBRATION_FORMAT,
            "version": CALIBRATION_VERSION,
            "frame": {"R": self.R.tolist(), "p": self.p.tolist()},
            "clock": {"offset_s": self.clock_offset_s, "drift": self.clock_drift},
            "quality": {
                "residuals_m": self.residuals_m.tolist(),
                "spread_m": self.spread_m.tolist(),
                "poorly_spread": self.poorly_spread,
            },
            "meta": _toml_safe(self.meta, "meta"),
            **({"poses": {"residual_m": self.pose_residuals_m.tolist(),
                          "q_rad": self.poses_q_rad.tolist()}} if self.pose_residuals_m.size else {}),
        }

    def to_toml(self, path: str | os.PathLike[str], *, overwrite: bool = False) -> None:
        """Write the calibration to a TOML file, atomically (:func:`flexpath.io.atomic_write_text`).

        Parameters
        ----------
        path : str or PathLike
            The file to write.
        overwrite : bool
            Replace an existing file; without it an existing file is refused and kept.

        Raises
        ------
        CalibrationError
            If ``meta`` holds values TOML cannot represent (nothing is written).
        FileExistsError
            ``path`` exists and ``overwrite`` is False.
        """
        atomic_write_text(path, tomli_w.dumps(self.to_dict()), overwrite=overwrite)
        _log.info("calibration written to %s", path)

    @classmethod
    def from_toml(cls, path: str | os.PathLike[str]) -> "Calibration":
        """Read a calibration written by :meth:`to_toml`.

        Raises
        ------
        CalibrationError
            If the file is missing, not TOML, or a field is missing or
            invalid; the message names the file, the field and what to write.
        """
        path = FilePath(path)
        try:
            raw = path.read_bytes()
        except FileNotFoundError:
            raise CalibrationError(
                f"{path}: calibration file not found; run the calibration "
                "(calibrate_static + estimate_clock) and save it with Calibration.to_toml"
            ) from None
        try:
            doc = tomllib.loads(raw.decode("utf-8"))
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise CalibrationError(f"{path}: not a valid UTF-8 TOML file ({exc})") from None
        rd = _FieldReader(path, doc)
        fmt = rd.get("format", "the string \"flexpath.calibration\"")
        if fmt != CALIBRATION_FORMAT:
            raise CalibrationError(
                f"{path}: field 'format' is {fmt!r}; write format = \"{CALIBRATION_FORMAT}\""
            )
        version = rd.get("version", f"the integer {CALIBRATION_VERSION}")
        if version != CALIBRATION_VERSION:
            raise CalibrationError(
                f"{path}: field 'version' is {version!r}; this flexpath reads "
                f"version = {CALIBRATION_VERSION}"
            )
        R = rd.array(
            "frame.R",
            (3, 3),
            "the 3×3 rotation tracker → robot base as [[r11, r12, r13], [r21, …], [r31, …]]",
        )
        if not _is_rotation(R):
            raise CalibrationError(
                f"{path}: field 'frame.R' is not a proper rotation (RᵀR ≠ I within 1e-6 "
                "or det ≠ +1); write the 3×3 orthonormal rotation tracker → robot base, "
                "rows as lists"
            )
        p = rd.array("frame.p", (3,), "the tracker origin in the robot base frame [x, y, z] in m")
        offset = rd.number("clock.offset_s", "the device clock reading at robot time 0, in s")
        drift = rd.number(
            "clock.drift", "the relative rate error of the device clock, e.g. 2e-05 for 20 ppm"
        )
        residuals = rd.array(
            "quality.residuals_m", None, "a list of per-pose residuals in m (may be empty: [])"
        )
        spread = rd.array(
            "quality.spread_m", (3,), "the 3 principal rms extents of the poses in m (nan if unknown)",
            allow_nan=True,
        )
        poorly = rd.get("quality.poorly_spread", "true or false")
        if not isinstance(poorly, bool):
            raise CalibrationError(
                f"{path}: field 'quality.poorly_spread' is {poorly!r}; write true or false"
            )
        meta = doc.get("meta", {})
        if not isinstance(meta, dict):
            raise CalibrationError(f"{path}: field 'meta' must be a table ([meta])")
        pose_res, pose_q = np.zeros((0, 3)), np.zeros((0, 6))
        if "poses" in doc:  # optional (files written before flexpath kept the poses)
            pose_res = rd.array("poses.residual_m", None, "per pose [dx, dy, dz] in m: the registered device "
                                "minus the robot TCP", columns=3)
            pose_q = rd.array("poses.q_rad", None, "per pose the six encoder joint angles in rad ([] if unknown)",
                              columns=6)
            if pose_q.size and pose_q.shape[0] != pose_res.shape[0]:
                raise CalibrationError(f"{path}: field 'poses.q_rad' must hold six joint angles for each of the "
                                       f"{pose_res.shape[0]} poses of 'poses.residual_m', got shape {pose_q.shape}")
        return cls(
            R=R,
            p=p,
            clock_offset_s=offset,
            clock_drift=drift,
            residuals_m=residuals,
            spread_m=spread,
            poorly_spread=poorly,
            meta=meta,
            pose_residuals_m=pose_res.reshape(-1, 3),
            poses_q_rad=pose_q.reshape(-1, 6),
        )


class _FieldReader:
    """Fetch dotted fields from a TOML document with messages naming them."""

    def __init__(self, path: FilePath, doc: dict[str, Any]) -> None:
        self.path = path
        self.doc = doc

    def get(self, name: str, what: str) -> Any:
        node: Any = self.doc
        for part in name.split("."):
            if not isinstance(node, dict) or part not in node:
                raise CalibrationError(f"{self.path}: field '{name}' missing; write {what}")
            node = node[part]
        return node

    def number(self, name: str, what: str) -> float:
        v = self.get(name, what)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise CalibrationError(
                f"{self.path}: field '{name}' is {v!r}, not a finite number; write {what}"
            )
        return float(v)

    def array(
        self, name: str, shape: tuple[int, ...] | None, what: str, *, allow_nan: bool = False,
        columns: int | None = None,
    ) -> np.ndarray:
        v = self.get(name, what)
        bad = CalibrationError(
            f"{self.path}: field '{name}' is {v!r}, not "
            + (f"an array of shape {shape}" if shape else "a list of numbers")
            + f"; write {what}"
        )
        try:
            arr = np.array(v, dtype=float)
        except (TypeError, ValueError):
            raise bad from None
        if _has_bool(v) or (shape is not None and arr.shape != shape):
            raise bad
        if columns is not None:
            # a list of rows of ``columns`` numbers (may be empty)
            if arr.size == 0:
                return np.zeros((0, columns))
            if arr.ndim != 2 or arr.shape[1] != columns:
                raise bad
        elif shape is None and arr.ndim != 1:
            raise bad
        if not allow_nan and not np.all(np.isfinite(arr)):
            raise bad
        return arr


def _has_bool(v: Any) -> bool:
    if isinstance(v, bool):
        return True
    if isinstance(v, list):
        return any(_has_bool(x) for x in v)
    return False


def _toml_safe(value: Any, where: str) -> Any:
    """Convert numpy scalars/arrays to plain Python; refuse what TOML cannot hold."""
    if isinstance(value, dict):
        return {str(k): _toml_safe(v, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_toml_safe(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, np.ndarray):
        return _toml_safe(value.tolist(), where)
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (bool, int, float, str)):
        return value
    raise CalibrationError(
        f"calibration field '{where}' holds {type(value).__name__} {value!r}, which TOML "
        "cannot store; use numbers, strings, booleans, lists or dicts (no None)"
    )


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
            "calibration residuals are large (rms %.3f mm over %d poses): check that "
            "device and robot poses are paired correctly and that the robot TCP is right",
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

    Returns
    -------
    Calibration
        Frame from the registration; clock offset from the window pairing
        (coarse, ~10 ms; refine with :func:`estimate_clock`), drift 0.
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
    offset, pairs = match_windows(rw, dw)
    # average both signals over the same interval (robot clock)
    lo = np.maximum(rw[pairs[:, 0], 0], dw[pairs[:, 1], 0] - offset) + margin_s
    hi = np.minimum(rw[pairs[:, 0], 1], dw[pairs[:, 1], 1] - offset) - margin_s
    keep = hi - lo > 0.5 * min_duration_s
    w_robot = np.c_[lo, hi][keep]
    b = static_means(t_robot, x_robot, w_robot)
    a = static_means(tracker.t, tracker.xyz, w_robot + offset, valid=tracker.valid)
    good = np.all(np.isfinite(a), axis=1) & np.all(np.isfinite(b), axis=1)
    cal = register_frames(
        a[good],
        b[good],
        min_extent_m=min_extent_m,
        meta={
            "method": "static poses",
            "n_robot_windows": len(rw),
            "n_device_windows": len(dw),
            "windows_robot_s": w_robot[good].tolist(),
        },
    )
    if q_motor is not None:
        cal = dataclasses.replace(cal, poses_q_rad=static_means(t_robot, q_motor, w_robot)[good])
    return cal.with_clock(offset, 0.0, source="static-window pairing (coarse, ~10 ms)")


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
    t_c = float(np.mean(t_dev))
    u = t_dev - t_c
    t0, t1 = float(t_robot[0]), float(t_robot[-1])
    if offset_guess_s is None:
        offset_guess_s = float(t_dev[0] - t0)
    if fit_drift is None:
        fit_drift = (u[-1] - u[0]) >= min_drift_span_s

    # --- 1. coarse grid on τ_c (linear interpolation, subsampled) ----------
    sub = np.linspace(0, t_dev.size - 1, min(t_dev.size, 2000)).astype(int)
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

    # --- 2. Gauss–Newton refinement ---------------------------------------
    spline = CubicSpline(t_robot, x_robot, axis=0)
    dspline = spline.derivative()
    theta_tau = float(grid[i_best])
    theta_delta = float(drift)
    b = np.zeros(3)
    names = ["tau_c"] + (["delta"] if fit_drift else []) + (["bx", "by", "bz"] if fit_bias else [])
    J = r = None
    for _ in range(max_iter):
        tau = theta_tau + u / (1.0 + theta_delta)
        use = (tau >= t0) & (tau <= t1)
        Xd = dspline(tau[use])
        if components == "along":
            speed = np.linalg.norm(Xd, axis=1)
            fast = speed >= min_speed_m_s
            sel = np.flatnonzero(use)[fast]
            Xd = Xd[fast]
            that = Xd / speed[fast, None]
        else:
            sel = np.flatnonzero(use)
        if sel.size < 20:
            raise CalibrationError(
                f"only {sel.size} device samples overlap a moving robot; record a motion "
                f"faster than {min_speed_m_s} m/s for several seconds"
            )
        res = y[sel] - spline(tau[sel]) - b  # (n, 3)
        cols = [-Xd]  # ∂res/∂τ_c
        if fit_drift:
            # ∂res/∂δ = X'(τ) (t_dev − t_c)/(1 + δ)²
            cols.append(Xd * (u[sel] / (1.0 + theta_delta) ** 2)[:, None])
        if fit_bias:
            cols.extend([-np.broadcast_to(e, res.shape) for e in np.eye(3)])
        if components == "along":
            # r = t̂ᵀ res, ∂r/∂θ = t̂ᵀ ∂res/∂θ
            r = np.einsum("ni,ni->n", that, res)
            J = np.column_stack([np.einsum("ni,ni->n", that, c) for c in cols])
        else:
            r = res.ravel()
            J = np.column_stack([c.ravel() for c in cols])
        step = np.linalg.lstsq(J, -r, rcond=None)[0]
        theta_tau += step[0]
        k = 1
        if fit_drift:
            theta_delta += step[1]
            k = 2
        if fit_bias:
            b = b + step[k : k + 3]
        if abs(step[0]) < 1e-10 and (not fit_drift or abs(step[1]) < 1e-12):
            break
    else:
        _log.warning("estimate_clock: Gauss–Newton did not converge in %d iterations", max_iter)
    assert J is not None and r is not None
    n_par = len(names)
    dof = max(1, r.size - n_par)
    sigma2 = float(r @ r) / dof
    cov = sigma2 * np.linalg.pinv(J.T @ J)
    # offset = t_c − (1 + δ) τ_c;  ∂/∂τ_c = −(1 + δ),  ∂/∂δ = −τ_c
    g = np.zeros(n_par)
    g[0] = -(1.0 + theta_delta)
    if fit_drift:
        g[1] = -theta_tau
    offset = t_c - (1.0 + theta_delta) * theta_tau
    n_used = int(r.size if components == "along" else r.size // 3)
    rms = float(np.sqrt(np.mean(r**2)))
    est = ClockEstimate(
        offset_s=float(offset),
        drift=float(theta_delta),
        offset_std_s=float(np.sqrt(g @ cov @ g)),
        drift_std=float(np.sqrt(cov[1, 1])) if fit_drift else 0.0,
        drift_fitted=bool(fit_drift),
        rms_m=rms,
        n_samples=n_used,
        components=components,
        bias_m=(float(b[0]), float(b[1]), float(b[2])),
        ambiguous=bool(ambiguous),
    )
    _log.info(
        "clock: offset %.6f s ± %.1f µs, drift %.2e, rms misfit %.3f mm (%d samples)",
        est.offset_s, est.offset_std_s * 1e6, est.drift, rms * 1e3, n_used,
    )
    return est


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
