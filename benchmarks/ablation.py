"""What each addition to the paper's method is worth: the README's ablation table.

``python -m benchmarks ablation [--ablation-rows NAME,NAME,…] [--ablation-seed 0] [--ablation-cycle-ms 12] [--quick]``

Each row trains one controller on the twin ``kr6`` along ``reference`` (seed
``S``, default 0; at the cycle ``--ablation-cycle-ms``, 12 or 4 ms) with the default :class:`~flexpath.training.driver.TrainSettings` and
the row's overrides (:data:`ROWS`) — ``train_twin("kr6", "reference",
seed=S, settings=TrainSettings(...))`` — and evaluates it with
``compare(..., seed=S + 100, keep_records=True)`` on ``reference``,
``circles`` and ``kr6:variant=3``.  Per row:

* the desired−arm reduction on the three (Table 1's real TCP error);
* the along-track error on ``reference``: the rms of desired−arm along the
  desired path's tangent while the TCP moves (which the metric, normal to the
  motion, does not count; the standard controller's is 17.9 mm);
* the tracker and encoder runs training used.

The untrained test paths of the structure variants are the generalisation
benchmark's (``python -m benchmarks generalisation``).  ``--quick``: the first
three rows.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from .generalisation import VARIANTS

#: Row name -> (TrainSettings overrides, what it is).  ``mode`` may be among the overrides.
ROWS: dict[str, tuple[dict, str]] = {
    "defaults": ({}, "today's defaults"),
    "static_joints": VARIANTS["static_joints"],
    "no_servo_model": VARIANTS["no_servo_model"],
    "no_gear_deflection": VARIANTS["no_gear_deflection"],
    "schedule": VARIANTS["lever_arm_schedule"],
    "before_2026_12_21": VARIANTS["before_2026_12_21"],
    "prior_floor_0": ({"model_prior_floor": 0.0}, "each joint's prior relative to its own data, no joint held"),
    "hold_still_joints": VARIANTS["hold_still_joints"],
    "no_model_prior": VARIANTS["no_model_prior"],
    "no_static": VARIANTS["no_static"],
    "before_2026_12_17": ({"gear_deflection": False, "servo_model": False, "schedule": True, "static": False, "model_prior": 0.0,
                           "static_model": "joints", "direct_along_weight": 0.1, "direct_ridge": 1e-4, "model_inverse_below_deg": 0.0},
                          "the defaults before 2026-12-17"),
    "along_0.1": ({"direct_along_weight": 0.1}, "Level 3 also answers a little to the timing"),
    "ridge_1e-4": ({"direct_ridge": 1e-4}, "direct_ridge = 1e-4"),
    "ridge_1e-5": ({"direct_ridge": 1e-5}, "direct_ridge = 1e-5"),
    "joint_weight_0.03": ({"direct_joint_weight": 0.03}, "direct_joint_weight = 0.03"),
    "joint_weight_0": ({"direct_joint_weight": 0.0}, "no joint-space term in Level 3"),
    "weights_1": ({"direct_along_weight": 1.0, "direct_joint_weight": 1.0}, "Level 3 also answers to timing and motor tracking"),
    "no_along_track": ({"along_track": False}, "no along-track row in Level 2"),
    "no_carry_offset": ({"carry_offset": False}, "the paper's constant Δx"),
    "no_compliance": ({"compliance": False}, "no compliance model"),
    "excited_runs_0": ({"excited_runs": 0}, "excitation in every run"),
    "level3_fit": ({"level3": "fit"}, "Eq. 4 fitted to q_c* in joint space only (the paper)"),
    "all_off": ({"direct_along_weight": 1.0, "direct_joint_weight": 1.0, "carry_offset": False, "excited_runs": 0,
                 "gear_deflection": False, "servo_model": False, "static_model": "joints"},
                "the direct weights at 1, servo model, gear deflection, carried Δx and one excited run off"),
    "internal": ({"mode": "internal"}, "the universal controller (encoders only)"),
    "internal_hold": ({"mode": "internal", "model_inverse_below_deg": 15.0}, "universal, A4 and A5 held"),
}

#: Evaluation seed = training seed + this (the README's ablation: 0 → 100).
EVAL_OFFSET = 100


def add_arguments(group: argparse._ArgumentGroup) -> None:
    group.add_argument("--ablation-rows", default=None, metavar="R1,R2,…",
                       help=f"rows to run (default: all): {', '.join(ROWS)}")
    group.add_argument("--ablation-seed", type=int, default=0, metavar="S",
                       help="training seed (default 0); the evaluation twins use S + 100")
    group.add_argument("--ablation-cycle-ms", type=float, default=12.0, choices=[4.0, 12.0],
                       help="command cycle of the paths and the twin, ms (default 12)")


def along_track_mm(record, path) -> float:
    """rms of desired−arm along the desired path's tangent over the motion, mm."""
    from flexpath.evaluate.metrics import motion_mask

    mask = motion_mask(path.x, path.cycle_s)
    v = np.gradient(path.x, axis=0)
    t = v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)
    e = np.einsum("ki,ki->k", record.x_desired - record.x_arm, t)
    return float(np.sqrt(np.mean(e[mask] ** 2))) * 1e3


