"""A robot that writes its axes with two decimals: followed through the path, and a drift or a jump still caught.

The emulator (:mod:`kuka_side`) keeps its own figures exact and rounds
``AIPos``/``ASPos`` only in the telegram, as PyPI ``rsipi``'s EchoServer
does (``"%.2f"``); a KR 10 writes four decimals.  The server allows one step
of the robot's last decimal in every comparison with what it reports
(:mod:`flexpath.cell.rsi.step`, *The robot's resolution*).
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from flexpath.conventions import CYCLE_S, RAD_TO_DEG
from flexpath.cell.rsi import READINGS, RsiServer, StreamPlan, parse_config
from flexpath.cell.rsi.step import RESYNC_DEG

import kuka_side
from rsi_files import EXAMPLE
from rsi_fixtures import learned_controller, make_path, robot

LEAD, TAIL = 5, 12
DECIMALS = 2


def cfg(*, delay: bool = True):
    text = EXAMPLE if delay else EXAMPLE.replace('<ELEMENT TAG="DEF_Delay" TYPE="LONG" INDX="INTERNAL" />', "")
    return parse_config(text, source="test config")


@functools.lru_cache(maxsize=None)
def plan(stream: str) -> StreamPlan:
    params, model = robot()
    return StreamPlan.build(make_path(CYCLE_S), learned_controller(CYCLE_S), joint_limits=params.limits,
                            stream=stream, kinematics=model)


def program(p: StreamPlan) -> np.ndarray:
    """The robot's setpoints (deg): rest, the path (corrections stream) or the start pose (path stream), rest."""
    q = p.path.q * RAD_TO_DEG
    if p.stream == "path":
        return np.repeat(q[:1], LEAD + p.n + TAIL, axis=0)
    return np.vstack([np.repeat(q[:1], LEAD, axis=0), q, np.repeat(q[-1:], TAIL, axis=0)])


def serve(p: StreamPlan, *, correction: str, aspos: str, decimals: int = DECIMALS, offset=None, delay=True):
    with RsiServer(cfg(delay=delay), p, correction=correction, bind=("127.0.0.1", 0), trigger="Digin",
                   model=robot()[1]) as srv:
        run = kuka_side.run(srv, program(p), correction=correction, holdon=True, aspos=aspos,
                            trigger_cycle=LEAD, aspos_offset=offset, decimals=decimals)
        res = srv._result("finished", "")
        st = srv.step_state
    return res, run, st


@pytest.mark.parametrize("stream", ["path", "corrections"])
@pytest.mark.parametrize("correction", ["relative", "absolute"])
@pytest.mark.parametrize("aspos", ["applied", "setpoint"])
def test_a_robot_that_rounds_its_axes_to_two_decimals_is_followed_through_the_path(stream, correction, aspos):
    """(Refused with path_mismatch in the path stream before: ASPos = start + A off by up to 0.005° > 0.002°.)"""
    p = plan(stream)
    res, run, st = serve(p, correction=correction, aspos=aspos)
    assert not res.faults and res.complete, res.faults[:1]
    np.testing.assert_allclose(run.applied[LEAD:LEAD + p.n], p.total_deg, atol=1e-9)  # the robot ran the plan
    assert res.record.meta["aspos_reading"] == (READINGS[2] if aspos == "applied" else READINGS[1])
    # the record's command is the robot's, to its resolution (ASPos less the correction where it includes it)
    np.testing.assert_allclose(res.record.q_command * RAD_TO_DEG, run.command[LEAD:LEAD + p.n], atol=0.005 + 1e-9)
    assert st.decimals == DECIMALS and st.resolution_deg == pytest.approx(0.01)


