"""Stochastic excitation added to training commands (Lange & Hirzinger 1999, §2.1).

"To ensure convergence in case of a smooth trajectory it is further
necessary to add some stochastical excitation to the commanded values."
On a smooth path the regressors of Eq. 1, ``q_c(k−i) − q_c(k)``, are almost
proportional to the joint speed and the ``n_s`` coefficients cannot be told
apart; a small broadband signal on top of the commands separates them.

The signal, per joint and independent between joints:

1. white Gaussian noise through a Butterworth band-pass (``order`` poles per
   edge, default 2, i.e. −40 dB/decade outside ``band_hz``), run from
   rest with a burn-in so the output is stationary;
2. scaled to exactly ``rms_rad`` per joint over the full-amplitude part
   (between the ramps), so the rms of the whole signal is slightly lower;
3. faded in and out with raised-cosine ramps of ``fade_s`` so that the run
   starts and ends at the path (no step at either end);
4. amplitude kept strictly inside ``correction_limit_rad`` by a soft clip
   that is the identity up to 80 % of the limit and compresses smoothly
   above it (slope ≤ 1, so it never adds speed);
5. if the added speed ``|Δe| / cycle_s`` anywhere exceeds
   ``max_speed_rad_s``, that joint's signal is scaled down as a whole
   (spectrum kept, rms reduced; logged).

Defaults and why
----------------
* ``rms_rad`` = 0.02° (3.5e-4 rad) per joint: two orders of magnitude above
  the motor-side encoder resolution of a KR6-class robot (~1e-6 rad in joint
  units) and above the servo noise, so the regressors see it clearly, yet
  only ≈0.35 mm at the TCP for a 1 m lever — below the path errors being
  corrected (Table 1: 0.2–0.8 mm rms).
* ``band_hz`` = 0.5–6 Hz at 12 ms (Nyquist 41.7 Hz): covers the closed
  position loop's bandwidth (a few Hz), which is what the 10 × 12 ms impulse
  response has to describe; stays below the gear resonances (8–20 Hz, do
  not excite the structure); the 0.5 Hz low edge keeps the excitation
  zero-mean over a second so it does not shift the path.
* ``fade_s`` = 0.5 s ramps.
* ``correction_limit_rad`` = 0.5° per joint: a tenth of the feedforward
  controller's default correction limit (5°), leaving the rest for the
  learned corrections.  Pass the remaining budget if it is smaller.
* ``max_speed_rad_s`` = 10 °/s per joint (≈6 % of the main axes' 156 °/s):
  at the default rms the excitation's own speed is ≈0.6 °/s rms with peaks
  of ≈2.3 °/s, so the budget only acts for rms above ≈0.08°; it guarantees
  that the excitation never eats more than this of a full-speed path's
  speed reserve.

Spectrum at the defaults (12 ms, 0.5–6 Hz, order 2): ≈78 % of the power
inside the pass band, ≈2 % below 0.5 Hz, ≈20 % above 6 Hz (the skirts of
2nd-order edges; raise ``order`` for a sharper band).
"""

from __future__ import annotations

import logging

import numpy as np
from numpy.typing import ArrayLike
from scipy import signal

from flexpath.conventions import DEG_TO_RAD, N_JOINTS

logger = logging.getLogger(__name__)

__all__ = ["excitation", "fade_window"]

#: Default rms of the excitation per joint, rad (0.02°).
DEFAULT_RMS_RAD: float = 0.02 * DEG_TO_RAD

#: Default pass band, Hz.
DEFAULT_BAND_HZ: tuple[float, float] = (0.5, 6.0)

#: Default amplitude limit of the excitation per joint, rad (0.5°).
DEFAULT_CORRECTION_LIMIT_RAD: float = 0.5 * DEG_TO_RAD

#: Default speed budget of the excitation per joint, rad/s (10 °/s).
DEFAULT_MAX_SPEED_RAD_S: float = 10.0 * DEG_TO_RAD

#: Default length of the fade-in and fade-out ramps, s.
DEFAULT_FADE_S: float = 0.5

#: Fraction of the correction limit below which the soft clip is the identity.
_KNEE: float = 0.8


def _per_joint(value: ArrayLike, name: str) -> np.ndarray:
    a = np.broadcast_to(np.asarray(value, dtype=float), (N_JOINTS,)).copy()
    if not np.all(np.isfinite(a)) or np.any(a < 0):
        raise ValueError(f"{name}: must be finite and >= 0 per joint, got {a}")
    return a


