"""A twin that is not a mirror: the learned controller on physics the learner does not assume.

``python -m benchmarks robustness [--robustness-rows NAME,NAME,…] [--robustness-seed 0] [--no-file-loop] [--quick]``

Each row switches on one piece of the twin's optional physics
(:data:`SWITCHES`, the keys documented in ``robot/data/kr6.toml``) on the
plain twin ``kr6:physics=plain`` (the ``kr6`` with all of them off) —
``RobotParams.updated`` — or all of them at once (``all``: the default
``kr6``, on which they are all on; ``all+wrist_coupling`` and the like: the
default ``kr6`` with a switch that is off in it, :func:`parts`), then does what ``flexpath train --robot kr6
--path reference --mode external`` and ``flexpath evaluate`` do:
:func:`flexpath.studies.twin.train_twin` with the default settings (12 ms,
seed ``S``, default 0) and :func:`flexpath.studies.compare.compare` on
``reference`` (seed ``S``, the CLI's default).  Per row: desired−arm rms
(normal to the motion, mm) of the standard and of the learned controller,
the reduction, and the twin's speed — real-time factor (simulated s / CPU s)
of one :meth:`TwinPlant.simulate` of ``reference`` (steady state, best of
``--repeats``).

The one-tick measurement delay (``controller.measurement_delay_ticks = 1``)
is not a row: with the KR6's velocity-loop tuning it makes the A1/A2 servo
loops unstable, and :func:`flexpath.robot.stability.check_dynamics` refuses
the robot (the row ``delay_refused`` reports that check).  ``--quick``: the
``baseline`` and ``all`` rows only.

The row ``mujoco`` does the same on the second plant, written independently on
another engine (:class:`flexpath.twin.mujoco_plant.MujocoPlant`: its own
stiffening gear with hysteresis, its own servo with 70 % velocity feedforward
and a tick of delay): the training driver (:func:`flexpath.training.driver.train`,
the default settings, its calibration) on a MuJoCo plant of seed ``S``, and the
standard and the learned commands on a fresh MuJoCo plant of seed ``S + 100``.
The rows ``mujoco_<without>`` (:data:`MUJOCO_ROWS`) take one piece of that cell's
own physics out (its :class:`~flexpath.twin.mujoco_plant.MujocoCellParams`), so
that its row says what the piece costs; ``mujoco_plain`` takes all of them out.

Through the files (the columns "file loop"; off with ``--no-file-loop``): every
row again as ``examples/file_loop.sh`` does it, on the same cell — the CLI's
``export``, ``calibrate``, ``import`` and ``train`` (in this process, the user's
robot file the stock ``kr6``: the cell's physics are not in it), the cell's own
joint log and tracker export in between (what ``flexpath simulate --commands
… [--engine mujoco]`` writes, from :meth:`TwinPlant.logs` or :meth:`MujocoPlant.logs`
of the row's plant, seed ``S + 11``), two encoder rounds, judged like ``flexpath
evaluate --seed 5`` on a fresh plant of seed ``S + 5``.  The issue's goal: the
file loop within 3 points of direct training.
"""

from __future__ import annotations

import argparse
import tempfile
import time

