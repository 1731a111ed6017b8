"""The training driver: identify → optimise → fit → run, in two modes.

The driver only talks to a :class:`flexpath.plant.Plant` (``run(path,
q_command, external=…) -> Record``) and to the *nominal* kinematics of the
robot type; it does not know whether the plant is the twin, a real robot over
RSI or recorded logs.

One iteration ``i`` (the paper's Levels 1–3, repeated)::

    q_c,i   = FF_i(q_d) + ε_i                 commands of the current controller (+ excitation)
    run     → q_i (encoders) [x_a,i (tracker)]
    Level 1 : g ← identify(q_c,i, q_i; prior = g)             (recursive Kalman filter)
    error   : e_i(k) = Φ(k) (x_d(k) − x̂_i(k))                  (Eq. 2 / Eq. 6)
              internal: x̂ = f(q_i)             Φ = I₃ (position), the motion frame, or I₆ (pose)
              external: x̂ = f(q_i) + Δx_i      Φ = T_p(k) (2 DOF normal to the motion),
                        Δx = x_a − f(q) recorded once (Eq. 7), Δx_i = Δx carried to run i
                        by the compliance model (the deformation follows the run's accelerations)
    Level 2 : Δq_c = argmin ‖e_i + A ε_i − A G Δq_c‖² + reg.   (A_k = Φ(k) J(q_i(k)), O(N))
              q_c* = FF_i(q_d) + Δq_c
    Level 3 : FF_{i+1} ← fit of Eq. 4 on q̃_d = q_d + K⁻¹τ(q_d) (the gear deflection) to (q_d, q_c*), refined on the
              predicted error of the metric (``level3 = "direct"``: external mode's normal
              error; the other terms only as a weak regulariser), the directions the path
              does not excite held at the inverse of each joint's identified response
              (``model_prior``; the joints the path barely moves take that inverse outright)

Only the first run carries excitation (``excited_runs``): in external mode it
is also the measured run, with its excitation above the Δx low-pass.  Later
runs are clean, so that their error is not blurred by what the joint model
mispredicts of the excitation (at 0.05° the excitation moves the TCP by
≈1 mm, five times the error left after training).

The excitation's predicted effect ``A G ε`` is added back to the error so the
optimum refers to the commands without excitation.  Training stops when the
error changes by less than ``tol`` (relative, a small rise included); when it
rises by more twice in a row the best controller so far is restored
("rollback", :func:`convergence`).  In ``external`` mode a
final measured run with the trained controller checks whether ``f(q) + Δx``
still represents the tracker; if not, training goes on with the new ``Δx``
(the paper's "two measured trajectories after calibration" when it does).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace
from typing import Any, Callable

import numpy as np

from flexpath.conventions import DEG_TO_RAD, M_TO_MM, N_JOINTS, RAD_TO_DEG
from flexpath.evaluate.metrics import motion_frame, motion_mask
from flexpath.paths.path import Path
from flexpath.plant import Plant
from flexpath.records import Record
from flexpath.robot.limits import limit_value, per_joint_limit
from flexpath.method.excitation import excitation
from flexpath.method.feedforward import ControllerError, controller_target, model_inverse_coefficients
from flexpath.controller.feedforward import FeedforwardController
from flexpath.controller.fit import fit_feedforward
from flexpath.method.static import StaticCompensation, StaticFitError, fit_static
from flexpath.method.identify import JointModel, identify
from flexpath.method.direct import command_effect, direct_feedforward
from flexpath.method.elastic import Compliance, arm_taps, fit_compliance, resonant_arm_taps, smooth_offset
from flexpath.method.optimize import predict_error_change, solve_terms
from flexpath.method.servo import ServoModel, ServoModelError, identify_servo, load_torque
from flexpath.robot.derive import KR6_CORRECTION_LIMIT_DEG
from flexpath.method.feedforward import SCHEDULE_FEATURES
from flexpath.method.static import MODELS as STATIC_MODELS
from scipy.spatial.transform import Rotation
from flexpath.robot.derive import learning_scales


log = logging.getLogger(__name__)

MODES = ("internal", "external")
FRAMES = ("position", "motion", "pose")

#: Models of the arm on its gears for Level 2's arm-side response (:mod:`flexpath.method.elastic`).
ARM_MODELS = ("quasi_static", "resonant")


@dataclass(frozen=True)
class TrainSettings:
    """Hyper-parameters of the training driver (the "algorithm" object).

    Attributes
    ----------
    mode : {"internal", "external"}
        ``internal``: encoders only (the paper's universal controller);
        ``external``: tracker measurements, motion-frame error, Δx of Eq. 7.
    frame : {"position", "motion", "pose"}
        Error selection Φ in internal mode: 3-DOF position, the 2-DOF
        motion frame, or the 6-DOF pose (position and orientation, the
        orientation error weighted by ``pose_length_m``).  External mode
        always uses the motion frame for the measured part (the tracker
        measures 3 DOF).
    pose_length_m : float
        ``frame = "pose"``: a rotation of 1 rad counts as this TCP
        displacement, m (the tool length at which orientation matters).
    along_track : bool
        External mode: also use the along-track error from the encoders (the
        tracker only contributes what is normal to the motion).  Off = the
        paper's pure 2-DOF error.
    n_s, n_d : int or None
        Model length (Eq. 1) and preview of the feedforward controller (Eq. 4),
        cycles; None (default) = ``model_s`` and ``preview_s`` at the cycle
        (:meth:`for_cycle`).
    model_s, preview_s : float
        The same in seconds: 0.12 s and 0.18 s are the paper's n_s = 10 and
        n_d = 15 at 12 ms, and give n_s = 30, n_d = 45 at 4 ms.  In cycles the
        4 ms model covered 40 ms of the response, less than one period of the
        14 Hz main-axis mode, and the preview 60 ms instead of 180 ms
        (``reference`` at 4 ms, seed 1: 0.150 mm desired−arm rms with 10/15
        cycles, 0.137 mm with 30/45; README).
    max_preview : int
        At most this many preview coefficients per joint (``n_d`` from
        ``preview_s`` is capped; a given ``n_d`` is kept): 30, so 0.12 s at
        4 ms, 0.18 s (15) at 12 ms.  What one training path can tell apart:
        at 4 ms with the static compensation, 30 instead of 45 gave over
        training seeds 0, 1, 3 ``reference`` +0.5 / −1.3 / +0.8 points,
        ``circles`` +2.5 / +2.0 / +3.6, ``vertical_loop`` +10.0 / +6.9 /
        +19.9, ``corners`` +2.8 / +2.3 / +6.4, ``kr6:variant=3`` +1.3 / +0.3 /
        +1.9 (evaluation seed 100); at 12 ms 10 instead of 15 was mixed
        (``corners`` −2…−4, ``vertical_loop`` +2), so 12 ms keeps 15.
    max_iterations : int
        Runs with the robot at most (after the first).
    tol : float
        Stop when the error changes by less than this fraction (:func:`convergence`).
    excitation_rms_deg, excitation_limit_deg : float
        RMS and bound of the stochastic excitation per joint, deg.
    excitation_band_hz : (float, float)
        Pass band of the excitation, Hz (capped at 60 % of the Nyquist
        frequency of the cycle).  Broad-band excitation pins the individual
        impulse-response taps; a narrow band leaves them ill-determined.
    lam0, lam1 : float
        Level-2 regularisation (σ_e²/σ_Δq²; smoothness), m²/rad².
    compliance : bool
        External mode: also identify the joint compliances from the measured
        run (:mod:`flexpath.method.elastic`) so that Level 2 predicts how its
        corrections change the deformation; off = the paper's constant Δx.
    arm_model : {"quasi_static", "resonant"}
        External mode, with ``compliance``: how Level 2 predicts the arm's
        answer to a command change.  ``"quasi_static"`` (training's default):
        ``q_a = q − c ∘ q̈`` with the identified ``c``.  ``"resonant"`` (path
        mode's when it continues training, :class:`~flexpath.training.refine.RefineSettings`): one
        mass per joint on its gear, the robot file's gear stiffness and damping
        and the nominal joint inertia averaged over the path
        (:func:`~flexpath.method.elastic.resonant_arm_taps`), so the main axes'
        modes are seen.  For the controller of Eq. 4 it is worse (2026-12-17,
        seed 0, 12 ms, evaluated at seed 100: ``reference`` −85.0 %,
        ``vertical_loop`` −61.3 %, ``corners`` −43.1 %, ``circles`` −86.8 %,
        against −88.4 / −77.6 / −59.6 / −86.2 %): the preview of the desired
        path cannot follow the mode's frequency from path to path.
    arm_ring_s : float
        ``"resonant"``: how long the arm's ringing is followed beyond the
        motor's response, s (0.24 s: 20 taps at 12 ms; 0.48 s gave the same
        path-mode figures within 0.4 points).
    level3 : {"direct", "fit"}
        ``fit``: the paper's Level 3 — Eq. 4 fitted to ``q_c*`` by the
        recursive Kalman filter (continuing from the controller that ran).
        ``direct``: that fit refined by the coefficients that minimise the
        predicted error of Eq. 3 directly, with a ridge towards the fit
        (:mod:`flexpath.method.direct`).
    direct_ridge : float
        Ridge of the direct refinement towards the fit of ``q_c*`` (relative
        to each joint's largest regressor response).  1e-6: the structure of
        Eq. 4 is used to the end on the training path; the joint-space term
        keeps the directions the path leaves free (1e-4, the earlier default:
        −84.3 % instead of −86.1 % on ``reference``, −85.5 % instead of
        −84.4 % on ``circles``, seed 0; README ablation: the stronger ridge
        trades the trained path for the untrained one).
    direct_along_weight, direct_joint_weight : float
        Weights of the along-track and the joint-space terms in the direct
        refinement, relative to Level 2's.  Level 3 answers to the metric —
        in external mode the error normal to the motion (in internal mode the
        selected cartesian error, which keeps full weight).  The along-track
        row (encoder timing) is left out (0): at 0.1 the controller trades
        normal error for timing (−84.6 % instead of −86.1 % on ``reference``,
        −85.3 % instead of −84.4 % on ``circles``, seed 0) while the
        along-track error it buys stays ≈ 0.2 mm either way.  The joint-space
        term stays as a weak regulariser of the directions the training path
        leaves free: without it ``circles`` fell to −20 % and the along-track
        error grew from 0.2 to 5.9 mm before the model prior (with it: −85.2 %
        instead of −86.2 %, 0.69 mm); at full weight
        (both 1) the controller trades normal error for motor tracking
        (−74 % on ``reference``).
    schedule : bool
        Learn the lever-arm schedule of the coefficients (Eq. 4 with
        coefficients that follow the squared lever arms of the TCP about the
        joint axes, :mod:`flexpath.training.feedforward`); off (default) = the
        paper's constant ``r``.  The schedule followed what the gear
        deflection (``gear_deflection``) now gives from the model; with
        both, against the deflection alone (2026-12-21, 12 ms, A4 and A5 held,
        training seeds 0, 1, 3, ``compare(…, seed=S + 100)``): ``corners`` −6.0 / −6.3 / −1.5
        points, ``circles`` −0.3 / −0.1 / −0.3, ``vertical_circle`` +0.8 /
        +0.5 / +0.7, ``inclined_circle`` −1.7 / −2.2 / −0.9, ``vertical_loop``
        −0.2 / −0.7 / +1.3, ``reference`` +0.6 / +0.6 / +0.8; on the UR3's
        ``circles`` −15.6 points.
    schedule_feature : str
        What the coefficients are scheduled on (``schedule``): the TCP lever
        arms ``"tcp_lever_arm_squared"`` or the joint inertias
        ``"joint_inertia"`` ``M_jj(q)`` of the nominal robot type
        (:data:`flexpath.method.feedforward.SCHEDULE_FEATURES`).
    schedule_clip : bool
        Keep the schedule within the training path's range on other paths;
        False = extrapolate it linearly.
    gear_deflection : bool
        Eq. 4 acts on the desired motion plus the deflection of the gears
        under its torques, ``q̃_d = q_d + K⁻¹ τ(q_d)`` (the nominal robot
        type's rigid-body dynamics and the robot file's gear stiffness,
        :mod:`flexpath.training.feedforward`), so the controller's ``r`` are
        left with the servo loops' lag, and the model prior inverts the
        motor-side response.  Off: Eq. 4 on ``q_d`` (the paper), the model
        prior on the arm-side taps.
    servo_model : bool
        Identify the servo cascade of the robot's own controller from the
        first excited run (:mod:`flexpath.method.servo`: position P and
        velocity PI loops, the load of the nominal rigid-body model, friction)
        and let Eq. 4 act on its inverse along the target, so the servo loops
        are answered with the configuration and load of every new path; Eq.
        4's ``r`` (model prior: 0) learn what the model leaves.  Off: Eq. 4
        inverts the servo loops itself (the model prior on Level 1's FIR).
    coupling : bool
        Also learn the main-axis coupling A2 ↔ A3 (each sees the other's
        preview; :mod:`flexpath.training.feedforward`), held at 0 by the ridges
        where the training path does not excite it.
    static : bool
        External mode with a calibration that kept its poses: add the static
        compensation ``δ(q_d) = κ g(q_d) + o`` fitted to the calibration's
        residuals (:mod:`flexpath.method.static`) to the commands from the
        first run on, so that Eq. 4 learns the motion-dependent rest.  Off:
        the static error stays (Eq. 4 cannot express it).
    static_model : {"full", "joints"}
        The static compensation's model (:func:`flexpath.method.static.fit_static`):
        ``"full"`` (default since 2026-12-22) adds to the joint terms (the
        type's gear sag ``κ g(q)`` and the zero offsets ``o``) the link
        lengths and the rigid motion the tracker's registration removed;
        ``"joints"`` the joint terms alone, the default before.  Measured
        (12 ms, training seeds 0 / 1 / 3, evaluation seed S + 100): on the
        training robot's untrained paths −0.2…+2.3 points (``vertical_circle``
        −96.5 / −96.9 / −96.8 % against −94.3 / −94.9 / −94.5, ``corners``
        −83.3 / −83.9 / −80.9 against −81.9 / −83.1 / −79.4); over the fleet
        ``kr6:variant=0…99`` on ``reference`` the 5th percentile / worst
        72.8 / 67.4, 72.9 / 67.3, 72.6 / 67.4 % against 71.1 / 65.3, 71.6 /
        65.6, 71.4 / 65.5 (median within 0.2; robots 1000…1099, seed 0: 68.3
        / 57.8 against 66.6 / 55.8; 4 ms, seed 1: 52.2 / 44.0 against 49.8 /
        39.4), unit by unit on 0…99 −2.2…+2.3 points (52 of 100 better).  One of the
        units that lose is ``kr6:variant=3``: −80.9 against −83.1 % (4 ms,
        seed 1: −69.2 against −72.3, its geometry's bound −70.8).  Before the
        servo model the full model made Eq. 4 generalise worse
        (``vertical_loop`` −60 against −71 %); with it, it does not.
    model_inverse_below_deg : float
        Joints whose range of motion on the training path is below this
        (deg) take Eq. 4's coefficients from the inverse of their identified
        motor-side response, unscheduled,
        instead of the fit (:func:`flexpath.method.feedforward.model_inverse_coefficients`);
        0 (default) = none.  The held joints stay at the model inverse
        while the others are refined (a ridge of 10⁸).  15° (the default until
        2026-12-21, A4 and A5 on ``reference``) gained ``vertical_loop``
        +4.9…+7.3 points when the model prior weighed each joint's own data;
        with ``model_prior_floor`` the prior holds a joint the path hardly
        moves at its model inverse anyway, and a hard hold is worse
        (2026-12-21, training seeds 0, 1, 3, ``compare(…, seed=S + 100)``,
        0 against 15: 12 ms ``circles`` +0.7…+1.0, ``vertical_circle``
        +1.1…+1.9, ``inclined_circle`` +0.8…+1.4, ``vertical_loop`` +1.1…+1.8,
        ``corners`` +0.2…+0.5, ``reference`` and variant 3 −0.1…−0.2; 4 ms
        ``circles`` +1.0…+2.4, ``vertical_circle`` +2.3…+3.9, ``vertical_loop``
        +4.5…+5.2, variant 3 −0.4…−0.5 — both changes together).
    model_prior : float
        Level 3's model prior (:mod:`flexpath.method.direct`): the directions
        of the coefficients the training path does not excite are pulled
        towards the inverse of each moving joint's identified response
        (motor-side with ``gear_deflection`` or in internal mode, else the
        arm-side taps), in the metric of that inverse on broad-band
        motion, with this weight relative to the data of the joint the path
        moves most (``model_prior_floor``); 0 = off (they
        stay at the fit of ``q_c*``, the default before).  With 3·10⁻⁴ against
        0 (12 ms, training seeds 0, 1, 3, ``compare(…, seed=100)``):
        ``vertical_loop`` +6.7 / +6.2 / +5.7 points, ``corners`` +1.2 / +1.1 /
        +1.4, ``inclined_circle`` +1.3 / +1.5 / +1.3, ``reference`` +0.4 / +0.6
        / +0.3, ``circles`` −0.5 / −0.2 / −0.4, variant 3 and
        ``vertical_circle`` within 0.2; 10⁻⁴ and 10⁻³ gave less on the loop
        (seed 0: −76.0 / −77.1 % against −77.6 %).  At 4 ms (seed 1):
        ``reference`` +0.8, ``circles`` −1.0, the others within 0.8.  (These
        figures: 2026-12-17, each joint's prior relative to its own data.)
    model_prior_floor : float
        ``f`` of the model prior (:func:`flexpath.method.direct.direct_feedforward`):
        each joint's prior weighs ``model_prior`` times at least ``f`` times
        the data of the joint the path moves most.  1 (default): the same
        absolute weight for every joint, so a joint that the training path
        hardly moves (A5: 9°, 0.4 % of A3's data on ``reference``) is held
        near its model inverse instead of near the fit of what Level 2 asked
        of it there; 0: relative to each joint's own data (the rule before).
        Against 0 with the still joints held (the defaults before), see
        ``model_inverse_below_deg``; on seed 0 at 12 ms ``f`` = 0.03 / 0.1 /
        0.4 / 1 with A4 alone held gave ``vertical_loop`` −79.9 / −80.5 /
        −81.1 / −81.6 %, ``circles`` −89.6 / −89.6 / −89.5 / −89.2 %.
        Ridges of the coupling coefficients: of the direct refinement (as
        ``direct_ridge``) and ``σ_r`` of the fit of Eq. 4 (rad/rad).  On a path
        that moves A2 and A3 together (``reference``) the partner's preview is
        nearly collinear with the joint's own, so the coupling needs a ridge
        of its own.
    joint_weight : float
        μ of a weak joint-space tracking term ``μ ‖q_d − q − G Δq_c‖²`` added
        to the cartesian error (m²/rad²).  The cartesian rows leave 3–4 of
        the 6 joint directions free; without this term the minimum-norm
        solution spreads the correction over joints whose own motion does
        not explain it, and the decoupled controller of Eq. 4 cannot learn it.
    correction_limit_deg : float or tuple of 6 float
        Bound on |q_c − q_d|, deg: one for all joints or one per joint.
    delta_x_tol_mm : float
        External mode: the final check passes when the rms change of the
        (smoothed) Δx normal to the motion is below this, mm.
    offset_cutoff_hz : float
        Δx is low-pass filtered (zero phase) at this frequency before it is
        reused: the deformation follows the path's accelerations, the device
        noise is white.
    max_measured_runs : int
        External mode: tracker runs allowed (after calibration).
    single_first_run : bool
        External mode: identify and measure Δx in one first run.  Its excitation
        is kept above ``measured_excitation_low_hz`` so that the Δx low-pass
        (``offset_cutoff_hz``) removes the deformation it causes; the path's own
        motion supplies the low frequencies for the identification.  Off: an
        encoder run with broadband excitation, then a measured run without.
    measured_excitation_low_hz : float
        Lower band edge of that excitation, Hz.
    remeasure_after : int
        External mode: measure Δx again with the controller of this
        iteration (the paper's check of Eq. 7 with the adapted controller) and
        go on with the new Δx; 0 = only when training has converged.
    excited_runs : int
        Runs (from the first) that carry excitation and update the joint
        model; later runs are clean and only measure the error.  0 = every run.
    carry_offset : bool
        External mode with ``compliance``: carry Δx from the measured run to
        each encoder-only run with the compliance model (the deformation
        follows the run's own accelerations,
        :meth:`flexpath.method.elastic.Compliance.offset_for`); off = the
        paper's constant Δx.
    robot_units : bool
        The values above are the KR6's; :func:`train` converts them to the
        robot's own units first (:meth:`for_robot`; the identity on the KR6).
        False: use them as given.
    """

    mode: str = "external"
    frame: str = "position"
    pose_length_m: float = 0.1
    along_track: bool = True
    n_s: int | None = None
    n_d: int | None = None
    model_s: float = 0.12
    preview_s: float = 0.18
    max_preview: int = 30
    max_iterations: int = 8
    tol: float = 0.02
    excitation_rms_deg: float = 0.05
    excitation_limit_deg: float = 0.2
    excitation_band_hz: tuple[float, float] = (0.5, 25.0)
    lam0: float = 1e-3
    lam1: float = 1e-1
    joint_weight: float = 0.1
    compliance: bool = True
    arm_model: str = "quasi_static"
    arm_ring_s: float = 0.24
    level3: str = "direct"
    direct_ridge: float = 1e-6
    direct_along_weight: float = 0.0
    direct_joint_weight: float = 0.1
    schedule: bool = False
    schedule_feature: str = "tcp_lever_arm_squared"
    schedule_clip: bool = True
    gear_deflection: bool = True
    servo_model: bool = True
    coupling: bool = False
    coupling_ridge: float = 1e-2
    coupling_prior_std: float = 0.05
    model_inverse_below_deg: float = 0.0
    model_prior: float = 3e-4
    model_prior_floor: float = 1.0
    static: bool = True
    static_model: str = "full"
    correction_limit_deg: float | tuple[float, ...] = 5.0
    delta_x_tol_mm: float = 0.1
    offset_cutoff_hz: float = 4.0
    max_measured_runs: int = 2
    remeasure_after: int = 0
    carry_offset: bool = True
    excited_runs: int = 1
    single_first_run: bool = True
    measured_excitation_low_hz: float = 6.0
    robot_units: bool = True

    def for_robot(self, scales) -> "TrainSettings":
        """These settings (given for the KR6) in the units of another robot.

        With the robot's :class:`~flexpath.robot.derive.LearningScales`
        (lever ``L = R/R_KR6``, speed, mode and encoder ratios): ``lam0``,
        ``lam1`` and ``joint_weight`` (m²/rad²) × L², ``delta_x_tol_mm`` × L,
        ``correction_limit_deg`` × the robot's per-joint limit over the KR6's 5°
        (:func:`~flexpath.robot.derive.correction_limits_deg`), the upper band edge of the
        excitation × mode, its rms and bound × encoder.  The identity for the
        KR6; done once (the result has ``robot_units = False``).
        """
        if not self.robot_units:
            return self

        L2 = scales.lever ** 2
        lo, hi = self.excitation_band_hz
        corr = limit_value(np.asarray(self.correction_limit_deg, float) * scales.correction_limit_deg
                           / KR6_CORRECTION_LIMIT_DEG)
        return replace(self, lam0=self.lam0 * L2, lam1=self.lam1 * L2, joint_weight=self.joint_weight * L2,
                       delta_x_tol_mm=self.delta_x_tol_mm * scales.lever,
                       correction_limit_deg=corr if isinstance(corr, float) else tuple(corr),
                       excitation_band_hz=(lo, hi * scales.mode),
                       excitation_rms_deg=self.excitation_rms_deg * scales.encoder,
                       excitation_limit_deg=self.excitation_limit_deg * scales.encoder, robot_units=False)

    def __post_init__(self) -> None:
        if not isinstance(self.correction_limit_deg, (int, float)):
            object.__setattr__(self, "correction_limit_deg", tuple(
                float(v) for v in per_joint_limit(self.correction_limit_deg, "correction_limit_deg")))
        else:
            per_joint_limit(self.correction_limit_deg, "correction_limit_deg")
        if self.mode not in MODES:
            raise ValueError(f"mode {self.mode!r} is unknown; use 'internal' or 'external'")
        if self.level3 not in ("direct", "fit"):
            raise ValueError(f"level3 {self.level3!r} is unknown; use 'direct' or 'fit'")

        if self.schedule_feature not in SCHEDULE_FEATURES:
            raise ValueError(f"schedule_feature {self.schedule_feature!r} is unknown; use one of "
                             f"{', '.join(map(repr, SCHEDULE_FEATURES))}")

        if self.static_model not in STATIC_MODELS:
            raise ValueError(f"static_model {self.static_model!r} is unknown; use one of "
                             f"{', '.join(map(repr, STATIC_MODELS))}")
        if self.arm_model not in ARM_MODELS:
            raise ValueError(f"arm_model {self.arm_model!r} is unknown; use one of {', '.join(map(repr, ARM_MODELS))}")
        if not self.arm_ring_s >= 0:
            raise ValueError(f"arm_ring_s must be >= 0 s, got {self.arm_ring_s!r}")
        if self.frame not in FRAMES:
            raise ValueError(f"frame {self.frame!r} is unknown; use 'position', 'motion' or 'pose'")
        if self.frame == "pose" and self.mode == "external":
            raise ValueError("frame 'pose' needs the orientation, which the tracker does not measure; "
                             "use mode 'internal' or frame 'motion'")
        if not self.coupling_prior_std > 0:
            raise ValueError(f"coupling_prior_std must be > 0, got {self.coupling_prior_std!r}")
        if not self.pose_length_m > 0:
            raise ValueError(f"pose_length_m must be > 0 m, got {self.pose_length_m!r}")
        if isinstance(self.max_preview, bool) or not isinstance(self.max_preview, int) or self.max_preview < 1:
            raise ValueError(f"max_preview must be an integer >= 1, got {self.max_preview!r}")
        for name in ("n_s", "n_d"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
                raise ValueError(f"{name} must be None (from seconds) or an integer >= 1, got {v!r}")
        if not (self.model_s > 0 and self.preview_s > 0):
            raise ValueError(f"model_s and preview_s must be > 0 s, got {self.model_s!r}, {self.preview_s!r}")
        for name in ("excited_runs", "remeasure_after", "max_measured_runs",
                     "direct_along_weight", "direct_joint_weight", "joint_weight", "direct_ridge",
                     "coupling_ridge", "model_inverse_below_deg", "model_prior", "model_prior_floor"):
            if not getattr(self, name) >= 0:  # NaN fails too
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")

    def for_cycle(self, cycle_s: float) -> "TrainSettings":
        """These settings with ``n_s`` and ``n_d`` in cycles of ``cycle_s`` (given ones are kept).

        ``n_s = round(model_s / T)``, ``n_d = min(round(preview_s / T), max_preview)``.
        """
        if self.n_s is not None and self.n_d is not None:
            return self
        return replace(self, n_s=self.n_s or max(1, int(round(self.model_s / cycle_s))),
                       n_d=self.n_d or max(1, min(self.max_preview, int(round(self.preview_s / cycle_s)))))

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class IterationInfo:
    """What one training iteration saw (errors in mm, rms over the motion)."""

    iteration: int
    error_rms_mm: float
    error_max_mm: float
    tracker_runs: int
    encoder_runs: int
    model_rms: float
    seconds: dict[str, float]

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class TrainResult:
    """The trained controller and how training went."""

    controller: FeedforwardController
    model: JointModel
    history: tuple[IterationInfo, ...]
    tracker_runs: int
    encoder_runs: int
    converged: bool
    rolled_back: bool
    delta_x_checks: tuple[float, ...]
    settings: TrainSettings
    seconds: dict[str, float]
    messages: tuple[str, ...] = ()
    #: External mode: the last measured run's Δx (Eq. 7, smoothed, (N, 3) m), its compliance model
    #: and encoder angles (N, 6) — what path mode (:mod:`flexpath.training.refine.refine`) continues from.
    delta_x: np.ndarray | None = field(default=None, repr=False)
    compliance: Compliance | None = field(default=None, repr=False)
    delta_x_q: np.ndarray | None = field(default=None, repr=False)
    #: External mode: the final measured check run (clean, with the trained controller), if one was made.
    check_record: Record | None = field(default=None, repr=False)

    def to_dict(self) -> dict[str, Any]:
        return {
            "tracker_runs": self.tracker_runs,
            "encoder_runs": self.encoder_runs,
            "converged": self.converged,
            "rolled_back": self.rolled_back,
            "delta_x_checks_mm": list(self.delta_x_checks),
            "history": [h.to_dict() for h in self.history],
            "settings": self.settings.to_dict(),
            "seconds": self.seconds,
            "messages": list(self.messages),
            "model_quality": self.controller.model_quality,
        }


class _Timer:
    def __init__(self) -> None:
        self.totals: dict[str, float] = {"simulate": 0.0, "identify": 0.0, "optimise": 0.0, "fit": 0.0}

    def add(self, key: str, t0: float) -> float:
        dt = time.perf_counter() - t0
        self.totals[key] = self.totals.get(key, 0.0) + dt
        return dt


def _tcp_jacobians(kinematics, q: np.ndarray) -> np.ndarray:
    return kinematics.jacobians(q)[:, :3, :]


def orientation_error(kinematics, q_desired: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Rotation vectors ``log(R_d Rᵀ)`` (N, 3) from the TCP orientation at ``q`` to that at ``q_desired``, rad.

    Expressed in the base frame, like the angular rows of the TCP Jacobian
    (``LOCAL_WORLD_ALIGNED``): to first order ``e_R ≈ J_ω (q_d − q)``.
    """
    _, R_d = kinematics.fk_many(q_desired, rotations=True)
    _, R = kinematics.fk_many(q, rotations=True)
    return Rotation.from_matrix(np.einsum("kij,klj->kil", R_d, R)).as_rotvec()


def cartesian_error(record: Record, kinematics, *, mode: str, frame: str = "position",
                    along_track: bool = True, delta_x: np.ndarray | None = None,
                    T_p: np.ndarray | None = None, pose_length_m: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Error ``e`` (N, p) and ``A = Φ J`` (N, p, 6) of Eq. 2 / Eq. 6 for one run.

    Parameters
    ----------
    record : Record
        The run (uses ``x_desired``, ``x_motor``, ``q_motor``; ``q_desired`` for
        ``frame = "pose"``).
    kinematics : RobotModel
        Nominal kinematics of the robot type (TCP Jacobians).
    mode : {"internal", "external"}
    frame : {"position", "motion", "pose"}
        Internal mode's selection Φ (``pose``: 3 position rows, then 3
        orientation rows scaled by ``pose_length_m``).
    along_track : bool
        External mode: add the encoder along-track error as a third row.
    delta_x : (N, 3) ndarray, optional
        External mode: the deformation offset Δx = x_a − f(q) (Eq. 7); NaN = missing.
    T_p : (N, 2, 3) ndarray, optional
        The motion frame of the desired path (computed if not given).
    pose_length_m : float
        Length that turns orientation errors (rad) into TCP displacements (m).

    Returns
    -------
    e : (N, p) ndarray, m — NaN where the external data is missing.
    A : (N, p, 6) ndarray, m/rad.
    """
    if T_p is None:
        T_p = motion_frame(record.x_desired, record.cycle_s)
    if mode == "internal" and frame == "pose":
        # Φ = I₆: [x_d − x; L log(R_d Rᵀ)] and A = [J_v; L J_ω]
        J = kinematics.jacobians(record.q_motor)
        e_R = orientation_error(kinematics, record.q_desired, record.q_motor)
        e = np.concatenate([record.x_desired - record.x_motor, pose_length_m * e_R], axis=1)
        return e, np.concatenate([J[:, :3], pose_length_m * J[:, 3:]], axis=1)
    Jp = _tcp_jacobians(kinematics, record.q_motor)
    diff = record.x_desired - record.x_motor
    if mode == "internal":
        if frame == "position":
            return diff, Jp
        return np.einsum("kpi,ki->kp", T_p, diff), np.einsum("kpi,kij->kpj", T_p, Jp)
    if delta_x is None:
        raise ValueError("external mode needs the deformation offset delta_x (Eq. 7)")
    e_n = np.einsum("kpi,ki->kp", T_p, diff - delta_x)
    A_n = np.einsum("kpi,kij->kpj", T_p, Jp)
    if not along_track:
        return e_n, A_n
    t_dir = np.cross(T_p[:, 0, :], T_p[:, 1, :])  # (n1, n2, t) right-handed: t = n1 × n2
    e_t = np.einsum("ki,ki->k", t_dir, diff)[:, None]
    A_t = np.einsum("ki,kij->kj", t_dir, Jp)[:, None, :]
    return np.concatenate([e_n, e_t], axis=1), np.concatenate([A_n, A_t], axis=1)


@dataclass(frozen=True)
class ErrorTerms:
    """The error terms of Level 2 for one run (see :func:`error_terms`).

    Attributes
    ----------
    terms : list of (A (N, p, 6), h (n_t, 6), e (N, p))
        Each term with the taps of what it measures (arm side for the rows the
        tracker sees, motor side for the encoder rows); ``e`` already has the
        predicted effect of the run's excitation added back.
    level3_weights : list of float
        Weight of each term in the direct refinement of Level 3.
    weights : (N,) ndarray
        Sample weights (the motion mask; 0 where the error is not finite).
    normal_error : (M,) ndarray
        |error normal to the motion| over the weighted samples, m (the
        reported figure).
    """

    terms: list
    level3_weights: list
    weights: np.ndarray
    normal_error: np.ndarray

    @property
    def rms_mm(self) -> float:
        return float(np.sqrt(np.mean(self.normal_error ** 2))) * M_TO_MM


def error_terms(path: Path, kinematics, record: Record, h: np.ndarray, *, settings: TrainSettings,
                delta_x: np.ndarray | None = None, compliance: Compliance | None = None,
                delta_x_q: np.ndarray | None = None, excitation_in_record: np.ndarray | None = None,
                T_p: np.ndarray | None = None, mask: np.ndarray | None = None,
                static_offsets: np.ndarray | None = None) -> ErrorTerms:
    """The error of a run (Eq. 2 / Eq. 6) as the terms Level 2 minimises.

    Parameters
    ----------
    path : Path
    kinematics : RobotModel
        Nominal kinematics (TCP Jacobians).
    record : Record
        The run.
    h : (n_s, 6) ndarray
        Motor-side impulse responses of the joint model.
    settings : TrainSettings
    delta_x, compliance, delta_x_q
        External mode: Δx of Eq. 7, the compliance model and the encoder angles
        of the run Δx was measured in (Δx is carried to ``record`` when that
        is another run and ``settings.carry_offset``).
    excitation_in_record : (N, 6) ndarray, optional
        Excitation in ``record.q_command``: its predicted effect is added back.
    static_offsets : (N, 6) ndarray, optional
        The static compensation ``δ(q_d)`` of the controller being learned
        (:mod:`flexpath.method.static`): the motors are meant to stand off
        ``q_d`` by it, so the encoder along-track row aims at ``x_d + J_p δ``
        instead of removing it.  The weak joint term keeps aiming at ``q_d``
        (measured: see the comment there).

    Returns
    -------
    ErrorTerms
    """
    s = settings.for_cycle(path.cycle_s)
    cycle = path.cycle_s
    external = s.mode == "external"
    if mask is None:
        mask = motion_mask(path.x, cycle)
    if T_p is None:
        T_p = motion_frame(path.x, cycle)
    if (external and s.carry_offset and compliance is not None and delta_x_q is not None
            and delta_x is not None and not np.array_equal(delta_x_q, record.q_motor)):
        # Δx carried from the measured run to this one: the deformation follows its accelerations
        delta_x = compliance.offset_for(delta_x, (delta_x_q, _tcp_jacobians(kinematics, delta_x_q)),
                                        (record.q_motor, _tcp_jacobians(kinematics, record.q_motor)), cycle)
    e, A = cartesian_error(record, kinematics, mode=s.mode, frame=s.frame,
                           along_track=s.along_track, delta_x=delta_x, T_p=T_p, pose_length_m=s.pose_length_m)
    if static_offsets is not None and external:
        if s.along_track:
            # e_t = t·(x_d + J_p δ − x_motor): the motor TCP is meant to be off the path by J_p δ
            t_dir = np.cross(T_p[:, 0, :], T_p[:, 1, :])
            e = e.copy()
            e[:, 2] += np.einsum("ki,kij,kj->k", t_dir, _tcp_jacobians(kinematics, record.q_motor), static_offsets)
    # error terms, each with the taps of what it measures (motor or arm side) and
    # its weight in the direct refinement of Level 3
    if external:
        h_n = arm_response(h, compliance, kinematics, path.q, s, cycle)
        terms = [(A[:, :2], h_n, e[:, :2])]
        # the excitation's effect is removed with the quasi-static arm: the measured Δx is low-passed below
        # the excitation's band, and the resonant arm's modes would add back what Δx never held (an update
        # from an excited run of the standard controller took reference's true error from 1.29 to 1.25 mm
        # with them, to 0.46 mm without)
        eps_taps = [h_n if s.arm_model == "quasi_static" or compliance is None else arm_taps(h, compliance.c, cycle)]
        w3 = [1.0]
        if s.along_track:
            terms.append((A[:, 2:], h, e[:, 2:]))
            eps_taps.append(h)
            w3.append(s.direct_along_weight)
    else:
        terms = [(A, h, e)]
        eps_taps = [h]
        w3 = [1.0]
    if s.joint_weight > 0:
        # weak joint-space term: pins the directions the cartesian rows leave free
        mu = np.sqrt(s.joint_weight)
        # (it aims at q_d, not q_d + δ: a regulariser of the directions the path leaves free — aimed at
        # q_d + δ it cost 2–3 points on vertical_loop and corners, training seeds 0 and 3, the same elsewhere)
        terms.append((np.broadcast_to(mu * np.eye(6), (path.n, 6, 6)), h, mu * (path.q - record.q_motor)))
        eps_taps.append(h)
        w3.append(s.direct_joint_weight)
    if excitation_in_record is not None:
        terms = [(A_t, h_t, e_t + predict_error_change(A_t, h_e, excitation_in_record))
                 for (A_t, h_t, e_t), h_e in zip(terms, eps_taps)]
    e_c = terms[0][2]
    w = mask.astype(float)
    w[~np.all(np.isfinite(e_c), axis=1)] = 0.0
    # reported error: the TCP position normal to the motion, whatever Φ the optimum uses
    e_norm = e_c[:, :2] if (external or s.frame == "motion") else np.einsum("kpi,ki->kp", T_p, e_c[:, :3])
    return ErrorTerms(terms=terms, level3_weights=w3, weights=w,
                      normal_error=np.linalg.norm(e_norm[w > 0], axis=1))


def arm_response(h: np.ndarray, compliance: Compliance | None, kinematics, q_desired: np.ndarray,
                 s: TrainSettings, cycle: float) -> np.ndarray:
    """Level 2's arm-side taps for the TCP rows (``s.arm_model``), or the motor taps without a compliance.

    ``"resonant"`` needs the robot file's gear stiffness and damping
    (``kinematics.params``) and the nominal joint inertias (``mass_matrix``),
    averaged over every 5th sample of ``q_desired``.
    """
    if compliance is None:
        return h
    if s.arm_model == "quasi_static":
        return arm_taps(h, compliance.c, cycle)
    params = getattr(kinematics, "params", None)
    if params is None or not hasattr(kinematics, "mass_matrix"):
        raise ValueError("arm_model 'resonant' needs the nominal RobotModel of the robot type (its robot file's "
                         "gear stiffness and damping, its joint inertias); use arm_model 'quasi_static'")
    inertia = np.mean([np.diag(kinematics.mass_matrix(q)) for q in np.asarray(q_desired)[::5]], axis=0)
    return resonant_arm_taps(h, inertia, params.arr("joints", "gear_stiffness"), params.arr("joints", "gear_damping"),
                             cycle, ring_s=s.arm_ring_s)


@dataclass(frozen=True)
class StepResult:
    """One pass of Levels 1–3 over recorded runs (see :func:`learn_step`)."""

    model: JointModel
    q_star: np.ndarray
    controller: FeedforwardController
    error_rms_mm: float
    error_max_mm: float
    seconds: dict[str, float]


def learn_step(path: Path, kinematics, record: Record, *, settings: TrainSettings,
               q_ff: np.ndarray | None = None, excitation_in_record: np.ndarray | None = None,
               model: JointModel | None = None, id_runs: tuple[tuple[np.ndarray, np.ndarray], ...] = (),
               delta_x: np.ndarray | None = None, compliance: Compliance | None = None,
               trained_on: dict | None = None,
               current: FeedforwardController | None = None,
               delta_x_q: np.ndarray | None = None,
               static: StaticCompensation | None | str = "run") -> StepResult:
    """Levels 1–3 once: identify, optimise the commands of ``record``, fit Eq. 4.

    The plant-free core of :func:`train` — it also serves offline training
    from recorded or imported runs.

    Parameters
    ----------
    path : Path
        The training path.
    kinematics : RobotModel
        Nominal kinematics (TCP Jacobians).
    record : Record
        The run whose error is minimised (its ``q_command`` = ``q_ff`` +
        ``excitation_in_record``).
    settings : TrainSettings
    q_ff : (N, 6) ndarray, optional
        The commands of the current controller without excitation
        (default ``record.q_command − excitation_in_record``).
    excitation_in_record : (N, 6) ndarray, optional
        Excitation contained in ``record.q_command`` (its predicted effect is
        removed from the error), default none.
    model : JointModel, optional
        The joint model so far (prior of the identification).
    id_runs : tuple of (q_command, q_motor)
        Runs to identify from (in order), continuing from ``model``.
    delta_x : (N, 3) ndarray, optional
        External mode: the deformation offset (Eq. 7).
    compliance : Compliance, optional
        External mode: the compliance model (arm-side taps).
    delta_x_q : (N, 6) ndarray, optional
        Encoder angles of the run ``delta_x`` was measured in.  When ``record``
        is another run, ``delta_x`` is carried to it with the compliance model
        (``settings.carry_offset``).
    current : FeedforwardController, optional
        The controller that ran ``record`` (prior of ``level3 = "direct"``;
        default the standard controller).
    static : StaticCompensation or None or "run"
        The static compensation of the new controller: ``"run"`` (default)
        that of ``current``, None none.  Eq. 4 is fitted to ``q_c* − δ(q_d)``
        and the along-track row aims at ``x_d + J_p δ`` (:func:`error_terms`).

    Returns
    -------
    StepResult
    """
    s = settings.for_cycle(path.cycle_s)
    cycle = path.cycle_s
    timer = _Timer()
    external = s.mode == "external"
    mask = motion_mask(path.x, cycle)
    T_p = motion_frame(path.x, cycle)
    eps_rec = np.zeros_like(record.q_command) if excitation_in_record is None else excitation_in_record
    if q_ff is None:
        q_ff = record.q_command - eps_rec
    # ---- Level 1: identification (continues from the previous model) ----
    t0 = time.perf_counter()
    for q_c, q_m in id_runs:
        model = identify(q_c, q_m, cycle_s=cycle, n_s=s.n_s, prior=model)
    timer.add("identify", t0)
    if model is None:
        raise ValueError("learn_step needs a joint model: give id_runs (a run with excitation) or a model")
    h = model.fir_taps()
    # ---- error of this run (Eq. 2 / Eq. 6) ----
    t0 = time.perf_counter()
    static_run = getattr(current, "static", None)
    if isinstance(static, str):
        if static != "run":
            raise ValueError(f"learn_step: static={static!r}; give a StaticCompensation, None or 'run'")
        static = static_run
    static_q = static.offsets(path.q, kinematics, cycle) if static is not None else None
    et = error_terms(path, kinematics, record, h, settings=s, delta_x=delta_x, compliance=compliance,
                     delta_x_q=delta_x_q, excitation_in_record=eps_rec, T_p=T_p, mask=mask, static_offsets=static_q)
    terms, w3, w, err = et.terms, et.level3_weights, et.weights, et.normal_error
    # ---- Level 2: optimal commands for this path ----
    dq = solve_terms([(A_t, h_t, np.where(np.isfinite(e_t), e_t, 0.0), w) for A_t, h_t, e_t in terms],
                     lam0=s.lam0, lam1=s.lam1)
    q_star = q_ff + dq
    timer.add("optimise", t0)
    # ---- Level 3: feedforward controller ----
    t0 = time.perf_counter()
    if current is not None and not isinstance(current, FeedforwardController):
        raise ControllerError(f"the run was made with {type(current).__name__} (flexpath refine), not a controller; "
                              "a controller learns from runs of a controller or of the standard one")
    wanted = (s.schedule, s.schedule_feature if s.schedule else None, s.coupling, s.gear_deflection, s.servo_model)
    has_servo = current is not None and current.servo is not None
    if current is not None and (current.n_d != s.n_d or (current.scheduled and not s.schedule)
                                or (current.scheduled and current.feature != s.schedule_feature)
                                or (current.coupled and not s.coupling)
                                or (current.elastic and not s.gear_deflection)
                                or (has_servo and not s.servo_model)):
        raise ControllerError(
            f"the run was made with a controller of n_d = {current.n_d}"
            f"{f' scheduled on {current.feature}' if current.scheduled else ''}"
            f"{' with the A2/A3 coupling' if current.coupled else ''}"
            f"{' with the gear deflection' if current.elastic else ''}"
            f"{' with a servo model' if has_servo else ''}; learning from it needs settings "
            f"with n_d = {current.n_d}"
            f"{f', schedule = True, schedule_feature = {current.feature!r}' if current.scheduled else ''}"
            f"{', coupling = True' if current.coupled else ''}"
            f"{', gear_deflection = True' if current.elastic else ''}"
            f"{', servo_model = True' if has_servo else ''}")
    servo = None
    if s.servo_model:
        # identified once, on the first excited run; later steps keep the controller's
        servo = current.servo if has_servo else identify_servo_run(kinematics, id_runs, cycle)
    # the recursive Kalman filter continues from the controller that ran (its ψ̄ and range too)
    prior = current if current is not None and current.structure == wanted else None
    # Eq. 4 is fitted to what the static compensation leaves of q_c*
    q_fit = q_star if static_q is None else q_star - static_q
    kappa = gear_compliance(kinematics) if s.gear_deflection else None
    # what Eq. 4 acts on, once for the fit, the refinement's basis and its command change
    target = controller_target(path.q, kinematics=kinematics, cycle_s=cycle, gear_compliance=kappa, servo=servo)
    ctrl = fit_feedforward(path.q, q_fit, n_d=s.n_d, cycle_s=cycle, mask=mask, trained_on=trained_on,
                           scheduled=s.schedule, kinematics=kinematics, prior=prior,
                           feature=s.schedule_feature, clip=s.schedule_clip, coupled=s.coupling,
                           coupling_prior_std=s.coupling_prior_std, gear_compliance=kappa, servo=servo,
                           target=target)
    if static is not None:
        ctrl = replace(ctrl, static=static)
    still = np.zeros(N_JOINTS, dtype=bool)
    if s.model_inverse_below_deg > 0:
        still = still_joints(path.q, mask, s.model_inverse_below_deg)
    r_m, grams, moving = model_inverse(s, h, compliance, still, cycle, servo)
    if np.any(still):
        # joints the training path barely moves: the model inverse, held there while the other
        # joints are refined (they answer to the error with it in place)
        theta_m = ctrl.theta.copy()
        theta_m[:, still] = 0.0
        theta_m[:s.n_d, still] = r_m[:, still]
        ctrl = ctrl.with_theta(theta_m)
    if s.level3 == "direct":
        # refine the fit on the predicted error of Eq. 3: linearised about the controller that
        # ran (its commands produced e), ridge towards the fit of q_c*, model prior towards r_m
        theta_run = np.zeros_like(ctrl.theta)
        if current is not None:
            theta_run[:s.n_d] = current.r
            if current.scheduled:
                theta_run[s.n_d:2 * s.n_d] = current.s
            if current.coupled:
                theta_run[-s.n_d:] = current.coupling
        # (the metric's own term at full weight, the others only as a weak regulariser)
        weighted = [(np.sqrt(w) * A_t, h_t, np.sqrt(w) * e_t) for (A_t, h_t, e_t), w in zip(terms, w3) if w > 0]
        # what the new controller commands at the run's coefficients against what ran: a static
        # compensation the run did not carry (offline training with a calibration) or a target the run's
        # controller did not have (the first step: the gear deflection, the servo model's inverse) — the
        # refinement sees the error they leave, not the part they remove
        dq_s = ctrl.with_theta(theta_run).commands(path.q, kinematics=kinematics, target=target) - q_ff
        if np.any(np.abs(dq_s) > 1e-12):
            weighted = command_effect(weighted, dq_s)
        ctrl = ctrl.with_theta(level3_direct(s, path, kinematics, ctrl, weighted, theta_run, mask, still,
                                             (r_m, grams, moving), target=target))
    timer.add("fit", t0)
    return StepResult(model=model, q_star=q_star, controller=ctrl,
                      error_rms_mm=et.rms_mm,
                      error_max_mm=float(err.max()) * M_TO_MM, seconds=dict(timer.totals))


def twin_calibration(plant, settings: TrainSettings):
    """The twin's device calibration that training fits the static compensation to, or None.

    External mode with ``settings.static``: the device is calibrated on the
    static poses before the first measured run, as on a cell.
    """
    return plant.calibration() if settings.mode == "external" and settings.static else None


def static_from_calibration(calibration, kinematics, messages: list[str] | None = None, *, model: str):
    """The static compensation (``model``: :func:`~flexpath.method.static.fit_static`) fitted to
    ``calibration``, or None (reason appended to ``messages``)."""
    try:
        static = fit_static(calibration, kinematics, model=model)
    except StaticFitError as exc:
        msg = f"no static compensation: {exc}"
        log.warning("%s", msg)
    else:
        q = static.quality
        if q["kept"]:
            return static
        # (fit_static has logged the dropped fit)
        msg = (f"no static compensation: it predicts unseen calibration poses at {q['leave_one_out_rms_mm']:.3f} mm "
               f"rms, not clearly better than none ({q['residual_rms_mm']:.3f} mm)")
    if messages is not None:
        messages.append(msg)
    return None


def measured_offset(record: Record, kinematics, path: Path, settings: TrainSettings):
    """Δx of Eq. 7 from a measured run (smoothed), and its compliance model."""
    cycle = path.cycle_s
    dx = smooth_offset(record.x_external - record.x_motor, cycle, cutoff_hz=settings.offset_cutoff_hz)
    comp = None
    if settings.compliance:
        comp = fit_compliance(record.q_motor, dx, _tcp_jacobians(kinematics, record.q_motor), cycle,
                              mask=motion_mask(path.x, cycle), cutoff_hz=settings.offset_cutoff_hz)
        log.info("compliance c = %s s² (explains %.0f %% of Δx)", np.round(comp.c, 7), 100 * comp.explained)
    return dx, comp


def normal_rms_mm(T_p: np.ndarray, mask: np.ndarray, d: np.ndarray) -> float:
    """rms of the part of ``d`` (N, 3) normal to the motion over the masked, finite samples, mm."""
    dn = np.einsum("kpi,ki->kp", T_p, d)
    good = mask & np.all(np.isfinite(dn), axis=1)
    return float(np.sqrt(np.mean(np.sum(dn[good] ** 2, axis=1)))) * M_TO_MM


def still_joints(q_desired: np.ndarray, mask: np.ndarray, below_deg: float) -> np.ndarray:
    """Joints whose range on the moving samples of a path is below ``below_deg``, (6,) bool.

    The joints Level 3 holds at the inverse of their identified response
    (``TrainSettings.model_inverse_below_deg``); none if nothing moves or
    ``below_deg <= 0``.
    """
    q = np.asarray(q_desired, float)[np.asarray(mask, bool)]
    if below_deg <= 0 or q.shape[0] == 0:
        return np.zeros(N_JOINTS, dtype=bool)
    return np.ptp(q, axis=0) * RAD_TO_DEG < below_deg


def level3_ridge(s: TrainSettings, ctrl: FeedforwardController, still: np.ndarray) -> np.ndarray:
    """Ridge of Level 3's direct refinement per coefficient, shaped like ``ctrl.theta``.

    ``direct_ridge`` everywhere, ``coupling_ridge`` on the coupling rows of a
    coupled controller, and 10⁸ on the still joints (:func:`still_joints`),
    which holds them at their model inverse.
    """
    rho = np.full(ctrl.theta.shape, s.direct_ridge)
    if ctrl.coupled:
        rho[-s.n_d:] = s.coupling_ridge
    rho[:, still] = 1e8
    return rho


def level3_direct(s: TrainSettings, path: Path, kinematics, ctrl: FeedforwardController, weighted: list,
                  theta_run: np.ndarray, mask: np.ndarray, still: np.ndarray, inverse,
                  target: np.ndarray | None = None) -> np.ndarray:
    """Level 3's direct refinement of ``ctrl`` (the fit of ``q_c*``, still joints at their model inverse).

    ``weighted``: the error terms at their Level-3 weights, measured with the
    commands of ``theta_run``; ``inverse``: :func:`model_inverse`'s
    ``(r_m, M, moving)``; ``target``: ``ctrl.target(path.q)`` when already
    computed.  The ridge (:func:`level3_ridge`) pulls towards ``ctrl``, the
    model prior (:func:`model_prior_metric`) the moving joints towards
    ``r_m``; the still joints keep ``ctrl``'s coefficients exactly.
    Returns the coefficients, shaped like ``ctrl.theta``.
    """
    r_m, grams, moving = inverse
    psi = ctrl.schedule(path.q, kinematics=kinematics)  # once, for the basis and the model prior
    metric, centre = (model_prior_metric(ctrl, r_m, grams, psi, mask, moving) if np.any(moving)
                      else (None, None))
    theta = direct_feedforward(weighted, ctrl.basis(path.q, kinematics=kinematics, schedule=psi, target=target),
                               theta_run,
                               weights=mask.astype(float), rho=level3_ridge(s, ctrl, still), prior=ctrl.theta,
                               metric=metric, metric_centre=centre, metric_weight=s.model_prior,
                               metric_floor=s.model_prior_floor)
    theta[:, still] = ctrl.theta[:, still]  # exactly (the ridge of 10⁸ held them to ~1e-8)
    return theta


def identify_servo_run(kinematics, id_runs, cycle: float) -> ServoModel:
    """The servo model (:mod:`flexpath.method.servo`) identified on the first run of ``id_runs``.

    Raises
    ------
    ValueError
        No run with excitation to identify it from, or the run does not show
        the cascade (the message says what to change).
    """
    if not id_runs:
        raise ValueError("the servo model is identified on a run with excitation: give id_runs, or set "
                         "TrainSettings(servo_model=False)")
    q_c, q_m = id_runs[0]
    try:
        return identify_servo(q_c, q_m, load_torque(kinematics, q_m, cycle), cycle)
    except ServoModelError as exc:
        raise ValueError(f"{exc}; or set TrainSettings(servo_model=False)") from None


def gear_compliance(kinematics) -> np.ndarray:
    """``K⁻¹`` of the robot type's gears (6,), rad/N·m, from its robot file (``joints.gear_stiffness``).

    Raises
    ------
    ValueError
        ``kinematics`` carries no robot file (not a RobotModel), or its gear
        stiffnesses are not all finite and > 0.
    """
    params = getattr(kinematics, "params", None)
    if params is None or not hasattr(params, "arr"):
        raise ValueError("gear_deflection needs the nominal RobotModel of the robot type (its robot file's "
                         "joints.gear_stiffness) as kinematics; pass one or set TrainSettings(gear_deflection=False)")
    K = params.arr("joints", "gear_stiffness")
    if K.shape != (N_JOINTS,) or not np.all(np.isfinite(K)) or np.any(K <= 0):
        raise ValueError(f"robot {getattr(params, 'name', '?')!r}: joints.gear_stiffness must be {N_JOINTS} finite "
                         f"values > 0 N·m/rad for the gear deflection, got {K}; fix the robot file or set "
                         "TrainSettings(gear_deflection=False)")
    return 1.0 / K


def model_inverse(s: TrainSettings, h: np.ndarray, compliance, still: np.ndarray,
                  cycle: float, servo: ServoModel | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Level 1's response inverted on broad-band motion, for Level 3: ``(r_m, M, moving)``.

    ``r_m`` (n_d, 6) and the metrics ``M`` (6, n_d, n_d) of
    :func:`~flexpath.method.feedforward.model_inverse_coefficients`, computed for the
    ``still`` joints and, with the model prior (``level3 = "direct"``,
    ``model_prior > 0``), for the ``moving`` ones (the others); zero elsewhere.
    The taps are arm-side (:func:`~flexpath.method.elastic.arm_taps`) with the
    identified compliance, motor-side without one (internal mode) or with
    ``gear_deflection`` (the controller's target already holds the arm's
    deflection, so Eq. 4 inverts the motors' response); a still
    joint's compliance cannot be identified on the path (no acceleration to
    fit it from), so it gets ``c_j = 0`` rather than a fitted noise.  With a
    ``servo`` model ``r_m = 0`` on the joints it identified (the target is
    already its inverse there; the metric ``M`` stays).
    """
    moving = ~still if s.level3 == "direct" and s.model_prior > 0 else np.zeros(N_JOINTS, dtype=bool)
    if not np.any(still | moving):
        return np.zeros((s.n_d, N_JOINTS)), np.zeros((N_JOINTS, s.n_d, s.n_d)), moving
    arm = compliance is not None and not s.gear_deflection
    h_m = arm_taps(h, np.where(still, 0.0, compliance.c), cycle) if arm else h
    r_m, grams = model_inverse_coefficients(h_m, n_d=s.n_d, cycle_s=cycle, joints=still | moving, gram=True)
    if servo is not None:
        # the target is already the servo model's inverse there: Eq. 4 adds only what it leaves
        r_m[:, servo.identified] = 0.0
    return r_m, grams, moving


def model_prior_metric(ctrl: FeedforwardController, r_m: np.ndarray, grams: np.ndarray, psi: np.ndarray | None,
                       mask: np.ndarray, joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Metric and centre of Level 3's model prior (:mod:`flexpath.method.direct`), shaped for ``ctrl.theta``.

    For each of ``joints``: the model inverse's metric ``M_j`` on ``r`` and,
    when scheduled, the expectation over the training path's ``ψ̃_j`` of the
    metric of ``r + s ψ̃`` — ``[[M, m₁ M], [m₁ M, m₂ M]]`` with ``m₁ = mean ψ̃_j``
    (0 when ``ψ̄`` is this path's mean) and ``m₂ = mean ψ̃_j²`` — centred at
    ``r_m`` and ``s = 0`` (the inverse is unscheduled); nothing on the coupling
    or on the other joints.
    """
    n_d = ctrl.n_d
    P = ctrl.theta.shape[0]
    metric = np.zeros((N_JOINTS, P, P))
    centre = ctrl.theta.copy()
    for j in np.flatnonzero(joints):
        metric[j, :n_d, :n_d] = grams[j]
        centre[:, j] = 0.0
        centre[:n_d, j] = r_m[:, j]
        if ctrl.scheduled:
            m1, m2 = float(np.mean(psi[mask, j])), float(np.mean(psi[mask, j] ** 2))
            metric[j, :n_d, n_d:2 * n_d] = metric[j, n_d:2 * n_d, :n_d] = m1 * grams[j]
            metric[j, n_d:2 * n_d, n_d:2 * n_d] = m2 * grams[j]
    return metric, centre


def convergence(prev: float, now: float, rises: int, *, tol: float) -> tuple[str, int]:
    """The driver's verdict on a run's error ``now`` after ``prev`` (rms, any unit).

    ``|prev − now| < tol · prev`` — the error changed by less than ``tol``, up
    or down — is ``"converged"``: at the floor the run-to-run scatter makes the
    error rise by a few µm as often as it falls, and such a rise is no sign of
    divergence.  Not so right after a real rise (``rises > 0`` on entry): an
    error that stays up is no floor.  Otherwise a rise counts (``rises`` + 1, a
    fall resets it to 0) and the second rise in a row is ``"diverged"`` (the
    driver rolls back); else ``"continue"``.

    Returns
    -------
    (verdict, rises)
    """
    after_rise = rises > 0
    rises = rises + 1 if now > prev else 0
    if abs(prev - now) < tol * prev and not after_rise:
        return "converged", rises
    if rises >= 2:
        return "diverged", rises
    return "continue", rises


def _best(history: list[IterationInfo]) -> int:
    """Index of the iteration whose controller had the smallest error."""
    return int(np.argmin([h.error_rms_mm for h in history]))


def train(plant: Plant, path: Path, kinematics, *, settings: TrainSettings | None = None,
          rng: np.random.Generator, robot_name: str | None = None,
          on_iteration: Callable[[IterationInfo], None] | None = None,
          calibration=None) -> TrainResult:
    """Learn a feedforward controller for ``path`` on ``plant``.

    Parameters
    ----------
    plant : Plant
        Executes commands (twin, RSI robot, log replay).
    path : Path
        The training path (desired TCP and joint angles at the plant's cycle).
    kinematics : RobotModel
        Nominal kinematics of the robot type (Jacobians for Eq. 2).
    settings : TrainSettings
        Mode and hyper-parameters.
    rng : numpy.random.Generator
        Source of the excitation.
    on_iteration : callable, optional
        Called with each :class:`IterationInfo` (the CLI prints a line).
    calibration : Calibration, optional
        The measuring device's calibration with its poses (external mode):
        the static compensation is fitted to it (``settings.static``).

    Returns
    -------
    TrainResult
    """
    s = (settings or TrainSettings()).for_cycle(path.cycle_s)
    params = getattr(kinematics, "params", None)
    if s.robot_units and params is not None:
        s = s.for_robot(learning_scales(params))
    timer = _Timer()
    cycle = path.cycle_s
    limits = kinematics.limits
    corr = np.asarray(s.correction_limit_deg, float) * DEG_TO_RAD
    mask = motion_mask(path.x, cycle)
    T_p = motion_frame(path.x, cycle)
    external = s.mode == "external"
    trained_on = {"robot": robot_name or getattr(plant, "name", "robot"), "path": path.name, "mode": s.mode}
    if hasattr(getattr(kinematics, "params", None), "type_id"):
        trained_on["robot_type"] = kinematics.params.type_id
    ctrl = FeedforwardController.standard(cycle_s=cycle, n_d=s.n_d)
    messages: list[str] = []
    if external and s.static and calibration is not None:
        static = static_from_calibration(calibration, kinematics, messages, model=s.static_model)
        if static is not None:
            ctrl = replace(ctrl, static=static, trained_on=dict(trained_on))
    model: JointModel | None = None
    delta_x: np.ndarray | None = None
    compliance: Compliance | None = None
    measured = None  # encoder angles of the run Δx was measured in
    history: list[IterationInfo] = []
    controllers: list[FeedforwardController] = []
    tracker_runs = encoder_runs = 0
    rises = 0
    converged = rolled_back = False
    dx_checks: list[float] = []
    it = 0
    need_measure = external
    latest = None  # (Δx, compliance, q_motor) of the last measured run
    check_record = None

    while True:
        # ---- run the robot with the current controller (+ excitation) ----
        t0 = time.perf_counter()
        try:
            q_ff = ctrl.apply(path.q, limits=limits, correction_limit_rad=corr, kinematics=kinematics)
        except ControllerError as exc:
            if not history:
                raise
            # a controller whose commands leave the limits is never run: roll back
            best = _best(history)
            ctrl = controllers[best]
            rolled_back = True
            messages.append(f"the controller of iteration {it} was refused ({exc}); "
                            f"rolled back to the controller of iteration {best}")
            log.warning(messages[-1])
            break
        one_run = need_measure and model is None and s.single_first_run
        lo = s.measured_excitation_low_hz if one_run else s.excitation_band_hz[0]
        band = (lo, min(s.excitation_band_hz[1], 0.6 * 0.5 / cycle))
        if s.excited_runs and it >= s.excited_runs:
            eps = np.zeros_like(path.q)  # a clean run: its error is not blurred by the excitation
        else:
            eps = excitation(path.n, cycle, rng=rng, rms_rad=s.excitation_rms_deg * DEG_TO_RAD, band_hz=band,
                             correction_limit_rad=s.excitation_limit_deg * DEG_TO_RAD,
                             max_speed_rad_s=0.1 * limits.max_speed)
        q_c = np.clip(q_ff + eps, limits.lower, limits.upper)
        if (external and s.remeasure_after and it == s.remeasure_after
                and tracker_runs < s.max_measured_runs):
            need_measure = True  # Eq. 7 again, with the adapted controller
        if need_measure and model is not None:
            rec_id = None  # re-measuring Δx: the model of the last run carries on
        elif one_run:
            # identification and Δx from one measured run: the excitation sits above the
            # cut-off of the Δx low-pass, so it does not leave its deformation in Δx
            rec_id = plant.run(path, q_c, external=True)
            tracker_runs += 1
            delta_x, compliance = measured_offset(rec_id, kinematics, path, s)
            measured = rec_id.q_motor
            need_measure = False
        else:
            rec_id = plant.run(path, q_c)  # encoder run (with excitation while identifying)
            encoder_runs += 1
        if need_measure:
            # measured run without excitation: the excitation would shake the arm and
            # leave its deformation in Δx, which is reused in every later iteration
            rec = plant.run(path, q_ff, external=True)
            tracker_runs += 1
            dx_new, compliance = measured_offset(rec, kinematics, path, s)
            if delta_x is not None:
                dx_checks.append(normal_rms_mm(T_p, mask, dx_new - delta_x))
                messages.append(f"Δx measured again at iteration {it}: changed by {dx_checks[-1]:.3f} mm rms")
            delta_x = dx_new
            measured = rec.q_motor
            latest = None
            need_measure = False
        else:
            rec = rec_id
        timer.add("simulate", t0)
        if rec_id is not None and model is not None:
            quality = model.quality(q_c, rec_id.q_motor)  # held out: the last model predicts this run
        step = learn_step(path, kinematics, rec, settings=s, q_ff=q_ff,
                          excitation_in_record=eps if rec is rec_id else None, model=model,
                          id_runs=((q_c, rec_id.q_motor),) if rec_id is not None and np.any(eps) else (),
                          delta_x=delta_x, compliance=compliance, trained_on=trained_on,
                          delta_x_q=measured,
                          current=ctrl)
        for key, val in step.seconds.items():
            timer.totals[key] += val
        if model is None:
            quality = step.model.quality(q_c, rec_id.q_motor)  # first run: in-sample
        model = step.model
        new_ctrl = step.controller
        info_rms, info_max, t_opt = step.error_rms_mm, step.error_max_mm, step.seconds["optimise"]
        info = IterationInfo(iteration=it, error_rms_mm=info_rms, error_max_mm=info_max,
                             tracker_runs=tracker_runs, encoder_runs=encoder_runs,
                             model_rms=float(np.mean(quality.free_run_rms)),
                             seconds={"optimise": t_opt})
        history.append(info)
        controllers.append(ctrl)
        if on_iteration:
            on_iteration(info)
        log.info("iteration %d: error rms %.3f mm, max %.3f mm", it, info_rms, info_max)
        # ---- convergence / divergence ----
        if len(history) >= 2:
            prev = history[-2].error_rms_mm
            verdict, rises = convergence(prev, info_rms, rises, tol=s.tol)
            if verdict == "diverged":
                best = _best(history)
                ctrl = controllers[best]
                rolled_back = True
                messages.append(f"error rose twice in a row; rolled back to the controller of iteration {best}")
                log.warning(messages[-1])
                break
            if verdict == "converged":
                converged = True
                best = _best(history)
                ctrl = controllers[best]
                if external and tracker_runs < s.max_measured_runs:
                    # final measured check of Δx with the trained controller
                    q_fin = ctrl.apply(path.q, limits=limits, correction_limit_rad=corr, kinematics=kinematics)
                    t0 = time.perf_counter()
                    chk = plant.run(path, q_fin, external=True)
                    timer.add("simulate", t0)
                    tracker_runs += 1
                    dx_new, comp_new = measured_offset(chk, kinematics, path, s)
                    rms_change = normal_rms_mm(T_p, mask, dx_new - delta_x)
                    dx_checks.append(rms_change)
                    latest = (dx_new, comp_new, chk.q_motor)
                    check_record = chk
                    if rms_change > s.delta_x_tol_mm and tracker_runs < s.max_measured_runs:
                        messages.append(f"Δx changed by {rms_change:.3f} mm rms: continuing with the new Δx")
                        delta_x, compliance = dx_new, comp_new
                        measured = chk.q_motor
                        converged = False
                        check_record = None  # the controller goes on changing
                        rises = 0
                        ctrl = new_ctrl
                        it += 1
                        continue
                break
        if it + 1 >= s.max_iterations:
            best = _best(history)
            ctrl = controllers[best]
            messages.append(f"stopped after {s.max_iterations} iterations")
            break
        ctrl = new_ctrl
        it += 1
    if latest is None and delta_x is not None:
        latest = (delta_x, compliance, measured)
    latest = latest or (None, None, None)
    ctrl = replace(ctrl, trained_on={**ctrl.trained_on, **trained_on, "iterations": len(history)},
                   model_quality={**ctrl.model_quality, "held_out": quality.to_dict(), "n_s": s.n_s})
    return TrainResult(controller=ctrl, model=model, history=tuple(history), tracker_runs=tracker_runs,
                       encoder_runs=encoder_runs, converged=converged, rolled_back=rolled_back,
                       delta_x_checks=tuple(dx_checks), settings=s, seconds=dict(timer.totals),
                       messages=tuple(messages), delta_x=latest[0], compliance=latest[1], delta_x_q=latest[2],
                       check_record=check_record)
