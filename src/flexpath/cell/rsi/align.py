"""Aligning the robot's own program with the served path: the time shift, followed per cycle.

With ``--stream corrections`` the robot runs its own KRL program and the
server superposes the learned modification of the path it was given — the
robot's own path, recorded once (``flexpath rsi serve --record`` without
``--path``, or a trace).  On the next run the program is the same but its
start relative to the trigger may differ by a few cycles (the trigger's
place in the program, the advance run).  The server aligns by the trigger
(sample ``k`` at ``IPOC_trigger + k·T``) and then by ``ASPos``: it follows a
time shift ``σ`` (cycles) so that the robot's programmed setpoint ``p(k)``
is the path's ``q_d(k + σ)``, and serves the modification of sample
``round(k + σ)``.

The shift, per cycle (a Gauss–Newton step along the path's velocity)::

    r = p(k) − q_d(k + σ)                       residual, degrees (6)
    v = q_d'(k + σ)                             path velocity, degrees per cycle (6)
    if |v| ≥ v_min:   σ ← σ + g · clip(r·v / v·v, −1, 1)

only where the path moves (at rest the shift cannot be seen, and does not
matter), and only from a residual along the path (``|r − d·v| ≤ |r|/2``
with ``d = r·v / v·v``): a setpoint off the path in another direction — a
drift, a jump, another program — is not a time shift and is left to the
path check.  While it is not known whether ``ASPos`` includes the applied
correction, both readings are tried and the one along the path is used.
After ``lock_cycles`` cycles that were aligned or moved the shift, once a
step moves it by less than 0.1 cycle (or after ``3·lock_cycles`` in any
case), the shift is *locked*: from then on it may wander by at most
``max_drift`` cycles from the locked value.

Refused (a fault: the stream fades, the robot's correction returns to zero)
--------------------------------------------------------------------------
* ``|σ| > max_shift`` — the program starts too far from where it started
  when the path was recorded: another program, or the trigger moved;
* ``|σ − σ_lock| > max_drift`` — the shift grows: the program runs at
  another speed (an override ≠ 100 %, another velocity) — the learned
  modification is for the timing recorded, never applied at another one;
* the residual ``|p(k) − q_d(k + σ)|`` beyond the path tolerance on any
  axis — another program (checked by the caller with :func:`setpoint_at`).

Pure functions on plain lists (no numpy per cycle), like :mod:`.step`.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

logger = logging.getLogger(__name__)

__all__ = ["AlignRules", "AlignState", "align", "setpoint_at", "DEFAULT_MAX_SHIFT_S", "DEFAULT_MAX_DRIFT_S"]

#: Largest time shift followed between the run and the recorded path, s.
DEFAULT_MAX_SHIFT_S: float = 0.1
#: Largest change of the shift after it is locked, s (a 90 % override drifts by this in 0.12 s of motion).
DEFAULT_MAX_DRIFT_S: float = 0.012
#: Cycles of motion after which the shift is locked.
DEFAULT_LOCK_CYCLES: int = 10
#: Path speed below which a cycle does not move the shift, degrees per cycle (summed over the axes, 2-norm).
DEFAULT_MIN_STEP_DEG: float = 0.005
#: Gain of the shift update.
DEFAULT_GAIN: float = 0.5


@dataclass(frozen=True)
class AlignRules:
    """The fixed inputs of :func:`align`.

    Attributes
    ----------
    setpoint_deg : list of list of float
        The path ``q_d`` per sample, degrees (n, 6).
    velocity_deg : list of list of float
        ``q_d'`` per sample, degrees per cycle (central differences), (n, 6).
    max_shift, max_drift : float
        Cycles (see the module docstring).
    lock_cycles : int
    min_step_deg : float
    gain : float
    moves : list of bool
        Per sample: the path moves there (derived).
    """

    setpoint_deg: list
    velocity_deg: list
    max_shift: float
    max_drift: float
    lock_cycles: int = DEFAULT_LOCK_CYCLES
    min_step_deg: float = DEFAULT_MIN_STEP_DEG
    gain: float = DEFAULT_GAIN
    moves: list = field(default_factory=list)

    def __post_init__(self) -> None:
        if not self.moves:  # per sample: does the path move there (|q_d'| ≥ min_step_deg)?
            m2 = self.min_step_deg * self.min_step_deg
            object.__setattr__(self, "moves", [sum(x * x for x in v) >= m2 for v in self.velocity_deg])

    @property
    def n(self) -> int:
        return len(self.setpoint_deg)

    @classmethod
    def from_path(cls, q_deg, cycle_s: float, *, max_shift_s: float = DEFAULT_MAX_SHIFT_S,
                  max_drift_s: float = DEFAULT_MAX_DRIFT_S, **kw) -> "AlignRules":
        """Rules for a path ``q_deg`` (n, 6) degrees at ``cycle_s``; shifts given in seconds."""
        rows = [list(map(float, r)) for r in q_deg]
        n = len(rows)
        vel = []
        for k in range(n):
            a, b = rows[max(k - 1, 0)], rows[min(k + 1, n - 1)]
            span = min(k + 1, n - 1) - max(k - 1, 0)
            vel.append([(y - x) / span if span else 0.0 for x, y in zip(a, b)])
        return cls(setpoint_deg=rows, velocity_deg=vel, max_shift=max_shift_s / cycle_s,
                   max_drift=max_drift_s / cycle_s, **kw)


@dataclass(eq=False)
class AlignState:
    """What :func:`align` carries from cycle to cycle (updated in place).

    Attributes
    ----------
    shift : float
        ``σ``, cycles (positive: the robot is ahead of the recorded path).
    moving : int
        Cycles that moved the shift so far.
    locked : float or None
        The locked shift, cycles.
    """

    shift: float = 0.0
    moving: int = 0
    locked: float | None = None
    _at: float | None = None  # k + σ of the setpoint kept by align()
    _sp: list | None = None


def _interp(rows: list, kf: float) -> list:
    n = len(rows)
    if kf <= 0.0:
        return rows[0]
    if kf >= n - 1:
        return rows[n - 1]
    k0 = int(kf)
    w = kf - k0
    if w == 0.0:
        return rows[k0]
    return [x + w * (y - x) for x, y in zip(rows[k0], rows[k0 + 1])]


def setpoint_at(rules: AlignRules, st: AlignState, k: int) -> list:
    """The path's setpoint at ``k + σ``, degrees (6) (held at the ends)."""
    kf = k + st.shift
    if st._at == kf:  # computed by align() this cycle
        return st._sp
    return _interp(rules.setpoint_deg, kf)


