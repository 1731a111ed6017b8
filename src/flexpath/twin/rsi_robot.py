"""The digital twin behind an RSI endpoint: the robot's side of the link, on loopback.

:class:`RsiRobot` plays a KUKA controller running RSI: it owns the IPOC
clock (milliseconds, ``+T`` every telegram), sends ``<Rob TYPE="KUKA">``
with the elements its Ethernet config's SEND list names, reads the
``<Sen>`` replies, applies the axis corrections to the commands of the
elastic twin (:class:`flexpath.twin.dynamics.ElasticTwin`, one ``step``
per cycle) and breaks off like RSI does.  The whole loop — twin robot ↔
flexpath sensor server — runs on one machine and in CI.

The robot's KRL program (``program``)
-------------------------------------
``"follow"``
    Rests at the path's start for ``lead_in_cycles``, then runs the path
    (its setpoint ``ASPos(k) = q_d(k − lead_in)``) and rests at its end for
    ``tail_cycles``; the trigger input is raised at the first path sample
    (for ``rsi serve --stream corrections``).
``"hold"``
    Stands at the start pose the whole run (``RSI_MOVECORR`` without own
    motion, for ``rsi serve --stream path``); the trigger is raised after
    ``lead_in_cycles``.

Per cycle ``k``: the telegram carries ``AIPos`` = the twin's encoder
reading at ``t_k`` (motor side, with the gravity deflection of the
mastering, exactly what :func:`flexpath.twin.dynamics.simulate` records as
``q_motor``), ``ASPos`` = the setpoint (``aspos="setpoint"``, KUKA's
documented reading) or the setpoint plus the correction applied the cycle
before (``aspos="applied"``, what some controllers report), ``RIst``/``RSol`` = the nominal
forward kinematics of those (mm; ``A, B, C`` = Z-Y-X Euler angles, degrees),
``Delay`` = late replies so far, ``MACur`` = motor torque in % of its limit,
the trigger input, zeros for everything else; then the twin steps with
``q_cmd(k) = ASPos(k) + C(k)``.

What the robot side enforces (as a KRC with RSI would)
------------------------------------------------------
* **Timing** — a reply must carry this cycle's IPOC and arrive in time:
  real time (``realtime=True``): within ¾ of the cycle after the telegram
  is sent (the remaining quarter is the twin's own work; a cycle the twin
  itself starts late, on a non-real-time OS, is counted as ``overrun`` and
  the schedule re-anchored, never blamed on the sensor); lock-step: within
  ``reply_timeout_s`` (replies slower than one cycle are counted as
  ``slow`` but not as late, so that CI load cannot make tests flaky).
  Late, missing or invalid replies (malformed, wrong ``Type``, missing or
  non-numeric corrections) are counted — **cumulatively** (the total since
  RSI started, never reset by a reply in time), like the robot's ``Delay``
  counter — and past the config's Timeout budget (:attr:`RsiConfig.timeout_cycles`,
  default 100) RSI breaks off and the robot stops (status ``"timeout"``).
  Why total, not consecutive: the RSI 3.x/4.x ETHERNET object documents
  ``Timeout`` as the number of late packets after which RSI stops, with a
  counter that a late reply increments (ROS-Industrial
  ``kuka_experimental``, ``kuka_rsi_hw_interface/krl/KR_C4/README.md``); a
  KR C4 answered every cycle with ``Timeout`` 10000 still stopped with
  ``RSITimeout`` after minutes of occasional late replies (its issue #201),
  which only a total count explains; and ROS-Industrial's
  ``kuka_rsi_simulator`` reports a ``Delay`` that only grows.  (The older
  Ethernet RSI XML 1.x of the KR C2 had separate limits for consecutive
  late packets and for their percentage; it is not modelled.)
  For a late cycle the correction elements follow ``HOLDON``: 1 repeats the
  last value (in relative mode: the last *increment*), 0 (or absent) sends 0.
* **Correction limits** — AXISCORR ``LowerLimA``/``UpperLimA`` clamp the
  total correction; beyond AXISCORRMON ``MaxA`` the robot stops
  (``"correction_limit"``).  Taken from the RSI context if the config has
  one, else ±90° (KUKA's template values).
* **Joints** — a command outside the joint range stops the robot
  (``"joint_limit"``), one faster than the joint's maximum speed too
  (``"speed_limit"``).
"""

