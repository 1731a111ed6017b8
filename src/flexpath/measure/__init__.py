"""External TCP measurement: the trilaterating device and its calibration.

* :mod:`.tracker` — the simulated laser-tracker-like device
  (:class:`TrackerParams`, :func:`trilaterate`, :func:`simulate_tracker`);
* :mod:`.calibrate` — frame registration from static poses, clock
  synchronisation from motion, and mapping device samples to the robot frame
  and cycle (:class:`Calibration`, :func:`calibrate_static`,
  :func:`estimate_clock`, :func:`to_robot`).
"""

from .calibrate import (
    Calibration,
    CalibrationError,
    ClockEstimate,
    calibrate_static,
    estimate_clock,
    match_windows,
    register_frames,
    static_means,
    static_windows,
    to_robot,
)
from .tracker import TrackerParams, simulate_tracker, trilaterate

__all__ = [
    "Calibration",
    "CalibrationError",
    "ClockEstimate",
    "TrackerParams",
    "calibrate_static",
    "estimate_clock",
    "match_windows",
    "register_frames",
    "simulate_tracker",
    "static_means",
    "static_windows",
    "to_robot",
    "trilaterate",
]
