"""Calibrate the tracker to the robot from a run of static poses:
``flexpath calibrate --tracker static.csv --joints static_joints.csv --out tracker.toml``.

Finds the poses held still in the joint log and in the tracker export, pairs
them, registers the tracker frame to the robot base (residual per pose
printed; a warning when the poses are poorly spread), then estimates the
tracker clock's offset and drift from the motion between the poses.  The
robot is the one the commands' sidecar names (``--commands cal.csv``) or
``--robot`` (both: one type, else refused).  Residuals far beyond the
device's noise and the arm's expected static error are refused, naming the
likely causes in order (:func:`flexpath.cell.logs.importer.residual_verdict`);
one the static model explains is reported as the arm's gravity sag.  Run the
built-in ``calibration`` path for it (``flexpath export --standard --path
calibration``).  ``flexpath import --calibration tracker.toml`` applies it."""

from __future__ import annotations

import argparse
import contextlib
import logging
from dataclasses import replace

from rich.table import Table

from flexpath.cell.logs import calibrate_logs, read_commands, sidecar_path
from flexpath.cell.logs.commands import resolve_robot
from flexpath.cell.logs.importer import residual_verdict
from flexpath.cli._common import add_json_arg, console, write_json
from flexpath.cli.import_ import print_reports
from flexpath.io import refuse_existing


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--tracker", metavar="STATIC.csv", help="tracker export of the calibration run")
    p.add_argument("--joints", metavar="STATIC_JOINTS.csv|TRACE.dat",
                   help="joint log of the calibration run (CSV or a KUKA.Trace .dat)")
    p.add_argument("--bag", metavar="BAG_DIR", help="a ROS 2 bag of the calibration run instead of the files")
    p.add_argument("--joints-topic", default="/joint_states", metavar="TOPIC",
                   help="the bag's JointState topic (default /joint_states)")
    p.add_argument("--tracker-topic", metavar="TOPIC", help="the bag's tracker topic (PointStamped or PoseStamped)")
    p.add_argument("--robot", help="robot type (nominal kinematics of the poses); default the one the --commands' "
                                    "sidecar names, else kr6 (said so)")
    p.add_argument("--commands", metavar="COMMANDS.csv",
                   help="the run's commands: their sidecar names the robot; they tell deg from rad if needed")
    p.add_argument("--map", metavar="COLUMNS.toml", help="column mapping: names, units, separators, time unit")
    p.add_argument("--min-extent-mm", type=float, default=50.0,
                   help="warn when the poses' thinnest rms extent is below this (default 50 mm)")
    p.add_argument("--still-rad-s", type=float, default=5e-3, metavar="RAD_S",
                   help="the joints count as still below this speed, rad/s (default 0.005; raised by itself "
                        "relative to the motion when the device sees poses still that the joints do not — creep)")
    p.add_argument("--out", required=True, metavar="TRACKER.toml", help="calibration file to write")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out file")
    add_json_arg(p)


class _Superseded(logging.Filter):
    """Drops the library's generic residual warnings: this command judges the residuals itself."""

    def filter(self, record: logging.LogRecord) -> bool:
        msg = str(record.msg)
        return not msg.startswith(("calibration residuals are large", "static compensation dropped"))


@contextlib.contextmanager
def _judged_here():
    loggers = [logging.getLogger(n) for n in ("flexpath.method.registration", "flexpath.method.static")]
    flt = _Superseded()
    for lg in loggers:
        lg.addFilter(flt)
    try:
        yield
    finally:
        for lg in loggers:
            lg.removeFilter(flt)


