"""Run a learned controller on a KUKA robot over RSI, or play the robot with the twin.

``flexpath rsi serve --controller ctrl.json --path reference --config RSI_EthernetConfig.xml
--correction absolute`` answers the robot's telegrams with bounded axis corrections;
``flexpath rsi robot --config RSI_EthernetConfig.xml --path reference --correction absolute``
plays the robot's side with the digital twin (on loopback, for tests and rehearsals).
The correction mode must match the robot's RSI_ON mode: it has no default.

The robot's own path: ``flexpath rsi serve --controller standard --record first.h5 --config …``
(no ``--path``) records one run of the robot's program (ASPos → the desired joints, nothing
corrected); ``flexpath train --path first.h5 …`` learns on it; ``flexpath rsi serve --controller
ctrl.json --path first.h5 --stream corrections …`` serves it, following a small time shift.
"""

from __future__ import annotations

import argparse

import numpy as np
from rich.table import Table

from flexpath.cell.rsi import RsiServer, SafetyLimits, StreamPlan, load_config, parse_hostport, set_realtime_priority
from flexpath.cli._common import PATH_SPEC_HELP, add_json_arg, console, write_json
from flexpath.controller.feedforward import FeedforwardController
from flexpath.controller.files import for_unit, load_controller
from flexpath.conventions import DEG_TO_RAD, check_cycle
from flexpath.io import refuse_existing
from flexpath.paths import load_path
from flexpath.records import save_h5
from flexpath.robot.derive import learning_scales
from flexpath.robot.model import RobotModel
from flexpath.robot.params import load_robot
from flexpath.twin.rsi_robot import RsiRobot


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)

    s = sub.add_parser("serve", help="answer a robot's RSI telegrams with the learned corrections")
    s.add_argument("--controller", required=True,
                   help="controller JSON (flexpath learn), or 'standard' for no modification")
    s.add_argument("--unit-calibration", metavar="TRACKER.toml",
                   help="this robot's own calibration (flexpath calibrate on it): the controller's static "
                        "compensation is refitted to this unit")
    s.add_argument("--path", help=PATH_SPEC_HELP + ". Without --path (with --controller standard and --record): "
                   "nothing is corrected and the robot's own path (ASPos) is recorded, the path spec of the next "
                   "runs")
    _config_args(s, serve=True)
    s.add_argument("--robot", default="kr6", help="robot spec whose nominal kinematics and limits apply (default kr6)")
    s.add_argument("--bind", metavar="HOST:PORT",
                   help="listen here (default 127.0.0.1 and the config's PORT; 'config' = IP_NUMBER:PORT)")
    s.add_argument("--peer", metavar="HOST", help="the robot's address (default: the first sender of a valid telegram)")
    s.add_argument("--stream", choices=["corrections", "path"], default="corrections",
                   help="corrections: superpose q_c − q_d on the robot's own KRL path; path: stream the whole "
                        "learned trajectory from the start pose (default corrections)")
    _correction_arg(s)
    s.add_argument("--trigger", default="first",
                   help="start on 'first' telegram (default), or when SEND element TAG (e.g. Digin) is non-zero, "
                        "or TAG:BIT has bit BIT set")
    s.add_argument("--record", metavar="RUN.h5", help="write the run record (HDF5), usable as training data")
    s.add_argument("--force", action="store_true", help="overwrite an existing --record file")
    s.add_argument("--max-cycles", type=int, help="stop after answering N telegrams")
    s.add_argument("--max-correction-deg", type=float,
                   help="bound on |total correction|, deg, on every axis (default the robot's own per axis: 5° on "
                   "the KR6, see flexpath robot check; "
                   "path stream: the path's range + that), clamped to the context's limits")
    s.add_argument("--max-rate-deg-s", type=float, help="bound on the correction rate, deg/s, on every axis "
                   "(default the robot's own per axis: 50 °/s on the KR6, its correction limit per 0.1 s; "
                   "path stream: the joint's maximum speed)")
    s.add_argument("--ramp-s", type=float, default=0.25, help="ramp-in/out time of the modification (default 0.25 s)")
    s.add_argument("--fade-s", type=float, default=0.25, help="fade time after a fault (default 0.25 s)")
    s.add_argument("--start-tolerance-deg", type=float, default=0.1,
                   help="path stream: largest |AIPos − path start| accepted (default 0.1°)")
    s.add_argument("--path-tolerance-deg", type=float, default=1.0,
                   help="largest |ASPos − planned setpoint| while streaming (default 1°)")
    s.add_argument("--max-shift-ms", type=float, default=100.0,
                   help="corrections stream: follow a time shift of the robot's program against the path of up to "
                        "this, found from ASPos (default 100 ms; 0: serve sample k at trigger + k cycles)")
    s.add_argument("--max-drift-ms", type=float, default=12.0,
                   help="corrections stream: refuse when the shift drifts by more than this once locked (an "
                        "override other than 100 %%; default 12 ms)")
    s.add_argument("--following-tolerance-deg", type=float, default=10.0,
                   help="largest |AIPos − last command| while streaming (default 10°)")
    s.add_argument("--max-lost-cycles", type=int, default=5,
                   help="consecutive robot cycles without a reply in time that are ridden through (the next "
                        "reply restores the plan); one more fades the stream (default 5; 0 fades on the first)")
    s.add_argument("--start-timeout-s", type=float, help="give up if no telegram arrives within this time")
    s.add_argument("--idle-timeout-s", type=float, default=2.0,
                   help="stop when the robot has sent nothing for this long (default 2 s)")
    add_json_arg(s)

    r = sub.add_parser("robot", help="play the robot's side of RSI with the digital twin")
    r.add_argument("--robot", default="kr6", help="robot spec of the twin (default kr6)")
    _config_args(r)
    r.add_argument("--path", help="the KRL program's path (program follow), or whose start pose to hold")
    r.add_argument("--program", choices=["follow", "hold"],
                   help="follow: run the path and raise the trigger at its start (for --stream corrections); "
                        "hold: stand at the path's start (for --stream path). Default follow with --path")
    r.add_argument("--server", metavar="HOST:PORT",
                   help="the sensor's address (default 127.0.0.1 and the config's PORT)")
    r.add_argument("--bind", metavar="HOST:PORT", default="127.0.0.1:0",
                   help="the robot's own address (default 127.0.0.1:0)")
    _correction_arg(r)
    r.add_argument("--aspos", choices=["setpoint", "applied"], default="setpoint",
                   help="what ASPos reports: the programmed setpoint (default) or setpoint + the correction "
                        "applied (as some controllers do)")
    r.add_argument("--lockstep", action="store_true",
                   help="do not sleep to the cycle: wait for each reply and run as fast as possible")
    r.add_argument("--reply-timeout-s", type=float, default=0.5, help="lock-step: wait this long for a reply")
    r.add_argument("--trigger", default="auto", help="SEND element raised at the path start: auto (Digin), "
                   "none, TAG or TAG:BIT")
    r.add_argument("--lead-in-cycles", type=int, default=25, help="cycles at rest before the motion (default 25)")
    r.add_argument("--trigger-advance-cycles", type=int, default=0,
                   help="raise the trigger this many cycles before the motion starts (negative: after; default 0)")
    r.add_argument("--tail-cycles", type=int, default=25, help="cycles at rest after it (default 25)")
    r.add_argument("--max-cycles", type=int, help="cycles to run (default lead-in + path + tail)")
    r.add_argument("--seed", type=int, default=0, help="seed of the twin's scatter (default 0)")
    r.add_argument("--record", metavar="TRUTH.h5", help="write the twin's record of the path cycles (with q_arm)")
    r.add_argument("--force", action="store_true", help="overwrite an existing --record file")
    add_json_arg(r)


