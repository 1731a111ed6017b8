"""Paths: full-speed planning, inverse kinematics, built-in test paths, user path files.

Public API
----------
* :class:`Path`, :class:`PathError` — the planned path and the refusal of one;
* :func:`load_path` — a built-in name, a ``.toml`` move program, a ``.csv``
  timed TCP path, the robot's own joint path (``t,A1..A6`` CSV) or a run
  record (``.h5``) → :class:`Path` for a robot model;
* :func:`read_joint_path_csv`, :func:`read_record_path`, :func:`joint_path`,
  :func:`write_joint_path_csv` — the robot's own path (:mod:`.joints`);
* :func:`plan_path` with the moves :class:`Lin`, :class:`Circ`,
  :class:`Circle`, :class:`Wait` and :class:`PlannerLimits`;
* :func:`solve_ik` — inverse kinematics of whole trajectories;
* :func:`write_path_csv`;
* :data:`BUILTIN_PATHS`, :data:`TEST_PATHS` (the generalisation test paths),
  :data:`NAMED_PATHS` (both), :func:`builtin_path`.
"""

from flexpath.paths.builtin import BUILTIN_PATHS, NAMED_PATHS, TEST_PATHS, builtin_path
from flexpath.paths.ik import solve_ik
from flexpath.paths.io import load_path, read_path_csv, read_path_toml, write_path_csv
from flexpath.paths.joints import joint_path, read_joint_path_csv, read_record_path, write_joint_path_csv
from flexpath.paths.path import Path, PathError
from flexpath.paths.planner import TOOL_DOWN, Circ, Circle, Lin, PlannerLimits, Wait, path_kinematics, plan_path

__all__ = [
    "Path",
    "PathError",
    "load_path",
    "read_path_csv",
    "read_path_toml",
    "write_path_csv",
    "read_joint_path_csv",
    "read_record_path",
    "joint_path",
    "write_joint_path_csv",
    "plan_path",
    "path_kinematics",
    "Lin",
    "Circ",
    "Circle",
    "Wait",
    "PlannerLimits",
    "TOOL_DOWN",
    "solve_ik",
    "BUILTIN_PATHS",
    "TEST_PATHS",
    "NAMED_PATHS",
    "builtin_path",
]
