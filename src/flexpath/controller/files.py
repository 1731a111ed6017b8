"""Controller files of either kind, read by their format; path mode's result as data.

* :class:`PathCommands` — the learned command trajectory of one path (path mode,
  :func:`flexpath.training.refine.refine`), bound to it;
* :func:`load_controller` — a feedforward controller (``flexpath train``) or path commands
  (``flexpath refine``) from its file;
* :func:`for_unit` — a controller made for one unit from that unit's own static calibration.
The result (:class:`PathCommands`) is bound to its path (name and a hash of
its desired joint angles), to the robot *type* (:attr:`~flexpath.robot.params.RobotParams.type_id`;
variants of the type are allowed) and to the cycle, and has the
``apply(q_d, limits=…, correction_limit_rad=…, kinematics=…)`` of a
controller, so everything that runs a controller runs it (and refuses it on
another path, robot type or cycle).

File format (``"format": "flexpath-path-commands"``, version 1)::

    {"format": "flexpath-path-commands", "version": 1, "cycle_s": 0.012, "joints": 6,
     "path": {"name": "reference", "n": N, "q_desired_sha256": "…"},
     "robot_type": "kr6#…", "corrections_rad": [[q_c − q_d at k = 0 (6)], …],
     "trained_on": {…}, "history": [{…one entry per run…}]}
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path as FsPath
from typing import Any, Mapping

import numpy as np
from numpy.typing import ArrayLike

from flexpath.controller.feedforward import (
    FeedforwardController,
    _check_joint_signal,
    check_commands,
)
from flexpath.controller.fileformat import FORMAT_NAME as CONTROLLER_FORMAT
from flexpath.conventions import DEG_TO_RAD, N_JOINTS, check_cycle
from flexpath.io import atomic_write_text
from flexpath.method.calibration import Calibration
from flexpath.method.feedforward import ControllerError
from flexpath.robot.params import same_robot_type

#: ``"format"`` field of a path-commands file.
FORMAT_NAME: str = "flexpath-path-commands"

#: ``"version"`` field this code writes and reads.
FORMAT_VERSION: int = 1

#: Desired joint angles are hashed after rounding to this quantum, rad (0.1 µrad).
HASH_QUANTUM_RAD: float = 1e-7


def desired_hash(q_desired: ArrayLike) -> str:
    """SHA-256 of the desired joint angles (rounded to 0.1 µrad), the identity of a planned path."""
    qd = np.asarray(q_desired, dtype=float)
    units = np.rint(qd / HASH_QUANTUM_RAD).astype("<i8")
    h = hashlib.sha256(str(qd.shape).encode())
    h.update(np.ascontiguousarray(units).tobytes())
    return h.hexdigest()


def _type_of(kinematics) -> str | None:
    return getattr(kinematics, "type_id", None)


@dataclass(frozen=True, eq=False)
class PathCommands:
    """The learned command trajectory of one path (path mode).

    Attributes
    ----------
    cycle_s : float
        Command cycle, s.
    path_name : str
        Name of the path it was learned on.
    path_hash : str
        :func:`desired_hash` of that path's desired joint angles.
    robot_type : str
        :attr:`RobotParams.type_id <flexpath.robot.params.RobotParams.type_id>` of the robot type
        it was learned on.
    corrections : (N, 6) ndarray
        ``q_c − q_d`` per cycle, rad.
    trained_on : dict
        Robot, path, mode, the controller it started from, runs used, created.
    history : tuple of dict
        One entry per run (:meth:`RefineRun.to_dict <flexpath.training.refine.RefineRun.to_dict>`).
    source : str
        Where it was read from (names it in error messages).
    """

    cycle_s: float
    path_name: str
    path_hash: str
    robot_type: str
    corrections: np.ndarray
    trained_on: dict[str, Any] = field(default_factory=dict)
    history: tuple = ()
    source: str = field(default="path commands", compare=False)

    def __post_init__(self) -> None:
        check_cycle(self.cycle_s)
        corr = np.array(self.corrections, dtype=float)
        if corr.ndim != 2 or corr.shape[1] != N_JOINTS or corr.shape[0] < 1 or not np.all(np.isfinite(corr)):
            raise ControllerError(f"PathCommands: corrections must be finite (N, {N_JOINTS}) rad, "
                                  f"got shape {corr.shape}")
        corr.flags.writeable = False
        object.__setattr__(self, "corrections", corr)
        object.__setattr__(self, "cycle_s", float(self.cycle_s))
        object.__setattr__(self, "trained_on", dict(self.trained_on))
        object.__setattr__(self, "history", tuple(dict(h) for h in self.history))

    # what the code that runs a controller reads of it
    n_d = 0
    scheduled = False
    is_standard = False

    @property
    def n(self) -> int:
        """Samples of the path."""
        return self.corrections.shape[0]

    @property
    def theta(self) -> np.ndarray:
        """The learned values (the corrections), as :attr:`FeedforwardController.theta` names them."""
        return self.corrections

    def check_binding(self, q_desired: np.ndarray, *, kinematics=None) -> None:
        """Refuse another path, robot type or cycle with one line naming what differs.

        Raises
        ------
        ControllerError
        """
        source = self.source
        qd = np.asarray(q_desired, dtype=float)
        if qd.shape != self.corrections.shape or desired_hash(qd) != self.path_hash:
            raise ControllerError(
                f"{source}: learned for path {self.path_name!r} ({self.n} cycles of {self.cycle_s * 1e3:g} ms); "
                f"the path given ({qd.shape[0]} cycles) is another one or was planned differently — "
                f"run `flexpath refine` for this path, or use a controller (flexpath train)")
        robot_type = _type_of(kinematics)
        if robot_type is None:
            raise ControllerError(f"{source}: path commands need the robot type to check them; pass kinematics= "
                                  "(the nominal RobotModel of the robot)")
        if not same_robot_type(robot_type, self.robot_type):
            raise ControllerError(f"{source}: learned on robot type {self.robot_type}, the robot is of type "
                                  f"{robot_type}; run `flexpath refine` on this robot")

    def apply(self, q_desired: ArrayLike, *, limits, correction_limit_rad: ArrayLike = 5.0 * DEG_TO_RAD,
              kinematics=None) -> np.ndarray:
        """The commands ``q_d + corrections`` for the path they were learned on, refused if unsafe.

        Parameters
        ----------
        q_desired : (N, 6) array_like
            The desired joint angles of the bound path at this cycle, rad.
        limits : JointLimits
            Limits of the robot that will run them.
        correction_limit_rad : float or (6,) array_like
            Bound on ``|q_c − q_d|``, rad.
        kinematics : RobotModel
            Nominal kinematics of the robot (its ``type_id`` must match).

        Raises
        ------
        ControllerError
            Another path, robot type (or no kinematics), or unsafe commands.
        """
        qd = _check_joint_signal(q_desired, "q_desired")
        self.check_binding(qd, kinematics=kinematics)
        qc = qd + self.corrections
        check_commands(qd, qc, limits=limits, correction_limit_rad=correction_limit_rad, cycle_s=self.cycle_s)
        return qc

    # ----------------------------------------------------------------- files
    def to_dict(self) -> dict[str, Any]:
        """The JSON document of the file format (module docstring)."""
        return {"format": FORMAT_NAME, "version": FORMAT_VERSION, "cycle_s": self.cycle_s, "joints": N_JOINTS,
                "path": {"name": self.path_name, "n": self.n, "q_desired_sha256": self.path_hash},
                "robot_type": self.robot_type, "corrections_rad": self.corrections.tolist(),
                "trained_on": _plain(self.trained_on), "history": _plain(list(self.history))}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], *, source: str = "path commands",
                  expect_cycle_s: float | None = None) -> "PathCommands":
        """Validate a JSON document (module docstring) and build the commands.

        Raises
        ------
        ControllerError
            Naming ``source``, the field and the fix.
        """
        if not isinstance(d, Mapping) or d.get("format") != FORMAT_NAME:
            raise ControllerError(f"{source}: field 'format' is not {FORMAT_NAME!r}; not a path-commands file")
        if d.get("version") != FORMAT_VERSION or isinstance(d.get("version"), bool):
            raise ControllerError(f"{source}: field 'version' is {d.get('version')!r}, this flexpath reads "
                                  f"version {FORMAT_VERSION}; run `flexpath refine` again")
        for key in ("cycle_s", "joints", "path", "robot_type", "corrections_rad"):
            if key not in d:
                raise ControllerError(f"{source}: field {key!r} missing; expected cycle_s, joints, path, "
                                      "robot_type, corrections_rad")
        cycle_s = d["cycle_s"]
        if isinstance(cycle_s, bool) or not isinstance(cycle_s, (int, float)) or not (
                math.isfinite(cycle_s) and cycle_s > 0):
            raise ControllerError(f"{source}: field 'cycle_s' is {cycle_s!r}, expected a cycle > 0 in s")
        if expect_cycle_s is not None and abs(cycle_s - expect_cycle_s) > 1e-9:
            raise ControllerError(f"{source}: field 'cycle_s' is {cycle_s * 1e3:g} ms but the robot runs at "
                                  f"{expect_cycle_s * 1e3:g} ms; run `flexpath refine` at "
                                  f"{expect_cycle_s * 1e3:g} ms")
        if d["joints"] != N_JOINTS:
            raise ControllerError(f"{source}: field 'joints' is {d['joints']!r}, expected {N_JOINTS}")
        p = d["path"]
        if not (isinstance(p, Mapping) and isinstance(p.get("name"), str) and isinstance(p.get("n"), int)
                and isinstance(p.get("q_desired_sha256"), str)):
            raise ControllerError(f"{source}: field 'path' must be {{name, n, q_desired_sha256}}; "
                                  "restore the file or refine again")
        if not isinstance(d["robot_type"], str) or not d["robot_type"]:
            raise ControllerError(f"{source}: field 'robot_type' must be the robot type's id (e.g. 'kr6#…')")
        try:
            corr = np.array(d["corrections_rad"], dtype=float)
        except (TypeError, ValueError):
            raise ControllerError(f"{source}: field 'corrections_rad' is not a numeric (N, 6) array") from None
        if corr.shape != (p["n"], N_JOINTS) or not np.all(np.isfinite(corr)):
            raise ControllerError(f"{source}: field 'corrections_rad' has shape {corr.shape} (or non-finite "
                                  f"values), expected ({p['n']}, {N_JOINTS}) finite; the file is damaged")
        for key in ("trained_on",):
            if not isinstance(d.get(key, {}), Mapping):
                raise ControllerError(f"{source}: field {key!r} must be a JSON object")
        hist = d.get("history", [])
        if not isinstance(hist, list) or not all(isinstance(h, Mapping) for h in hist):
            raise ControllerError(f"{source}: field 'history' must be a list of objects")
        return cls(cycle_s=float(cycle_s), path_name=p["name"], path_hash=p["q_desired_sha256"],
                   robot_type=d["robot_type"], corrections=corr, trained_on=dict(d.get("trained_on", {})),
                   history=tuple(hist), source=source)

    def save(self, path: str | os.PathLike[str], *, overwrite: bool = False) -> FsPath:
        """Write the file atomically (an existing file is refused unless ``overwrite``)."""
        return atomic_write_text(path, json.dumps(self.to_dict(), indent=1, allow_nan=False) + "\n",
                                 overwrite=overwrite)

    @classmethod
    def load(cls, path: str | os.PathLike[str], *, expect_cycle_s: float | None = None) -> "PathCommands":
        """Read a file written by :meth:`save`."""
        return load_controller(path, expect_cycle_s=expect_cycle_s, kinds=(cls,))


def _plain(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def controller_from_dict(d: Mapping[str, Any], *, source: str = "controller",
                         expect_cycle_s: float | None = None):
    """A :class:`FeedforwardController` or :class:`PathCommands` from its JSON document (by ``format``)."""
    fmt = d.get("format") if isinstance(d, Mapping) else None
    if fmt == FORMAT_NAME:
        return PathCommands.from_dict(d, source=source, expect_cycle_s=expect_cycle_s)
    if fmt != CONTROLLER_FORMAT:
        raise ControllerError(f"{source}: field 'format' is {fmt!r}, expected {CONTROLLER_FORMAT!r} "
                              f"(flexpath train) or {FORMAT_NAME!r} (flexpath refine)")
    return FeedforwardController.from_dict(d, source=source, expect_cycle_s=expect_cycle_s)


def load_controller(path: str | os.PathLike[str], *, expect_cycle_s: float | None = None, kinds=None):
    """Read a controller file (``flexpath train``) or a path-commands file (``flexpath refine``).

    Parameters
    ----------
    path : str or PathLike
        The JSON file.
    expect_cycle_s : float, optional
        Cycle of the robot it will run on, s; another cycle is refused.

    Returns
    -------
    FeedforwardController or PathCommands
        Both have ``apply(q_d, limits=…, correction_limit_rad=…, kinematics=…)``.

    Raises
    ------
    ControllerError
        Not JSON, unknown format, other cycle, damaged fields (naming the file).
    """
    p = FsPath(path)

    def _no_constants(name: str) -> float:
        raise ControllerError(f"{p}: non-finite number {name} in the file; learn it again")

    try:
        doc = json.loads(p.read_text(encoding="utf-8"), parse_constant=_no_constants)
    except json.JSONDecodeError as exc:
        raise ControllerError(f"{p}: not valid JSON ({exc.msg} at line {exc.lineno}, column {exc.colno}); "
                              "the file is damaged — restore it or learn it again") from None
    out = controller_from_dict(doc, source=str(p), expect_cycle_s=expect_cycle_s)
    if kinds is not None and not isinstance(out, kinds):
        raise ControllerError(f"{p}: holds a {type(out).__name__}, expected {' or '.join(k.__name__ for k in kinds)}")
    return out


def for_unit(controller, calibration, kinematics):
    """``controller`` on the unit whose ``calibration`` (a Calibration or its TOML file) is given.

    A learned controller gets that unit's own static compensation
    (:meth:`FeedforwardController.for_unit`); path commands (bound to the unit
    they were refined on) and the standard controller are refused.

    Raises
    ------
    ControllerError
        Path commands, the standard controller, another robot type, a
        calibration without poses; CalibrationError for an unreadable file.
    """
    if not isinstance(controller, FeedforwardController):
        raise ControllerError("a unit calibration applies to a learned controller (flexpath train); path commands "
                              "(flexpath refine) are bound to the unit they were refined on")
    if controller.is_standard:
        raise ControllerError("a unit calibration applies to a learned controller (flexpath train), not to the "
                              "standard controller")

    if not isinstance(calibration, Calibration):
        calibration = Calibration.from_toml(calibration)
    return controller.for_unit(calibration, kinematics)