#: Row name -> (changes to the kr6's tables, what it is).  Values: see robot/data/kr6.toml.
SWITCHES: dict[str, tuple[dict, str]] = {
    "baseline": ({}, "the plain twin, kr6:physics=plain (every switch off)"),
    "stiffening_gear": ({"joints": {"stiffness_ratio": 2.0,
                                    "stiffness_knee_torque": [140.0, 180.0, 90.0, 15.0, 13.0, 8.0]}},
                        "harmonic-drive-like gear: K rises 2× from zero to high torque, knee at 10 % of τ_max"),
    "velocity_feedforward": ({"controller": {"velocity_feedforward": [0.5] * 6}},
                             "servo's own velocity feedforward, 50 % of the interpolated speed"),
    "velocity_filter": ({"controller": {"velocity_filter_hz": 250.0}},
                        "first-order filter on the measured motor velocity, 250 Hz"),
    "stribeck": ({"joints": {"static_friction": [27.0, 33.0, 21.0, 4.5, 3.75, 1.8],
                             "stribeck_velocity": [0.02] * 6}},
                 "Stribeck friction: F_s = 1.5 F_c, v_s = 0.02 rad/s"),
    "acceleration_feedforward": ({"controller": {"acceleration_feedforward": [0.5] * 6}},
                                 "servo's torque pre-control, 50 % of J_tune × the reference's acceleration"),
    "gear_hysteresis": ({"joints": {"gear_hysteresis_torque": [14.0, 18.0, 9.0, 1.5, 1.3, 0.8]}},
                        "gear hysteresis: H tanh(δ̇/ε_h) inside the gear, H ≈ 1 % of τ_max"),
    "lookahead_interpolation": ({"controller": {"interpolation": "cubic_lookahead"}},
                                "fine interpolation with one command of look-ahead: C¹ cubic, one cycle later"),
    # off in the default kr6 (not in ALL): kr6.toml's commented examples; the wrist coupling is on in it
    "rv_main_axes": ({"joints": {"stiffness_ratio": [2.79, 4.16, 6.58, 2.0, 2.0, 2.0],
                                 "stiffness_knee_torque": [16.8, 21.6, 10.8, 15.0, 13.0, 8.0]}},
                     "RV main axes (1 arcmin lost motion within ±3 % of rated torque), harmonic-drive wrist"),
    "wrist_coupling": ({"joints": {"wrist_coupling": [-0.0111, 0.0124, 0.0111]}},
                       "KUKA wrist motor coupling [c45, c46, c56], compensated exactly by the controller"),
    "wrist_coupling_error": ({"joints": {"wrist_coupling": [-0.0111, 0.0124, 0.0111], "wrist_coupling_error": 0.02}},
                             "the wrist coupling with the true robot's 2 % off the controller's"),
}
#: the default kr6's switches (the rows rv_main_axes and wrist_coupling_error are off in it, not here)
ALL = ("stiffening_gear", "velocity_feedforward", "velocity_filter", "stribeck", "acceleration_feedforward",
       "gear_hysteresis", "lookahead_interpolation", "wrist_coupling")

#: MuJoCo rows: name -> (MujocoCellParams changes, what the row takes out of the cell).
MUJOCO_ROWS: dict[str, tuple[dict, str]] = {
    "mujoco": ({}, "the second plant (MuJoCo), its own gear, hysteresis and servo"),
    "mujoco_linear_gear": ({"stiffness_low": 1.0, "stiffness_rise": 1.0},
                           "MuJoCo, its gears linear at the robot file's stiffness"),
    "mujoco_no_hysteresis": ({"hysteresis_fraction": 0.0}, "MuJoCo without the gears' hysteresis"),
    "mujoco_no_feedforward": ({"velocity_feedforward": 0.0}, "MuJoCo, its servo without velocity feedforward"),
    "mujoco_no_delay": ({"delay_ticks": 0}, "MuJoCo, its servo without the tick of delay"),
}
MUJOCO_ROWS["mujoco_plain"] = ({k: v for ch, _ in list(MUJOCO_ROWS.values())[1:] for k, v in ch.items()},
                               "MuJoCo with all four taken out")

#: Encoder rounds of the file loop (``examples/file_loop.sh``'s default).
FILE_ROUNDS = 2


def add_arguments(group: argparse._ArgumentGroup) -> None:
    group.add_argument("--robustness-rows", default=None, metavar="R1,R2,…",
                       help=f"rows to run (default: all): {', '.join([*SWITCHES, 'all', 'mujoco'])}; "
                            "A+B joins switches, e.g. all+wrist_coupling (the default kr6 with the coupling)")
    group.add_argument("--robustness-seed", type=int, default=0, metavar="S",
                       help="seed of training and evaluation (default 0)")
    group.add_argument("--no-file-loop", action="store_true",
                       help="robustness: direct training only (leave out the file-loop columns)")


def parts(name: str) -> list[str]:
    """The switches of a row: ``all`` = :data:`ALL`; ``A+B`` = both (later parts win), e.g. ``all+wrist_coupling``."""
    out: list[str] = []
    for part in name.split("+"):
        out += list(ALL) if part == "all" else [part]
    return out


