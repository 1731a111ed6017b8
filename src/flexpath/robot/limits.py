"""Joint limits of a robot: position range and maximum speed per axis."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flexpath.conventions import DEG_TO_RAD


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


def per_joint_limit(value, what: str) -> np.ndarray:
    """A limit given as one number for all joints or as six, as a (6,) array (finite, > 0).

    Files written before per-joint correction limits hold a scalar; newer ones
    a list of six.  ``what`` names the file and field in the error.
    """
    items = value if isinstance(value, (list, tuple, np.ndarray)) else [value]
    if any(isinstance(v, (str, bytes, bool, np.bool_)) for v in np.ravel(np.asarray(items, dtype=object))):
        raise ValueError(f"{what}: expected one number or six (A1..A6), got {value!r}")
    try:
        a = np.asarray(value, dtype=float)
        out = np.broadcast_to(a, (6,)).copy() if a.ndim <= 1 else None
    except (TypeError, ValueError):
        out = None
    if out is None or (np.ndim(value) == 1 and np.size(value) != 6):
        raise ValueError(f"{what}: expected one number or six (A1..A6), got {value!r}")
    if not np.all(np.isfinite(out)) or np.any(out <= 0):
        raise ValueError(f"{what}: must be finite and > 0 on every joint, got {value!r}")
    return out


def limit_value(limit) -> float | list[float]:
    """A per-joint limit as written to a file: one number if all joints share it, else six."""
    a = np.broadcast_to(np.asarray(limit, dtype=float), (6,))
    return float(a[0]) if np.all(a == a[0]) else [float(v) for v in a]
