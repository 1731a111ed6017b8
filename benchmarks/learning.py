"""Learning per run: flexpath's training against the textbook P-type ILC, same twin and path.

``python -m benchmarks ilc_baseline [--ilc-runs 10] [--ilc-gains 0.25,0.5,0.75,1] [--ilc-cycle-ms 12]``

Both learners start from the standard controller (``q_c = q_d``) on a twin
``TwinPlant("kr6", seed=SEED)`` along ``reference`` (12 ms, or 4 ms with
``--ilc-cycle-ms 4``: the ILC's default leads then scale to the same times,
2–4 cycles of 12 ms = 6–12 cycles of 4 ms) and get what
flexpath's external mode gets: the encoders of every run and the tracker (after
the same static calibration).

* **flexpath** — :func:`flexpath.training.driver.train` in external mode with the
  default :class:`TrainSettings` (exactly what ``flexpath train`` runs, seeded
  like :func:`train_twin`).  It measures with the tracker once (plus once for
  the final Δx check) and otherwise uses clean encoder runs (only the first,
  measured run carries excitation).
* **flexpath path mode** — :func:`flexpath.training.refine.refine` continuing
  from that training result on the same twin (encoder runs only, Δx carried
  from training's final measured check); the commands of each of its runs
  are evaluated like the ILC's.
* **P-type ILC** — :func:`flexpath.studies.ilc.p_type_ilc`, external
  measurement: the tracker on **every** run (normal to the motion) plus the
  encoders (along the motion and in the joint directions the tracker does not
  see).  Three families, each scanned over the gains ``--ilc-gains``:

  - ``plain`` — the textbook law ``Δq ← Δq + L ê(k + 1)`` (shift = the
    relative degree of one cycle);
  - ``lead`` — the same with a longer shift ``λ`` ∈ ``--ilc-leads`` (phase-lead ILC);
  - ``lead+Q`` — plus the zero-phase Q-filter at ``--ilc-q-hz``.

  The scan picks per family the setting that reaches −68 % in the fewest runs
  (then the lowest final error) **on the true arm error of its own training
  runs** — the gain is tuned on the test itself, with the twin's truth, which
  favours the baseline.  flexpath is not tuned here (its defaults).
  An encoder-only ILC (the information of flexpath's internal mode) with the
  best ``lead+Q`` setting is shown for reference.

Evaluation ("error after n runs"): the controller flexpath fitted after it had
used ``n`` robot runs, and the ILC's commands learned from ``n`` runs, each run
once on a separate evaluation twin (``seed = SEED + 1000``, a fresh plant for
every evaluation, so every candidate sees the same scatter); ``desired − arm``
rms (Table-1 metric, the twin's true arm), relative to the standard
controller on the same evaluation twin.  Evaluation runs are not counted as
learning runs.  flexpath's per-iteration controllers are taken from the
driver as it fits them (the benchmark wraps ``flexpath.training.driver.learn_step``
for the duration of the call and records the controller of every step it
returns); the driver's final choice (``TrainResult.controller``) is evaluated
too.

``runs`` counts every robot run a learner used (encoder and tracker);
``tracker runs`` the tracker ones (the costly ones on a real cell).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from flexpath.conventions import CYCLE_S, DEG_TO_RAD

PAPER_REDUCTION = 0.68
_EVAL_SEED_OFFSET = 1000
GAINS = (0.25, 0.5, 0.75, 1.0)
LEADS = (2, 3, 4)
Q_HZ = 8.0


def _floats(s: str) -> tuple[float, ...]:
    return tuple(float(v) for v in s.split(","))


def add_arguments(group: argparse._ArgumentGroup) -> None:
    group.add_argument("--ilc-runs", type=int, default=None, metavar="R",
                       help="ILC runs per setting (default 10, --quick 6)")
    group.add_argument("--ilc-gains", type=_floats, default=None, metavar="L,L,...",
                       help=f"learning gains scanned (default {','.join(map(str, GAINS))}; --quick 0.5,1)")
    group.add_argument("--ilc-leads", type=lambda s: tuple(int(v) for v in s.split(",")), default=None,
                       metavar="λ,λ,...", help=f"shifts of the lead families, cycles (default "
                       f"{','.join(map(str, LEADS))}; --quick 3)")
    group.add_argument("--ilc-q-hz", type=float, default=Q_HZ, metavar="HZ",
                       help=f"cut-off of the zero-phase Q-filter (default {Q_HZ:g} Hz)")
    group.add_argument("--ilc-path", default="reference", help="path to learn (default reference)")
    group.add_argument("--ilc-cycle-ms", type=float, default=12.0, choices=[4.0, 12.0],
                       help="command cycle, ms (default 12; at 4 ms the default leads scale by 3)")


# --------------------------------------------------------------------------
# evaluation on a separate twin
# --------------------------------------------------------------------------


class _Evaluator:
    """Runs commands on a fresh evaluation twin (same seed every time): desired−arm rms, mm."""

    def __init__(self, path, seed: int):
        self.path, self.seed = path, seed
        self.standard = self.rms(path.q)

    def rms(self, q_command: np.ndarray) -> float:
        from flexpath.evaluate.metrics import path_metrics
        from flexpath.twin.plant import TwinPlant

        plant = TwinPlant("kr6", cycle_s=self.path.cycle_s, seed=self.seed)
        return float(path_metrics(plant.run(self.path, q_command)).desired_arm.rms_mm)

    def reduction(self, rms: float) -> float:
        return 1.0 - rms / self.standard


def _first_reaching(curve: list[dict], key: str = "runs") -> int | None:
    """``key`` of the first point of ``curve`` at or beyond the paper's reduction (None: never)."""
    for p in curve:
        if p["reduction"] >= PAPER_REDUCTION:
            return p[key]
    return None


