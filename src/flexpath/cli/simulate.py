"""Run a path on the digital twin with the standard controller and print its
path errors (Table 1 style: rms/max of the 2-DOF error normal to the motion, mm)."""

from __future__ import annotations

import argparse

from ._common import add_json_arg, add_robot_path_args, console, progress_bar, write_json


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_robot_path_args(p)
    p.add_argument("--external", action="store_true", help="also measure with the simulated tracker")
    p.add_argument("--out", metavar="RUN.h5", help="write the run record (HDF5)")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out file")
    add_json_arg(p)


def print_metrics(title: str, metrics: dict) -> None:
    from rich.table import Table

    table = Table(title=title)
    table.add_column("path difference")
    table.add_column("rms / mm", justify="right")
    table.add_column("max / mm", justify="right")
    for key, val in metrics.items():
        if isinstance(val, dict) and "rms_mm" in val:
            table.add_row(key.replace("_", "−"), f"{val['rms_mm']:.3f}", f"{val['max_mm']:.3f}")
    console.print(table)


def run(args: argparse.Namespace) -> int:
    from ..evaluate import path_metrics
    from ..records import save_h5
    from ..robot.twin import simulate_path

    with progress_bar(f"simulating {args.path}") as update:
        rec = simulate_path(args.robot, args.path, cycle_s=args.cycle_ms / 1e3, seed=args.seed,
                            external=args.external, progress=update)
    metrics = path_metrics(rec).to_dict()
    if args.out:
        save_h5(rec, args.out, overwrite=args.force)
    if args.json != "-":
        print_metrics(f"{rec.meta['path']} on {rec.meta['robot']}, standard controller", metrics)
    write_json(args.json, metrics)
    return 0
