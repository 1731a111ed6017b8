"""One task of a fleet study: one robot × one path, run in a worker process.

Everything crosses the process boundary as plain data — the task as a
:class:`FleetTask`, the controller as its JSON document, options as a dict,
the path file's bytes — and the result comes back as a flat dict of floats.
The twin (Pinocchio models are not picklable) is built inside the task from
the robot spec string, so the same function runs in this process, in a local
Dask worker or on a remote cluster.

What a task computes
--------------------
``compare(controller, robot, path, seed=run_seed)``: the standard controller
and the given (fleet) controller on the robot, Table 1 metrics of both.  With
``train_per_robot`` it also trains a controller on this robot and path
(``train_twin``, same seed) and evaluates it the same way (columns
``trained_*``), i.e. the paper's "learned for that robot" row next to
"learned on the first robot".

Result columns (all rms / max in mm, reductions as fractions, ``1 − after /
before``, positive = better)::

    standard_{q}_rms_mm, standard_{q}_max_mm, controller_{q}_rms_mm, controller_{q}_max_mm,
    reduction_{q}                       for q in desired_motor, motor_arm, desired_arm
    reduction_desired_arm_max           the same for the maximum of desired − arm
    geometry_floor_rms_mm               desired − arm rms the unit's link lengths and encoder zeros
                                        alone cause (flexpath.evaluate.geometry_floor)
    reduction_desired_arm_bound         1 − geometry floor / standard: the most a controller of the
                                        type can show on this unit without its own calibration
    trained_{q}_rms_mm, trained_{q}_max_mm, trained_reduction_{q}, trained_reduction_desired_arm_max,
    trained_converged, trained_tracker_runs, trained_encoder_runs      (train_per_robot only)
"""

from __future__ import annotations

import hashlib
import os
import socket
import tempfile
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path as FsPath
from typing import Any

from flexpath import __version__
from flexpath.controller.feedforward import FeedforwardController
from flexpath.evaluate.metrics import reduction
from flexpath.io import atomic_write_bytes
from flexpath.paths import load_path
from flexpath.paths.path import PathError
from flexpath.robot.derive import learning_scales
from flexpath.robot.limits import per_joint_limit
from flexpath.robot.model import RobotModel
from flexpath.robot.params import load_robot
from flexpath.studies.compare import compare
from flexpath.studies.geometry import geometry_floor
from flexpath.studies.twin import train_twin
from flexpath.training.settings import TrainSettings

__all__ = ["FleetTask", "QUANTITIES", "run_task", "worker_probe", "metric_columns"]

#: The Table 1 quantities a fleet study reports.
QUANTITIES: tuple[str, ...] = ("desired_motor", "motor_arm", "desired_arm")


@dataclass(frozen=True)
class FleetTask:
    """One robot × path of a study.

    Attributes
    ----------
    key : str
        Unique name within the study; the stem of its result file in ``tasks/``.
    variant_seed : int
        Seed of the robot's manufacturing scatter.
    robot : str
        Robot spec of the twin, ``"kr6:variant=SEED"``.
    path : str
        Path spec as given (``reference``, ``circles``, a CSV/TOML file).
    run_seed : int
        Seed of the twin's run-to-run scatter (and of training).
    """

    key: str
    variant_seed: int
    robot: str
    path: str
    run_seed: int

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def metric_columns(train_per_robot: bool) -> list[str]:
    """Names of the result columns a task returns (see the module docstring)."""
    cols = [f"{who}_{q}_{s}" for who in ("standard", "controller") for q in QUANTITIES for s in ("rms_mm", "max_mm")]
    cols += [f"reduction_{q}" for q in QUANTITIES] + ["reduction_desired_arm_max"]
    cols += ["geometry_floor_rms_mm", "reduction_desired_arm_bound"]
    if train_per_robot:
        cols += [f"trained_{q}_{s}" for q in QUANTITIES for s in ("rms_mm", "max_mm")]
        cols += [f"trained_reduction_{q}" for q in QUANTITIES] + ["trained_reduction_desired_arm_max"]
        cols += ["trained_converged", "trained_tracker_runs", "trained_encoder_runs"]
    return cols


def _flat(prefix: str, metrics) -> dict[str, float]:
    out: dict[str, float] = {}
    for q in QUANTITIES:
        stats = getattr(metrics, q)
        out[f"{prefix}_{q}_rms_mm"] = float("nan") if stats is None else float(stats.rms_mm)
        out[f"{prefix}_{q}_max_mm"] = float("nan") if stats is None else float(stats.max_mm)
    return out


def _reductions(prefix: str, comparison) -> dict[str, float]:
    red = comparison.reduction
    out = {f"{prefix}reduction_{q}": float(red.get(q, float("nan"))) for q in QUANTITIES}
    red_max = reduction(comparison.standard, comparison.controller, stat="max_mm")
    out[f"{prefix}reduction_desired_arm_max"] = float(red_max.get("desired_arm", float("nan")))
    return out