def _reaching_for_good(curve: list[dict]) -> int | None:
    """Runs from which on every later point of ``curve`` stays at or beyond the paper's reduction."""
    out = None
    for p in reversed(curve):
        if p["reduction"] < PAPER_REDUCTION:
            break
        out = p["runs"]
    return out


# --------------------------------------------------------------------------
# flexpath
# --------------------------------------------------------------------------


def _flexpath(path, seed: int, ev: _Evaluator) -> dict:
    from flexpath.training import driver as train_mod
    from flexpath.training.settings import TrainSettings
    from flexpath.twin.plant import TwinPlant

    if not hasattr(train_mod, "learn_step"):
        raise RuntimeError("flexpath.training.driver has no learn_step any more; update benchmarks/learning.py "
                           "to record the controller of each iteration another way")
    plant = TwinPlant("kr6", cycle_s=path.cycle_s, seed=seed)
    settings = TrainSettings(mode="external")
    fitted = []
    original = train_mod.learn_step

    def recording(*args, **kwargs):
        step = original(*args, **kwargs)
        fitted.append(step.controller)
        return step

    t0 = time.perf_counter()
    train_mod.learn_step = recording
    try:
        # as train_twin: the twin's tracker calibration gives the static compensation (before 2026-12-22
        # the benchmark left it out, so its flexpath column was train_twin's without it)
        res = train_mod.train(plant, path, plant.nominal_model, settings=settings,
                              rng=np.random.default_rng([seed, 1]), robot_name=plant.params.name,
                              calibration=train_mod.twin_calibration(plant, settings))
    finally:
        train_mod.learn_step = original
    wall = time.perf_counter() - t0
    if len(fitted) != len(res.history):
        raise RuntimeError(f"recorded {len(fitted)} controllers for {len(res.history)} iterations; the training "
                           "driver changed, update benchmarks/learning.py")
    limits = plant.params.limits
    corr = settings.correction_limit_deg * DEG_TO_RAD

    def point(runs: int, tracker: int, ctrl, what: str) -> dict:
        q_c = path.q if ctrl is None else ctrl.apply(path.q, limits=limits, correction_limit_rad=corr,
                                                     kinematics=plant.nominal_model)
        rms = ev.rms(q_c)
        return {"runs": runs, "tracker_runs": tracker, "rms_mm": rms, "reduction": ev.reduction(rms), "what": what}

    curve = [point(0, 0, None, "standard")]
    for info, ctrl in zip(res.history, fitted):
        curve.append(point(info.encoder_runs + info.tracker_runs, info.tracker_runs, ctrl,
                           f"fitted in iteration {info.iteration}"))
    final = point(res.encoder_runs + res.tracker_runs, res.tracker_runs, res.controller, "final (driver's choice)")
    # path mode continues from the training result on the same twin: encoder runs only
    from flexpath.training.refine import refine

    ran: list[np.ndarray] = []

    class _Recording:
        cycle_s, name = plant.cycle_s, plant.params.name

        def run(self, path_, q_command=None, *, external=False):
            ran.append(np.asarray(q_command, float))
            return plant.run(path_, q_command, external=external)

    t0 = time.perf_counter()
    pm = refine(_Recording(), path, plant.nominal_model, res)
    pm_wall = time.perf_counter() - t0
    n0 = res.encoder_runs + res.tracker_runs

    def cmd_point(runs: int, q_c: np.ndarray, what: str) -> dict:
        rms = ev.rms(q_c)
        return {"runs": runs, "tracker_runs": res.tracker_runs, "rms_mm": rms, "reduction": ev.reduction(rms),
                "what": what}

    # the commands of path-mode run k were learned from the n0 + k − 1 runs before it
    pm_curve = [cmd_point(n0 + k - 1, q, f"path mode, commands of run {k}") for k, q in enumerate(ran, start=1)]
    pm_final = cmd_point(n0 + pm.encoder_runs, path.q + pm.commands.corrections, f"path mode final ({pm.stop})")
    if not pm_curve or pm_curve[-1]["runs"] != pm_final["runs"]:
        pm_curve.append(pm_final)
    path_mode = {"curve": pm_curve, "final": pm_final, "stop": pm.stop, "runs_in_all": pm.runs_in_all,
                 "history": [h.to_dict() for h in pm.history], "wall_s": pm_wall,
                 "best_reduction": max(p["reduction"] for p in pm_curve)}
    return {"curve": curve, "final": final, "path_mode": path_mode, "converged": res.converged,
            "rolled_back": res.rolled_back,
            "messages": list(res.messages), "seconds": res.seconds, "wall_s": wall,
            "runs_to_68pct": _first_reaching(curve), "tracker_runs_to_68pct": _first_reaching(curve, "tracker_runs"),
            "runs_to_68pct_for_good": _reaching_for_good(curve + [final]),
            "best_reduction": max(p["reduction"] for p in curve + [final])}


