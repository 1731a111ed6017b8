"""Where the controller's error on its training path stops, and why (the trained-path floor).

``python -m benchmarks floor [--floor-cycles-ms 12,4] [--floor-path reference] [--quick]``

One training on the twin (``kr6``, external mode, default :class:`TrainSettings`,
seed ``--seed``), then, from the *same* runs, what each level could give on its own.
Every row is the true desired−arm rms of a run on the evaluation twin (seed 100,
another robot of the type's scatter), mm, and its reduction against the standard
controller there:

* ``controller``: the trained controller (Eq. 4 with the lever-arm schedule),
  on the training path, on ``circles`` and on ``kr6:variant=3`` (untrained);
* ``Level 2 once, …``: the commands of the controller plus *one* Level-2
  optimum (Eq. 3) computed from training's final measured check run — with
  training's own error terms (joint-space weight, along-track row, Δx low-passed
  at 4 Hz), with path mode's (error normal to the motion only, Δx at 10 Hz),
  and with path mode's but the twin's *true* Δx (what a perfect deformation
  model would give): Level 1's model and the Δx model against the optimum;
* ``path mode``: :func:`flexpath.training.refine.refine` from the training
  result (2 tracker runs, 6 encoder runs in all): what the encoder-only
  iterations add to the one Level-2 step;
* ``Eq. 4 fitted to path mode's commands``: the recursive Kalman fit of Eq. 4
  (scheduled) to the best commands known — how well the controller's structure
  represents them in joint space;
* ``Eq. 4 direct on the check run``: the coefficients of Eq. 4 that minimise
  the error *predicted* for the check run with path mode's terms
  (:func:`flexpath.method.direct.direct_feedforward`, training's ridge): the
  best the structure gives on the training path by the model;
* ``predicted``: the normal error the joint model predicts for the check run
  with the controller (``now``), with Level 2's ``q_c*`` of training's terms,
  with Eq. 4 fitted to ``q_c*`` by the Kalman filter alone, and with training's
  Level 3 (``direct``): the Kalman fit's residual in mm at the TCP.

Reading (README "Trained-path floor"): when the Level-2 rows sit far below the
controller and the Eq. 4 rows near it, the floor is the controller's structure,
not the model, Δx or the iterations.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np

EVAL_SEED = 100
OTHER = (("circles", "kr6", "circles"), ("variant 3", "kr6:variant=3", None))


def add_arguments(group: argparse._ArgumentGroup) -> None:
    group.add_argument("--floor-cycles-ms", default="12,4", metavar="MS[,MS]",
                       help="command cycles to decompose, ms (default 12,4; --quick 12)")
    group.add_argument("--floor-path", default="reference", metavar="P", help="training path (default reference)")


class _Commands:
    """Fixed commands with a controller's ``apply`` (to run them through :func:`compare`)."""

    def __init__(self, q: np.ndarray, cycle_s: float) -> None:
        self.q, self.cycle_s = q, cycle_s

    def apply(self, q_desired, **_) -> np.ndarray:
        return self.q


def _evaluate(ctrl, path, cycle_s: float, *, others: bool) -> dict:
    from flexpath.studies.compare import compare

    def one(robot, p):
        c = compare(ctrl, robot, p, seed=EVAL_SEED, cycle_s=cycle_s)
        return {"rms_mm": c.controller.desired_arm.rms_mm, "standard_mm": c.standard.desired_arm.rms_mm,
                "reduction": c.reduction["desired_arm"]}

    out = {"trained": one("kr6", path)}
    if others:
        for name, robot, p in OTHER:
            out[name] = one(robot, p or path)
    return out