def _row(name: str, planned: dict, seed: int) -> dict:
    from flexpath.studies.compare import compare
    from flexpath.training.settings import TrainSettings
    from flexpath.studies.twin import train_twin

    overrides = dict(ROWS[name][0])
    mode = overrides.pop("mode", "external")
    t0 = time.perf_counter()
    res, _ = train_twin("kr6", planned["reference"], seed=seed, cycle_s=planned["reference"].cycle_s,
                        settings=TrainSettings(mode=mode, **overrides))
    out = {"row": name, "overrides": ROWS[name][0], "what": ROWS[name][1],
           "tracker_runs": res.tracker_runs, "encoder_runs": res.encoder_runs}
    for key, robot, path in (("reference", "kr6", "reference"), ("circles", "kr6", "circles"),
                             ("variant_3", "kr6:variant=3", "reference")):
        c = compare(res.controller, robot, planned[path], seed=seed + EVAL_OFFSET, keep_records=True)
        out[key] = float(c.reduction["desired_arm"])
        if key == "reference":
            out["along_track_mm"] = along_track_mm(c.controller_record, planned[path])
    out["wall_s"] = time.perf_counter() - t0
    return out


def run(args: argparse.Namespace) -> dict:
    """Run the benchmark; return the JSON-serialisable result (see module doc)."""
    from flexpath.paths import load_path
    from flexpath.twin.plant import TwinPlant

    names = list(ROWS) if not args.ablation_rows else [n.strip() for n in args.ablation_rows.split(",") if n.strip()]
    unknown = [n for n in names if n not in ROWS]
    if unknown:
        raise ValueError(f"ablation rows {', '.join(unknown)} unknown; use {', '.join(ROWS)}")
    if args.quick:
        names = names[:3]
    seed = args.ablation_seed
    cycle_s = getattr(args, "ablation_cycle_ms", 12.0) * 1e-3
    nominal = TwinPlant("kr6", seed=seed).nominal_model
    planned = {p: load_path(p, nominal, cycle_s=cycle_s) for p in ("reference", "circles")}
    t0 = time.perf_counter()
    rows = []
    for n in names:
        print(f"  {n}", flush=True)
        rows.append(_row(n, planned, seed))
    return {"trained_on": f"kr6, reference, seed {seed}, {cycle_s * 1e3:g} ms", "evaluation_seed": seed + EVAL_OFFSET,
            "rows": rows, "wall_s": time.perf_counter() - t0}


def print_table(result: dict) -> None:
    print(f"Trained on {result['trained_on']}, evaluated at seed {result['evaluation_seed']}; desired−arm reduction")
    print(f"{'row':22s} {'ref':>7s} {'circ':>7s} {'var3':>7s} {'along mm':>9s}  runs")
    print("-" * 62)
    for r in result["rows"]:
        print(f"{r['row']:22s} {-100 * r['reference']:+7.1f} {-100 * r['circles']:+7.1f} {-100 * r['variant_3']:+7.1f} "
              f"{r['along_track_mm']:9.3f}  {r['tracker_runs']}t {r['encoder_runs']}e")
    print(f"figures in % (negative = smaller error); whole benchmark {result['wall_s']:.0f} s")
