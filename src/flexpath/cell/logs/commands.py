"""Command trajectories for a robot: made from a path and a controller, written, read back.

Files (``flexpath export``)
---------------------------
``commands.csv`` — what the robot runs, one row per command cycle::

    t,q1,q2,q3,q4,q5,q6
    0.0,0.123…,…

``t = k·T`` in s, joint commands in rad (or degrees with ``deg=True``),
values written with ``repr`` so that they read back bit for bit.

``commands.meta.json`` — the sidecar a later import needs::

    {"format": "flexpath-commands", "version": 2,
     "commands_file": "commands.csv", "commands_sha256": "…",
     "units": {"t": "s", "q": "rad"}, "cycle_s": 0.012, "n": 560,
     "robot": "kr6", "robot_type": "kr6#db5c972a334b", "path": "reference", "path_name": "reference",
     "controller": {"file": "ctrl.json", "sha256": "…", "format_version": 2, "standard": false,
                    ["unit_calibration": {"file": "unit.toml", "sha256": "…"},]
                    … the controller's fields: "format", "version", "cycle_s", "n_d",
                    "joints", "r", "schedule", "trained_on", "model_quality"},
     "correction_limit_deg": 5.0,        (one number for all joints, or six: [A1, …, A6])
     "excitation": {"seed": 7, "rms_deg": 0.05, "band_hz": [6.0, 25.0], "limit_deg": 0.2,
                    "max_speed_fraction": 0.1, "rms_rad": [...]} | null,
     "excitation_rad": [[…], …] | null,
     "flexpath_version": "…", "created": "2025-…Z"}

(``robot`` is a built-in spec as given, a robot file resolved to its absolute path;
``robot_type`` its :attr:`~flexpath.robot.params.RobotParams.type_id`: a robot file found
there later of another type is refused, :func:`resolve_robot`.  ``file`` and ``sha256`` are
those of the controller file; with
``unit_calibration`` the fields after it are the controller refitted to that
unit's calibration, :func:`flexpath.controller.files.for_unit`, which ran.)

``excitation_rad`` is exactly what was added to the controller's commands
(after clipping to the joint limits): ``q_c = FF(q_d) + ε``.  The importer
checks ``q_c − ε = FF(q_d)`` against the re-planned path, so the trainer can
subtract the excitation exactly; the controller's ``r`` travel with the
record for that purpose.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from flexpath import __version__
from flexpath.cell.logs.table import LogError, read_table
from flexpath.controller.feedforward import FeedforwardController
from flexpath.controller.fileformat import FORMAT_VERSION
from flexpath.controller.files import PathCommands, controller_from_dict, for_unit, load_controller
from flexpath.conventions import CYCLE_S, DEG_TO_RAD, RAD_TO_DEG, check_cycle
from flexpath.io import atomic_write_text, refuse_existing
from flexpath.method.excitation import excitation
from flexpath.method.feedforward import ControllerError
from flexpath.paths import load_path
from flexpath.robot.derive import correction_limits_deg, learning_scales
from flexpath.robot.limits import limit_value, per_joint_limit
from flexpath.robot.model import RobotModel
from flexpath.robot.params import BUILTIN_ROBOTS, load_robot, same_robot_type
from flexpath.training.settings import TrainSettings

logger = logging.getLogger(__name__)

__all__ = ["CommandSet", "make_commands", "write_commands", "read_commands", "sidecar_path",
           "controller_from_meta", "stored_robot", "resolve_robot", "COMMANDS_FORMAT", "COMMANDS_VERSION"]

COMMANDS_FORMAT: str = "flexpath-commands"
COMMANDS_VERSION: int = 2

#: Sidecar versions this code reads (1: the controller block held only cycle_s, n_d, r, trained_on).
COMMANDS_READ_VERSIONS: tuple[int, ...] = (1, 2)
_COLUMNS = ("t", "q1", "q2", "q3", "q4", "q5", "q6")


@dataclass(frozen=True)
class CommandSet:
    """A joint command trajectory plus what an import needs to know about it.

    Attributes
    ----------
    q_command : (N, 6) ndarray
        Commands, one row per cycle, rad.
    cycle_s : float
        Command cycle, s.
    meta : dict
        The sidecar (without ``excitation_rad``), see the module docstring.
    excitation : (N, 6) ndarray or None
        The excitation contained in ``q_command``, rad.
    """

    q_command: np.ndarray
    cycle_s: float
    meta: dict[str, Any] = field(default_factory=dict)
    excitation: np.ndarray | None = None

    @property
    def n(self) -> int:
        return int(self.q_command.shape[0])

    @property
    def t(self) -> np.ndarray:
        """``k·T``, s."""
        return np.arange(self.n) * self.cycle_s

    @property
    def q_feedforward(self) -> np.ndarray:
        """The controller's commands without the excitation, rad."""
        return self.q_command if self.excitation is None else self.q_command - self.excitation


