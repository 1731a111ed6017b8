"""Path errors in the time-variant coordinate system of motion (Table 1 metrics).

The paper (section 3, Figure 6) compares TCP positions only in the **2 DOF
normal to the direction of motion** so that a clock skew between the robot and
the external device (1 ms at 1 m/s is 1 mm along the path) does not count:

    x_pa(k) = T_p(k) · x_a(k)                                          (Eq. 5)
    e_p(k)  = x_pd(k) − x_pa(k) = T_p(k) · (x_d(k) − x_a(k))           (Eq. 6)

``T_p(k)`` is a (2 × 3) matrix whose orthonormal rows span the plane normal to
the desired direction of motion at sample ``k``.  The same frame (always the
one of the *desired* path) is used for every pair of signals, so that
``desired − motor``, ``motor − arm`` and ``desired − arm`` are comparable and
``(desired − motor) + (motor − arm) = desired − arm`` holds sample by sample.

Table 1 of the paper reports, in mm, the rms and the maximum of the length of
the 2-D vector ``e_p(k)`` for the three pairs; :func:`path_metrics` computes
exactly these over the samples where the desired TCP moves
(:func:`motion_mask`).

Paper symbols: ``T_p`` (transformation to the coordinate system of motion),
``e_p`` (2-DOF path error).  Everything else has a telling name.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from flexpath.conventions import M_TO_MM

if TYPE_CHECKING:  # pragma: no cover - typing only
    from flexpath.records import Record
from scipy.signal import butter, sosfiltfilt

__all__ = [
    "V_MIN_M_S",
    "PAD_S",
    "motion_direction",
    "motion_frame",
    "motion_mask",
    "path_error",
    "ErrorStats",
    "error_stats",
    "PathMetrics",
    "path_metrics",
    "BAND_SPLIT_HZ",
    "band_split",
    "reduction",
]

logger = logging.getLogger(__name__)

#: Default speed below which the desired TCP counts as standing still, m/s.
V_MIN_M_S: float = 1e-3

#: Default padding of the motion mask on both sides of the motion, s.
PAD_S: float = 0.25

#: Within this angle of the vertical the horizontal normal ``e_z × t`` is
#: ill-conditioned; the frame is carried over from the previous sample, deg.
VERTICAL_HOLD_DEG: float = 10.0

#: Between VERTICAL_HOLD_DEG and this angle from the vertical the carried-over
#: frame is blended smoothly into the horizontal-normal convention, deg.
VERTICAL_BLEND_DEG: float = 20.0

_E_Y = np.array([0.0, 1.0, 0.0])
_E_X = np.array([1.0, 0.0, 0.0])


# --------------------------------------------------------------------------
# direction of motion and the frame T_p
# --------------------------------------------------------------------------


def _as_positions(x: np.ndarray, name: str) -> np.ndarray:
    """Return ``x`` as a float (N, 3) array or raise a ValueError naming it."""
    x = np.asarray(x, dtype=float)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3) in m, got {x.shape}")
    return x


def _unit_tangents(velocity: np.ndarray, v_min: float, what: str) -> np.ndarray:
    """Unit direction of ``velocity`` (N, 3); held where its norm is <= v_min.

    Where the speed is at most ``v_min`` the last defined direction is held;
    before the first defined sample the first defined direction is used.
    """
    speed = np.linalg.norm(velocity, axis=1)
    defined = np.isfinite(speed) & (speed > v_min)
    if not defined.any():
        raise ValueError(
            f"{what} never moves faster than v_min={v_min:g} m/s, so the direction of "
            "motion is undefined; check the path (is it at rest?) or lower v_min"
        )
    n = velocity.shape[0]
    last = np.where(defined, np.arange(n), -1)
    last = np.maximum.accumulate(last)
    last[last < 0] = int(np.argmax(defined))
    return velocity[last] / speed[last, None]


def motion_direction(
    x_desired: np.ndarray, cycle_s: float, *, v_min: float = V_MIN_M_S
) -> np.ndarray:
    """Unit direction of motion of the desired TCP at every sample.

    Parameters
    ----------
    x_desired : (N, 3) ndarray
        Desired TCP positions, m, sampled every ``cycle_s``.
    cycle_s : float
        Sampling cycle, s.
    v_min : float, keyword-only
        Speed at or below which the direction is undefined, m/s.

    Returns
    -------
    t : (N, 3) ndarray
        Unit tangents.  Where the speed is at most ``v_min`` the last defined
        direction is held; before the first motion the first defined
        direction is used.

    Raises
    ------
    ValueError
        If ``x_desired`` is not (N, 3) with N >= 2, contains NaN, or never
        moves faster than ``v_min``.

    Notes
    -----
    The velocity is estimated by central differences
    ``v(k) = (x(k+1) − x(k−1)) / (2 T)`` (one-sided, second order, at both
    ends).  For a circle sampled at constant speed this chord direction is
    exactly the tangent; in general (planner output, a helix) its direction error is
    second order in the sample spacing, smooth enough for ``T_p``.  Cost O(N).
    """
    x = _as_positions(x_desired, "x_desired")
    if x.shape[0] < 2:
        raise ValueError(f"x_desired needs at least 2 samples, got {x.shape[0]}")
    if not np.isfinite(x).all():
        raise ValueError(
            "x_desired contains NaN or inf; the desired path must be complete"
        )
    if not cycle_s > 0:
        raise ValueError(f"cycle_s must be > 0 s, got {cycle_s!r}")
    velocity = np.gradient(x, cycle_s, axis=0, edge_order=2 if x.shape[0] > 2 else 1)
    return _unit_tangents(velocity, v_min, "x_desired")


def _smoothstep(u: np.ndarray) -> np.ndarray:
    """``3u² − 2u³`` on [0, 1], clipped outside."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def _carry_over(t_k: np.ndarray, n1_prev: np.ndarray, b_k: np.ndarray, s_k: float) -> np.ndarray:
    """Project the previous first normal onto the plane normal to ``t_k``.

    Falls back to the horizontal normal ``b_k`` (if defined) or to the
    projections of e_y, e_x when the previous normal is (nearly) parallel to
    the new tangent (a turn by 90° within one sample).
    """
    for ref in (n1_prev, b_k if s_k > 0.0 else None, _E_Y, _E_X):
        if ref is None:
            continue
        a = ref - (ref @ t_k) * t_k
        na = float(np.linalg.norm(a))
        if na > 1e-6:
            return a / na
    raise AssertionError("unreachable: e_y and e_x cannot both be parallel to t")


