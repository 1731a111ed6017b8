"""The paper's mathematics (Lange & Hirzinger 1999, §2–3), as pure functions of arrays.

* :mod:`.identify` — Level 1: identification of the joint impulse-response models (Eq. 1) by a recursive
  Kalman filter (:mod:`.rls`); the models themselves are :mod:`.joint_model`;
* :mod:`.servo` — Level 1, structured: the robot's servo cascade identified from one excited run, and its inverse;
* :mod:`.excitation` — the stochastic excitation that makes identification converge;
* :mod:`.optimize` — Level 2: optimal command modification of the lifted system (Eq. 3) in O(N);
  :mod:`.lifted` — the lifted system itself and the dense reference solves;
* :mod:`.feedforward` — Level 3: the regressors, schedules and target of Eq. 4 (the controller itself is
  :mod:`flexpath.controller`);
* :mod:`.direct` — Level 3 refined directly on the predicted error of Eq. 3;
* :mod:`.elastic` — a compliance model identified from the measured run (extends Eq. 7);
* :mod:`.static` — the static compensation (gear sag, joint zeros, a unit's link lengths);
* :mod:`.calibration`, :mod:`.registration`, :mod:`.clock` — the external device's frame and clock.
"""

from flexpath.method.calibration import Calibration, CalibrationError
from flexpath.method.clock import ClockEstimate, estimate_clock, to_robot
from flexpath.method.feedforward import (
    ControllerError,
    gear_deflection,
    lever_arms,
    model_inverse_coefficients,
    schedule_values,
)
from flexpath.method.identify import JointModel, identify
from flexpath.method.optimize import dense_solve, solve_commands, solve_terms
from flexpath.method.registration import (
    calibrate_static,
    match_windows,
    register_frames,
    static_means,
    static_windows,
)
from flexpath.method.servo import ServoModel, identify_servo, load_torque
from flexpath.method.static import StaticCompensation, fit_static

__all__ = [
    "calibrate_static",
    "Calibration",
    "CalibrationError",
    "ClockEstimate",
    "ControllerError",
    "dense_solve",
    "estimate_clock",
    "fit_static",
    "gear_deflection",
    "identify",
    "identify_servo",
    "JointModel",
    "lever_arms",
    "load_torque",
    "match_windows",
    "model_inverse_coefficients",
    "register_frames",
    "schedule_values",
    "ServoModel",
    "solve_commands",
    "solve_terms",
    "static_means",
    "static_windows",
    "StaticCompensation",
    "to_robot",
]