def align(rules: AlignRules, st: AlignState, k: int, program_deg, other_deg=None, *,
          aligned_rr: float = 1e-6) -> tuple[int, str | None]:
    """Follow the time shift with this cycle's programmed setpoint.

    Parameters
    ----------
    rules : AlignRules
    st : AlignState
        Updated in place.
    k : int
        Cycles since the trigger.
    program_deg : sequence of 6 float
        The robot's programmed setpoint now (``ASPos``, less the applied
        correction where ``ASPos`` includes it), degrees.
    other_deg : sequence of 6 float, optional
        The other candidate while it is not known how ``ASPos`` reads
        (``ASPos`` less the applied correction): the one that lies along the
        path (the smaller residual across it) is used.
    aligned_rr : float
        A squared residual ``r·r`` up to this is aligned (the shift stays):
        the robot's resolution, ``(0.001°)²`` by default; the caller widens
        it for a robot that writes fewer decimals, degrees².

    Returns
    -------
    k_path : int
        The path sample to serve: ``round(k + σ)`` (≥ 0).
    fault : str or None
        Why the alignment fails (module docstring), or None.

    Notes
    -----
    A few µs per cycle: two interpolations and three dot products on six
    axes; a residual below 0.001° (an aligned robot; ``aligned_rr``) leaves the shift as it
    is, and the setpoint is kept for :func:`setpoint_at`.  Only cycles that
    were aligned or moved the shift count towards the lock.
    """
    kf = k + st.shift
    sp = _interp(rules.setpoint_deg, kf)
    st._at, st._sp = kf, sp
    if 0.0 < kf < rules.n - 1:
        step = 1.0  # (no evidence this cycle)
        v = None
        vv = 0.0
        best = None  # (residual across the path, r·r, r·v)
        for cand in (program_deg, other_deg):
            if cand is None:
                continue
            rr = rv = 0.0
            r = [p - q for p, q in zip(cand, sp)]
            for x in r:
                rr += x * x
            if rr <= aligned_rr:  # aligned under this reading (to the robot's resolution)
                best = None
                if rules.moves[int(kf)]:
                    st.moving += 1
                    step = 0.0
                break
            if v is None:
                v = _interp(rules.velocity_deg, kf)
                for y in v:
                    vv += y * y
                if vv < rules.min_step_deg * rules.min_step_deg:
                    break
            for x, y in zip(r, v):
                rv += x * y
            across = rr - rv * rv / vv
            if best is None or across < best[0]:
                best = (across, rr, rv)
        if best is not None and vv >= rules.min_step_deg * rules.min_step_deg:
            _, rr, rv = best
            d = rv / vv
            # only a residual along the path is a time shift:
            # |r − d·v|² ≤ ¼|r|²  ⇔  (r·v)²/(v·v) ≥ ¾ r·r
            if rv * d >= 0.75 * rr:
                d = 1.0 if d > 1.0 else (-1.0 if d < -1.0 else d)
                st.shift += rules.gain * d
                st._at = None
                st.moving += 1
                step = abs(rules.gain * d)
        # lock once converged (a step under 0.1 cycle), or after 3·lock_cycles whatever it does
        if st.locked is None and st.moving >= rules.lock_cycles and \
                (step < 0.1 or st.moving >= 3 * rules.lock_cycles):
            st.locked = st.shift
            logger.info("RSI path alignment: time shift %.2f cycles locked at k = %d", st.shift, k)
    fault = None
    if abs(st.shift) > rules.max_shift:
        fault = (f"time shift {st.shift:+.1f} cycles beyond ±{rules.max_shift:.1f}: the program does not start "
                 "where the recorded path did (another program, or the trigger moved)")
    elif st.locked is not None and abs(st.shift - st.locked) > rules.max_drift:
        fault = (f"time shift drifts from {st.locked:+.2f} to {st.shift:+.2f} cycles: the program runs at another "
                 "speed than recorded (an override ≠ 100 %, another velocity) — record the path again at "
                 "this speed")
    return max(0, int(math.floor(k + st.shift + 0.5))), fault
