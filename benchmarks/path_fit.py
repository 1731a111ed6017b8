"""Level 3 on path mode's commands: is Eq. 4 refitted to them better, and on the plant nobody tuned?

``python -m benchmarks path_fit [--path-fit-runs 2] [--quick]``

Three plants, each trained like ``flexpath train --path reference --mode external`` (12 ms, seed 0,
the defaults) once without and once with :attr:`~flexpath.training.settings.TrainSettings.path_fit_runs`
(:mod:`flexpath.training.pathfit`): the built-in twin ``kr6``; the twin with every physics switch of
``benchmarks/robustness.py`` on (``all``); the MuJoCo cell (:class:`flexpath.twin.mujoco_plant.MujocoPlant`,
its own gear, hysteresis and servo).  Each controller is judged on a fresh plant of seed 100 on the
trained path and on four it never saw (``circles``, ``vertical_loop``, ``corners``, ``inclined_circle``):
desired−arm rms normal to the motion, the reduction against the standard controller, side by side, and
the runs each training used.  ``--quick``: the twin only.
"""

from __future__ import annotations

import argparse
import time

PATHS = ("reference", "circles", "vertical_loop", "corners", "inclined_circle")
PLANTS = ("kr6", "kr6+all", "mujoco")


def add_arguments(group: argparse._ArgumentGroup) -> None:
    group.add_argument("--path-fit-runs", type=int, default=2, metavar="N",
                       help="path_fit: encoder runs of path mode before the refit (default 2)")


def _plant(name: str, seed: int):
    from benchmarks.robustness import changes
    from flexpath.robot.params import load_robot
    from flexpath.twin.mujoco_plant import MujocoPlant
    from flexpath.twin.plant import TwinPlant

    if name == "mujoco":
        return MujocoPlant("kr6", seed=seed)
    base = load_robot("kr6")
    return TwinPlant(base if name == "kr6" else base.updated(changes("all"), name=name), seed=seed)


def _train(name: str, runs: int):
    import numpy as np

    from flexpath.paths import load_path
    from flexpath.training.driver import train, twin_calibration
    from flexpath.training.pathfit import path_fit
    from flexpath.training.settings import TrainSettings

    plant = _plant(name, 0)
    s = TrainSettings(mode="external", path_fit_runs=runs)
    path = load_path("reference", plant.nominal_model, cycle_s=plant.cycle_s)
    res = train(plant, path, plant.nominal_model, settings=s, rng=np.random.default_rng([0, 1]),
                robot_name=name, calibration=twin_calibration(plant, s))
    return path_fit(plant, path, plant.nominal_model, res, robot_name=name)


def _judge(name: str, controller) -> dict:
    from flexpath.evaluate.metrics import path_metrics
    from flexpath.paths import load_path

    judge = _plant(name, 100)
    out = {}
    for p in PATHS:
        path = load_path(p, judge.nominal_model, cycle_s=judge.cycle_s)
        q = controller.apply(path.q, limits=judge.params.limits, kinematics=judge.nominal_model)
        std, ctl = (path_metrics(judge.run(path, qc)).desired_arm.rms_mm for qc in (path.q, q))
        out[p] = {"standard_rms_mm": std, "learned_rms_mm": ctl, "reduction": 1.0 - ctl / std}
    return out


def run(args: argparse.Namespace) -> dict:
    """Run the benchmark; return the JSON-serialisable result (see module doc)."""
    runs = args.path_fit_runs
    if runs < 1:
        raise ValueError(f"--path-fit-runs must be >= 1, got {runs}")
    t0 = time.perf_counter()
    rows = []
    for name in (PLANTS[:1] if args.quick else PLANTS):
        for n in (0, runs):
            print(f"  {name}, path_fit_runs = {n}", flush=True)
            res = _train(name, n)
            rows.append({"plant": name, "path_fit_runs": n, "tracker_runs": res.tracker_runs,
                         "encoder_runs": res.encoder_runs, "paths": _judge(name, res.controller)})
    return {"trained_on": "reference, 12 ms, seed 0, external", "judged_at_seed": 100, "rows": rows,
            "wall_s": time.perf_counter() - t0}


def print_table(result: dict) -> None:
    print(f"Trained on {result['trained_on']}; judged on fresh plants of seed {result['judged_at_seed']}")
    print("desired−arm reduction against the standard controller (rms normal to the motion)")
    print(f"{'plant':10s} {'path fit':>8s} {'runs':>6s}  " + " ".join(f"{p:>15s}" for p in PATHS))
    print("-" * (28 + 16 * len(PATHS)))
    for r in result["rows"]:
        print(f"{r['plant']:10s} {r['path_fit_runs']:8d} {r['tracker_runs']}t {r['encoder_runs']}e  "
              + " ".join(f"{-100 * r['paths'][p]['reduction']:+14.1f}%" for p in PATHS))
    by = {(r["plant"], r["path_fit_runs"] > 0): r for r in result["rows"]}
    for plant in dict.fromkeys(r["plant"] for r in result["rows"]):
        off, on = by.get((plant, False)), by.get((plant, True))
        if off and on:
            gain = [100 * (on["paths"][p]["reduction"] - off["paths"][p]["reduction"]) for p in PATHS]
            print(f"{plant:10s} {'gain':>8s} {'':6s}  " + " ".join(f"{g:+14.1f} " for g in gain))
    print(f"whole benchmark {result['wall_s']:.0f} s")
