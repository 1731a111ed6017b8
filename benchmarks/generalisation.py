"""Generalisation: the controller trained on ``reference`` on untrained paths, another robot and a fleet.

``python -m benchmarks generalisation [--generalisation-variants defaults,no_gear_deflection,…]
[--generalisation-robots 20] [--generalisation-seed 0] [--generalisation-fleet-start 1000]
[--generalisation-no-self] [--quick]``

For each structure variant (a set of :class:`~flexpath.training.driver.TrainSettings`
overrides, :data:`VARIANTS`) one controller is trained on the twin
``kr6`` (seed 0) along ``reference`` (``two_paths``: ``reference`` and
``circles`` joined into one program) in external mode — what ``flexpath train
--robot kr6 --path reference --mode external --seed 0`` runs with those
settings — and evaluated like the README's ablation (``compare(..., seed=100)``:
an evaluation twin with its own scatter, standard and learned controller on
the same twin) on

* ``reference`` (the trained path) and ``circles`` (the paper's other path);
* every test path of :data:`flexpath.paths.TEST_PATHS` (other planes, places
  and corners);
* ``kr6:variant=3`` on ``reference`` (the README's other robot);
* a fleet of ``N`` unseen robots ``kr6:variant=S``, ``S = 1000 … 1000+N−1``
  (disjoint from the training twin, the evaluation seed and variant 3) on
  ``reference``: median, 5th percentile (linear interpolation) and worst
  reduction, and beside it the bound the units' own geometry sets
  (:func:`flexpath.evaluate.geometry_floor`: ``1 − floor / standard``, what
  no controller of the type reaches without the unit's own calibration).

Figures: the desired−arm rms (Table 1's real TCP error, mm) of the standard
controller and of the learned one, and the reduction ``1 − learned/standard``;
the learned one's error is also split at 6 Hz into its slow part and its
vibration (:func:`flexpath.evaluate.band_split`).
The baselines beside them: the standard controller itself, and (unless
``--generalisation-no-self``) the upper bound of a controller trained with
the default settings on that path (or robot) itself, same seed, evaluated the
same way.  The goals of the generalisation issue are checked on the first
variant: every untrained test path −78 % or better, fleet 5th percentile
≥ 70 %, worst ≥ 65 %.

``--quick``: 5 fleet robots, no self-trained baselines, the first variant only.
Timings are not the point here; the whole default run is a few minutes.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

#: Structure variants: name -> (TrainSettings overrides, one line of what it is).  A variant whose
#: overrides hold ``"train_paths"`` trains on those built-in programs joined into one path (one
#: run covers both, so the tracker budget is that of one path).
VARIANTS: dict[str, tuple[dict, str]] = {
    "defaults": ({}, "the default settings (Eq. 4 on the servo model's inverse along the desired motion plus "
                     "its gear deflection)"),
    "static_joints": ({"static_model": "joints"},
                      "the static compensation's joint terms alone (static_model = 'joints', the default before "
                      "the full model)"),
    "no_servo_model": ({"servo_model": False, "static_model": "joints"},
                       "Eq. 4 on the desired motion plus its gear deflection, the joint terms of the static "
                       "compensation (the defaults of 2026-12-21)"),
    "no_gear_deflection": ({"gear_deflection": False}, "the servo model's inverse along q_d alone "
                                                       "(gear_deflection = False)"),
    "lever_arm_schedule": ({"schedule": True}, "the gear deflection and the lever-arm schedule of r"),
    "before_2026_12_21": ({"gear_deflection": False, "servo_model": False, "schedule": True,
                           "model_inverse_below_deg": 15.0, "model_prior_floor": 0.0, "static_model": "joints"},
                          "the defaults before: lever-arm schedule, no gear deflection, A4/A5 held, prior per joint"),
    "hold_still_joints": ({"model_inverse_below_deg": 15.0},
                          "joints moving < 15° on the training path held at their model inverse outright"),
    "prior_own_data": ({"model_inverse_below_deg": 15.0, "model_prior_floor": 0.0},
                       "the model prior relative to each joint's own data, A4/A5 held (the rule before)"),
    "no_static": ({"static": False}, "no static compensation (Eq. 4 alone; the calibration poses unused)"),
    "no_model_prior": ({"model_prior": 0.0},
                       "Level 3 without the model prior (unexcited directions at the fit of q_c*)"),
    "no_clip": ({"schedule": True, "schedule_clip": False},
                "lever-arm schedule extrapolated beyond the training range"),
    "joint_inertia": ({"schedule": True, "schedule_feature": "joint_inertia"}, "scheduled on the joint inertias M_jj(q)"),
    "two_paths": ({"train_paths": ("reference", "circles")},
                  "trained on reference and circles joined into one path (two tracker runs in all)"),
    "coupling": ({"coupling": True}, "A2/A3 coupling (its own ridges, defaults)"),
    "coupling_weak_ridge": ({"coupling": True, "coupling_ridge": 1e-4, "coupling_prior_std": 0.5},
                            "coupling with the ridges of the other coefficients"),
}

#: Goals of the generalisation issue (reductions of desired−arm rms).
GOALS = {"test_path_min": 0.78, "fleet_p5_min": 0.70, "fleet_worst_min": 0.65}

#: First variant seed of the fleet (disjoint from training seed 0, evaluation seed 100, variant 3).
FLEET_SEED0 = 1000
#: Evaluation seed = training seed + this (seed 0 → 100, the README's ablation).
EVAL_OFFSET = 100


def add_arguments(group: argparse._ArgumentGroup) -> None:
    group.add_argument("--generalisation-variants", default="defaults", metavar="V1,V2,…",
                       help=f"structure variants to train and evaluate (default: defaults): {', '.join(VARIANTS)}")
    group.add_argument("--generalisation-robots", type=int, default=None, metavar="N",
                       help="unseen fleet robots kr6:variant=1000… (default 20, --quick 5)")
    group.add_argument("--generalisation-seed", type=int, default=0, metavar="S",
                       help="training seed (default 0); the evaluation twins use S + 100")
    group.add_argument("--generalisation-fleet-start", type=int, default=FLEET_SEED0, metavar="S",
                       help=f"first variant seed of the fleet (default {FLEET_SEED0}; 0 = the robots of "
                            "'flexpath fleet', which include variant 3)")
    group.add_argument("--generalisation-no-self", action="store_true",
                       help="skip the upper bound (a controller trained on each path / robot itself)")


def _paths():
    from flexpath.paths import TEST_PATHS

    return ("reference", "circles", *TEST_PATHS)


def _settings(name: str):
    from flexpath.training.settings import TrainSettings

    if name not in VARIANTS:
        raise ValueError(f"generalisation variant {name!r} unknown; use one of {', '.join(VARIANTS)}")
    return TrainSettings(mode="external", **{k: v for k, v in VARIANTS[name][0].items() if k != "train_paths"})


def joined_program(names) -> dict:
    """The built-in programs ``names`` run one after the other (a line from each end to the next start)."""
    from flexpath.paths.program import builtin_program

    progs = [builtin_program(n) for n in names]
    moves = []
    for i, prog in enumerate(progs):
        blend = prog.get("limits", {}).get("blend", 0.02)
        if i:
            moves.append({"type": "LIN", "to": prog["start"], "blend": 0.0, "v_max": 0.5})
        moves += [{"blend": blend, **mv} if mv["type"] != "WAIT" else dict(mv) for mv in prog["move"]]
    return {"name": "+".join(names), "description": "joined training path", "start": progs[0]["start"],
            "move": moves}


def _training_path(name: str, planned: dict, nominal):
    names = VARIANTS[name][0].get("train_paths")
    if not names:
        return planned["reference"]
    from flexpath.paths.program import plan_program

    return plan_program(joined_program(names), nominal, where="+".join(names), default_name="+".join(names))


def _train(robot: str, path, settings, seed: int) -> tuple[object, float]:
    from flexpath.studies.twin import train_twin

    t0 = time.perf_counter()
    res, _ = train_twin(robot, path, seed=seed, settings=settings)
    return res, time.perf_counter() - t0


def _eval(controller, robot: str, path, seed: int) -> dict:
    from flexpath.evaluate.metrics import band_split
    from flexpath.studies.compare import compare
    from flexpath.studies.geometry import geometry_floor

    c = compare(controller, robot, path, seed=seed + EVAL_OFFSET, keep_records=True)
    low, high = band_split(c.controller_record)  # at BAND_SPLIT_HZ, as flexpath evaluate
    floor = geometry_floor(robot, path).rms_mm  # what the unit's own geometry leaves to any type controller
    return {"geometry_floor_mm": floor, "reduction_bound": 1.0 - floor / c.standard.desired_arm.rms_mm,
            "robot": robot, "path": c.path, "standard_mm": c.standard.desired_arm.rms_mm,
            "controller_mm": c.controller.desired_arm.rms_mm,
            "controller_below_split_mm": low.rms_mm, "controller_above_split_mm": high.rms_mm,
            "standard_motor_arm_mm": c.standard.motor_arm.rms_mm,
            "controller_motor_arm_mm": c.controller.motor_arm.rms_mm,
            "reduction": float(c.reduction["desired_arm"])}


def _fleet_summary(reductions: list[float]) -> dict:
    r = np.asarray(reductions, float)
    return {"robots": int(r.size), "median": float(np.median(r)), "p5": float(np.percentile(r, 5)),
            "worst": float(r.min()), "best": float(r.max())}


def _variant(name: str, planned: dict, fleet_robots: list[str], seed: int, nominal) -> dict:
    """Train one variant on reference (or its training paths) and evaluate it everywhere."""
    from flexpath.paths import TEST_PATHS

    res, train_s = _train("kr6", _training_path(name, planned, nominal), _settings(name), seed)
    ctrl = res.controller
    rows = [_eval(ctrl, "kr6", planned[p], seed) for p in planned]
    rows.append(_eval(ctrl, "kr6:variant=3", planned["reference"], seed))
    fleet = [_eval(ctrl, rb, planned["reference"], seed) for rb in fleet_robots]
    untrained = [r["reduction"] for r in rows if r["robot"] == "kr6" and r["path"] in TEST_PATHS] or [math.nan]
    summary = _fleet_summary([f["reduction"] for f in fleet])
    summary["bound"] = _fleet_summary([f["reduction_bound"] for f in fleet])
    return {"variant": name, "overrides": VARIANTS[name][0], "what": VARIANTS[name][1], "train_s": train_s,
            "tracker_runs": res.tracker_runs, "encoder_runs": res.encoder_runs, "rows": rows, "fleet": summary,
            "fleet_rows": fleet,
            "goals_met": {"test_paths": bool(min(untrained) >= GOALS["test_path_min"]),
                          "fleet_p5": bool(summary["p5"] >= GOALS["fleet_p5_min"]),
                          "fleet_worst": bool(summary["worst"] >= GOALS["fleet_worst_min"])},
            "worst_test_path": float(min(untrained))}


def run(args: argparse.Namespace) -> dict:
    """Run the benchmark; return the JSON-serialisable result (see module doc)."""
    from flexpath.paths import load_path
    from flexpath.twin.plant import TwinPlant

    quick = args.quick
    names = [n.strip() for n in args.generalisation_variants.split(",") if n.strip()]
    for n in names:
        _settings(n)  # unknown names fail before any work
    if quick:
        names = names[:1]
    n_robots = args.generalisation_robots if args.generalisation_robots is not None else (5 if quick else 20)
    if n_robots < 1:
        raise ValueError("--generalisation-robots must be >= 1")
    seed = args.generalisation_seed
    t_all = time.perf_counter()
    nominal = TwinPlant("kr6", seed=seed).nominal_model
    planned = {p: load_path(p, nominal) for p in _paths()}
    start = getattr(args, "generalisation_fleet_start", FLEET_SEED0)
    fleet_robots = [f"kr6:variant={start + i}" for i in range(n_robots)]
    variants = []
    for n in names:
        print(f"  variant {n}: train on reference, evaluate on {len(planned)} paths, variant 3, "
              f"{n_robots} fleet robots", flush=True)
        variants.append(_variant(n, planned, fleet_robots, seed, nominal))
    upper = {}
    if not (quick or args.generalisation_no_self):
        print("  upper bound: a controller trained on each path / robot itself", flush=True)
        for p in planned:
            res, _ = _train("kr6", planned[p], _settings("defaults"), seed)
            upper[p] = _eval(res.controller, "kr6", planned[p], seed)
        res, _ = _train("kr6:variant=3", planned["reference"], _settings("defaults"), seed)
        upper["kr6:variant=3"] = _eval(res.controller, "kr6:variant=3", planned["reference"], seed)
    first = variants[0]
    from flexpath.evaluate.metrics import BAND_SPLIT_HZ

    return {
        "split_hz": BAND_SPLIT_HZ,
        "trained_on": f"kr6, reference, external mode, seed {seed}", "evaluation_seed": seed + EVAL_OFFSET,
        "fleet_robots": fleet_robots[0] + " … " + fleet_robots[-1],
        "worst_test_path_reduction": first["worst_test_path"],
        "fleet_p5_reduction": first["fleet"]["p5"], "fleet_worst_reduction": first["fleet"]["worst"],
        "goals": dict(GOALS), "goals_met": first["goals_met"],
        "variants": variants, "upper_bound": upper, "wall_s": time.perf_counter() - t_all,
    }


def _pct(v) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{-100 * v:+.1f} %"


def print_table(result: dict) -> None:
    """The per-path table of the first variant, then the ablation over the variants."""
    first = result["variants"][0]
    up = result["upper_bound"]
    split = result["split_hz"]
    print(f"Controller trained on {result['trained_on']}, variant {first['variant']!r}; evaluation twin "
          f"seed {result['evaluation_seed']}; desired−arm rms, mm")
    header = (f"{'robot / path':<28} {'standard':>9} {'learned':>9} {'reduction':>10} {'self-trained':>13} "
              f"{f'<{split:g} Hz':>8} {f'>{split:g} Hz':>8}")
    print(header)
    print("-" * len(header))
    for r in first["rows"]:
        key = r["path"] if r["robot"] == "kr6" else r["robot"]
        u = up.get(key)
        label = r["path"] if r["robot"] == "kr6" else f"{r['robot']} {r['path']}"
        print(f"{label:<28} {r['standard_mm']:>9.3f} {r['controller_mm']:>9.3f} {_pct(r['reduction']):>10} "
              f"{_pct(u['reduction']) if u else '-':>13} {r['controller_below_split_mm']:>8.3f} "
              f"{r['controller_above_split_mm']:>8.3f}")
    f = first["fleet"]
    print(f"(<{split:g} Hz / >{split:g} Hz: the learned controller's desired−arm rms split into its slow part and "
          "its vibration, flexpath.evaluate.band_split)")
    print(f"fleet {result['fleet_robots']} ({f['robots']} robots), reference: median {_pct(f['median'])}, "
          f"5th percentile {_pct(f['p5'])}, worst {_pct(f['worst'])}")
    b = f["bound"]
    v3 = next(r for r in first["rows"] if r["robot"] != "kr6")
    print(f"  bound of the units' own geometry (1 − geometry floor / standard; no controller of the type does better "
          f"without the unit's calibration): median {_pct(b['median'])}, 5th percentile {_pct(b['p5'])}, worst "
          f"{_pct(b['worst'])}; {v3['robot']}: {_pct(v3['reduction_bound'])} ({v3['geometry_floor_mm']:.3f} mm)")
    g = result["goals"]
    print(f"goals: every test path ≤ {-100 * g['test_path_min']:.0f} % (worst {_pct(result['worst_test_path_reduction'])}: "
          f"{result['goals_met']['test_paths']}), fleet p5 ≤ {-100 * g['fleet_p5_min']:.0f} % "
          f"({result['goals_met']['fleet_p5']}), worst ≤ {-100 * g['fleet_worst_min']:.0f} % "
          f"({result['goals_met']['fleet_worst']})")
    print()
    print(f"Ablation (desired−arm reduction; trained on {result['trained_on']}; evaluated at seed "
          f"{result['evaluation_seed']})")
    paths = [r["path"] if r["robot"] == "kr6" else "variant 3" for r in first["rows"]]
    short = {"reference": "ref", "circles": "circ", "vertical_circle": "vcirc", "inclined_circle": "icirc",
             "vertical_loop": "vloop", "corners": "corn", "iso9283": "iso", "variant 3": "var3"}
    width = max(22, *(len(v["variant"]) + 1 for v in result["variants"]))
    header = f"{'variant':<{width}}" + "".join(f"{short.get(p, p[:6]):>8}" for p in paths) + \
        f"{'fl.med':>8}{'fl.p5':>8}{'fl.min':>8}{'runs':>6}"
    print(header)
    print("-" * len(header))
    for v in result["variants"]:
        f = v["fleet"]
        print(f"{v['variant']:<{width}}" + "".join(f"{-100 * r['reduction']:>8.1f}" for r in v["rows"])
              + f"{-100 * f['median']:>8.1f}{-100 * f['p5']:>8.1f}{-100 * f['worst']:>8.1f}"
              + f"{v['encoder_runs']:>3}e{v['tracker_runs']}t")
    if up:
        keys = [r["path"] if r["robot"] == "kr6" else r["robot"] for r in first["rows"]]
        print(f"{'self-trained (bound)':<{width}}" + "".join(f"{-100 * up[k]['reduction']:>8.1f}" if k in up else
                                                       f"{'-':>8}" for k in keys))
    print("figures in % (negative = smaller error); runs: encoder (e) and tracker (t) runs of the training; "
          f"whole benchmark {result['wall_s']:.0f} s (shared machine)")


if __name__ == "__main__":  # pragma: no cover - use python -m benchmarks generalisation
    raise SystemExit("run from the repo root: python -m benchmarks generalisation")
