"""Write the joint command trajectory of a controller for a path, for a real robot:
``flexpath export --controller ctrl.json --path reference --excitation --out commands.csv``.

``commands.csv`` holds ``t,q1..q6`` (s and rad, ``--deg`` for degrees), one row
per command cycle; ``commands.meta.json`` next to it holds what ``flexpath
import`` needs later (path, robot, cycle, controller and its hash, the
excitation and its seed, units)."""

from __future__ import annotations

import argparse
from pathlib import Path as FsPath

from flexpath.cell.logs import make_commands, write_commands
from flexpath.cli._common import PATH_SPEC_HELP, add_json_arg, console, write_json
from flexpath.conventions import RAD_TO_DEG
from flexpath.io import refuse_existing
from flexpath.paths.builtin import builtin_path
from flexpath.paths.joints import write_joint_path_csv
from flexpath.robot.model import RobotModel
from flexpath.robot.params import load_robot


def add_arguments(p: argparse.ArgumentParser) -> None:
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--controller", metavar="CTRL.json",
                       help="controller file (flexpath train) or path commands (flexpath refine)")
    which.add_argument("--standard", action="store_true", help="the standard controller (commands = desired)")
    p.add_argument("--path", required=True, help=PATH_SPEC_HELP)
    p.add_argument("--robot", default="kr6", help="robot type whose nominal kinematics plan the path (default kr6)")
    p.add_argument("--cycle-ms", type=float, default=12.0, choices=[4.0, 12.0], help="command cycle in ms (default 12)")
    p.add_argument("--excitation", action="store_true",
                   help="add the training excitation (for identification; 6–25 Hz, above the Δx low-pass, so the "
                        "run may also be measured with the tracker); it is recorded in the sidecar")
    p.add_argument("--seed", type=int, help="seed of the excitation (default: derived from controller and path)")
    p.add_argument("--correction-limit-deg", type=float, default=None,
                   help="refuse commands that correct any axis by more than this, deg, on every joint (default: "
                        "the robot's own per joint, 5° on the KR6; see flexpath robot check)")
    p.add_argument("--unit-calibration", metavar="TRACKER.toml",
                   help="the calibration of the robot that will run the commands (flexpath calibrate on it): the "
                        "controller's static compensation is refitted to that unit")
    p.add_argument("--hold-s", type=float, default=None, metavar="S",
                   help="with --path calibration: hold each pose this long, s (default 1; 2 helps a robot whose "
                        "joints settle or creep after a stop); the path planned so is written next to --out as "
                        "OUT.path.csv and the commands are made for it")
    p.add_argument("--deg", action="store_true", help="write the joint commands in degrees (default radians)")
    p.add_argument("--out", required=True, metavar="COMMANDS.csv", help="command file to write (+ .meta.json sidecar)")
    p.add_argument("--force", action="store_true", help="overwrite existing files")
    add_json_arg(p)


def run(args: argparse.Namespace) -> int:
    if args.seed is not None and not args.excitation:
        raise ValueError("--seed is the excitation's seed; add --excitation (or drop --seed)")
    path_spec = args.path if args.hold_s is None else _held_calibration(args)
    commands = make_commands(path_spec, robot=args.robot, controller=None if args.standard else args.controller,
                             excite=args.excitation, seed=args.seed, cycle_s=args.cycle_ms / 1e3,
                             correction_limit_deg=args.correction_limit_deg, unit_calibration=args.unit_calibration)
    csv_path, meta_path = write_commands(commands, args.out, deg=args.deg, overwrite=args.force)
    meta = commands.meta
    exc = meta["excitation"]
    if args.json != "-":
        console.print(f"wrote {csv_path} ({commands.n} cycles of {commands.cycle_s * 1e3:g} ms = "
                      f"{commands.n * commands.cycle_s:.2f} s, {'deg' if args.deg else 'rad'}) and {meta_path.name}")
        ctrl = "standard" if meta["controller"]["standard"] else (meta["controller"]["file"] or "given")
        console.print(f"  path {meta['path_name']!r}, robot {meta['robot']}, controller {ctrl}"
                      + (f", excitation seed {exc['seed']} ({max(exc['rms_rad']) * RAD_TO_DEG:.3f}° rms max)" if exc else ""))
    write_json(args.json, {"commands": str(csv_path), "sidecar": str(meta_path), "n": commands.n,
                           "cycle_s": commands.cycle_s, "path": meta["path"], "robot": meta["robot"],
                           "excitation": exc, "controller_sha256": meta["controller"]["sha256"]})
    return 0


def _held_calibration(args: argparse.Namespace) -> str:
    """The ``calibration`` path with holds of ``--hold-s``, planned for the robot and written as ``OUT.path.csv``."""
    if args.path != "calibration":
        raise ValueError(f"--hold-s is the hold time of the poses of --path calibration, not of {args.path!r}; "
                         "drop it or use --path calibration")
    out = FsPath(args.out)
    file = out.with_name(f"{out.stem}.path.csv")
    refuse_existing(file, overwrite=args.force)
    model = RobotModel.from_params(load_robot(args.robot).nominal())
    planned = builtin_path("calibration", model, cycle_s=args.cycle_ms / 1e3, hold_s=args.hold_s)
    write_joint_path_csv(planned, file, unit="rad", overwrite=args.force)
    return str(file)
