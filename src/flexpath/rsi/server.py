"""The RSI sensor server: answers every ``<Rob>`` telegram with bounded axis corrections.

Two streams (``stream``)
------------------------
``"corrections"``
    The robot's own KRL program runs the path; flexpath superposes the
    learned modification ``m(k) = q_c(k) − q_d(k)`` (Eq. 4 of the paper,
    :class:`~flexpath.learn.feedforward.FeedforwardController`), starting at
    the trigger (a configured digital input, or the first telegram).  Sample
    ``k`` of the path is the one whose telegram carries
    ``IPOC = IPOC_trigger + k · T`` (the robot's clock, so a lost cycle does
    not shift the path).
``"path"``
    The robot waits at the path's start pose (checked against ``AIPos`` —
    and ``ASPos`` if sent — before anything moves) and flexpath streams the
    whole learned command trajectory as corrections from that pose:
    ``C(k) = q_d(k) − q_d(0) + s(k) m(k)``.

In both, the robot's command at cycle ``k`` is ``ASPos(k) + C(k)`` with
``C(k) = s(k) m(k)`` or the line above, and ``s`` is the ramp of
:func:`~flexpath.rsi.safety.ramp_profile`.

Correction modes (``correction``)
---------------------------------
Must match the ``RSI_ON`` / AXISCORR mode of the robot: ``"absolute"``
sends ``C(k)``, ``"relative"`` sends ``C(k) − C(k−1)``.  Both are computed
from the same bounded integer totals (:class:`~flexpath.rsi.safety.CorrectionLimiter`),
so they produce the same motion.  Mixing them up makes the robot integrate
the totals (a runaway): the server's following-error check fades the
stream, and the robot's own command-speed and AXISCORRMON monitoring stop
it (``tests/test_rsi_loop.py`` shows both).

States of the stream
--------------------
``wait`` (zero correction, waiting for the trigger) → ``stream`` →
``done`` (path finished: hold the final total) — or, on any fault,
``fade`` → ``hold`` (see :mod:`flexpath.rsi.safety` for the faults and the
fade).  A refused start (path stream off its start pose) ends the run.

Per-cycle work
--------------
The reply is a precomputed template (:class:`~flexpath.rsi.protocol.ReplyTemplate`);
per telegram the server parses (one regex match, floats only for the
fields it uses), indexes the plan (plain lists, no numpy), runs the integer
limiter on six axes, appends one tuple to the log and formats six numbers:
≈ 15 µs in CPython with warm caches, 30–40 µs when woken from ``recv`` on a
busy machine — measured separately from the socket round trip by
``benchmarks/rsi_latency.py``.  The cyclic garbage collector is paused
while serving.  Datagrams from addresses other than the robot's are
dropped before parsing.

The run record
--------------
Every telegram is logged (IPOC, state, work and handling time, what was
sent); the aligned cycles of the path become a :class:`~flexpath.records.Record`
usable as training data: ``q_desired`` = the path, ``q_command`` = the
robot's total command ``ASPos + C``, ``q_motor`` = ``AIPos``, ``x_motor``
from ``RIst`` (or ``fk(AIPos)``), ``meta`` with the timing statistics,
counters and faults.
"""

from __future__ import annotations

import gc
import logging
import math
import socket
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from .. import __version__
from ..conventions import DEG_TO_RAD, N_JOINTS, RAD_TO_DEG
from ..learn.feedforward import DEFAULT_CORRECTION_LIMIT_RAD, FeedforwardController
from ..paths.path import Path
from ..records import Record
from ..robot.limits import JointLimits
from .config import AXES, RsiConfig, RsiConfigError, RsiContext
from .protocol import (
    MAX_TELEGRAM_BYTES,
    RECV_BUFFER_BYTES,
    Layout,
    ReplyTemplate,
    TelegramParser,
    rob_layout,
    sen_layout,
)
from .safety import CorrectionLimiter, SafetyError, SafetyLimits, check_stream, ramp_profile

logger = logging.getLogger(__name__)

__all__ = [
    "StreamPlan",
    "RsiServer",
    "ServeResult",
    "RsiServerError",
    "COUNTER_KINDS",
    "parse_hostport",
    "parse_trigger",
    "set_realtime_priority",
    "STREAMS",
    "CORRECTIONS",
]

STREAMS: tuple[str, ...] = ("corrections", "path")
CORRECTIONS: tuple[str, ...] = ("relative", "absolute")

#: Every counter a run reports (all start at 0).
COUNTER_KINDS: tuple[str, ...] = (
    "packets", "answered", "oversize", "dtd", "malformed", "no_ipoc", "foreign", "extra_tag",
    "missing_tag", "non_numeric", "ipoc_jump", "ipoc_repeat", "ipoc_backwards", "robot_late",
    "path_mismatch", "following_error", "trigger_released", "start_refused", "clipped_rate",
    "clipped_magnitude", "send_error",
)

_WAIT, _STREAM, _FADE, _HOLD, _DONE = range(5)
_STATE_NAMES = ("wait", "stream", "fade", "hold", "done")
#: Faults that end the stream (each is also a counter).
_FAULTS = frozenset({"missing_tag", "non_numeric", "ipoc_jump", "ipoc_repeat", "ipoc_backwards",
                     "robot_late", "path_mismatch", "following_error", "trigger_released"})
