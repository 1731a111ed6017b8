"""What no controller of the robot type can reach on one unit: its geometry.

A controller learned on one robot knows the type, not the unit.  A unit's
link lengths and encoder zeros (``kr6:variant=SEED``: ±0.5 mm, ±0.01°, and the
mastering offset of its own gears) move its TCP away from the nominal one even
if its joints follow the commands exactly.  The twin registers every measured
TCP over static poses (:meth:`~flexpath.twin.plant.TwinPlant.arm_frame`), so
the constant part of that error is gone; what is left depends on the pose and
is path error.  With ``q_d`` the desired joint path and ``x_u``, ``x_n`` the
rigid TCPs of the unit and of the nominal robot (each in its registered
frame),

    e_geo(k) = T_p(k)ᵀ (x_u(q_d(k)) − x_n(q_d(k)))     (the 2-DOF path error of metrics.path_error)

and its rms over the motion mask is the **geometry floor** of the unit on
that path.  A type-level controller leaves about this much at least: its own
error adds to it, nearly in quadrature, so ``1 − floor / standard`` is about
the most it can show on the unit.  The bound is not strict — the two errors
can partly cancel (of 300 fleet tasks, 26 passed their bound, by at most 5
points).  Only the unit's own static calibration (``--unit-calibration``)
lifts it.
"""

from __future__ import annotations

from flexpath.conventions import CYCLE_S
from flexpath.evaluate.metrics import ErrorStats, error_stats, motion_frame, motion_mask, path_error
from flexpath.paths import load_path
from flexpath.paths.path import Path
from flexpath.twin.plant import TwinPlant

__all__ = ["geometry_floor"]


def geometry_floor(robot, path="reference", *, cycle_s: float = CYCLE_S) -> ErrorStats:
    """Desired−arm error a unit's geometry alone causes on a path (twin only), mm.

    Parameters
    ----------
    robot : str or RobotParams
        The unit, e.g. ``"kr6:variant=3"``; its nominal type is the reference.
    path : str or Path
        Path spec or planned path (planned for the nominal robot at ``cycle_s``).
    cycle_s : float
        Command cycle, s (the path's if a planned path is given).

    Returns
    -------
    ErrorStats
        rms / max of ``e_geo`` (module docstring) over the motion mask; zero
        for the nominal robot itself.

    Examples
    --------
    >>> from flexpath.evaluate import geometry_floor
    >>> geometry_floor("kr6:variant=3").rms_mm      # doctest: +SKIP
    0.15
    """
    if isinstance(path, Path):
        cycle_s = path.cycle_s
    unit = TwinPlant(robot, cycle_s=cycle_s)
    nominal = unit if unit.params.nominal() is unit.params else TwinPlant(unit.params.nominal(), cycle_s=cycle_s)
    if not isinstance(path, Path):
        path = load_path(path, unit.nominal_model, cycle_s=cycle_s)
    e = path_error(nominal.rigid_tcp(path.q), unit.rigid_tcp(path.q), motion_frame(path.x, cycle_s))
    return error_stats(e, mask=motion_mask(path.x, cycle_s))