def _config_args(p: argparse.ArgumentParser, *, serve: bool = False) -> None:
    p.add_argument("--config", required=True, help="the controller's RSI Ethernet config XML")
    p.add_argument("--context", help="the RSI context (.rsi.xml / .rsix): Timeout and correction limits")
    if serve:
        p.add_argument("--cycle-ms", type=float, choices=[4.0, 12.0],
                       help="RSI cycle: 4 (#IPO_FAST) or 12 (#IPO) ms (default: the controller's; 12 for "
                            "'standard'); a robot whose IPOC steps by another cycle is refused")
    else:
        p.add_argument("--cycle-ms", type=float, default=12.0, choices=[4.0, 12.0],
                       help="RSI cycle: 4 (#IPO_FAST) or 12 (#IPO) ms (default 12)")
    p.add_argument("--rt-priority", type=int, metavar="P",
                   help="run under SCHED_FIFO priority P (1-99; needs root or CAP_SYS_NICE)")


def _correction_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--correction", required=True, choices=["relative", "absolute"],
                   help="must match the robot's RSI_ON / AXISCORR mode (absolute: total correction each "
                        "cycle; relative: its increment)")


def run(args: argparse.Namespace) -> int:
    return _serve(args) if args.action == "serve" else _robot(args)


def _serve(args: argparse.Namespace) -> int:
    if args.record:
        refuse_existing(args.record, overwrite=args.force)  # refuse before anything moves
    config = load_config(args.config, context=args.context)
    params = load_robot(args.robot).nominal()
    model = RobotModel.from_params(params)
    if args.controller == "standard":
        cycle_s = check_cycle((args.cycle_ms or 12.0) / 1e3)
        controller = FeedforwardController.standard(cycle_s=cycle_s)
    else:
        want = check_cycle(args.cycle_ms / 1e3) if args.cycle_ms else None
        controller = load_controller(args.controller, expect_cycle_s=want)  # or path commands (refine)
        cycle_s = check_cycle(controller.cycle_s)
    if args.unit_calibration:
        controller = for_unit(controller, args.unit_calibration, model)
    if args.path is None:
        if args.controller != "standard" or not args.record or args.stream != "corrections":
            raise ValueError("--path missing: give the path to correct, or record the robot's own path with "
                             "--controller standard --record RUN.h5 (corrections stream)")
        path = None
    else:
        path = load_path(args.path, model, cycle_s=cycle_s)
    tol = dict(ramp_s=args.ramp_s, fade_s=args.fade_s, start_tolerance_deg=args.start_tolerance_deg,
               path_tolerance_deg=args.path_tolerance_deg, following_tolerance_deg=args.following_tolerance_deg,
               max_lost_cycles=args.max_lost_cycles)

    scales = learning_scales(params)
    bounds = {k: v for k, v in (("max_correction_deg", args.max_correction_deg),
                                ("max_rate_deg_s", args.max_rate_deg_s)) if v is not None}
    if args.stream == "corrections":
        # the robot's own bounds per axis (5° and 50 °/s on the KR6: flexpath.robot.derive.correction_limits_deg)
        bounds.setdefault("max_correction_deg", scales.correction_limit_deg)
        bounds.setdefault("max_rate_deg_s", scales.correction_rate_deg_s)
        limits = SafetyLimits.for_corrections(**bounds, **tol)
    else:
        limits = SafetyLimits.for_path(path.q, params.limits.max_speed, margin_deg=scales.correction_limit_deg,
                                       **bounds, **tol)
    if path is None:
        plan = StreamPlan.record_only(cycle_s, limits=limits, context=config.context)
    else:
        align = {"max_shift_s": args.max_shift_ms / 1e3, "max_drift_s": args.max_drift_ms / 1e3} \
            if args.stream == "corrections" else {}
        plan = StreamPlan.build(path, controller, joint_limits=params.limits, stream=args.stream, limits=limits,
                                context=config.context, kinematics=model,
                                correction_limit_rad=scales.correction_limit_deg * DEG_TO_RAD, **align)
    if args.bind == "config":
        bind = (config.ip, config.port)
    else:
        bind = parse_hostport(args.bind, default_port=config.port) if args.bind else ("127.0.0.1", config.port)
    meta = {"robot": params.name, "controller_file": args.controller}
    with RsiServer(config, plan, correction=args.correction, bind=bind, peer=args.peer, trigger=args.trigger,
                   model=model, meta=meta) as server:
        host, port = server.address
        what = (f"recording the robot's own path (ASPos), nothing corrected, cycle {cycle_s * 1e3:g} ms"
                if path is None else f"{args.stream} stream of [bold]{path.name}[/] ({path.n} cycles of "
                                     f"{cycle_s * 1e3:g} ms)")
        console.print(f"RSI sensor on udp {host}:{port}: {what}, {args.correction} corrections, "
                      f"Type={config.sentype!r}, trigger {args.trigger}; waiting for the robot …")
        if args.rt_priority:
            set_realtime_priority(args.rt_priority)
        result = server.run(max_cycles=args.max_cycles, start_timeout_s=args.start_timeout_s,
                            idle_timeout_s=args.idle_timeout_s)
    _print_serve(result)
    if args.record and result.record is not None:
        save_h5(result.record, args.record, overwrite=args.force)
        console.print(f"wrote {args.record} ({result.record.n} cycles)")
    elif args.record:
        console.print(f"[yellow]no record written to {args.record}: fewer than two path cycles were streamed[/]")
    write_json(args.json, result.to_dict())
    if result.status == "refused":
        return 3
    return 0 if result.complete else 1