_MAX_FAULT_LOG = 100
#: Telegrams in a row whose IPOC does not advance before the server follows the robot's new clock.
_STALE_RUN_MAX = 3


class RsiServerError(RuntimeError):
    """The server cannot start (socket, configuration); the message says what to change."""


def parse_hostport(text: str, *, default_port: int | None = None) -> tuple[str, int]:
    """``"HOST:PORT"``, ``"HOST"`` or ``":PORT"`` → ``(host, port)``.

    Raises
    ------
    ValueError
        If the port is not 0..65535 or missing without a default.
    """
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = text, ""
    if not port:
        if default_port is None:
            raise ValueError(f"{text!r}: give HOST:PORT")
        return host or "127.0.0.1", int(default_port)
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"{text!r}: port {port!r} is not a number; give HOST:PORT") from None
    if not 0 <= p < 65536:
        raise ValueError(f"{text!r}: port {p} is not 0..65535")
    return host or "127.0.0.1", p


def set_realtime_priority(priority: int) -> bool:
    """Run this process under ``SCHED_FIFO`` at ``priority`` (1–99), if the OS allows it.

    What a sensor PC does for RSI (with a PREEMPT_RT kernel ideally): the
    server sleeps in ``recv`` most of the cycle and is woken first when a
    telegram arrives.  Needs root or ``CAP_SYS_NICE``; returns False (and
    logs why) where it is not possible.
    """
    import os

    if not 1 <= int(priority) <= 99:
        raise ValueError(f"real-time priority {priority} must be 1..99")
    if not hasattr(os, "sched_setscheduler"):
        logger.warning("SCHED_FIFO is not available on this OS; running at normal priority")
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
    except PermissionError:
        logger.warning("no permission for SCHED_FIFO (needs root or CAP_SYS_NICE); running at normal priority")
        return False
    return True


def parse_trigger(spec: str, layout: Layout) -> tuple[int | None, int]:
    """Resolve a trigger spec against the robot's telegram.

    ``"first"`` → start on the first telegram; ``"Digin"`` → when that value
    becomes non-zero; ``"Digin:3"`` → when bit 3 (1-based) of it is set;
    ``"Name.Attr[:bit]"`` for an attribute element.

    Returns
    -------
    (index, mask)
        Index into the telegram's values (None for ``"first"``) and the bit
        mask (0 = any non-zero value).

    Raises
    ------
    RsiConfigError
        If the element is not in the config's SEND list.
    """
    if spec == "first":
        return None, 0
    name, _, bit = spec.partition(":")
    el, _, attr = name.partition(".")
    try:
        idx = layout.index(el, attr or None)
    except KeyError:
        choices = ", ".join(f"{n}{'.' + a if a else ''}" for n, a in layout.fields) or "none"
        raise RsiConfigError(f"trigger {spec!r}: the robot's telegram has no {name} (SEND list: "
                             f"{choices}); add it to the Ethernet config or use --trigger first") from None
    mask = 0
    if bit:
        try:
            b = int(bit)
        except ValueError:
            b = 0
        if not 1 <= b <= 63:
            raise RsiConfigError(f"trigger {spec!r}: bit {bit!r} must be 1..63")
        mask = 1 << (b - 1)
    return idx, mask


