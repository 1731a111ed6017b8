"""The plant protocol: the seam between learning and whatever runs the commands.

The learning code (:mod:`flexpath.learn`) only ever calls ``plant.run``.  The
digital twin (:class:`flexpath.robot.twin.TwinPlant`), a real robot over RSI
and a log importer all implement it, so the same training driver learns on
any of them.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from .paths.path import Path
from .records import Record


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