def _robot(args: argparse.Namespace) -> tuple[str, str, str]:
    """(robot spec, its type id, how it was chosen): --robot, the commands' sidecar (both: one type), else kr6."""
    stored = stored_type = None
    where = "--commands"
    if args.commands:
        where = sidecar_path(args.commands).name
        meta = read_commands(args.commands).meta
        stored, stored_type = meta.get("robot"), meta.get("robot_type")
    found = resolve_robot(stored, stored_type, given=args.robot, where=where)
    if found is None:
        spec, type_id = resolve_robot("kr6")
        return spec, type_id, "kr6 (assumed: neither --robot nor --commands with a sidecar given)"
    how = f"--robot {args.robot}" if args.robot else f"the robot {where} names"
    return found[0], found[1], f"{found[0]} ({how}, type {found[1]})"


def run(args: argparse.Namespace) -> int:
    refuse_existing(args.out, overwrite=args.force)
    if bool(args.joints) == bool(args.bag):
        raise ValueError("give the calibration run as --joints FILE --tracker FILE or as --bag DIR --tracker-topic "
                         "TOPIC")
    args.robot, robot_type, robot_said = _robot(args)
    with _judged_here():
        return _calibrate(args, robot_type, robot_said)


def _calibrate(args: argparse.Namespace, robot_type: str, robot_said: str) -> int:
    result = calibrate_logs(args.joints, args.tracker, bag=args.bag, joints_topic=args.joints_topic,
                            tracker_topic=args.tracker_topic, robot=args.robot, columns=args.map,
                            commands=args.commands, min_extent_m=args.min_extent_mm / 1e3,
                            robot_max_speed=args.still_rad_s)
    cal = result.calibration
    cal = replace(cal, meta={**cal.meta, "robot_type": robot_type})
    verdict = residual_verdict(cal, args.robot)
    windows = cal.meta.get("windows_robot_s", [])
    if args.json != "-":
        console.print(f"robot: {robot_said}", highlight=False)
        print_reports(result.reports)
        table = Table(title=f"{len(cal.residuals_m)} static poses")
        for col in ("pose", "held (joint-log time) / s", "residual / mm"):
            table.add_column(col, justify="right")
        for i, res in enumerate(result.residuals_mm):
            w = windows[i] if i < len(windows) else (float("nan"), float("nan"))
            table.add_row(str(i + 1), f"{w[0]:.2f} … {w[1]:.2f}", f"{res:.3f}")
        console.print(table)
        spread = ", ".join(f"{v * 1e3:.0f}" for v in cal.spread_m)
        console.print(f"pose spread (rms extents) {spread} mm; {verdict.line()}", highlight=False)
        if cal.poorly_spread:
            console.print(f"[bold red]warning:[/] the poses are poorly spread (thinnest extent below "
                          f"{args.min_extent_mm:g} mm): the frame will extrapolate badly away from them — "
                          "spread 10–15 poses over the workspace in 3-D")
        c = result.clock
        console.print(f"clock: offset {cal.clock_offset_s * 1e3:.3f} ms ± {c.offset_std_s * 1e3:.3f} ms "
                      f"(window pairing gave {result.coarse_offset_s * 1e3:.1f} ms), drift "
                      f"{cal.clock_drift * 1e6:.2f} ppm{'' if c.drift_fitted else ' (not fitted: run too short)'}")
    if verdict.refused:
        raise ValueError(verdict.error(robot_said))
    cal.to_toml(args.out, overwrite=args.force)
    if args.json != "-":
        console.print(f"wrote {args.out}")
    write_json(args.json, {"calibration": args.out, "R": cal.R.tolist(), "p_m": cal.p.tolist(),
                           "residuals_mm": result.residuals_mm.tolist(), "rms_residual_mm": cal.rms_residual_m * 1e3,
                           "spread_m": cal.spread_m.tolist(), "poorly_spread": cal.poorly_spread,
                           "clock_offset_s": cal.clock_offset_s, "clock_drift": cal.clock_drift,
                           "clock": c.to_dict() if (c := result.clock) else None,
                           "coarse_offset_s": result.coarse_offset_s, "robot": args.robot, "robot_type": robot_type,
                           "residual_limit_mm": verdict.limit_m * 1e3, "residual_is_sag": verdict.sag})
    return 0