def _local_path_file(spec: str, source: dict[str, Any] | None) -> str:
    """The file to plan from: the shipped bytes written into this worker's scratch.

    ``source`` is ``{"name": file name, "sha256": …, "data": bytes}`` when the
    driver could read the file (a remote worker need not see the user's
    disk), else None: then the spec is used as it is (and a missing or
    unreadable file fails here, in the task, with the loader's message).
    """
    if not source or source.get("data") is None:
        return spec
    try:
        from distributed import get_worker  # optional: the fleet extra (Dask)

        base = FsPath(get_worker().local_directory)
    except (ImportError, ValueError):
        base = FsPath(tempfile.gettempdir())
    target = base / "flexpath-fleet-paths" / source["sha256"][:16] / source["name"]
    if not target.is_file():
        target.parent.mkdir(parents=True, exist_ok=True)
        # atomic, with its own temporary file: tasks running in threads of one worker never see half a file
        atomic_write_bytes(target, source["data"], overwrite=True)
    return str(target)


def _load_task_path(spec: str, source: dict[str, Any] | None, model, cycle_s: float):
    local = _local_path_file(spec, source)
    try:
        return load_path(local, model, cycle_s=cycle_s)
    except PathError as exc:
        if local == spec:
            raise
        # name the user's file, not the worker's copy of it
        raise PathError(str(exc).replace(local, spec)) from None


def run_task(task: FleetTask, controller_doc: dict[str, Any], options: dict[str, Any],
             path_source: dict[str, Any] | None = None) -> dict[str, Any]:
    """Evaluate (and with ``options["train_per_robot"]`` train) on one robot × path.

    Parameters
    ----------
    task : FleetTask
    controller_doc : dict
        The fleet controller's JSON document (:meth:`FeedforwardController.to_dict`).
    options : dict
        ``correction_limit_deg`` (float, or six per joint), ``train_per_robot`` (bool),
        ``train_mode`` (``"external"`` / ``"internal"``), ``train_max_iterations`` (int),
        ``unit_calibration`` (bool: each unit runs the controller with the static compensation of
        its own calibration run, :meth:`FeedforwardController.for_unit`).
    path_source : dict, optional
        The path file's bytes (see :func:`_local_path_file`); None for built-in paths.

    Returns
    -------
    dict
        The result columns of the module docstring plus ``path_name``,
        ``seconds`` (wall time of the task) and ``worker`` (host:pid).

    Raises
    ------
    Exception
        Whatever the path loader, the twin or training raises; the driver
        retries once and then reports it with the task's robot and path.
    """
    t0 = time.perf_counter()
    ctrl = FeedforwardController.from_dict(controller_doc, source="fleet controller")
    params = load_robot(task.robot)
    path = _load_task_path(task.path, path_source, RobotModel.from_params(params.nominal()), ctrl.cycle_s)
    limit = per_joint_limit(options["correction_limit_deg"], "fleet option 'correction_limit_deg'")
    cmp_ = compare(ctrl, task.robot, path, seed=task.run_seed, correction_limit_deg=limit,
                   unit_calibration="twin" if options.get("unit_calibration") else None)
    out: dict[str, Any] = {"path_name": path.name}
    out.update(_flat("standard", cmp_.standard))
    out.update(_flat("controller", cmp_.controller))
    out.update(_reductions("", cmp_))
    floor = geometry_floor(task.robot, path).rms_mm
    out["geometry_floor_rms_mm"] = float(floor)
    out["reduction_desired_arm_bound"] = float(1.0 - floor / cmp_.standard.desired_arm.rms_mm)
    if options.get("train_per_robot"):
        # the robot's own units first; the study's limit (already in degrees of this robot) replaces the scaled one
        settings = TrainSettings(mode=options["train_mode"], max_iterations=int(options["train_max_iterations"]))
        settings = replace(settings.for_robot(learning_scales(params)), correction_limit_deg=tuple(limit.tolist()))
        result, _ = train_twin(task.robot, path, seed=task.run_seed, settings=settings)
        cmp_t = compare(result.controller, task.robot, path, seed=task.run_seed, correction_limit_deg=limit)
        out.update(_flat("trained", cmp_t.controller))
        out.update(_reductions("trained_", cmp_t))
        out["trained_converged"] = bool(result.converged)
        out["trained_tracker_runs"] = int(result.tracker_runs)
        out["trained_encoder_runs"] = int(result.encoder_runs)
    out["seconds"] = time.perf_counter() - t0
    out["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    return out


def worker_probe() -> dict[str, Any]:
    """What a worker runs before the study: proves it can import flexpath."""
    return {"flexpath": __version__, "worker": f"{socket.gethostname()}:{os.getpid()}"}


def file_sha256(data: bytes) -> str:
    """Hex SHA-256 of a file's bytes."""
    return hashlib.sha256(data).hexdigest()