def test_a_kr10s_four_decimals_are_counted_at_the_first_telegram_only():
    p = plan("path")
    asked = []
    with RsiServer(cfg(), p, correction="relative", bind=("127.0.0.1", 0), trigger="Digin") as srv:
        parse = srv.parser.parse
        srv.parser.parse = lambda data, decimals=True: asked.append(decimals) or parse(data, decimals)
        kuka_side.run(srv, program(p), correction="relative", holdon=True, aspos="applied", trigger_cycle=LEAD)
        res, st = srv._result("finished", ""), srv.step_state
    assert not res.faults and res.complete
    assert st.decimals == 4 and st.resolution_deg < RESYNC_DEG <= p.limits.start_tolerance_deg
    assert asked[0] and not any(asked[1:])  # four decimals are below every tolerance: counted no further


@pytest.mark.parametrize("values, decimals", [
    (("-12.35", "100.00", "0.5", "7", "1", "2"), 2),  # the most any value shows ("0.5" dropped a zero)
    (("-12.3456", "100.0000", "0.0000", "7.0000", "1.0000", "2.0000"), 4),
    (("0", "-80", "100", "0", "60", "0"), -1),  # integers tell nothing
    (("1.5e-3", "1.0E+01", "0.1", "0.1", "0.1", "0.1"), 4),  # the exponent counts: 1.5e-3 is 15·10^-4
])
def test_the_parser_counts_the_decimals_of_the_positions_on_either_path(values, decimals):
    from flexpath.cell.rsi.protocol import TelegramParser, rob_layout

    layout = rob_layout(cfg())
    a0, a1 = layout.span("AIPos")
    parser = TelegramParser(layout, decimals_of=range(a0, a1))
    body = " ".join(f'{a}="{v}"' for a, v in zip(kuka_side.AXES, values))
    cart = 'X="500.0" Y="0.0" Z="800.0" A="0.0" B="90.0" C="0.0"'
    fast = (f'<Rob TYPE="KUKA"><RIst {cart}/><RSol {cart}/><AIPos {body}/><ASPos {body}/><Delay D="0"/>'
            f'<Digin>0</Digin><IPOC>12</IPOC></Rob>').encode()
    general = fast.replace(b'TYPE="KUKA"', b'Type="KUKA"')  # as rsipi's EchoServer writes it: the general path
    for data in (fast, general):
        tg = parser.parse(data)
        assert tg.error is None and tg.decimals == decimals
        assert parser.parse(data, False).decimals == -1


def _offset(kind: str, n: int) -> np.ndarray:
    """ASPos off the robot's own figure: a drift of 0.03 °/s on A3 from k = 50, or a 0.05° jump of A1 at k = 150."""
    off = np.zeros((n, 6))
    m = np.arange(n) - LEAD  # path sample of each cycle
    if kind == "jump":
        off[m >= 150, 0] = 0.05
    else:
        off[:, 2] = 0.03 * CYCLE_S * np.clip(m - 50, 0, None)
    return off


@pytest.mark.parametrize("kind", ["drift", "jump"])
@pytest.mark.parametrize("correction, delay", [("relative", True), ("absolute", True), ("absolute", False)])
def test_with_two_decimals_a_drift_or_a_jump_is_still_caught(kind, correction, delay):
    """Path stream, ASPos = start + A: one step (0.01°) is allowed, a 0.05° jump or 0.03 °/s drift is not
    (without Delay neither is taken for a lost reply; relative corrections need Delay)."""
    p = plan("path")
    res, run, _ = serve(p, correction=correction, aspos="applied", offset=_offset(kind, LEAD + p.n + TAIL),
                        delay=delay)
    fault = res.faults[0]
    assert fault["kind"] == "path_mismatch" and not res.complete, fault
    if kind == "jump":
        assert fault["k"] == 150, fault
    else:  # 0.01° ± the rounding's 0.005° of drift at 0.03 °/s: 0.17–0.5 s after it starts
        t = (fault["k"] - 50) * CYCLE_S
        assert 0.15 <= t <= 0.55, fault
    assert res.counters["applied_resync"] == 0  # not taken for a lost reply
    n_fade = int(round(p.limits.fade_s / p.cycle_s))
    after = run.applied[LEAD + fault["k"] + n_fade + 2:]
    assert np.all(np.abs(after - after[0]) < 1e-9)  # the fade ends on the stiff path and holds there