def _rotate_towards(a: np.ndarray, c: np.ndarray, t_k: np.ndarray, w_k: float) -> np.ndarray:
    """Rotate unit ``a`` about ``t_k`` by the fraction ``w_k`` of the angle to ``c``.

    ``a`` and ``c`` are unit vectors normal to ``t_k`` (a slerp inside the plane).
    """
    # θ = atan2(t · (a × c), a · c);   n1 = cos(wθ) a + sin(wθ) (t × a)
    theta = np.arctan2(float(t_k @ np.cross(a, c)), float(a @ c))
    phi = w_k * theta
    return np.cos(phi) * a + np.sin(phi) * np.cross(t_k, a)


def _walk_cone(
    ks: range, t: np.ndarray, b: np.ndarray, w: np.ndarray, s: np.ndarray,
    a: np.ndarray, sigma: float, pending: bool, n1: np.ndarray,
) -> tuple[np.ndarray, float, bool]:
    """First normals at consecutive samples ``ks`` inside the cone around the vertical.

    ``a`` is carried over (projected) from sample to sample and never blended,
    so the blend ``n1 = slerp(a, σ b, w)`` is continuous along the path.
    ``pending`` is True once the walk went deep into the cone (w = 0): the
    sign ``σ`` of the horizontal normal is then chosen afresh, once, at the
    next sample that blends, to agree with ``a``.  Returns the final
    ``(a, σ, pending)``.
    """
    for k in ks:
        a = _carry_over(t[k], a, b[k], s[k])
        if w[k] <= 0.0:
            n1[k] = a
            pending = True
            continue
        if pending:
            sigma = 1.0 if float(b[k] @ a) >= 0.0 else -1.0
            pending = False
        n1[k] = _rotate_towards(a, sigma * b[k], t[k], float(w[k]))
    return a, sigma, pending


