"""Fleet study: how a controller trained on one robot does on a hundred others:
``flexpath fleet --controller ctrl.json --robots 100 --paths reference,circles --out study/``.

Evaluates the controller against the standard one on every robot
``kr6:variant=S`` × path (with --train-per-robot also trains one per robot)
on Dask worker processes — a local cluster sized to the machine, or the
cluster at --scheduler.  Each finished task is written at once to
DIR/tasks/; rerun the same command to resume an interrupted study.  Writes
DIR/fleet.parquet and .csv (one row per robot × path), DIR/summary.json and
two PNG figures, and prints the summary.  Needs the extra: pip install
'flexpath[fleet]'."""

from __future__ import annotations

import argparse

from rich.table import Table

from flexpath.cli._common import add_json_arg, console, progress_bar, write_json
from flexpath.studies import fleet


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--controller", required=True, metavar="CTRL.json", help="controller file (flexpath train)")
    p.add_argument("--robots", type=int, default=100, help="robots of the fleet (default 100)")
    p.add_argument("--variant-seed-start", type=int, default=0, metavar="S",
                   help="first variant seed: robots kr6:variant=S … S+robots−1 (default 0)")
    p.add_argument("--paths", default="reference", metavar="P1,P2,…",
                   help="comma-separated path specs: reference, circles, the test paths (vertical_circle, "
                        "inclined_circle, vertical_loop, corners, iso9283), TOML/CSV path files, joint CSVs "
                        "(t,A1..A6), run records (default reference)")
    p.add_argument("--robot", default="kr6", help="base robot whose variants form the fleet (default kr6)")
    p.add_argument("--train-per-robot", action="store_true",
                   help="also train a controller on each robot × path and evaluate it (≈10× slower)")
    p.add_argument("--unit-calibration", action="store_true",
                   help="each unit runs the controller with the static compensation of its own calibration run "
                        "(the twin unit's tracker measures the static poses first), as after a per-unit "
                        "calibration at commissioning")
    p.add_argument("--train-mode", choices=["external", "internal"], default=None,
                   help="training mode with --train-per-robot (default: the controller's own)")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT", default=None,
                   help="run on this Dask cluster as it is (default: a local cluster; 'serial': in this process)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="worker processes of the local cluster (default: one per core)")
    p.add_argument("--dashboard", action="store_true", help="serve the local cluster's dashboard on :8787")
    p.add_argument("--out", required=True, metavar="DIR", help="study directory (resumes if it holds the study)")
    p.add_argument("--force", action="store_true",
                   help="start over if DIR holds a study with other settings (discards its results)")
    p.add_argument("--seed", type=int, default=0, help="study seed of the twins' run-to-run scatter (default 0)")
    p.add_argument("--correction-limit-deg", type=float, default=None,
                   help="refuse commands that correct any axis by more than this, deg, on every joint (default: "
                        "the robot's own per joint, 5° on the KR6; see flexpath robot check)")
    add_json_arg(p)


#: Failed tasks listed at the end (all of them are in DIR/failures.json).
_MAX_FAILURE_LINES = 20


def _pct(v) -> str:
    return "—" if v is None else f"{100 * v:.0f} %"