from __future__ import annotations

import logging
import math
import socket
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from flexpath import __version__
from flexpath.cell.rsi.config import AXES, RsiConfig, RsiConfigError
from flexpath.cell.rsi.protocol import RECV_BUFFER_BYTES, TelegramParser, build_telegram, rob_layout, sen_layout
from flexpath.cell.rsi.server import CORRECTIONS
from flexpath.conventions import DEG_TO_RAD, N_JOINTS, RAD_TO_DEG
from flexpath.paths.path import Path
from flexpath.records import Record
from flexpath.robot.model import RobotModel
from flexpath.robot.params import RobotParams, load_robot
from flexpath.twin.dynamics import ElasticTwin
from flexpath.twin.plant import static_arm_registration

logger = logging.getLogger(__name__)

__all__ = ["RsiRobot", "RobotRunResult", "PROGRAMS", "ASPOS_READINGS", "DEFAULT_TWIN_CORRECTION_DEG",
           "kuka_abc_deg"]

PROGRAMS: tuple[str, ...] = ("follow", "hold")

#: What the twin's ``ASPos`` reports: the programmed setpoint, or setpoint + the applied correction.
ASPOS_READINGS: tuple[str, ...] = ("setpoint", "applied")

#: The twin's correction limits when no RSI context gives them (KUKA template values), degrees.
DEFAULT_TWIN_CORRECTION_DEG: float = 90.0


def kuka_abc_deg(R: np.ndarray) -> tuple[float, float, float]:
    """KUKA ``A, B, C`` of a rotation matrix: ``R = Rz(A)·Ry(B)·Rx(C)``, degrees."""
    a = math.atan2(R[1, 0], R[0, 0])
    b = math.atan2(-R[2, 0], math.hypot(R[0, 0], R[1, 0]))
    c = math.atan2(R[2, 1], R[2, 2])
    return a * RAD_TO_DEG, b * RAD_TO_DEG, c * RAD_TO_DEG


class _IdealAxes:
    """A stand-in for the twin without dynamics: the motors reach each command one cycle later."""

    def __init__(self) -> None:
        self.q = np.zeros(N_JOINTS)
        self.tau = np.zeros(N_JOINTS)
        self.tau_max = np.ones(N_JOINTS)

    def reset(self, q: np.ndarray) -> None:
        self.q = np.array(q, float)

    def read(self) -> np.ndarray:
        return self.q.copy()

    def step(self, q_c: np.ndarray) -> None:
        self.q = np.array(q_c, float)


