"""The paper's experiment on the digital twin: Table 1 and Figures 7–9.

:func:`run_demo` trains three controllers on the twin, evaluates the eight
cases of Table 1 of Lange & Hirzinger (ICRA 1999) and writes a report
directory (:data:`DEMO_FILES`):

* ``results.json`` — the eight rows, the paper's rows, the reductions, the
  settings (seeds, cycle, version, training summaries, run times) and the
  numbers the report's text is made of;
* ``report.html`` — one self-contained page (images embedded);
* ``controller-universal.json`` (encoders only, internal mode),
  ``controller-explicit.json`` (tracker, trained on ``reference``),
  ``controller-explicit-circles.json`` (tracker, trained on ``circles``);
* ``figure3.png`` — the desired paths, coloured by speed;
* ``figure7.png`` — standard controller on the small circle: desired path,
  encoder TCP, arm TCP;
* ``figure8.png`` — the small circle, arm side: standard / universal /
  explicitly learned;
* ``figure9.png`` — the other robot: standard vs the first robot's controller;
* ``error_along_path.png`` — path error normal to the motion against time;
* ``learning.png`` — training error against learning iteration.

The eight cases (:data:`flexpath.report.table1.CASES`):

* ``reference`` on ``kr6``: standard; universal (trained on ``reference``,
  internal mode); explicitly learned (trained on ``reference``, external mode);
* ``circles`` on ``kr6``: standard; the explicitly learned controller of
  ``reference``; one explicitly learned for ``circles``;
* ``reference`` on ``kr6:variant=3`` (another robot of the same type,
  :data:`VARIANT_SEED`): standard; the explicitly learned controller of ``kr6``.

Seeds: with ``seed = S`` the three trainings run on twins seeded
``10 S + 1``, ``10 S + 2``, ``10 S + 3`` and every evaluation on a fresh twin
seeded ``10 S + 7`` (:func:`demo_seeds`), so no controller is evaluated on
the run-to-run scatter it was trained on.  The standard and the learned run
of one evaluation draw from one generator (:func:`flexpath.studies.compare`),
so each row can be reproduced with ``flexpath evaluate --controller FILE
--robot R --path P --seed 10S+7``.

Spread: by default training and evaluation are repeated with the base seeds
``S + 1 … S + 3`` (:data:`DEFAULT_REPEATS`; none with ``quick``); the report
gives the range of each reduction over the seeds next to the table, the rows
and figures are those of seed ``S``.

"arm" is the twin's true arm-side TCP (``Record.x_arm``, registered to the
robot frame as a calibration would be), not the noisy tracker estimate.
"""

from __future__ import annotations

import json
import logging
import os
import platform
import secrets
import shutil
import time
from dataclasses import dataclass
from pathlib import Path as FsPath
from typing import Any, Callable, Mapping

import numpy as np

from flexpath import __version__
from flexpath.conventions import CYCLE_S, M_TO_MM
from flexpath.evaluate.metrics import ErrorStats, PathMetrics, motion_frame, motion_mask, path_error
from flexpath.io import atomic_write_bytes
from flexpath.paths import load_path
from flexpath.report import figures as F
from flexpath.report import table1
from flexpath.report.figures import FIGURES, circle_lag_s, radial_deviation, synchronous_deviation
from flexpath.report.html import render_report
from flexpath.report.table1 import CASES, PAPER_TABLE1, QUANTITIES, DemoResult, DemoRow
from flexpath.robot.derive import learning_scales
from flexpath.robot.limits import limit_value
from flexpath.robot.params import load_robot
from flexpath.studies.compare import compare
from flexpath.studies.twin import train_twin
from flexpath.training.settings import TrainSettings
from flexpath.twin.plant import TwinPlant

log = logging.getLogger(__name__)

__all__ = [
    "VARIANT_SEED",
    "QUICK_ITERATIONS",
    "DEMO_FILES",
    "DemoProgress",
    "DemoRow",
    "DemoResult",
    "demo_seeds",
    "run_demo",
    "check_out_dir",
    "write_outputs",
]

#: Variant seed of "another robot of the same type" (``kr6:variant=3``).  Fixed in
#: advance (it is the example of ``flexpath evaluate --help``), not picked for its result.
VARIANT_SEED: int = 3

#: Training iterations (robot runs after the first) per controller with ``quick=True``.
QUICK_ITERATIONS: int = 4

#: Controllers the demo trains: name -> (training path, mode, seed offset).
TRAININGS: dict[str, tuple[str, str, int]] = {
    "universal": ("reference", "internal", 1),
    "explicit": ("reference", "external", 2),
    "explicit-circles": ("circles", "external", 3),
}

