"""Robot files: ``flexpath robot init --urdf arm.urdf --out arm.toml`` writes one from a
URDF; ``flexpath robot show SPEC`` and ``flexpath robot check SPEC`` explain one
(modes per joint, integration step, limits, derived versus given)."""

from __future__ import annotations

import argparse
import math
import sys

from flexpath.cli._common import console
from flexpath.robot.derive import init_robot
from flexpath.robot.explain import explain
from flexpath.robot.params import load_robot


def _lock(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    try:
        if not sep or not name or not math.isfinite(float(value)):
            raise ValueError
        return name.strip(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--lock {text!r}: expected JOINT=VALUE with a finite VALUE (rad or m)") from None


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    init = sub.add_parser("init", help="write a complete, commented robot file from a URDF")
    init.add_argument("--urdf", required=True, help="the arm's URDF (meshes and package:// are ignored)")
    init.add_argument("--tcp", metavar="FRAME", help="URDF frame of the flange (default tool0, flange, ee_link, tool)")
    init.add_argument("--lock", metavar="JOINT=VALUE", type=_lock, action="append", default=[],
                      help="hold an extra joint (gripper, redundant axis) at VALUE (rad or m); repeatable")
    init.add_argument("--name", help="robot name (default: the output file's stem)")
    init.add_argument("--out", required=True, metavar="ROBOT.toml", help="robot file to write")
    init.add_argument("--force", action="store_true", help="overwrite an existing --out file")
    show = sub.add_parser("show", help="explain a robot and print its parameters as TOML")
    show.add_argument("spec", nargs="?", default="kr6", help="robot spec (default kr6)")
    check = sub.add_parser("check", help="explain a robot, compare with the derivation rules, plan its paths")
    check.add_argument("spec", nargs="?", default="kr6", help="robot spec (default kr6)")


def run(args: argparse.Namespace) -> int:
    if args.action == "init":
        out, robot = init_robot(args.urdf, args.out, tcp=args.tcp, lock=dict(args.lock), name=args.name,
                                overwrite=args.force)
        for note in robot.notes:
            console.print(f"note: {note}")
        console.print(f"wrote {out}: A1..A6 = {', '.join(robot.joints)}; check it with "
                      f"`flexpath robot check {out}`")
        return 0
    if args.action == "show":
        params = load_robot(args.spec)
        sys.stdout.write("\n".join("# " + line for line in explain(params, derived=False).to_text().splitlines()))
        sys.stdout.write(f"\n# robot {params.name} (source: {params.source})\n")
        sys.stdout.write(params.to_toml())
        return 0
    report = explain(args.spec, derived=True, paths=True)
    sys.stdout.write(report.to_text() + "\n")
    return 1 if report.problems else 0