def decompose(cycle_s: float, *, path_name: str = "reference", seed: int = 0) -> dict:
    """The floor decomposition at one cycle (module docstring); a JSON-serialisable dict."""
    from flexpath.conventions import DEG_TO_RAD, M_TO_MM
    from flexpath.evaluate.metrics import motion_frame, motion_mask
    from flexpath.training.driver import learn_step, train, twin_calibration
    from flexpath.training.errors import error_terms, measured_offset
    from flexpath.training.level3 import level3_direct, model_inverse, still_joints
    from flexpath.training.settings import TrainSettings
    from flexpath.controller.fit import fit_feedforward
    from flexpath.method.optimize import predict_error_change, solve_terms
    from flexpath.training.refine import RefineSettings, refine
    from flexpath.paths import load_path
    from flexpath.twin.plant import TwinPlant

    t0 = time.perf_counter()
    plant = TwinPlant("kr6", cycle_s=cycle_s, seed=seed)
    kin = plant.nominal_model
    path = load_path(path_name, kin, cycle_s=cycle_s)
    rng = np.random.default_rng([seed, 1])  # as train_twin
    # as train_twin: the device calibrated on the static poses first (the static compensation)
    res = train(plant, path, kin, settings=TrainSettings(), rng=rng, robot_name=plant.params.name,
                calibration=twin_calibration(plant, TrainSettings()))
    s = res.settings
    ctrl, chk = res.controller, res.check_record
    if chk is None:
        raise RuntimeError("training made no final measured check run; the decomposition needs it")
    mask = motion_mask(path.x, cycle_s)
    T_p = motion_frame(path.x, cycle_s)
    corr = s.correction_limit_deg * DEG_TO_RAD
    q_ctrl = ctrl.apply(path.q, limits=kin.limits, correction_limit_rad=corr, kinematics=kin)
    h = res.model.fir_taps()
    rows: list[dict] = []

    def row(name: str, ctrl_like, *, others: bool, **extra) -> None:
        rows.append({"case": name, **_evaluate(ctrl_like, path_name, cycle_s, others=others), **extra})

    def predicted(e0: np.ndarray, A0: np.ndarray, h0: np.ndarray, dq: np.ndarray) -> float:
        e = (e0 - predict_error_change(A0, h0, dq))[:, :2]
        ok = mask & np.all(np.isfinite(e), axis=1)
        return float(np.sqrt(np.mean(np.sum(e[ok] ** 2, axis=1)))) * M_TO_MM

    row("controller", ctrl, others=True, tracker_runs=res.tracker_runs, encoder_runs=res.encoder_runs)
    # ---- Level 2 once from the check run: its terms, Δx model, true Δx ----
    rs = RefineSettings()
    # path mode's terms as path mode takes them when it continues training (its arm model too), in the
    # units training used
    pm = rs.level2_settings(small_corrections=True)
    s_pm = replace(s, joint_weight=pm.joint_weight, along_track=pm.along_track, arm_model=pm.arm_model)
    dx10, comp10 = measured_offset(chk, kin, path, replace(s, offset_cutoff_hz=rs.offset_cutoff_hz))
    terms_pm = None
    for name, dx, comp, ss in (("Level 2 once, training's terms (Δx 4 Hz)", res.delta_x, res.compliance, s),
                               ("Level 2 once, path mode's terms (Δx 10 Hz)", dx10, comp10, s_pm),
                               ("Level 2 once, path mode's terms, true Δx", chk.x_arm - chk.x_motor, comp10, s_pm)):
        et = error_terms(path, kin, chk, h, settings=ss, delta_x=dx, compliance=comp, delta_x_q=chk.q_motor,
                         T_p=T_p, mask=mask)
        dq = solve_terms([(A, hh, np.where(np.isfinite(e), e, 0.0), et.weights) for A, hh, e in et.terms],
                         lam0=ss.lam0, lam1=ss.lam1)
        A0, h0, e0 = et.terms[0]
        row(name, _Commands(q_ctrl + dq, cycle_s), others=False, predicted_mm=predicted(e0, A0, h0, dq))
        if terms_pm is None and ss is s_pm:
            terms_pm = et
    # ---- path mode: the encoder-only iterations ----
    rr = refine(plant, path, kin, res, rng=rng, robot_name=plant.params.name)
    row("path mode", rr.commands, others=False, runs_in_all=rr.runs_in_all,
        seen_mm=[r.error_rms_mm for r in rr.history])
    # ---- Eq. 4's representation of the best commands ----
    q_best = path.q + rr.commands.corrections
    fit = fit_feedforward(path.q, q_best, n_d=s.n_d, cycle_s=cycle_s, mask=mask, scheduled=s.schedule,
                          kinematics=kin, prior=ctrl, gear_compliance=ctrl.gear_compliance, servo=ctrl.servo)
    row("Eq. 4 fitted to path mode's commands (Kalman filter)", fit, others=True,
        fit_rms_urad=[v * 1e6 for v in fit.model_quality["fit_rms_rad"]])
    weighted = [(np.sqrt(w) * A, hh, np.sqrt(w) * e)
                for (A, hh, e), w in zip(terms_pm.terms, terms_pm.level3_weights) if w > 0]
    # as training's Level 3: the still joints held, the model prior on the others
    still = still_joints(path.q, mask, s.model_inverse_below_deg)
    theta = level3_direct(s, path, kin, ctrl, weighted, ctrl.theta, mask, still,
                          model_inverse(s, h, res.compliance, still, cycle_s, ctrl.servo))
    direct = ctrl.with_theta(theta)
    q_dir = direct.apply(path.q, limits=kin.limits, correction_limit_rad=corr, kinematics=kin)
    A0, h0, e0 = terms_pm.terms[0]
    row("Eq. 4 direct on the check run (path mode's terms)", direct, others=True,
        predicted_mm=predicted(e0, A0, h0, q_dir - q_ctrl))
    # ---- the Kalman fit's residual: what training's next Level 3 would make of the check run ----
    st = learn_step(path, kin, chk, settings=s, q_ff=q_ctrl, model=res.model, delta_x=res.delta_x,
                    compliance=res.compliance, delta_x_q=res.delta_x_q, current=ctrl)
    et = error_terms(path, kin, chk, h, settings=s, delta_x=res.delta_x, compliance=res.compliance,
                     delta_x_q=res.delta_x_q, T_p=T_p, mask=mask)
    A0, h0, e0 = et.terms[0]
    kf = fit_feedforward(path.q, st.q_star, n_d=s.n_d, cycle_s=cycle_s, mask=mask, scheduled=s.schedule,
                         kinematics=kin, prior=ctrl, gear_compliance=ctrl.gear_compliance, servo=ctrl.servo)
    q_kf = kf.apply(path.q, limits=kin.limits, correction_limit_rad=corr, kinematics=kin)
    q_next = st.controller.apply(path.q, limits=kin.limits, correction_limit_rad=corr, kinematics=kin)
    pred = {"now": predicted(e0, A0, h0, 0 * q_ctrl), "q_star": predicted(e0, A0, h0, st.q_star - q_ctrl),
            "kalman_fit_of_q_star": predicted(e0, A0, h0, q_kf - q_ctrl),
            "direct": predicted(e0, A0, h0, q_next - q_ctrl)}
    return {"cycle_ms": cycle_s * 1e3, "n_s": s.n_s, "n_d": s.n_d, "path": path_name, "seed": seed,
            "eval_seed": EVAL_SEED, "rows": rows, "predicted_mm": pred, "wall_s": time.perf_counter() - t0}


