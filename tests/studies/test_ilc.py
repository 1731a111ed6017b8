"""Tests of the P-type ILC baseline on a small synthetic plant (no twin: fast).

The synthetic plant: per joint a FIR lag from command to motor angle (unit DC
gain, one cycle of relative degree as in the twin), an elastic deflection of
the arm proportional to the motor acceleration (invisible to the encoders),
and a linear "kinematics" ``x = C q``, so ``J = C`` everywhere.
"""

from __future__ import annotations

import numpy as np
import pytest

from flexpath.conventions import CYCLE_S, DEG_TO_RAD
from flexpath.studies.ilc import IlcSettings, ilc_update, joint_error, p_type_ilc
from flexpath.paths.path import Path
from flexpath.records import Record
from flexpath.robot.limits import JointLimits

N = 400
#: Command → motor impulse response: nothing at lag 0, lag of ≈2 cycles, sums to 1.
H = np.array([0.0, 0.25, 0.35, 0.25, 0.15])
#: Arm deflection q_a = q − c q̈ (s²): ≈0.5 mm at the TCP on the test path.
C_DEFL = np.array([1.2e-4, 1.2e-4, 1e-4, 3e-5, 3e-5, 1.5e-5])
WIDE = JointLimits(lower=np.full(6, -3.0), upper=np.full(6, 3.0), max_speed=np.full(6, 10.0))


class LinearKinematics:
    """``x = C q`` with a fixed (3 × 6) C; Jacobian rows [C; 0]."""

    def __init__(self, C: np.ndarray):
        self.C = C
        self.limits = WIDE

    def fk_many(self, Q: np.ndarray) -> np.ndarray:
        return Q @ self.C.T

    def jacobians(self, Q: np.ndarray) -> np.ndarray:
        J = np.zeros((Q.shape[0], 6, 6))
        J[:, :3, :] = self.C
        return J


class FirPlant:
    """Per-joint FIR lag + acceleration-driven deflection; seeded encoder noise."""

    cycle_s = CYCLE_S

    def __init__(self, kin: LinearKinematics, *, rng: np.random.Generator, noise_rad: float = 0.0,
                 tracker_nan_every: int = 0):
        self.kin, self.rng, self.noise, self.nan_every = kin, rng, noise_rad, tracker_nan_every
        self.runs = {"encoder": 0, "external": 0}

    def run(self, path: Path, q_command: np.ndarray, *, external: bool = False) -> Record:
        n = q_command.shape[0]
        # q(k) = Σ_i h_i q_c(k − i), q_c(k < 0) = q_c(0)
        padded = np.vstack([np.repeat(q_command[:1], len(H), axis=0), q_command])
        q = sum(H[i] * padded[len(H) - i: len(H) - i + n] for i in range(len(H)))
        q_motor = q + self.noise * self.rng.standard_normal(q.shape)
        acc = np.gradient(np.gradient(q, CYCLE_S, axis=0), CYCLE_S, axis=0)
        q_arm = q - C_DEFL * acc
        x_arm = self.kin.fk_many(q_arm)
        x_ext = None
        if external:
            x_ext = x_arm.copy()
            if self.nan_every:
                x_ext[:: self.nan_every] = np.nan
        self.runs["external" if external else "encoder"] += 1
        return Record(t=np.arange(n) * CYCLE_S, q_desired=path.q, q_command=q_command, q_motor=q_motor,
                      x_desired=path.x, x_motor=self.kin.fk_many(q_motor), q_arm=q_arm, x_arm=x_arm,
                      x_external=x_ext, meta={"cycle_s": CYCLE_S})


def make_case(seed: int = 0, **plant_kw):
    rng = np.random.default_rng(seed)
    C = rng.normal(0.0, 0.5, (3, 6))
    kin = LinearKinematics(C)
    t = np.arange(N) * CYCLE_S
    # smooth motion from rest to rest: a few sinusoids under a raised-cosine window
    window = (0.5 * (1 - np.cos(2 * np.pi * t / t[-1]))) ** 2  # starts and ends with q̈ = 0
    f = rng.uniform(0.8, 2.0, 6)
    q = 0.2 * window[:, None] * np.sin(2 * np.pi * f * t[:, None] + rng.uniform(0, 2 * np.pi, 6))
    path = Path(name="synthetic", cycle_s=CYCLE_S, x=kin.fk_many(q), R=np.tile(np.eye(3), (N, 1, 1)), q=q)
    return FirPlant(kin, rng=rng, **plant_kw), path, kin


def test_error_falls_every_run_for_a_stable_gain():
    plant, path, kin = make_case(0)
    res = p_type_ilc(plant, path, kin, gain=0.3, lead=2, runs=8)
    h = res.history
    assert np.all(np.diff(h) < 0), h
    assert h[-1] < 0.05 * h[0], h
    assert res.tracker_runs == 8 and res.encoder_runs == 0 and plant.runs["external"] == 8
    np.testing.assert_array_equal(res.commands[0], path.q)  # first run: standard controller
    assert len(res.runs) == len(res.commands) == 8
    # the measured (tracker) error is the true one here: a perfect device
    np.testing.assert_allclose([r.measured_rms_mm for r in res.runs], h, rtol=1e-9)


def test_q_filtered_ilc_converges_fast_and_stays():
    plant, path, kin = make_case(1)
    res = p_type_ilc(plant, path, kin, gain=0.6, lead=2, q_filter_hz=8.0, runs=10)
    h = res.history
    assert np.all(np.diff(h[:3]) < 0), h
    assert np.max(h[3:]) < 0.06 * h[0], h


