"""Fleet studies: how a controller trained on one robot does on a hundred others.

The paper tests its controller on *one* second robot of the same type (−48 %
desired − arm rms).  A fleet study asks the question for a whole production
batch: ``robots`` variants ``kr6:variant=S`` (manufacturing scatter of gear
stiffness, damping, friction, motor inertia, link lengths and encoder
offsets, see :func:`flexpath.robot.params.draw_variant`) × ``paths``, each
evaluated against the standard controller on the twin — on Dask worker
processes, locally or on a cluster.

* :func:`run` — the study (``flexpath fleet`` on the command line);
* :func:`summarize` — median / 5th / 95th percentile of the reduction, worst
  robot, share of robots with ≥ 50 %, rank correlations with each tolerance;
* :func:`robot_deviations` — one robot's deviations from the nominal robot;
* :mod:`.plots` — histogram of reductions, reduction against deviation.

Dask, pandas and pyarrow are the optional extra ``fleet``
(``pip install 'flexpath[fleet]'``); they are imported only when a study
runs, so this package imports without them.
"""

from flexpath.studies.fleet.deviation import PARAMETER_GROUPS, robot_deviations
from flexpath.studies.fleet.store import StudySettingsError
from flexpath.studies.fleet.study import MAX_ATTEMPTS, MissingExtraError, make_tasks, run, write_outputs
from flexpath.studies.fleet.summary import CLAIM_REDUCTION, rank_correlation, summarize
from flexpath.studies.fleet.task import FleetTask, run_task

__all__ = [
    "CLAIM_REDUCTION",
    "FleetTask",
    "MAX_ATTEMPTS",
    "MissingExtraError",
    "PARAMETER_GROUPS",
    "StudySettingsError",
    "make_tasks",
    "rank_correlation",
    "robot_deviations",
    "run",
    "run_task",
    "summarize",
    "write_outputs",
]
