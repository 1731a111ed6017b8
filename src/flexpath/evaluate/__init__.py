"""Path errors in the coordinate system of motion, Table 1 metrics, ISO 9283.

* :mod:`.metrics` — ``T_p`` (Figure 6, Eq. 5–6), the motion mask, the 2-DOF
  path error and the rms / max statistics of Table 1 (``path_metrics``), the
  error split into its slow part and its vibration (``band_split``);
* :mod:`.iso9283` — path accuracy ``AT_p`` and repeatability ``RT_p``.
"""

from flexpath.evaluate.iso9283 import Iso9283Result, iso9283_path, plane_crossings
from flexpath.evaluate.metrics import (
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
    "PAD_S",
    "V_MIN_M_S",
    "ErrorStats",
    "PathMetrics",
    "Iso9283Result",
    "band_split",
    "error_stats",
    "iso9283_path",
    "motion_direction",
    "motion_frame",
    "motion_mask",
    "path_error",
    "path_metrics",
    "plane_crossings",
    "reduction",
]