def _print_serve(result) -> None:
    style = "green" if result.complete else "yellow" if result.status == "finished" else "red"
    console.print(f"[{style}]{result.status}[/]: {result.message}")
    table = Table(title="RSI telegrams")
    table.add_column("counter")
    table.add_column("count", justify="right")
    for key, val in result.counters.items():
        if val:
            table.add_row(key, str(val))
    console.print(table)
    for name in ("work", "handle"):
        st = result.timing.get(name, {})
        if st.get("n"):
            console.print(f"{name}: p50 {st['p50_us']:.1f} µs, p99 {st['p99_us']:.1f} µs, max {st['max_us']:.1f} µs "
                          f"over {st['n']} telegrams")
    meta = result.record.meta if result.record is not None else {}
    if meta:
        cyc = meta.get("robot_cycle_ms")
        console.print(f"robot cycle {cyc if cyc else '?'} ms (IPOC step); ASPos read as the "
                      f"{meta.get('aspos_reading')}; lost cycles ridden through {result.counters['lost_cycles']}")
    for f in result.faults[:5]:
        console.print(f"[red]fault[/] {f['kind']} at k = {f['k']} (IPOC {f['ipoc']}) {f['detail']}")


def _robot(args: argparse.Namespace) -> int:
    cycle_s = check_cycle(args.cycle_ms / 1e3)
    if args.record:
        if not args.path:
            raise ValueError("--record needs --path (the record covers the path's cycles)")
        refuse_existing(args.record, overwrite=args.force)
    config = load_config(args.config, context=args.context)
    params = load_robot(args.robot)
    path = None
    start_pose = None
    if args.path:
        model = RobotModel.from_params(params.nominal())
        path = load_path(args.path, model, cycle_s=cycle_s)
    else:
        start_pose = params.arr("kinematics", "mastering_deg") * DEG_TO_RAD
        if args.max_cycles is None:
            raise ValueError("without --path give --max-cycles (the twin holds its mastering pose)")
    program = args.program or ("follow" if path is not None else "hold")
    server = parse_hostport(args.server, default_port=config.port) if args.server else ("127.0.0.1", config.port)
    bind = parse_hostport(args.bind, default_port=0)
    trigger = None if args.trigger == "none" else args.trigger
    with RsiRobot(params, config, cycle_s=cycle_s, rng=np.random.default_rng(args.seed), path=path,
                  program=program, start_pose=start_pose, correction=args.correction,
                  realtime=not args.lockstep, reply_timeout_s=args.reply_timeout_s,
                  lead_in_cycles=args.lead_in_cycles, tail_cycles=args.tail_cycles, trigger=trigger,
                  trigger_advance_cycles=args.trigger_advance_cycles,
                  bind=bind, aspos=args.aspos) as robot:
        console.print(f"twin robot {params.name} on udp {robot.address[0]}:{robot.address[1]} → "
                      f"{server[0]}:{server[1]}, {'lock-step' if args.lockstep else 'real time'}, "
                      f"{args.correction} corrections, Timeout budget {config.timeout_cycles} "
                      f"({config.timeout_source})")
        if args.rt_priority:
            set_realtime_priority(args.rt_priority)
        result = robot.run(server, max_cycles=args.max_cycles)
    timing = result.timing()
    style = "green" if result.status == "finished" else "red"
    console.print(f"[{style}]{result.status}[/]: {result.message}")
    if timing.get("n"):
        console.print(f"reply time p50 {timing['p50_us']:.1f} µs, p99 {timing['p99_us']:.1f} µs, "
                      f"max {timing['max_us']:.1f} µs; late {timing['late']}, slower than a cycle "
                      f"{timing['over_cycle']}")
    if args.record and path is not None and result.cycles >= result.path_start + path.n:
        save_h5(result.record(path), args.record, overwrite=args.force)
        console.print(f"wrote {args.record}")
    write_json(args.json, {"status": result.status, "message": result.message, "cycles": result.cycles,
                           "counters": result.counters, "timing": timing})
    return 0 if result.status == "finished" else 1
