"""Run the paper's experiment on the digital twin.

For now: simulate the reference path with the standard controller and print
its path errors next to the paper's Table 1 standard row."""

from __future__ import annotations

import argparse

from ._common import console, progress_bar

PAPER_STANDARD = {"desired_motor": (0.766, 5.450), "motor_arm": (0.261, 1.509), "desired_arm": (0.626, 5.075)}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="flexpath-demo", help="output directory (default ./flexpath-demo)")
    p.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    p.add_argument("--quick", action="store_true", help="shortened run for smoke tests")


def run(args: argparse.Namespace) -> int:
    from rich.table import Table

    from ..evaluate import path_metrics
    from ..robot.twin import simulate_path

    with progress_bar("reference path, standard controller") as update:
        rec = simulate_path("kr6", "reference", seed=args.seed, progress=update)
    m = path_metrics(rec).to_dict()
    table = Table(title="reference path on kr6, standard controller (twin vs paper Table 1)")
    for col in ("path difference", "twin rms", "paper rms", "twin max", "paper max"):
        table.add_column(col, justify="right")
    for key, (p_rms, p_max) in PAPER_STANDARD.items():
        table.add_row(key.replace("_", "−"), f"{m[key]['rms_mm']:.3f}", f"{p_rms:.3f}",
                      f"{m[key]['max_mm']:.3f}", f"{p_max:.3f}")
    console.print(table)
    return 0