def motion_frame(
    x_desired: np.ndarray, cycle_s: float, *, v_min: float = V_MIN_M_S
) -> np.ndarray:
    """Time-variant coordinate system of motion ``T_p`` (Figure 6, Eq. 5).

    Parameters
    ----------
    x_desired : (N, 3) ndarray
        Desired TCP positions, m, sampled every ``cycle_s``.
    cycle_s : float
        Sampling cycle, s.
    v_min : float, keyword-only
        Speed at or below which the direction of motion is undefined and the
        last defined one is held, m/s (see :func:`motion_direction`).

    Returns
    -------
    T_p : (N, 2, 3) ndarray
        Rows ``n1(k)``, ``n2(k)``: orthonormal, both normal to the direction
        of motion ``t(k)``; ``(n1, n2, t)`` is right-handed (``n2 = t × n1``).

    Raises
    ------
    ValueError
        If the desired path never moves (see :func:`motion_direction`).

    Notes
    -----
    The paper leaves the frame free (a rotation inside the normal plane does
    not change ``|e_p|`` nor the learning, where ``Φ = T_p`` multiplies both
    sides of Eq. 3).  flexpath fixes it as follows:

    * **Convention** (tangent more than ``VERTICAL_BLEND_DEG`` = 20° away from
      the vertical): the horizontal normal

          n1 = σ · (e_z × t) / |e_z × t|,     n2 = t × n1

      so for ``σ = +1`` and a horizontal motion ``n1`` points to the left of
      the motion and ``n2 = e_z`` up (``n2`` is the projection of e_z onto
      the normal plane).  ``σ = +1`` from the first sample on; ``σ`` can only
      change where the path passes near the vertical (below), which keeps the
      frame continuous there (on a vertical circle ``σ`` flips at the
      vertical points so that ``n1`` stays normal to the circle's plane).
      Within such a run ``σ`` is constant: a horizontal path that stops and
      reverses keeps ``n2`` up and flips ``n1``.
    * **Near vertical** (within ``VERTICAL_HOLD_DEG`` = 10° of the vertical)
      ``e_z × t`` is ill-conditioned; the fallback reference axis is the
      ``n1`` carried over from the sample before, projected onto the new
      normal plane and normalised (a discrete parallel transport ``a``).
      Between 10° and 20° from the vertical the frame is the rotation, inside
      the normal plane, from ``a`` towards ``σ · b`` (``b`` the horizontal
      normal) by the fraction ``w`` of their angle, ``w`` a smoothstep of
      ``|e_z × t|``; ``a`` itself is never blended, so the frame returns
      continuously to the convention.  After the path went within 10° of the
      vertical, ``σ`` is chosen once, at the next blended sample, to agree
      with ``a``.  If the path starts near the vertical, the frame is carried
      backwards from the first sample outside the cone; if it never leaves
      the cone it starts from the projection of e_y (the horizontal normal of
      a motion heading along +x).
    * **At rest** the direction of motion is held (:func:`motion_direction`),
      hence so is the frame.

    No continuous choice that depends on the tangent alone exists on the
    whole sphere of directions (hairy-ball theorem), hence the carry-over
    near the vertical.  Where the heading of the motion changes while it
    passes near the vertical (e.g. +x, up, then +y) the frame rotates inside
    the normal plane over the blend cone instead of jumping.

    Cost O(N), vectorised except for a Python loop over the samples inside
    the cone around the vertical.
    """
    t = motion_direction(x_desired, cycle_s, v_min=v_min)
    n = t.shape[0]

    # b = e_z × t / |e_z × t|   (horizontal normal), s = |e_z × t| = sin(angle to vertical)
    h = np.stack([-t[:, 1], t[:, 0], np.zeros(n)], axis=1)
    s = np.linalg.norm(h, axis=1)
    b = np.zeros_like(h)
    has_b = s > 0.0
    b[has_b] = h[has_b] / s[has_b, None]
    s_hold = np.sin(np.deg2rad(VERTICAL_HOLD_DEG))
    s_blend = np.sin(np.deg2rad(VERTICAL_BLEND_DEG))
    w = _smoothstep((s - s_hold) / (s_blend - s_hold))
    outside = w >= 1.0

    n1 = np.empty_like(t)
    if not outside.any():
        _walk_cone(range(n), t, b, w, s, _E_Y, 1.0, True, n1)
    else:
        k0 = int(np.argmax(outside))
        inside_idx = np.flatnonzero(~outside)
        outside_idx = np.flatnonzero(outside)
        # forward from the first sample outside the cone, sigma = +1 there
        k = k0
        sigma, pending = 1.0, False
        a = None
        while k < n:
            if outside[k]:
                if pending:
                    # straight out of the deep cone: sigma agrees with the carried-over n1
                    a = _carry_over(t[k], a, b[k], s[k])
                    sigma = 1.0 if float(b[k] @ a) >= 0.0 else -1.0
                    pending = False
                pos = int(np.searchsorted(inside_idx, k))
                end = int(inside_idx[pos]) if pos < inside_idx.size else n
                n1[k:end] = sigma * b[k:end]
            else:
                pos = int(np.searchsorted(outside_idx, k))
                end = int(outside_idx[pos]) if pos < outside_idx.size else n
                a, sigma, pending = _walk_cone(
                    range(k, end), t, b, w, s, n1[k - 1], sigma, False, n1
                )
            k = end
        # backwards before it (all those samples are inside the cone)
        _walk_cone(range(k0 - 1, -1, -1), t, b, w, s, n1[k0], 1.0, False, n1)

    # n2 = t × n1
    n2 = np.cross(t, n1)
    return np.stack([n1, n2], axis=1)


