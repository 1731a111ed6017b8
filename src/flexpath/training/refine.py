"""Path mode: the command trajectory of one path, learned to the end.

The feedforward controller of Eq. 4 generalises, and pays for it: on its
training path it stops where Eq. 4 cannot follow Level 2's optimum (−94.4 %
on ``reference``, path mode −94.8 %; README).  A cell that runs one program
thousands of times wants the best commands *for that path*.  Path mode applies Level 2's optimum itself,
iteratively, on encoder-only runs (norm-optimal ILC with the identified joint
models)::

    run i   : q_c,i → q_i (encoders only)
    Δx_i    = Δx + D(q_i) − D(q_m)          Δx of the measured run carried by the
                                            compliance model, D(q) = −J(q)(c ∘ q̈)
    e_i     = Φ (x_d − f(q_i) − Δx_i)       (Eq. 2 / Eq. 6, :func:`~flexpath.training.driver.error_terms`)
    Δq_c    = argmin ‖e_i − A G Δq_c‖² + λ₀‖Δq_c‖² + λ₁‖∇Δq_c‖²      (Level 2, Eq. 3, O(N))
    q_c,i+1 = q_c,i + Δq_c
    ê_i+1   = e_i − A G Δq_c                (the predicted error of the next run)

It stops when the predicted gain ``(‖e_i‖ − ‖ê_i+1‖)/‖e_i‖`` falls below
``tol`` (the run's commands are kept), when a run's error rises above the best
one (that one is restored), or at the run budget.  The regularisation acts on
the *increment*, so the iteration converges to the unregularised optimum of
the model instead of stopping short of it.  In external mode Δx is the last
measured one, carried to each run.

Starting from a trained :class:`~flexpath.training.driver.TrainResult` path mode
continues with its joint model, Δx and compliance model; training's final
check is its first run.  Starting from a controller file alone (which holds
neither) its first run carries excitation and only identifies (its error, with
the excitation taken out by the model, is not the controller's); in external
mode a clean measured run of the controller then gives Δx and the first
update (measuring Δx in the excited run itself left ``corners`` at −69.5 %
from a controller at −81.9 %).

The encoder runs judge the commands with a carried Δx, and it can be wrong:
on ``corners`` the error they see fell from 0.052 to 0.021 mm while the
measured one stayed at 0.052 mm (2026-12-22).  So when the tracker budget
(:attr:`RefineSettings.max_tracker_runs`, two in all, training's included)
has a run left — from a controller file it has — the commands path mode
chose are run once more, measured (:attr:`RefineSettings.final_check`), and
kept only if that error is below the first measured run's; otherwise the
commands path mode started from are kept (``stop = "checked: the start was
better"``).  Continuing a training that used its two tracker runs there is
no final check.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace
from datetime import datetime, timezone
from typing import Any, Callable

import numpy as np

from flexpath.conventions import DEG_TO_RAD, M_TO_MM
from flexpath.evaluate.metrics import motion_frame, motion_mask
from flexpath.paths.path import Path
from flexpath.plant import Plant
from flexpath.training.driver import (
    ARM_MODELS,
    TrainResult,
    TrainSettings,
    error_terms,
    measured_offset,
)
from flexpath.method.excitation import excitation
from flexpath.controller.feedforward import (
    FeedforwardController,
    check_commands,
)
from flexpath.method.feedforward import ControllerError
from flexpath.method.identify import identify
from flexpath.method.optimize import predict_error_change, solve_terms
from flexpath.controller.files import PathCommands, _type_of, desired_hash
from flexpath.robot.derive import learning_scales


log = logging.getLogger(__name__)


# ---------------------------------------------------------------------------
# the iteration
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class RefineSettings:
    """Hyper-parameters of path mode.

    Attributes
    ----------
    train : TrainSettings
        Mode, error terms, regularisation, limits, excitation (as in training).
    max_encoder_runs : int
        Encoder-only runs in all: when path mode continues a training result,
        the runs training used count too.
    tol : float
        Stop when a run's error improved by less than this fraction on the
        best one before, or the predicted gain of the next update is below it.
    offset_cutoff_hz : float
        Low-pass of Δx measured in a *clean* run (training's final check), Hz.
        Training's 4 Hz (``TrainSettings.offset_cutoff_hz``) must remove the
        excitation of its first run; a clean run has none, and its deformation
        above 4 Hz is what the commands of one path can still correct
        (on ``reference`` the 4 Hz low-pass drops 0.05 mm rms of the true
        deformation normal to the motion, 10 Hz 0.02 mm).
    arm_model : {"auto", "resonant", "quasi_static"}
        Level 2's model of the arm on its gears while refining
        (:attr:`TrainSettings.arm_model`; training keeps its own).  The
        commands of one path can answer to the main axes' modes, which the
        quasi-static model does not see.  ``"auto"`` (default): resonant when
        path mode starts from a learned controller (a training result or a
        trained controller file: its corrections are small), quasi-static from
        the standard controller (its first update is large, and the resonant
        arm's modes, at the path's mean inertia, mispredict it: on
        ``reference`` the run after it rose from 0.80 to 1.07 mm, against
        0.09 mm with the quasi-static arm).  Continuing training (seeds 0, 1, 3,
        evaluated at seed 100) the resonant arm ended lower on every path:
        ``reference`` −93.5 / −93.3 / −92.8 % against −92.6 / −92.6 / −92.2 %,
        ``circles`` −93.7 / −94.7 / −94.0 against −92.9 / −93.9 / −93.9,
        ``vertical_loop`` −89.1 / −88.5 / −89.5 against −87.8 / −86.8 / −89.2,
        ``corners`` −75.2 / −74.6 / −72.9 against −71.5 / −72.4 / −69.6 (README).
        From a trained controller file (``--controller``; its first run is
        excited and only identifies and measures) −92.9 % with the resonant
        arm, −91.8 % with the quasi-static one (``reference``, seed 0).
    joint_weight, along_track : float, bool
        Level 2's joint-space weight (m²/rad², for the KR6: scaled to another robot like
        :meth:`TrainSettings.for_robot`) and the along-track term while refining
        (:class:`TrainSettings`; training keeps its own).  The commands of one
        path answer to the error normal to the motion only: with training's
        0.1 and the along-track term, ``reference`` ends at −85 % instead of
        −92 % (seed 0, README).
    final_check : bool
        External mode: when the tracker budget (:attr:`max_tracker_runs`, the
        runs of the training path mode continues included) has a run left,
        run the chosen commands once more *measured*, and keep them only if
        their measured error is below that of the first measured run (the
        commands path mode started from); otherwise keep those.  The encoder
        runs see the error with Δx carried by the compliance model, which can
        fall while the true one does not (``corners``).
    max_tracker_runs : int
        Tracker runs in all (training's included) that the final check may
        bring the total to.
    step : float or None
        The share of Level 2's increment each run applies (a learning gain, in
        (0, 1]); None (default): 0.5 from a learned controller, 1 from the
        standard one (:meth:`update_step`).  Level 2's model promises far more
        than a run then shows (on ``reference`` the next run predicted at
        0.006 mm, seen at 0.027 mm), and since the servo model the controller
        path mode starts from is near the floor, where a full step overshoots:
        continuing training with 1 / 0.5 / 0.25 (seed 0, 2026-12-22)
        ``reference`` −93.5 / −94.8 / −95.1 %, ``vertical_loop`` −93.4 / −93.8
        / −92.0 %, ``corners`` −74.0 / −79.9 / −80.7 %, ``circles`` −97.2 %
        each.  From the standard controller one full step takes ``reference``
        from 0.80 to 0.09 mm.
    """

    train: TrainSettings = field(default_factory=TrainSettings)
    max_encoder_runs: int = 6
    tol: float = 0.05
    offset_cutoff_hz: float = 10.0
    joint_weight: float = 1e-3
    along_track: bool = False
    arm_model: str = "auto"
    step: float | None = None
    final_check: bool = True
    max_tracker_runs: int = 2

    def __post_init__(self) -> None:
        if not self.max_encoder_runs >= 1:
            raise ValueError(f"max_encoder_runs must be >= 1, got {self.max_encoder_runs!r}")
        if not self.max_tracker_runs >= 0:
            raise ValueError(f"max_tracker_runs must be >= 0, got {self.max_tracker_runs!r}")
        if not (self.tol >= 0 and self.joint_weight >= 0 and self.offset_cutoff_hz > 0):
            raise ValueError(f"tol, joint_weight must be >= 0 and offset_cutoff_hz > 0, got {self.tol!r}, "
                             f"{self.joint_weight!r}, {self.offset_cutoff_hz!r}")
        if self.step is not None and not 0 < self.step <= 1:
            raise ValueError(f"step must be in (0, 1] or None, got {self.step!r}")
        if self.arm_model not in ("auto", *ARM_MODELS):
            raise ValueError(f"arm_model {self.arm_model!r} is unknown; use 'auto' or one of "
                             f"{', '.join(map(repr, ARM_MODELS))}")

    def level2_settings(self, *, small_corrections: bool) -> TrainSettings:
        """Training's settings with path mode's Level-2 terms: joint weight, along-track row, arm model.

        ``small_corrections``: path mode starts from a learned controller (a
        training result or a trained controller file; ``"auto"`` then takes the
        resonant arm), not from the standard controller.
        """
        arm = self.arm_model if self.arm_model != "auto" else (
            "resonant" if small_corrections else "quasi_static")
        return replace(self.train, joint_weight=self.joint_weight, along_track=self.along_track, arm_model=arm)

    def update_step(self, *, small_corrections: bool) -> float:
        """The share of Level 2's increment a run applies (:attr:`step`; None: 0.5 from a learned controller)."""
        return self.step if self.step is not None else (0.5 if small_corrections else 1.0)

    def to_dict(self) -> dict[str, Any]:
        return {"train": self.train.to_dict(), "max_encoder_runs": self.max_encoder_runs,
                "final_check": self.final_check, "max_tracker_runs": self.max_tracker_runs, "tol": self.tol,
                "offset_cutoff_hz": self.offset_cutoff_hz, "joint_weight": self.joint_weight,
                "along_track": self.along_track, "arm_model": self.arm_model, "step": self.step}


