"""The calibration of the external TCP device to the robot: its frame, its clock, its static poses.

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

Conventions (same as :class:`flexpath.twin.tracker.TrackerParams`)::

    x_robot = R · x_tracker + p
    t_dev   = offset + (1 + drift) · t_robot

Symbols: ``R``, ``p`` tracker → robot base; ``a_i`` pose ``i`` measured by
the device (tracker frame), ``b_i`` the same pose from the robot (base
frame); ``τ`` robot time of a device stamp; ``X(τ)`` the robot TCP
interpolated in time; ``y_k = R x_k + p`` device sample ``k`` in the robot
frame.

The fits are :mod:`flexpath.method.registration` (frame) and :mod:`flexpath.method.clock` (clock).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path as FilePath
from typing import Any

import numpy as np
import tomli_w

from flexpath.io import atomic_write_text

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
        joint zero errors), from which :mod:`flexpath.method.static` fits its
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
