"""Standard controller against a learned one, on any robot and path of the twin (or of the MuJoCo cell)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from flexpath.controller.files import for_unit
from flexpath.conventions import CYCLE_S, DEG_TO_RAD
from flexpath.evaluate.metrics import PathMetrics, path_metrics, reduction
from flexpath.paths import load_path
from flexpath.paths.path import Path
from flexpath.robot.derive import correction_limits_deg
from flexpath.twin.mujoco_plant import MujocoPlant
from flexpath.twin.plant import TwinPlant

#: The plants a comparison runs on (``engine``): the digital twin, or the independent MuJoCo cell
#: (:class:`flexpath.twin.mujoco_plant.MujocoPlant`, extra ``[mujoco]``).
PLANTS: dict[str, type] = {"twin": TwinPlant, "mujoco": MujocoPlant}


@dataclass(frozen=True)
class Comparison:
    """Table 1 metrics with the standard and the learned controller.

    ``to_dict()`` gives ``{"standard": {...}, "controller": {...},
    "reduction": {"desired_motor": 0.83, ...}}``.
    """

    robot: str
    path: str
    standard: PathMetrics
    controller: PathMetrics
    standard_record: Any = None
    controller_record: Any = None

    @property
    def reduction(self) -> dict[str, float]:
        return reduction(self.standard, self.controller)

    def to_dict(self) -> dict[str, Any]:
        return {"robot": self.robot, "path": self.path, "standard": self.standard.to_dict(),
                "controller": self.controller.to_dict(), "reduction": self.reduction}


def compare(controller, robot: str = "kr6", path="reference", *, seed: int = 0,
            cycle_s: float | None = None, correction_limit_deg: float | np.ndarray | None = None,
            keep_records: bool = False, unit_calibration=None, engine: str = "twin") -> Comparison:
    """Run ``path`` on the twin ``robot`` with the standard and the given controller.

    Parameters
    ----------
    controller : FeedforwardController
        The learned controller (its cycle is used unless ``cycle_s`` is given).
    robot : str
        Robot spec of the twin that runs both.
    path : str or Path
        Path spec or planned path.
    seed : int
        Seed of the twin's scatter (both runs draw from one generator).
    correction_limit_deg : float or (6,) array_like, optional
        Bound on |q_c − q_d| that ``controller.apply`` enforces, deg, one for
        all joints or one per joint; default the robot type's own per joint
        (5° on the KR6: :func:`flexpath.robot.derive.correction_limits_deg`).
    unit_calibration : Calibration, str or PathLike, optional
        Run the controller with this unit's own static compensation
        (:func:`flexpath.controller.files.for_unit`): a calibration of the unit or
        its TOML file, or ``"twin"`` — the twin unit's device
        measures the static ``calibration`` path first (its own scatter, so
        the two runs compared are the same as without it).
    engine : {"twin", "mujoco"}
        The plant both run on (:data:`PLANTS`): the digital twin, or the MuJoCo
        cell built from the same robot file (its own gears and servo).

    Returns
    -------
    Comparison
    """
    cycle_s = cycle_s or getattr(controller, "cycle_s", CYCLE_S)
    if engine not in PLANTS:
        raise ValueError(f"engine {engine!r} unknown; use {', '.join(PLANTS)}")
    plant = PLANTS[engine](robot, cycle_s=cycle_s, seed=seed)
    if not isinstance(path, Path):
        path = load_path(path, plant.nominal_model, cycle_s=cycle_s)
    if correction_limit_deg is None:
        correction_limit_deg = correction_limits_deg(plant.params.nominal())
    if unit_calibration is not None:
        if isinstance(unit_calibration, str) and unit_calibration == "twin":
            unit_calibration = PLANTS[engine](robot, cycle_s=cycle_s, seed=seed + 1_000_003).calibration()
        controller = for_unit(controller, unit_calibration, plant.nominal_model)
    std = plant.run(path)
    q_c = controller.apply(path.q, limits=plant.params.limits,
                           correction_limit_rad=np.asarray(correction_limit_deg, float) * DEG_TO_RAD,
                           kinematics=plant.nominal_model)
    ctl = plant.run(path, q_c)
    return Comparison(robot=plant.params.name, path=path.name, standard=path_metrics(std),
                      controller=path_metrics(ctl), standard_record=std if keep_records else None,
                      controller_record=ctl if keep_records else None)