# --------------------------------------------------------------------------
# mask and error
# --------------------------------------------------------------------------


def motion_mask(
    x_desired: np.ndarray,
    cycle_s: float,
    *,
    v_min: float = V_MIN_M_S,
    pad_s: float = PAD_S,
) -> np.ndarray:
    """Samples where the desired TCP moves, padded on both sides.

    Parameters
    ----------
    x_desired : (N, 3) ndarray
        Desired TCP positions, m.
    cycle_s : float
        Sampling cycle, s.
    v_min : float, keyword-only
        A sample moves if its central-difference speed exceeds this, m/s.
    pad_s : float, keyword-only
        Dilation on both sides of every moving sample, s; rounded up to whole
        cycles (``ceil(pad_s / cycle_s)``), so the settling right after a stop
        (and the start-up just before a start) counts.

    Returns
    -------
    mask : (N,) ndarray of bool

    Notes
    -----
    Metrics are computed over this mask by default: a robot standing still
    before and after the path has (nearly) zero path error there, and those
    samples would dilute the rms by an amount that depends only on how long
    the recording ran.  The pad keeps the overshoot and settling after a stop
    in the statistics.  Cost O(N).
    """
    x = _as_positions(x_desired, "x_desired")
    if x.shape[0] < 2:
        raise ValueError(f"x_desired needs at least 2 samples, got {x.shape[0]}")
    if not cycle_s > 0:
        raise ValueError(f"cycle_s must be > 0 s, got {cycle_s!r}")
    if pad_s < 0:
        raise ValueError(f"pad_s must be >= 0 s, got {pad_s!r}")
    speed = np.linalg.norm(np.gradient(x, cycle_s, axis=0), axis=1)
    moving = np.isfinite(speed) & (speed > v_min)
    n = x.shape[0]
    pad = int(np.ceil(pad_s / cycle_s - 1e-9))
    # dilation by a window of 2·pad + 1 samples through a cumulative count
    count = np.concatenate([[0], np.cumsum(moving)])
    k = np.arange(n)
    lo = np.clip(k - pad, 0, n)
    hi = np.clip(k + pad + 1, 0, n)
    return (count[hi] - count[lo]) > 0


