"""The desired path: TCP poses and joint angles at the command cycle."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Path:
    """A desired path sampled at the robot's command cycle.

    Attributes
    ----------
    name : str
        ``"reference"``, ``"circles"``, a file name, …
    cycle_s : float
        Command cycle, s.
    x : (N, 3) ndarray
        Desired TCP positions, m, base frame.
    R : (N, 3, 3) ndarray
        Desired TCP orientations (base ← tool).
    q : (N, 6) ndarray
        Desired joint angles (inverse kinematics of ``x``, ``R``), rad.
    meta : dict
        Planner settings, limits used, source file …
    """

    name: str
    cycle_s: float
    x: np.ndarray
    R: np.ndarray
    q: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def n(self) -> int:
        """Number of cycles."""
        return int(self.x.shape[0])

    @property
    def t(self) -> np.ndarray:
        """Robot-clock time stamps, s."""
        return np.arange(self.n) * self.cycle_s
