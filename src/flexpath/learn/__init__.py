"""The learning method (Lange & Hirzinger 1999, §2–3), independent of the plant.

* :mod:`.identify` — Level 1: joint impulse-response models (Eq. 1), recursive Kalman filter;
* :mod:`.servo` — Level 1, structured: the robot's servo cascade (position and velocity loops, the
  load of the nominal rigid-body model, friction) identified from one excited run, and its inverse;
* :mod:`.excitation` — the stochastic excitation that makes identification converge;
* :mod:`.optimize` — Level 2: optimal command modification of the lifted system (Eq. 3) in O(N);
* :mod:`.elastic` — a compliance model identified from the measured run (extends Eq. 7);
* :mod:`.feedforward` — Level 3: the feedforward controller of Eq. 4 on the servo model's inverse
  along the desired motion plus its gear deflection (optionally scheduled on the lever arms or the joint inertias, optionally
  A2/A3 coupled) and its JSON file;
* :mod:`.direct` — Level 3 refined directly on the predicted error of Eq. 3;
* :mod:`.static` — the static compensation (gear sag, joint zeros, a unit's link lengths) from
  the calibration poses, which Eq. 4 cannot express;
* :mod:`.driver` — the training driver (internal / external mode) over any plant;
* :mod:`.refine` — path mode: the command trajectory of one path, learned to the end;
* :mod:`.ilc` — the textbook P-type ILC, the baseline of ``benchmarks``.
"""

from .feedforward import (ControllerError, FeedforwardController, fit_feedforward, gear_deflection, lever_arms,
                          model_inverse_coefficients, schedule_values)
from .identify import JointModel, identify
from .ilc import IlcResult, p_type_ilc
from .optimize import dense_solve, solve_commands, solve_terms
from .driver import TrainResult, TrainSettings, cartesian_error, learn_step, train, train_twin
from .refine import PathCommands, RefineSettings, load_controller, refine_twin  # (refine(): flexpath.learn.refine.refine)
from .servo import ServoModel, identify_servo, load_torque
from .static import StaticCompensation, fit_static

__all__ = [
    "ControllerError",
    "FeedforwardController",
    "IlcResult",
    "JointModel",
    "PathCommands",
    "RefineSettings",
    "ServoModel",
    "StaticCompensation",
    "TrainResult",
    "TrainSettings",
    "cartesian_error",
    "dense_solve",
    "fit_feedforward",
    "gear_deflection",
    "fit_static",
    "identify",
    "identify_servo",
    "learn_step",
    "load_controller",
    "lever_arms",
    "load_torque",
    "model_inverse_coefficients",
    "p_type_ilc",
    "refine_twin",
    "schedule_values",
    "solve_commands",
    "solve_terms",
    "train",
    "train_twin",
]
