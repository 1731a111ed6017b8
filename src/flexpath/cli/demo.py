"""Run the paper's experiment on the digital twin and write a report:
``flexpath demo [--out DIR] [--seed S] [--robot R] [--quick] [--repeats N] [--force]``.

Trains the universal and the explicitly learned controllers, evaluates the
eight cases of Table 1 (Lange & Hirzinger, ICRA 1999) on fresh twins, prints
the table next to the paper's, and writes results.json, the controllers, the
figures (analogs of Figures 3, 7–9) and a self-contained report.html into DIR."""

from __future__ import annotations

import argparse

from rich import box
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from flexpath.cli._common import console
from flexpath.report.html import percent, percent_range
from flexpath.report.table1 import CASES, HEADLINES, QUANTITIES
from flexpath.studies.demo import VARIANT_SEED, check_out_dir, run_demo


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="flexpath-demo", metavar="DIR",
                   help="output directory (default ./flexpath-demo); refused if it is not empty, unless --force")
    p.add_argument("--seed", type=int, default=0, help="base seed of all twins (default 0)")
    p.add_argument("--robot", default="kr6",
                   help="robot spec of the twin (default kr6; a file from `flexpath robot init` works too)")
    p.add_argument("--quick", action="store_true",
                   help="shortened training for smoke tests (still all 8 rows and every file)")
    p.add_argument("--repeats", type=int, default=None, metavar="N",
                   help="repeat training and evaluation with N more seeds for the spread of the results "
                        "(default 3; 0 with --quick)")
    p.add_argument("--force", action="store_true",
                   help="write into a non-empty DIR: replace the demo's files there, keep all others")


#: Short row names for the terminal table.
_SHORT = {
    "reference-standard": "standard",
    "reference-universal": "universal",
    "reference-explicit": "explicitly learned",
    "circles-standard": "standard",
    "circles-learned-on-reference": "learned on reference",
    "circles-learned-for-circles": "learned for circles",
    "other-robot-standard": "standard",
    "other-robot-learned-on-first-robot": "learned on robot 1",
}


def _table(result):
    """Table 1, twin row above the paper's (dim): fits an 80-column terminal."""

    table = Table(title="Table 1 on the twin (paper in grey), mm", title_justify="left", box=box.SIMPLE_HEAD,
                  pad_edge=False)
    table.add_column("case", no_wrap=True, width=23)
    for q in ("d−m", "m−a", "d−a"):
        table.add_column(f"{q}\nrms", justify="right", no_wrap=True, min_width=5)
        table.add_column("\nmax", justify="right", no_wrap=True, min_width=5)
    table.add_column("Δ d−a\nrms", justify="right", no_wrap=True, min_width=5)
    group = None
    for c in CASES:
        tw, pa = result.row(c.case), result.row(c.case, paper=True)
        if c.group != group:
            group = c.group
            where = {"reference path": "", "other path": f" ({tw.path})",
                     "other robot": f" (variant {VARIANT_SEED})"}[group]
            table.add_row(f"[bold]{group}[/bold]{where}", *[""] * 7)
        red_t = red_p = ""
        if c.baseline:
            r = result.reduction(c.case)
            style = "green" if r > 0 else "red"
            red_t = f"[{style}]{percent(r)}[/{style}]"
            red_p = percent(result.reduction(c.case, paper=True))
        star = "★" if c.case in HEADLINES else " "
        table.add_row(f"{star} {_SHORT[c.case]}",
                      *[f"{getattr(tw.stats(q), s):.3f}" for q in QUANTITIES for s in ("rms_mm", "max_mm")], red_t)
        table.add_row("[dim]    paper[/dim]",
                      *[f"[dim]{getattr(pa.stats(q), s):.3f}[/dim]" for q in QUANTITIES for s in ("rms_mm", "max_mm")],
                      f"[dim]{red_p}[/dim]")
    return table


def run(args: argparse.Namespace) -> int:

    check_out_dir(args.out, force=args.force)  # refuse before minutes of work
    columns = (TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
               TimeElapsedColumn())
    with Progress(*columns, console=console, transient=True, disable=not console.is_terminal) as prog:
        overall = prog.add_task("flexpath demo", total=None)
        current = prog.add_task("", total=1)

        def progress(ev) -> None:
            prog.update(overall, completed=ev.step - 1 + (ev.done / ev.total if ev.total else 0.0),
                        total=ev.n_steps, description=f"step {ev.step}/{ev.n_steps}")
            prog.update(current, completed=ev.done, total=ev.total or 1, description=ev.description)

        result = run_demo(args.out, seed=args.seed, quick=args.quick, force=args.force, repeats=args.repeats,
                          robot=args.robot, progress=progress)
    console.print(_table(result))
    secs = result.settings["seconds"]["total"]
    console.print("d = desired, m = motor (encoders), a = arm (true TCP); Δ d−a = change of d−a rms against the "
                  "block's standard row; ★ = the reductions the paper's text quotes (−68 %, −69 %, −48 %).")
    spread = result.observations.get("spread")
    if spread:
        parts = [f"{_SHORT[c]} {percent_range(spread[c]['desired_arm_reduction']['min'], spread[c]['desired_arm_reduction']['max'])}"
                 for c in HEADLINES]
        console.print(f"Δ d−a rms over {len(result.observations['seeds_run'])} seeds (training and evaluation "
                      f"repeated): {', '.join(parts)}.")
    console.print(f"Other robot: {result.settings['other_robot']}; "
                  f"evaluation twin seed {result.settings['seeds']['evaluation']}"
                  f"{'; QUICK run (shortened training)' if args.quick else ''}.")
    console.print(f"wrote {len(result.files)} files to {result.out_dir}/ in {secs:.0f} s — open "
                  f"{result.out_dir / 'report.html'}")
    return 0
