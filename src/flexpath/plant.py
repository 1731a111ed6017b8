"""The plant protocol: the seam between learning and whatever runs the commands.

The learning code (:mod:`flexpath.training`) only ever calls ``plant.run``.  The
digital twin (:class:`flexpath.twin.plant.TwinPlant`), a real robot over RSI
and a log importer all implement it, so the same training driver learns on
any of them.  Besides the plant, the learning code uses the *nominal*
kinematics of the robot type (:class:`Kinematics`, e.g.
:class:`flexpath.robot.RobotModel`): TCP Jacobians for Eq. 2, the lever
arms of a scheduled controller, and the rigid-body torques (``motion_torques``)
and gear stiffness (``params``) of the gear deflection.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from flexpath.paths.path import Path
from flexpath.records import Record


@runtime_checkable
class Kinematics(Protocol):
    """The nominal kinematics of a robot type, as the learning code uses them."""

    def jacobians(self, Q: np.ndarray) -> np.ndarray:
        """TCP Jacobians ``(N, 6, 6)`` (rows ``[v; ω]``, base-aligned) for joint angles ``(N, 6)`` rad."""
        ...

    def fk_many(self, Q: np.ndarray, *, rotations: bool = False):
        """TCP positions ``(N, 3)`` m [and rotations ``(N, 3, 3)``] for joint angles ``(N, 6)`` rad."""
        ...


@runtime_checkable
class Plant(Protocol):
    """Anything that can execute a joint command trajectory and report it."""

    #: Command cycle of the plant, s.
    cycle_s: float

    def run(self, path: Path, q_command: np.ndarray, *, external: bool = False) -> Record:
        """Execute ``q_command`` ``(N, 6)`` rad along ``path`` and record it.

        Parameters
        ----------
        path : Path
            The desired path (its ``q`` and ``x`` go into the record).
        q_command : (N, 6) ndarray
            Joint commands, one row per cycle, rad.
        external : bool
            Also measure the TCP with the external device (costly on a real
            cell: the driver counts these runs).

        Returns
        -------
        Record
            With ``x_external`` (and ``tracker``) filled when ``external``.
        """
        ...
