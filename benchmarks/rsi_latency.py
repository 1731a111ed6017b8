"""Latency of the RSI loop on loopback: twin robot ↔ flexpath sensor server.

``python -m benchmarks rsi_latency [--rsi-cycles N] [--rsi-cycle-ms 4] [--rsi-realtime]``

The server (:class:`flexpath.rsi.RsiServer`) runs in its own process, as it
would on the sensor PC; the robot side (:class:`flexpath.rsi.RsiRobot`, the
elastic twin, or ideal axes with ``--rsi-bare``) in this one.  The path is a
seeded multi-sine joint motion from rest to rest that lasts the whole run,
streamed with a learned-style controller (a lead of 2–3.5 cycles), so every
cycle goes through the ``stream`` state.

Two timings, kept apart:

* **reply time** — the robot's send → reply received, the socket round trip
  included (goal: p99 < 1 ms, no late replies);
* **work** — the server's per-cycle handling, from the datagram's arrival
  in Python to the reply bytes being ready (parse, state machine, limiter,
  format; goal < 50 µs), and **handle** = work + ``sendto``.

Lock-step (default) waits for each reply and never sleeps, so 100 000
cycles take well under a minute; ``--rsi-realtime`` sleeps to the 4 ms
cycle as the robot does (100 000 cycles = 400 s: the run for the README).
A reply is *late* when the robot counts it so (real time: not within ¾ of
the cycle; lock-step: not within the reply timeout) and *over cycle* when
it took longer than one cycle.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import time

import numpy as np

from flexpath.conventions import CYCLE_FAST_S, DEG_TO_RAD

TARGETS = {"reply_p99_us_max": 1000.0, "late_max": 0, "work_p50_us_max": 50.0}
_LEAD, _TAIL = 25, 25

_CONFIG = """<ROOT>
  <CONFIG><IP_NUMBER>127.0.0.1</IP_NUMBER><PORT>0</PORT><SENTYPE>ImFree</SENTYPE>
    <ONLYSEND>FALSE</ONLYSEND></CONFIG>
  <SEND><ELEMENTS>
    <ELEMENT TAG="DEF_RIst" TYPE="DOUBLE" INDX="INTERNAL"/><ELEMENT TAG="DEF_RSol" TYPE="DOUBLE" INDX="INTERNAL"/>
    <ELEMENT TAG="DEF_AIPos" TYPE="DOUBLE" INDX="INTERNAL"/><ELEMENT TAG="DEF_ASPos" TYPE="DOUBLE" INDX="INTERNAL"/>
    <ELEMENT TAG="DEF_Delay" TYPE="LONG" INDX="INTERNAL"/><ELEMENT TAG="Digin" TYPE="LONG" INDX="1"/>
  </ELEMENTS></SEND>
  <RECEIVE><ELEMENTS>
    <ELEMENT TAG="AKorr.A1" TYPE="DOUBLE" INDX="1" HOLDON="1"/>
    <ELEMENT TAG="AKorr.A2" TYPE="DOUBLE" INDX="2" HOLDON="1"/>
    <ELEMENT TAG="AKorr.A3" TYPE="DOUBLE" INDX="3" HOLDON="1"/>
    <ELEMENT TAG="AKorr.A4" TYPE="DOUBLE" INDX="4" HOLDON="1"/>
    <ELEMENT TAG="AKorr.A5" TYPE="DOUBLE" INDX="5" HOLDON="1"/>
    <ELEMENT TAG="AKorr.A6" TYPE="DOUBLE" INDX="6" HOLDON="1"/>
  </ELEMENTS></RECEIVE>