def _print_summary(summary: dict, *, trained: bool) -> None:
    blocks = [("fleet controller", summary)]
    if trained and "trained" in summary:
        blocks.append(("trained per robot", summary["trained"]))
    for title, block in blocks:
        table = Table(title=f"desired−arm rms reduction, {title} (percentiles over robots; worst: variant "
                            "seed; median rms)")
        for col in ("path", "robots", "median", "5th", "95th", "≥50%", "worst", "std mm", "ctl mm"):
            table.add_column(col, justify="right")
        for path, s in block["paths"].items():
            worst = s.get("worst")
            ctl = s.get("controller_desired_arm_rms_mm_median", s.get("trained_desired_arm_rms_mm_median"))
            std = s.get("standard_desired_arm_rms_mm_median")
            table.add_row(path, str(s["n"]), _pct(s.get("median")), _pct(s.get("p05")), _pct(s.get("p95")),
                          _pct(s.get("share_ge_50")),
                          f"{worst['variant_seed']}: {_pct(worst['reduction'])}" if worst else "—",
                          "—" if std is None else f"{std:.3f}", "—" if ctl is None else f"{ctl:.3f}")
        console.print(table)
        for path, s in block["paths"].items():
            b = s.get("geometry_bound")
            if b and title == "fleet controller":
                console.print(f"{path}: the units' own geometry bounds any controller of the type (without the "
                              f"units' calibration) at about median {_pct(b.get('median'))}, 5th {_pct(b.get('p05'))}, worst "
                              f"{_pct(b['worst']['reduction'])} (floor median {s['geometry_floor_rms_mm_median']:.3f} mm)")
        ap = block["all_paths"]
        if ap.get("n_robots"):
            console.print(f"{title}: {_pct(ap['share_ge_50_on_every_path'])} of {ap['n_robots']} robots reach "
                          f"≥ 50 % on every path; worst robot {ap['worst']['robot']} "
                          f"({_pct(ap['worst']['reduction'])})")
    paths = [p for p, s in summary["paths"].items() if s["n"] >= 3]
    if not paths:
        return
    table = Table(title="which tolerance hurts most: Spearman ρ of the reduction with the deviation")
    table.add_column("group")
    for p in paths:
        table.add_column(f"{p}: strongest axis", justify="right")
        table.add_column("group RMS", justify="right")
    groups = summary["paths"][paths[0]]["rank_correlation"]["groups"]
    for g in groups:
        cells = []
        for p in paths:
            rc = summary["paths"][p]["rank_correlation"]
            best = rc["group_strongest"].get(g)
            rho = rc["groups"].get(g)
            cells += [f"{best['parameter']} {best['rho']:+.2f}" if best and best["rho"] is not None else "—",
                      "—" if rho is None else f"{rho:+.2f}"]
        table.add_row(g, *cells)
    console.print(table)


def run(args: argparse.Namespace) -> int:
    quiet = args.json == "-"

    def on_event(kind: str, info: dict) -> None:
        if quiet:
            return
        if kind == "cluster":
            console.print(f"Dask scheduler {info['scheduler']}, {info['workers']} worker(s)"
                          + (f", dashboard {info['dashboard']}" if info.get("dashboard") else ""))
        elif kind == "retry":
            t = info["task"]
            console.print(f"[yellow]{t.path} on {t.robot} failed ({info['error']}); retrying[/]")

    with progress_bar("fleet", enabled=not quiet) as update:
        df = fleet.run(args.controller, robots=args.robots, paths=args.paths,
                       variant_seed_start=args.variant_seed_start, train_per_robot=args.train_per_robot,
                       scheduler=args.scheduler, out=args.out, n_workers=args.workers, robot=args.robot,
                       seed=args.seed, train_mode=args.train_mode, correction_limit_deg=args.correction_limit_deg,
                       force=args.force, dashboard=args.dashboard, unit_calibration=args.unit_calibration,
                       progress=update, on_event=on_event)
    summary, study = df.attrs["summary"], df.attrs["study"]
    if not quiet:
        console.print(f"{study['n_tasks']} tasks: {study['n_resumed']} finished before, {study['n_run']} run, "
                      f"{study['n_failed']} failed; {study['wall_s']:.1f} s")
        _print_summary(summary, trained=args.train_per_robot)
        failures = summary["failures"]
        for f in failures[:_MAX_FAILURE_LINES]:
            console.print(f"[red]failed: {f['path']} on {f['robot']} ({f['attempts']} attempts): {f['error']}[/]")
        if len(failures) > _MAX_FAILURE_LINES:
            console.print(f"[red]… and {len(failures) - _MAX_FAILURE_LINES} more[/]")
        console.print("wrote " + ", ".join(df.attrs["files"].values()))
    write_json(args.json, {**summary, "study": study, "files": df.attrs["files"]})
    if summary["failures"]:
        if not quiet:
            console.print(f"[red]{len(summary['failures'])} task(s) failed (see {args.out}/failures.json); "
                          "fix the cause and rerun the same command to run them again[/]")
        return 1
    return 0