@dataclass(frozen=True)
class RefineRun:
    """One run of path mode: its error and the error predicted for the next commands (mm, rms normal).

    ``check``: the final measured check (:attr:`RefineSettings.final_check`);
    its ``predicted_rms_mm`` is the measured error of the commands kept.
    """

    run: int
    error_rms_mm: float
    error_max_mm: float
    predicted_rms_mm: float
    tracker_runs: int
    encoder_runs: int
    measured: bool
    check: bool = False

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class RefineResult:
    """The learned commands and how path mode went.

    ``tracker_runs``/``encoder_runs`` count path mode's own runs, ``runs_in_all``
    adds those of the training it continued (when it trained first).
    """

    commands: PathCommands
    history: tuple[RefineRun, ...]
    tracker_runs: int
    encoder_runs: int
    stop: str
    settings: RefineSettings
    runs_in_all: dict[str, int] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"tracker_runs": self.tracker_runs, "encoder_runs": self.encoder_runs,
                "runs_in_all": dict(self.runs_in_all), "stop": self.stop,
                "history": [h.to_dict() for h in self.history], "settings": self.settings.to_dict()}


def refine(plant: Plant, path: Path, kinematics, start: TrainResult | FeedforwardController, *,
           settings: RefineSettings | None = None, rng: np.random.Generator | None = None,
           robot_name: str | None = None, on_run: Callable[[RefineRun], None] | None = None) -> RefineResult:
    """Learn the command trajectory of ``path`` (module docstring).

    Parameters
    ----------
    plant : Plant
        Executes commands (twin, RSI robot, log replay).
    path : Path
        The path whose commands are learned.
    kinematics : RobotModel
        Nominal kinematics of the robot type (Jacobians, ``type_id``).
    start : TrainResult or FeedforwardController
        A training result (its joint model and Δx are reused) or a controller
        alone (the first run then identifies, and in external mode measures Δx).
    settings : RefineSettings
    rng : numpy.random.Generator
        Excitation of the first run when ``start`` is a controller.
    on_run : callable, optional
        Called with each :class:`RefineRun`.

    Returns
    -------
    RefineResult

    Notes
    -----
    Per run ``O(N (6 n_s)²)`` (Level 2's banded solve) plus one run of the
    plant; nothing is fitted.
    """
    rs = settings or RefineSettings()
    learned = isinstance(start, TrainResult) or (isinstance(start, FeedforwardController) and not start.is_standard)
    s = rs.level2_settings(small_corrections=learned).for_cycle(path.cycle_s)
    step = rs.update_step(small_corrections=learned)
    params = getattr(kinematics, "params", None)
    if s.robot_units and params is not None:
        s = s.for_robot(learning_scales(params))  # weights and limits in this robot's units, as in train()
    # Δx measured in a clean run (training's final check, path mode's own) is kept up to a higher frequency
    s_clean = replace(s, offset_cutoff_hz=rs.offset_cutoff_hz)
    cycle = path.cycle_s
    limits = kinematics.limits
    corr = np.asarray(s.correction_limit_deg, float) * DEG_TO_RAD
    mask = motion_mask(path.x, cycle)
    T_p = motion_frame(path.x, cycle)
    external = s.mode == "external"
    rec = None
    budget = rs.max_encoder_runs
    if isinstance(start, TrainResult):
        budget -= start.encoder_runs
        ctrl, model = start.controller, start.model
        delta_x, compliance, dx_q = start.delta_x, start.compliance, start.delta_x_q
        if external and delta_x is None:
            raise ValueError("path mode in external mode needs a training result with a measured Δx "
                             "(train in external mode)")
        if external and start.check_record is not None:
            # training's final check ran the controller clean and measured: it is path mode's first
            # run (no new run), and its Δx is kept up to a higher frequency
            rec = start.check_record
            delta_x, compliance = measured_offset(rec, kinematics, path, s_clean)
            dx_q = rec.q_motor
    elif isinstance(start, FeedforwardController):
        ctrl, model, delta_x, compliance, dx_q = start, None, None, None, None
    else:
        raise TypeError(f"start must be a TrainResult or a FeedforwardController, got {type(start).__name__}")
    q_c = ctrl.apply(path.q, limits=limits, correction_limit_rad=corr, kinematics=kinematics)
    q_start = q_c
    # the motors follow q_d plus the controller's static compensation on purpose: the encoder rows aim there
    static_q = ctrl.static_offsets(path.q, kinematics) if ctrl.static is not None else None
    tracker = encoder = 0
    history: list[RefineRun] = []
    best_q, best_rms = q_c, math.inf
    stop = "budget"
    if model is None:
        # from a controller alone: an excited encoder run identifies the joint models, then (external
        # mode) a clean measured run of the controller is path mode's first run, its Δx kept up to
        # offset_cutoff_hz — as training's final check is when path mode continues a training
        if rng is None:
            raise ValueError("path mode from a controller alone needs rng= (the first run's excitation)")
        band = (s.excitation_band_hz[0], min(s.excitation_band_hz[1], 0.6 * 0.5 / cycle))
        raw = excitation(path.n, cycle, rng=rng, rms_rad=s.excitation_rms_deg * DEG_TO_RAD, band_hz=band,
                         correction_limit_rad=s.excitation_limit_deg * DEG_TO_RAD,
                         max_speed_rad_s=0.1 * limits.max_speed)
        q_run = np.clip(q_c + raw, limits.lower, limits.upper)
        rec = plant.run(path, q_run)
        encoder += 1
        model = identify(q_run, rec.q_motor, cycle_s=cycle, n_s=s.n_s)
        # the excited run identifies only: with its excitation taken out by the model its error is not
        # the controller's (0.42 mm for a controller at 0.09 mm on reference), and an update from it left
        # path mode at −82 % instead of −92 %; the first update comes from a clean run.  Measuring Δx in
        # the excited run itself (at 4 Hz, above which the excitation sat) left `corners` at −69.5 %
        # from a controller at −81.9 % (2026-12-22)
        rec = None
        if external:
            rec = plant.run(path, q_c, external=True)
            tracker += 1
            delta_x, compliance = measured_offset(rec, kinematics, path, s_clean)
            dx_q = rec.q_motor
    h = model.fir_taps()
    while True:
        if rec is None:
            rec = plant.run(path, q_c)
            encoder += 1
        et = error_terms(path, kinematics, rec, h, settings=s, delta_x=delta_x, compliance=compliance,
                         delta_x_q=dx_q, T_p=T_p, mask=mask, static_offsets=static_q)
        # ---- Level 2 on this run: the increment of the commands ----
        dq = solve_terms([(A_t, h_t, np.where(np.isfinite(e_t), e_t, 0.0), et.weights)
                          for A_t, h_t, e_t in et.terms], lam0=s.lam0, lam1=s.lam1) * step
        A0, h0, e0 = et.terms[0]
        sel = et.weights > 0
        e_next = (e0 - predict_error_change(A0, h0, dq))[sel]
        if not (external or s.frame == "motion"):
            e_next = np.einsum("kpi,ki->kp", T_p[sel], e_next[:, :3])  # the part normal to the motion
        pred = float(np.sqrt(np.mean(np.sum(e_next[:, :2] ** 2, axis=1)))) * M_TO_MM
        info = RefineRun(run=len(history), error_rms_mm=et.rms_mm, error_max_mm=float(et.normal_error.max()) * M_TO_MM,
                         predicted_rms_mm=pred, tracker_runs=tracker, encoder_runs=encoder,
                         measured=bool(rec.x_external is not None and np.any(np.isfinite(rec.x_external))))
        history.append(info)
        log.info("path mode run %d: error rms %.3f mm, predicted next %.3f mm", info.run, info.error_rms_mm, pred)
        if on_run:
            on_run(info)
        # every run in the loop is clean: its commands are candidates
        if info.error_rms_mm > best_rms:
            q_c, stop = best_q, "rose"  # the last update did not help: keep the best commands
            break
        gain = (best_rms - info.error_rms_mm) / best_rms if math.isfinite(best_rms) else math.inf
        best_q, best_rms = q_c, info.error_rms_mm
        if gain < rs.tol:
            stop = "converged"  # the run gained less than tol on the best one
            break
        if (info.error_rms_mm - pred) < rs.tol * info.error_rms_mm:
            stop = "converged"  # the next update is predicted to gain less than tol
            q_c = best_q
            break
        if encoder >= budget:
            # the update is predicted to gain, but no run is left to check it: keep the measured best
            q_c = best_q
            break
        q_new = q_c + dq
        try:
            check_commands(path.q, q_new, limits=limits, correction_limit_rad=corr, cycle_s=cycle)
        except ControllerError as exc:
            log.warning("path mode: the update of run %d was refused (%s); keeping the commands so far",
                        info.run, exc)
            stop = "refused"
            q_c = best_q
            break
        q_c, rec = q_new, None
    before = start.tracker_runs if isinstance(start, TrainResult) else 0
    if (external and rs.final_check and q_c is not q_start and history[0].measured
            and before + tracker < rs.max_tracker_runs):
        # the encoder runs judged the commands with Δx carried from the first measured run; measure them
        rec = plant.run(path, q_c, external=True)
        tracker += 1
        dx, _ = measured_offset(rec, kinematics, path, s_clean)
        et = error_terms(path, kinematics, rec, h, settings=s, delta_x=dx, compliance=None, delta_x_q=rec.q_motor,
                         T_p=T_p, mask=mask, static_offsets=static_q)
        kept = et.rms_mm < history[0].error_rms_mm
        if not kept:
            q_c, stop = q_start, "checked: the start was better"
        info = RefineRun(run=len(history), error_rms_mm=et.rms_mm, error_max_mm=float(et.normal_error.max()) * M_TO_MM,
                         predicted_rms_mm=et.rms_mm if kept else history[0].error_rms_mm, tracker_runs=tracker,
                         encoder_runs=encoder, measured=True, check=True)
        history.append(info)
        log.info("path mode final check: measured %.3f mm against %.3f mm at the start (%s)", et.rms_mm,
                 history[0].error_rms_mm, "kept" if kept else "the start's commands kept")
        if on_run:
            on_run(info)
    runs = {"tracker": tracker, "encoder": encoder}
    if isinstance(start, TrainResult):
        runs_all = {"tracker": tracker + before, "encoder": encoder + start.encoder_runs}
    else:
        runs_all = dict(runs)  # the controller's own training is not known here
    trained_on = {"robot": robot_name or getattr(plant, "name", "robot"), "path": path.name, "mode": s.mode,
                  "from_controller": dict(ctrl.trained_on), "runs": runs,
                  "runs_in_all": runs_all, "stop": stop, "arm_model": s.arm_model, "step": step,
                  "created": datetime.now(timezone.utc).isoformat(timespec="seconds")}
    cmds = PathCommands(cycle_s=cycle, path_name=path.name, path_hash=desired_hash(path.q),
                        robot_type=_type_of(kinematics) or "unknown", corrections=q_c - path.q,
                        trained_on=trained_on, history=tuple(h.to_dict() for h in history))
    return RefineResult(commands=cmds, history=tuple(history), tracker_runs=tracker, encoder_runs=encoder,
                        stop=stop, settings=rs, runs_in_all=runs_all)
