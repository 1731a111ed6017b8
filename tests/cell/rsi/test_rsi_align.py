"""The time-shift alignment of the robot's own program with the served path (pure, no network)."""

from __future__ import annotations

import numpy as np
import pytest

from flexpath.conventions import CYCLE_S, RAD_TO_DEG
from flexpath.cell.rsi.align import AlignRules, AlignState, align, setpoint_at

from rsi_fixtures import make_path


@pytest.fixture(scope="module")
def q_deg():
    return make_path(CYCLE_S).q * RAD_TO_DEG


def _program(q_deg, shift: float, rate: float = 1.0):
    """The robot's setpoints p(k) = q_d(rate·k + shift), linear between the path's samples."""
    n = q_deg.shape[0]
    kk = np.clip(rate * np.arange(n) + shift, 0, n - 1)
    return np.column_stack([np.interp(kk, np.arange(n), q_deg[:, j]) for j in range(6)])


def _run(q_deg, program, *, stop_on_fault=True):
    rules = AlignRules.from_path(q_deg, CYCLE_S)
    st = AlignState()
    out = []
    for k, p in enumerate(program.tolist()):
        kp, fault = align(rules, st, k, p)
        res = np.abs(np.asarray(p) - setpoint_at(rules, st, k)).max()
        out.append((kp, fault, res, st.shift))
        if fault and stop_on_fault:
            break
    return rules, st, out


@pytest.mark.parametrize("shift", [0.0, 3.0, -2.0, 2.4])
def test_a_constant_time_shift_is_followed(q_deg, shift):
    rules, st, out = _run(q_deg, _program(q_deg, shift))
    assert not any(f for _, f, _, _ in out)
    assert st.locked is not None
    assert st.shift == pytest.approx(shift, abs=0.05)
    moving = [i for i, (_, _, _, s) in enumerate(out) if abs(s) > 0] or [0]
    # once followed, the served sample is the robot's and the residual is tiny
    tail = out[moving[0] + 30:-30]
    assert all(kp == int(np.floor(k + shift + 0.5)) for k, (kp, _, _, _) in enumerate(out) if (k >= moving[0] + 30)
               and k < len(out) - 30)
    assert max(r for _, _, r, _ in tail) < 0.01


def test_without_following_the_shift_the_residual_would_exceed_the_path_tolerance(q_deg):
    # the reason for following it: 3 cycles of this path are more than the 1° path tolerance
    p = _program(q_deg, 3.0)
    assert np.abs(p - q_deg).max() > 1.0


def test_an_override_is_refused_as_a_drifting_shift(q_deg):
    _, st, out = _run(q_deg, _program(q_deg, 0.0, rate=0.9))
    kinds = [f for _, f, _, _ in out if f]
    assert kinds and "drifts" in kinds[0] and "override" in kinds[0]
    start = next(i for i, (_, _, _, s) in enumerate(out) if s != 0.0)
    assert len(out) - start < 60  # refused within 0.7 s of motion


def test_a_start_far_off_is_refused(q_deg):
    _, _, out = _run(q_deg, _program(q_deg, 12.0))  # 144 ms early: beyond ±0.1 s
    faults = [f for _, f, _, _ in out if f]
    assert faults and "beyond ±8.3" in faults[0]


def test_another_program_leaves_a_residual(q_deg):
    other = q_deg.copy()
    other[:, 2] += np.linspace(0, 3.0, other.shape[0])  # A3 elsewhere
    _, _, out = _run(q_deg, other, stop_on_fault=False)
    assert max(r for _, _, r, _ in out) > 2.0