#: Seed offset of the evaluation twin.
EVAL_SEED_OFFSET: int = 7

#: Every file the demo writes, in the order it lists them.
DEMO_FILES: tuple[str, ...] = (
    "report.html",
    "results.json",
    *(f"controller-{name}.json" for name in TRAININGS),
    *FIGURES,
)

#: Repetitions with other seeds (training and evaluation) for the spread of the
#: results; ``quick=True`` makes none.
DEFAULT_REPEATS: int = 3

#: Steps reported to ``progress`` (the repetition step only when there are repeats).
STEPS: tuple[str, ...] = (
    "training the universal controller (reference, encoders only)",
    "training the explicitly learned controller (reference, tracker)",
    "training a controller for the other path (circles, tracker)",
    "evaluating on the reference path",
    "evaluating on the other path (circles)",
    "evaluating on another robot ({robot}:variant={v})",
    "repeating training and evaluation with {r} other seeds",
    "drawing the figures and writing the report",
)


@dataclass(frozen=True)
class DemoProgress:
    """What :func:`run_demo` is doing, passed to its ``progress`` callback.

    Attributes
    ----------
    step : int
        Current step, 1-based.
    n_steps : int
        Number of steps.
    description : str
        What the step does.
    done, total : float
        Progress within the step (``done / total`` in [0, 1]).
    """

    step: int
    n_steps: int
    description: str
    done: float
    total: float


def demo_seeds(seed: int) -> dict[str, int]:
    """Seeds of the twins: one per training and one for every evaluation.

    Returns
    -------
    dict
        ``{"universal": 10 S + 1, "explicit": 10 S + 2, "explicit-circles":
        10 S + 3, "evaluation": 10 S + 7}``.
    """
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    base = 10 * int(seed)
    out = {name: base + off for name, (_, _, off) in TRAININGS.items()}
    out["evaluation"] = base + EVAL_SEED_OFFSET
    return out


def _paper_rows() -> tuple[DemoRow, ...]:
    robots = {"reference path": "KR6/1", "other path": "KR6/1", "other robot": "another KR6/1"}
    paths = {"reference path": "reference", "other path": "other path", "other robot": "reference"}
    rows = []
    for c in CASES:
        vals = PAPER_TABLE1[c.case]
        rows.append(DemoRow(case=c.case, group=c.group, label=c.label, path=paths[c.group], robot=robots[c.group],
                            controller=c.controller, controller_file=None,
                            **{q: ErrorStats(*vals[q]) for q in QUANTITIES}))
    return tuple(rows)


# ----------------------------------------------------------------------------
# output directory
# ----------------------------------------------------------------------------


def check_out_dir(out_dir: str | os.PathLike[str], *, force: bool = False) -> FsPath:
    """Refuse an output directory that exists and is not empty (unless ``force``).

    Called before any work so that a refusal costs nothing and writes nothing.

    Raises
    ------
    FileExistsError
        ``out_dir`` is a non-empty directory and ``force`` is False.
    NotADirectoryError
        ``out_dir`` exists and is not a directory.
    """
    out = FsPath(out_dir)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"{out}: exists and is not a directory; choose another output directory")
    if out.is_dir() and not force:
        entries = sorted(p.name for p in out.iterdir())
        if entries:
            shown = ", ".join(entries[:4]) + (", …" if len(entries) > 4 else "")
            raise FileExistsError(
                f"{out}: directory exists and is not empty ({len(entries)} entries: {shown}); nothing was written. "
                "Choose another output directory, or pass force=True (--force) to replace the demo's files in it "
                "(other files are kept)"
            )
    return out


