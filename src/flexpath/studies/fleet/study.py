"""The fleet study driver: every robot × path, on Dask worker processes.

:func:`run` builds the task list, skips the tasks a study directory already
holds, runs the rest — in this process (``scheduler="serial"``), on a local
Dask cluster sized to the machine (default) or on the user's cluster
(``scheduler="tcp://HOST:PORT"`` or a ``distributed.Client``) — writes each
finished task at once, retries a failed task once and reports it if it fails
again, and finally writes the table, the summary and the figures.

Workers are processes, one thread each: the simulation is pure Python and
holds the GIL.  Nothing unpicklable crosses to a worker (see :mod:`.task`).
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import importlib
import json
import logging
import os
import re
import tempfile
import time
import traceback as _tb
import uuid
from dataclasses import dataclass
from pathlib import Path as FsPath
from typing import Any, Callable, Sequence

import numpy as np

from flexpath import __version__
from flexpath.controller.feedforward import FeedforwardController
from flexpath.io import atomic_path, atomic_write_bytes, atomic_write_text
from flexpath.paths.builtin import NAMED_PATHS as _NAMED_PATHS
from flexpath.report.figures import to_png
from flexpath.robot.derive import learning_scales
from flexpath.robot.limits import limit_value, per_joint_limit
from flexpath.robot.params import load_robot
from flexpath.studies.fleet import task as _task
from flexpath.studies.fleet.deviation import robot_deviations
from flexpath.studies.fleet.plots import reduction_histogram, reduction_vs_deviation
from flexpath.studies.fleet.store import StudySettingsError, StudyStore
from flexpath.studies.fleet.summary import summarize
from flexpath.studies.fleet.task import FleetTask, metric_columns
from flexpath.training.settings import TrainSettings

log = logging.getLogger(__name__)

__all__ = ["run", "make_tasks", "MissingExtraError", "StudySettingsError", "MAX_ATTEMPTS", "write_outputs"]

#: A task is tried this often before it is reported as failed.
MAX_ATTEMPTS: int = 2

#: Seconds to wait for a user's cluster to have a worker.
WORKER_TIMEOUT_S: float = 300.0



class MissingExtraError(ImportError, RuntimeError):
    """A package of the optional ``fleet`` extra is not installed."""


def _require(module: str):
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise MissingExtraError(
            f"fleet studies need {module.split('.')[0]!r}, which is not installed ({exc}); "
            "install the extra: pip install 'flexpath[fleet]' (dask[distributed], pandas, pyarrow)"
        ) from None


# ============================================================================
# tasks
# ============================================================================
def _slug(spec: str) -> str:
    if spec in _NAMED_PATHS:
        return spec
    stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", FsPath(spec).stem)[:40] or "path"
    # the full spec (resolved) keeps two files of one name apart
    h = hashlib.sha256(str(FsPath(spec).expanduser().resolve()).encode()).hexdigest()[:8]
    return f"{stem}-{h}"


def run_seed_of(seed: int, variant_seed: int) -> int:
    """Seed of one robot's runs: independent streams per robot, reproducible from the study seed."""
    return int(np.random.SeedSequence([int(seed), int(variant_seed)]).generate_state(1)[0])


def make_tasks(*, robots: int, paths: Sequence[str], variant_seed_start: int = 0, robot: str = "kr6",
               seed: int = 0) -> list[FleetTask]:
    """The tasks of a study, robot-major: ``robot × path`` for seeds ``start … start+robots−1``."""
    if robots < 1:
        raise ValueError(f"robots = {robots}: a fleet needs at least one robot")
    if variant_seed_start < 0:
        raise ValueError(f"variant_seed_start = {variant_seed_start}: variant seeds are ≥ 0")
    return [FleetTask(key=f"robot{s:05d}-{_slug(p)}", variant_seed=s, robot=f"{robot}:variant={s}", path=p,
                      run_seed=run_seed_of(seed, s))
            for s in range(variant_seed_start, variant_seed_start + robots) for p in paths]


