"""Import a real run from files into a record:
``flexpath import --commands commands.csv --joints joints.csv --tracker tracker.csv
--calibration tracker.toml --out run.h5``; the joint log may be a KUKA.Trace export
(``--joints trace.dat``) and the run a ROS 2 bag (``--bag run_bag/ --joints-topic
/joint_states [--tracker-topic /tracker/point]``).

The joint log (time + six joints, degrees or radians, any rate) is checked and
resampled onto the command cycle; the tracker export (time + X/Y/Z in its own
frame and clock, m or mm) is mapped with the calibration and synchronised from
the run's motion.  Gaps, duplicated stamps, NaNs, out-of-order rows and
dropouts are reported with their rows; unusable files are refused with what to
fix.  Column names, units, separators: ``--map columns.toml`` (see
``flexpath.cell.logs.mapping``)."""

from __future__ import annotations

import argparse
from pathlib import Path

from rich.markup import escape

from flexpath.cell.logs import import_run
from flexpath.cli._common import add_json_arg, console, write_json
from flexpath.cli.simulate import print_metrics
from flexpath.evaluate.metrics import path_metrics
from flexpath.io import refuse_existing
from flexpath.records import save_h5


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--commands", required=True, metavar="COMMANDS.csv",
                   help="the commands the robot ran (flexpath export; its .meta.json next to it)")
    p.add_argument("--joints", metavar="JOINTS.csv|TRACE.dat",
                   help="the robot controller's joint log: CSV, or a KUKA.Trace export's .dat header (its .r64 … "
                        "files next to it)")
    p.add_argument("--tracker", metavar="TRACKER.csv", help="the tracker export of the same run")
    p.add_argument("--bag", metavar="BAG_DIR", help="a ROS 2 bag of the run (MCAP or sqlite3) instead of --joints")
    p.add_argument("--joints-topic", default="/joint_states", metavar="TOPIC",
                   help="the bag's sensor_msgs/msg/JointState topic (default /joint_states)")
    p.add_argument("--tracker-topic", metavar="TOPIC",
                   help="the bag's tracker topic (geometry_msgs PointStamped or PoseStamped), in the tracker's frame "
                        "and clock; needs --calibration")
    p.add_argument("--calibration", metavar="TRACKER.toml", help="tracker calibration (flexpath calibrate)")
    p.add_argument("--map", metavar="COLUMNS.toml", help="column mapping: names, units, separators, time unit")
    p.add_argument("--path", help="path spec (overrides the sidecar; needed without one)")
    p.add_argument("--robot", help="robot type (default the one the sidecar names; given, it must be of that type)")
    p.add_argument("--clock", choices=["estimate", "calibration"], default="estimate",
                   help="tracker clock: estimate offset/drift from this run's motion (default) or take the "
                        "calibration's")
    p.add_argument("--clock-search-s", type=float, default=0.5,
                   help="half-width of the clock-offset search, s (default 0.5)")
    p.add_argument("--max-missing-cycles", type=int, default=2,
                   help="longest run of missing joint-log cycles that is bridged (default 2)")
    p.add_argument("--out", required=True, metavar="RUN.h5", help="record to write (HDF5)")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out file")
    add_json_arg(p)


def print_reports(reports) -> None:
    """Findings of the log readers: damage in yellow, inferences dimmed."""

    for rep in reports:
        for issue in rep.issues:
            style = "dim" if issue.is_note else "yellow"
            console.print(f"[{style}]{escape(Path(rep.file).name + ': ' + issue.message)}[/]", highlight=False)


def run(args: argparse.Namespace) -> int:
    refuse_existing(args.out, overwrite=args.force)
    if bool(args.joints) == bool(args.bag):
        raise ValueError("give the joint log as --joints FILE (CSV or KUKA.Trace .dat) or as --bag DIR, one of them")
    result = import_run(args.commands, args.joints, tracker=args.tracker, calibration=args.calibration,
                        bag=args.bag, joints_topic=args.joints_topic, tracker_topic=args.tracker_topic,
                        columns=args.map, path=args.path, robot=args.robot, clock=args.clock,
                        clock_search_s=args.clock_search_s, max_missing_cycles=args.max_missing_cycles)
    rec = result.record
    save_h5(rec, args.out, overwrite=args.force)
    metrics = path_metrics(rec).to_dict()
    if args.json != "-":
        print_reports(result.reports)
        j = rec.meta["joints_log"]
        noun = j.get("sample_noun", "row")
        console.print(f"joints: {j['n_used']} of {j['n_rows']} {noun}s at {j['rate_hz']:.4g} Hz ({j['unit']}, "
                      f"{j['time_unit']}), {j['resample']} onto {rec.n} cycles, follows the commands with "
                      f"{j['follow']['lag_cycles']} cycles lag")
        if rec.x_external is not None:
            t = rec.meta["tracker_log"]
            c = rec.meta["clock"]
            console.print(f"tracker: {t['n_valid']} valid samples at {t['rate_hz']:.4g} Hz ({t['unit']}), "
                          f"clock offset {c['offset_s'] * 1e3:.3f} ms, drift {c['drift'] * 1e6:.1f} ppm; "
                          f"x_external missing in {100 * t['x_external_missing_fraction']:.1f} % of the cycles")
        print_metrics(f"{rec.meta['path']} imported", metrics, true_arm=False)
        console.print(f"wrote {args.out}")
    write_json(args.json, {"record": args.out, "meta": {k: rec.meta[k] for k in
                                                        ("path", "robot", "joints_log", "external")},
                           "clock": rec.meta.get("clock"), "metrics": metrics})
    return 0
