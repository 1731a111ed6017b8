"""A small KUKA-side RSI emulator for tests, written apart from flexpath's own robot side.

It plays the controller the way public third-party emulators of the KUKA
side do (ROS-Industrial's ``kuka_rsi_simulator`` was the model, nothing of
it is copied): the robot owns ``IPOC`` (``+cycle_ms`` each cycle), sends
``<Rob>`` with ``RIst``, ``RSol``, ``AIPos``, ``ASPos``, ``Delay`` (the count of
late replies so far) and ``Digin``, reads ``<Sen>`` with ``xml.etree``, and
applies the ``AK`` correction to its command — ideal axes: ``AIPos`` of the
next cycle is this cycle's command.  A lost reply follows ``HOLDON``.
``ASPos`` is either the programmed setpoint or, as some controllers report
it, the setpoint with the correction applied so far.  The axes go out with
four decimals, as a KR 10 writes them, or ``decimals`` (the robot keeps its
own figures exact; only the telegram rounds).

Nothing here uses flexpath's telegram builder, parser or twin; it drives
:meth:`flexpath.cell.rsi.RsiServer.handle` in-process (no socket), so a test can
lose any reply it wants.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

AXES = ("A1", "A2", "A3", "A4", "A5", "A6")
ADDR = ("127.0.0.1", 49152)


@dataclass
class KukaRun:
    """What the emulated robot did, per cycle (degrees)."""

    ipoc: np.ndarray
    setpoint: np.ndarray  # (M, 6) programmed
    applied: np.ndarray  # (M, 6) total correction in effect that cycle
    command: np.ndarray  # (M, 6) setpoint + applied
    lost: np.ndarray  # (M,) bool: no reply in time that cycle
    trigger_cycle: int


def _attrs(values, decimals: int = 4) -> str:
    return " ".join(f'{a}="{v:.{decimals}f}"' for a, v in zip(AXES, values))


def telegram(aipos, aspos, delay: int, digin: int, ipoc: int, decimals: int = 4) -> bytes:
    """The robot's telegram for the example config's SEND list (axes with ``decimals`` decimals)."""
    cart = 'X="500.0" Y="0.0" Z="800.0" A="0.0" B="90.0" C="0.0"'
    return (f'<Rob TYPE="KUKA"><RIst {cart}/><RSol {cart}/><AIPos {_attrs(aipos, decimals)}/>'
            f'<ASPos {_attrs(aspos, decimals)}/><Delay D="{delay}"/><Digin>{digin}</Digin>'
            f'<IPOC>{ipoc}</IPOC></Rob>').encode()


def read_reply(data: bytes, ipoc: int) -> np.ndarray:
    root = ET.fromstring(data)
    assert root.tag == "Sen" and root.find("IPOC").text.strip() == str(ipoc)
    ak = root.find("AK").attrib
    return np.array([float(ak[a]) for a in AXES])


def run(server, setpoints_deg: np.ndarray, *, correction: str, holdon: bool, aspos: str = "setpoint",
        cycle_ms: int = 12, trigger_cycle: int = 5, lost=(), aspos_offset: np.ndarray | None = None,
        ipoc0: int = 4_000_000, decimals: int = 4) -> KukaRun:
    """Run the program ``setpoints_deg`` (M, 6) against ``server``; lose the replies of cycles ``lost``.

    ``Digin`` is raised from ``trigger_cycle`` on; ``aspos_offset`` (M, 6) is
    added to ``ASPos`` (a robot on another path, jumping or drifting);
    ``AIPos`` and ``ASPos`` are written with ``decimals`` decimals.
    """
    sp = np.asarray(setpoints_deg, float)
    M = sp.shape[0]
    lost = set(lost)
    applied = np.zeros(6)
    last_in = np.zeros(6)  # the last correction value received (total or increment)
    late = 0
    cmd = sp[0].copy()
    out_a = np.zeros((M, 6))
    out_c = np.zeros((M, 6))
    lost_log = np.zeros(M, bool)
    ipocs = ipoc0 + cycle_ms * np.arange(M)
    for k in range(M):
        ipoc = int(ipocs[k])
        shown = sp[k] + (applied if aspos == "applied" else 0.0)
        if aspos_offset is not None:
            shown = shown + aspos_offset[k]
        reply = server.handle(telegram(cmd, shown, late, int(k >= trigger_cycle), ipoc, decimals), ADDR)
        if reply is None or k in lost:
            late += 1
            lost_log[k] = True
            value = last_in if holdon else np.zeros(6)
        else:
            value = read_reply(reply, ipoc)
            last_in = value
        applied = applied + value if correction == "relative" else value.copy()
        cmd = sp[k] + applied
        out_a[k], out_c[k] = applied, cmd
    return KukaRun(ipoc=ipocs, setpoint=sp, applied=out_a, command=out_c, lost=lost_log,
                   trigger_cycle=trigger_cycle)