def changes(name: str) -> dict:
    """The ``RobotParams.updated`` changes of a row (``all``: every switch; ``all+X``: the default kr6 and X)."""
    out: dict = {}
    for part in parts(name):
        for sec, kv in SWITCHES[part][0].items():
            out.setdefault(sec, {}).update(kv)
    return out


def _what(name: str) -> str:
    if name in SWITCHES:
        return SWITCHES[name][1]
    if name == "all":
        return "every switch above at once: the default kr6"
    return " + ".join("the default kr6" if p == "all" else SWITCHES[p][1] for p in name.split("+"))


def _speed(params, q, repeats: int) -> float:
    from flexpath.twin.plant import TwinPlant

    plant = TwinPlant(params, seed=0)
    plant.simulate(q)
    best = float("inf")
    for _ in range(repeats):
        c0 = time.process_time()
        plant.simulate(q)
        best = min(best, time.process_time() - c0)
    return q.shape[0] * plant.cycle_s / best


def _delay_check(base) -> dict:
    from flexpath.robot.model import RobotModel
    from flexpath.robot.stability import check_dynamics

    p = base.updated({"controller": {"measurement_delay_ticks": 1}})
    rep = check_dynamics(p, RobotModel.from_params(p))
    return {"row": "delay_refused", "ok": rep.ok, "servo_radius": list(rep.servo_radius),
            "first_problem": rep.problems[0] if rep.problems else ""}


def _row(name: str, base, seed: int, repeats: int) -> dict:
    from flexpath.studies.compare import compare
    from flexpath.studies.twin import train_twin

    params = base.updated(changes(name), name=f"kr6+{name}")
    t0 = time.perf_counter()
    res, path = train_twin(params, "reference", mode="external", seed=seed)
    c = compare(res.controller, params, path, seed=seed)
    std, ctl = c.standard.desired_arm, c.controller.desired_arm
    return {"row": name, "what": _what(name),
            "changes": changes(name), "standard_rms_mm": std.rms_mm, "learned_rms_mm": ctl.rms_mm,
            "standard_max_mm": std.max_mm, "learned_max_mm": ctl.max_mm,
            "reduction": float(c.reduction["desired_arm"]),
            "tracker_runs": res.tracker_runs, "encoder_runs": res.encoder_runs,
            "real_time_factor_cpu": _speed(params, path.q, repeats), "wall_s": time.perf_counter() - t0}


def _mujoco_row(seed: int, name: str = "mujoco") -> dict:
    import numpy as np

    from flexpath.evaluate.metrics import path_metrics
    from flexpath.paths import load_path
    from flexpath.training.driver import train, twin_calibration
    from flexpath.training.settings import TrainSettings
    from flexpath.twin.mujoco_plant import MujocoPlant

    t0 = time.perf_counter()
    cell = _mujoco_cell(name)
    plant = MujocoPlant("kr6", seed=seed, cell=cell)
    path = load_path("reference", plant.nominal_model, cycle_s=plant.cycle_s)
    s = TrainSettings(mode="external")
    res = train(plant, path, plant.nominal_model, settings=s, rng=np.random.default_rng([seed, 1]),
                robot_name=plant.name, calibration=twin_calibration(plant, s))
    q = res.controller.apply(path.q, limits=plant.nominal_model.limits, kinematics=plant.nominal_model)
    judge = MujocoPlant("kr6", seed=seed + 100, cell=cell)
    std, ctl = (path_metrics(judge.run(path, qc)).desired_arm for qc in (path.q, q))
    c0 = time.process_time()
    judge.run(path, path.q)
    rtf = path.n * path.cycle_s / (time.process_time() - c0)
    return {"row": name, "what": MUJOCO_ROWS[name][1],
            "changes": MUJOCO_ROWS[name][0], "standard_rms_mm": std.rms_mm, "learned_rms_mm": ctl.rms_mm,
            "standard_max_mm": std.max_mm, "learned_max_mm": ctl.max_mm,
            "reduction": 1.0 - ctl.rms_mm / std.rms_mm, "tracker_runs": res.tracker_runs,
            "encoder_runs": res.encoder_runs, "real_time_factor_cpu": rtf, "wall_s": time.perf_counter() - t0}