@dataclass(frozen=True)
class RobotRunResult:
    """What the twin robot did (the truth a real robot would not tell).

    Attributes
    ----------
    status : str
        ``"finished"``, ``"timeout"``, ``"correction_limit"``,
        ``"joint_limit"``, ``"speed_limit"``, ``"interrupted"``.
    message : str
    cycles : int
        Cycles run (telegrams sent and stepped).
    counters : dict
        ``late`` (late, missing or invalid replies, what the budget counts),
        ``missing``, ``invalid``, ``stale`` (replies with an old IPOC),
        ``slow`` (lock-step replies slower than one cycle), ``foreign``,
        ``clamped`` (cycles where AXISCORR clamped), ``overrun`` (real time:
        cycles the twin itself started more than a quarter cycle late).
    ipoc : (M,) ndarray
    reply_ns : (M,) ndarray
        Send → reply time, ns; -1 where no valid reply came.
    setpoint, correction, q_command, q_motor, q_arm : (M, 6) ndarray
        The program's setpoint ``ASPos``, the total correction applied, the
        command stepped, the encoder reading at ``t_k`` and the true arm
        angles at ``t_k``, rad.
    x_motor, x_arm : (M, 3) ndarray
        Nominal fk of ``q_motor`` and true fk of ``q_arm``, m.
    path_start : int
        Cycle of the first path sample (the trigger cycle).
    cycle_s : float
    meta : dict
    """

    status: str
    message: str
    cycles: int
    counters: dict[str, int]
    ipoc: np.ndarray
    reply_ns: np.ndarray
    setpoint: np.ndarray
    correction: np.ndarray
    q_command: np.ndarray
    q_motor: np.ndarray
    q_arm: np.ndarray
    x_motor: np.ndarray
    x_arm: np.ndarray
    path_start: int
    cycle_s: float
    meta: dict = field(default_factory=dict)

    def timing(self) -> dict[str, Any]:
        """Reply time statistics (µs) and counts of late and slow replies."""
        ok = self.reply_ns >= 0
        us = self.reply_ns[ok] / 1e3
        out: dict[str, Any] = {"n": int(ok.sum()), "late": int(self.counters["late"]),
                               "slow": int(self.counters["slow"]), "cycle_us": self.cycle_s * 1e6}
        if us.size:
            out.update(p50_us=float(np.percentile(us, 50)), p99_us=float(np.percentile(us, 99)),
                       max_us=float(us.max()), over_cycle=int((us > self.cycle_s * 1e6).sum()))
        return out

    def record(self, path: Path, *, start: int | None = None) -> Record:
        """The cycles of ``path`` as a :class:`Record` with the twin's truth (``q_arm``, ``x_arm``).

        Parameters
        ----------
        path : Path
            The desired path (``q_desired``, ``x_desired``).
        start : int, optional
            Cycle of the path's first sample; default :attr:`path_start`.

        Raises
        ------
        ValueError
            If the run ended before the path did.
        """
        s = self.path_start if start is None else int(start)
        e = s + path.n
        if e > self.cycles:
            raise ValueError(f"the robot ran {self.cycles} cycles ({self.status}); the path needs cycles "
                             f"{s}..{e - 1}")
        meta = {**self.meta, "cycle_s": self.cycle_s, "path": path.name, "status": self.status,
                "first_cycle": s}
        return Record(t=np.arange(path.n) * self.cycle_s, q_desired=path.q.copy(),
                      q_command=self.q_command[s:e].copy(), q_motor=self.q_motor[s:e].copy(),
                      x_desired=path.x.copy(), x_motor=self.x_motor[s:e].copy(),
                      q_arm=self.q_arm[s:e].copy(), x_arm=self.x_arm[s:e].copy(), meta=meta)


