"""Joint limits of a robot: position range and maximum speed per axis."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..conventions import DEG_TO_RAD


@dataclass(frozen=True)
class JointLimits:
    """Position and speed limits of the six axes.

    Attributes
    ----------
    lower, upper : (6,) ndarray
        Joint position limits, rad.
    max_speed : (6,) ndarray
        Maximum joint speeds, rad/s.
    """

    lower: np.ndarray
    upper: np.ndarray
    max_speed: np.ndarray

    @classmethod
    def from_degrees(cls, lower_deg, upper_deg, max_speed_deg_s) -> "JointLimits":
        """Build from values in degrees and degrees per second."""
        return cls(
            lower=np.asarray(lower_deg, float) * DEG_TO_RAD,
            upper=np.asarray(upper_deg, float) * DEG_TO_RAD,
            max_speed=np.asarray(max_speed_deg_s, float) * DEG_TO_RAD,
        )


#: KR 6/2 limits (DOMAIN §4): A1 ±185, A2 −155/+35, A3 −130/+154, A4 ±350,
#: A5 ±130, A6 ±350 degrees; 156, 156, 156, 343, 362, 659 °/s.
KR6_LIMITS = JointLimits.from_degrees(
    [-185, -155, -130, -350, -130, -350],
    [185, 35, 154, 350, 130, 350],
    [156, 156, 156, 343, 362, 659],
)
