"""Latency of the RSI loop on loopback: twin robot ↔ flexpath sensor server.

``python -m benchmarks rsi_latency [--rsi-cycles N] [--rsi-cycle-ms 4] [--rsi-realtime]``

The server (:class:`flexpath.cell.rsi.RsiServer`) runs in its own process, as it
would on the sensor PC; the robot side (:class:`flexpath.cell.rsi.RsiRobot`, the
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

Then the **learned run of ``reference``** (``--rsi-no-reference`` skips it):
a controller trained on the twin (``--rsi-controller FILE``, or trained
here by :func:`flexpath.studies.twin.train_twin`, external mode, seed 0) streamed
on ``reference`` through the server process, lock-step and — with
``--rsi-realtime`` — in real time: the path error desired − arm the twin
achieved in each, next to the standard controller's (direct simulation),
and how many lost replies the server rode through.

``--rsi-lost-study`` measures what a lost reply costs per correction mode
and ``HOLDON`` setting: the learned ``reference`` run, lock-step, with
replies lost at ``--rsi-lost-n`` evenly spaced path samples (single losses),
against the clean run.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import time

import numpy as np

from flexpath.conventions import CYCLE_FAST_S, DEG_TO_RAD
from flexpath.cell.rsi.step import STREAM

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
    p.add_argument("--rsi-no-reference", action="store_true", help="skip the learned run of reference")
    p.add_argument("--rsi-controller", metavar="FILE",
                   help="controller JSON for the reference run (default: train one on the twin first)")
    p.add_argument("--rsi-lost-study", action="store_true",
                   help="also measure the path error per lost reply for each correction mode and HOLDON setting")
    p.add_argument("--rsi-lost-n", type=int, default=8, help="lost replies per run of the study (default 8)")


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
    from flexpath.controller.feedforward import FeedforwardController

    i = np.arange(1, 16)
    r = np.stack([np.exp(-0.5 * ((i - 2.0 - 0.3 * j) / 1.2) ** 2) for j in range(6)], axis=1)
    return FeedforwardController(cycle_s=cycle_s, n_d=15, r=r / r.sum(axis=0))


def _pin(cpu: int | None) -> None:
    import os

    if cpu is not None and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {cpu})


def _plan(spec, cycle_s: float, seed: int, params, model):
    """(path, StreamPlan): the multi-sine of ``spec`` cycles, or ``reference`` with the controller ``spec``."""
    from flexpath.cell.rsi import StreamPlan

    if isinstance(spec, int):
        path = _path(spec, cycle_s, seed, model)
        return path, StreamPlan.build(path, _controller(cycle_s), joint_limits=params.limits)
    from flexpath.paths import load_path

    path = load_path("reference", model, cycle_s=cycle_s)
    return path, StreamPlan.build(path, spec, joint_limits=params.limits, kinematics=model)


def _serve(conn, spec, cycle_s: float, seed: int, correction: str, busy_poll: bool, cpu: int | None,
           rt_priority: int | None) -> None:
    """Server process: plan, bind, report the port, serve, send back the timings."""
    from flexpath.cell.rsi import set_realtime_priority

    _pin(cpu)
    rt = set_realtime_priority(rt_priority) if rt_priority else False
    from flexpath.robot.model import RobotModel
    from flexpath.robot.params import load_robot
    from flexpath.cell.rsi import RsiServer, parse_config

    params = load_robot("kr6")
    model = RobotModel.from_params(params)
    _, plan = _plan(spec, cycle_s, seed, params, model)
    cfg = parse_config(_CONFIG.replace("<PORT>0</PORT>", "<PORT>59152</PORT>"), source="benchmark config")
    with RsiServer(cfg, plan, correction=correction, bind=("127.0.0.1", 0), trigger="Digin", model=model) as srv:
        conn.send(srv.address)
        res = srv.run(idle_timeout_s=1.0, start_timeout_s=60.0, busy_poll=busy_poll)
    handled = res.log["handle_ns"] > 0
    conn.send({"rt": rt, "status": res.status, "counters": res.counters, "timing": res.timing,
               "faults": res.faults[:5],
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


def _loop(args, spec, cycles: int, cycle_s: float, *, realtime: bool, path, dynamics: bool = True):
    """Server process ↔ twin robot here; returns (robot result, server summary, wall s)."""
    import os

    from flexpath.twin.rsi_robot import RsiRobot
    from flexpath.cell.rsi import parse_config, set_realtime_priority

    cpus = sorted(os.sched_getaffinity(0)) if args.rsi_pin and hasattr(os, "sched_getaffinity") else []
    if len(cpus) < 2:
        cpus = []
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_serve, args=(child, spec, cycle_s, args.seed, args.rsi_correction,
                                            args.rsi_busy_poll, cpus[-1] if cpus else None,
                                            args.rsi_rt_priority), daemon=True)
    proc.start()
    if not parent.poll(300):
        proc.kill()
        raise RuntimeError("the server process did not start within 300 s")
    address = parent.recv()
    _pin(cpus[0] if cpus else None)
    rt_robot = set_realtime_priority(args.rsi_rt_priority) if args.rsi_rt_priority else False
    text = _CONFIG.replace("<PORT>0</PORT>", f"<PORT>{address[1]}</PORT>")
    text = text.replace("<ONLYSEND>", f"<TIMEOUT>{int(args.rsi_timeout)}</TIMEOUT><ONLYSEND>")
    cfg = parse_config(text, source="benchmark config")
    with RsiRobot("kr6", cfg, cycle_s=cycle_s, rng=np.random.default_rng(args.seed), path=path,
                  correction=args.rsi_correction, realtime=realtime, lead_in_cycles=_LEAD,
                  tail_cycles=_TAIL, dynamics=dynamics) as robot:
        t0 = time.perf_counter()
        rr = robot.run(address, max_cycles=cycles)
        wall = time.perf_counter() - t0
    srv = parent.recv() if parent.poll(30) else None
    proc.join(10)
    if srv is not None:
        srv["rt"] = bool(srv.get("rt") and rt_robot)
    return rr, srv, wall, bool(cpus)


def run(args: argparse.Namespace) -> dict:
    jitter = machine_jitter(1.0)
    cycles = 5000 if args.quick and args.rsi_cycles == 100_000 else int(args.rsi_cycles)
    cycle_s = args.rsi_cycle_ms / 1e3 if args.rsi_cycle_ms != 4.0 else CYCLE_FAST_S
    n_path = cycles - _LEAD - _TAIL
    if n_path < 600:
        raise SystemExit("--rsi-cycles must be >= 650")
    from flexpath.robot.model import RobotModel
    from flexpath.robot.params import load_robot

    model = RobotModel.from_params(load_robot("kr6"))
    path = _path(n_path, cycle_s, args.seed, model)
    rr, srv, wall, pinned = _loop(args, n_path, cycles, cycle_s, realtime=args.rsi_realtime, path=path,
                                  dynamics=not args.rsi_bare)
    reply_us = rr.reply_ns[rr.reply_ns >= 0] / 1e3
    cycle_us = cycle_s * 1e6
    result = {
        "mode": "realtime" if args.rsi_realtime else "lockstep",
        "robot_side": "ideal axes" if args.rsi_bare else "elastic twin",
        "correction": args.rsi_correction,
        "server_receive": "busy poll" if args.rsi_busy_poll else "blocking",
        "pinned": pinned,
        "sched_fifo": bool(srv and srv.get("rt")),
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
    if not args.rsi_no_reference or args.rsi_lost_study:
        controller, source = _reference_controller(args, cycle_s)
        if not args.rsi_no_reference:
            result["reference"] = _reference_runs(args, controller, cycle_s, model)
            result["reference"]["controller"] = source
        if args.rsi_lost_study:
            result["lost_study"] = lost_study(controller, cycle_s, n_lost=args.rsi_lost_n, seed=args.seed)
    return result


def _reference_controller(args, cycle_s: float):
    from flexpath.controller.feedforward import FeedforwardController

    if args.rsi_controller:
        return FeedforwardController.load(args.rsi_controller, expect_cycle_s=cycle_s), args.rsi_controller
    from flexpath.studies.twin import train_twin

    t0 = time.perf_counter()
    res, _ = train_twin("kr6", "reference", mode="external", seed=0, cycle_s=cycle_s)
    return res.controller, f"trained on the twin here (external mode, seed 0, {time.perf_counter() - t0:.0f} s)"


def _direct_arm_rms(params, model, q_command: np.ndarray, path, cycle_s: float, seed: int) -> float:
    """desired − arm (mm rms) of ``q_command`` straight through the twin, in the registered frame."""
    from flexpath.evaluate.metrics import path_metrics
    from flexpath.records import Record
    from flexpath.twin.dynamics import simulate
    from flexpath.twin.plant import static_arm_registration

    sim = simulate(params, model, q_command, cycle_s, rng=np.random.default_rng(seed))
    R, p = static_arm_registration(params, model, model, cycle_s)
    rec = Record(t=path.t, q_desired=path.q, q_command=q_command, q_motor=sim.q_motor, x_desired=path.x,
                 x_motor=model.fk_many(sim.q_motor), q_arm=sim.q_arm, x_arm=model.fk_many(sim.q_arm) @ R.T + p,
                 meta={"cycle_s": cycle_s})
    return float(path_metrics(rec).desired_arm.rms_mm)


def _reference_runs(args, controller, cycle_s: float, model) -> dict:
    """The learned run of ``reference`` through the server: lock-step, and real time if asked."""
    from flexpath.evaluate.metrics import path_metrics
    from flexpath.controller.feedforward import FeedforwardController
    from flexpath.robot.params import load_robot

    params = load_robot("kr6")
    path, plan = _plan(controller, cycle_s, args.seed, params, model)
    std = FeedforwardController.standard(cycle_s=cycle_s)
    out = {"path": "reference", "samples": int(path.n), "cycle_ms": cycle_s * 1e3,
           "standard_direct_mm": _direct_arm_rms(params, model, std.apply(path.q, limits=params.limits), path,
                                                 cycle_s, args.seed),
           "learned_direct_mm": _direct_arm_rms(params, model, plan.q_command, path, cycle_s, args.seed),
           "runs": {}}
    for mode in (("lockstep", "realtime") if args.rsi_realtime else ("lockstep",)):
        rr, srv, wall, _ = _loop(args, controller, _LEAD + path.n + _TAIL, cycle_s, realtime=mode == "realtime",
                                 path=path)
        run = {"robot_status": rr.status, "cycles": int(rr.cycles), "wall_s": wall, "late": int(rr.counters["late"]),
               "robot_overrun": int(rr.counters["overrun"]), "server_status": srv["status"] if srv else "no result",
               "complete": bool(srv and srv["complete"]),
               "lost_cycles": int(srv["counters"]["lost_cycles"]) if srv else None,
               "faults": [f["kind"] for f in srv["faults"]] if srv else []}
        if rr.cycles >= rr.path_start + path.n:
            m = path_metrics(rr.record(path))
            run["desired_arm_mm"] = float(m.desired_arm.rms_mm)
            run["desired_arm_max_mm"] = float(m.desired_arm.max_mm)
        out["runs"][mode] = run
    return out


class _Dropping:
    """Mixed into RsiServer: lose the replies of the given path samples (once each)."""

    def __init__(self, *a, drop_k=(), **kw):
        super().__init__(*a, **kw)
        self._drop = set(drop_k)

    def handle(self, data, addr):
        reply = super().handle(data, addr)
        st = self.step_state
        if reply is not None and st.mode == STREAM and st.k in self._drop:
            self._drop.discard(st.k)
            return None
        return reply


def lost_study(controller, cycle_s: float, *, n_lost: int = 8, seed: int = 0) -> dict:
    """desired − arm of the learned ``reference`` run, clean and with ``n_lost`` single lost replies.

    For each correction mode and HOLDON setting (lock-step, server in a
    thread, replies lost at evenly spaced path samples of the moving part).
    """
    import threading

    from flexpath.evaluate.metrics import path_metrics
    from flexpath.paths import load_path
    from flexpath.robot.model import RobotModel
    from flexpath.robot.params import load_robot
    from flexpath.twin.rsi_robot import RsiRobot
    from flexpath.cell.rsi import RsiServer, StreamPlan, parse_config

    params = load_robot("kr6")
    model = RobotModel.from_params(params)
    path = load_path("reference", model, cycle_s=cycle_s)
    plan = StreamPlan.build(path, controller, joint_limits=params.limits, kinematics=model)
    speed = np.linalg.norm(np.diff(path.x, axis=0), axis=1)
    moving = np.flatnonzero(speed > 0.2 * speed.max())
    drop_k = [int(k) for k in moving[np.linspace(0, moving.size - 1, n_lost + 2).astype(int)[1:-1]]]
    server_cls = type("DroppingServer", (_Dropping, RsiServer), {})
    rows = []
    for correction in ("absolute", "relative"):
        for holdon in (1, 0):
            text = _CONFIG.replace("<PORT>0</PORT>", "<PORT>59152</PORT>").replace('HOLDON="1"', f'HOLDON="{holdon}"')
            cfg = parse_config(text, source=f"study config HOLDON={holdon}")
            row = {"correction": correction, "holdon": holdon}
            for label, drops in (("clean_mm", ()), ("lossy_mm", drop_k)):
                srv = server_cls(cfg, plan, correction=correction, bind=("127.0.0.1", 0), trigger="Digin",
                                 model=model, drop_k=drops)
                out = {}
                th = threading.Thread(target=lambda: out.setdefault("s", srv.run(idle_timeout_s=2.0,
                                                                                 start_timeout_s=30)))
                th.start()
                try:
                    with RsiRobot(params, cfg, cycle_s=cycle_s, rng=np.random.default_rng(seed), path=path,
                                  correction=correction, reply_timeout_s=0.05, lead_in_cycles=_LEAD,
                                  tail_cycles=_TAIL) as rob:
                        rr = rob.run(srv.address)
                finally:
                    srv.stop()
                    th.join(10)
                    srv.close()
                res = out.get("s")
                ok = rr.cycles >= rr.path_start + path.n
                row[label] = float(path_metrics(rr.record(path)).desired_arm.rms_mm) if ok else None
                if drops:
                    row["lost_cycles"] = int(res.counters["lost_cycles"]) if res else None
                    row["faults"] = [f["kind"] for f in res.faults] if res else []
                    row["robot_status"] = rr.status
            if row["clean_mm"] is not None and row["lossy_mm"] is not None:
                row["per_lost_reply_um"] = (row["lossy_mm"] - row["clean_mm"]) / max(1, len(drop_k)) * 1e3
            rows.append(row)
    return {"path": "reference", "cycle_ms": cycle_s * 1e3, "lost_at_k": drop_k, "rows": rows}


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
    ref = result.get("reference")
    if ref:
        print(f"learned run of reference ({ref['samples']} samples of {ref['cycle_ms']:g} ms; controller "
              f"{ref['controller']}): desired − arm, mm rms")
        print(f"  standard controller (direct simulation) {ref['standard_direct_mm']:.3f}, learned (direct) "
              f"{ref['learned_direct_mm']:.3f}")
        for mode, run in ref["runs"].items():
            err = f"{run['desired_arm_mm']:.3f}" if "desired_arm_mm" in run else "—"
            print(f"  via RSI, {mode:8s}: {err}  (robot {run['robot_status']}, {run['late']} late replies, "
                  f"{run['lost_cycles']} lost cycles ridden through, stream "
                  f"{'complete' if run['complete'] else 'incomplete'}{', faults ' + ', '.join(run['faults']) if run['faults'] else ''})")
    study = result.get("lost_study")
    if study:
        print(f"lost replies on reference ({len(study['lost_at_k'])} single losses, {study['cycle_ms']:g} ms, "
              "lock-step): desired − arm, mm rms")
        print(f"  {'correction':10s} {'HOLDON':>6s} {'clean':>8s} {'lossy':>8s} {'per loss µm':>12s}")
        for r in study["rows"]:
            per = f"{r['per_lost_reply_um']:12.2f}" if "per_lost_reply_um" in r else f"{'—':>12s}"
            lossy = f"{r['lossy_mm']:8.3f}" if r["lossy_mm"] is not None else f"{'—':>8s}"
            print(f"  {r['correction']:10s} {r['holdon']:6d} {r['clean_mm']:8.3f} {lossy} {per}"
                  f"{'  faults ' + ', '.join(r['faults']) if r.get('faults') else ''}")