# --------------------------------------------------------------------------
# the plan
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class StreamPlan:
    """The whole stream, computed and checked before anything moves.

    Attributes
    ----------
    stream : str
        ``"corrections"`` or ``"path"``.
    path : Path
        The desired path (``q``, ``x`` at the cycle).
    q_command : (N, 6) ndarray
        The learned commands ``q_c`` (Eq. 4), rad.
    ramp : (N,) ndarray
        ``s(k)``.
    base_deg, mod_deg : (N, 6) ndarray
        The two parts of the total correction: ``q_d − q_d(0)`` (path stream,
        zeros otherwise) and ``s·(q_c − q_d)``, degrees.
    total_units : (N, 6) ndarray of int64
        ``C(k) = base + mod`` in units of ``quantum_deg``.
    limits : SafetyLimits
        The bounds (already clamped to the robot's correction limits).
    quantum_deg : float
        ``10^-precision`` degrees.
    controller : dict
        Where the controller came from (``trained_on``, ``n_d``, ``cycle_s``).
    """

    stream: str
    path: Path
    q_command: np.ndarray
    ramp: np.ndarray
    base_deg: np.ndarray
    mod_deg: np.ndarray
    total_units: np.ndarray
    limits: SafetyLimits
    quantum_deg: float
    controller: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return self.path.n

    @property
    def cycle_s(self) -> float:
        return self.path.cycle_s

    @property
    def total_deg(self) -> np.ndarray:
        """``C(k)`` as sent (quantised), degrees (N, 6)."""
        return self.total_units * self.quantum_deg

    def setpoint(self, k: int) -> np.ndarray:
        """The robot's programmed setpoint at sample ``k`` (its ``ASPos``), rad."""
        if self.stream == "path":
            return self.path.q[0]
        return self.path.q[min(max(k, 0), self.n - 1)]

    @classmethod
    def build(cls, path: Path, controller: FeedforwardController, *, joint_limits: JointLimits,
              stream: str = "corrections", limits: SafetyLimits | None = None,
              context: RsiContext | None = None,
              correction_limit_rad: float | Sequence[float] = DEFAULT_CORRECTION_LIMIT_RAD,
              precision: int = 6, kinematics=None) -> "StreamPlan":
        """Plan and check the stream of a learned controller on a path.

        Parameters
        ----------
        path : Path
            Desired path at the robot's cycle (from rest to rest is best: the
            ramps scale the modification near both ends).
        controller : FeedforwardController
            Trained at the same cycle.
        joint_limits : JointLimits
            The robot's position and speed limits.
        stream : {"corrections", "path"}
        limits : SafetyLimits, optional
            Default :meth:`SafetyLimits.for_corrections` or
            :meth:`SafetyLimits.for_path`.
        context : RsiContext, optional
            The robot's RSI context: ``limits`` are clamped to its
            correction limits.
        correction_limit_rad : float or (6,)
            Bound on ``|q_c − q_d|`` passed to the controller (default 5°).
        precision : int
            Decimals of the corrections on the wire.
        kinematics : RobotModel, optional
            Nominal kinematics of the robot type; needed for a controller
            with a lever-arm schedule.

        Raises
        ------
        ControllerError
            The controller's commands leave the joint limits or speeds or
            its correction limit (from :meth:`FeedforwardController.apply`).
        SafetyError
            The stream needs more than the safety limits allow, or the ramped
            commands leave the robot's joint limits or speeds.
        """
        if stream not in STREAMS:
            raise ValueError(f"stream {stream!r}: choose one of {', '.join(STREAMS)}")
        if abs(controller.cycle_s - path.cycle_s) > 1e-9:
            raise SafetyError(f"controller trained at {controller.cycle_s * 1e3:g} ms, path at "
                              f"{path.cycle_s * 1e3:g} ms; use one cycle for both")
        T = path.cycle_s
        qd = path.q
        qc = controller.apply(qd, limits=joint_limits, correction_limit_rad=correction_limit_rad,
                              kinematics=kinematics)
        if limits is None:
            limits = (SafetyLimits.for_corrections() if stream == "corrections"
                      else SafetyLimits.for_path(qd, joint_limits.max_speed))
        limits = limits.within(context)
        quantum = 10.0 ** (-precision)
        s = ramp_profile(path.n, int(round(limits.ramp_s / T)))
        mod = s[:, None] * (qc - qd) * RAD_TO_DEG
        base = (qd - qd[0]) * RAD_TO_DEG if stream == "path" else np.zeros_like(mod)
        units = np.rint((base + mod) / quantum).astype(np.int64)
        check_stream(units * quantum, limits, T, quantum_deg=quantum)
        # the robot's command with the ramped modification: q_d + s·m, within its limits and speeds
        cmd = qd + mod * DEG_TO_RAD
        _check_command(cmd, qd[0], joint_limits, T)
        info = {"cycle_s": controller.cycle_s, "n_d": controller.n_d,
                "trained_on": dict(controller.trained_on), "standard": controller.is_standard}
        for a in (qc, s, base, mod, units):
            a.flags.writeable = False
        return cls(stream=stream, path=path, q_command=qc, ramp=s, base_deg=base, mod_deg=mod,
                   total_units=units, limits=limits, quantum_deg=quantum, controller=info)


def _check_command(cmd: np.ndarray, rest: np.ndarray, lim: JointLimits, T: float) -> None:
    lower, upper = np.asarray(lim.lower, float), np.asarray(lim.upper, float)
    bad = (cmd < lower) | (cmd > upper)
    if bad.any():
        k, j = (int(v) for v in np.argwhere(bad)[0])
        raise SafetyError(f"ramped command at sample {k} (t = {k * T:.3f} s), {AXES[j]}: "
                          f"{cmd[k, j] * RAD_TO_DEG:.3f}° leaves the joint range "
                          f"[{lower[j] * RAD_TO_DEG:.1f}°, {upper[j] * RAD_TO_DEG:.1f}°]")
    speed = np.abs(np.diff(np.vstack([rest[None], cmd]), axis=0)) / T
    bad = speed > np.asarray(lim.max_speed, float) * (1 + 1e-6)
    if bad.any():
        k, j = (int(v) for v in np.argwhere(bad)[0])
        raise SafetyError(f"ramped command at sample {k} (t = {k * T:.3f} s), {AXES[j]}: speed "
                          f"{speed[k, j] * RAD_TO_DEG:.2f} °/s exceeds the joint's "
                          f"{lim.max_speed[j] * RAD_TO_DEG:.1f} °/s; lengthen --ramp-s or plan the path slower")


# --------------------------------------------------------------------------
# the result
# --------------------------------------------------------------------------


def _stats_us(ns: np.ndarray) -> dict[str, float]:
    if ns.size == 0:
        return {"n": 0}
    us = ns.astype(float) / 1e3
    return {"n": int(us.size), "p50_us": float(np.percentile(us, 50)), "p99_us": float(np.percentile(us, 99)),
            "max_us": float(us.max()), "mean_us": float(us.mean())}


