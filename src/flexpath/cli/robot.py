"""Show a robot's full parameter set (TOML): ``flexpath robot show kr6:variant=7``."""

from __future__ import annotations

import argparse
import sys


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    show = sub.add_parser("show", help="print the robot's parameters as TOML")
    show.add_argument("spec", nargs="?", default="kr6", help="robot spec (default kr6)")


def run(args: argparse.Namespace) -> int:
    from ..robot.params import load_robot

    params = load_robot(args.spec)
    sys.stdout.write(f"# robot {params.name} (source: {params.source})\n")
    sys.stdout.write(params.to_toml())
    return 0