class RsiRobot:
    """The elastic twin as an RSI robot (see the module docstring).

    Parameters
    ----------
    robot : str or RobotParams
        Robot spec (``"kr6"``, ``"kr6:variant=7"``, a TOML file).
    config : RsiConfig
        The Ethernet config (SEND/RECEIVE tags, ``SENTYPE``, Timeout budget).
    cycle_s : float
        RSI cycle, s (4 or 12 ms).
    rng : numpy.random.Generator
        Scatter of the twin (disturbances, encoder noise).
    path : Path, optional
        The KRL program's path (``follow``) or whose start pose to hold (``hold``).
    program : {"follow", "hold"}
    start_pose : (6,) array_like, optional
        Pose to hold without a path, rad.
    correction : {"absolute", "relative"}
        ``RSI_ON`` mode of the robot's AXISCORR.
    realtime : bool
        Sleep to the cycle (real use); False runs lock-step, as fast as possible.
    reply_timeout_s : float
        Lock-step: how long to wait for a reply before it counts as missing.
    lead_in_cycles, tail_cycles : int
        Cycles at rest before and after the program's motion.
    trigger : str or None
        SEND element raised at the path start: ``"auto"`` (``Digin`` if the
        config has it), ``"Name"``, ``"Name:bit"``, or None.
    ipoc_start : int
        First IPOC, ms.
    bind : (host, port)
        The robot's own address (loopback, any free port by default).
    precision : int
        Decimals the robot sends (the ETHERNET object's ``Precision``).
    dynamics : bool
        False replaces the twin by ideal axes (protocol benchmarks).
    max_correction_deg, correction_lower_deg, correction_upper_deg : optional
        AXISCORRMON / AXISCORR limits when the config has no context; degrees.
    aspos : {"setpoint", "applied"}
        What ``ASPos`` reports: the programmed setpoint, or the setpoint plus
        the correction applied in the cycle before.
    trigger_advance_cycles : int
        Program ``follow``: raise the trigger this many cycles before the
        path's first sample (negative: after it) — a KRL trigger placed
        elsewhere in the program; the server follows the time shift.
    """

    def __init__(self, robot: str | RobotParams, config: RsiConfig, *, cycle_s: float,
                 rng: np.random.Generator, path: Path | None = None, program: str = "follow",
                 start_pose: np.ndarray | None = None, correction: str = "absolute", realtime: bool = False,
                 reply_timeout_s: float = 0.5, lead_in_cycles: int = 25, tail_cycles: int = 25,
                 trigger: str | None = "auto", ipoc_start: int = 10_000, bind: tuple[str, int] = ("127.0.0.1", 0),
                 precision: int = 4, dynamics: bool = True, max_correction_deg=None,
                 correction_lower_deg=None, correction_upper_deg=None, aspos: str = "setpoint",
                 trigger_advance_cycles: int = 0):
        if aspos not in ASPOS_READINGS:
            raise ValueError(f"aspos {aspos!r}: choose one of {', '.join(ASPOS_READINGS)}")
        self.aspos_applied = aspos == "applied"
        if program not in PROGRAMS:
            raise ValueError(f"program {program!r}: choose one of {', '.join(PROGRAMS)}")
        if correction not in CORRECTIONS:
            raise ValueError(f"correction {correction!r}: choose one of {', '.join(CORRECTIONS)}")
        if program == "follow" and path is None:
            raise ValueError("program 'follow' needs the path the KRL program runs (path=...)")
        if path is not None and abs(path.cycle_s - cycle_s) > 1e-12:
            raise ValueError(f"path sampled at {path.cycle_s * 1e3:g} ms, robot cycle {cycle_s * 1e3:g} ms")
        self.params = load_robot(robot)
        self.model = RobotModel.from_params(self.params)
        nominal = self.params.nominal()
        self.nominal_model = self.model if nominal is self.params else RobotModel.from_params(nominal)
        self.limits = self.params.limits
        self.config, self.cycle_s, self.path, self.program = config, cycle_s, path, program
        self.cycle_ms = int(round(cycle_s * 1e3))
        if abs(self.cycle_ms - cycle_s * 1e3) > 1e-9:
            raise ValueError(f"cycle {cycle_s * 1e3:g} ms is not a whole number of milliseconds (IPOC)")
        self.relative = correction == "relative"
        self.correction = correction
        self.realtime = realtime
        self.reply_timeout_s = float(reply_timeout_s)
        self.lead_in, self.tail = int(lead_in_cycles), int(tail_cycles)
        self.trigger_advance = int(trigger_advance_cycles)
        if not 0 <= self.lead_in - self.trigger_advance:
            raise ValueError(f"trigger_advance_cycles {self.trigger_advance} > lead_in_cycles {self.lead_in}: "
                             "the trigger cannot rise before the program starts")
        self.ipoc_start = int(ipoc_start)
        self.precision = int(precision)
        self.twin = (ElasticTwin(self.params, self.model, cycle_s, rng=rng) if dynamics else _IdealAxes())
        if start_pose is not None:
            self.start = np.asarray(start_pose, float)
        elif path is not None:
            self.start = path.q[0].copy()
        else:
            raise ValueError("give a path or a start_pose")
        self.rob = rob_layout(config)
        self.sen = sen_layout(config)
        self.reply_parser = TelegramParser(self.sen)
        corr = config.correction_element
        span = self.sen.span(corr)
        attrs = [a for n, a in self.sen.fields if n == corr]
        self._corr_span = span
        self._corr_perm = [attrs.index(a) for a in AXES]  # A_j is value attrs.index(A_j) of the element
        holdon = {el.attr: bool(el.holdon) for el in config.receive if not el.internal and el.name == corr}
        self.holdon = np.array([holdon.get(a, False) for a in AXES])
        self.budget = int(config.timeout_cycles)
        self._trigger_field, self._trigger_value = self._resolve_trigger(trigger)
        ctx = config.context
        self.corr_max = self._axis_limit(ctx.max_deg if ctx else None, max_correction_deg, DEFAULT_TWIN_CORRECTION_DEG)
        self.corr_upper = self._axis_limit(ctx.upper_deg if ctx else None, correction_upper_deg,
                                           DEFAULT_TWIN_CORRECTION_DEG)
        lower = self._axis_limit(ctx.lower_deg if ctx else None, correction_lower_deg, -DEFAULT_TWIN_CORRECTION_DEG)
        self.corr_lower = lower
        self.sock = socket.socket(socket.AF_INET6 if ":" in bind[0] else socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(bind)
        self.address = self.sock.getsockname()[:2]
        self._tau_max = np.asarray(getattr(self.twin, "tau_max", np.ones(N_JOINTS)), float)

    @staticmethod
    def _axis_limit(ctx_value, arg, default) -> np.ndarray:
        if ctx_value is not None:
            return np.asarray(ctx_value, float)
        if arg is not None:
            return np.broadcast_to(np.asarray(arg, float), (N_JOINTS,)).copy()
        return np.full(N_JOINTS, float(default))

    def _resolve_trigger(self, spec: str | None) -> tuple[tuple[str, str | None] | None, int]:
        fields = self.rob.fields
        if spec == "auto":
            return ((("Digin", None), 1) if ("Digin", None) in fields else (None, 0))
        if spec is None:
            return None, 0
        name, _, bit = spec.partition(":")
        el, _, attr = name.partition(".")
        f = (el, attr or None)
        if f not in fields:
            raise RsiConfigError(f"robot trigger {spec!r}: the SEND list has no {name}")
        return f, (1 << (int(bit) - 1)) if bit else 1

    # ------------------------------------------------------------ the program
    def _setpoint(self, k: int) -> np.ndarray:
        if self.program == "hold" or self.path is None:
            return self.start
        i = min(max(k - self.lead_in, 0), self.path.n - 1)
        return self.path.q[i]

    def default_cycles(self) -> int:
        """Cycles of the whole program: lead-in + path + tail."""
        n = self.path.n if self.path is not None else 0
        return self.lead_in + n + self.tail

    def _telegram(self, k: int, q_meas: np.ndarray, sp: np.ndarray, late: int, ipoc: int) -> bytes:
        values: dict[str, Any] = {}
        for name, attrs, typ in self.rob.groups:
            if typ == "?":
                continue
            if name == "AIPos":
                values[name] = q_meas * RAD_TO_DEG
            elif name == "ASPos":
                values[name] = sp * RAD_TO_DEG
            elif name in ("RIst", "RSol"):
                x, R = self.nominal_model.fk(q_meas if name == "RIst" else sp)
                values[name] = [*(x * 1e3), *kuka_abc_deg(R)]
            elif name == "Delay":
                values[name] = [late]
            elif name == "MACur":
                values[name] = np.asarray(self.twin.tau, float) / self._tau_max * 100.0
            elif attrs:
                values[name] = [self._input(name, a, k) for a in attrs]
            else:
                values[name] = "" if typ == "STRING" else self._input(name, None, k)
        return build_telegram(self.rob, values, ipoc, precision=self.precision)

    def _input(self, name: str, attr: str | None, k: int) -> int:
        if self._trigger_field == (name, attr) and k >= self.lead_in - self.trigger_advance:
            return self._trigger_value
        return 0

    # ----------------------------------------------------------------- the loop
    def run(self, server: tuple[str, int], *, max_cycles: int | None = None) -> RobotRunResult:
        """Run the program against the sensor at ``server`` until done or broken off.

        Parameters
        ----------
        server : (host, port)
            Where the sensor listens (the config's IP_NUMBER:PORT on a real cell).
        max_cycles : int, optional
            Default :meth:`default_cycles`.

        Returns
        -------
        RobotRunResult
        """
        M = int(max_cycles if max_cycles is not None else self.default_cycles())
        if M < 1:
            raise ValueError("nothing to run: give max_cycles or a path")
        server = (socket.gethostbyname(server[0]) if ":" not in server[0] else server[0], int(server[1]))
        st = _LoopState(self, server)
        logs = _RunLogs(M)
        self.twin.reset(self.start)
        st.prev_cmd = self.start.copy()
        status, message = "finished", f"ran {M} cycles"
        st.t_origin = st.clock()
        k = 0
        try:
            for k in range(M):
                stop = self._cycle(k, st, logs)
                if stop is not None:
                    status, message = stop
                    break
            else:
                k = M
        except KeyboardInterrupt:  # keep what was recorded
            status, message = "interrupted", f"interrupted (Ctrl-C) at cycle {k}"
        if status != "finished":
            logger.warning("twin robot: %s", message)
        return self._result(status, message, k, st.counters, logs)

    def _cycle(self, k: int, st: _LoopState, logs: _RunLogs) -> tuple[str, str] | None:
        """One cycle: telegram out, reply in, correction limited, twin stepped; ``(status, message)`` on a stop."""
        ipoc = self.ipoc_start + k * self.cycle_ms
        sp = self._setpoint(k)
        q_meas = self.twin.read()
        sp_out = sp + st.total * DEG_TO_RAD if self.aspos_applied else sp
        pkt = self._telegram(k, q_meas, sp_out, st.counters["late"], ipoc)
        t_send, deadline = self._send_time(k, st)
        st.sock.sendto(pkt, st.server)
        got = self._await_reply(k, st, logs, str(ipoc).encode(), t_send, deadline)
        if got is None:
            return "timeout", (f"RSI broke off at cycle {k} (IPOC {ipoc}): {st.counters['late']} late or missing "
                               f"replies exceed the Timeout budget of {self.budget}")
        stop = self._apply_correction(k, got, st)
        if stop is not None:
            return stop
        q_cmd = sp + st.total * DEG_TO_RAD
        stop = self._check_command(k, q_cmd, st)
        if stop is not None:
            return stop
        logs.ipocs[k] = ipoc
        logs.sp[k] = sp
        logs.corr[k] = st.total * DEG_TO_RAD
        logs.cmd[k] = q_cmd
        logs.qm[k] = q_meas
        logs.qa[k] = self.twin.q
        self.twin.step(q_cmd)
        st.prev_cmd = q_cmd
        return None

    def _send_time(self, k: int, st: _LoopState) -> tuple[float, float]:
        """Send instant of cycle ``k`` (real time: slept to, or an overrun counted) and the reply deadline."""
        T = self.cycle_s
        t_send = st.clock()
        if not self.realtime:
            return t_send, t_send + self.reply_timeout_s
        t_cycle = st.t_origin + k * T
        if t_send > t_cycle + 0.25 * T:
            # the twin itself missed its cycle (OS scheduling): count it, re-anchor the clock
            st.counters["overrun"] += 1
            if t_send > t_cycle + T:
                st.t_origin = t_send - k * T
        else:
            _sleep_until(t_cycle)
            t_send = st.clock()
        return t_send, t_send + 0.75 * T

    def _await_reply(self, k: int, st: _LoopState, logs: _RunLogs, ipoc_b: bytes, t_send: float,
                     deadline: float) -> np.ndarray | None:
        """The sensor's correction for this cycle, or the ``HOLDON`` value if none came in time.

        Counts late, missing, invalid, stale, foreign and slow replies; None when
        the late replies exceed the Timeout budget (RSI breaks off).
        """
        counters = st.counters
        got = None
        bad = False
        while True:
            remaining = deadline - st.clock()
            if remaining <= 0:
                break
            st.sock.settimeout(remaining)
            try:
                n, addr = st.sock.recvfrom_into(st.buf)
            except socket.timeout:
                break
            except OSError:  # ICMP "port unreachable" while the server is not up
                continue
            t_reply = st.clock()
            if addr[:2] != st.server:
                counters["foreign"] += 1
                continue
            tg = st.parse(bytes(st.mv[:n]))
            if tg.error is None and tg.ipoc != ipoc_b and tg.ipoc is not None:
                counters["stale"] += 1
                continue
            if tg.error is not None or tg.type != st.sentype or tg.missing or tg.invalid:
                bad = True
                break
            vals = tg.values[st.c0:st.c1]
            got = np.array([vals[i] for i in st.perm])
            logs.reply_ns[k] = int((t_reply - t_send) * 1e9)
            break
        if got is None:
            counters["late"] += 1
            counters["invalid" if bad else "missing"] += 1
            if counters["late"] > self.budget:
                return None
            return np.where(self.holdon, st.last_in, 0.0)
        st.last_in = got
        if logs.reply_ns[k] > self.cycle_s * 1e9:
            counters["slow"] += 1
        return got

    def _apply_correction(self, k: int, got: np.ndarray, st: _LoopState) -> tuple[str, str] | None:
        """Add (relative) or set (absolute) the correction, clamp it to AXISCORR, stop beyond AXISCORRMON."""
        total = st.total + got if self.relative else got.copy()
        clamped = np.clip(total, self.corr_lower, self.corr_upper)
        if np.any(clamped != total):
            st.counters["clamped"] += 1
            total = clamped
        st.total = total
        cmax = self.corr_max
        if np.any(np.abs(total) > cmax):
            j = int(np.argmax(np.abs(total) > cmax))
            return "correction_limit", (f"cycle {k}: total correction {AXES[j]} = {total[j]:.3f}° beyond the limit "
                                        f"{cmax[j]:g}° (AXISCORRMON): robot stopped")
        return None

    def _check_command(self, k: int, q_cmd: np.ndarray, st: _LoopState) -> tuple[str, str] | None:
        """Stop on a command outside the joint range or a step faster than the joint's speed limit."""
        jl, ju = st.jl, st.ju
        if np.any((q_cmd < jl) | (q_cmd > ju)):
            j = int(np.argmax((q_cmd < jl) | (q_cmd > ju)))
            return "joint_limit", (f"cycle {k}: command {AXES[j]} = {q_cmd[j] * RAD_TO_DEG:.3f}° "
                                   "outside the joint range: robot stopped")
        prev_cmd, vmax = st.prev_cmd, st.vmax
        if np.any(np.abs(q_cmd - prev_cmd) > vmax):
            j = int(np.argmax(np.abs(q_cmd - prev_cmd) > vmax))
            return "speed_limit", (f"cycle {k}: command step {AXES[j]} = {(q_cmd[j] - prev_cmd[j]) * RAD_TO_DEG:.4f}° "
                                   f"exceeds the maximum joint speed: robot stopped")
        return None

    def _result(self, status: str, message: str, m: int, counters: dict[str, int],
                logs: _RunLogs) -> RobotRunResult:
        """The first ``m`` cycles as a :class:`RobotRunResult`, with the TCPs of the encoders and of the arm."""
        x_motor = self.nominal_model.fk_many(logs.qm[:m]) if m else np.zeros((0, 3))
        x_arm = np.zeros((0, 3))
        if m:  # the true TCP in the registered frame, as TwinPlant records it
            R, p = static_arm_registration(self.params, self.model, self.nominal_model, self.cycle_s)
            x_arm = self.model.fk_many(logs.qa[:m]) @ R.T + p
        meta = {"source": "twin-rsi", "robot": self.params.name, "correction": self.correction,
                "aspos": "applied" if self.aspos_applied else "setpoint",
                "x_arm_frame": "true TCP registered to the encoder frame over static poses",
                "program": self.program, "realtime": self.realtime, "timeout_budget": self.budget,
                "counters": dict(counters), "flexpath_version": __version__}
        return RobotRunResult(status=status, message=message, cycles=m, counters=counters,
                              ipoc=logs.ipocs[:m], reply_ns=logs.reply_ns[:m], setpoint=logs.sp[:m],
                              correction=logs.corr[:m], q_command=logs.cmd[:m], q_motor=logs.qm[:m],
                              q_arm=logs.qa[:m], x_motor=x_motor, x_arm=x_arm,
                              path_start=self.lead_in, cycle_s=self.cycle_s, meta=meta)

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> "RsiRobot":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


#: The counters of a run (see :class:`RobotRunResult`).
_COUNTERS: tuple[str, ...] = ("late", "missing", "invalid", "stale", "slow", "foreign", "clamped", "overrun")


class _LoopState:
    """What one run of :meth:`RsiRobot.run` carries from cycle to cycle, and what it precomputes."""

    def __init__(self, robot: RsiRobot, server: tuple[str, int]) -> None:
        self.server = server
        self.sock = robot.sock
        self.buf = bytearray(RECV_BUFFER_BYTES)
        self.mv = memoryview(self.buf)
        self.parse = robot.reply_parser.parse
        self.sentype = robot.config.sentype.encode()
        self.c0, self.c1 = robot._corr_span
        self.perm = robot._corr_perm
        self.jl = np.asarray(robot.limits.lower, float)
        self.ju = np.asarray(robot.limits.upper, float)
        self.vmax = np.asarray(robot.limits.max_speed, float) * robot.cycle_s * (1 + 1e-3) + 1e-9
        self.clock = time.perf_counter
        self.counters: dict[str, int] = dict.fromkeys(_COUNTERS, 0)
        self.total = np.zeros(N_JOINTS)  # degrees
        self.last_in = np.zeros(N_JOINTS)
        self.prev_cmd = np.zeros(N_JOINTS)
        self.t_origin = 0.0


class _RunLogs:
    """Per-cycle logs of a run: IPOC, reply time (ns, -1 = none), setpoint, correction, command, q_motor, q_arm."""

    def __init__(self, M: int) -> None:
        self.ipocs = np.zeros(M, np.int64)
        self.reply_ns = np.full(M, -1, np.int64)
        self.sp = np.zeros((M, N_JOINTS))
        self.corr = np.zeros((M, N_JOINTS))
        self.cmd = np.zeros((M, N_JOINTS))
        self.qm = np.zeros((M, N_JOINTS))
        self.qa = np.zeros((M, N_JOINTS))


def _sleep_until(t: float) -> None:
    """Sleep until ``perf_counter() >= t``: coarse sleep, then a short spin (< 0.3 ms)."""
    while True:
        dt = t - time.perf_counter()
        if dt <= 0:
            return
        if dt > 3e-4:
            time.sleep(dt - 2.5e-4)
