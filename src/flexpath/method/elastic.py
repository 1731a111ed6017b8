"""A coarse model of the gear elasticity, identified from one measured run.

The paper records the deformation ``Δx = x_a − f(q)`` (Eq. 7) once and adds it
as a constant offset in later iterations, assuming that the accelerations —
and with them the deformation — change little during adaptation.  The
commands do change, though, and so do the accelerations; flexpath also
identifies from the *same* measured run how the deformation depends on them,
so that Level 2 can predict how its corrections move the arm, not only the
motor.

Model (quasi-static, per joint, decoupled — like the joint models of Eq. 1)::

    q_a(k) ≈ q(k) − c ∘ q̈(k),    q̈(k) = (q̄(k) − 2 q̄(k−1) + q̄(k−2)) / T²
    Δx(k)  ≈ −J(k) (c ∘ q̈(k)) + b₀ + b₁ t_k                            (fit, c ≥ 0)

``c_j`` (s²) is the compliance of joint ``j`` times its effective inertia —
``M_jj / K_j`` for a single joint; ``c_j = 1/ω_j²`` with ``ω_j`` the joint's
locked-motor mode, so ``c`` is bounded by a lowest plausible mode (2 Hz).
``b₀ + b₁ t`` takes the slowly varying static part (gravity sag along the
path, calibration offsets).  ``q̄`` is the encoder signal low-passed like
``Δx`` (:func:`smooth_offset`, zero phase): ``Δx`` is reused after that
filter, and the excitation's fast accelerations, which it removes from
``Δx``, must not enter the regressors either (they would bias ``c`` towards 0).

The same model predicts how the deformation of a later (encoder-only) run
differs from the measured one (:meth:`Compliance.offset_for`)::

    Δx_i(k) ≈ Δx(k) − J(q_i(k)) (c ∘ q̈_i(k)) + J(q(k)) (c ∘ q̈(k))

For Level 2 the arm-side response to command changes is then again a per-joint
FIR (``n_s + 2`` taps)::

    δq_a(k) = Σ_i h_a,i δq_c(k−i),
    h_a,i = h_i − (c / T²) (h_i − 2 h_{i−1} + h_{i−2})       (h_0 = h_{−1} = 0)

Resonant arm (beyond the paper; path mode's when it continues training)
----------------------------------------------------------------------
The quasi-static model has no resonance: above a few Hz, where the main
axes ring on their gears (11–22 Hz on the KR6 twin), it neither predicts the
arm's motion nor how a command change moves it (``python -m benchmarks
vibration``).  One mass per joint on its gear, driven by the motor angle::

    M̄_j q̈_a + D_j (q̇_a − θ̇) + K_j (q_a − θ) = 0
    G_j(s) = (D_j s + K_j) / (M̄_j s² + D_j s + K_j)                   (G_j(0) = 1)

with ``K_j``, ``D_j`` the robot file's gear stiffness and damping and
``M̄_j`` the nominal robot type's joint inertia ``M_jj(q)`` (Pinocchio)
averaged over the path.  ``G_j`` is discretised at the cycle (bilinear), its
impulse response ``g_j`` convolved with the motor taps::

    h_a,j = g_j ∗ h_j,     truncated to n_s + round(ring_s / T) taps

(:func:`resonant_arm_taps`).  It is linear and time-invariant per joint — the
form Level 2's banded solve takes — so the mode's frequency is the path's
mean.  As a *predictor* it is not better: of the arm's answer above 6 Hz to a
broad-band (2–15 Hz) command change on ``reference`` (0.300 mm rms) it
leaves 0.373 mm, the quasi-static model 0.245 (the modes move with the
arm's reach; ``python -m benchmarks vibration`` has the per-path and the
coupled models).  What it gives Level 2 is that corrections near the modes
move the arm far more than the commands' own size suggests, so path mode's
commands end lower with it.
Training's controller of Eq. 4 is worse with it (:class:`~flexpath.training.settings.TrainSettings`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import lsq_linear
from scipy.signal import butter, cont2discrete, dimpulse, dlti, filtfilt

from flexpath.conventions import N_JOINTS


@dataclass(frozen=True)
class Compliance:
    """Identified joint compliances and how well they explain Δx.

    Attributes
    ----------
    c : (6,) ndarray
        ``c_j`` of ``q_a = q − c ∘ q̈``, s².
    residual_rms_m : float
        rms of the 3-D misfit of Δx, m.
    explained : float
        Share of the variance of Δx (after the static part) the model explains.
    cutoff_hz : float or None
        The encoder angles are low-passed at this frequency before the
        accelerations are formed (the cut-off of Δx); None = raw.
    """

    c: np.ndarray
    residual_rms_m: float
    explained: float
    cutoff_hz: float | None = None

    def to_dict(self) -> dict:
        return {"c_s2": self.c.tolist(), "residual_rms_m": self.residual_rms_m, "explained": self.explained,
                "cutoff_hz": self.cutoff_hz}

    def deformation(self, q_motor: np.ndarray, J_pos: np.ndarray, cycle_s: float) -> np.ndarray:
        """Dynamic part of the deformation the model predicts, ``−J (c ∘ q̈)``.

        Parameters
        ----------
        q_motor : (N, 6) ndarray
            Encoder angles of a run, rad.
        J_pos : (N, 3, 6) ndarray
            Position rows of the TCP Jacobian at ``q_motor``, m/rad.
        cycle_s : float
            Cycle, s.

        Returns
        -------
        (N, 3) ndarray
            m.
        """
        q = q_motor if self.cutoff_hz is None else smooth_offset(q_motor, cycle_s, cutoff_hz=self.cutoff_hz)
        return -np.einsum("kij,kj->ki", J_pos, backward_acceleration(q, cycle_s) * self.c)

    def offset_for(self, delta_x: np.ndarray, measured: tuple[np.ndarray, np.ndarray],
                   run: tuple[np.ndarray, np.ndarray], cycle_s: float) -> np.ndarray:
        """``Δx`` carried from the measured run to another run (module docstring).

        Parameters
        ----------
        delta_x : (N, 3) ndarray
            The (smoothed) offset of the measured run, m.
        measured, run : (q_motor (N, 6), J_pos (N, 3, 6))
            Encoder angles and TCP Jacobians of the measured run and of the run
            the offset is wanted for.
        cycle_s : float
            Cycle, s.

        Returns
        -------
        (N, 3) ndarray
            ``Δx`` for ``run``, m (NaN where ``delta_x`` is NaN).
        """
        return delta_x + self.deformation(*run, cycle_s) - self.deformation(*measured, cycle_s)


def backward_acceleration(q: np.ndarray, cycle_s: float) -> np.ndarray:
    """``q̈(k) = (q(k) − 2q(k−1) + q(k−2)) / T²`` (0 for the first two samples)."""
    acc = np.zeros_like(q)
    acc[2:] = (q[2:] - 2 * q[1:-1] + q[:-2]) / cycle_s**2
    return acc


#: Lowest plausible locked-motor mode of a joint, Hz: bounds ``c ≤ 1/(2π f)²``.
LOWEST_MODE_HZ: float = 2.0


def fit_compliance(q_motor: np.ndarray, delta_x: np.ndarray, J_pos: np.ndarray, cycle_s: float,
                   *, mask: np.ndarray | None = None, c_max: float | None = None,
                   cutoff_hz: float | None = None) -> Compliance:
    """Fit ``c`` (≥ 0) of the quasi-static deflection model to a measured ``Δx``.

    Parameters
    ----------
    q_motor : (N, 6) ndarray
        Encoder angles of the measured run, rad.
    delta_x : (N, 3) ndarray
        ``x_a − f(q)`` of the same run, m; NaN where the device had no sample.
    J_pos : (N, 3, 6) ndarray
        Position rows of the TCP Jacobian at ``q_motor``, m/rad.
    cycle_s : float
        Cycle, s.
    mask : (N,) ndarray of bool, optional
        Samples to use (default: all finite ones).
    c_max : float, optional
        Upper bound on each ``c_j``, s² (default ``1/(2π·2 Hz)²``).
    cutoff_hz : float, optional
        Low-pass ``q_motor`` (zero phase) at this frequency before the
        accelerations are formed — the cut-off ``delta_x`` was smoothed with.

    Returns
    -------
    Compliance
    """
    if c_max is None:
        c_max = 1.0 / (2 * np.pi * LOWEST_MODE_HZ) ** 2
    n = q_motor.shape[0]
    q_fit = q_motor if cutoff_hz is None else smooth_offset(q_motor, cycle_s, cutoff_hz=cutoff_hz)
    acc = backward_acceleration(q_fit, cycle_s)
    ok = np.all(np.isfinite(delta_x), axis=1)
    if mask is not None:
        ok &= mask
    if ok.sum() < 20:
        raise ValueError("fit_compliance: fewer than 20 usable samples of Δx")
    t = np.arange(n) * cycle_s
    t = t - t[ok].mean()
    # regressors: [−J ∘ q̈ (6) | I₃ (3) | I₃ t (3)]
    X = np.concatenate([-(J_pos * acc[:, None, :]), np.broadcast_to(np.eye(3), (n, 3, 3)),
                        np.eye(3)[None] * t[:, None, None]], axis=2)
    Xo = X[ok].reshape(-1, N_JOINTS + 6)
    yo = delta_x[ok].reshape(-1)
    # columns scaled to unit norm; bounds on c scaled alike (c ≥ 0, c ≤ c_max)
    scale = np.maximum(np.linalg.norm(Xo, axis=0), 1e-300)
    lb = np.r_[np.zeros(N_JOINTS), np.full(6, -np.inf)]
    ub = np.r_[c_max * scale[:N_JOINTS], np.full(6, np.inf)]
    sol = lsq_linear(Xo / scale, yo, bounds=(lb, ub), method="bvls")
    theta = sol.x / scale
    res = yo - Xo @ theta
    static = yo - Xo[:, N_JOINTS:] @ np.linalg.lstsq(Xo[:, N_JOINTS:], yo, rcond=None)[0]
    explained = 1.0 - float(np.sum(res**2) / max(np.sum(static**2), 1e-300))
    return Compliance(c=theta[:N_JOINTS], residual_rms_m=float(np.sqrt(np.mean(res.reshape(-1, 3) ** 2) * 3)),
                      explained=explained, cutoff_hz=cutoff_hz)


def arm_taps(h: np.ndarray, c: np.ndarray, cycle_s: float) -> np.ndarray:
    """Arm-side FIR taps ``h_a`` (n_s + 2, 6) from motor taps ``h`` (n_s, 6) and ``c`` (6,)."""
    n_s = h.shape[0]
    hp = np.zeros((n_s + 2, h.shape[1]))
    hp[:n_s] = h
    # second backward difference of the tap sequence (index i-1 ↔ lag i)
    d2 = hp.copy()
    d2[1:] -= 2 * hp[:-1]
    d2[2:] += hp[:-2]
    return hp - (np.asarray(c) / cycle_s**2) * d2


def resonant_arm_taps(h: np.ndarray, inertia: np.ndarray, stiffness: np.ndarray, damping: np.ndarray,
                      cycle_s: float, *, ring_s: float = 0.24) -> np.ndarray:
    """Arm-side FIR taps of the resonant arm (module docstring), ``(n_s + round(ring_s / T), 6)``.

    Parameters
    ----------
    h : (n_s, 6) ndarray
        Motor taps (Level 1), ``h[t−1]`` = lag ``t``.
    inertia : (6,) ndarray
        ``M̄_j``, kg·m² (the nominal joint inertia along the path, averaged).
    stiffness, damping : (6,) ndarray
        Gear stiffness ``K_j`` (N·m/rad, > 0) and damping ``D_j`` (N·m·s/rad, ≥ 0).
    cycle_s : float
        Cycle, s.
    ring_s : float
        How long the arm's response is followed beyond the motor's, s.

    Returns
    -------
    (n, 6) ndarray
        ``h_a[t−1]`` = lag ``t``.
    """
    h = np.asarray(h, dtype=float)
    M, K, D = (np.broadcast_to(np.asarray(a, float), (h.shape[1],)) for a in (inertia, stiffness, damping))
    if np.any(~(M > 0)) or np.any(~(K > 0)) or np.any(~(D >= 0)):
        raise ValueError("resonant_arm_taps: inertia and stiffness must be > 0, damping >= 0")
    n = h.shape[0] + max(0, int(round(ring_s / cycle_s)))
    out = np.zeros((n, h.shape[1]))
    for j in range(h.shape[1]):
        num, den, _ = cont2discrete(([D[j], K[j]], [M[j], D[j], K[j]]), cycle_s, method="bilinear")
        _, (g,) = dimpulse(dlti(num.ravel(), den, dt=cycle_s), n=n + 1)
        # h_a(t) = Σ_i g(i) h(t − i), lag t = 1..n (h at lag 0 is 0)
        out[:, j] = np.convolve(np.r_[0.0, h[:, j]], g.ravel())[1:n + 1]
    return out


def smooth_offset(delta_x: np.ndarray, cycle_s: float, *, cutoff_hz: float = 4.0) -> np.ndarray:
    """Zero-phase low-pass of a signal (N, d) — a measured offset ``Δx`` or encoder angles; NaN gaps stay NaN.

    The deformation is driven by the path's accelerations (a few Hz), the
    device noise is white: filtering ``Δx`` before it is reused in every
    iteration keeps the device noise out of the learned commands.  Gaps are
    bridged by linear interpolation for the filter only.
    """
    x = np.array(delta_x, dtype=float)
    ok = np.all(np.isfinite(x), axis=1)
    if ok.sum() < 16:
        return x
    idx = np.arange(x.shape[0])
    filled = np.column_stack([np.interp(idx, idx[ok], x[ok, d]) for d in range(x.shape[1])])
    nyq = 0.5 / cycle_s
    b, a = butter(2, min(cutoff_hz / nyq, 0.99))
    out = filtfilt(b, a, filled, axis=0, padtype="odd", padlen=min(3 * max(len(a), len(b)), x.shape[0] - 1))
    out[~ok] = np.nan
    return out
