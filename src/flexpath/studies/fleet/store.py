"""The study directory: stored settings and one result file per finished task.

Layout of ``DIR``::

    study.json        settings of the study (what a restart must match)
    tasks/KEY.json    one per finished task, written atomically when it finishes
    failures.json     tasks of the last run that failed twice (robot, path, error)
    fleet.parquet, fleet.csv, summary.json, reduction_hist.png, reduction_vs_deviation.png
    dask-scratch/     scratch space of the local Dask cluster

A restart skips every task whose file exists.  The task *set* may change
between runs (more robots, another path: only the new tasks run), but the
settings that change a task's numbers — controller, base robot, seeds,
training options (with per-robot training every ``TrainSettings`` field,
defaults included, so a flexpath with other defaults does not mix its units
in), the content of a path file used before — may not: a restart with other
settings is refused unless ``force`` discards the finished tasks.
"""

from __future__ import annotations

import json
import logging
from datetime import datetime, timezone
from pathlib import Path as FsPath
from typing import Any

from flexpath.io import atomic_write_text
from flexpath.studies.fleet.task import FleetTask

log = logging.getLogger(__name__)

__all__ = ["StudySettingsError", "StudyStore", "STUDY_FORMAT", "TASK_FORMAT"]

STUDY_FORMAT = "flexpath-fleet-study"
TASK_FORMAT = "flexpath-fleet-task"
FORMAT_VERSION = 1


def _differences(key: str, old: Any, new: Any) -> list[str]:
    """``key = old, now new`` for a changed setting; per field for a group (a dict) of them."""
    if isinstance(new, dict) and old is None:
        return [f"{key} not stored (a study of an earlier flexpath)"]
    if isinstance(old, dict) and isinstance(new, dict):
        return [f"{key}.{k} = {old.get(k)!r}, now {new.get(k)!r}"
                for k in sorted(set(old) | set(new)) if old.get(k) != new.get(k)]
    return [] if old == new else [f"{key} = {old!r}, now {new!r}"]


class StudySettingsError(ValueError):
    """A study directory holds a study with other settings; the message lists them."""


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