def run(args: argparse.Namespace) -> dict:
    """Run the benchmark; return the JSON-serialisable result (see module doc)."""
    spec = "12" if args.quick and args.floor_cycles_ms == "12,4" else args.floor_cycles_ms
    out = []
    for ms in (float(v) for v in spec.split(",") if v.strip()):
        print(f"  {ms:g} ms", flush=True)
        out.append(decompose(ms / 1e3, path_name=args.floor_path, seed=args.seed))
    return {"cycles": out}


def _cell(d: dict | None) -> str:
    if d is None:
        return ""
    return f"{d['rms_mm']:.3f} ({-100 * d['reduction']:+.1f} %)"


def print_table(result: dict) -> None:
    for c in result["cycles"]:
        std = c["rows"][0]["trained"]["standard_mm"]
        print(f"\n{c['cycle_ms']:g} ms, n_s = {c['n_s']}, n_d = {c['n_d']}, trained on {c['path']} (seed {c['seed']}), "
              f"evaluated on seed {c['eval_seed']}; standard {std:.3f} mm desired−arm rms")
        print(f"| case | {c['path']} | circles | variant 3 |")
        print("|---|---|---|---|")
        for r in c["rows"]:
            print(f"| {r['case']} | {_cell(r['trained'])} | {_cell(r.get('circles'))} | {_cell(r.get('variant 3'))} |")
        p = c["predicted_mm"]
        print(f"predicted normal error of the check run, mm: controller {p['now']:.3f}, Level 2's q_c* "
              f"{p['q_star']:.3f}, Kalman fit of q_c* {p['kalman_fit_of_q_star']:.3f}, training's Level 3 "
              f"{p['direct']:.3f}  ({c['wall_s']:.0f} s)")