def _controller_doc(controller) -> tuple[dict[str, Any], str]:
    if isinstance(controller, FeedforwardController):
        return controller.to_dict(), "controller"
    if isinstance(controller, dict):
        return FeedforwardController.from_dict(controller).to_dict(), "controller"
    if isinstance(controller, (str, os.PathLike)):
        return FeedforwardController.load(controller).to_dict(), os.fspath(controller)
    raise TypeError(f"controller must be a FeedforwardController, its JSON dict or a file name, "
                    f"got {type(controller).__name__}")


def _path_sources(paths: Sequence[str]) -> dict[str, dict[str, Any] | None]:
    """Bytes of every path file the driver can read (shipped to the workers); None otherwise."""
    out: dict[str, dict[str, Any] | None] = {}
    for spec in paths:
        if spec in _NAMED_PATHS:
            out[spec] = None
            continue
        try:
            data = FsPath(spec).read_bytes()
        except OSError as exc:
            log.warning("path %s: cannot read it here (%s); its tasks will try on the workers", spec, exc)
            out[spec] = None
            continue
        out[spec] = {"name": FsPath(spec).name, "sha256": _task.file_sha256(data), "data": data}
    return out


# ============================================================================
# execution
# ============================================================================
def _format_error(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


class _Outcomes:
    """Collects results and failures, writes each finished task, reports progress."""

    def __init__(self, store: StudyStore | None, total: int, done: int, progress, on_event) -> None:
        self.store, self.total, self.done = store, total, done
        self.results: dict[str, dict[str, Any]] = {}
        self.attempts: dict[str, int] = {}
        self.failures: dict[str, dict[str, Any]] = {}
        self.progress, self.on_event = progress, on_event
        self._report()

    def _report(self) -> None:
        if self.progress is not None:
            self.progress(self.done, self.total)

    def finished(self, task: FleetTask, result: dict[str, Any], attempt: int) -> None:
        if self.store is not None:
            self.store.save(task, result, attempts=attempt)
        self.results[task.key] = result
        self.attempts[task.key] = attempt
        self.done += 1
        if self.on_event is not None:
            self.on_event("finished", {"task": task, "attempt": attempt, "seconds": result.get("seconds")})
        self._report()

    def retry(self, task: FleetTask, exc: BaseException, attempt: int) -> None:
        log.info("%s on %s failed (attempt %d of %d): %s; retrying", task.path, task.robot, attempt,
                    MAX_ATTEMPTS, _format_error(exc))
        if self.on_event is not None:
            self.on_event("retry", {"task": task, "attempt": attempt, "error": _format_error(exc)})

    def failed(self, task: FleetTask, exc: BaseException, tb: str, attempt: int) -> None:
        info = {"key": task.key, "robot": task.robot, "variant_seed": task.variant_seed, "path": task.path,
                "error": _format_error(exc), "attempts": attempt, "traceback": tb}
        self.failures[task.key] = info
        self.attempts[task.key] = attempt
        self.done += 1
        log.info("%s on %s failed %d times: %s", task.path, task.robot, attempt, info["error"])
        if self.on_event is not None:
            self.on_event("failed", info)
        self._report()


def _run_serial(todo: list[FleetTask], ctrl_doc, options, sources, outcomes: _Outcomes) -> None:
    for task in todo:
        for attempt in range(1, MAX_ATTEMPTS + 1):
            try:
                # looked up through the module on every call: one place to replace in tests
                result = _task.run_task(task, ctrl_doc, options, sources[task.path])
            except Exception as exc:  # noqa: BLE001 — any failure of a task is reported, not raised
                if attempt < MAX_ATTEMPTS:
                    outcomes.retry(task, exc, attempt)
                    continue
                outcomes.failed(task, exc, _tb.format_exc(), attempt)
            else:
                outcomes.finished(task, result, attempt)
                break


@contextlib.contextmanager
def _quiet_distributed():
    """Keep Dask's own INFO chatter (cluster start, comms closing) below the root logger's level.

    A failed task is reported by the driver (with robot and path), so the
    workers' "Compute Failed" log lines are silenced too (``silence_logs``).
    """
    logger = logging.getLogger("distributed")
    old = logger.level
    logger.setLevel(max(old, logging.getLogger().getEffectiveLevel()))
    try:
        yield
    finally:
        logger.setLevel(old)


def _dashboard_options(dashboard: bool) -> dict[str, Any]:
    """LocalCluster options: the dashboard on localhost:8787, or none.

    Without a dashboard the scheduler still serves its health routes over
    HTTP; they go to a free port on localhost, so 8787 stays free.
    """
    if dashboard:
        return {"dashboard_address": "127.0.0.1:8787"}
    return {"dashboard_address": None, "scheduler_kwargs": {"dashboard": False, "dashboard_address": "127.0.0.1:0"}}


def _check_workers(client, *, timeout_s: float) -> dict[str, Any]:
    """Wait for a worker and prove it can run flexpath tasks (else no task could)."""
    try:
        client.wait_for_workers(1, timeout=timeout_s)
    except TimeoutError:
        raise RuntimeError(f"the Dask cluster at {client.scheduler.address} has no worker after "
                           f"{timeout_s:.0f} s; start workers (dask worker ADDRESS) and retry") from None
    fut = client.submit(_task.worker_probe, pure=False, key=f"flexpath-fleet-probe-{uuid.uuid4().hex[:8]}")
    try:
        info = fut.result(timeout=timeout_s)
    except Exception as exc:  # noqa: BLE001
        raise RuntimeError(
            f"the workers of {client.scheduler.address} cannot run flexpath tasks ({_format_error(exc)}); "
            f"install flexpath[fleet] {__version__} in the workers' environment"
        ) from None
    if info.get("flexpath") != __version__:
        log.warning("workers run flexpath %s, this process %s: results may differ", info.get("flexpath"),
                    __version__)
    return info


def _connect(stack: contextlib.ExitStack, distributed, *, scheduler, n_workers: int | None, scratch: FsPath,
             dashboard: bool):
    """The Dask client: the user's, one to the user's scheduler, or one to a local cluster (closed with ``stack``)."""
    if isinstance(scheduler, distributed.Client):
        return scheduler
    if scheduler is None:
        n = int(n_workers or (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
                              else os.cpu_count() or 1))
        scratch.mkdir(parents=True, exist_ok=True)
        cluster = stack.enter_context(distributed.LocalCluster(
            n_workers=n, threads_per_worker=1, processes=True, local_directory=str(scratch),
            silence_logs=logging.CRITICAL, **_dashboard_options(dashboard)))
        return stack.enter_context(distributed.Client(cluster))
    return stack.enter_context(distributed.Client(scheduler, timeout="30s"))


def _run_dask(todo: list[FleetTask], ctrl_doc, options, sources, outcomes: _Outcomes, *, scheduler,
              n_workers: int | None, scratch: FsPath, dashboard: bool, on_event) -> None:
    distributed = _require("distributed")
    _require("dask")
    with contextlib.ExitStack() as stack:
        stack.enter_context(_quiet_distributed())
        client = _connect(stack, distributed, scheduler=scheduler, n_workers=n_workers, scratch=scratch,
                          dashboard=dashboard)
        _check_workers(client, timeout_s=WORKER_TIMEOUT_S)
        if on_event is not None:
            on_event("cluster", {"scheduler": client.scheduler.address, "workers": len(client.nthreads()),
                                 "dashboard": client.dashboard_link if (dashboard or scheduler is not None)
                                 else None})
        token = uuid.uuid4().hex[:8]
        # path files travel once per worker, not once per task
        # (a dict given to scatter would become one Dask key per dict key: wrap it in a list)
        shipped = {spec: (client.scatter([src], hash=False)[0] if src is not None else None)
                   for spec, src in sources.items()}
        ctrl_future = client.scatter([ctrl_doc], hash=False)[0]
        meta: dict[str, tuple[FleetTask, int, Any]] = {}  # key -> (task, attempt, future) of live tasks

        def submit(task: FleetTask, attempt: int):
            fut = client.submit(_task.run_task, task, ctrl_future, options, shipped[task.path], pure=False,
                                key=f"flexpath-fleet-{token}-{task.key}-a{attempt}")
            meta[fut.key] = (task, attempt, fut)
            return fut

        pending = distributed.as_completed([submit(t, 1) for t in todo])
        try:
            for fut in pending:
                task, attempt = meta.pop(fut.key)[:2]
                if fut.status == "finished":
                    outcomes.finished(task, fut.result(), attempt)
                else:
                    try:  # "error", or "cancelled" (by the cluster, or its worker was lost)
                        exc = fut.exception()
                    except (Exception, asyncio.CancelledError) as cancelled:  # noqa: BLE001
                        exc = cancelled
                    if attempt < MAX_ATTEMPTS:
                        outcomes.retry(task, exc, attempt)
                        pending.add(submit(task, attempt + 1))
                    else:
                        tb = "".join(_tb.format_exception(
                            type(exc), exc, fut.traceback() if fut.status == "error" else exc.__traceback__))
                        outcomes.failed(task, exc, tb, attempt)
                fut.release()
        finally:
            if meta:  # interrupted: do not leave our tasks running on someone's cluster
                with contextlib.suppress(Exception):
                    client.cancel([m[2] for m in meta.values()], force=True)
            for f in [*shipped.values(), ctrl_future]:
                if f is not None:
                    with contextlib.suppress(Exception):
                        f.release()


# ============================================================================
# table and outputs
# ============================================================================
def _table(tasks: list[FleetTask], outcomes: _Outcomes, stored: dict[str, dict[str, Any]], *,
           train_per_robot: bool):
    pd = _require("pandas")

    devs: dict[int, dict[str, float]] = {}
    cols = metric_columns(train_per_robot)
    rows = []
    for t in tasks:
        if t.variant_seed not in devs:
            devs[t.variant_seed] = robot_deviations(load_robot(t.robot))
        row: dict[str, Any] = {"robot": t.robot, "variant_seed": t.variant_seed, "path": t.path}
        doc = stored.get(t.key)
        res = doc["result"] if doc is not None else outcomes.results.get(t.key)
        fail = outcomes.failures.get(t.key)
        if res is not None:
            attempts = int(doc.get("attempts", 1)) if doc is not None else outcomes.attempts[t.key]
            row.update(status="ok", error=None, attempts=attempts, path_name=res.get("path_name"))
            row.update({c: res.get(c, float("nan")) for c in cols})
            row.update(seconds=res.get("seconds"), worker=res.get("worker"), resumed=t.key in stored)
        else:
            row.update(status="failed", error=fail["error"] if fail else "not run", attempts=fail["attempts"]
                       if fail else 0, path_name=None)
            row.update({c: float("nan") for c in cols})
            row.update(seconds=float("nan"), worker=None, resumed=False)
        row["run_seed"] = t.run_seed
        row.update(devs[t.variant_seed])
        rows.append(row)
    df = pd.DataFrame(rows)
    for c in ("trained_converged",):
        if c in df:
            df[c] = df[c].astype("boolean")
    return df


def write_outputs(df, summary: dict[str, Any], out, *, failures: list[dict[str, Any]],
                  figures: bool = True) -> dict[str, FsPath]:
    """Write the table (Parquet, CSV), summary and failures (JSON) and figures (PNG) into ``out``.

    Every file is written atomically and replaced if it exists (they are
    derived from ``tasks/`` and the settings, so a rerun regenerates them).
    """
    _require("pyarrow")
    out = FsPath(out)
    files = {"parquet": out / "fleet.parquet", "csv": out / "fleet.csv", "summary": out / "summary.json",
             "failures": out / "failures.json"}
    with atomic_path(files["parquet"], overwrite=True) as tmp:
        df.to_parquet(tmp, index=False)
    atomic_write_text(files["csv"], df.to_csv(index=False), overwrite=True)
    atomic_write_text(files["summary"], json.dumps(summary, indent=2, allow_nan=False) + "\n", overwrite=True)
    atomic_write_text(files["failures"], json.dumps(failures, indent=2) + "\n", overwrite=True)
    if not figures:
        return files
    files.update(histogram=out / "reduction_hist.png", deviation=out / "reduction_vs_deviation.png")
    atomic_write_bytes(files["histogram"], to_png(reduction_histogram(df)), overwrite=True)
    atomic_write_bytes(files["deviation"], to_png(reduction_vs_deviation(df)), overwrite=True)
    if "trained_reduction_desired_arm" in df:
        files["trained_histogram"] = out / "trained_reduction_hist.png"
        atomic_write_bytes(files["trained_histogram"], to_png(reduction_histogram(
            df, column="trained_reduction_desired_arm", title="controllers trained on each robot")), overwrite=True)
    return files


# ============================================================================
# the study
# ============================================================================
@dataclass(frozen=True)
class _Study:
    """The arguments of :func:`run`, checked and resolved, as its steps need them."""

    ctrl_doc: dict[str, Any]      # the controller's JSON document
    ctrl_source: str              # its file name, or "controller"
    robots: int
    paths: list[str]
    variant_seed_start: int
    robot: str                    # the base robot spec
    base: Any                     # its parameters (load_robot)
    seed: int
    mode: str                     # training mode with train_per_robot
    options: dict[str, Any]       # what every task gets (see flexpath.studies.fleet.task)
    train_per_robot: bool
    train_max_iterations: int
    unit_calibration: bool
    out: Any
    force: bool
    scheduler: Any
    serial: bool
    n_workers: int | None
    dashboard: bool
    figures: bool


def _path_list(paths: Sequence[str] | str) -> list[str]:
    """The path specs as a list (a string is split at commas); each once, at least one."""
    if isinstance(paths, str):
        paths = [p.strip() for p in paths.split(",") if p.strip()]
    paths = list(paths)
    if not paths:
        raise ValueError("paths is empty; give at least one path spec (reference, circles, a CSV/TOML file)")
    if len(set(paths)) != len(paths):
        raise ValueError(f"paths {paths}: each path may appear once")
    return paths


def _is_serial(scheduler, *, n_workers: int | None, dashboard: bool) -> bool:
    """Whether the study runs in this process; without that, ``distributed`` must be installed."""
    serial = isinstance(scheduler, str) and scheduler == "serial"
    if scheduler is not None and (n_workers is not None or dashboard):
        log.warning("n_workers and dashboard apply to the local cluster only; ignored with scheduler=%r", scheduler)
    if not serial:
        _require("distributed")
    return serial


def _task_options(base, ctrl_doc: dict[str, Any], *, train_mode: str | None, train_per_robot: bool,
                  train_max_iterations: int, correction_limit_deg, unit_calibration: bool) -> dict[str, Any]:
    """What every task gets: the correction limit (default the robot type's) and the training settings."""
    mode = train_mode or ctrl_doc.get("trained_on", {}).get("mode") or "external"
    if mode not in ("external", "internal"):
        raise ValueError(f"train_mode {mode!r} is unknown; use 'external' or 'internal'")
    if correction_limit_deg is None:
        correction_limit_deg = learning_scales(base).correction_limit_deg
    return {"correction_limit_deg": limit_value(per_joint_limit(correction_limit_deg, "correction_limit_deg")),
            "train_per_robot": bool(train_per_robot), "train_mode": mode,
            "train_max_iterations": int(train_max_iterations), "unit_calibration": bool(unit_calibration)}


def _study(controller, *, robots: int, paths: Sequence[str] | str, variant_seed_start: int, train_per_robot: bool,
           scheduler, out, n_workers: int | None, robot: str, seed: int, train_mode: str | None,
           train_max_iterations: int, correction_limit_deg, force: bool, dashboard: bool, figures: bool,
           unit_calibration: bool) -> _Study:
    """Check :func:`run`'s arguments; a bad robot or controller fails here, before a cluster starts."""
    paths = _path_list(paths)
    if ":" in robot and not FsPath(robot).exists():
        raise ValueError(f"robot = {robot!r}: give the base robot (e.g. kr6); the fleet's robots are its "
                         "variants, chosen with robots and variant_seed_start")
    serial = _is_serial(scheduler, n_workers=n_workers, dashboard=dashboard)
    base = load_robot(robot)  # fail on a bad robot before a cluster starts
    ctrl_doc, ctrl_source = _controller_doc(controller)
    options = _task_options(base, ctrl_doc, train_mode=train_mode, train_per_robot=train_per_robot,
                            train_max_iterations=train_max_iterations, correction_limit_deg=correction_limit_deg,
                            unit_calibration=unit_calibration)
    return _Study(ctrl_doc=ctrl_doc, ctrl_source=ctrl_source, robots=robots, paths=paths,
                  variant_seed_start=variant_seed_start, robot=robot, base=base, seed=seed,
                  mode=options["train_mode"], options=options, train_per_robot=train_per_robot,
                  train_max_iterations=train_max_iterations, unit_calibration=unit_calibration, out=out,
                  force=force, scheduler=scheduler, serial=serial, n_workers=n_workers, dashboard=dashboard,
                  figures=figures)


def _stored_settings(st: _Study) -> dict[str, Any]:
    """What defines every task's numbers: a restart in ``out`` must have the same."""
    settings = {
        "controller_sha256": hashlib.sha256(json.dumps(st.ctrl_doc, sort_keys=True).encode()).hexdigest(),
        "robot": st.robot, "robot_source": st.base.source, "seed": int(st.seed),
        "correction_limit_deg": st.options["correction_limit_deg"], "train_per_robot": bool(st.train_per_robot),
    }
    if st.unit_calibration:
        settings["unit_calibration"] = True
    if st.train_per_robot:
        # every training setting, defaults included: a restart by a flexpath whose defaults
        # changed (e.g. the static compensation, the model prior) must not mix its units in
        train = TrainSettings(mode=st.mode, max_iterations=int(st.train_max_iterations)).to_dict()
        settings.update(train_mode=st.mode, train_max_iterations=int(st.train_max_iterations),
                        train_settings=json.loads(json.dumps(train)))
    return settings


def _open_store(st: _Study, tasks: list[FleetTask],
                sources: dict[str, dict[str, Any] | None]) -> tuple[StudyStore | None, dict[str, dict[str, Any]]]:
    """The study directory (None without ``out``) and the tasks it holds finished."""
    if st.out is None:
        return None, {}
    path_files = {spec: src["sha256"] for spec, src in sources.items() if src is not None}
    store = StudyStore(st.out)
    store.open(_stored_settings(st), path_files, force=st.force, path_slugs={p: _slug(p) for p in st.paths},
               run_info={"controller": st.ctrl_source, "robots": st.robots,
                         "variant_seed_start": st.variant_seed_start, "paths": st.paths,
                         "flexpath_version": __version__})
    stored: dict[str, dict[str, Any]] = {}
    for t in tasks:
        doc = store.load(t)
        if doc is not None:
            stored[t.key] = doc
    return store, stored


def _execute(st: _Study, todo: list[FleetTask], sources, outcomes: _Outcomes, on_event) -> None:
    """Run the tasks not yet finished: in this process, or on Dask (scratch space in ``out``)."""
    if st.serial:
        _run_serial(todo, st.ctrl_doc, st.options, sources, outcomes)
        return
    with contextlib.ExitStack() as stack:
        scratch = (FsPath(st.out) / "dask-scratch" if st.out is not None
                   else FsPath(stack.enter_context(tempfile.TemporaryDirectory(prefix="flexpath-fleet-"))))
        _run_dask(todo, st.ctrl_doc, st.options, sources, outcomes, scheduler=st.scheduler,
                  n_workers=st.n_workers, scratch=scratch, dashboard=st.dashboard, on_event=on_event)


def _warn_failures(failures: list[dict[str, Any]], n_run: int, out) -> None:
    """One warning for the tasks that failed twice, naming the first."""
    f0 = failures[0]
    log.warning("%d of %d tasks failed twice and have no result (first: %s on %s: %s); see "
                "df.attrs['failures']%s", len(failures), n_run, f0["path"], f0["robot"], f0["error"],
                f" and {FsPath(out) / 'failures.json'}" if out is not None else "")


def _finish(st: _Study, tasks: list[FleetTask], stored: dict[str, dict[str, Any]], todo: list[FleetTask],
            outcomes: _Outcomes, t_start: float):
    """The table with its summary, failures, files and counts in ``df.attrs``; the outputs written."""
    df = _table(tasks, outcomes, stored, train_per_robot=st.train_per_robot)
    summary = summarize(df)
    failures = list(outcomes.failures.values())
    if failures:
        _warn_failures(failures, len(todo), st.out)
    files = {}
    if st.out is not None:
        files = write_outputs(df, summary, st.out, failures=failures, figures=st.figures)
    scheduler = st.scheduler
    df.attrs["summary"] = summary
    df.attrs["failures"] = failures
    df.attrs["files"] = {k: str(v) for k, v in files.items()}
    df.attrs["study"] = {"n_tasks": len(tasks), "n_resumed": len(stored), "n_run": len(todo),
                         "n_failed": len(failures), "wall_s": time.perf_counter() - t_start,
                         "scheduler": "serial" if st.serial else (scheduler if isinstance(scheduler, str) or
                                                                  scheduler is None else "client")}
    return df


def run(controller, *, robots: int = 100, paths: Sequence[str] | str = ("reference",), variant_seed_start: int = 0,
        train_per_robot: bool = False, scheduler=None, out=None, n_workers: int | None = None,
        robot: str = "kr6", seed: int = 0, train_mode: str | None = None, train_max_iterations: int = 8,
        correction_limit_deg: float | Sequence[float] | None = None, force: bool = False, dashboard: bool = False, figures: bool = True,
        unit_calibration: bool = False, progress: Callable[[int, int], None] | None = None,
        on_event: Callable[[str, dict[str, Any]], None] | None = None):
    """How a controller trained on one robot does on a fleet of others.

    Evaluates ``controller`` against the standard controller on every robot
    ``robot:variant=S``, ``S = variant_seed_start … variant_seed_start + robots − 1``,
    on every path (and with ``train_per_robot`` also trains a controller per
    robot × path and evaluates it).

    Parameters
    ----------
    controller : FeedforwardController, dict or str or PathLike
        The fleet controller: object, its JSON document, or its file.
    robots : int
        Number of robots of the fleet.
    paths : sequence of str or str
        Path specs (``reference``, ``circles``, CSV/TOML files); a string is
        split at commas.
    variant_seed_start : int
        First variant seed.
    train_per_robot : bool
        Also train on each robot × path (≈ 10× the time of an evaluation).
    scheduler : None, str or distributed.Client
        None: a local Dask cluster of ``n_workers`` processes (default: one
        per core), scratch space in ``out/dask-scratch``; ``"tcp://HOST:PORT"``
        or a Client: the user's cluster, used as it is (its workers need
        flexpath[fleet] installed); ``"serial"``: in this process, no Dask.
    out : str or PathLike, optional
        Study directory: settings, one file per finished task (a restart
        resumes), table, summary, figures.  None: nothing is written and
        nothing resumes.
    n_workers : int, optional
        Worker processes of the local cluster.
    robot : str
        Base robot spec of the fleet (default ``kr6``); files must be
        readable by the workers.
    seed : int
        Study seed; each robot's runs draw from ``SeedSequence([seed, S])``.
    train_mode : {"external", "internal"}, optional
        Training mode with ``train_per_robot`` (default: the controller's own,
        else ``external``).
    train_max_iterations : int
        Robot runs per training at most.
    correction_limit_deg : float or sequence of 6 float, optional
        Bound on |q_c − q_d|, deg, one for all joints or one per joint; a
        controller exceeding it fails the task.  Default: the robot type's
        own (``learning_scales(robot).correction_limit_deg``; 5° on the KR6).
    force : bool
        Start over in an ``out`` that holds a study with other settings.
    unit_calibration : bool
        Each unit runs the controller with the static compensation of its own
        calibration run (its twin's device measures the static poses first:
        :meth:`~flexpath.controller.feedforward.FeedforwardController.for_unit`),
        as a cell that calibrates every robot at commissioning would.
    dashboard : bool
        Serve the Dask dashboard of the local cluster (localhost:8787).
    figures : bool
        Write the PNG figures into ``out`` (the table and summary always).
    progress : callable, optional
        ``progress(done, total)`` after every task (resumed tasks count as done).
    on_event : callable, optional
        ``on_event(kind, info)`` with kind ``"cluster"``, ``"finished"``,
        ``"retry"``, ``"failed"``.

    Returns
    -------
    pandas.DataFrame
        One row per robot × path in task order (robot-major): ``robot``,
        ``variant_seed``, ``path``, ``status`` (``ok`` / ``failed``),
        ``error``, ``attempts``, the metrics of :mod:`flexpath.studies.fleet.task`
        and the deviations of :mod:`flexpath.studies.fleet.deviation`.
        ``df.attrs`` holds ``summary`` (:func:`flexpath.studies.fleet.summarize`),
        ``failures`` (with tracebacks), ``study`` (counts, wall time) and
        ``files`` (written outputs).

    Raises
    ------
    MissingExtraError
        dask / pandas / pyarrow not installed.
    StudySettingsError
        ``out`` holds a study with other settings and not ``force``.
    ControllerError, RobotSpecError
        Invalid controller or base robot (before any task runs).

    Notes
    -----
    Dask starts its local workers with ``spawn``: a script that calls
    :func:`run` must guard its entry point (``if __name__ == "__main__":``).

    A failed task is retried once; if it fails again it is reported (row with
    ``status = "failed"``, ``summary["failures"]``, ``failures.json``) and the
    others go on.  A failed task has no result file, so a restart tries it again.

    Examples
    --------
    >>> from flexpath import fleet                                        # doctest: +SKIP
    >>> df = fleet.run("ctrl.json", robots=100, paths=("reference", "circles"), out="study")
    >>> df.attrs["summary"]["paths"]["reference"]["share_ge_50"]
    """
    _require("pandas")
    t_start = time.perf_counter()
    st = _study(controller, robots=robots, paths=paths, variant_seed_start=variant_seed_start,
                train_per_robot=train_per_robot, scheduler=scheduler, out=out, n_workers=n_workers, robot=robot,
                seed=seed, train_mode=train_mode, train_max_iterations=train_max_iterations,
                correction_limit_deg=correction_limit_deg, force=force, dashboard=dashboard, figures=figures,
                unit_calibration=unit_calibration)
    tasks = make_tasks(robots=robots, paths=st.paths, variant_seed_start=variant_seed_start, robot=robot, seed=seed)
    sources = _path_sources(st.paths)
    store, stored = _open_store(st, tasks, sources)
    todo = [t for t in tasks if t.key not in stored]
    log.info("fleet study: %d tasks, %d finished before, %d to run", len(tasks), len(stored), len(todo))
    outcomes = _Outcomes(store, len(tasks), len(stored), progress, on_event)
    if todo:
        _execute(st, todo, sources, outcomes, on_event)
    return _finish(st, tasks, stored, todo, outcomes, t_start)