# --------------------------------------------------------------------------
# P-type ILC
# --------------------------------------------------------------------------


def _ilc_train(path, seed: int, *, gain: float, lead: int, q_hz: float | None, runs: int,
               measurement: str = "external") -> dict:
    from flexpath.studies.ilc import p_type_ilc
    from flexpath.twin.dynamics import SimulationError
    from flexpath.twin.plant import TwinPlant

    plant = TwinPlant("kr6", cycle_s=path.cycle_s, seed=seed)
    t0 = time.perf_counter()
    try:
        res = p_type_ilc(plant, path, plant.nominal_model, gain=gain, runs=runs, lead=lead, q_filter_hz=q_hz,
                         measurement=measurement)
    except SimulationError as exc:
        return {"gain": gain, "lead": lead, "q_filter_hz": q_hz, "measurement": measurement, "diverged": str(exc),
                "train_rms_mm": [], "result": None, "wall_s": time.perf_counter() - t0}
    return {"gain": gain, "lead": lead, "q_filter_hz": q_hz, "measurement": measurement, "diverged": None,
            "train_rms_mm": res.history.tolist(), "result": res, "wall_s": time.perf_counter() - t0}


def _score(entry: dict) -> tuple:
    """Sort key: reaches −68 % (on its own runs' truth) in fewest runs, then lowest final error."""
    h = entry["train_rms_mm"]
    if not h:
        return (math.inf, math.inf)
    hit = next((j for j, v in enumerate(h) if 1 - v / h[0] >= PAPER_REDUCTION), None)
    return (math.inf if hit is None else hit, h[-1])


def _ilc_curve(entry: dict, ev: _Evaluator) -> list[dict]:
    res = entry["result"]
    external = entry["measurement"] == "external"
    cmds = list(res.commands[1:]) + [res.q_command]  # learned from 1 … R runs
    curve = [{"runs": 0, "tracker_runs": 0, "rms_mm": ev.standard, "reduction": 0.0}]
    for n, q_c in enumerate(cmds, start=1):
        rms = ev.rms(q_c)
        curve.append({"runs": n, "tracker_runs": n if external else 0, "rms_mm": rms,
                      "reduction": ev.reduction(rms)})
    return curve


