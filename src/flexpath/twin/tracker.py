"""The external TCP measuring device: a laser-tracker-like 3-DOF instrument.

The device of the paper (DOMAIN §2, "Elasticity") measures the TCP position
from its distances to 4 fixed points (trilateration); after calibration to
the robot frame its accuracy is about 0.1 mm.  It runs on its own clock, so
its time stamps differ from the robot's (1 ms of skew at 1 m/s is 1 mm).

This module simulates such a device (:func:`simulate_tracker`) and solves
the trilateration (:func:`trilaterate`).  Calibration to the robot frame and
clock lives in :mod:`flexpath.method.calibration`,
:mod:`flexpath.method.registration` and :mod:`flexpath.method.clock`.

Frames and clocks
-----------------
* Tracker frame: the device reports positions in its own frame, in which
  it knows its station positions ``s_i``.  Its unknown pose in the robot
  base frame is ``(R, p)``::

      x_robot = R · x_tracker + p

* Device clock: a device sample taken at true (robot-clock) instant ``t``
  carries the stamp::

      t_dev = offset + (1 + drift) · t

Symbols: ``s_i`` station ``i`` (tracker frame), ``d_i`` measured distance to
it, ``x`` TCP in the tracker frame, ``σ_d`` distance noise std.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation

from flexpath.records import TrackerData

_log = logging.getLogger(__name__)

# Default cell layout, robot base frame, m.  Two stations on the floor in
# front of the robot left and right, one low behind-left, one on the ceiling.
# For TCPs in the typical KR6 region x ∈ [0.5, 1.4], |y| ≤ 0.7,
# z ∈ [0.2, 1.4] m this gives a geometric dilution sqrt(trace((AᵀA)⁻¹))
# of ≈ 1.73 rms (1.95 max), A the (4, 3) matrix of unit line-of-sight vectors.
_DEFAULT_STATIONS_ROBOT = np.array(
    [
        [2.5, -1.8, 0.0],
        [2.5, 1.8, 0.2],
        [-0.2, -1.2, 0.1],
        [0.8, 0.6, 3.0],
    ]
)
# Default (unknown) pose of the tracker frame in the robot base frame:
# yaw 120°, pitch 4°, roll −3° (intrinsic Z-Y-X) and a translation to a
# tripod position 2 m in front of and 1 m to the right of the robot.
_DEFAULT_R = Rotation.from_euler("ZYX", [120.0, 4.0, -3.0], degrees=True).as_matrix()
_DEFAULT_P = np.array([2.0, -1.0, 0.1])

#: Default std of each measured distance, m.  With the default stations
#: (dilution ≈ 1.73 rms) this gives a 3-D position accuracy of ≈ 0.1 mm rms.
DEFAULT_DISTANCE_NOISE_M: float = 60e-6


def _default_stations() -> np.ndarray:
    # s_tracker = Rᵀ (s_robot − p)
    return (_DEFAULT_STATIONS_ROBOT - _DEFAULT_P) @ _DEFAULT_R


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)  # copy
    a.setflags(write=False)
    return a


def _check_rotation(R: np.ndarray, name: str) -> None:
    if R.shape != (3, 3):
        raise ValueError(f"{name} must be a (3, 3) rotation matrix, got shape {R.shape}")
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0.0:
        raise ValueError(
            f"{name} is not a proper rotation (RᵀR ≠ I or det < 0); "
            "pass an orthonormal matrix with determinant +1"
        )


@dataclass(frozen=True, eq=False)
class TrackerParams:
    """Parameters of the simulated external TCP measuring device.

    Defaults describe a cell around a KR6-sized robot (workspace ≈ 1.5 m):
    stations a few metres apart, not coplanar with the TCP region, and an
    arbitrary (non-trivial) tracker pose and clock.

    Attributes
    ----------
    stations_m : (S, 3) ndarray, S >= 4
        Station positions in the tracker's own frame, m.  Must not be
        coplanar.  Default: four stations that sit, in the robot base frame,
        at (2.5, −1.8, 0), (2.5, 1.8, 0.2), (−0.2, −1.2, 0.1), (0.8, 0.6, 3) m.
    distance_noise_m : float
        Std of the white Gaussian noise on each measured distance, m.
        Default 60 µm, i.e. ≈ 0.1 mm rms 3-D position error with the default
        stations (see :meth:`predicted_accuracy`).
    sample_rate_hz : float
        Sample rate on the device's own clock, Hz.  Any positive rate works.
    clock_offset_s : float
        Device clock reading at robot time 0, s (``t_dev = offset + (1 + drift)·t``).
    clock_drift : float
        Relative rate error of the device clock against the robot clock,
        dimensionless (20e-6 = 20 ppm).
    R : (3, 3) ndarray
        Rotation of the tracker frame in the robot base frame
        (``x_robot = R · x_tracker + p``); unknown to the user, found by
        calibration.
    p : (3,) ndarray
        Origin of the tracker frame in the robot base frame, m.
    dropout_prob : float
        Probability that a dropout (lost line of sight) starts at any given
        sample, dimensionless, in [0, 1).
    dropout_mean_s : float
        Mean length of a dropout (exponentially distributed), s.
    """

    stations_m: np.ndarray = field(default_factory=_default_stations)
    distance_noise_m: float = DEFAULT_DISTANCE_NOISE_M
    sample_rate_hz: float = 250.0
    clock_offset_s: float = 0.043
    clock_drift: float = 20e-6
    R: np.ndarray = field(default_factory=lambda: _DEFAULT_R.copy())
    p: np.ndarray = field(default_factory=lambda: _DEFAULT_P.copy())
    dropout_prob: float = 5e-4
    dropout_mean_s: float = 0.05

    def __post_init__(self) -> None:
        stations = _readonly(self.stations_m)
        R = _readonly(self.R)
        p = _readonly(self.p)
        object.__setattr__(self, "stations_m", stations)
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "p", p)
        _check_stations(stations)
        _check_rotation(R, "TrackerParams.R")
        if p.shape != (3,):
            raise ValueError(f"TrackerParams.p must have shape (3,), got {p.shape}")
        if not self.distance_noise_m >= 0.0:
            raise ValueError("TrackerParams.distance_noise_m must be >= 0 m")
        if not self.sample_rate_hz > 0.0:
            raise ValueError("TrackerParams.sample_rate_hz must be > 0 Hz")
        if not 0.0 <= self.dropout_prob < 1.0:
            raise ValueError("TrackerParams.dropout_prob must be in [0, 1)")
        if not self.dropout_mean_s > 0.0:
            raise ValueError("TrackerParams.dropout_mean_s must be > 0 s")
        if not abs(self.clock_drift) < 1e-2:
            raise ValueError(
                "TrackerParams.clock_drift is a relative rate error (20e-6 = 20 ppm); "
                f"|{self.clock_drift}| >= 1e-2 is not a clock drift"
            )

    @property
    def stations_robot_m(self) -> np.ndarray:
        """(S, 3) station positions in the robot base frame, m."""
        # s_robot = R s_tracker + p
        return self.stations_m @ self.R.T + self.p

    def to_tracker_frame(self, x_robot: np.ndarray) -> np.ndarray:
        """Map ``(..., 3)`` robot-base positions (m) to the tracker frame (m)."""
        # x_tracker = Rᵀ (x_robot − p)
        return (np.asarray(x_robot, float) - self.p) @ self.R

    def device_time(self, t_robot: np.ndarray) -> np.ndarray:
        """Device-clock stamps (s) of the robot-clock instants ``t_robot`` (s)."""
        # t_dev = offset + (1 + drift) t
        return self.clock_offset_s + (1.0 + self.clock_drift) * np.asarray(t_robot, float)

    def robot_time(self, t_dev: np.ndarray) -> np.ndarray:
        """Robot-clock instants (s) of the device stamps ``t_dev`` (s)."""
        # t = (t_dev − offset) / (1 + drift)
        return (np.asarray(t_dev, float) - self.clock_offset_s) / (1.0 + self.clock_drift)

    def predicted_accuracy(self, x_robot: np.ndarray) -> np.ndarray:
        """Predicted 3-D rms position error of one sample at each TCP, m.

        Parameters
        ----------
        x_robot : (N, 3) ndarray
            TCP positions, robot base frame, m.

        Returns
        -------
        (N,) ndarray
            ``σ_d · sqrt(trace((AᵀA)⁻¹))``, m.

        Notes
        -----
        Linearised least squares: ``A`` stacks the unit vectors from the
        stations to the TCP (the Jacobian of the distances), so the position
        covariance is ``σ_d² (AᵀA)⁻¹``.
        """
        x = self.to_tracker_frame(np.atleast_2d(x_robot))
        u = x[:, None, :] - self.stations_m[None, :, :]
        u /= np.linalg.norm(u, axis=2, keepdims=True)
        # AᵀA, (N, 3, 3)
        AtA = np.einsum("nsi,nsj->nij", u, u)
        dop = np.sqrt(np.trace(np.linalg.inv(AtA), axis1=1, axis2=2))
        return self.distance_noise_m * dop

    def with_random_setup(
        self,
        rng: np.random.Generator,
        *,
        max_translation_m: float = 3.0,
        max_offset_s: float = 0.3,
        max_drift: float = 50e-6,
    ) -> "TrackerParams":
        """The same device and cell set up with a random unknown pose and clock.

        The stations stay where they are in the cell (their robot-frame
        positions are unchanged); only the tracker's coordinate frame (a
        uniformly random rotation, a translation uniform in
        ``±max_translation_m`` per axis) and its clock (offset uniform in
        ``±max_offset_s``, drift uniform in ``±max_drift``) are redrawn.

        Parameters
        ----------
        rng : numpy.random.Generator
            Source of randomness.
        max_translation_m : float
            Half-width of the translation box, m.
        max_offset_s : float
            Half-width of the clock-offset interval, s.
        max_drift : float
            Half-width of the drift interval, dimensionless.

        Returns
        -------
        TrackerParams
        """
        R = Rotation.random(random_state=rng).as_matrix()
        p = rng.uniform(-max_translation_m, max_translation_m, 3)
        s_robot = self.stations_robot_m
        return dataclasses.replace(
            self,
            # s_tracker = Rᵀ (s_robot − p)
            stations_m=(s_robot - p) @ R,
            R=R,
            p=p,
            clock_offset_s=float(rng.uniform(-max_offset_s, max_offset_s)),
            clock_drift=float(rng.uniform(-max_drift, max_drift)),
        )

    def to_dict(self) -> dict:
        """JSON/TOML-serialisable dict of all fields (lists for arrays)."""
        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = v.tolist() if isinstance(v, np.ndarray) else v
        return out


def _check_stations(stations: np.ndarray) -> None:
    if stations.ndim != 2 or stations.shape[1] != 3 or stations.shape[0] < 4:
        raise ValueError(
            f"stations must be an (S, 3) array with S >= 4, got shape {stations.shape}"
        )
    sv = np.linalg.svd(stations - stations.mean(axis=0), compute_uv=False)
    if sv[2] < 1e-3 * sv[0]:
        raise ValueError(
            "stations are (nearly) coplanar: trilateration has a mirror ambiguity; "
            "move at least one station out of the plane of the others"
        )


def trilaterate(d: np.ndarray, stations: np.ndarray, *, iterations: int = 3) -> np.ndarray:
    """Positions from distances to fixed stations (vectorised).

    Parameters
    ----------
    d : (M, S) ndarray
        Measured distances of ``M`` samples to the ``S >= 4`` stations, m.
        Rows containing NaN give NaN positions.
    stations : (S, 3) ndarray
        Station positions, m, not coplanar.
    iterations : int
        Gauss–Newton refinements after the closed-form start.

    Returns
    -------
    (M, 3) ndarray
        Positions in the stations' frame, m.  Exact for noise-free distances.

    Notes
    -----
    Closed form: subtracting the sphere equation of station 0 from the others
    removes ``|x|²``::

        2 (s_i − s_0)ᵀ x = |s_i|² − |s_0|² − d_i² + d_0²,   i = 1 … S−1

    a linear system with one (S−1)×3 matrix for all samples, solved with its
    pseudo-inverse.  It weights the noise unevenly, so it is refined by
    Gauss–Newton on the least-squares distance residuals::

        r_i = |x − s_i| − d_i,   J_i = (x − s_i)ᵀ / |x − s_i|
        x ← x − (JᵀJ)⁻¹ Jᵀ r

    Cost O(M·S) per iteration.
    """
    s = np.asarray(stations, float)
    _check_stations(s)
    d = np.asarray(d, float)
    if d.ndim != 2 or d.shape[1] != s.shape[0]:
        raise ValueError(
            f"distances must have shape (M, {s.shape[0]}) for {s.shape[0]} stations, "
            f"got {d.shape}"
        )
    x = np.full((d.shape[0], 3), np.nan)
    ok = np.all(np.isfinite(d), axis=1)
    if not ok.any():
        return x
    dk = d[ok]
    # 2 (s_i − s_0)ᵀ x = |s_i|² − |s_0|² − d_i² + d_0²
    A = 2.0 * (s[1:] - s[0])
    s2 = np.sum(s**2, axis=1)
    b = (s2[1:] - s2[0])[None, :] - dk[:, 1:] ** 2 + dk[:, :1] ** 2
    xk = b @ np.linalg.pinv(A).T
    for _ in range(iterations):
        diff = xk[:, None, :] - s[None, :, :]  # (M, S, 3)
        rho = np.linalg.norm(diff, axis=2)  # (M, S)
        # r_i = |x − s_i| − d_i
        r = rho - dk
        # J_i = (x − s_i)ᵀ / |x − s_i|
        J = diff / rho[:, :, None]
        JtJ = np.einsum("msi,msj->mij", J, J)
        Jtr = np.einsum("msi,ms->mi", J, r)
        # x ← x − (JᵀJ)⁻¹ Jᵀ r
        xk = xk - np.linalg.solve(JtJ, Jtr[:, :, None])[:, :, 0]
    x[ok] = xk
    return x


def _dropout_mask(m: int, params: TrackerParams, rng: np.random.Generator) -> np.ndarray:
    """(m,) bool, True where the sample is lost."""
    lost = np.zeros(m, dtype=bool)
    if params.dropout_prob <= 0.0 or m == 0:
        return lost
    starts = np.flatnonzero(rng.random(m) < params.dropout_prob)
    lengths = rng.exponential(params.dropout_mean_s, starts.size) * params.sample_rate_hz
    n_lost = np.maximum(1, np.ceil(lengths)).astype(int)
    for k, n in zip(starts, n_lost):
        lost[k : k + n] = True
    return lost


def simulate_tracker(
    t_robot: np.ndarray,
    x_true: np.ndarray,
    params: TrackerParams,
    *,
    rng: np.random.Generator,
) -> TrackerData:
    """Simulate the device measuring a TCP trajectory.

    Parameters
    ----------
    t_robot : (N,) ndarray
        Robot-clock time stamps of ``x_true``, s, increasing.
    x_true : (N, 3) ndarray
        True (arm-side) TCP in the robot base frame, m.  Smooth: it is
        interpolated with a cubic spline in time.
    params : TrackerParams
        The device and its (unknown) setup.
    rng : numpy.random.Generator
        Source of the distance noise and the dropouts.

    Returns
    -------
    TrackerData
        Stamps on the device clock (s), positions in the tracker frame (m),
        NaN and ``valid=False`` during dropouts.

    Notes
    -----
    The device samples at ``sample_rate_hz`` on its own clock, at the stamps
    ``t_dev = k / rate`` (integer ``k``) that fall within the run.  Each
    sample is taken at the true instant ``t = (t_dev − offset)/(1 + drift)``::

        x = Rᵀ (x_true(t) − p)
        d_i = |x − s_i| + σ_d ε_i,   ε_i ~ N(0, 1)
        x̂ = trilaterate(d)
    """
    t_robot = np.asarray(t_robot, float)
    x_true = np.asarray(x_true, float)
    if t_robot.ndim != 1 or x_true.shape != (t_robot.size, 3):
        raise ValueError(
            f"need t_robot (N,) and x_true (N, 3); got {t_robot.shape} and {x_true.shape}"
        )
    if t_robot.size < 2 or np.any(np.diff(t_robot) <= 0.0):
        raise ValueError("t_robot must hold at least 2 strictly increasing time stamps")
    rate = params.sample_rate_hz
    t_dev_span = params.device_time(t_robot[[0, -1]])
    k = np.arange(np.ceil(t_dev_span[0] * rate), np.floor(t_dev_span[1] * rate) + 1)
    t_dev = k / rate
    # guard against rounding at the ends of the span
    t_true = np.clip(params.robot_time(t_dev), t_robot[0], t_robot[-1])
    x_robot = CubicSpline(t_robot, x_true, axis=0)(t_true)
    x = params.to_tracker_frame(x_robot)
    # d_i = |x − s_i| + σ_d ε_i
    d = np.linalg.norm(x[:, None, :] - params.stations_m[None, :, :], axis=2)
    d = d + params.distance_noise_m * rng.standard_normal(d.shape)
    lost = _dropout_mask(t_dev.size, params, rng)
    d[lost] = np.nan
    xyz = trilaterate(d, params.stations_m)
    _log.debug(
        "simulated %d tracker samples at %g Hz, %d lost", t_dev.size, rate, int(lost.sum())
    )
    return TrackerData(t=t_dev, xyz=xyz, valid=~lost)