def path_error(x_ref: np.ndarray, x: np.ndarray, T_p: np.ndarray) -> np.ndarray:
    """2-DOF path error in the coordinate system of motion (Eq. 6).

    Parameters
    ----------
    x_ref, x : (N, 3) ndarray
        Positions compared sample by sample (time-synchronous at the cycle),
        m; NaN rows (missing external data) give NaN errors.
    T_p : (N, 2, 3) ndarray
        Frame from :func:`motion_frame`.

    Returns
    -------
    e_p : (N, 2) ndarray
        ``e_p(k) = T_p(k) · (x_ref(k) − x(k))``, m.
    """
    x_ref = _as_positions(x_ref, "x_ref")
    x = _as_positions(x, "x")
    T_p = np.asarray(T_p, dtype=float)
    n = x_ref.shape[0]
    if x.shape[0] != n or T_p.shape != (n, 2, 3):
        raise ValueError(
            f"shapes do not match: x_ref {x_ref.shape}, x {x.shape}, T_p {T_p.shape}; "
            "expected (N, 3), (N, 3), (N, 2, 3) on the same time axis"
        )
    # e_p(k) = T_p(k) (x_ref(k) − x(k))
    return np.einsum("kij,kj->ki", T_p, x_ref - x)


# --------------------------------------------------------------------------
# statistics
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class ErrorStats:
    """rms and maximum of the length of a path error, mm.

    Attributes
    ----------
    rms_mm : float
        ``sqrt(mean_k |e(k)|²)``, mm; NaN if no sample was usable.
    max_mm : float
        ``max_k |e(k)|``, mm; NaN if no sample was usable.
    n_used : int
        Samples that entered the statistics.
    n_skipped : int
        Samples inside the mask skipped because the error was NaN (missing
        external data).
    """

    rms_mm: float
    max_mm: float
    n_used: int = 0
    n_skipped: int = 0

    def to_dict(self) -> dict[str, float]:
        """``{"rms_mm": …, "max_mm": …}`` (the Table 1 entries)."""
        return {"rms_mm": float(self.rms_mm), "max_mm": float(self.max_mm)}


def error_stats(e: np.ndarray, *, mask: np.ndarray | None = None) -> ErrorStats:
    """rms and max of the error length over the masked, finite samples.

    Parameters
    ----------
    e : (N, d) ndarray
        Error vectors, m (e.g. ``e_p`` from :func:`path_error`, d = 2).
    mask : (N,) ndarray of bool, optional, keyword-only
        Samples to use; default all.

    Returns
    -------
    ErrorStats
        In mm.  Rows with any NaN are skipped and counted in ``n_skipped``;
        if none is left, ``rms_mm`` and ``max_mm`` are NaN (and a warning is
        logged).

    Notes
    -----
    ``rms = sqrt(Σ_k |e(k)|² / n_used)``, ``max = max_k |e(k)|``.
    """
    e = np.asarray(e, dtype=float)
    if e.ndim != 2:
        raise ValueError(f"e must have shape (N, d), got {e.shape}")
    if mask is None:
        mask = np.ones(e.shape[0], dtype=bool)
    else:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (e.shape[0],):
            raise ValueError(f"mask must have shape ({e.shape[0]},), got {mask.shape}")
    finite = np.isfinite(e).all(axis=1)
    used = mask & finite
    n_used = int(used.sum())
    n_skipped = int((mask & ~finite).sum())
    if n_used == 0:
        logger.warning(
            "no usable sample for the error statistics (%d in the mask, %d NaN)",
            int(mask.sum()), n_skipped,
        )
        return ErrorStats(float("nan"), float("nan"), 0, n_skipped)
    length = np.linalg.norm(e[used], axis=1) * M_TO_MM
    # rms = sqrt(mean |e|²)
    rms = float(np.sqrt(np.mean(length**2)))
    return ErrorStats(rms, float(length.max()), n_used, n_skipped)