def run(args: argparse.Namespace) -> dict:
    """Run the benchmark; return the JSON-serialisable result (see module doc)."""
    from flexpath.paths import load_path
    from flexpath.twin.plant import TwinPlant

    quick = args.quick
    runs = getattr(args, "ilc_runs", None) or (6 if quick else 10)
    gains = getattr(args, "ilc_gains", None) or ((0.5, 1.0) if quick else GAINS)
    cycle_s = getattr(args, "ilc_cycle_ms", 12.0) * 1e-3
    scale = int(round(CYCLE_S / cycle_s))  # the default leads are 12 ms cycles
    leads = getattr(args, "ilc_leads", None) or tuple(lam * scale for lam in ((3,) if quick else LEADS))
    q_hz = getattr(args, "ilc_q_hz", Q_HZ)
    path_name = getattr(args, "ilc_path", "reference")
    seed = args.seed
    path = load_path(path_name, TwinPlant("kr6", cycle_s=cycle_s, seed=seed).nominal_model, cycle_s=cycle_s)
    ev = _Evaluator(path, seed + _EVAL_SEED_OFFSET)

    print("  flexpath training", flush=True)
    fp = _flexpath(path, seed, ev)

    families = {"plain": [(g, 1, None) for g in gains],
                "lead": [(g, lam, None) for lam in leads for g in gains],
                "lead+Q": [(g, lam, q_hz) for lam in leads for g in gains]}
    scan: list[dict] = []
    best: dict[str, dict] = {}
    for fam, settings in families.items():
        print(f"  ILC scan {fam}: {len(settings)} settings x {runs} runs", flush=True)
        entries = []
        for gain, lead, qf in settings:
            e = _ilc_train(path, seed, gain=gain, lead=lead, q_hz=qf, runs=runs)
            e["family"] = fam
            entries.append(e)
        scan += entries
        best[fam] = min(entries, key=_score)
    print("  ILC evaluation of the best settings", flush=True)
    ilc: dict[str, dict] = {}
    for fam, e in best.items():
        if e["result"] is None:
            ilc[fam] = {"gain": e["gain"], "lead": e["lead"], "q_filter_hz": e["q_filter_hz"], "curve": [],
                        "runs_to_68pct": None, "tracker_runs_to_68pct": None, "runs_to_68pct_for_good": None,
                        "best_reduction": None}
            continue
        curve = _ilc_curve(e, ev)
        ilc[fam] = {"gain": e["gain"], "lead": e["lead"], "q_filter_hz": e["q_filter_hz"], "curve": curve,
                    "train_rms_mm": e["train_rms_mm"], "runs_to_68pct": _first_reaching(curve),
                    "tracker_runs_to_68pct": _first_reaching(curve, "tracker_runs"),
                    "runs_to_68pct_for_good": _reaching_for_good(curve),
                    "best_reduction": max(p["reduction"] for p in curve)}
    bq = best["lead+Q"]
    enc = _ilc_train(path, seed, gain=bq["gain"], lead=bq["lead"], q_hz=bq["q_filter_hz"], runs=runs,
                     measurement="encoder")
    if enc["result"] is not None:
        curve = _ilc_curve(enc, ev)
        ilc["encoder lead+Q"] = {"gain": enc["gain"], "lead": enc["lead"], "q_filter_hz": enc["q_filter_hz"],
                                 "curve": curve, "train_rms_mm": enc["train_rms_mm"],
                                 "runs_to_68pct": _first_reaching(curve), "tracker_runs_to_68pct": None,
                                 "runs_to_68pct_for_good": _reaching_for_good(curve),
                                 "best_reduction": max(p["reduction"] for p in curve)}

    p_plain = ilc["plain"]["runs_to_68pct"]
    f_runs = fp["runs_to_68pct"]
    met = None if (f_runs is None and p_plain is None) else (
        f_runs is not None and (p_plain is None or f_runs < p_plain))
    return {
        "path": path.name,
        "cycle_ms": path.cycle_s * 1e3,
        "standard_rms_mm": ev.standard,
        "paper_reduction": PAPER_REDUCTION,
        "runs_to_68pct_flexpath": f_runs,
        "tracker_runs_to_68pct_flexpath": fp["tracker_runs_to_68pct"],
        "runs_to_68pct_p_type": p_plain,
        "runs_to_68pct_p_type_lead": ilc["lead"]["runs_to_68pct"],
        "runs_to_68pct_p_type_lead_q": ilc["lead+Q"]["runs_to_68pct"],
        "runs_to_68pct_for_good_flexpath": fp["runs_to_68pct_for_good"],
        "runs_to_68pct_for_good_p_type": ilc["plain"]["runs_to_68pct_for_good"],
        "runs_to_68pct_for_good_p_type_lead_q": ilc["lead+Q"]["runs_to_68pct_for_good"],
        "final_reduction_flexpath": fp["final"]["reduction"],
        "final_reduction_path_mode": fp["path_mode"]["final"]["reduction"],
        "runs_path_mode": fp["path_mode"]["final"]["runs"],
        "best_reduction_flexpath": fp["best_reduction"],
        "best_reduction_p_type": ilc["plain"]["best_reduction"],
        "best_reduction_p_type_lead_q": ilc["lead+Q"]["best_reduction"],
        "flexpath": fp,
        "ilc": ilc,
        "scan": [{k: v for k, v in e.items() if k != "result"} for e in scan],
        "settings": {"runs": runs, "gains": list(gains), "leads": list(leads), "q_filter_hz": q_hz,
                     "train_seed": seed, "eval_seed": seed + _EVAL_SEED_OFFSET},
        "targets": {"flexpath_fewer_runs_to_68pct_than_p_type": True},
        "targets_met": {"flexpath_fewer_runs_to_68pct_than_p_type": met},
    }