def sidecar_path(file: str | os.PathLike[str]) -> Path:
    """``commands.csv`` → ``commands.meta.json``."""
    p = Path(file)
    return p.with_name(p.stem + ".meta.json")


def stored_robot(robot: Any) -> tuple[str, str]:
    """(the robot spec as a sidecar, record or calibration stores it, the robot type's id).

    Built-in specs (``kr6``, ``kr6:variant=3``) stay as they are; a robot file is
    stored resolved (absolute path, a ``:variant=SEED`` kept), so that it is found
    again from any directory, and :attr:`~flexpath.robot.params.RobotParams.type_id`
    next to it tells whether the file found there later is still that robot type.
    """
    params = load_robot(robot)
    if not isinstance(robot, str):  # RobotParams: its file, or its built-in name
        base = params.name.partition(":")[0] if params.source == "builtin" else params.source
        seed = params.data.get("variant_seed")
        robot = base if seed is None else f"{base}:variant={seed}"
    base, sep, opt = robot.partition(":")
    if base not in BUILTIN_ROBOTS:
        robot = str(Path(base).resolve()) + sep + opt
    return robot, params.type_id


def _type_or_none(robot: str) -> str | None:
    try:
        return load_robot(robot).type_id
    except ValueError:  # gone or broken: nothing to compare with
        return None


def resolve_robot(stored: str | None, stored_type: str | None = None, *, given: Any = None,
                  where: str = "the file") -> tuple[str, str] | None:
    """The robot a file was made for, checked: ``(spec, type id)``; None if neither file nor ``given`` names one.

    Parameters
    ----------
    stored, stored_type : str, optional
        What the sidecar, record or calibration says (``robot``, ``robot_type``;
        files written before the type was stored have no ``robot_type``).
    given : str, optional
        The robot given on the command line (``--robot``); it wins, but it must
        be of the stored type (a variant of the type is that type).
    where : str
        The file, for messages.

    Raises
    ------
    LogError
        ``given`` of another type than the file's robot, or a stored robot file
        that cannot be loaded or is now of another type (changed, or another
        file under that name): both named.
    """
    if given is not None:
        spec, type_id = stored_robot(given)
        want = stored_type or (_type_or_none(stored) if stored else None)
        if want is not None and not same_robot_type(type_id, want):
            raise LogError(f"{where} was made for robot {stored!r} of type {want}, but the robot given ({given}) "
                           f"is of type {type_id}: give the robot that ran it, or drop --robot to take {where}'s")
        return spec, type_id
    if not stored:
        return None
    try:
        params = load_robot(stored)
    except ValueError as exc:
        typ = f" of type {stored_type}" if stored_type else ""
        raise LogError(f"{where}: its robot {stored!r}{typ} cannot be loaded ({exc}); pass --robot with that "
                       "robot's file") from None
    if stored_type and not same_robot_type(params.type_id, stored_type):
        raise LogError(f"{where} was made for robot type {stored_type}, but {stored} is of type {params.type_id} "
                       "now (the file changed, or it is another robot's file under that name): pass --robot with "
                       "the robot it was made for")
    return stored, params.type_id


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _auto_seed(r: np.ndarray, path_name: str, n: int) -> int:
    """A seed that differs between controllers and paths but is reproducible."""
    h = hashlib.sha256(np.ascontiguousarray(r, "<f8").tobytes() + path_name.encode() + str(n).encode())
    return int.from_bytes(h.digest()[:4], "big")


def controller_from_meta(meta: dict[str, Any] | None):
    """The controller (or path commands, ``flexpath refine``) stored in a sidecar or record meta."""
    if not meta:
        return None
    if "format" in meta:  # the controller file's own document
        doc = {k: v for k, v in meta.items()
               if k not in ("file", "sha256", "format_version", "standard", "unit_calibration")}
        return controller_from_dict(doc, source="the sidecar's controller block")
    # written before the sidecar held the whole controller (plain Eq. 4)
    return FeedforwardController(cycle_s=float(meta["cycle_s"]), n_d=int(meta["n_d"]),
                                 r=np.asarray(meta["r"], float), trained_on=dict(meta.get("trained_on", {})))


def meta_correction_limit_rad(meta: dict[str, Any], where: str) -> np.ndarray:
    """The correction limit of a sidecar or record meta, (6,) rad.

    ``correction_limit_deg`` is one number in files written before per-joint
    limits (and for robots whose joints share it), six numbers in newer ones.
    Every version of the sidecar writes it; a file without it (edited by hand)
    gets the limit of its robot type (``correction_limits_deg``; 5° on the KR6), and
    is refused if that robot cannot be loaded.
    """
    if "correction_limit_deg" not in meta:
        robot = meta.get("robot", "kr6")
        try:
            return correction_limits_deg(load_robot(str(robot)).nominal()) * DEG_TO_RAD
        except Exception as exc:  # a robot file that is gone or broken: no limit to fall back on
            raise LogError(f"{where}: field 'correction_limit_deg' is missing and robot {robot!r} cannot be "
                           f"loaded for its own limit ({exc}); re-export the commands") from None
    try:
        return per_joint_limit(meta["correction_limit_deg"], f"{where}: 'correction_limit_deg'") * DEG_TO_RAD
    except ValueError as exc:
        raise LogError(f"{exc}; re-export the commands") from None


def _given_controller(controller: Any, cycle_s: float) -> tuple[Any, Path | None, str | None]:
    """(controller or path commands, its file, the file's sha256); the standard controller for None."""
    if controller is None:
        return FeedforwardController.standard(cycle_s=cycle_s), None, None
    if isinstance(controller, (FeedforwardController, PathCommands)):
        return controller, None, None
    ctrl_file = Path(controller)
    ctrl_sha = _sha256(ctrl_file.read_bytes())
    return load_controller(ctrl_file, expect_cycle_s=cycle_s), ctrl_file, ctrl_sha  # a controller or path commands


def _for_unit(ctrl: Any, unit_calibration: Any, model: RobotModel) -> tuple[Any, dict[str, Any] | None]:
    """The controller refitted to the unit's calibration, and which calibration that was (None without one)."""
    if unit_calibration is None:
        return ctrl, None
    ctrl = for_unit(ctrl, unit_calibration, model)
    # the block below embeds the controller *refitted to this unit*; its file and sha256 stay
    # those of the controller file, and this says which calibration made the difference
    unit_file = Path(unit_calibration) if isinstance(unit_calibration, (str, os.PathLike)) else None
    return ctrl, {"file": unit_file.name if unit_file else None,
                  "sha256": _sha256(unit_file.read_bytes()) if unit_file else None}


def _excited(q_ff: np.ndarray, ctrl: Any, planned, s: TrainSettings, limits, cycle_s: float, *,
             seed: int | None, rng: np.random.Generator | None
             ) -> tuple[np.ndarray, np.ndarray, dict[str, Any], int | None]:
    """``q_c = clip(FF(q_d) + ε, lower, upper)``; returns (q_c, the stored ``q_c − FF(q_d)``, its meta, the seed)."""
    if rng is None:
        if seed is None:
            seed = _auto_seed(ctrl.theta, planned.name, planned.n)
        rng = np.random.default_rng(seed)
    else:
        seed = None
    # the driver's first run: measured and excited, the excitation above the Δx low-pass
    lo = s.measured_excitation_low_hz if s.single_first_run else s.excitation_band_hz[0]
    band = (lo, min(s.excitation_band_hz[1], 0.6 * 0.5 / cycle_s))
    raw = excitation(planned.n, cycle_s, rng=rng,
                     rms_rad=s.excitation_rms_deg * DEG_TO_RAD, band_hz=band,
                     correction_limit_rad=s.excitation_limit_deg * DEG_TO_RAD,
                     max_speed_rad_s=0.1 * limits.max_speed)
    q_c = np.clip(q_ff + raw, limits.lower, limits.upper)
    eps = q_c - q_ff
    exc_meta = {"seed": None if seed is None else int(seed), "rms_deg": float(s.excitation_rms_deg),
                "band_hz": [float(b) for b in band], "limit_deg": float(s.excitation_limit_deg),
                "max_speed_fraction": 0.1, "rms_rad": np.sqrt(np.mean(eps**2, axis=0)).tolist()}
    return q_c, eps, exc_meta, seed


def _sidecar_meta(*, path: str | os.PathLike[str], robot: tuple[str, str], planned, cycle_s: float, ctrl: Any,
                  ctrl_file: Path | None, ctrl_sha: str | None, unit_meta: dict[str, Any] | None,
                  correction_limit_deg: np.ndarray, exc_meta: dict[str, Any] | None) -> dict[str, Any]:
    """The sidecar of the commands (see the module docstring), without ``units`` and the file's hash."""
    ctrl_doc = ctrl.to_dict()
    return {
        "format": COMMANDS_FORMAT,
        "version": COMMANDS_VERSION,
        "cycle_s": cycle_s,
        "n": planned.n,
        "robot": robot[0],
        "robot_type": robot[1],
        "path": os.fspath(path),
        "path_name": planned.name,
        "controller": {
            "file": ctrl_file.name if ctrl_file else None,
            "sha256": ctrl_sha,
            "format_version": int(ctrl_doc.get("version", FORMAT_VERSION)),
            "standard": bool(ctrl.is_standard),
            **({"unit_calibration": unit_meta} if unit_meta is not None else {}),
            **json.loads(json.dumps(ctrl_doc, default=str)),
        },
        "correction_limit_deg": limit_value(correction_limit_deg),
        "excitation": exc_meta,
        "flexpath_version": __version__,
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds").replace("+00:00", "Z"),
    }


def make_commands(
    path: str | os.PathLike[str],
    *,
    robot: str = "kr6",
    controller: Any = None,
    excite: bool = False,
    seed: int | None = None,
    rng: np.random.Generator | None = None,
    settings: Any = None,
    cycle_s: float = CYCLE_S,
    correction_limit_deg: float | Any = None,
    unit_calibration: Any = None,
) -> CommandSet:
    """The command trajectory of a controller for a path, optionally with excitation.

    Parameters
    ----------
    path : str or PathLike
        Path spec (built-in name, ``.toml`` or ``.csv`` file); planned for
        the nominal kinematics of ``robot``.
    robot : str
        Robot spec (its nominal type plans the path and gives the limits).
    controller : FeedforwardController or PathCommands or str or PathLike, optional
        The controller, the path commands of ``flexpath refine`` (for their own
        path and robot type only), or its JSON file; default the standard controller.
    excite : bool
        Add the training excitation (as the training driver does).
    seed : int, optional
        Seed of the excitation; default derived from the controller's ``r``
        and the path, so that every round of a file loop gets a new one.
    rng : numpy.random.Generator, optional
        Draw the excitation from this generator instead (``seed`` is then
        recorded as None; the excitation itself is always recorded).
    settings : TrainSettings, optional
        Excitation rms, band and bound (default :class:`TrainSettings`).
    cycle_s : float
        Command cycle, s.
    correction_limit_deg : float or (6,) array_like, optional
        Bound on ``|q_c − q_d|`` that the controller's commands must respect,
        deg, one for all joints or one per joint; default the robot type's
        (:func:`flexpath.robot.derive.correction_limits_deg`).
    unit_calibration : Calibration or str or PathLike, optional
        The unit's own calibration (``flexpath calibrate`` on the robot that
        will run the commands): the controller's static compensation is
        refitted to it (:meth:`~flexpath.controller.feedforward.FeedforwardController.for_unit`);
        the sidecar keeps the controller as applied.

    Returns
    -------
    CommandSet

    Raises
    ------
    ControllerError
        The controller's commands are unsafe for this path (limits, speed,
        correction), or it was trained at another cycle.
    PathError
        The path cannot be planned.

    Notes
    -----
    ``q_c = clip(FF(q_d) + ε, lower, upper)`` with ``ε`` from
    :func:`flexpath.method.excitation.excitation` at the settings of the
    driver's first run (rms, bound, 10 % of the speed limits; band from
    ``measured_excitation_low_hz`` — above the Δx low-pass, so the run can be
    measured with the tracker too — to the upper edge, capped at 60 % of
    Nyquist); the stored excitation is ``q_c − FF(q_d)``.
    """
    cycle_s = check_cycle(cycle_s)

    model = RobotModel.from_params(load_robot(robot).nominal())
    robot_stored = stored_robot(robot)  # a robot file resolved, with its type: found again from anywhere
    scales = learning_scales(model.params)
    s = (settings or TrainSettings()).for_robot(scales)
    if correction_limit_deg is None:
        correction_limit_deg = scales.correction_limit_deg
    planned = load_path(path, model, cycle_s=cycle_s)
    ctrl, ctrl_file, ctrl_sha = _given_controller(controller, cycle_s)
    ctrl, unit_meta = _for_unit(ctrl, unit_calibration, model)
    if abs(ctrl.cycle_s - cycle_s) > 1e-12:
        raise ControllerError(f"the controller was trained at {ctrl.cycle_s * 1e3:g} ms but the commands are "
                              f"for {cycle_s * 1e3:g} ms; use a controller trained at this cycle")
    limits = model.limits
    correction_limit_deg = per_joint_limit(correction_limit_deg, "correction_limit_deg")
    q_ff = ctrl.apply(planned.q, limits=limits, correction_limit_rad=correction_limit_deg * DEG_TO_RAD,
                      kinematics=model)
    eps = None
    exc_meta = None
    q_c = q_ff
    if excite:
        q_c, eps, exc_meta, seed = _excited(q_ff, ctrl, planned, s, limits, cycle_s, seed=seed, rng=rng)
    meta = _sidecar_meta(path=path, robot=robot_stored, planned=planned, cycle_s=cycle_s, ctrl=ctrl, ctrl_file=ctrl_file,
                         ctrl_sha=ctrl_sha, unit_meta=unit_meta, correction_limit_deg=correction_limit_deg,
                         exc_meta=exc_meta)
    logger.info("commands for %s (%d cycles), controller %s%s", planned.name, planned.n,
                "standard" if ctrl.is_standard else (ctrl_file or "given"),
                f", excitation (seed {seed})" if excite else "")
    return CommandSet(q_command=q_c, cycle_s=cycle_s, meta=meta, excitation=eps)


def write_commands(commands: CommandSet, file: str | os.PathLike[str], *, deg: bool = False,
                   overwrite: bool = False) -> tuple[Path, Path]:
    """Write ``commands.csv`` and its sidecar ``commands.meta.json`` (atomically each).

    Parameters
    ----------
    commands : CommandSet
    file : str or PathLike
        The CSV file; the sidecar goes next to it.
    deg : bool
        Joint commands in degrees (default radians).
    overwrite : bool
        Replace existing files; without it both are refused before anything
        is written.

    Returns
    -------
    (pathlib.Path, pathlib.Path)
        The CSV and the sidecar.
    """
    csv_path = Path(file)
    meta_path = sidecar_path(csv_path)
    refuse_existing(csv_path, overwrite=overwrite)
    refuse_existing(meta_path, overwrite=overwrite)
    scale = RAD_TO_DEG if deg else 1.0
    lines = [",".join(_COLUMNS)]
    for k, row in enumerate(commands.q_command * scale):
        lines.append(",".join([repr(float(k * commands.cycle_s)), *(repr(float(v)) for v in row)]))
    text = "\n".join(lines) + "\n"
    meta = dict(commands.meta)
    meta.update(units={"t": "s", "q": "deg" if deg else "rad"}, commands_file=csv_path.name,
                commands_sha256=_sha256(text.encode("utf-8")),
                excitation_rad=None if commands.excitation is None else commands.excitation.tolist())
    atomic_write_text(csv_path, text, overwrite=overwrite)
    try:
        atomic_write_text(meta_path, json.dumps(meta, allow_nan=False) + "\n", overwrite=overwrite)
    except BaseException:
        csv_path.unlink(missing_ok=True)
        raise
    logger.info("wrote %s and %s", csv_path, meta_path)
    return csv_path, meta_path


def _sidecar_of(csv_path: Path, meta_path: Path, raw: bytes, *, path: str | None,
                robot: str | None) -> tuple[dict[str, Any], Any]:
    """(sidecar, its ``excitation_rad``), checked to belong to the file; a stand-in without one (needs ``path``)."""
    if meta_path.is_file():
        try:
            meta = json.loads(meta_path.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise LogError(f"{meta_path}: not valid JSON ({exc}); re-export the commands") from None
        if not isinstance(meta, dict) or meta.get("format") != COMMANDS_FORMAT:
            raise LogError(f"{meta_path}: not a flexpath commands sidecar (format {meta.get('format')!r} "
                           f"≠ {COMMANDS_FORMAT!r})" if isinstance(meta, dict) else f"{meta_path}: not a JSON object")
        if meta.get("version") not in COMMANDS_READ_VERSIONS:
            raise LogError(f"{meta_path}: version {meta.get('version')!r}; this flexpath reads versions "
                           f"{', '.join(map(str, COMMANDS_READ_VERSIONS))} — upgrade flexpath or re-export")
        if meta.get("commands_sha256") != _sha256(raw):
            raise LogError(f"{csv_path}: changed after export (its sha256 differs from the one in {meta_path.name}); "
                           "the importer must know exactly what the robot was sent — re-export with flexpath export")
        excitation = meta.pop("excitation_rad", None)
    else:
        if path is None:
            raise LogError(f"{csv_path}: its sidecar {meta_path.name} is missing; flexpath export writes it next to "
                           "the commands — keep them together, or pass --path (and --robot) to import commands "
                           "made elsewhere")
        if robot is None:
            raise LogError(f"{csv_path}: its sidecar {meta_path.name} is missing and no robot is given: pass --robot "
                           "(the robot that ran the commands) with --path")
        meta = {"format": COMMANDS_FORMAT, "version": COMMANDS_VERSION, "units": {"t": "s", "q": None},
                "controller": None, "excitation": None, "robot": None, "path": path}
        excitation = None
    if path is not None:
        meta["path"] = path
    if robot is not None:  # the robot given must be the one the sidecar names (its type)
        meta["robot"], meta["robot_type"] = resolve_robot(meta.get("robot"), meta.get("robot_type"), given=robot,
                                                          where=meta_path.name)
    return meta, excitation


def _command_rows(csv_path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, q as written, the file's row numbers) of a commands CSV with the expected header and no gaps."""
    table = read_table(csv_path, separator=",")
    header = tuple(h.lower() for h in table.header)
    if header != _COLUMNS:
        raise LogError(f"{csv_path}: header is {','.join(table.header)}; expected {','.join(_COLUMNS)} "
                       "(t in s, joint commands)")
    if table.issues or not np.all(np.isfinite(table.values)):
        bad = table.rows[~np.all(np.isfinite(table.values), axis=1)].tolist() + [i.rows[0] for i in table.issues]
        raise LogError(f"{csv_path}: rows {bad[:10]} are incomplete; re-export the commands")
    return table.values[:, 0], table.values[:, 1:], table.rows


def _checked_cycle(csv_path: Path, t: np.ndarray, rows: np.ndarray, cycle_s: float | None) -> float:
    """The command cycle (given, else the median step of ``t``); every ``t`` must be ``k·T``."""
    cyc = cycle_s or (float(np.median(np.diff(t))) if t.size > 1 else CYCLE_S)
    try:
        cyc = check_cycle(float(round(cyc, 6)))
    except ValueError as exc:
        raise LogError(f"{csv_path}: {exc}") from None
    expected = np.arange(t.size) * cyc
    if np.max(np.abs(t - expected)) > 1e-6:
        k = int(np.argmax(np.abs(t - expected) > 1e-6))
        raise LogError(f"{csv_path}: row {rows[k]}: t = {t[k]!r} s but command {k} belongs at "
                       f"{expected[k]!r} s (t = k·{cyc * 1e3:g} ms); commands must be one row per cycle")
    return cyc


def read_commands(file: str | os.PathLike[str], *, path: str | None = None, robot: str | None = None,
                  cycle_s: float | None = None) -> CommandSet:
    """Read a command file and its sidecar.

    Parameters
    ----------
    file : str or PathLike
        ``commands.csv``.
    path, robot : str, optional
        Override (or, without a sidecar, supply) the path spec and robot.
    cycle_s : float, optional
        Without a sidecar: the command cycle (default from the ``t`` column).

    Returns
    -------
    CommandSet
        Without a sidecar the joint unit is left to the caller
        (``meta["units"]["q"] = None``, values as written) and no excitation
        is known.

    Raises
    ------
    LogError
        Missing sidecar (and no ``path``), a sidecar that does not belong to
        the file (hash), a bad header, a non-uniform time column, or a row
        count that differs from the sidecar.
    """
    csv_path = Path(file)
    meta_path = sidecar_path(csv_path)
    if not csv_path.is_file():
        raise FileNotFoundError(f"{csv_path}: no such commands file")
    raw = csv_path.read_bytes()
    meta, excitation = _sidecar_of(csv_path, meta_path, raw, path=path, robot=robot)
    t, q, rows = _command_rows(csv_path)
    if meta.get("units", {}).get("q") == "deg":
        q = q / RAD_TO_DEG
    cyc = _checked_cycle(csv_path, t, rows, meta.get("cycle_s") or cycle_s)
    if "n" in meta and meta["n"] != t.size:
        raise LogError(f"{csv_path}: {t.size} commands but {meta_path.name} says {meta['n']}; re-export")
    meta["cycle_s"] = cyc
    exc = None
    if excitation is not None:
        exc = np.asarray(excitation, float)
        if exc.shape != q.shape:
            raise LogError(f"{meta_path}: excitation_rad has shape {exc.shape}; expected {q.shape}; re-export")
    return CommandSet(q_command=np.ascontiguousarray(q), cycle_s=cyc, meta=meta, excitation=exc)