@dataclass(frozen=True)
class PathMetrics:
    """Table 1 metrics of one run: 2-DOF path differences normal to the motion.

    Attributes
    ----------
    desired_motor : ErrorStats
        ``T_p (x_desired − x_motor)``: dynamic lag seen by the encoders.
    motor_arm : ErrorStats or None
        ``T_p (x_motor − x_arm)``: elastic deflection; None without arm data.
    desired_arm : ErrorStats or None
        ``T_p (x_desired − x_arm)``: the real path error; None without arm data.
    desired_external, motor_external : ErrorStats or None
        The same against ``record.x_external`` when the record has it.
    arm_source : str
        Which record field served as "arm": ``"x_arm"`` (the twin's truth),
        ``"x_external"`` (measured) or ``"none"``.
    n_mask : int
        Samples in the evaluation mask.
    """

    desired_motor: ErrorStats
    motor_arm: ErrorStats | None
    desired_arm: ErrorStats | None
    desired_external: ErrorStats | None = None
    motor_external: ErrorStats | None = None
    arm_source: str = "none"
    n_mask: int = 0

    def quantities(self) -> dict[str, ErrorStats]:
        """The available statistics by name (None entries left out)."""
        names = ("desired_motor", "motor_arm", "desired_arm", "desired_external", "motor_external")
        return {k: getattr(self, k) for k in names if getattr(self, k) is not None}

    def to_dict(self) -> dict[str, dict[str, float]]:
        """``{"desired_motor": {"rms_mm", "max_mm"}, "motor_arm": …, …}``.

        Only the available quantities appear; ``arm_source`` and ``n_mask``
        are attributes, not entries, so every value is a stats dict.
        """
        return {k: v.to_dict() for k, v in self.quantities().items()}


def path_metrics(record: "Record", *, mask: np.ndarray | None = None) -> PathMetrics:
    """Table 1 metrics of a record (rms / max of the 2-DOF differences, mm).

    Parameters
    ----------
    record : Record
        One run; uses ``x_desired``, ``x_motor`` and, when present, ``x_arm``
        and ``x_external`` (NaN where the device had no sample).
    mask : (N,) ndarray of bool, optional, keyword-only
        Samples to evaluate.  Default :func:`motion_mask` of the desired path
        (motion plus 0.25 s on both sides; standstill would dilute the rms).
        Pass ``np.ones(record.n, bool)`` to use every sample.

    Returns
    -------
    PathMetrics
        "arm" is ``record.x_arm`` when present (the twin's truth), otherwise
        ``record.x_external``; ``arm_source`` says which.

    Raises
    ------
    ValueError
        If the mask selects no sample or shapes are inconsistent.

    Notes
    -----
    All pairs use the frame ``T_p`` of the **desired** path
    (:func:`motion_frame`), ``motor − arm`` included, so the three
    differences add up as vectors.  Cost O(N).
    """
    cycle_s = record.cycle_s
    T_p = motion_frame(record.x_desired, cycle_s)
    n = T_p.shape[0]
    if mask is None:
        mask = motion_mask(record.x_desired, cycle_s)
    else:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (n,):
            raise ValueError(f"mask must have shape ({n},) like record.t, got {mask.shape}")
    if not mask.any():
        raise ValueError("the evaluation mask selects no sample; pass a mask with True entries")

    def stats(x_ref: np.ndarray, x: np.ndarray) -> ErrorStats:
        return error_stats(path_error(x_ref, x, T_p), mask=mask)

    if record.x_arm is not None:
        x_arm, arm_source = record.x_arm, "x_arm"
    elif record.x_external is not None:
        x_arm, arm_source = record.x_external, "x_external"
    else:
        x_arm, arm_source = None, "none"

    desired_motor = stats(record.x_desired, record.x_motor)
    motor_arm = desired_arm = None
    if x_arm is not None:
        motor_arm = stats(record.x_motor, x_arm)
        desired_arm = stats(record.x_desired, x_arm)
    desired_external = motor_external = None
    if record.x_external is not None:
        desired_external = stats(record.x_desired, record.x_external)
        motor_external = stats(record.x_motor, record.x_external)
    return PathMetrics(
        desired_motor=desired_motor,
        motor_arm=motor_arm,
        desired_arm=desired_arm,
        desired_external=desired_external,
        motor_external=motor_external,
        arm_source=arm_source,
        n_mask=int(mask.sum()),
    )


#: Default frequency of :func:`band_split`, Hz: above the slow error of the path, below the main-axis modes.
BAND_SPLIT_HZ: float = 6.0


