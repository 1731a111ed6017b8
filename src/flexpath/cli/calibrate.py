"""Calibrate the tracker to the robot from a run of static poses:
``flexpath calibrate --tracker static.csv --joints static_joints.csv --out tracker.toml``.

Finds the poses held still in the joint log and in the tracker export, pairs
them, registers the tracker frame to the robot base (residual per pose
printed; a warning when the poses are poorly spread), then estimates the
tracker clock's offset and drift from the motion between the poses.  Run the
built-in ``calibration`` path for it (``flexpath export --standard --path
calibration``).  ``flexpath import --calibration tracker.toml`` applies it."""

from __future__ import annotations

import argparse

from rich.table import Table

from flexpath.cell.logs import calibrate_logs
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
    p.add_argument("--robot", default="kr6", help="robot type (nominal kinematics of the poses; default kr6)")
    p.add_argument("--commands", metavar="COMMANDS.csv", help="the run's commands (tells deg from rad if needed)")
    p.add_argument("--map", metavar="COLUMNS.toml", help="column mapping: names, units, separators, time unit")
    p.add_argument("--min-extent-mm", type=float, default=50.0,
                   help="warn when the poses' thinnest rms extent is below this (default 50 mm)")
    p.add_argument("--out", required=True, metavar="TRACKER.toml", help="calibration file to write")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out file")
    add_json_arg(p)


def run(args: argparse.Namespace) -> int:
    refuse_existing(args.out, overwrite=args.force)
    if bool(args.joints) == bool(args.bag):
        raise ValueError("give the calibration run as --joints FILE --tracker FILE or as --bag DIR --tracker-topic "
                         "TOPIC")
    result = calibrate_logs(args.joints, args.tracker, bag=args.bag, joints_topic=args.joints_topic,
                            tracker_topic=args.tracker_topic, robot=args.robot, columns=args.map,
                            commands=args.commands, min_extent_m=args.min_extent_mm / 1e3)
    cal = result.calibration
    cal.to_toml(args.out, overwrite=args.force)
    windows = cal.meta.get("windows_robot_s", [])
    if args.json != "-":
        print_reports(result.reports)
        table = Table(title=f"{len(cal.residuals_m)} static poses")
        for col in ("pose", "held (joint-log time) / s", "residual / mm"):
            table.add_column(col, justify="right")
        for i, res in enumerate(result.residuals_mm):
            w = windows[i] if i < len(windows) else (float("nan"), float("nan"))
            table.add_row(str(i + 1), f"{w[0]:.2f} … {w[1]:.2f}", f"{res:.3f}")
        console.print(table)
        spread = ", ".join(f"{v * 1e3:.0f}" for v in cal.spread_m)
        console.print(f"residual rms {cal.rms_residual_m * 1e3:.3f} mm; pose spread (rms extents) {spread} mm")
        if cal.poorly_spread:
            console.print(f"[bold red]warning:[/] the poses are poorly spread (thinnest extent below "
                          f"{args.min_extent_mm:g} mm): the frame will extrapolate badly away from them — "
                          "spread 10–15 poses over the workspace in 3-D")
        c = result.clock
        console.print(f"clock: offset {cal.clock_offset_s * 1e3:.3f} ms ± {c.offset_std_s * 1e3:.3f} ms "
                      f"(window pairing gave {result.coarse_offset_s * 1e3:.1f} ms), drift "
                      f"{cal.clock_drift * 1e6:.2f} ppm{'' if c.drift_fitted else ' (not fitted: run too short)'}")
        console.print(f"wrote {args.out}")
    write_json(args.json, {"calibration": args.out, "R": cal.R.tolist(), "p_m": cal.p.tolist(),
                           "residuals_mm": result.residuals_mm.tolist(), "rms_residual_mm": cal.rms_residual_m * 1e3,
                           "spread_m": cal.spread_m.tolist(), "poorly_spread": cal.poorly_spread,
                           "clock_offset_s": cal.clock_offset_s, "clock_drift": cal.clock_drift,
                           "clock": c.to_dict() if (c := result.clock) else None,
                           "coarse_offset_s": result.coarse_offset_s})
    return 0