class StudyStore:
    """Settings and finished tasks of one study directory.

    Parameters
    ----------
    root : str or PathLike
        The study directory (created if missing).
    """

    def __init__(self, root) -> None:
        self.root = FsPath(root)
        self.tasks_dir = self.root / "tasks"

    @property
    def settings_file(self) -> FsPath:
        return self.root / "study.json"

    def task_file(self, key: str) -> FsPath:
        return self.tasks_dir / f"{key}.json"

    # ------------------------------------------------------------------ settings
    def open(self, settings: dict[str, Any], path_files: dict[str, str], *, run_info: dict[str, Any],
             path_slugs: dict[str, str] | None = None, force: bool = False) -> None:
        """Create the study or check that a restart has the stored settings.

        Parameters
        ----------
        settings : dict
            What defines every task's numbers (compared key by key).
        path_files : dict
            Path spec → SHA-256 of the file's content (files only).  A file
            whose finished tasks are stored must still have the content they
            used; a file without finished tasks (new, or all its tasks
            failed) may change.
        path_slugs : dict, optional
            Path spec → the suffix of its task keys (``robot00007-SLUG``),
            to find a path's finished tasks; default: every stored file counts.
        run_info : dict
            Informational (task set of this run); stored, never compared.
        force : bool
            Discard finished tasks and stored settings instead of refusing.

        Raises
        ------
        StudySettingsError
            The directory holds a study with other settings (and not ``force``).
        """
        if self.root.exists() and not self.root.is_dir():
            raise NotADirectoryError(f"{self.root}: exists and is not a directory; choose another --out")
        self.tasks_dir.mkdir(parents=True, exist_ok=True)
        stored = self._read_settings()
        if stored is not None and not force:
            diffs = [d for k, v in settings.items() for d in _differences(k, stored["settings"].get(k), v)]
            diffs += [f"{k} = {v!r} (stored setting not given now)"
                      for k, v in stored["settings"].items() if k not in settings]
            old_files = stored.get("path_files", {})
            done = self.finished_keys()

            def used(spec: str) -> bool:
                slug = (path_slugs or {}).get(spec)
                return slug is None or any(k.endswith(f"-{slug}") for k in done)

            diffs += [f"path file {spec!r} changed since its finished tasks used it (sha256 "
                      f"{old_files[spec][:12]}…, now {sha[:12]}…)" for spec, sha in path_files.items()
                      if spec in old_files and old_files[spec] != sha and used(spec)]
            if diffs:
                n = len(self.finished_keys())
                raise StudySettingsError(
                    f"{self.settings_file}: this study was run with other settings: {'; '.join(diffs)}. "
                    f"Rerun with the stored settings to resume, choose another output directory, or pass "
                    f"--force (force=True) to discard its {n} finished task(s) and start over"
                )
            path_files = {**old_files, **path_files}
        elif stored is not None and force:
            removed = self.discard_tasks()
            log.warning("%s: force: discarded %d finished task(s) of a study with other settings",
                        self.root, removed)
        doc = {"format": STUDY_FORMAT, "version": FORMAT_VERSION,
               "created": stored["created"] if stored is not None and not force else _now(),
               "settings": settings, "path_files": path_files, "last_run": {**run_info, "started": _now()}}
        atomic_write_text(self.settings_file, json.dumps(doc, indent=2) + "\n", overwrite=True)

    def _read_settings(self) -> dict[str, Any] | None:
        f = self.settings_file
        if not f.exists():
            if self.finished_keys():
                raise StudySettingsError(
                    f"{self.root}: has task results but no study.json, so its settings are unknown; "
                    "choose another output directory or pass --force (force=True) to start over"
                )
            return None
        try:
            doc = json.loads(f.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise StudySettingsError(f"{f}: unreadable study settings ({exc}); pass --force to start over") from None
        if not isinstance(doc, dict) or doc.get("format") != STUDY_FORMAT or "settings" not in doc:
            raise StudySettingsError(f"{f}: not a flexpath fleet study; choose another output directory")
        if doc.get("version") != FORMAT_VERSION:
            raise StudySettingsError(
                f"{f}: study format version {doc.get('version')!r}, this flexpath reads {FORMAT_VERSION}; "
                "use the flexpath that made it, or pass --force to start over"
            )
        return doc

    # ------------------------------------------------------------------ tasks
    def finished_keys(self) -> set[str]:
        """Keys of the tasks with a result file."""
        if not self.tasks_dir.is_dir():
            return set()
        return {p.stem for p in self.tasks_dir.glob("*.json")}

    def load(self, task: FleetTask) -> dict[str, Any] | None:
        """The stored document of ``task`` (``result``, ``attempts``, ``finished`` …), or None.

        None if it has no file, or an unusable one (logged; the task runs again).
        """
        f = self.task_file(task.key)
        if not f.is_file():
            return None
        try:
            doc = json.loads(f.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            log.warning("%s: unreadable (%s); the task runs again", f, exc)
            return None
        if (not isinstance(doc, dict) or doc.get("format") != TASK_FORMAT
                or doc.get("task") != task.to_dict() or not isinstance(doc.get("result"), dict)):
            log.warning("%s: not the result of %s on %s; the task runs again", f, task.robot, task.path)
            return None
        return doc

    def save(self, task: FleetTask, result: dict[str, Any], *, attempts: int) -> FsPath:
        """Write the result of a finished task atomically."""
        doc = {"format": TASK_FORMAT, "version": FORMAT_VERSION, "task": task.to_dict(),
               "finished": _now(), "attempts": attempts, "result": result}
        return atomic_write_text(self.task_file(task.key), json.dumps(doc, indent=1) + "\n", overwrite=True)

    def discard_tasks(self) -> int:
        n = 0
        for p in self.tasks_dir.glob("*.json"):
            p.unlink()
            n += 1
        return n
