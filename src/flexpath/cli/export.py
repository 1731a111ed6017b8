"""Write the joint command trajectory of a controller for a path, for a real robot:
``flexpath export --controller ctrl.json --path reference --excitation --out commands.csv``.

``commands.csv`` holds ``t,q1..q6`` (s and rad, ``--deg`` for degrees), one row
per command cycle; ``commands.meta.json`` next to it holds what ``flexpath
import`` needs later (path, robot, cycle, controller and its hash, the
excitation and its seed, units)."""

from __future__ import annotations

import argparse

from flexpath.cell.logs import make_commands, write_commands
from flexpath.cli._common import PATH_SPEC_HELP, add_json_arg, console, write_json
from flexpath.conventions import RAD_TO_DEG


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
    p.add_argument("--deg", action="store_true", help="write the joint commands in degrees (default radians)")
    p.add_argument("--out", required=True, metavar="COMMANDS.csv", help="command file to write (+ .meta.json sidecar)")
    p.add_argument("--force", action="store_true", help="overwrite existing files")
    add_json_arg(p)


def run(args: argparse.Namespace) -> int:
    if args.seed is not None and not args.excitation:
        raise ValueError("--seed is the excitation's seed; add --excitation (or drop --seed)")
    commands = make_commands(args.path, robot=args.robot, controller=None if args.standard else args.controller,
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