def write_outputs(out_dir: str | os.PathLike[str], files: Mapping[str, bytes], *,
                  force: bool = False) -> tuple[FsPath, ...]:
    """Write the demo's files into ``out_dir`` atomically.

    Parameters
    ----------
    out_dir : str or PathLike
        Target directory.
    files : mapping
        File name (no directories) → content.
    force : bool
        Allow a non-empty ``out_dir``: the named files are replaced one by one
        (each atomically), every other file in it is left alone.

    Returns
    -------
    tuple of pathlib.Path
        The files written.

    Raises
    ------
    FileExistsError
        ``out_dir`` is not empty and ``force`` is False; nothing is written.

    Notes
    -----
    A new or empty ``out_dir`` is filled as a whole: the files go into a
    hidden staging directory next to it, which is then renamed onto
    ``out_dir`` (``rename(2)`` replaces an empty directory), so the directory
    appears complete or not at all.  Nothing the user owns is ever deleted;
    only the staging directory (ours) is removed on failure.
    """
    out = check_out_dir(out_dir, force=force)
    for name in files:
        if FsPath(name).name != name or name.startswith("."):
            raise ValueError(f"file name {name!r} must be a plain name without directories")
    if out.is_dir() and any(out.iterdir()):
        # force: replace our files one by one, keep the rest
        written = [atomic_write_bytes(out / name, data, overwrite=True) for name, data in files.items()]
        return tuple(written)
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = out.parent / f".{out.name}.{secrets.token_hex(4)}.tmp"
    staging.mkdir()
    try:
        for name, data in files.items():
            with open(staging / name, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
        try:
            os.rename(staging, out)
        except OSError as exc:
            # someone created files in out_dir meanwhile: do not touch them
            raise FileExistsError(
                f"{out}: the directory was filled by someone else while the demo ran ({exc.strerror}); "
                "nothing was written — run again with another output directory"
            ) from None
    finally:
        if staging.exists():
            shutil.rmtree(staging)
    return tuple(out / name for name in files)


# ----------------------------------------------------------------------------
# the experiment
# ----------------------------------------------------------------------------


def _row(case: table1.Case, metrics: PathMetrics, *, path: str, robot: str) -> DemoRow:
    ctrl_file = None if case.controller == "standard" else f"controller-{case.controller}.json"
    return DemoRow(case=case.case, group=case.group, label=case.label, path=path, robot=robot,
                   controller=case.controller, controller_file=ctrl_file, desired_motor=metrics.desired_motor,
                   motor_arm=metrics.motor_arm, desired_arm=metrics.desired_arm)


def _same_metrics(a: PathMetrics, b: PathMetrics) -> bool:
    return all(abs(getattr(a, q).rms_mm - getattr(b, q).rms_mm) < 1e-9 for q in QUANTITIES)


def _training_summary(result, *, path: str, robot: str, mode: str, seed: int) -> dict[str, Any]:
    d = result.to_dict()
    return {
        "robot": robot, "path": path, "mode": mode, "seed": seed,
        "iterations": len(result.history),
        "tracker_runs": result.tracker_runs, "encoder_runs": result.encoder_runs,
        "converged": result.converged, "rolled_back": result.rolled_back,
        "delta_x_checks_mm": d["delta_x_checks_mm"], "messages": d["messages"],
        "history": [{"iteration": h.iteration, "error_rms_mm": h.error_rms_mm, "error_max_mm": h.error_max_mm,
                     "tracker_runs": h.tracker_runs, "encoder_runs": h.encoder_runs} for h in result.history],
        "seconds": d["seconds"],
    }


def _circle_observations(records: Mapping[str, Any], ref_path, geometry) -> dict[str, Any]:
    """Shape, lag and out-of-plane error on the small circle, per (run, signal)."""
    sl = slice(geometry.start, geometry.stop)
    _, d_des = radial_deviation(ref_path.x[sl], geometry)
    out: dict[str, Any] = {}
    for name, rec in records.items():
        for sig in ("x_motor", "x_arm"):
            x = getattr(rec, sig)
            _, d = radial_deviation(x[sl], geometry)
            shape = d - d_des
            _, rad, oop = synchronous_deviation(x[sl], ref_path.x[sl], geometry)
            out[f"{name}.{sig[2:]}"] = {
                "shape_mean_mm": float(np.mean(shape)),
                "shape_rms_mm": float(np.sqrt(np.mean(shape**2))),
                "shape_max_abs_mm": float(np.max(np.abs(shape))),
                "radial_mean_mm": float(np.mean(rad)),
                "out_of_plane_rms_mm": float(np.sqrt(np.mean(oop**2))),
                "lag_ms": 1e3 * circle_lag_s(x, ref_path.x, geometry, ref_path.cycle_s),
            }
    return out


def _error_share(rec, geometry) -> dict[str, float]:
    """Share of the squared desired − arm error (over the motion) inside the circle."""
    T_p = motion_frame(rec.x_desired, rec.cycle_s)
    mask = motion_mask(rec.x_desired, rec.cycle_s)
    e2 = np.sum(path_error(rec.x_desired, rec.x_arm, T_p) ** 2, axis=1)
    inside = np.zeros(rec.n, bool)
    inside[geometry.start:geometry.stop] = True
    e_abs = np.sqrt(e2) * M_TO_MM
    k = int(np.argmax(np.where(mask, e_abs, -1.0)))
    return {
        "circle_time_share": float(np.sum(mask & inside) / np.sum(mask)),
        "circle_error_share": float(np.sum(e2[mask & inside]) / np.sum(e2[mask])),
        "max_error_mm": float(e_abs[k]),
        "max_error_t_s": float(rec.t[k]),
        "max_error_in_circle": bool(inside[k]),
    }


def _train_all(paths: Mapping[str, Any], seeds: Mapping[str, int], max_it: int,
               report: Callable[[int, float, float], None] | None, *, robot: str = "kr6") -> dict[str, Any]:
    """The three trainings of the demo; ``report(i, done, total)`` per training ``i`` (0-based)."""
    trained: dict[str, Any] = {}
    for i, (name, (path_name, mode, _)) in enumerate(TRAININGS.items()):
        state = {"iters": 0.0, "done": 0.0}

        def emit(done: float, _i=i, _state=state) -> None:
            _state["done"] = max(_state["done"], min(done, max_it))
            if report is not None:
                report(_i, _state["done"], max_it)

        def on_iteration(info, _state=state, _emit=emit) -> None:
            _state["iters"] = info.iteration + 1.0
            _emit(_state["iters"])

        def on_sim(k: int, n: int, _state=state, _emit=emit) -> None:
            _emit(_state["iters"] + 0.95 * k / n)

        emit(0.0)
        settings = TrainSettings(mode=mode, max_iterations=max_it)
        result, _ = train_twin(robot, paths[path_name], seed=seeds[name], settings=settings,
                               on_iteration=on_iteration, progress=on_sim)
        trained[name] = result
        log.info("trained %s (seed %d): %d iterations, %d tracker runs", name, seeds[name], len(result.history),
                 result.tracker_runs)
        emit(float(max_it))
    return trained


#: The evaluations: key -> (controller, robot ("robot" = the demo's robot, None = the other robot), path).
_EVALUATIONS: dict[str, tuple[str, str | None, str]] = {
    "ref_u": ("universal", "robot", "reference"),
    "ref_e": ("explicit", "robot", "reference"),
    "cir_e": ("explicit", "robot", "circles"),
    "cir_c": ("explicit-circles", "robot", "circles"),
    "var_e": ("explicit", None, "reference"),
}

#: Where each row of Table 1 comes from: case -> (evaluation, "standard" or "controller").
_ROW_SOURCES: dict[str, tuple[str, str]] = {
    "reference-standard": ("ref_u", "standard"),
    "reference-universal": ("ref_u", "controller"),
    "reference-explicit": ("ref_e", "controller"),
    "circles-standard": ("cir_e", "standard"),
    "circles-learned-on-reference": ("cir_e", "controller"),
    "circles-learned-for-circles": ("cir_c", "controller"),
    "other-robot-standard": ("var_e", "standard"),
    "other-robot-learned-on-first-robot": ("var_e", "controller"),
}


def _evaluate_all(controllers: Mapping[str, Any], paths: Mapping[str, Any], e_seed: int, variant: str,
                  report: Callable[[str, int, int], None] | None, *, keep_records: bool,
                  robot: str = "kr6") -> dict[str, Any]:
    """The five comparisons (standard vs controller) on fresh twins seeded ``e_seed``."""
    limit = learning_scales(robot).correction_limit_deg  # 5° on every KR6 joint
    out: dict[str, Any] = {}
    for key, (name, which, path_name) in _EVALUATIONS.items():
        out[key] = compare(controllers[name], robot if which == "robot" else variant, paths[path_name], seed=e_seed,
                           correction_limit_deg=limit, keep_records=keep_records)
        if report is not None:
            report(key, len(out), len(_EVALUATIONS))
    for a, b in (("ref_u", "ref_e"), ("cir_e", "cir_c")):
        if not _same_metrics(out[a].standard, out[b].standard):
            log.warning("the standard runs of %s differ between evaluations with one seed; the twin is not "
                        "reproducible", out[a].path)
    return out


def _rows(comparisons: Mapping[str, Any]) -> tuple[DemoRow, ...]:
    rows = []
    for c in CASES:
        key, which = _ROW_SOURCES[c.case]
        cmp_ = comparisons[key]
        rows.append(_row(c, getattr(cmp_, which), path=cmp_.path, robot=cmp_.robot))
    return tuple(rows)


def _spread(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Range of desired − arm rms and of its reduction over several seeds, per case."""
    out: dict[str, Any] = {}
    for c in CASES:
        vals = [r["rows"][c.case]["desired_arm"]["rms_mm"] for r in runs]
        entry: dict[str, Any] = {"desired_arm_rms_mm": {"min": min(vals), "max": max(vals),
                                                         "mean": float(np.mean(vals))}}
        if c.baseline:
            red = [1.0 - r["rows"][c.case]["desired_arm"]["rms_mm"] / r["rows"][c.baseline]["desired_arm"]["rms_mm"]
                   for r in runs]
            entry["desired_arm_reduction"] = {"min": min(red), "max": max(red), "mean": float(np.mean(red))}
        out[c.case] = entry
    return out


def _n_repeats(quick: bool, repeats: int | None) -> int:
    """Repetitions with other seeds: ``repeats``, else :data:`DEFAULT_REPEATS` (none with ``quick``)."""
    n_rep = (0 if quick else DEFAULT_REPEATS) if repeats is None else int(repeats)
    if n_rep < 0:
        raise ValueError(f"repeats must be >= 0, got {repeats!r}")
    return n_rep


def _step_names(robot: str, n_rep: int) -> list[str]:
    """The descriptions of :data:`STEPS` for this run (the repetition step only with repeats)."""
    robot_name = load_robot(robot).name
    steps = [s.format(v=VARIANT_SEED, r=n_rep, robot=robot_name) for s in STEPS]
    if n_rep == 0:
        steps.pop(6)
    return steps


def _reporter(progress: Callable[[DemoProgress], None] | None,
              steps: list[str]) -> Callable[[int, float, float], None]:
    """``report(step, done, total)``: passes a :class:`DemoProgress` to ``progress``, if given."""

    def report(step: int, done: float, total: float) -> None:
        if progress is not None:
            progress(DemoProgress(step=step, n_steps=len(steps), description=steps[step - 1],
                                  done=float(done), total=float(total)))

    return report


def _demo_paths(robot: str, e_seed: int) -> dict[str, Any]:
    """The reference and circles paths, planned for the nominal model of the evaluation twin."""
    cycle_s = CYCLE_S
    nominal = TwinPlant(robot, cycle_s=cycle_s, seed=e_seed).nominal_model
    return {name: load_path(name, nominal, cycle_s=cycle_s) for name in ("reference", "circles")}


def _train_step(paths: Mapping[str, Any], seeds: Mapping[str, int], max_it: int,
                report: Callable[[int, float, float], None], *, robot: str,
                seconds: dict[str, float]) -> tuple[dict[str, Any], dict[str, Any]]:
    """Steps 1–3: the three trainings of seed ``S`` and their summaries for ``results.json``."""
    t0 = time.perf_counter()
    trained = _train_all(paths, seeds, max_it, lambda i, done, total: report(i + 1, done, total), robot=robot)
    seconds["training"] = time.perf_counter() - t0
    summaries = {name: _training_summary(res, path=TRAININGS[name][0], robot=robot, mode=TRAININGS[name][1],
                                         seed=seeds[name]) for name, res in trained.items()}
    return trained, summaries


def _evaluate_step(controllers: Mapping[str, Any], paths: Mapping[str, Any], e_seed: int, variant: str,
                   report: Callable[[int, float, float], None], *, robot: str,
                   seconds: dict[str, float]) -> dict[str, Any]:
    """Steps 4–6: the five comparisons on fresh twins, with the records the figures need."""
    t0 = time.perf_counter()
    step_of = {"ref_u": 4, "ref_e": 4, "cir_e": 5, "cir_c": 5, "var_e": 6}
    within = {"ref_u": (1, 2), "ref_e": (2, 2), "cir_e": (1, 2), "cir_c": (2, 2), "var_e": (1, 1)}
    report(4, 0, 2)
    comparisons = _evaluate_all(controllers, paths, e_seed, variant,
                                lambda key, i, n: report(step_of[key], *within[key]), keep_records=True, robot=robot)
    seconds["evaluation"] = time.perf_counter() - t0
    return comparisons


def _repeat_step(seed: int, n_rep: int, paths: Mapping[str, Any], max_it: int, variant: str,
                 report: Callable[[int, float, float], None], *, robot: str,
                 seconds: dict[str, float]) -> list[dict[str, Any]]:
    """Step 7 (with repeats): training and evaluation with the base seeds ``S + 1 … S + n_rep``."""
    if not n_rep:
        return []
    t0 = time.perf_counter()
    step = 7
    per = 4.0  # three trainings + evaluation per repeat
    runs = []
    for i in range(n_rep):
        s_i = int(seed) + i + 1
        seeds_i = demo_seeds(s_i)
        base = i * per
        tr_i = _train_all(paths, seeds_i, max_it,
                          lambda j, done, total, _b=base: report(step, _b + j + done / total, n_rep * per),
                          robot=robot)
        cmp_i = _evaluate_all({k: v.controller for k, v in tr_i.items()}, paths, seeds_i["evaluation"], variant,
                              lambda key, j, n, _b=base: report(step, _b + 3 + j / n, n_rep * per),
                              keep_records=False, robot=robot)
        runs.append({"seed": s_i, "seeds": seeds_i, "rows": {r.case: r.to_dict() for r in _rows(cmp_i)},
                     "training": {k: {"iterations": len(v.history), "tracker_runs": v.tracker_runs,
                                      "encoder_runs": v.encoder_runs} for k, v in tr_i.items()}})
    seconds["repeats"] = time.perf_counter() - t0
    return runs


def _observations(comparisons: Mapping[str, Any], ref, geometry, runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The numbers the report's text is made of: the circle, its runs, error shares, the seeds' spread."""
    cycle_s = CYCLE_S
    ref_u, ref_e, var_e = comparisons["ref_u"], comparisons["ref_e"], comparisons["var_e"]
    records = {"standard": ref_u.standard_record, "universal": ref_u.controller_record,
               "explicit": ref_e.controller_record, "other-robot standard": var_e.standard_record,
               "other-robot explicit": var_e.controller_record}
    return {
        "circle": {"center_mm": (geometry.center * M_TO_MM).tolist(), "diameter_mm": 2 * geometry.radius * M_TO_MM,
                   "t_start_s": geometry.start * cycle_s, "t_stop_s": geometry.stop * cycle_s,
                   "speed_m_s": float(np.median(ref.tcp_speed()[geometry.start:geometry.stop]))},
        "circle_runs": _circle_observations(records, ref, geometry),
        "error_share": {name: _error_share(records[name], geometry) for name in ("standard", "universal", "explicit")},
        "seeds_run": [r["seed"] for r in runs],
        "spread": _spread(runs) if len(runs) > 1 else None,
        "repeats": runs[1:],
    }


def _settings(*, seed: int, quick: bool, n_rep: int, seeds: Mapping[str, int], robot: str, variant: str,
              paths: Mapping[str, Any], max_it: int, trained: Mapping[str, Any], summaries: dict[str, Any],
              seconds: dict[str, float]) -> dict[str, Any]:
    """The settings block of ``results.json`` (``seconds`` is filled in until the files are written)."""
    explicit = trained["explicit"].settings
    return {
        "seed": int(seed),
        "quick": bool(quick),
        "repeats": n_rep,
        "seeds": seeds,
        "cycle_s": CYCLE_S,
        "flexpath_version": __version__,
        "robot": robot,
        "other_robot": variant,
        "variant_seed": VARIANT_SEED,
        "paths": {name: {"duration_s": p.n * p.cycle_s, "length_m": p.meta.get("length_m"),
                         "max_speed_m_s": float(p.tcp_speed().max()), "description": p.meta.get("description")}
                  for name, p in paths.items()},
        "max_iterations": max_it,
        "correction_limit_deg": limit_value(explicit.correction_limit_deg),
        "train_settings": {k: (list(v) if isinstance(v, tuple) else v)
                           for k, v in explicit.to_dict().items() if k != "mode"},
        "training": summaries,
        "metric": "rms / max of |T_p (a − b)|, the 2-DOF difference normal to the desired motion, over the "
                  "motion (plus 0.25 s on both sides), mm",
        "arm": "Record.x_arm: the twin's true arm-side TCP in the registered robot frame",
        "python": platform.python_version(),
        "numpy": np.__version__,
        "seconds": seconds,
    }


def _figure_colors() -> dict[str, str]:
    """Colour of each controller in the figures."""
    return {"standard": F.COLORS["standard"], "universal": F.COLORS["universal"],
            "explicit": F.COLORS["explicit"], "explicit for circles": F.COLORS["explicit-circles"]}


def _circle_figures(paths: Mapping[str, Any], comparisons: Mapping[str, Any], geometry,
                    variant: str) -> dict[str, Callable[[], Any]]:
    """Figures 3, 7, 8 and 9: the desired paths, and the small circle with different controllers."""
    cycle_s = CYCLE_S
    ref = paths["reference"]
    ref_u, ref_e, var_e = comparisons["ref_u"], comparisons["ref_e"], comparisons["var_e"]
    colors = _figure_colors()
    desired = F.Trace("desired path", ref.x, F.COLORS["desired"])
    std = ref_u.standard_record
    figs: dict[str, Callable[[], Any]] = {}
    figs["figure3.png"] = lambda: F.paths_figure(
        [ref, paths["circles"]], circle=geometry,
        title="Figure 3 analog — the desired paths (colour: TCP speed)")
    figs["figure7.png"] = lambda: F.circle_figure(
        [desired, F.Trace("internal: TCP from the encoders", std.x_motor, F.COLORS["motor"], ":"),
         F.Trace("external: arm TCP (what a tracker measures)", std.x_arm, F.COLORS["arm"], "--")],
        geometry, cycle_s=cycle_s,
        title="Figure 7 analog — standard controller on the small circle: internal vs external measurement")
    figs["figure8.png"] = lambda: F.circle_figure(
        [desired, F.Trace("o  standard controller", std.x_arm, colors["standard"], "-", "o"),
         F.Trace("+  universal controller", ref_u.controller_record.x_arm, colors["universal"], "-", "+"),
         F.Trace("*  explicitly learned controller", ref_e.controller_record.x_arm, colors["explicit"], "-", "*")],
        geometry, cycle_s=cycle_s,
        title="Figure 8 analog — small circle, arm side, with different controllers (kr6)")
    figs["figure9.png"] = lambda: F.circle_figure(
        [desired, F.Trace("o  standard controller", var_e.standard_record.x_arm, colors["standard"], "-", "o"),
         F.Trace("*  explicitly learned controller of the first robot", var_e.controller_record.x_arm,
                 colors["explicit"], "-", "*")],
        geometry, cycle_s=cycle_s,
        title=f"Figure 9 analog — another robot ({variant}), arm side, small circle")
    return figs


def _error_and_learning_figures(ref, comparisons: Mapping[str, Any], trained: Mapping[str, Any],
                                result: DemoResult, geometry) -> dict[str, Callable[[], Any]]:
    """The path error along the reference path, and the error against learning iteration."""
    cycle_s = CYCLE_S
    ref_u, ref_e = comparisons["ref_u"], comparisons["ref_e"]
    colors = _figure_colors()
    std = ref_u.standard_record
    T_p = motion_frame(ref.x, cycle_s)

    def err(rec, sig: str) -> np.ndarray:
        # |T_p (x_d − x)|, mm
        return np.linalg.norm(path_error(rec.x_desired, getattr(rec, sig), T_p), axis=1) * M_TO_MM

    ref_recs = {"standard": std, "universal": ref_u.controller_record, "explicit": ref_e.controller_record}
    figs: dict[str, Callable[[], Any]] = {}
    figs["error_along_path.png"] = lambda: F.error_along_path_figure(
        std.t, {"desired − motor": {k: err(r, "x_motor") for k, r in ref_recs.items()},
                "desired − arm": {k: err(r, "x_arm") for k, r in ref_recs.items()}},
        colors, circle_s=(geometry.start * cycle_s, geometry.stop * cycle_s),
        title="Path error normal to the motion along the reference path (kr6, evaluation run)")
    figs["learning.png"] = lambda: F.learning_figure(
        {"universal": trained["universal"].history, "explicit": trained["explicit"].history,
         "explicit for circles": trained["explicit-circles"].history},
        colors,
        evaluated={"universal": result.row("reference-universal").desired_arm.rms_mm,
                   "explicit": result.row("reference-explicit").desired_arm.rms_mm,
                   "explicit for circles": result.row("circles-learned-for-circles").desired_arm.rms_mm},
        title="Learning: error seen by training per iteration, and the real error afterwards")
    return figs


def _draw(figs: Mapping[str, Callable[[], Any]], report: Callable[[int, float, float], None],
          step: int) -> dict[str, bytes]:
    """PNG of every figure, in order; the step's progress counts the figures and the writing."""
    n_fig = len(FIGURES) + 1
    report(step, 0, n_fig)
    images: dict[str, bytes] = {}
    for i, (name, make) in enumerate(figs.items()):
        images[name] = F.to_png(make())
        report(step, i + 1, n_fig)
    return images


def _demo_files(result: DemoResult, images: Mapping[str, bytes],
                controllers: Mapping[str, Any]) -> dict[str, bytes]:
    """The content of every file of :data:`DEMO_FILES`, in that order."""
    files: dict[str, bytes] = {}
    files["report.html"] = render_report(result, images).encode("utf-8")
    files["results.json"] = (json.dumps(result.to_dict(), indent=2, allow_nan=False) + "\n").encode("utf-8")
    for name, c in controllers.items():
        files[f"controller-{name}.json"] = (json.dumps(c.to_dict(), indent=2, allow_nan=False) + "\n").encode()
    files.update(images)
    if set(files) != set(DEMO_FILES):  # pragma: no cover - an inconsistency of this module
        raise RuntimeError(f"demo files {sorted(set(files) ^ set(DEMO_FILES))} do not match DEMO_FILES")
    return {name: files[name] for name in DEMO_FILES}


def run_demo(out_dir: str | os.PathLike[str] = "flexpath-demo", *, seed: int = 0, quick: bool = False,
             force: bool = False, repeats: int | None = None, robot: str = "kr6",
             progress: Callable[[DemoProgress], None] | None = None) -> DemoResult:
    """Reproduce Table 1 and Figures 7–9 of the paper on the twin and write a report.

    Parameters
    ----------
    out_dir : str or PathLike
        Output directory (default ``./flexpath-demo``).  Created if missing;
        an existing non-empty one is refused unless ``force``.
    seed : int
        Base seed ``S`` of all twins (see :func:`demo_seeds`).
    quick : bool
        Shortened run for smoke tests: :data:`QUICK_ITERATIONS` training
        iterations per controller and no repetitions; still all eight rows and
        every file.
    force : bool
        Write into a non-empty ``out_dir``: the demo's files are replaced,
        other files are kept.
    robot : str
        Robot spec of the twin (default ``kr6``; a robot file from
        ``flexpath robot init`` works too); "another robot of the same type"
        is ``ROBOT:variant=3``, the paths are the robot's built-in ones.
    repeats : int, optional
        Repetitions of training and evaluation with the base seeds
        ``S + 1 … S + repeats``, for the spread of the results (reported next
        to the table; the rows and figures are those of seed ``S``).  Default
        :data:`DEFAULT_REPEATS`, 0 with ``quick``.
    progress : callable, optional
        Called with a :class:`DemoProgress` now and then.

    Returns
    -------
    DemoResult
        Rows, the paper's rows, settings, observations and the files written.

    Raises
    ------
    FileExistsError
        ``out_dir`` is not empty and ``force`` is False (checked before any
        work, and again before writing).

    Notes
    -----
    Cost: three trainings (each a few twin runs of the reference or circles
    path) and ten evaluation runs per seed, plus the figures; about a minute on
    one core with the default repeats (``quick``: about 10 s).

    Examples
    --------
    >>> from flexpath.studies.demo import run_demo
    >>> res = run_demo("flexpath-demo", seed=0)                      # doctest: +SKIP
    >>> res.reduction("reference-explicit")                          # doctest: +SKIP
    0.666…
    """
    t_start = time.perf_counter()
    out = check_out_dir(out_dir, force=force)
    seeds = demo_seeds(seed)
    n_rep = _n_repeats(quick, repeats)
    variant = f"{robot}:variant={VARIANT_SEED}"
    steps = _step_names(robot, n_rep)
    report = _reporter(progress, steps)
    max_it = QUICK_ITERATIONS if quick else TrainSettings().max_iterations
    paths = _demo_paths(robot, seeds["evaluation"])
    seconds: dict[str, float] = {}

    trained, summaries = _train_step(paths, seeds, max_it, report, robot=robot, seconds=seconds)
    ctrl = {name: res.controller for name, res in trained.items()}
    cmp_ = _evaluate_step(ctrl, paths, seeds["evaluation"], variant, report, robot=robot, seconds=seconds)
    rows = _rows(cmp_)
    runs = [{"seed": int(seed), "seeds": seeds, "rows": {r.case: r.to_dict() for r in rows}}]
    runs += _repeat_step(seed, n_rep, paths, max_it, variant, report, robot=robot, seconds=seconds)

    # ---- last step: figures and report ----
    t0 = time.perf_counter()
    ref = paths["reference"]
    geometry = F.circle_geometry(ref.x, ref.cycle_s)
    observations = _observations(cmp_, ref, geometry, runs)
    settings = _settings(seed=seed, quick=quick, n_rep=n_rep, seeds=seeds, robot=robot, variant=variant, paths=paths,
                         max_it=max_it, trained=trained, summaries=summaries, seconds=seconds)
    result = DemoResult(out_dir=out, rows=rows, paper=_paper_rows(), settings=settings, observations=observations)
    figs = {**_circle_figures(paths, cmp_, geometry, variant),
            **_error_and_learning_figures(ref, cmp_, trained, result, geometry)}
    images = _draw(figs, report, len(steps))
    seconds["figures"] = time.perf_counter() - t0
    seconds["total"] = time.perf_counter() - t_start

    written = write_outputs(out, _demo_files(result, images, ctrl), force=force)
    report(len(steps), len(FIGURES) + 1, len(FIGURES) + 1)
    log.info("demo written to %s in %.1f s", out, time.perf_counter() - t_start)
    return DemoResult(out_dir=out, rows=rows, paper=result.paper, settings=settings, observations=observations,
                      files=written)
