"""The digital twin playing a real cell through files.

:func:`simulate_logs` runs a command trajectory on the twin and returns what
a real controller log and a real tracker export would hold — the motor-side
joint angles at the command cycle, and the tracker's samples of the true
(arm-side) TCP in the tracker's own frame and clock at its own rate, with
noise and dropouts — plus the truth a real cell never tells (the tracker's
pose in the robot's registered frame, its clock).  :func:`write_twin_logs`
writes them as ``t_ms,A1,…,A6`` (degrees) and ``time_ms,X,Y,Z`` (mm,
dropouts as missing rows).

Only public pieces of the twin are used: :meth:`TwinPlant.simulate`,
:attr:`TwinPlant.model` (true kinematics), :attr:`TwinPlant.tracker_params`,
:meth:`TwinPlant.arm_frame` and :func:`flexpath.twin.tracker.simulate_tracker`.
Like the twin's own external runs, the device clock starts anew with every
run (its offset is redrawn within ``± clock_spread_s``).
"""

from __future__ import annotations

import dataclasses
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from flexpath.cell.logs.joint_log import write_joint_log
from flexpath.cell.logs.tracker_log import write_tracker_log
from flexpath.io import refuse_existing
from flexpath.records import TrackerData
from flexpath.twin.tracker import TrackerParams, simulate_tracker

logger = logging.getLogger(__name__)

__all__ = ["TwinLogs", "simulate_logs", "measure_run", "measured_logs", "write_twin_logs"]


@dataclass(frozen=True)
class TwinLogs:
    """What the twin's cell recorded for one command trajectory.

    Attributes
    ----------
    t : (N,) ndarray
        Controller time of each cycle, s (``k·T``).
    q_motor : (N, 6) ndarray
        Encoder angles (joint units), rad.
    tracker : TrackerData or None
        Device samples (device clock, tracker frame, m).
    tracker_params : TrackerParams or None
        The device of this run (its frame and clock: the truth).
    R_registered, p_registered : ndarray or None
        The tracker's pose in the robot's registered frame
        (``x = R x_tracker + p``), what a calibration should find.
    """

    t: np.ndarray
    q_motor: np.ndarray
    tracker: TrackerData | None = None
    tracker_params: TrackerParams | None = None
    R_registered: np.ndarray | None = None
    p_registered: np.ndarray | None = None

    def truth(self) -> dict[str, Any]:
        """The tracker's true pose and clock (JSON-serialisable); empty without tracker."""
        if self.tracker_params is None:
            return {}
        p = self.tracker_params
        return {"R": self.R_registered.tolist(), "p_m": self.p_registered.tolist(),
                "clock_offset_s": float(p.clock_offset_s), "clock_drift": float(p.clock_drift),
                "sample_rate_hz": float(p.sample_rate_hz), "frame": "robot base, registered over the static poses"}


def simulate_logs(
    plant,
    q_command: np.ndarray,
    *,
    tracker: bool = True,
    tracker_params: TrackerParams | None = None,
    clock_spread_s: float = 0.2,
) -> TwinLogs:
    """Run ``q_command`` on the twin and record it as a real cell would.

    Parameters
    ----------
    plant : TwinPlant
        The twin (its generator draws the run's scatter, the device noise,
        dropouts and clock).
    q_command : (N, 6) ndarray
        Commands at the plant's cycle, rad.
    tracker : bool
        Also measure with the tracker.
    tracker_params : TrackerParams, optional
        The device; default ``plant.tracker_params``.
    clock_spread_s : float
        See :func:`measure_run`.

    Returns
    -------
    TwinLogs
    """
    q_command = np.asarray(q_command, float)
    params = tracker_params or plant.tracker_params
    sim = plant.simulate(q_command, fine_rate_hz=float(params.sample_rate_hz) if tracker else None)
    if not tracker:
        return TwinLogs(t=np.arange(q_command.shape[0]) * plant.cycle_s, q_motor=sim.q_motor)
    return measure_run(plant, sim, tracker_params=params, clock_spread_s=clock_spread_s)


def measure_run(
    plant,
    sim,
    *,
    tracker_params: TrackerParams | None = None,
    clock_spread_s: float = 0.2,
) -> TwinLogs:
    """The joint log and the tracker's samples of a simulated run.

    Parameters
    ----------
    plant : TwinPlant
        The twin that simulated ``sim`` (true kinematics, generator).
    sim : SimResult
        From ``plant.simulate(q_command, fine_rate_hz=…)`` with the device's
        sample rate as ``fine_rate_hz``.
    tracker_params : TrackerParams, optional
        The device; default ``plant.tracker_params``.  The same run can be
        measured with several devices.
    clock_spread_s : float
        The device clock offset of this run is the device's offset plus a
        uniform draw in ``± clock_spread_s`` (0: exactly the device's).

    Returns
    -------
    TwinLogs
    """
    params = tracker_params or plant.tracker_params
    if sim.t_fine is None:
        raise ValueError("the simulation has no fine-rate arm trajectory; simulate with "
                         "fine_rate_hz = the tracker's sample rate")
    t = np.arange(sim.q_motor.shape[0]) * plant.cycle_s
    if clock_spread_s > 0:
        params = dataclasses.replace(
            params, clock_offset_s=params.clock_offset_s + plant.rng.uniform(-clock_spread_s, clock_spread_s))
    x_true = plant.model.fk_many(sim.q_arm_fine)
    data = simulate_tracker(sim.t_fine, x_true, params, rng=plant.rng)
    logger.info("twin logs: %d cycles, %d tracker samples (%d lost)", t.size, data.t.size, int((~data.valid).sum()))
    return measured_logs(plant.arm_frame, t, sim.q_motor, data, params)


def measured_logs(arm_frame, t: np.ndarray, q_motor: np.ndarray, data: TrackerData,
                  params: TrackerParams) -> TwinLogs:
    """The logs of a measured run, with the tracker's true pose in the frame ``arm_frame`` registers to.

    ``x = A(R x_tr + p)``, ``A`` the plant's (affine) registration: the device's
    origin and axes mapped by it (:meth:`TwinLogs.truth`).
    """
    pts = arm_frame(np.vstack([params.p, params.p + params.R.T]))
    return TwinLogs(t=t, q_motor=q_motor, tracker=data, tracker_params=params,
                    R_registered=(pts[1:] - pts[0]).T, p_registered=pts[0])


def write_twin_logs(
    logs: TwinLogs,
    joints_file: str | os.PathLike[str],
    tracker_file: str | os.PathLike[str] | None = None,
    *,
    joint_unit: str = "deg",
    position_unit: str = "mm",
    overwrite: bool = False,
) -> tuple[Path, Path | None]:
    """Write the joint log (``t_ms,A1,…,A6``) and the tracker export (``time_ms,X,Y,Z``).

    Returns
    -------
    (pathlib.Path, pathlib.Path or None)
    """
    refuse_existing(joints_file, overwrite=overwrite)
    if tracker_file is not None:
        if logs.tracker is None:
            raise ValueError("no tracker samples to write: simulate with tracker=True")
        refuse_existing(tracker_file, overwrite=overwrite)
    jp = write_joint_log(joints_file, logs.t, logs.q_motor, unit=joint_unit, overwrite=overwrite)
    tp = None
    if tracker_file is not None:
        tp = write_tracker_log(tracker_file, logs.tracker, unit=position_unit, overwrite=overwrite)
    return jp, tp