def _soft_clip(e: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """Identity for ``|e| ≤ a``, ``a + (L−a)·tanh((|e|−a)/(L−a))`` above, ``a = 0.8 L``.

    Continuous with slope 1 at the knee, slope ≤ 1 everywhere, ``|out| < L``.
    """
    a = _KNEE * limit
    span = np.maximum(limit - a, np.finfo(float).tiny)
    mag = np.abs(e)
    over = mag > a
    comp = a + span * np.tanh((mag - a) / span)
    return np.where(over, np.sign(e) * comp, e)


def fade_window(n: int, cycle_s: float, fade_s: float = DEFAULT_FADE_S) -> np.ndarray:
    """Raised-cosine fade-in/fade-out window, ``(n,)``, 0 at both ends, 1 inside.

    The ramps are ``fade_s`` long, shortened to ``n // 2`` samples for short runs.
    """
    w = np.ones(n)
    m = int(min(round(fade_s / cycle_s), n // 2))
    if m > 0:
        # w = ½ (1 − cos(π k / m)),  k = 0 … m−1
        ramp = 0.5 * (1.0 - np.cos(np.pi * np.arange(m) / m))
        w[:m] = ramp
        w[n - m :] = ramp[::-1]
    return w


def excitation(
    n: int,
    cycle_s: float,
    *,
    rng: np.random.Generator,
    rms_rad: ArrayLike = DEFAULT_RMS_RAD,
    band_hz: tuple[float, float] = DEFAULT_BAND_HZ,
    correction_limit_rad: ArrayLike = DEFAULT_CORRECTION_LIMIT_RAD,
    max_speed_rad_s: ArrayLike = DEFAULT_MAX_SPEED_RAD_S,
    fade_s: float = DEFAULT_FADE_S,
    order: int = 2,
) -> np.ndarray:
    """Band-limited Gaussian excitation to add to training commands.

    Parameters
    ----------
    n : int
        Number of cycles.
    cycle_s : float
        Command cycle, s.
    rng : numpy.random.Generator
        Source of randomness (the result is a deterministic function of it).
    rms_rad : float or (6,) array_like
        RMS of the full-amplitude part per joint, rad (0 switches a joint off).
    band_hz : (float, float)
        Pass band ``(f_low, f_high)`` of the Butterworth filter, Hz;
        ``0 < f_low < f_high < 1 / (2 cycle_s)``.
    correction_limit_rad : float or (6,) array_like
        Hard bound on ``|e|`` per joint, rad.
    max_speed_rad_s : float or (6,) array_like
        Bound on the added speed ``|e(k) − e(k−1)| / cycle_s`` per joint, rad/s
        (also from and to rest at both ends).
    fade_s : float
        Length of the raised-cosine fade-in and fade-out, s.
    order : int
        Butterworth poles per band edge.

    Returns
    -------
    (n, 6) ndarray
        Excitation ``e`` to add to ``q_c``, rad; zero at the first and last samples.

    Notes
    -----
    ``O(n)``.  The rms equals ``rms_rad`` unless the clip or the speed
    budget had to act (then it is smaller; an INFO log says so).
    """
    n = int(n)
    if n < 2:
        raise ValueError(f"n must be >= 2 cycles, got {n}")
    if not cycle_s > 0:
        raise ValueError(f"cycle_s must be > 0, got {cycle_s}")
    f_lo, f_hi = (float(f) for f in band_hz)
    nyq = 0.5 / cycle_s
    if not 0 < f_lo < f_hi < nyq:
        raise ValueError(
            f"band_hz {band_hz}: need 0 < f_low < f_high < Nyquist {nyq:g} Hz at "
            f"{cycle_s * 1e3:g} ms"
        )
    rms = _per_joint(rms_rad, "rms_rad")
    limit = _per_joint(correction_limit_rad, "correction_limit_rad")
    vmax = _per_joint(max_speed_rad_s, "max_speed_rad_s")

    # 1. band-pass filtered white noise, burn-in of several low-edge periods
    sos = signal.butter(order, [f_lo, f_hi], btype="bandpass", fs=1.0 / cycle_s, output="sos")
    burn = int(np.ceil(5.0 / (f_lo * cycle_s)))
    white = rng.standard_normal((burn + n, N_JOINTS))
    e = signal.sosfilt(sos, white, axis=0)[burn:]
    # 2.–3. exact rms per joint over the full-amplitude part, then fade in/out
    w = fade_window(n, cycle_s, fade_s)
    inner = w >= 1.0 if np.any(w >= 1.0) else np.ones(n, dtype=bool)
    e *= rms / np.maximum(np.sqrt(np.mean(e[inner] ** 2, axis=0)), np.finfo(float).tiny)
    e *= w[:, None]
    # 4. amplitude strictly inside the correction limit (slope ≤ 1: no extra speed)
    clipped = np.abs(e) > _KNEE * limit
    if np.any(clipped):
        logger.info(
            "excitation soft-clipped on joints %s (limit %s rad)",
            np.flatnonzero(clipped.any(axis=0)) + 1, limit,
        )
    e = _soft_clip(e, limit)
    # 5. speed budget: scale a joint down as a whole (from rest, to rest)
    de = np.diff(np.vstack([np.zeros(N_JOINTS), e, np.zeros(N_JOINTS)]), axis=0)
    speed = np.abs(de).max(axis=0) / cycle_s
    scale = np.where(speed > vmax, vmax / np.maximum(speed, np.finfo(float).tiny), 1.0)
    if np.any(scale < 1.0):
        logger.info(
            "excitation scaled by %s to stay within the speed budget %s rad/s",
            np.array2string(scale, precision=3), vmax,
        )
    return e * scale
