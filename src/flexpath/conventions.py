"""Conventions used everywhere in flexpath — written once.

Units
-----
SI inside the library: metres, radians, seconds, newton-metres.  Degrees and
millimetres appear only at the edges (RSI telegrams, CSV files that say so,
reports).

Signal shapes
-------------
Time first in every signal array:

* joint signals ``q_*``: ``(N, N_JOINTS)`` radians, sample ``k`` at
  ``t[k] = k * cycle_s`` on the robot clock;
* TCP positions ``x_*``: ``(N, 3)`` metres in the robot base frame;
* orientations ``R_*``: ``(N, 3, 3)`` rotation matrices (base ← tool);
* quaternions, where they appear in files: ``(qw, qx, qy, qz)``.

Names of signals (paper notation in brackets):

* ``q_desired`` [q_d]  inverse kinematics of the desired TCP path,
* ``q_command`` [q_c]  what is sent to the robot's position controller,
* ``q_motor``   [q]    measured motor-side angles, in joint units,
* ``q_arm``     [q_a]  arm-side angles (only the twin knows them),
* ``x_motor``   [x = f(q)]  TCP computed from the encoders,
* ``x_arm``     [x_a]  true TCP (twin) or externally measured TCP.
"""

from __future__ import annotations

import numpy as np

#: Number of robot axes handled by flexpath.
N_JOINTS: int = 6

#: Default command cycle of the robot interface (KRC1 / RSI ``#IPO``), s.
CYCLE_S: float = 0.012

#: Fast command cycle of RSI ``#IPO_FAST``, s.
CYCLE_FAST_S: float = 0.004

#: Cycles that flexpath accepts, s.
SUPPORTED_CYCLES_S: tuple[float, ...] = (CYCLE_FAST_S, CYCLE_S)

M_TO_MM: float = 1000.0
RAD_TO_DEG: float = 180.0 / np.pi
DEG_TO_RAD: float = np.pi / 180.0


def time_axis(n: int, cycle_s: float = CYCLE_S) -> np.ndarray:
    """Robot-clock time stamps ``t[k] = k * cycle_s`` of ``n`` cycles, s."""
    return np.arange(n) * cycle_s


def check_cycle(cycle_s: float) -> float:
    """Return ``cycle_s`` if it is one of :data:`SUPPORTED_CYCLES_S`.

    Raises
    ------
    ValueError
        If the cycle is not supported; the message lists the supported ones.
    """
    for c in SUPPORTED_CYCLES_S:
        if abs(cycle_s - c) < 1e-9:
            return c
    ms = ", ".join(f"{c * 1e3:g} ms" for c in SUPPORTED_CYCLES_S)
    raise ValueError(f"cycle {cycle_s * 1e3:g} ms is not supported; use one of {ms}")