</ROOT>"""


def add_arguments(p: argparse._ArgumentGroup) -> None:
    p.add_argument("--rsi-cycles", type=int, default=100_000, help="cycles to run (default 100000; --quick 5000)")
    p.add_argument("--rsi-cycle-ms", type=float, default=4.0, choices=[4.0, 12.0], help="RSI cycle (default 4 ms)")
    p.add_argument("--rsi-realtime", action="store_true", help="sleep to the cycle (100000 cycles = 400 s at 4 ms)")
    p.add_argument("--rsi-bare", action="store_true", help="ideal axes instead of the elastic twin on the robot side")
    p.add_argument("--rsi-correction", choices=["absolute", "relative"], default="absolute")
    p.add_argument("--rsi-timeout", type=int, default=100,
                   help="the robot's Timeout budget of late replies (default 100, KUKA's template); raise it to "
                        "measure a whole run on a machine that is not real-time")
    p.add_argument("--rsi-pin", action="store_true",
                   help="pin the server to the last CPU and the robot to the first (Linux)")
    p.add_argument("--rsi-rt-priority", type=int, metavar="P",
                   help="run server and robot under SCHED_FIFO priority P (needs root; what a sensor PC does)")
    p.add_argument("--rsi-busy-poll", action="store_true",
                   help="server spins on a non-blocking socket (one busy core, hot caches)")


def _path(n: int, cycle_s: float, seed: int, model):
    """Seeded multi-sine joint motion (n samples) from rest to rest, within the KR6 limits."""
    from flexpath.paths.path import Path

    rng = np.random.default_rng(seed)
    t = np.arange(n) * cycle_s
    q0 = np.deg2rad([0.0, -80.0, 100.0, 0.0, 60.0, 0.0])
    f = rng.uniform(0.15, 0.45, size=(3, 6))
    a = rng.uniform(3.0, 7.0, size=(3, 6)) * DEG_TO_RAD
    ph = rng.uniform(0, 2 * np.pi, size=(3, 6))
    motion = np.sum(a[None] * (np.sin(2 * np.pi * f[None] * t[:, None, None] + ph[None]) - np.sin(ph[None])), axis=1)
    ramp = np.clip(t / 2.0, 0, 1) * np.clip((t[-1] - t) / 2.0, 0, 1)
    w = ramp**3 * (10 - 15 * ramp + 6 * ramp**2)
    q = q0 + w[:, None] * motion
    X, R = model.fk_many(q, rotations=True)
    return Path("rsi-benchmark", cycle_s, X, R, q)


def _controller(cycle_s: float):
    from flexpath.learn.feedforward import FeedforwardController

    i = np.arange(1, 16)
    r = np.stack([np.exp(-0.5 * ((i - 2.0 - 0.3 * j) / 1.2) ** 2) for j in range(6)], axis=1)
    return FeedforwardController(cycle_s=cycle_s, n_d=15, r=r / r.sum(axis=0))


def _pin(cpu: int | None) -> None:
    import os

    if cpu is not None and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {cpu})


def _serve(conn, n: int, cycle_s: float, seed: int, correction: str, busy_poll: bool, cpu: int | None,
           rt_priority: int | None) -> None:
    """Server process: plan, bind, report the port, serve, send back the timings."""
    from flexpath.rsi import set_realtime_priority

    _pin(cpu)
    rt = set_realtime_priority(rt_priority) if rt_priority else False
    from flexpath.robot.model import RobotModel
    from flexpath.robot.params import load_robot
    from flexpath.rsi import RsiServer, StreamPlan, parse_config

    params = load_robot("kr6")
    model = RobotModel.from_params(params)
    path = _path(n, cycle_s, seed, model)
    plan = StreamPlan.build(path, _controller(cycle_s), joint_limits=params.limits)
    cfg = parse_config(_CONFIG.replace("<PORT>0</PORT>", "<PORT>59152</PORT>"), source="benchmark config")
    with RsiServer(cfg, plan, correction=correction, bind=("127.0.0.1", 0), trigger="Digin", model=model) as srv:
        conn.send(srv.address)
        res = srv.run(idle_timeout_s=1.0, start_timeout_s=60.0, busy_poll=busy_poll)
    handled = res.log["handle_ns"] > 0
    conn.send({"rt": rt, "status": res.status, "counters": res.counters, "timing": res.timing,
               "work_ns": res.log["work_ns"][handled], "handle_ns": res.log["handle_ns"][handled],
               "states": np.bincount(res.log["state"], minlength=5).tolist(), "complete": res.complete})
    conn.close()


def machine_jitter(seconds: float = 1.0) -> dict:
    """How often this machine stalls a running Python loop (preemption, hypervisor steal).

    Spins for ``seconds`` and records gaps between iterations; a stall the
    loop suffers, the server and the twin suffer too.
    """
    t_end = time.perf_counter() + seconds
    last = time.perf_counter()
    gaps = []
    while True:
        now = time.perf_counter()
        if now - last > 100e-6:
            gaps.append(now - last)
        last = now
        if now > t_end:
            break
    g = np.array(gaps) * 1e6
    return {"seconds": seconds, "stalls_over_100us_per_s": float(g.size / seconds),
            "stalls_over_1ms_per_s": float((g > 1000).sum() / seconds),
            "max_stall_us": float(g.max() if g.size else 0.0)}


def _pct(us: np.ndarray) -> dict:
    if us.size == 0:
        return {}
    return {"p50_us": float(np.percentile(us, 50)), "p99_us": float(np.percentile(us, 99)),
            "p999_us": float(np.percentile(us, 99.9)), "max_us": float(us.max())}


def run(args: argparse.Namespace) -> dict:
    from flexpath.rsi import RsiRobot, parse_config

    jitter = machine_jitter(1.0)
    cycles = 5000 if args.quick and args.rsi_cycles == 100_000 else int(args.rsi_cycles)
    cycle_s = args.rsi_cycle_ms / 1e3 if args.rsi_cycle_ms != 4.0 else CYCLE_FAST_S
    n_path = cycles - _LEAD - _TAIL
    if n_path < 600:
        raise SystemExit("--rsi-cycles must be >= 650")
    import os

    cpus = sorted(os.sched_getaffinity(0)) if args.rsi_pin and hasattr(os, "sched_getaffinity") else []
    if len(cpus) < 2:
        cpus = []
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_serve, args=(child, n_path, cycle_s, args.seed, args.rsi_correction,
                                                      args.rsi_busy_poll, cpus[-1] if cpus else None,
                                                      args.rsi_rt_priority), daemon=True)
    proc.start()
    if not parent.poll(120):
        proc.kill()
        raise RuntimeError("the server process did not start within 120 s")
    address = parent.recv()
    _pin(cpus[0] if cpus else None)
    from flexpath.rsi import set_realtime_priority

    rt_robot = set_realtime_priority(args.rsi_rt_priority) if args.rsi_rt_priority else False

    from flexpath.robot.model import RobotModel
    from flexpath.robot.params import load_robot

    model = RobotModel.from_params(load_robot("kr6"))
    path = _path(n_path, cycle_s, args.seed, model)
    text = _CONFIG.replace("<PORT>0</PORT>", f"<PORT>{address[1]}</PORT>")
    text = text.replace("<ONLYSEND>", f"<TIMEOUT>{int(args.rsi_timeout)}</TIMEOUT><ONLYSEND>")
    cfg = parse_config(text, source="benchmark config")
    with RsiRobot("kr6", cfg, cycle_s=cycle_s, rng=np.random.default_rng(args.seed), path=path,
                  correction=args.rsi_correction, realtime=args.rsi_realtime, lead_in_cycles=_LEAD,
                  tail_cycles=_TAIL, dynamics=not args.rsi_bare) as robot:
        t0 = time.perf_counter()
        rr = robot.run(address, max_cycles=cycles)
        wall = time.perf_counter() - t0
    srv = parent.recv() if parent.poll(30) else None
    proc.join(10)
    reply_us = rr.reply_ns[rr.reply_ns >= 0] / 1e3
    cycle_us = cycle_s * 1e6
    result = {
        "mode": "realtime" if args.rsi_realtime else "lockstep",
        "robot_side": "ideal axes" if args.rsi_bare else "elastic twin",
        "correction": args.rsi_correction,
        "server_receive": "busy poll" if args.rsi_busy_poll else "blocking",
        "pinned": bool(cpus),
        "sched_fifo": bool(rt_robot and srv and srv.get("rt")),
        "cycle_ms": cycle_s * 1e3,
        "cycles": int(rr.cycles),
        "wall_s": wall,
        "robot_status": rr.status,
        "timeout_budget": int(args.rsi_timeout),
        "late": int(rr.counters["late"]),
        "over_cycle": int((reply_us > cycle_us).sum()),
        "robot_overrun": int(rr.counters["overrun"]),
        "reply": _pct(reply_us),
        "work": _pct(srv["work_ns"] / 1e3) if srv else {},
        "handle": _pct(srv["handle_ns"] / 1e3) if srv else {},
        "server_status": srv["status"] if srv else "no result",
        "server_counters": {k: v for k, v in (srv["counters"] if srv else {}).items() if v},
        "stream_complete": bool(srv and srv["complete"]),
    }
    result["machine_jitter"] = jitter
    result["targets"] = TARGETS
    result["pass"] = bool(result["reply"].get("p99_us", 1e9) < TARGETS["reply_p99_us_max"]
                          and result["late"] <= TARGETS["late_max"]
                          and result["work"].get("p50_us", 1e9) < TARGETS["work_p50_us_max"])
    return result


def print_table(result: dict) -> None:
    print(f"RSI loop on loopback: {result['cycles']} cycles of {result['cycle_ms']:g} ms, {result['mode']}, "
          f"{result['robot_side']}, {result['correction']} corrections, server {result['server_receive']}, "
          f"{'SCHED_FIFO, ' if result['sched_fifo'] else ''}{result['wall_s']:.1f} s wall")
    print(f"  robot: {result['robot_status']} (Timeout budget {result['timeout_budget']}), late replies "
          f"{result['late']}, over one cycle "
          f"{result['over_cycle']}, robot overruns {result['robot_overrun']}")
    print(f"  server: {result['server_status']}, stream complete {result['stream_complete']}, "
          f"counters {result['server_counters']}")
    print(f"  {'':18s} {'p50':>9s} {'p99':>9s} {'p99.9':>9s} {'max':>10s}   (µs)")
    for key, label in (("reply", "reply time"), ("work", "server work"), ("handle", "server work+send")):
        st = result[key]
        if st:
            print(f"  {label:18s} {st['p50_us']:9.1f} {st['p99_us']:9.1f} {st['p999_us']:9.1f} {st['max_us']:10.1f}")
    j = result["machine_jitter"]
    print(f"  machine: a spinning Python loop stalls > 1 ms {j['stalls_over_1ms_per_s']:.0f}×/s, > 100 µs "
          f"{j['stalls_over_100us_per_s']:.0f}×/s, longest {j['max_stall_us'] / 1e3:.1f} ms (not real-time)")
    print(f"  goals: reply p99 < {TARGETS['reply_p99_us_max']:g} µs, no late replies, work < "
          f"{TARGETS['work_p50_us_max']:g} µs → {'PASS' if result['pass'] else 'FAIL'}")