@dataclass(frozen=True)
class ServeResult:
    """Outcome of :meth:`RsiServer.run`.

    Attributes
    ----------
    status : str
        ``"finished"`` (the robot stopped sending, or ``max_cycles``),
        ``"refused"`` (start pose check failed), ``"no_robot"`` (no
        telegram within ``start_timeout_s``), ``"stopped"`` (:meth:`RsiServer.stop`)
        or ``"interrupted"`` (Ctrl-C; the record so far is kept).
    message : str
        One line for a human.
    record : Record or None
        The aligned path cycles (None if fewer than 2).
    counters : dict
        Every kind of :data:`COUNTER_KINDS`.
    faults : list of dict
        ``{"kind", "ipoc", "k", "state", "detail"}`` of the first faults.
    timing : dict
        ``work`` (parse → reply built) and ``handle`` (received → sent)
        statistics in µs, ``cycles``.
    log : dict of ndarray
        Per telegram answered: ``ipoc``, ``k``, ``state``, ``work_ns``,
        ``handle_ns``, ``sent_deg`` (what the reply carried, (M, 6)).
    """

    status: str
    message: str
    record: Record | None
    counters: dict[str, int]
    faults: list[dict]
    timing: dict[str, Any]
    log: dict[str, np.ndarray]

    @property
    def complete(self) -> bool:
        """True if the whole path was streamed without a fault."""
        return self.record is not None and bool(self.record.meta.get("complete"))

    def to_dict(self) -> dict[str, Any]:
        return {"status": self.status, "message": self.message, "counters": dict(self.counters),
                "faults": list(self.faults), "timing": dict(self.timing),
                "record_cycles": None if self.record is None else self.record.n,
                "complete": self.complete}


# --------------------------------------------------------------------------
# the server
# --------------------------------------------------------------------------


