"""Import a run from files (commands + joint log + tracker export) and calibrate a tracker from logs.

:func:`import_run` builds the :class:`~flexpath.records.Record` that the
learning code consumes from what a real cell produces::

    q_desired, x_desired   the path, re-planned from the spec in the commands' sidecar
    q_command              commands.csv (checked: q_c − ε = FF(q_d) for the exported controller)
    q_motor                the joint log, checked and resampled onto the command cycle
    x_motor = f(q_motor)   nominal kinematics of the robot type
    tracker                the raw export (device clock, tracker frame, m, valid)
    x_external             tracker → robot frame (calibration R, p), device clock → robot
                           cycle with the offset/drift estimated from this run's motion
                           (measure.estimate_clock); NaN over dropouts

:func:`calibrate_logs` makes the calibration from a run of static poses
(the built-in ``calibration`` path): the frame from the still windows
(:func:`flexpath.method.registration.calibrate_static`) and the clock offset and drift
from the motion between the poses (:func:`flexpath.method.clock.estimate_clock`).

Clocks
------
The calibration's clock relates the device clock to the time stamps of the
*joint log* (the controller's clock): ``t_dev = offset + (1 + drift)·t_log``.
For a run whose first command is at log time ``t0`` the device reads
``offset + (1 + drift)·t0`` at record time 0; that is the first guess of the
run's clock, refined from the run's own motion.  A second guess assumes the
two recordings started together (first tracker stamp ↔ first command); the
better fit wins, so a tracker that restarts its clock for every measurement
is handled as well as one with a continuous clock.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
from dataclasses import dataclass, field, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from flexpath import __version__
from flexpath.cell.logs.commands import (
    CommandSet,
    controller_from_meta,
    meta_correction_limit_rad,
    read_commands,
    resolve_robot,
)
from flexpath.cell.logs.diadem import is_diadem_header, read_trace_joints
from flexpath.cell.logs.joint_log import (
    DEFAULT_MAX_MISSING_CYCLES,
    JointLog,
    follow_check,
    read_joint_log,
    resample_joints,
)
from flexpath.cell.logs.mapping import ColumnMap, LogFormat
from flexpath.cell.logs.rosbag import read_bag_joints, read_bag_tracker
from flexpath.cell.logs.table import LogError, LogIssue, LogReport
from flexpath.cell.logs.tracker_log import read_tracker_log
from flexpath.conventions import DEG_TO_RAD, RAD_TO_DEG
from flexpath.method.calibration import Calibration, CalibrationError
from flexpath.method.clock import ClockEstimate, estimate_clock, to_robot
from flexpath.method.registration import calibrate_static
from flexpath.method.static import MIN_POSES, StaticFitError, fit_static
from flexpath.paths import load_path
from flexpath.records import Record, TrackerData
from flexpath.robot.model import RobotModel
from flexpath.robot.params import load_robot

logger = logging.getLogger(__name__)

__all__ = ["ImportResult", "LogCalibration", "import_run", "calibrate_logs", "nominal_model",
           "ResidualVerdict", "residual_verdict", "MAX_EXTERNAL_MISFIT_M"]

#: Largest rms distance between x_external and x_motor accepted, m: beyond it
#: the calibration does not belong to this cell (or the unit is wrong).
MAX_EXTERNAL_MISFIT_M: float = 5e-3

#: Largest |q_c − ε − FF(q_d)| accepted when checking commands against the path, rad.
COMMAND_CHECK_TOL_RAD: float = 1e-7


def nominal_model(robot: str):
    """Nominal kinematics of a robot spec (``kr6:variant=3`` → ``kr6``)."""
    return RobotModel.from_params(load_robot(robot).nominal())


def _jsonable(value: Any) -> Any:
    """Plain JSON types; NaN/inf → None; tuples → lists."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _file_info(file: str | os.PathLike[str] | None) -> dict[str, Any] | None:
    if file is None:
        return None
    p = Path(file)
    return {"name": p.name, "sha256": hashlib.sha256(p.read_bytes()).hexdigest()}


def _load_map(columns: ColumnMap | str | os.PathLike[str] | None) -> tuple[ColumnMap, str]:
    if columns is None:
        return ColumnMap(), "the mapping"
    if isinstance(columns, ColumnMap):
        return columns, columns.source or "the mapping"
    cmap = ColumnMap.from_toml(columns)
    return cmap, str(columns)


def _load_calibration(calibration: Calibration | str | os.PathLike[str]) -> tuple[Calibration, dict | None]:
    """The calibration and its file (name, absolute path, sha256: ``train --records`` finds it again)."""
    if isinstance(calibration, Calibration):
        return calibration, None
    return Calibration.from_toml(calibration), {**_file_info(calibration), "path": str(Path(calibration).resolve())}


def _files_info(paths) -> list[dict[str, Any]]:
    """Name and SHA-256 of each file (a bag directory: of each file in it)."""
    out = []
    for p in paths:
        p = Path(p)
        if p.is_dir():
            out += [{"name": f"{p.name}/{f.name}", "sha256": hashlib.sha256(f.read_bytes()).hexdigest()}
                    for f in sorted(p.iterdir()) if f.is_file()]
        elif p.is_file():
            out.append(_file_info(p))
    return out


def _one_or_many(files: list[dict[str, Any]]) -> dict[str, Any] | list[dict[str, Any]] | None:
    return None if not files else (files[0] if len(files) == 1 else files)


@dataclass(frozen=True)
class _Joints:
    """A joint log from any of the formats, with what the format adds."""

    log: JointLog
    label: str                       # for messages: the file, or the bag and topic
    files: list[dict[str, Any]]
    commanded: JointLog | None = None  # KUKA.Trace: the commanded positions
    t_ref_ns: int | None = None        # bag: the stamp counted as time 0


def _read_joints(joints, *, bag, topic: str, fmt: LogFormat, fmt_source: str, urdf_names=None,
                 q_reference=None, duration_s=None) -> _Joints:
    """The joint log of a CSV file, a KUKA.Trace (DIAdem) export or a ROS 2 bag."""
    if bag is not None:
        if joints is not None:
            raise LogError(f"{bag}: give the joints either as a bag (--bag … --joints-topic) or as a file (--joints), "
                           "not both")
        bj = read_bag_joints(bag, topic=topic, fmt=fmt, urdf_names=urdf_names, q_reference=q_reference,
                             duration_s=duration_s)
        return _Joints(log=bj.log, label=f"{bag} {topic}", files=_files_info([bag]), t_ref_ns=bj.t_ref_ns)
    if joints is None:
        raise LogError("no joint log: give --joints (CSV or KUKA.Trace .dat) or --bag with --joints-topic")
    if is_diadem_header(joints):
        tl = read_trace_joints(joints, fmt=fmt, q_reference=q_reference, duration_s=duration_s)
        data = [Path(joints).parent / f for f in tl.info["data_files"]]
        return _Joints(log=tl.joints, label=str(joints), files=_files_info([joints, *data]), commanded=tl.commanded)
    jl = read_joint_log(joints, fmt=fmt, q_reference=q_reference, duration_s=duration_s, fmt_source=fmt_source)
    return _Joints(log=jl, label=str(joints), files=_files_info([joints]))


def _read_tracker(tracker, *, bag, topic: str | None, t_ref_ns: int | None, fmt: LogFormat, fmt_source: str,
                  duration_s: float | None):
    """(TrackerLog, label, files) of a tracker export (CSV) or a bag's tracker topic; None without either."""
    if topic is not None:
        if bag is None:
            raise LogError(f"--tracker-topic {topic} needs the bag (--bag)")
        if tracker is not None:
            raise LogError(f"{tracker}: give the tracker either as a bag topic (--tracker-topic) or as a file "
                           "(--tracker), not both")
        tl = read_bag_tracker(bag, topic=topic, t_ref_ns=t_ref_ns or 0, fmt=fmt, duration_s=duration_s)
        return tl, f"{bag} {topic}", []
    if tracker is None:
        return None
    return read_tracker_log(tracker, fmt=fmt, duration_s=duration_s, fmt_source=fmt_source), str(tracker), \
        _files_info([tracker])


def _align_with_commanded(src: _Joints, cs: CommandSet, *, t0_s: float | None, mode: str,
                          max_missing_cycles: int) -> tuple[float | None, dict[str, Any] | None, str | None]:
    """KUKA.Trace: the commanded channels must be the commands; their lag gives the first command's time.

    Returns (t0_s, check, note): the log time of command 0 (unchanged if the
    mapping gives it or the commanded positions start with the trace), the
    check's figures, and a line for the report when t0 was moved.
    """
    if src.commanded is None:
        return t0_s, None, None
    n, cycle = cs.n, cs.cycle_s
    where = f"{src.label} (commanded channels)"
    note = None
    if t0_s is None:
        qc, _ = resample_joints(src.commanded, n=n, cycle_s=cycle, mode=mode, max_missing_cycles=max_missing_cycles)
        first = follow_check(qc, cs.q_command, cycle_s=cycle, file=where)
        lag = int(first["lag_cycles"])
        if lag > 0:
            t0_s = float(src.commanded.t[0]) + lag * cycle
            note = (f"the commanded positions start {lag} cycle(s) after the trace: the first command is taken at "
                    f"{t0_s:.6g} s of the trace (set t0 in the mapping to override)")
    qc, _ = resample_joints(src.commanded, n=n, cycle_s=cycle, t0_s=t0_s, mode=mode,
                            max_missing_cycles=max_missing_cycles)
    check = follow_check(qc, cs.q_command, cycle_s=cycle, file=where)
    if check["lag_cycles"] != 0:
        raise LogError(f"{where}: the commanded positions run {check['lag_cycles']} cycles behind the commands even "
                       "after alignment; the trace belongs to another run, or set t0 in the mapping")
    return t0_s, {"rms_deg": check["rms_deg"], "channels": src.commanded.report.info.get("channels")}, note


@dataclass(frozen=True)
class ImportResult:
    """An imported run and what the import found.

    Attributes
    ----------
    record : Record
        ``source = "import"``; validated.
    reports : tuple of LogReport
        Joint log, then tracker export (if any).
    clock : ClockEstimate or None
        The run's clock fit (None without tracker or with ``clock="calibration"``).
    calibration : Calibration or None
        The calibration with this run's clock, as applied.
    """

    record: Record
    reports: tuple[LogReport, ...]
    clock: ClockEstimate | None = None
    calibration: Calibration | None = None

    def lines(self) -> list[str]:
        """Human-readable findings, one per line."""
        out: list[str] = []
        for rep in self.reports:
            out.extend(rep.lines())
        return out


def _command_unit_without_sidecar(cs: CommandSet, q_desired: np.ndarray) -> CommandSet:
    """Tell rad from deg by comparing with the planned path (sidecar-less commands)."""
    if cs.meta.get("units", {}).get("q") is not None:
        return cs
    rad = np.abs(cs.q_command - q_desired).max()
    deg = np.abs(cs.q_command * DEG_TO_RAD - q_desired).max()
    unit = "rad" if rad <= deg else "deg"
    q = cs.q_command if unit == "rad" else cs.q_command * DEG_TO_RAD
    meta = {**cs.meta, "units": {"t": "s", "q": unit}}
    logger.info("commands without sidecar: joint unit read as %s (max |q_c − q_d| %.3g rad)", unit, min(rad, deg))
    return replace(cs, q_command=q, meta=meta)


def _check_commands(cs: CommandSet, planned, model, file: str) -> None:
    """q_c − ε must be the exported controller's commands for the re-planned path."""
    ctrl = controller_from_meta(cs.meta.get("controller"))
    corr = meta_correction_limit_rad(cs.meta, file)
    if ctrl is None:
        dev = np.abs(cs.q_command - planned.q).max(axis=0)
        if np.any(dev > corr + 1e-9):
            j = int(np.argmax(dev - corr))
            raise LogError(f"{file}: the commands deviate from the path {planned.name!r} by up to "
                           f"{dev[j] * RAD_TO_DEG:.3g}° on A{j + 1} (more than its {corr[j] * RAD_TO_DEG:g}° "
                           "correction limit); is --path right?")
        return
    q_ff = ctrl.apply(planned.q, limits=model.limits, correction_limit_rad=corr, kinematics=model)
    dev = np.abs(cs.q_feedforward - q_ff).max()
    if dev > COMMAND_CHECK_TOL_RAD:
        k, j = np.unravel_index(int(np.argmax(np.abs(cs.q_feedforward - q_ff))), q_ff.shape)
        raise LogError(
            f"{file}: the commands minus the recorded excitation differ from the exported controller's commands "
            f"for the path {cs.meta.get('path')!r} as planned now by {dev:.3g} rad (cycle {k}, A{j + 1}); the "
            "path file or the planner changed since the export — re-export the commands and repeat the run")


def _clock_guesses(cal: Calibration, tracker: TrackerData, t0_s: float) -> list[tuple[str, float]]:
    ok = np.asarray(tracker.valid, bool)
    # t_dev = offset + (1 + δ) t_log,  t_log = t0 + τ  ⇒  device reading at τ = 0: offset + (1 + δ) t0
    guesses = [("calibration", cal.clock_offset_s + (1.0 + cal.clock_drift) * t0_s)]
    if ok.any():
        guesses.append(("recordings start together", float(np.asarray(tracker.t)[ok][0])))
    return guesses


def _sync_clock(t: np.ndarray, x_motor: np.ndarray, tracker: TrackerData, cal: Calibration, *,
                t0_s: float, search_s: float, file: str) -> tuple[ClockEstimate, str]:
    """Estimate the run's clock from each guess; keep the best fit."""
    best: tuple[ClockEstimate, str] | None = None
    errors = []
    tried: list[float] = []
    for name, guess in _clock_guesses(cal, tracker, t0_s):
        if any(abs(guess - g) < 0.25 * search_s for g in tried):
            continue
        tried.append(guess)
        try:
            est = estimate_clock(t, x_motor, tracker, cal.R, cal.p, offset_guess_s=guess, search_s=search_s,
                                 drift=cal.clock_drift)
        except CalibrationError as exc:
            errors.append(f"{name} ({guess:.4g} s): {exc}")
            continue
        if best is None or est.rms_m < best[0].rms_m:
            best = (est, name)
    if best is None:
        raise LogError(f"{file}: the tracker samples match the robot motion for no clock offset within "
                       f"±{search_s:g} s of the guesses ({'; '.join(errors)}); check that the tracker recorded "
                       "this run and the calibration file, or widen the search (--clock-search-s)")
    return best


def _planned_commands(cs: CommandSet, cmd_file: str, *, path: str | None,
                      robot: str | None) -> tuple[CommandSet, str, str, RobotModel, Any]:
    """Re-plan the path of the commands and check the commands against it.

    Returns (commands with their joint unit known, robot spec, path spec,
    nominal model, planned path).
    """
    found = resolve_robot(cs.meta.get("robot"), cs.meta.get("robot_type"), given=robot, where=cmd_file)
    if found is None:
        raise LogError(f"{cmd_file}: no robot in the sidecar; pass --robot")
    robot_spec, robot_type = found
    cs = replace(cs, meta={**cs.meta, "robot": robot_spec, "robot_type": robot_type})
    path_spec = path or cs.meta.get("path")
    if not path_spec:
        raise LogError(f"{cmd_file}: no path spec in the sidecar; pass --path")
    model = nominal_model(robot_spec)
    planned = load_path(path_spec, model, cycle_s=cs.cycle_s)
    if planned.n != cs.n:
        raise LogError(f"{cmd_file}: {cs.n} commands but the path {path_spec!r} has {planned.n} cycles at "
                       f"{cs.cycle_s * 1e3:g} ms; are path and cycle right?")
    cs = _command_unit_without_sidecar(cs, planned.q)
    _check_commands(cs, planned, model, cmd_file)
    return cs, robot_spec, path_spec, model, planned


def _motor_positions(src: _Joints, cs: CommandSet, cmap: ColumnMap, *,
                     max_missing_cycles: int) -> tuple[np.ndarray, LogReport]:
    """q_motor on the command cycle, checked to follow the commands; the joint log's report with the checks."""
    n, cycle = cs.n, cs.cycle_s
    jl, joints_label = src.log, src.label
    t0_s = None
    if cmap.joints.t0 is not None:
        t0_s = cmap.joints.t0 * (1e-3 if jl.report.info["time_unit"] == "ms" else 1.0)
    t0_s, trace_check, note = _align_with_commanded(src, cs, t0_s=t0_s, mode=cmap.joints.resample,
                                                    max_missing_cycles=max_missing_cycles)
    q_motor, jrep = resample_joints(jl, n=n, cycle_s=cycle, t0_s=t0_s, mode=cmap.joints.resample,
                                    max_missing_cycles=max_missing_cycles)
    follow = follow_check(q_motor, cs.q_command, cycle_s=cycle, file=joints_label)
    if not 1 <= follow["lag_cycles"] <= 6:
        logger.warning("%s: the joints follow the commands with a lag of %d cycles (expected 1–6); is t0 right?",
                       joints_label, follow["lag_cycles"])
    extra = {"follow": follow, **({"trace_commands": trace_check} if trace_check else {})}
    issues = jrep.issues + ((LogIssue("alignment", (), note),) if note else ())
    jrep = LogReport(file=jrep.file, n_rows=jrep.n_rows, n_used=jrep.n_used, issues=issues,
                     info={**jrep.info, **extra})
    return q_motor, jrep


@dataclass(frozen=True)
class _External:
    """The tracker side of an imported run."""

    data: TrackerData                 # the raw export
    x_external: np.ndarray            # (N, 3) in the robot frame on the command cycle, m; NaN over dropouts
    clock: ClockEstimate | None       # the run's clock fit (None with clock="calibration")
    calibration: Calibration          # with this run's clock, as applied
    report: LogReport
    meta: dict[str, Any]              # the record meta's "calibration" and "clock"
    files: list[dict[str, Any]]


def _run_clock(t: np.ndarray, x_motor: np.ndarray, data: TrackerData, cal: Calibration, *, clock: str,
               t0_s: float, search_s: float, file: str) -> tuple[ClockEstimate | None, Calibration]:
    """The calibration with this run's clock: estimated from its motion, or the calibration's own."""
    if clock == "estimate":
        est, guess = _sync_clock(t, x_motor, data, cal, t0_s=t0_s, search_s=search_s, file=file)
        synced = cal.with_clock(est.offset_s, est.drift, source=f"estimate_clock on this run (guess: {guess})")
        if est.ambiguous:
            logger.warning("%s: the clock offset is ambiguous (the motion repeats itself)", file)
        return est, synced
    # t_dev = offset + (1 + δ) t_log at t_log = t0: the device reading at record time 0
    return None, cal.with_clock(cal.clock_offset_s + (1.0 + cal.clock_drift) * t0_s, cal.clock_drift,
                                source="calibration")


def _external_misfit(x_external: np.ndarray, x_motor: np.ndarray, file: str) -> tuple[np.ndarray, float]:
    """(cycles with a tracker sample, rms |x_external − x_motor| over them in m); refused if either is off."""
    ok = np.all(np.isfinite(x_external), axis=1)
    if ok.sum() < 20:
        raise LogError(f"{file}: after the clock sync only {int(ok.sum())} cycles have a tracker sample; "
                       "the tracker did not record this run, or its clock is far off")
    misfit = float(np.sqrt(np.mean(np.sum((x_external[ok] - x_motor[ok]) ** 2, axis=1))))
    if misfit > MAX_EXTERNAL_MISFIT_M:
        raise LogError(f"{file}: after calibration the tracker is {misfit * 1e3:.3g} mm rms from the "
                       f"robot's TCP (more than {MAX_EXTERNAL_MISFIT_M * 1e3:g} mm): the calibration does not "
                       "belong to this set-up (tracker moved?), or the position unit is wrong")
    return ok, misfit


def _tracker_meta(cal: Calibration, cal_file: dict | None, synced: Calibration, est: ClockEstimate | None,
                  clock: str) -> dict[str, Any]:
    """The calibration and the clock as applied, for the record's meta."""
    return {
        "calibration": {"file": cal_file, "R": cal.R.tolist(), "p_m": cal.p.tolist(),
                        "rms_residual_m": cal.rms_residual_m if cal.residuals_m.size else None},
        "clock": {"offset_s": synced.clock_offset_s, "drift": synced.clock_drift,
                  "source": synced.meta.get("clock_source", clock),
                  **({} if est is None else {"offset_std_s": est.offset_std_s, "rms_m": est.rms_m,
                                             "ambiguous": est.ambiguous, "drift_fitted": est.drift_fitted})},
    }


def _external_positions(tracker, *, bag, tracker_topic: str | None, src: _Joints, calibration, cmap: ColumnMap,
                        map_source: str, clock: str, clock_search_s: float, t: np.ndarray, x_motor: np.ndarray,
                        t0_s: float, duration_s: float) -> _External:
    """The tracker export on the robot's frame and cycle (calibration, this run's clock), checked against x_motor."""
    tracker_label = str(tracker) if tracker is not None else f"{bag} {tracker_topic}"
    if calibration is None:
        raise LogError(f"{tracker_label}: a tracker export needs the tracker calibration (frame and clock); "
                       "make it with flexpath calibrate and pass --calibration tracker.toml")
    cal, cal_file = _load_calibration(calibration)
    tl, tracker_label, tracker_files = _read_tracker(tracker, bag=bag, topic=tracker_topic, t_ref_ns=src.t_ref_ns,
                                                     fmt=cmap.tracker, fmt_source=map_source, duration_s=duration_s)
    est, synced = _run_clock(t, x_motor, tl.data, cal, clock=clock, t0_s=t0_s, search_s=clock_search_s,
                             file=str(tracker_label))
    x_external = to_robot(tl.data, synced, t)
    ok, misfit = _external_misfit(x_external, x_motor, str(tracker_label))
    trep = tl.report
    info = {**trep.info, "x_external_missing_fraction": float(1.0 - ok.mean()), "misfit_rms_mm": misfit * 1e3}
    trep = LogReport(file=trep.file, n_rows=trep.n_rows, n_used=trep.n_used, issues=trep.issues, info=info)
    return _External(data=tl.data, x_external=x_external, clock=est, calibration=synced, report=trep,
                     meta=_tracker_meta(cal, cal_file, synced, est, clock), files=tracker_files)


def _import_meta(commands, cs: CommandSet, planned, *, robot_spec: str, path_spec: str, src: _Joints,
                 jrep: LogReport, ext: _External | None) -> dict[str, Any]:
    """The record's meta: where the run came from, its files, the controller and the logs' reports."""
    meta = {
        "cycle_s": cs.cycle_s,
        "robot": robot_spec,
        "robot_type": cs.meta.get("robot_type"),
        "path": planned.name,
        "path_spec": str(path_spec),
        "source": "import",
        "flexpath_version": __version__,
        "imported": datetime.now(timezone.utc).isoformat(timespec="seconds").replace("+00:00", "Z"),
        "files": {"commands": _file_info(None if isinstance(commands, CommandSet) else commands),
                  "joints": _one_or_many(src.files), "tracker": _one_or_many(ext.files if ext is not None else [])},
        "controller": cs.meta.get("controller"),
        "correction_limit_deg": cs.meta.get("correction_limit_deg", 5.0),
        "excitation": cs.meta.get("excitation"),
        "joints_log": jrep.to_dict(),
        "external": ext is not None,
    }
    if ext is not None:
        meta["tracker_log"] = ext.report.to_dict()
        meta.update(ext.meta)
    return json.loads(json.dumps(_jsonable(meta), allow_nan=False))


def import_run(
    commands: CommandSet | str | os.PathLike[str],
    joints: str | os.PathLike[str] | None = None,
    *,
    tracker: str | os.PathLike[str] | None = None,
    bag: str | os.PathLike[str] | None = None,
    joints_topic: str = "/joint_states",
    tracker_topic: str | None = None,
    calibration: Calibration | str | os.PathLike[str] | None = None,
    columns: ColumnMap | str | os.PathLike[str] | None = None,
    path: str | None = None,
    robot: str | None = None,
    clock: str = "estimate",
    clock_search_s: float = 0.5,
    max_missing_cycles: int = DEFAULT_MAX_MISSING_CYCLES,
) -> ImportResult:
    """Build a record from a command file, a robot joint log and a tracker export.

    Parameters
    ----------
    commands : CommandSet or str or PathLike
        ``commands.csv`` (with its sidecar) as written by ``flexpath export``.
    joints : str or PathLike, optional
        The robot's joint log: a CSV file (see :mod:`flexpath.cell.logs.joint_log`)
        or a KUKA.Trace export's ``.dat`` header (see :mod:`flexpath.cell.logs.diadem`).
    tracker : str or PathLike, optional
        The tracker export of the same run (see :mod:`flexpath.cell.logs.tracker_log`).
    bag : str or PathLike, optional
        A ROS 2 bag of the run instead of ``joints`` (see :mod:`flexpath.cell.logs.rosbag`).
    joints_topic, tracker_topic : str
        The bag's ``JointState`` topic and (optional) tracker topic.
    calibration : Calibration or str or PathLike, optional
        Tracker frame and clock (``flexpath calibrate``); required with ``tracker``.
    columns : ColumnMap or str or PathLike, optional
        Column mapping (``columns.toml``).
    path, robot : str, optional
        Override the sidecar's path spec and robot (required without a sidecar).
    clock : {"estimate", "calibration"}
        Estimate the run's clock offset/drift from its motion (default), or
        use the calibration's clock as it is (runs with too little motion).
    clock_search_s : float
        Half-width of the clock search around each guess, s.
    max_missing_cycles : int
        Longest run of missing joint-log cycles that is bridged.

    Returns
    -------
    ImportResult

    Raises
    ------
    LogError
        An unusable file (the message names it, the rows and what to fix);
        commands that do not belong to the path; a joint log that does not
        follow the commands; a tracker that does not match the robot after
        calibration.
    """
    if clock not in ("estimate", "calibration"):
        raise ValueError(f"clock {clock!r} is unknown; use 'estimate' or 'calibration'")

    cs = commands if isinstance(commands, CommandSet) else read_commands(commands, path=path, robot=robot)
    cmd_file = "commands" if isinstance(commands, CommandSet) else str(commands)
    cs, robot_spec, path_spec, model, planned = _planned_commands(cs, cmd_file, path=path, robot=robot)
    cmap, map_source = _load_map(columns)
    n, cycle = cs.n, cs.cycle_s
    # -- joints ------------------------------------------------------------
    urdf_names = list(model.model.names)[1:] if model.params.urdf_path else None
    src = _read_joints(joints, bag=bag, topic=joints_topic, fmt=cmap.joints, fmt_source=map_source,
                       urdf_names=urdf_names, q_reference=cs.q_command, duration_s=(n - 1) * cycle)
    q_motor, jrep = _motor_positions(src, cs, cmap, max_missing_cycles=max_missing_cycles)
    t0_s = float(jrep.info["t0_s"])
    x_motor = model.fk_many(q_motor)
    t = np.arange(n) * cycle
    # -- tracker -------------------------------------------------------------
    ext = None
    if tracker is not None or tracker_topic is not None:
        ext = _external_positions(tracker, bag=bag, tracker_topic=tracker_topic, src=src, calibration=calibration,
                                  cmap=cmap, map_source=map_source, clock=clock, clock_search_s=clock_search_s,
                                  t=t, x_motor=x_motor, t0_s=t0_s, duration_s=n * cycle)
    meta = _import_meta(commands, cs, planned, robot_spec=robot_spec, path_spec=path_spec, src=src, jrep=jrep,
                        ext=ext)
    record = Record(t=t, q_desired=np.ascontiguousarray(planned.q, float), q_command=cs.q_command.astype(float),
                    q_motor=np.ascontiguousarray(q_motor, float), x_desired=np.ascontiguousarray(planned.x, float),
                    x_motor=x_motor, x_external=None if ext is None else ext.x_external,
                    tracker=None if ext is None else ext.data, meta=meta)
    record.validate(source=src.label)
    logger.info("imported %s: %d cycles, %s", planned.name, n, "with tracker" if ext is not None else "joints only")
    if ext is None:
        return ImportResult(record=record, reports=(jrep,), clock=None, calibration=None)
    return ImportResult(record=record, reports=(jrep, ext.report), clock=ext.clock, calibration=ext.calibration)


# ---------------------------------------------------------------------------
# Calibration from logs
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class LogCalibration:
    """A tracker calibration made from a static-pose run's logs.

    Attributes
    ----------
    calibration : Calibration
        Frame (static poses) and clock (motion) relative to the joint log's clock.
    clock : ClockEstimate
        The clock fit on the run's motion.
    coarse_offset_s : float
        The offset from pairing the still windows (before the motion fit), s.
    reports : tuple of LogReport
        Joint log, tracker export.
    """

    calibration: Calibration
    clock: ClockEstimate
    coarse_offset_s: float
    reports: tuple[LogReport, ...] = field(default=())

    @property
    def residuals_mm(self) -> np.ndarray:
        """Registration residual per pose, mm."""
        return self.calibration.residuals_m * 1e3


#: The tracker's 3-D position accuracy after calibration, m: the paper's ≈ 0.1 mm (the twin's
#: tracker gives the same, :data:`flexpath.twin.tracker.DEFAULT_DISTANCE_NOISE_M`).  A pose's
#: static mean averages a hundred samples or more, so its noise is smaller still.
DEVICE_NOISE_M: float = 1e-4

#: A registration residual up to this many times the device noise is noise and what no model
#: holds (the target's centring on the tool, thermal drift of a stand): 1 mm rms.
NOISE_FACTOR: float = 10.0

#: Margin on the arm's expected static error computed from the robot file: its gear stiffness
#: is derived by rules (``robot init``), a real gear may be half as stiff and sag twice as far.
SAG_FACTOR: float = 2.0


@dataclass(frozen=True)
class ResidualVerdict:
    """What a calibration's registration residuals say (:func:`residual_verdict`).

    Attributes
    ----------
    rms_m : float
        The residuals' rms, m.
    limit_m : float
        ``NOISE_FACTOR · DEVICE_NOISE_M + SAG_FACTOR · expected_static_m``, m.
    expected_static_m : float
        rms over the poses of the static error the robot file predicts (gear
        sag under gravity ``J_p K⁻¹ g(q)`` and the type's tolerances of joint
        zeros and link lengths), m.
    static_left_m : float or None
        The residual the static model (gear sag and joint zeros,
        :func:`flexpath.method.static.fit_static`) leaves on poses it did not
        see (leave-one-out rms), m; None with too few poses for the fit.
    static_kept : bool
        The fit predicts unseen poses clearly better than none (its own rule).
    """

    rms_m: float
    limit_m: float
    expected_static_m: float
    static_left_m: float | None
    static_kept: bool = False

    @property
    def sag(self) -> bool:
        """The static model explains the residual down to the device's noise: it is the arm's sag."""
        return (self.static_kept and self.static_left_m is not None
                and self.static_left_m <= NOISE_FACTOR * DEVICE_NOISE_M)

    @property
    def refused(self) -> bool:
        """Far beyond noise and sag, and not the arm's static error."""
        return self.rms_m > self.limit_m and not self.sag

    def line(self) -> str:
        """One line: the residual against its limit, and what it is."""
        mm = 1e3
        head = (f"residual rms {self.rms_m * mm:.3f} mm against {self.limit_m * mm:.3g} mm "
                f"({NOISE_FACTOR:g} × the device's {DEVICE_NOISE_M * mm:g} mm + {SAG_FACTOR:g} × the arm's expected "
                f"static error {self.expected_static_m * mm:.3f} mm)")
        if self.sag:
            return (f"{head}: the static model (gear sag, joint zeros) leaves {self.static_left_m * mm:.3f} mm on "
                    "poses it did not see — the residual is the arm's gravity sag, which training compensates "
                    "(train --records … --mode external), not a pairing problem")
        return f"{head}: {'refused' if self.refused else 'ok'}"

    def error(self, robot: str) -> str:
        """The refusal: the figures and the likely causes in order."""
        mm = 1e3
        left = ("" if self.static_left_m is None else
                f"; the static model (gear sag, joint zeros) leaves {self.static_left_m * mm:.3g} mm of it")
        return (f"the calibration's residuals are {self.rms_m * mm:.3g} mm rms, far beyond the device's noise and "
                f"the arm's sag ({self.limit_m * mm:.3g} mm = {NOISE_FACTOR:g} × {DEVICE_NOISE_M * mm:g} mm + "
                f"{SAG_FACTOR:g} × {self.expected_static_m * mm:.3g} mm expected static error){left}. Likely causes, "
                f"most likely first: (1) the robot: the poses were computed with {robot} — is it the robot that ran "
                "them? (--robot FILE, or --commands CAL.csv whose sidecar names it); (2) the tool frame: the robot "
                "file's TCP is not where the tracker's target sits (robot init --tcp FRAME, the tool's offset); "
                "(3) the pairing of the still poses: a pose missed in one log shifts the pairs (compare the windows "
                "above with the run); (4) the units: the tracker's position unit or the joints' (set them in --map "
                "COLUMNS.toml). Nothing written")


def _expected_static_m(model: RobotModel, q: np.ndarray) -> float:
    """rms over the poses of |J_p K⁻¹ g(q)| + the type's zero and link-length tolerances at the TCP, m."""
    params = model.params
    K = params.arr("joints", "gear_stiffness")
    J = model.jacobians(q)[:, :3, :]                                     # (P, 3, 6)
    sag = np.array([J[i] @ (model.gravity_torque(qq) / K) for i, qq in enumerate(q)])
    tol = params.data.get("variant", {})
    zero = float(tol.get("encoder_offset_abs_deg", 0.0)) * DEG_TO_RAD  # each joint's zero, ± (uniform)
    links = float(tol.get("link_length_abs", 0.0))
    # uniform ±a has rms a/√3; the zeros act through each joint's lever, the lengths add up along the chain
    unit = np.sqrt(np.sum(J**2, axis=(1, 2)) * (zero / np.sqrt(3)) ** 2 + 7 * (links / np.sqrt(3)) ** 2)
    sag = sag - sag.mean(axis=0)  # the registration absorbs the common shift (and the mastering pose's own sag)
    return float(np.sqrt(np.mean(np.sum(sag**2, axis=1) + unit**2)))


def residual_verdict(calibration: Calibration, robot: str) -> ResidualVerdict:
    """Whether a calibration's residuals are the device's noise and the arm's static error, or a wrong set-up.

    The residuals of a correct set-up are the device's noise (up to
    ``NOISE_FACTOR · DEVICE_NOISE_M``) plus the arm's static error at the poses
    — its gravity sag, joint zeros and link lengths, which the encoders do not
    see (up to ``SAG_FACTOR`` times what the robot file predicts).  Beyond
    that, a residual that the static model of :func:`~flexpath.method.static.fit_static`
    (``model="joints"``) removes down to the noise is still the arm's sag
    (gears softer than the file's); anything else is a wrong robot, tool
    frame, pairing or unit (:meth:`ResidualVerdict.error`).

    Parameters
    ----------
    calibration : Calibration
        Made from the poses' joint angles (``poses_q_rad``).
    robot : str
        Robot spec whose nominal model gave the poses' TCP.
    """
    model = nominal_model(robot)
    q = np.asarray(calibration.poses_q_rad, float).reshape(-1, 6)
    rms = float(calibration.rms_residual_m)
    expected = _expected_static_m(model, q) if q.shape[0] else 0.0
    left, kept = None, False
    if q.shape[0] >= MIN_POSES:
        try:
            quality = fit_static(calibration, model, model="joints").quality
            left, kept = quality["leave_one_out_rms_mm"] / 1e3, bool(quality["kept"])
        except StaticFitError:
            pass
    return ResidualVerdict(rms_m=rms, limit_m=NOISE_FACTOR * DEVICE_NOISE_M + SAG_FACTOR * expected,
                           expected_static_m=expected, static_left_m=left, static_kept=kept)


def calibrate_logs(
    joints: str | os.PathLike[str] | None = None,
    tracker: str | os.PathLike[str] | None = None,
    *,
    bag: str | os.PathLike[str] | None = None,
    joints_topic: str = "/joint_states",
    tracker_topic: str | None = None,
    robot: str = "kr6",
    columns: ColumnMap | str | os.PathLike[str] | None = None,
    commands: str | os.PathLike[str] | None = None,
    robot_max_speed: float = 5e-3,
    min_extent_m: float = 0.05,
    clock_search_s: float = 0.05,
    min_poses: int = MIN_POSES,
) -> LogCalibration:
    """Tracker calibration (frame and clock) from a run of static poses.

    Parameters
    ----------
    joints : str or PathLike, optional
        Joint log of the calibration run (poses held ≥ 1 s, e.g. the
        built-in ``calibration`` path), on the controller's clock: CSV or a
        KUKA.Trace ``.dat``.
    tracker : str or PathLike, optional
        Tracker export of the same run (CSV).
    bag, joints_topic, tracker_topic :
        A ROS 2 bag of the run instead (its JointState topic and tracker topic).
    robot : str
        Robot spec; its nominal kinematics give the TCP of each pose.
    columns : ColumnMap or str or PathLike, optional
        Column mapping.
    commands : str or PathLike, optional
        The commands of the run (tells degrees from radians, if needed).
    robot_max_speed : float
        Stillness threshold of the joints, rad/s (raised relative to the
        motion when the joints creep, see :func:`calibrate_static`).
    min_extent_m : float
        Poses whose thinnest rms extent is below this are flagged poorly spread, m.
    clock_search_s : float
        Half-width of the clock search around the window-pairing offset, s.
    min_poses : int
        Fewest still poses accepted (default what the static compensation needs).

    Returns
    -------
    LogCalibration

    Raises
    ------
    LogError
        An unusable file.
    CalibrationError
        Too few still poses could be paired, collinear poses, no motion for
        the clock fit.
    """
    cmap, map_source = _load_map(columns)
    q_ref = read_commands(commands).q_command if commands is not None else None
    model = nominal_model(robot)
    urdf_names = list(model.model.names)[1:] if model.params.urdf_path else None
    src = _read_joints(joints, bag=bag, topic=joints_topic, fmt=cmap.joints, fmt_source=map_source,
                       urdf_names=urdf_names, q_reference=q_ref)
    jl = src.log
    x = model.fk_many(jl.q)
    found = _read_tracker(tracker, bag=bag, topic=tracker_topic, t_ref_ns=src.t_ref_ns, fmt=cmap.tracker,
                          fmt_source=map_source, duration_s=float(jl.t[-1] - jl.t[0]))
    if found is None:
        raise LogError("a calibration needs the tracker's samples of the run: --tracker FILE or --tracker-topic TOPIC")
    tl, tracker_label, _ = found
    cal = calibrate_static(jl.t, x, tl.data, q_motor=jl.q, robot_max_speed=robot_max_speed,
                           min_extent_m=min_extent_m, min_poses=min_poses)
    coarse = cal.clock_offset_s
    est = estimate_clock(jl.t, x, tl.data, cal.R, cal.p, offset_guess_s=coarse, search_s=clock_search_s,
                         q_motor=jl.q, model=model, static=cal)
    cal = cal.with_clock(est.offset_s, est.drift, source="estimate_clock on the calibration run's motion")
    meta = dict(cal.meta)
    meta.update(robot=str(robot), joints_file=Path(joints).name if joints is not None else src.label,
                tracker_file=Path(tracker).name if tracker is not None else tracker_label,
                clock_reference="joint log time stamps (t_dev = offset + (1 + drift) t_log)",
                coarse_offset_s=coarse, clock_offset_std_s=est.offset_std_s, clock_rms_m=est.rms_m,
                clock_drift_fitted=est.drift_fitted,
                created=datetime.now(timezone.utc).isoformat(timespec="seconds").replace("+00:00", "Z"))

    cal = replace(cal, meta=meta)
    return LogCalibration(calibration=cal, clock=est, coarse_offset_s=coarse, reports=(jl.report, tl.report))