def _mujoco_cell(name: str):
    from dataclasses import replace

    from flexpath.twin.mujoco_plant import MujocoCellParams

    return replace(MujocoCellParams(), **MUJOCO_ROWS[name][0])


def _plant(name: str, base, seed: int):
    """The row's cell: the twin with the row's switches, or the MuJoCo cell with the row's changes."""
    from flexpath.twin.mujoco_plant import MujocoPlant
    from flexpath.twin.plant import TwinPlant

    if name in MUJOCO_ROWS:
        return MujocoPlant("kr6", seed=seed, cell=_mujoco_cell(name))
    return TwinPlant(base.updated(changes(name), name=f"kr6+{name}") if name != "baseline" else base, seed=seed)


def file_loop(name: str, base, seed: int, work, rounds: int = FILE_ROUNDS) -> dict:
    """``examples/file_loop.sh`` on the row's cell, in this process; the judged figures (see module doc)."""
    import contextlib
    import io
    from pathlib import Path as FilePath

    from flexpath.cell.logs import read_commands
    from flexpath.cli.main import main as flexpath
    from flexpath.controller.files import load_controller
    from flexpath.conventions import DEG_TO_RAD
    from flexpath.evaluate.metrics import path_metrics
    from flexpath.paths import load_path
    from flexpath.robot.derive import correction_limits_deg
    from flexpath.twin.files import write_twin_logs

    work = FilePath(work)
    work.mkdir(parents=True, exist_ok=True)
    f = {k: str(work / k) for k in ("cal.csv", "cal_j.csv", "cal_t.csv", "tracker.toml")}

    def cli(*argv: str) -> None:
        out = io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
            rc = flexpath([*argv, "--force", "--json", "-"])
        if rc != 0:
            raise RuntimeError(f"flexpath {' '.join(argv)} failed ({rc}): {out.getvalue()[-800:]}")

    cell = _plant(name, base, seed + 11)

    def robot_runs(commands: str, joints: str, tracker: str | None = None) -> None:
        # the cell: run the exported commands, write its joint log (and tracker export)
        logs = cell.logs(read_commands(commands).q_command, tracker=tracker is not None)
        write_twin_logs(logs, joints, tracker, overwrite=True)

    t0 = time.perf_counter()
    cli("export", "--standard", "--path", "calibration", "--out", f["cal.csv"])
    robot_runs(f["cal.csv"], f["cal_j.csv"], f["cal_t.csv"])
    cli("calibrate", "--tracker", f["cal_t.csv"], "--joints", f["cal_j.csv"], "--commands", f["cal.csv"],
        "--out", f["tracker.toml"])
    c0, j0, t0_, r0 = (str(work / n) for n in ("c0.csv", "j0.csv", "t0.csv", "run0.h5"))
    cli("export", "--standard", "--path", "reference", "--excitation", "--out", c0)
    robot_runs(c0, j0, t0_)
    cli("import", "--commands", c0, "--joints", j0, "--tracker", t0_, "--calibration", f["tracker.toml"], "--out", r0)
    records = [r0]
    cli("train", "--records", *records, "--mode", "external", "--calibration", f["tracker.toml"],
        "--out", str(work / "ctrl1.json"))
    for i in range(1, rounds + 1):
        ci, ji, ri = (str(work / f"{n}{i}.{e}") for n, e in (("c", "csv"), ("j", "csv"), ("run", "h5")))
        cli("export", "--controller", str(work / f"ctrl{i}.json"), "--path", "reference", "--out", ci)
        robot_runs(ci, ji)
        cli("import", "--commands", ci, "--joints", ji, "--out", ri)
        records.append(ri)
        cli("train", "--records", *records, "--mode", "external", "--calibration", f["tracker.toml"],
            "--out", str(work / f"ctrl{i + 1}.json"))
    ctrl = load_controller(work / f"ctrl{rounds + 1}.json")
    judge = _plant(name, base, seed + 5)
    path = load_path("reference", judge.nominal_model, cycle_s=ctrl.cycle_s)
    lim = correction_limits_deg(judge.params.nominal())
    q = ctrl.apply(path.q, limits=judge.params.limits, kinematics=judge.nominal_model,
                   correction_limit_rad=lim * DEG_TO_RAD)
    std, ctl = (path_metrics(judge.run(path, qc)).desired_arm for qc in (path.q, q))
    return {"standard_rms_mm": std.rms_mm, "learned_rms_mm": ctl.rms_mm, "reduction": 1.0 - ctl.rms_mm / std.rms_mm,
            "rounds": rounds, "wall_s": time.perf_counter() - t0}


