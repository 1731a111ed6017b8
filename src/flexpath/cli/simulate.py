"""Run a path on the digital twin (or, with --engine mujoco, the independent MuJoCo cell) with the
standard controller and print its path errors (Table 1 style: rms/max of the 2-DOF error normal to the
motion, mm)."""

from __future__ import annotations

import argparse
from pathlib import Path

from rich.table import Table

from flexpath.cell.logs import read_commands, sidecar_path, write_tracker_log, write_twin_bag, write_twin_trace
from flexpath.cell.logs.commands import resolve_robot
from flexpath.cli._common import (
    add_json_arg,
    add_payload_arg,
    add_robot_path_args,
    console,
    progress_bar,
    with_payload_spec,
    write_json,
)
from flexpath.evaluate.iso9283 import iso9283_path
from flexpath.evaluate.metrics import path_metrics
from flexpath.io import refuse_existing
from flexpath.paths import load_path
from flexpath.records import save_h5
from flexpath.studies.compare import PLANTS
from flexpath.twin.files import write_twin_logs
from flexpath.twin.mujoco_plant import simulate_mujoco
from flexpath.twin.plant import simulate_path

#: What ``--engine`` runs a path with (the plants: :data:`flexpath.studies.compare.PLANTS`): the digital twin, or
#: the independent MuJoCo cell (extra ``[mujoco]``).
SIMULATE: dict[str, object] = {"twin": simulate_path, "mujoco": simulate_mujoco}


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_robot_path_args(p, path_required=False)  # --path: required unless --commands
    p.set_defaults(robot=None)  # with --commands the robot comes from their sidecar (a variant of it may be given)
    p.add_argument("--engine", choices=sorted(PLANTS), default="twin",
                   help="simulator: the digital twin (default) or an independent elastic-joint cell in MuJoCo "
                        "with its own gears and servo (needs pip install -e '.[mujoco]')")
    p.add_argument("--external", action="store_true", help="also measure with the simulated tracker")
    add_payload_arg(p)
    p.add_argument("--out", metavar="RUN.h5", help="write the run record (HDF5)")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out file")
    # the twin playing a real cell through files (flexpath export / import)
    p.add_argument("--commands", metavar="COMMANDS.csv",
                   help="run these commands (flexpath export) instead of the standard controller; needs --out-joints")
    p.add_argument("--out-joints", metavar="JOINTS.csv",
                   help="write the controller's joint log (t_ms,A1..A6 in degrees, at the command cycle)")
    p.add_argument("--out-tracker", metavar="TRACKER.csv",
                   help="write the tracker export (time_ms,X,Y,Z in mm, its own frame and clock, dropouts as "
                        "missing rows)")
    p.add_argument("--out-trace", metavar="DIR",
                   help="write the joint log as a KUKA.Trace export DIR/trace.dat + trace.r64 (DIAdem: actual and "
                        "commanded axis positions in °, implicit time base in ms)")
    p.add_argument("--trace-layout", choices=["block", "channel"], default="block",
                   help="DIAdem storage of --out-trace: samples interleaved (block, default) or channel by channel")
    p.add_argument("--out-bag", metavar="DIR",
                   help="write the run as a ROS 2 bag DIR (sensor_msgs/JointState on /joint_states, header stamps "
                        "at the command cycle)")
    p.add_argument("--bag-tracker-topic", metavar="TOPIC",
                   help="with --out-bag: also measure with the tracker and publish its samples as "
                        "geometry_msgs/PointStamped on TOPIC (e.g. /tracker/point)")
    p.add_argument("--bag-storage", choices=["mcap", "sqlite3"], default="mcap",
                   help="storage of --out-bag (default mcap)")
    p.add_argument("--repeats", type=int, default=1, metavar="N",
                   help="run the same commands N times and add ISO 9283 path accuracy AT_p and "
                        "repeatability RT_p over the repeats (default 1)")
    add_json_arg(p)


#: What each path difference compares, in the words every command prints (normal to the desired motion).
DIFFERENCES: dict[str, str] = {
    "desired_motor": "desired path − TCP of the encoders",
    "motor_arm": "TCP of the encoders − the twin's true arm",
    "desired_arm": "desired path − the twin's true arm",
    "desired_external": "desired path − the tracker's TCP",
    "motor_external": "TCP of the encoders − the tracker's TCP",
}


def print_metrics(title: str, metrics: dict, *, true_arm: bool = True) -> None:
    """The path differences (2 DOF normal to the desired motion, over the motion) as a named table.

    ``true_arm=False`` (an imported run: the arm is known only through the
    tracker) leaves out the ``…−arm`` rows, which would repeat the ``…−external`` ones.
    """
    table = Table(title=f"{title}: path differences normal to the motion")
    table.add_column("path difference")
    table.add_column("of")
    table.add_column("rms / mm", justify="right")
    table.add_column("max / mm", justify="right")
    for key, val in metrics.items():
        if isinstance(val, dict) and "rms_mm" in val and (true_arm or not key.endswith("_arm")):
            table.add_row(key.replace("_", "−"), DIFFERENCES.get(key, ""), f"{val['rms_mm']:.3f}",
                          f"{val['max_mm']:.3f}")
    console.print(table)


