"""Training: the method's levels run over any plant, in internal or external mode, and path mode.

The learner only talks to a :class:`flexpath.plant.Plant` and the nominal kinematics of the robot
type; it does not know whether the plant is the twin, a real robot over RSI or recorded logs.

* :mod:`.settings` — :class:`TrainSettings`, grouped per level;
* :mod:`.driver` — :func:`learn_step` (one iteration), :func:`train` (the loop over a workspace);
* :mod:`.errors` — the errors training minimises (Eq. 2, 5–6) and the measured Δx (Eq. 7);
* :mod:`.level3` — Level 3's fit: the ridges, the model inverse, the direct refinement;
* :mod:`.refine` — path mode: the command trajectory of one path, learned to the end.
"""

from flexpath.training.driver import TrainResult, learn_step, train
from flexpath.training.errors import cartesian_error
from flexpath.training.refine import RefineResult, RefineSettings, refine
from flexpath.training.settings import TrainSettings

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
