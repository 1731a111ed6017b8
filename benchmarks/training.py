"""Wall time of a whole training (``flexpath train``), split into simulate / identify / optimise / fit.

``python -m benchmarks training [--training-long-iterations 8] [--training-no-long] [--training-no-cli]``

What is timed, external mode, default :class:`TrainSettings` (what ``flexpath
train --mode external`` runs; ``--max-iterations`` 8 as the CLI's default):

* ``reference`` (6.7 s path): :func:`flexpath.studies.twin.train_twin` in this
  process, and the real command line ``flexpath train --robot kr6 --path
  reference --out …`` in a subprocess (start-up, imports and the controller
  file included);
* ``long`` (exactly 600 s = 50 000 cycles at 12 ms, the "10-minute path"):
  :func:`train_twin` in this process.  Planning the path is timed apart.

The split comes from the driver's own timer (``TrainResult.seconds``):
``simulate`` = the twin running the commands (on a real cell this is the
robot's time, at least the path's duration per run), ``identify`` (Level 1),
``optimise`` (Level 2), ``fit`` (Level 3).  ``other`` = wall − their sum (error
and Jacobians of each run, excitation, compliance fit, applying the controller).
``learning`` = identify + optimise + fit (+ other): the part that must take
seconds.  Ratios measured in the same run: learning / simulate, and learning
per iteration / the path's duration (how long the computer needs between two
runs compared with how long the robot needs for one run).
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path as FsPath

from flexpath.conventions import CYCLE_S

#: The issue's "training on a 10-minute path must take seconds", read as: the computing part of the
#: whole training (identify + optimise + fit + other) on ``long`` under a minute.
TARGETS = {"long_learning_s_max": 60.0}
PARTS = ("simulate", "identify", "optimise", "fit")


def add_arguments(group: argparse._ArgumentGroup) -> None:
    group.add_argument("--training-long-iterations", type=int, default=None, metavar="N",
                       help="max iterations on 'long' (default 8 as the CLI, --quick 2); each run simulates 600 s")
    group.add_argument("--training-no-long", action="store_true", help="skip the 10-minute path")
    group.add_argument("--training-no-cli", action="store_true", help="skip the 'flexpath train' subprocess")


def _train(path_name_or_path, *, seed: int, max_iterations: int, cycle_s: float = CYCLE_S) -> dict:
    from flexpath.training.settings import TrainSettings
    from flexpath.studies.twin import train_twin

    settings = TrainSettings(mode="external", max_iterations=max_iterations)
    c0, t0 = time.process_time(), time.perf_counter()
    res, path = train_twin("kr6", path_name_or_path, seed=seed, cycle_s=cycle_s, settings=settings)
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    sec = {k: float(res.seconds.get(k, 0.0)) for k in PARTS}
    other = wall - sum(sec.values())
    learning = sec["identify"] + sec["optimise"] + sec["fit"]
    iters = len(res.history)
    runs = res.encoder_runs + res.tracker_runs
    duration = path.n * path.cycle_s
    return {
        "path": path.name, "cycles": path.n, "duration_s": duration, "wall_s": wall, "cpu_s": cpu, "seconds": sec,
        "other_s": other, "learning_s": learning, "learning_with_other_s": learning + other,
        "iterations": iters, "encoder_runs": res.encoder_runs, "tracker_runs": res.tracker_runs, "runs": runs,
        "learning_per_iteration_s": (learning + other) / iters,
        "simulate_per_run_s": sec["simulate"] / max(runs, 1),
        "learning_over_simulate": (learning + other) / sec["simulate"] if sec["simulate"] > 0 else None,
        "learning_per_iteration_over_path_duration": (learning + other) / iters / duration,
        "converged": res.converged, "rolled_back": res.rolled_back, "messages": list(res.messages),
        "history": [{"iteration": h.iteration, "error_rms_mm": h.error_rms_mm, "tracker_runs": h.tracker_runs,
                     "encoder_runs": h.encoder_runs} for h in res.history],
    }


def _cli(seed: int) -> dict:
    exe = FsPath(sys.executable).parent / "flexpath"
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "flexpath.cli.main"]
    with tempfile.TemporaryDirectory() as tmp:
        out = FsPath(tmp) / "ctrl.json"
        args = cmd + ["train", "--robot", "kr6", "--path", "reference", "--mode", "external", "--seed", str(seed),
                      "--out", str(out)]
        t0 = time.perf_counter()
        proc = subprocess.run(args, capture_output=True, text=True, env=dict(os.environ))
        wall = time.perf_counter() - t0
        if proc.returncode != 0 or not out.exists():
            raise RuntimeError(f"'{' '.join(args)}' failed ({proc.returncode}): {proc.stderr.strip()[-500:]}")
    return {"command": "flexpath train --robot kr6 --path reference --mode external --out CTRL.json",
            "wall_s": wall}


def run(args: argparse.Namespace) -> dict:
    """Run the benchmark; return the JSON-serialisable result (see module doc)."""
    from flexpath.paths import load_path
    from flexpath.twin.plant import TwinPlant

    quick = args.quick
    long_iters = getattr(args, "training_long_iterations", None) or (2 if quick else 8)
    rows = []
    print("  reference", flush=True)
    ref = _train("reference", seed=args.seed, max_iterations=8)
    rows.append(ref)
    result: dict = {"reference_s": ref["wall_s"], "reference_learning_s": ref["learning_with_other_s"]}
    if not getattr(args, "training_no_cli", False):
        print("  flexpath train (CLI, reference)", flush=True)
        cli = _cli(args.seed)
        result["cli"] = cli
        result["reference_cli_s"] = cli["wall_s"]
    if not getattr(args, "training_no_long", False):
        print(f"  long (600 s path, up to {long_iters} iterations; each run simulates 600 s)", flush=True)
        t0 = time.perf_counter()
        long = load_path("long", TwinPlant("kr6", cycle_s=CYCLE_S, seed=args.seed).nominal_model)
        plan_s = time.perf_counter() - t0
        lr = _train(long, seed=args.seed, max_iterations=long_iters)
        lr["planning_s"] = plan_s
        lr["max_iterations"] = long_iters
        rows.append(lr)
        result.update({
            "long_s": lr["wall_s"] + plan_s, "long_planning_s": plan_s,
            "long_learning_s": lr["learning_with_other_s"],
            "long_learning_per_iteration_s": lr["learning_per_iteration_s"],
            "long_simulate_s": lr["seconds"]["simulate"],
            "long_learning_over_simulate": lr["learning_over_simulate"],
            "long_learning_per_iteration_over_path_duration": lr["learning_per_iteration_over_path_duration"],
        })
    result["rows"] = rows
    result["targets"] = dict(TARGETS)
    learn = result.get("long_learning_s")
    result["targets_met"] = {"long_learning_s": None if learn is None
                             else bool(learn <= TARGETS["long_learning_s_max"])}
    return result


def _fmt(value, spec: str) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return format(value, spec)


def print_table(result: dict) -> None:
    """Print the time split of each training."""
    print("Training wall time, external mode, default settings (s)")
    header = (f"{'path':<10} {'cycles':>7} {'iters':>5} {'runs':>9} {'wall':>8} {'simulate':>9} {'identify':>9} "
              f"{'optimise':>9} {'fit':>6} {'other':>6} {'learn/it':>9} {'learn/sim':>9} {'learn/it/T':>10}")
    print(header)
    print("-" * len(header))
    for r in result["rows"]:
        s = r["seconds"]
        print(f"{r['path']:<10} {r['cycles']:>7} {r['iterations']:>5} {r['encoder_runs']:>3}e+{r['tracker_runs']}t  "
              f"{r['wall_s']:>8.1f} {s['simulate']:>9.1f} {s['identify']:>9.2f} {s['optimise']:>9.2f} "
              f"{s['fit']:>6.2f} {r['other_s']:>6.2f} {r['learning_per_iteration_s']:>9.2f} "
              f"{_fmt(r['learning_over_simulate'], '9.3f'):>9} "
              f"{r['learning_per_iteration_over_path_duration']:>10.4f}")
    print("runs: e = encoder runs, t = tracker runs; learn = identify + optimise + fit + other; "
          "T = path duration")
    print("CPU s of this process / wall s (below 1: the machine was busy with other work): "
          + ", ".join(f"{r['path']} {r['cpu_s'] / r['wall_s']:.2f}" for r in result["rows"]))
    if "cli" in result:
        print(f"'{result['cli']['command']}': {result['cli']['wall_s']:.1f} s end to end")
    if "long_s" in result:
        r = result["rows"][-1]
        print(f"long: planning {result['long_planning_s']:.1f} s; learning {result['long_learning_s']:.1f} s in "
              f"{r['iterations']} iterations = {result['long_learning_per_iteration_s']:.1f} s per iteration "
              f"(target: whole learning <= {TARGETS['long_learning_s_max']:g} s: "
              f"{result['targets_met']['long_learning_s']}); the twin's simulation "
              f"{result['long_simulate_s']:.0f} s ({r['simulate_per_run_s']:.1f} s per 600 s run)")
        for h in r["history"]:
            print(f"  iteration {h['iteration']}: error rms {h['error_rms_mm']:.3f} mm (runs so far "
                  f"{h['encoder_runs']}e+{h['tracker_runs']}t)")


if __name__ == "__main__":  # pragma: no cover - use python -m benchmarks training
    raise SystemExit("run from the repo root: python -m benchmarks training")