def run(args: argparse.Namespace) -> dict:
    """Run the benchmark; return the JSON-serialisable result (see module doc)."""
    from flexpath.robot.params import load_robot

    every = [*SWITCHES, "all", *MUJOCO_ROWS]
    names = every if not args.robustness_rows else \
        [n.strip() for n in args.robustness_rows.split(",") if n.strip()]
    unknown = [n for n in names if n not in MUJOCO_ROWS and not all(p in SWITCHES or p == "all" for p in n.split("+"))]
    if unknown:
        raise ValueError(f"robustness rows {', '.join(unknown)} unknown; use {', '.join(every)}")
    if args.quick:
        names = [n for n in names if n in ("baseline", "all", "mujoco")]
    seed = args.robustness_seed
    base = load_robot("kr6:physics=plain")
    t0 = time.perf_counter()
    rows = []
    with tempfile.TemporaryDirectory(prefix="flexpath-robustness-") as tmp:
        for n in names:
            print(f"  {n}", flush=True)
            row = _mujoco_row(seed, n) if n in MUJOCO_ROWS else _row(n, base, seed, args.repeats)
            if not getattr(args, "no_file_loop", False):
                try:
                    row["file_loop"] = file_loop(n, base, seed, f"{tmp}/{n}")
                except RuntimeError as exc:  # a step the CLI refuses (a user would see the same message)
                    row["file_loop"] = {"error": str(exc)}
            rows.append(row)
    return {"trained_on": f"kr6, reference, 12 ms, seed {seed}, mode external", "evaluation_seed": seed,
            "rows": rows, "delay": _delay_check(base), "wall_s": time.perf_counter() - t0}


def print_table(result: dict) -> None:
    print(f"Trained on {result['trained_on']}; evaluated on reference at seed {result['evaluation_seed']}")
    print("desired−arm rms normal to the motion, mm; speed = simulated s / CPU s of one reference run")
    loop = any("file_loop" in r for r in result["rows"])
    w = max([26, *(len(r["row"]) for r in result["rows"])])
    print(f"{'':{w}s} {'direct training':^40s}" + (f" {'file loop':^30s}" if loop else ""))
    print(f"{'row':{w}s} {'standard':>9s} {'learned':>9s} {'reduction':>10s} {'× real time':>12s}  runs"
          + (f" {'standard':>9s} {'learned':>9s} {'reduction':>10s}  gap" if loop else ""))
    print("-" * (w + 52 + (38 if loop else 0)))
    for r in result["rows"]:
        line = (f"{r['row']:{w}s} {r['standard_rms_mm']:9.3f} {r['learned_rms_mm']:9.3f} "
                f"{-100 * r['reduction']:+9.1f}% {r['real_time_factor_cpu']:12.1f}  "
                f"{r['tracker_runs']}t {r['encoder_runs']}e")
        f = r.get("file_loop")
        if f and "error" in f:
            line += "  refused (see below)"
        elif f:
            line += (f" {f['standard_rms_mm']:9.3f} {f['learned_rms_mm']:9.3f} {-100 * f['reduction']:+9.1f}% "
                     f"{100 * (r['reduction'] - f['reduction']):+5.1f}")
        print(line)
    for r in result["rows"]:
        if "error" in r.get("file_loop", {}):
            print(f"{r['row']}, file loop: {r['file_loop']['error'].split(': ', 1)[-1][:400]}")
    if loop:
        print("gap: direct − file-loop reduction, points (the goal: within 3)")
    d = result["delay"]
    print(f"measurement_delay_ticks = 1: check_dynamics ok = {d['ok']}; {d['first_problem']}")
    print(f"whole benchmark {result['wall_s']:.0f} s")
