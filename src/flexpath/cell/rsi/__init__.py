"""KUKA RSI (Robot Sensor Interface): run the learned controller on a real robot.

Its modules
-----------
* :mod:`.config` — the controller's Ethernet config XML (tags, ``SENTYPE``,
  port) and RSI context (Timeout budget, correction limits), read safely;
* :mod:`.protocol` — telegram layouts, the strict fast parser, the
  precomputed reply (pure functions, no sockets);
* :mod:`.safety` — the bounds on everything sent and the reaction to every
  fault (**read its docstring first**);
* :mod:`.step` — the per-cycle rule as one pure step
  ``step(rules, state, telegram) -> reply`` (:class:`StepRules`,
  :class:`StepState`): timing, checks, what the robot applied, fades;
* :mod:`.align` — the time shift between the robot's own program and the
  served path, followed from ``ASPos`` (pure, used by the step);
* :mod:`.server` — :class:`StreamPlan` (the whole stream, planned and
  checked before anything moves) and :class:`RsiServer` (the sensor side:
  socket, timing and the run record around the step);
* :mod:`flexpath.twin.rsi_robot` — :class:`~flexpath.twin.rsi_robot.RsiRobot`, the digital twin as the
  robot side of RSI, so the whole loop runs on one machine and in CI.

Safety in one paragraph
-----------------------
The plan is checked first: the controller's commands against the joint
ranges, speeds and its correction limit, the stream of total corrections
against the safety limits (magnitude, rate — by default 5° and 50 °/s per
axis, never past the AXISCORR/AXISCORRMON limits of the RSI context); a
plan that would need clipping is refused.  At run time every reply passes
an integer limiter, so no value on the wire exceeds the bounds whatever
arrives; the learned modification ramps in and out; any fault (lost
timing, bad telegram content, the robot not on the planned path, a
following error, more than ``max_lost_cycles`` lost replies in a row) fades
the correction the robot really applied to zero (path stream: time-scales
the path to a stop) and the stream never resumes — a single late or lost
reply is ridden through: the next reply restores the plan; garbage, oversized,
DTD-bearing or foreign datagrams are dropped and counted; the server binds
only the configured address (loopback by default, never a wildcard).

Example (both sides on loopback)
--------------------------------
>>> cfg = load_config("RSI_EthernetConfig.xml")                          # doctest: +SKIP
>>> plan = StreamPlan.build(path, controller, joint_limits=params.limits, kinematics=model)  # doctest: +SKIP
>>> server = RsiServer(cfg, plan, correction="absolute", bind=("127.0.0.1", 0))  # doctest: +SKIP
>>> # thread: result = server.run(); robot side:
>>> RsiRobot("kr6", cfg, cycle_s=plan.cycle_s, rng=rng, path=path).run(server.address)  # doctest: +SKIP
"""

from flexpath.cell.rsi.config import (
    DEFAULT_TIMEOUT_CYCLES,
    RsiConfig,
    RsiConfigError,
    RsiContext,
    RsiElement,
    load_config,
    load_context,
    parse_config,
    parse_context,
)
from flexpath.cell.rsi.protocol import (
    MAX_TELEGRAM_BYTES,
    Layout,
    ReplyTemplate,
    Telegram,
    TelegramParser,
    build_telegram,
    rob_layout,
    sen_layout,
)
from flexpath.cell.rsi.safety import (
    CorrectionLimiter,
    SafetyError,
    SafetyLimits,
    check_stream,
    limit_total,
    ramp_profile,
)
from flexpath.cell.rsi.server import (
    RsiServer,
    RsiServerError,
    ServeResult,
    StreamPlan,
    parse_hostport,
    parse_trigger,
    set_realtime_priority,
)
from flexpath.cell.rsi.step import COUNTER_KINDS, READINGS, StepRules, StepState, step

__all__ = [
    "COUNTER_KINDS",
    "DEFAULT_TIMEOUT_CYCLES",
    "MAX_TELEGRAM_BYTES",
    "CorrectionLimiter",
    "Layout",
    "ReplyTemplate",
    "RsiConfig",
    "RsiConfigError",
    "RsiContext",
    "RsiElement",
    "RsiServer",
    "READINGS",
    "RsiServerError",
    "SafetyError",
    "SafetyLimits",
    "ServeResult",
    "StepRules",
    "StepState",
    "StreamPlan",
    "Telegram",
    "TelegramParser",
    "build_telegram",
    "check_stream",
    "limit_total",
    "load_config",
    "load_context",
    "parse_config",
    "parse_context",
    "parse_hostport",
    "parse_trigger",
    "ramp_profile",
    "rob_layout",
    "sen_layout",
    "set_realtime_priority",
    "step",
]
