"""Level 3 on path mode's commands: Eq. 4 refitted to commands the robot has shown to be better.

Level 3 fits Eq. 4 to Level 2's optimum ``q_c*`` of a run (and refines it on
that run's predicted error).  ``q_c*`` is what the joint models *promise*; run
as it is, it errs about twice as much as the controller fitted to it (the
twin: 0.089 against 0.045 mm on ``reference``), so the fit is also what
filters it.  Path mode (:mod:`flexpath.training.refine`) goes further on the
training path: it applies Level 2's increments run after run on encoder-only
runs, with Δx of the measured runs carried, and keeps the commands whose
*runs* erred least.  Those commands ``q_p`` carry what the robot showed, the
slow, path-specific part included that Level 2's models mispredict.  So after
training, with :attr:`TrainSettings.path_fit_runs` > 0::

    q_p     = refine(training result, path, encoder runs)           (no tracker run)
    u(k)    = the controller's target along q_d (gear deflection, servo model's inverse)
    δ(k)    = its static compensation along q_d
    y_j(k)  = q_p,j(k) − δ_j(k) − u_j(k)                             (what Eq. 4 must add)
    θ̂_j     = argmin Σ_{k moving} (y_j(k) − φ_j(k)ᵀ θ_j)² + λ tr(G_j)/P ‖θ_j‖²,   G_j = Σ φ_j φ_jᵀ

per joint, with ``φ_j(k)`` the controller's own regressors
(:meth:`~flexpath.controller.feedforward.FeedforwardController.basis`:
Eq. 4's preview differences of ``u``, the schedule and coupling blocks when it
has them) and ``λ`` = :attr:`TrainSettings.path_fit_ridge` relative to the
mean eigenvalue of ``G_j``.  The models, the static compensation and the
preview stay the trained controller's; only its coefficients change.  Cost:
the encoder runs, one banded Level 2 solve per run (``O(N)``) and one
``P × P`` solve per joint.
"""

from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np

from flexpath.evaluate.metrics import motion_mask
from flexpath.paths.path import Path
from flexpath.plant import Plant
from flexpath.training.driver import TrainResult
from flexpath.training.refine import RefineSettings, refine

log = logging.getLogger(__name__)

__all__ = ["path_fit", "refit_to_commands"]


def refit_to_commands(controller, path: Path, q_commands: np.ndarray, kinematics, *, ridge: float):
    """The controller's coefficients refitted to ``q_commands`` on ``path`` (module docstring), same models.

    Parameters
    ----------
    controller : FeedforwardController
        The trained controller (its target models, static compensation, preview, schedule, coupling).
    path : Path
        The path the commands belong to.
    q_commands : (N, 6) ndarray
        The commands to reproduce, rad.
    kinematics : RobotModel
        Nominal model of the robot type.
    ridge : float
        ``λ``, relative to the mean eigenvalue of each joint's Gram matrix.

    Returns
    -------
    FeedforwardController
    """
    qd = path.q
    target = controller.target(qd, kinematics=kinematics)
    static = controller.static_offsets(qd, kinematics)
    y = np.asarray(q_commands, float) - static - target
    phi = controller.basis(qd, kinematics=kinematics, target=target)  # (N, 6, P)
    moving = motion_mask(path.x, path.cycle_s)
    theta = np.zeros_like(controller.theta)
    for j in range(qd.shape[1]):
        A = phi[moving, j, :]
        G = A.T @ A
        reg = ridge * np.trace(G) / G.shape[0] if np.trace(G) > 0 else ridge
        theta[:, j] = np.linalg.solve(G + reg * np.eye(G.shape[0]), A.T @ y[moving, j])
    return controller.with_theta(theta)


def path_fit(plant: Plant, path: Path, kinematics, result: TrainResult, *, robot_name: str | None = None,
             on_run=None) -> TrainResult:
    """Training's result with Eq. 4 refitted to path mode's commands on the training path (module docstring).

    Path mode continues ``result`` for ``result.settings.path_fit_runs`` more
    encoder runs (no tracker run); the returned result's controller has the
    refitted coefficients, its counts include those runs, and its messages say
    what was done.  ``path_fit_runs = 0`` returns ``result`` unchanged.

    Parameters
    ----------
    plant : Plant
        The robot training ran on (twin, RSI robot).
    path : Path
        The training path.
    kinematics : RobotModel
        Nominal model of the robot type.
    result : TrainResult
        What :func:`~flexpath.training.driver.train` returned.
    on_run : callable, optional
        Called with each :class:`~flexpath.training.refine.RefineRun`.

    Returns
    -------
    TrainResult
    """
    s = result.settings
    runs = int(s.path_fit_runs)
    if runs <= 0:
        return result
    rs = RefineSettings(train=s, max_encoder_runs=result.encoder_runs + runs, final_check=False,
                        max_tracker_runs=result.tracker_runs)
    refined = refine(plant, path, kinematics, result, settings=rs, robot_name=robot_name, on_run=on_run)
    q_p = path.q + refined.commands.corrections
    ctrl = refit_to_commands(result.controller, path, q_p, kinematics, ridge=s.path_fit_ridge)
    info = {"encoder_runs": refined.encoder_runs, "stop": refined.stop, "ridge": s.path_fit_ridge,
            "error_rms_mm": [h.error_rms_mm for h in refined.history]}
    ctrl = replace(ctrl, trained_on={**ctrl.trained_on, "path_fit": info})
    msg = (f"Eq. 4 refitted to path mode's commands after {refined.encoder_runs} more encoder runs "
           f"(their error {refined.history[0].error_rms_mm:.3f} → {min(h.error_rms_mm for h in refined.history):.3f}"
           " mm rms, Δx carried)")
    log.info(msg)
    return replace(result, controller=ctrl, encoder_runs=result.encoder_runs + refined.encoder_runs,
                   messages=(*result.messages, msg))