def _fmt(value, spec: str) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return format(value, spec)


def print_table(result: dict) -> None:
    """Print the learning curves, the scan and the headline figures."""
    fp, ilc = result["flexpath"], result["ilc"]
    print(f"Learning per run on {result['path']!r} at {result.get('cycle_ms', 12.0):g} ms: desired-arm rms on the "
          "evaluation twin, standard "
          f"{result['standard_rms_mm']:.3f} mm (reduction vs standard in brackets)")
    cols = ([("flexpath", fp["curve"]), ("flexpath path mode", fp["path_mode"]["curve"])]
            + [(f"ILC {k}", v["curve"]) for k, v in ilc.items()])
    n_max = max(max((p["runs"] for p in c), default=0) for _, c in cols)
    header = f"{'runs':>4} " + " ".join(f"{name:>19}" for name, _ in cols)
    print(header)
    print("-" * len(header))
    for n in range(n_max + 1):
        cells = []
        for _, curve in cols:
            p = next((q for q in curve if q["runs"] == n), None)
            cells.append(f"{'':>19}" if p is None else
                         f"{p['rms_mm']:>7.3f} ({100 * p['reduction']:>4.0f}%) t{p['tracker_runs']:<2}")
        print(f"{n:>4} " + " ".join(cells))
    f = fp["final"]
    print(f"flexpath final controller (driver's choice, {f['runs']} runs, {f['tracker_runs']} tracker): "
          f"{f['rms_mm']:.3f} mm ({100 * f['reduction']:.0f} %); converged {fp['converged']}, "
          f"rolled back {fp['rolled_back']}")
    pmf = fp["path_mode"]["final"]
    print(f"flexpath path mode (continues the training on encoder runs, {pmf['runs']} runs, "
          f"{pmf['tracker_runs']} tracker): {pmf['rms_mm']:.3f} mm ({100 * pmf['reduction']:.0f} %), "
          f"stop: {fp['path_mode']['stop']}")
    print("t<n> = tracker runs used so far")
    print("\nILC settings chosen (scan on the true error of the ILC's own runs):")
    for k, v in ilc.items():
        best_pct = None if v["best_reduction"] is None else 100 * v["best_reduction"]
        print(f"  {k:<15} gain {v['gain']:<5g} lead {v['lead']} Q {_fmt(v['q_filter_hz'], 'g'):>3} Hz: "
              f"runs to -68 % {_fmt(v['runs_to_68pct'], 'd')} (for good from {_fmt(v['runs_to_68pct_for_good'], 'd')}), "
              f"best {_fmt(best_pct, '.0f')} %")
    print("\nScan (true desired-arm rms of each ILC run, mm):")
    for e in result["scan"]:
        tag = f"{e['family']:<7} L={e['gain']:<5g} lead={e['lead']} Q={_fmt(e['q_filter_hz'], 'g'):>3}"
        if e["diverged"]:
            print(f"  {tag}: simulation diverged ({e['diverged'][:60]})")
        else:
            print(f"  {tag}: " + " ".join(f"{v:.3f}" for v in e["train_rms_mm"]))
    met = result["targets_met"]["flexpath_fewer_runs_to_68pct_than_p_type"]
    print(f"\nruns to -68 %: flexpath {_fmt(result['runs_to_68pct_flexpath'], 'd')} "
          f"(tracker {_fmt(result['tracker_runs_to_68pct_flexpath'], 'd')}), plain P-type "
          f"{_fmt(result['runs_to_68pct_p_type'], 'd')}, lead {_fmt(result['runs_to_68pct_p_type_lead'], 'd')}, "
          f"lead+Q {_fmt(result['runs_to_68pct_p_type_lead_q'], 'd')} (every ILC run is a tracker run); "
          f"'-' = not reached")
    print(f"runs from which on -68 % holds: flexpath {_fmt(result['runs_to_68pct_for_good_flexpath'], 'd')} "
          f"(final controller {100 * result['final_reduction_flexpath']:.0f} %), plain P-type "
          f"{_fmt(result['runs_to_68pct_for_good_p_type'], 'd')}, lead+Q "
          f"{_fmt(result['runs_to_68pct_for_good_p_type_lead_q'], 'd')}")
    print(f"target (flexpath fewer runs than the plain P-type ILC): {met}")


if __name__ == "__main__":  # pragma: no cover - use python -m benchmarks ilc_baseline
    raise SystemExit("run from the repo root: python -m benchmarks ilc_baseline")