def run(args: argparse.Namespace) -> int:
    if args.commands or args.out_joints or args.out_tracker or args.out_trace or args.out_bag:
        return _run_logs(args)
    if not args.path:
        raise ValueError("--path is required (or run exported commands with --commands … --out-joints …)")
    args.robot = with_payload_spec(args.robot or "kr6", args.payload)
    if args.repeats < 1:
        raise ValueError("--repeats must be ≥ 1")
    with progress_bar(f"simulating {args.path}") as update:
        rec = SIMULATE[args.engine](args.robot, args.path, cycle_s=args.cycle_ms / 1e3, seed=args.seed,
                                      external=args.external, progress=update)
    metrics = path_metrics(rec).to_dict()
    if args.repeats > 1:
        metrics["iso9283"] = _iso9283(args, rec)
    if args.out:
        save_h5(rec, args.out, overwrite=args.force)
    if args.json != "-":
        engine = "" if args.engine == "twin" else f" ({args.engine})"
        print_metrics(f"{rec.meta['path']} on {rec.meta['robot']}{engine}, standard controller", metrics)
    write_json(args.json, metrics)
    return 0


def _iso9283(args: argparse.Namespace, first) -> dict:
    """AT_p / RT_p (ISO 9283) of the true arm path over ``args.repeats`` runs of one command set."""
    plant = PLANTS[args.engine](args.robot, cycle_s=args.cycle_ms / 1e3, seed=args.seed + 1)
    path = load_path(args.path, plant.nominal_model, cycle_s=args.cycle_ms / 1e3)
    runs = [first.x_arm] + [plant.run(path).x_arm for _ in range(args.repeats - 1)]
    res = iso9283_path(path.x, runs, cycle_s=path.cycle_s, interpolation="cubic")
    if args.json != "-":
        console.print(f"ISO 9283 over {args.repeats} runs: AT_p = {res.at_p_mm:.3f} mm, "
                      f"RT_p = {res.rt_p_mm:.3f} mm")
    return {"at_p_mm": float(res.at_p_mm), "rt_p_mm": float(res.rt_p_mm), "runs": args.repeats}


# --- the twin as a real cell: command file in, joint log and tracker export out ------------------


def _run_logs(args: argparse.Namespace) -> int:
    outputs = (args.out_joints, args.out_trace, args.out_bag)
    if not any(outputs) or args.out or args.external:
        raise ValueError("with --commands give --out-joints, --out-trace or --out-bag (and not --out/--external): the "
                         "twin writes a joint log and a tracker export, as a real cell would")
    if args.out_tracker and not (args.out_joints or args.out_trace):
        raise ValueError("--out-tracker goes with --out-joints or --out-trace; a bag takes the tracker with "
                         "--bag-tracker-topic")
    if args.bag_tracker_topic and not args.out_bag:
        raise ValueError("--bag-tracker-topic needs --out-bag")
    if bool(args.commands) == bool(args.path):
        raise ValueError("give either --commands (exported commands) or --path (standard controller)")
    trace_files = []
    if args.out_trace:
        trace_files = [Path(args.out_trace) / "trace.dat", Path(args.out_trace) / "trace.r64"]
    for target in (args.out_joints, args.out_tracker, args.out_bag, *trace_files):
        if target:
            refuse_existing(target, overwrite=args.force)
    cycle_s = args.cycle_ms / 1e3
    if args.commands:
        commands = read_commands(args.commands)
        cycle_s = commands.cycle_s
        # the cell is the robot the sidecar names (--robot: that robot or another unit of its type)
        found = resolve_robot(commands.meta.get("robot"), commands.meta.get("robot_type"), given=args.robot,
                              where=sidecar_path(args.commands).name)
        if found is None:
            raise ValueError("the twin needs the robot of the cell: pass --robot (these commands name none)")
        args.robot = args.robot or found[0]
    args.robot = with_payload_spec(args.robot or "kr6", args.payload)
    plant = PLANTS[args.engine](args.robot, cycle_s=cycle_s, seed=args.seed)
    if args.commands:
        q_command = commands.q_command
    else:
        q_command = load_path(args.path, plant.nominal_model, cycle_s=cycle_s).q
    measure = bool(args.out_tracker or args.bag_tracker_topic)
    logs = plant.logs(q_command, tracker=measure)
    written = []
    if args.out_joints:
        write_twin_logs(logs, args.out_joints, args.out_tracker, overwrite=args.force)
        written += [args.out_joints] + ([args.out_tracker] if args.out_tracker else [])
    if args.out_trace:
        hp, dp = write_twin_trace(args.out_trace, logs.t, logs.q_motor, q_command,
                                  layout=args.trace_layout.upper(), overwrite=args.force)
        written += [str(hp), str(dp)]
        if args.out_tracker and not args.out_joints:
            write_tracker_log(args.out_tracker, logs.tracker, overwrite=args.force)
            written.append(args.out_tracker)
    if args.out_bag:
        write_twin_bag(args.out_bag, logs, tracker_topic=args.bag_tracker_topic, storage=args.bag_storage,
                       seed=args.seed, overwrite=args.force)
        written.append(args.out_bag)
    if args.json != "-":
        console.print(f"wrote {', '.join(map(str, written))} ({logs.t.size} cycles of {cycle_s * 1e3:g} ms)"
                      + (f"; tracker: {int(logs.tracker.valid.sum())} samples at "
                         f"{logs.tracker_params.sample_rate_hz:g} Hz, {int((~logs.tracker.valid).sum())} lost"
                         if measure else ""))
    write_json(args.json, {"joints": args.out_joints, "tracker": args.out_tracker, "trace": trace_files[0].as_posix()
                           if trace_files else None, "bag": args.out_bag, "n": int(logs.t.size),
                           "cycle_s": cycle_s, "robot": plant.params.name, "seed": args.seed,
                           "tracker_truth": logs.truth()})
    return 0
