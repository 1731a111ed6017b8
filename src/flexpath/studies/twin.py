"""Training and path mode on the digital twin: the learner's loops, given the twin as the plant.

The learner (:mod:`flexpath.training`) only knows the :class:`flexpath.plant.Plant` protocol; these
functions are where the twin is chosen for it (``flexpath train``, ``flexpath refine``).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from flexpath.conventions import CYCLE_S
from flexpath.method.feedforward import ControllerError
from flexpath.paths import load_path
from flexpath.paths.path import Path
from flexpath.training.driver import (
    IterationInfo,
    TrainResult,
    train,
    twin_calibration,
)
from flexpath.training.refine import RefineResult, RefineSettings, refine
from flexpath.training.settings import TrainSettings
from flexpath.twin.plant import TwinPlant


def train_twin(robot: str = "kr6", path: str | Path = "reference", *, mode: str = "external",
               seed: int = 0, cycle_s: float | None = None, settings: TrainSettings | None = None,
               on_iteration: Callable[[IterationInfo], None] | None = None, progress=None) -> tuple[TrainResult, Path]:
    """Train a controller on the digital twin (plan the path, build the plant, train).

    Parameters
    ----------
    robot : str
        Robot spec of the twin (``kr6``, ``kr6:variant=3``, a TOML file).
    path : str or Path
        Path spec or a planned path.
    mode : {"external", "internal"}
    seed : int
        Seeds the twin's scatter and the excitation.
    cycle_s : float, optional
        Command cycle (default 12 ms, or the path's).
    settings : TrainSettings, optional
        Overrides ``mode`` when given.

    Returns
    -------
    (TrainResult, Path)

    Examples
    --------
    >>> from flexpath.training import train_twin
    >>> result, path = train_twin("kr6", "reference", mode="external", seed=0)   # doctest: +SKIP
    >>> result.controller.save("ctrl.json")                                    # doctest: +SKIP
    """
    if isinstance(path, Path):
        cycle_s = path.cycle_s
    cycle_s = cycle_s or CYCLE_S
    plant = TwinPlant(robot, cycle_s=cycle_s, seed=seed, progress=progress)
    if not isinstance(path, Path):
        path = load_path(path, plant.nominal_model, cycle_s=cycle_s)
    s = settings or TrainSettings(mode=mode)
    rng = np.random.default_rng([seed, 1])
    result = train(plant, path, plant.nominal_model, settings=s, rng=rng, robot_name=plant.params.name,
                   on_iteration=on_iteration, calibration=twin_calibration(plant, s))
    return result, path


def refine_twin(robot: str = "kr6", path: str | Path = "reference", *, controller=None, mode: str = "external",
                seed: int = 0, cycle_s: float | None = None, settings: RefineSettings | None = None,
                on_iteration=None, on_run=None) -> tuple[RefineResult, TrainResult | None, Path]:
    """Path mode on the digital twin: train first unless ``controller`` is given, then refine.

    Parameters
    ----------
    robot : str
        Robot spec of the twin.
    path : str or Path
        Path spec or planned path.
    controller : FeedforwardController, optional
        Start from this controller (its first run identifies and measures);
        default: train one first (:func:`~flexpath.training.driver.train`) and continue from it.
    mode : {"external", "internal"}
        Used when ``settings`` is not given.
    seed : int
        Seeds the twin's scatter and the excitation (like :func:`train_twin`).
    cycle_s : float, optional
        Command cycle (default 12 ms, or the controller's or path's).

    Returns
    -------
    (RefineResult, TrainResult or None, Path)
    """
    if isinstance(path, Path):
        cycle_s = path.cycle_s
    cycle_s = cycle_s or (controller.cycle_s if controller is not None else CYCLE_S)
    if controller is not None and abs(controller.cycle_s - cycle_s) > 1e-9:
        raise ControllerError(f"the controller was trained at {controller.cycle_s * 1e3:g} ms, path mode runs at "
                              f"{cycle_s * 1e3:g} ms; use a controller of this cycle")
    rs = settings or RefineSettings(train=TrainSettings(mode=mode))
    plant = TwinPlant(robot, cycle_s=cycle_s, seed=seed)
    if not isinstance(path, Path):
        path = load_path(path, plant.nominal_model, cycle_s=cycle_s)
    rng = np.random.default_rng([seed, 1])
    trained = None
    start = controller
    if controller is None:
        trained = train(plant, path, plant.nominal_model, settings=rs.train, rng=rng, robot_name=plant.params.name,
                        on_iteration=on_iteration, calibration=twin_calibration(plant, rs.train))
        start = trained
    result = refine(plant, path, plant.nominal_model, start, settings=rs, rng=rng, robot_name=plant.params.name,
                    on_run=on_run)
    return result, trained, path