@pytest.mark.parametrize("gain", [-0.5, 3.0])
def test_silly_gain_diverges_or_stalls(gain):
    plant, path, kin = make_case(2)
    res = p_type_ilc(plant, path, kin, gain=gain, lead=1, runs=6)
    h = res.history
    assert h[-1] > 0.9 * h[0], h  # no learning at all (a working ILC ends well below)


def test_external_sees_the_deflection_encoder_does_not():
    _, path, kin = make_case(0)
    ext = p_type_ilc(make_case(0)[0], path, kin, gain=0.6, lead=2, runs=10, q_filter_hz=8.0)
    enc = p_type_ilc(make_case(0)[0], path, kin, gain=0.6, lead=2, runs=10, q_filter_hz=8.0,
                     measurement="encoder")
    assert enc.encoder_runs == 10 and enc.tracker_runs == 0
    # encoder ILC makes the motor follow (desired − motor small) but the arm keeps its deflection
    assert enc.runs[-1].desired_motor_rms_mm < 0.02 * enc.runs[0].desired_motor_rms_mm
    assert ext.history[-1] < 0.2 * enc.history[-1]
    # the external ILC leaves the motor off the path by the deflection it compensates
    assert ext.runs[-1].desired_motor_rms_mm > 5 * enc.runs[-1].desired_motor_rms_mm


def test_joint_error_matches_the_measured_cartesian_error():
    plant, path, kin = make_case(4)
    q_c = path.q + 0.01 * np.sin(np.arange(N) * 0.05)[:, None]
    rec = plant.run(path, q_c, external=True)
    e_hat = joint_error(rec, kin, measurement="external")
    from flexpath.evaluate.metrics import motion_frame

    T_p = motion_frame(path.x, CYCLE_S)
    t_dir = np.cross(T_p[:, 0], T_p[:, 1])
    Je = e_hat @ kin.C.T
    # normal to the motion: the tracker's error; along the motion: the encoders'
    np.testing.assert_allclose(np.einsum("kpi,ki->kp", T_p, Je),
                               np.einsum("kpi,ki->kp", T_p, path.x - rec.x_external), atol=1e-8)
    np.testing.assert_allclose(np.einsum("ki,ki->k", t_dir, Je),
                               np.einsum("ki,ki->k", t_dir, path.x - rec.x_motor), atol=1e-8)
    # in the directions the tracker does not see: the encoder error
    Jp = np.linalg.pinv(kin.C)
    null = np.eye(6) - Jp @ kin.C
    np.testing.assert_allclose(e_hat @ null.T, (path.q - rec.q_motor) @ null.T, atol=1e-8)
    np.testing.assert_array_equal(joint_error(rec, kin, measurement="encoder"), path.q - rec.q_motor)


def test_missing_tracker_samples_are_bridged():
    plant, path, kin = make_case(5, tracker_nan_every=7)
    res = p_type_ilc(plant, path, kin, gain=0.6, lead=2, runs=5, q_filter_hz=8.0)
    assert np.all(np.isfinite(res.q_command))
    assert res.history[-1] < 0.3 * res.history[0]


def test_update_shift_filter_and_limit():
    t = np.arange(N) * CYCLE_S
    zero = np.zeros((N, 6))
    # lead λ: an error at sample 100 corrects the command at sample 100 − λ
    e = np.zeros((N, 6))
    e[100] = 1e-3
    out = ilc_update(zero, e, settings=IlcSettings(gain=0.5, lead=3), cycle_s=CYCLE_S)
    assert np.argmax(out[:, 0]) == 97 and out[97, 0] == pytest.approx(0.5e-3)
    # Q filter is zero phase: a slow sine passes without lag, a fast one is removed
    slow = 1e-3 * np.sin(2 * np.pi * 0.5 * t)
    fast = 1e-3 * np.sin(2 * np.pi * 30.0 * t)
    e = np.repeat((slow + fast)[:, None], 6, axis=1)
    out = ilc_update(zero, e, settings=IlcSettings(gain=1.0, lead=0, q_filter_hz=5.0), cycle_s=CYCLE_S)
    inner = slice(50, N - 50)
    assert np.max(np.abs(out[inner, 0] - slow[inner])) < 3e-5
    # the correction limit bounds |Δq|
    big = np.full((N, 6), 1.0)
    out = ilc_update(zero, big, settings=IlcSettings(gain=1.0, correction_limit_deg=2.0), cycle_s=CYCLE_S)
    assert np.max(np.abs(out)) == pytest.approx(2.0 * DEG_TO_RAD)


def test_settings_are_checked():
    with pytest.raises(ValueError, match="measurement"):
        IlcSettings(measurement="camera")
    with pytest.raises(ValueError, match="gain"):
        IlcSettings(gain=(0.5, 0.5))
    with pytest.raises(ValueError, match="lead"):
        IlcSettings(lead=-1)
    with pytest.raises(ValueError, match="Nyquist"):
        ilc_update(np.zeros((20, 6)), np.zeros((20, 6)), settings=IlcSettings(q_filter_hz=50.0), cycle_s=CYCLE_S)
    plant, path, kin = make_case(6)
    with pytest.raises(ValueError, match="runs"):
        p_type_ilc(plant, path, kin, runs=0)

