"""Training: the method's levels run over any plant, in internal or external mode, and path mode.

The learner only talks to a :class:`flexpath.plant.Plant` and the nominal kinematics of the robot
type; it does not know whether the plant is the twin, a real robot over RSI or recorded logs.

* :mod:`.driver` — :class:`TrainSettings`, :func:`learn_step` (one iteration), :func:`train`;
* :mod:`.refine` — path mode: the command trajectory of one path, learned to the end.
"""

from flexpath.training.driver import TrainResult, TrainSettings, cartesian_error, learn_step, train
from flexpath.training.refine import RefineResult, RefineSettings, refine

__all__ = [
    "cartesian_error",
    "learn_step",
    "refine",
    "RefineResult",
    "RefineSettings",
    "train",
    "TrainResult",
    "TrainSettings",
]