def band_split(record: "Record", *, cutoff_hz: float = BAND_SPLIT_HZ,
               mask: np.ndarray | None = None) -> tuple[ErrorStats, ErrorStats]:
    """The desired−arm path error split at a frequency: what is slow and what vibrates.

    The path error ``e_p`` (Eq. 6, desired − arm) is split into its
    zero-phase low-pass part (4th-order Butterworth at ``cutoff_hz``, run
    forwards and backwards) and the rest, ``e_p = e_low + e_high`` sample by
    sample::

        e_low = filtfilt(LP_fc, e_p),   e_high = e_p − e_low

    Above a few Hz the error is the arm's vibration in its gear elasticity
    (main-axis modes of 11–22 Hz on the KR6 twin): the part that the tracker
    data of training, low-passed at ``TrainSettings.offset_cutoff_hz``
    (4 Hz), do not show, and that the quasi-static compliance model of
    :mod:`flexpath.method.elastic` does not predict.

    Parameters
    ----------
    record : Record
        One run with ``x_arm`` (the twin's truth) or ``x_external``.
    cutoff_hz : float, keyword-only
        Split frequency, Hz (below the Nyquist frequency of the cycle).
    mask : (N,) ndarray of bool, optional, keyword-only
        Samples that enter the statistics (default :func:`motion_mask`); the
        filter runs over the whole record.

    Returns
    -------
    (ErrorStats, ErrorStats)
        rms and max of ``e_low`` and of ``e_high``, mm.

    Raises
    ------
    ValueError
        No arm position in the record, a cut-off at or above the Nyquist
        frequency, or a record too short for the filter.
    """
    cycle_s = record.cycle_s
    nyquist = 0.5 / cycle_s
    if not 0.0 < cutoff_hz < nyquist:
        raise ValueError(f"cutoff_hz must be in (0, {nyquist:g}) Hz (the Nyquist frequency of the "
                         f"{cycle_s * 1e3:g} ms cycle), got {cutoff_hz!r}")
    x_arm = record.x_arm if record.x_arm is not None else record.x_external
    if x_arm is None:
        raise ValueError("band_split needs the arm's position: the record has neither x_arm nor x_external")
    T_p = motion_frame(record.x_desired, cycle_s)
    e = path_error(record.x_desired, x_arm, T_p)
    good = np.all(np.isfinite(e), axis=1)
    sos = butter(4, cutoff_hz, fs=1.0 / cycle_s, output="sos")
    if e.shape[0] <= 3 * (2 * sos.shape[0] + 1):
        raise ValueError(f"band_split: {e.shape[0]} samples are too few for the filter")
    # missing device samples: filled by linear interpolation for the filter, not counted
    filled = e.copy()
    if not good.all():
        if not good.any():
            raise ValueError("band_split: the record has no finite arm position")
        idx = np.arange(e.shape[0])
        for c in range(e.shape[1]):
            filled[:, c] = np.interp(idx, idx[good], e[good, c])
    low = sosfiltfilt(sos, filled, axis=0)
    high = filled - low
    low[~good] = np.nan
    high[~good] = np.nan
    mask = motion_mask(record.x_desired, cycle_s) if mask is None else np.asarray(mask, dtype=bool)
    return error_stats(low, mask=mask), error_stats(high, mask=mask)


def reduction(
    before: PathMetrics, after: PathMetrics, *, stat: str = "rms_mm"
) -> dict[str, float]:
    """Relative reduction of a statistic per quantity, ``1 − after / before``.

    Parameters
    ----------
    before, after : PathMetrics
        E.g. standard controller and learned controller on the same path.
    stat : {"rms_mm", "max_mm"}, keyword-only
        Which statistic to compare.

    Returns
    -------
    dict
        Quantity name → reduction for every quantity present in both, e.g.
        ``{"desired_arm": 0.68}`` means −68 % (negative values: it grew).
        NaN where ``before`` is zero or NaN.
    """
    if stat not in ("rms_mm", "max_mm"):
        raise ValueError(f"stat must be 'rms_mm' or 'max_mm', got {stat!r}")
    qa, qb = before.quantities(), after.quantities()
    out: dict[str, float] = {}
    for name, sb in qa.items():
        if name not in qb:
            continue
        vb, va = float(getattr(sb, stat)), float(getattr(qb[name], stat))
        out[name] = 1.0 - va / vb if (np.isfinite(vb) and vb > 0.0) else float("nan")
    return out
