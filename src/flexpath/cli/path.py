"""Show a planned path (duration, speeds, joint ranges) or write it as CSV:
``flexpath path show reference --csv reference.csv``."""

from __future__ import annotations

import argparse

import numpy as np

from flexpath.cli._common import PATH_SPEC_HELP, console
from flexpath.conventions import RAD_TO_DEG
from flexpath.paths import load_path, write_joint_path_csv, write_path_csv
from flexpath.robot.model import RobotModel
from flexpath.robot.params import load_robot


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    show = sub.add_parser("show", help="plan a path and summarise it")
    show.add_argument("spec", help=PATH_SPEC_HELP)
    show.add_argument("--robot", default="kr6", help="robot spec whose nominal kinematics plan the path")
    show.add_argument("--cycle-ms", type=float, default=12.0, choices=[4.0, 12.0])
    show.add_argument("--csv", metavar="FILE", help="write the planned TCP path and joint angles as CSV")
    show.add_argument("--joints-csv", metavar="FILE",
                      help="write the path's joints as a joint path CSV (t,A1..A6 in s and degrees)")
    show.add_argument("--force", action="store_true", help="overwrite an existing --csv / --joints-csv file")


def run(args: argparse.Namespace) -> int:
    model = RobotModel.from_params(load_robot(args.robot).nominal())
    path = load_path(args.spec, model, cycle_s=args.cycle_ms / 1e3)
    v = np.linalg.norm(np.gradient(path.x, path.cycle_s, axis=0), axis=1)
    console.print(f"path [bold]{path.name}[/]: {path.n} cycles of {path.cycle_s * 1e3:g} ms "
                  f"= {path.n * path.cycle_s:.2f} s, length {np.sum(np.linalg.norm(np.diff(path.x, axis=0), axis=1)):.3f} m, "
                  f"max TCP speed {v.max():.3f} m/s")
    place = path.meta.get("placement")
    if place:
        console.print(f"placed for {model.params.name} by p' = c' + s·(p − c_KR6): scale s = {place['scale']:.3f} "
                      f"(reach {place['reach_m']:.3f} m), c' = ({', '.join(f'{v:.3f}' for v in place['shoulder_m'])}) m")
        if "offset_m" in place:
            d_r, d_z = place["offset_reach"]
            console.print(f"  shrunk about the program's centre and moved by d = "
                          f"({', '.join(f'{v:.3f}' for v in place['offset_m'])}) m "
                          f"({d_r:+.1f} R radially, {d_z:+.1f} R up) to fit")
    elif path.meta.get("builtin"):
        console.print("the KR6's program as written")
    x0, x1 = path.x.min(0), path.x.max(0)
    console.print(f"  TCP box: x {x0[0]:.3f} … {x1[0]:.3f}, y {x0[1]:.3f} … {x1[1]:.3f}, z {x0[2]:.3f} … {x1[2]:.3f} m")
    lo, hi = path.q.min(0) * RAD_TO_DEG, path.q.max(0) * RAD_TO_DEG
    for j in range(6):
        console.print(f"  A{j + 1}: {lo[j]:8.2f}° … {hi[j]:8.2f}°")
    if args.csv:
        write_path_csv(path, args.csv, overwrite=args.force)
        console.print(f"wrote {args.csv}")
    if args.joints_csv:
        write_joint_path_csv(path, args.joints_csv, overwrite=args.force)
        console.print(f"wrote {args.joints_csv}")
    return 0
