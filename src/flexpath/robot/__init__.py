"""The robot type: its file, its kinematics and dynamics (Pinocchio), its limits, its set-up from a URDF.

* :mod:`.params` — robot specs (``kr6``, ``kr6:variant=SEED``, user TOML / URDF);
* :mod:`.derive` — a robot from its URDF alone: the parameters a URDF lacks, derived from
  the robot's own inertias (``flexpath robot init``), and the learning scales of a robot type;
* :mod:`.explain` — what a robot file makes of a robot (``flexpath robot show/check``);
* :mod:`.model` — :class:`RobotModel`: forward kinematics, TCP Jacobians, gravity, inertia;
* :mod:`.stability` — :func:`check_dynamics` → :class:`DynamicsReport` (modes, damping,
  servo-loop stability, integration step), :class:`DynamicsError`;
The simulated robot built from a robot file is :mod:`flexpath.twin`.
"""

from flexpath.robot.limits import KR6_LIMITS, JointLimits
from flexpath.robot.model import RobotModel
from flexpath.robot.params import RobotParams, RobotSpecError, load_robot
from flexpath.robot.stability import DynamicsError, DynamicsReport, check_dynamics

__all__ = [
    "KR6_LIMITS",
    "DynamicsError",
    "DynamicsReport",
    "JointLimits",
    "RobotModel",
    "RobotParams",
    "RobotSpecError",
    "check_dynamics",
    "load_robot",
]
