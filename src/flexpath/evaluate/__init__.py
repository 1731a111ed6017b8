"""Path errors in the coordinate system of motion, Table 1 metrics, ISO 9283.

* :mod:`.metrics` — ``T_p`` (Figure 6, Eq. 5–6), the motion mask, the 2-DOF
  path error and the rms / max statistics of Table 1 (``path_metrics``), the
  error split into its slow part and its vibration (``band_split``);
* :mod:`.geometry` — the error a unit's own link lengths and encoder zeros
  leave under any controller of its type (``geometry_floor``, twin only);
* :mod:`.iso9283` — path accuracy ``AT_p`` and repeatability ``RT_p``.
"""

from .compare import Comparison, compare
from .geometry import geometry_floor
from .iso9283 import Iso9283Result, iso9283_path, plane_crossings
from .metrics import (
    PAD_S,
    V_MIN_M_S,
    ErrorStats,
    PathMetrics,
    band_split,
    error_stats,
    motion_direction,
    motion_frame,
    motion_mask,
    path_error,
    path_metrics,
    reduction,
)

__all__ = [
    "Comparison",
    "compare",
    "PAD_S",
    "V_MIN_M_S",
    "ErrorStats",
    "PathMetrics",
    "Iso9283Result",
    "band_split",
    "error_stats",
    "geometry_floor",
    "iso9283_path",
    "motion_direction",
    "motion_frame",
    "motion_mask",
    "path_error",
    "path_metrics",
    "plane_crossings",
    "reduction",
]