class RsiServer:
    """The sensor side of RSI on one UDP socket.

    Parameters
    ----------
    config : RsiConfig
        The controller's Ethernet config (tags, ``SENTYPE``, port).
    plan : StreamPlan
        What to stream (checked).
    correction : {"absolute", "relative"}
        The robot's AXISCORR mode.
    bind : (host, port), optional
        Where to listen; default loopback ``("127.0.0.1", config.port)``;
        port 0 picks a free one (see :attr:`address`).  Wildcard addresses
        are refused: bind the RSI interface's own address.
    peer : str, optional
        The robot's address; default: the sender of the first valid
        telegram (then only that host and port are answered).
    trigger : str
        ``"first"``, ``"Digin"``, ``"Digin:3"`` … (:func:`parse_trigger`).
    model : RobotModel, optional
        Nominal model for ``x_motor = fk(AIPos)`` when the robot sends no
        ``RIst``.
    precision : int
        Must equal the plan's (decimals of the corrections).
    static : mapping, optional
        Constant values of the other RECEIVE elements (default 0).
    max_bytes : int
        Datagrams larger than this are refused (``oversize``).
    meta : mapping, optional
        Extra metadata for the record (robot name, controller file …).

    Raises
    ------
    RsiConfigError
        ``ONLYSEND`` is TRUE, the config lacks ``DEF_AIPos`` or an
        axis-correction element, an unknown trigger element.
    RsiServerError
        The socket cannot be bound.
    """

    def __init__(self, config: RsiConfig, plan: StreamPlan, *, correction: str = "absolute",
                 bind: tuple[str, int] | None = None, peer: str | None = None, trigger: str = "first",
                 model=None, precision: int = 6, static: Mapping[str, Any] | None = None,
                 max_bytes: int = MAX_TELEGRAM_BYTES, meta: Mapping[str, Any] | None = None):
        if correction not in CORRECTIONS:
            raise ValueError(f"correction {correction!r}: choose one of {', '.join(CORRECTIONS)}")
        if config.onlysend:
            raise RsiConfigError(f"{config.source}: ONLYSEND is TRUE, so the robot ignores every reply; "
                                 "set <ONLYSEND>FALSE</ONLYSEND> to correct the robot")
        if abs(10.0 ** (-precision) - plan.quantum_deg) > 1e-15:
            raise ValueError(f"precision {precision} differs from the plan's ({plan.quantum_deg:g}°)")
        self.config, self.plan, self.correction = config, plan, correction
        self.relative = correction == "relative"
        self.rob = rob_layout(config)
        if not self.rob.has("AIPos"):
            raise RsiConfigError(f"{config.source}: the SEND list has no DEF_AIPos; flexpath needs the "
                                 "axis positions — add "
                                 "<ELEMENT TAG=\"DEF_AIPos\" TYPE=\"DOUBLE\" INDX=\"INTERNAL\"/>")
        self.template = ReplyTemplate(sen_layout(config), config.correction_element,
                                      precision=precision, static=static)
        _warn_holdon(config, correction)
        self._prec_fmt = 10.0 ** (-precision)
        self.trigger = trigger
        self._trig_idx, self._trig_mask = parse_trigger(trigger, self.rob)
        self._aipos = self.rob.span("AIPos")
        self._aspos = self.rob.span("ASPos")
        self._rist = self.rob.span("RIst")
        self._delay = self.rob.index("Delay", "D") if self.rob.has("Delay") else None
        wanted = [*range(*self._aipos)]
        for sp in (self._aspos, self._rist):
            if sp is not None:
                wanted += range(*sp)
        wanted += [i for i in (self._delay, self._trig_idx) if i is not None]
        self.parser = TelegramParser(self.rob, max_bytes=max_bytes, wanted=wanted)
        if self._rist is None and model is None:
            raise RsiConfigError(f"{config.source}: the SEND list has no DEF_RIst; pass the robot model "
                                 "so that x_motor = fk(AIPos), or add DEF_RIst")
        self.model = model
        self.meta = dict(meta or {})
        self.cycle_s = plan.cycle_s
        self.cycle_ms = int(round(plan.cycle_s * 1e3))
        self.peer_host = peer
        self._peer: tuple | None = None
        host, port = bind if bind is not None else ("127.0.0.1", config.port)
        if host in ("", "0.0.0.0", "::", "*"):
            raise RsiServerError(f"refusing to bind the wildcard address {host!r}: bind the RSI network "
                                 f"interface's own address (the config's IP_NUMBER is {config.ip})")
        if host not in (config.ip, "127.0.0.1", "localhost"):
            logger.warning("binding %s, but the robot sends to IP_NUMBER %s (from %s)", host, config.ip,
                           config.source)
        try:
            fam = socket.AF_INET6 if ":" in host else socket.AF_INET
            self.sock = socket.socket(fam, socket.SOCK_DGRAM)
            self.sock.bind((host, port))
        except OSError as exc:
            raise RsiServerError(f"cannot bind UDP {host}:{port} ({exc}); is another server running, or is "
                                 "the address not on this machine?") from None
        self.address: tuple[str, int] = self.sock.getsockname()[:2]
        self._stop = threading.Event()
        self._reset_state()

    # ------------------------------------------------------------------ state
    def _reset_state(self) -> None:
        plan = self.plan
        self.counters = dict.fromkeys(COUNTER_KINDS, 0)
        self.faults: list[dict] = []
        self.state = _WAIT
        self.limiter = CorrectionLimiter(plan.limits, cycle_s=self.cycle_s, quantum_deg=plan.quantum_deg)
        self._last_ipoc: int | None = None
        self._last_delay: float | None = None
        self._ipoc0 = 0
        self._k = -1
        self._last_reply_total = [0] * N_JOINTS
        self._last_cmd_deg: list[float] | None = None
        self._fade_from: list[int] = [0] * N_JOINTS
        self._fade_sigma = 1.0
        self._fade_kf = 0.0
        self._fade_cycles = max(1, int(round(plan.limits.fade_s / self.cycle_s)))
        self._fade_step = 1.0 / self._fade_cycles
        self._hold: list[int] = [0] * N_JOINTS
        self._refused: str | None = None
        self._stale_run = 0  # consecutive telegrams whose IPOC did not advance
        self._stream_faulted = False
        # plan rows as plain lists: the per-cycle path touches no numpy
        self._units = plan.total_units.tolist()
        self._n = plan.n
        self._tol_path = plan.limits.path_tolerance_deg
        self._tol_follow = plan.limits.following_tolerance_deg
        self._setpoint_deg = (plan.path.q * RAD_TO_DEG).tolist() if plan.stream == "corrections" else None
        self._start_deg = (plan.path.q[0] * RAD_TO_DEG).tolist()
        # per-cycle logs are plain lists (appending a tuple is cheaper than a numpy item write);
        # they become arrays once, in _result
        self._aligned: list[tuple | None] = [None] * plan.n  # k -> (AIPos, ASPos, RIst, C) as received/sent
        self._log_rows: list[tuple] = []  # (ipoc, k, state, *sent) per answered telegram
        self._log_times: dict[int, tuple[int, int]] = {}  # row -> (work_ns, handle_ns)
        self._last_logged_ipoc: int | None = None

    def _fault(self, kind: str, ipoc: int, detail: str = "") -> None:
        self.counters[kind] += 1
        if len(self.faults) < _MAX_FAULT_LOG:
            self.faults.append({"kind": kind, "ipoc": ipoc, "k": self._k, "state": _STATE_NAMES[self.state],
                                "detail": detail})
        if self.state == _STREAM:
            logger.warning("RSI fault %s at k = %d (IPOC %d)%s: fading out", kind, self._k, ipoc,
                           f": {detail}" if detail else "")
            self._stream_faulted = True
            self.state = _FADE
            self._fade_from = list(self.limiter.total)
            self._fade_sigma = 1.0
            self._fade_kf = float(self._k)

    # -------------------------------------------------------------- per packet
    def handle(self, data: bytes, addr: tuple) -> bytes | None:
        """Answer one datagram from ``addr``; None if it must not be answered.

        The whole per-cycle work: address check, parse, state machine,
        limiter, reply.  Never raises on bad input.
        """
        c = self.counters
        c["packets"] += 1
        if self._peer is not None:
            if addr != self._peer:
                c["foreign"] += 1
                return None
        elif self.peer_host is not None and addr[0] != self.peer_host:
            c["foreign"] += 1
            return None
        tg = self.parser.parse(data)
        if tg.error is not None:
            c[tg.error] += 1
            return None
        if self._peer is None:
            self._peer = addr
            logger.info("RSI robot at %s:%d", addr[0], addr[1])
        return self._cycle(tg)

    def _cycle(self, tg) -> bytes:
        c = self.counters
        ipoc_b = tg.ipoc
        ipoc = int(ipoc_b)
        vals = tg.values
        faulty = None
        if tg.extra:
            c["extra_tag"] += 1
        if tg.missing:
            self._fault("missing_tag", ipoc, ", ".join(tg.missing[:4]))
            faulty = "missing_tag"
        if tg.invalid:
            self._fault("non_numeric", ipoc, ", ".join(tg.invalid[:4]))
            faulty = "non_numeric"
        last = self._last_ipoc
        if last is not None:
            d = ipoc - last
            if d != self.cycle_ms:
                if d <= 0:
                    self._fault("ipoc_repeat" if d == 0 else "ipoc_backwards", ipoc, f"{last} → {ipoc}")
                    self._stale_run += 1
                    if self._stale_run <= _STALE_RUN_MAX:
                        return self._repeat(ipoc_b)
                    # the robot's clock restarted: follow the new one (the fault is already fading us out)
                    logger.warning("RSI IPOC restarted at %d (was %d): following the new clock", ipoc, last)
                    faulty = "ipoc_backwards"
                else:
                    self._fault("ipoc_jump", ipoc, f"+{d} ms, expected +{self.cycle_ms} ms")
                    faulty = "ipoc_jump"
        self._stale_run = 0
        self._last_ipoc = ipoc
        if self._delay is not None:
            dv = vals[self._delay]
            if dv == dv:  # not NaN
                if self._last_delay is not None and dv > self._last_delay:
                    self._fault("robot_late", ipoc, f"Delay {self._last_delay:g} → {dv:g}")
                    faulty = "robot_late"
                self._last_delay = dv
        a0, a1 = self._aipos
        aipos = vals[a0:a1]
        aspos = vals[self._aspos[0]:self._aspos[1]] if self._aspos is not None else None

        state = self.state
        if state == _WAIT and faulty is None and self._triggered(vals):
            if self.plan.stream == "path" and not self._start_ok(aipos, aspos, ipoc):
                return self._reply(self.limiter.total, ipoc_b)
            self._ipoc0 = ipoc
            self.state = state = _STREAM
            logger.info("RSI stream starts at IPOC %d", ipoc)
        if state == _WAIT:
            want = self._hold
        else:
            k = (ipoc - self._ipoc0) // self.cycle_ms
            self._k = k
            if state == _STREAM:
                self._checks(k, ipoc, vals, aipos, aspos)
                state = self.state
            if state == _STREAM:
                if k >= self._n:
                    self.state = _DONE
                    self._hold = list(self._units[self._n - 1])
                    want = self._hold
                else:
                    want = self._units[k]
            elif state == _FADE:
                want = self._fade_want(ipoc)
            else:
                want = self._hold
        total = self.limiter.step(want)
        usable = not (tg.missing or tg.invalid)
        k = self._k
        if usable and 0 <= k < self._n and self.state != _WAIT and self._aligned[k] is None:
            rist = vals[self._rist[0]:self._rist[0] + 3] if self._rist is not None else None
            self._aligned[k] = (aipos, aspos, rist, total)
        self._remember_command(aspos if usable else None, total)
        return self._reply(total, ipoc_b)

    def _triggered(self, vals: list[float]) -> bool:
        idx = self._trig_idx
        if idx is None:
            return True
        v = vals[idx]
        if v != v:
            return False
        return (int(v) & self._trig_mask) != 0 if self._trig_mask else v != 0

    def _start_ok(self, aipos: list[float], aspos: list[float] | None, ipoc: int) -> bool:
        tol = self.plan.limits.start_tolerance_deg
        for name, pos in (("AIPos", aipos), ("ASPos", aspos)):
            if pos is None:
                continue
            dev = [abs(p - s) for p, s in zip(pos, self._start_deg)]
            if max(dev) > tol:
                j = dev.index(max(dev))
                self._refused = (
                    f"robot is not at the path's start pose: {name} {AXES[j]} = {pos[j]:.3f}° but the path "
                    f"starts at {self._start_deg[j]:.3f}° (|Δ| = {dev[j]:.3f}° > {tol:g}°); move the robot "
                    "to the start pose (PTP) before RSI_MOVECORR, or check the path and robot")
                self.counters["start_refused"] += 1
                self._stop.set()
                logger.error("RSI start refused: %s", self._refused)
                return False
        return True

    def _checks(self, k: int, ipoc: int, vals: list[float], aipos: list[float], aspos) -> None:
        kk = min(max(k, 0), self._n - 1)
        if aspos is not None:
            sp = self._setpoint_deg[kk] if self._setpoint_deg is not None else self._start_deg
            tol = self._tol_path
            for j in range(N_JOINTS):
                dev = abs(aspos[j] - sp[j])
                if dev > tol:
                    self._fault("path_mismatch", ipoc, f"|ASPos − setpoint| {AXES[j]} = {dev:.3f}°")
                    return
        last = self._last_cmd_deg
        if last is not None:
            tol = self._tol_follow
            for j in range(N_JOINTS):
                dev = abs(aipos[j] - last[j])
                if dev > tol:
                    self._fault("following_error", ipoc, f"|AIPos − command| {AXES[j]} = {dev:.3f}°")
                    return
        if self._trig_idx is not None and self.plan.stream == "corrections" and k < self._n \
                and not self._triggered(vals):
            self._fault("trigger_released", ipoc)

    def _remember_command(self, aspos, total: list[int]) -> None:
        # the robot's command this cycle: setpoint + C (for the following check next cycle)
        if self.state == _WAIT:
            self._last_cmd_deg = None
            return
        q = self._prec_fmt
        if aspos is not None:
            sp = aspos
        elif self._setpoint_deg is not None:
            sp = self._setpoint_deg[min(max(self._k, 0), self._n - 1)]
        else:
            sp = self._start_deg
        self._last_cmd_deg = [s + t * q for s, t in zip(sp, total)]

    def _fade_want(self, ipoc: int) -> list[int]:
        # advance the fade by the cycles elapsed since the last telegram (1 normally)
        steps = 1
        if self._last_logged_ipoc is not None:  # (at most one fade, whatever the IPOC did)
            steps = min(max(1, (ipoc - self._last_logged_ipoc) // self.cycle_ms), self._fade_cycles)
        for _ in range(steps):
            sigma = max(0.0, self._fade_sigma - self._fade_step)
            if self.plan.stream == "path":
                self._fade_kf = min(self._fade_kf + sigma, self._n - 1.0)
            self._fade_sigma = sigma
        sigma = self._fade_sigma
        if self.plan.stream == "corrections":
            want = [int(round(f * sigma)) for f in self._fade_from]
        else:
            kf = self._fade_kf
            k0 = int(math.floor(kf))
            k1 = min(k0 + 1, self._n - 1)
            w = kf - k0
            b, m, q = self.plan.base_deg, self.plan.mod_deg, self.plan.quantum_deg
            want = [int(round(((1 - w) * b[k0, j] + w * b[k1, j] + sigma * ((1 - w) * m[k0, j] + w * m[k1, j]))
                              / q)) for j in range(N_JOINTS)]
        if sigma <= 0.0:
            self.state = _HOLD
            self._hold = want
        return want

    def _repeat(self, ipoc_b: bytes) -> bytes:
        # a repeated or stale IPOC: same total (absolute) or no increment (relative); no state change
        t = self._last_reply_total
        self.counters["answered"] += 1
        if self.relative:
            return self.template.render((0.0,) * N_JOINTS, ipoc_b)
        q = self._prec_fmt
        return self.template.render([v * q for v in t], ipoc_b)

    def _reply(self, total: list[int], ipoc_b: bytes) -> bytes:
        q = self._prec_fmt
        prev = self._last_reply_total
        if self.relative:
            out = [(a - b) * q for a, b in zip(total, prev)]
        else:
            out = [a * q for a in total]
        self._last_reply_total = total
        self.counters["answered"] += 1
        ipoc = self._last_ipoc
        self._last_logged_ipoc = ipoc
        self._log_rows.append((ipoc, self._k if self.state != _WAIT else -1, self.state, *total))
        return self.template.render(out, ipoc_b)

    # ------------------------------------------------------------------ loop
    def stop(self) -> None:
        """Ask :meth:`run` to return (thread-safe)."""
        self._stop.set()

    def run(self, *, max_cycles: int | None = None, start_timeout_s: float | None = None,
            idle_timeout_s: float = 2.0, poll_s: float = 0.05, busy_poll: bool = False) -> ServeResult:
        """Serve until the robot stops sending, ``max_cycles`` telegrams, or :meth:`stop`.

        Parameters
        ----------
        max_cycles : int, optional
            Stop after answering this many telegrams.
        start_timeout_s : float, optional
            Give up if no valid telegram arrives within this time (None: wait).
        idle_timeout_s : float
            After the first telegram, stop when none arrived for this long
            (RSI has stopped on the robot).
        poll_s : float
            Socket timeout between checks of the above.
        busy_poll : bool
            Spin on a non-blocking socket instead of sleeping in ``recv``:
            keeps the core and its caches hot (lower and steadier reply
            times) at the cost of one busy core — for a dedicated sensor PC.

        Returns
        -------
        ServeResult
        """
        sock = self.sock
        if busy_poll:
            sock.setblocking(False)
        else:
            sock.settimeout(poll_s)
        spins = 0
        buf = bytearray(RECV_BUFFER_BYTES)
        mv = memoryview(buf)
        recv, send, clock = sock.recvfrom_into, sock.sendto, time.perf_counter_ns
        status, message = "finished", ""
        t_start = time.monotonic()
        t_last = None
        gc_was = gc.isenabled()
        gc.disable()
        try:
            while not self._stop.is_set():
                try:
                    n, addr = recv(buf)
                except (socket.timeout, BlockingIOError):
                    if busy_poll:
                        spins += 1
                        if spins & 0x3FFF:
                            continue
                    now = time.monotonic()
                    if t_last is None:
                        if start_timeout_s is not None and now - t_start > start_timeout_s:
                            status = "no_robot"
                            message = (f"no RSI telegram within {start_timeout_s:g} s on "
                                       f"{self.address[0]}:{self.address[1]}; is RSI running and IP_NUMBER/PORT "
                                       "of the config this address?")
                            break
                    elif now - t_last > idle_timeout_s:
                        message = f"the robot stopped sending (idle {idle_timeout_s:g} s)"
                        break
                    continue
                except OSError as exc:  # e.g. ICMP port unreachable reported on some systems
                    logger.debug("recv error %s", exc)
                    continue
                t0 = clock()
                before = len(self._log_rows)
                reply = self.handle(bytes(mv[:n]), addr)
                t1 = clock()
                if reply is not None:
                    try:
                        send(reply, addr)
                    except OSError as exc:
                        self.counters["send_error"] += 1
                        logger.warning("RSI send failed: %s", exc)
                    t2 = clock()
                    if len(self._log_rows) > before:
                        self._log_times[before] = (t1 - t0, t2 - t0)
                    t_last = time.monotonic()
                    if max_cycles is not None and self.counters["answered"] >= max_cycles:
                        message = f"answered {max_cycles} telegrams (--max-cycles)"
                        break
                if self._refused is not None:
                    status, message = "refused", self._refused
                    break
            else:
                if self._refused is None:
                    status, message = "stopped", "stopped"
        except KeyboardInterrupt:  # keep what was recorded
            status, message = "interrupted", "interrupted (Ctrl-C)"
        finally:
            if gc_was:
                gc.enable()
        self.counters["clipped_rate"] = self.limiter.clipped_rate
        self.counters["clipped_magnitude"] = self.limiter.clipped_magnitude
        return self._result(status, message)

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> "RsiServer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---------------------------------------------------------------- result
    def _result(self, status: str, message: str) -> ServeResult:
        rows = np.array(self._log_rows, dtype=np.int64).reshape(-1, 3 + N_JOINTS)
        n = rows.shape[0]
        q = self.plan.quantum_deg
        total = rows[:, 3:]
        if self.relative:  # what the replies carried: increments of the totals
            total = np.diff(np.vstack([np.zeros((1, N_JOINTS), np.int64), total]), axis=0)
        times = np.zeros((n, 2), np.int64)
        for i, wt in self._log_times.items():
            times[i] = wt
        log = {"ipoc": rows[:, 0].copy(), "k": rows[:, 1].copy(), "state": rows[:, 2].astype(np.int8),
               "sent_deg": total * q, "work_ns": times[:, 0].copy(), "handle_ns": times[:, 1].copy()}
        answered = log["handle_ns"] > 0
        timing = {"work": _stats_us(log["work_ns"][answered]), "handle": _stats_us(log["handle_ns"][answered]),
                  "cycles": int(n), "cycle_s": self.cycle_s}
        record = self._record(status, timing)
        if not message:
            message = status
        stream = "complete" if record is not None and record.meta["complete"] else "incomplete"
        message = f"{message}; path stream {stream}"
        return ServeResult(status=status, message=message, record=record, counters=dict(self.counters),
                           faults=list(self.faults), timing=timing, log=log)

    def _record(self, status: str, timing: dict) -> Record | None:
        n = next((k for k, row in enumerate(self._aligned) if row is None), len(self._aligned))
        if n < 2:  # the record holds the cycles contiguous from k = 0
            return None
        plan = self.plan
        q = plan.quantum_deg
        rows = self._aligned[:n]
        total_rad = np.array([r[3] for r in rows], float) * q * DEG_TO_RAD
        aspos = np.array([r[1] if r[1] is not None else [np.nan] * N_JOINTS for r in rows], float)
        if np.isfinite(aspos).all():
            setpoint = aspos * DEG_TO_RAD
        elif plan.stream == "path":
            setpoint = np.repeat(plan.path.q[:1], n, axis=0)
        else:
            setpoint = plan.path.q[:n]
        q_motor = np.array([r[0] for r in rows], float) * DEG_TO_RAD
        rist = np.array([r[2] if r[2] is not None else [np.nan] * 3 for r in rows], float)
        if np.isfinite(rist).all():
            x_motor = rist / 1e3
        else:
            x_motor = self.model.fk_many(q_motor)
        complete = bool(n == plan.n and not self._stream_faulted and status != "refused")
        meta = {
            "cycle_s": self.cycle_s,
            "source": "rsi",
            "path": plan.path.name,
            "stream": plan.stream,
            "correction": self.correction,
            "trigger": self.trigger,
            "complete": complete,
            "status": status,
            "rsi_config": self.config.source,
            "sentype": self.config.sentype,
            "limits": plan.limits.to_dict(),
            "controller": plan.controller,
            "counters": dict(self.counters),
            "faults": list(self.faults[:20]),
            "timing": timing,
            "flexpath_version": __version__,
            **self.meta,
        }
        return Record(t=np.arange(n) * self.cycle_s, q_desired=plan.path.q[:n].copy(),
                      q_command=setpoint + total_rad, q_motor=q_motor, x_desired=plan.path.x[:n].copy(),
                      x_motor=np.ascontiguousarray(x_motor, dtype=float), meta=_jsonable(meta))


def _warn_holdon(config: RsiConfig, correction: str) -> None:
    """Log the HOLDON settings that are risky with this correction mode (see :mod:`.safety`)."""
    name = config.correction_element
    holdon = [el.holdon for el in config.receive if not el.internal and el.name == name]
    if correction == "relative" and any(h for h in holdon):
        logger.warning("%s: relative corrections with HOLDON=1 on %s: a late reply makes the robot repeat the "
                       "last increment; HOLDON=0 is safer with relative corrections", config.source, name)
    if correction == "absolute" and not all(h for h in holdon):
        logger.warning("%s: absolute corrections with HOLDON=0 (or unset) on %s: a late reply makes the robot "
                       "jump back to zero correction; set HOLDON=\"1\"", config.source, name)


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj
