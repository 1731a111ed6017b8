"""The robot's own path over RSI: record it once, learn on it, serve on exactly that path.

The twin robot runs the moves of ``reference`` planned with OTHER limits than flexpath's
(lower cartesian speed and acceleration: another timing, as KUKA's own planner would give):
served on flexpath's ``reference`` it is refused (``path_mismatch``); recorded with the
standard controller and no path (ASPos → the desired joints), learned on the twin from that
record and served on it, it runs like the direct simulation of the same commands.
"""

from __future__ import annotations

import functools
import threading

import numpy as np
import pytest

from flexpath.conventions import CYCLE_S, RAD_TO_DEG
from flexpath.evaluate.metrics import path_metrics
from flexpath.training.settings import TrainSettings
from flexpath.studies.twin import train_twin
from flexpath.controller.feedforward import FeedforwardController
from flexpath.paths import joint_path, load_path
from flexpath.paths.program import builtin_program, plan_program
from flexpath.records import Record, save_h5
from flexpath.twin.dynamics import simulate
from flexpath.twin.plant import static_arm_registration
from flexpath.twin.rsi_robot import RsiRobot
from flexpath.cell.rsi import RsiServer, StreamPlan
from flexpath.cell.rsi.server import RECORDED_PATH_NAME

from rsi_fixtures import config, robot

SEED = 5
TAIL = 25


@functools.lru_cache(maxsize=None)
def own_path():
    """The robot's program: the moves of ``reference`` at v_max 1.2 m/s, a_max 4 m/s² (flexpath: 2, 6)."""
    _, model = robot()
    prog = builtin_program("reference")
    prog["limits"] = {**prog.get("limits", {}), "v_max": 1.2, "a_max": 4.0}
    return plan_program(prog, model, default_name="krl-program")


def run(plan: StreamPlan, robot_path, *, correction="relative", robot_kw=None, seed=SEED):
    """Serve ``plan`` in a thread; the twin robot runs ``robot_path`` (its own program) lock-step."""
    cfg = config()
    params, model = robot()
    srv = RsiServer(cfg, plan, correction=correction, bind=("127.0.0.1", 0), model=model, trigger="Digin")
    out = {}
    th = threading.Thread(target=lambda: out.setdefault("s", srv.run(idle_timeout_s=2.0, start_timeout_s=10)))
    th.start()
    try:
        with RsiRobot(params, cfg, cycle_s=CYCLE_S, rng=np.random.default_rng(seed), path=robot_path,
                      program="follow", correction=correction, reply_timeout_s=0.5, tail_cycles=TAIL,
                      **(robot_kw or {})) as rob:
            rr = rob.run(srv.address)
    finally:
        srv.stop()
        th.join(10)
        srv.close()
    return out["s"], rr


@functools.lru_cache(maxsize=None)
def recorded(tmp_dir: str):
    """Step 1: the standard controller, no path: the robot's ASPos recorded as the desired joints."""
    res, rr = run(StreamPlan.record_only(CYCLE_S), own_path())
    file = save_h5(res.record, f"{tmp_dir}/first.h5")
    return res, rr, file


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    return str(tmp_path_factory.mktemp("own_path"))


@pytest.fixture(scope="module")
def learned(workdir):
    """Step 2: ``train --path first.h5`` (internal mode, two runs: enough to learn a modification)."""
    _, _, file = recorded(workdir)
    path = load_path(file, robot()[1])
    result, _ = train_twin("kr6", path, seed=0, settings=TrainSettings(mode="internal", max_iterations=2))
    return path, result.controller


def direct(plan: StreamPlan, seed=SEED) -> Record:
    """The plan's commands straight through the twin (no RSI), in the frame every twin plant records in."""
    params, model = robot()
    path = plan.path
    sim = simulate(params, model, plan.q_command, plan.cycle_s, rng=np.random.default_rng(seed))
    R, p = static_arm_registration(params, model, model, plan.cycle_s)
    return Record(t=path.t, q_desired=path.q, q_command=plan.q_command, q_motor=sim.q_motor, x_desired=path.x,
                  x_motor=model.fk_many(sim.q_motor), q_arm=sim.q_arm, x_arm=model.fk_many(sim.q_arm) @ R.T + p,
                  meta={"cycle_s": plan.cycle_s})


def desired_arm(rec: Record) -> float:
    return path_metrics(rec).desired_arm.rms_mm


def test_flexpaths_own_plan_of_the_moves_is_refused():
    params, model = robot()
    ref = load_path("reference", model)
    assert np.abs(ref.q[:500] - own_path().q[:500]).max() * RAD_TO_DEG > 1.0  # another timing
    plan = StreamPlan.build(ref, FeedforwardController.standard(cycle_s=CYCLE_S), joint_limits=params.limits)
    res, rr = run(plan, own_path())
    assert res.faults and res.faults[0]["kind"] == "path_mismatch" and not res.complete
    assert np.abs(rr.correction[-1]).max() < 1e-9


def test_the_robots_own_path_is_recorded(workdir):
    res, rr, file = recorded(workdir)
    rec = res.record
    own = own_path()
    assert rec.meta["path"] == RECORDED_PATH_NAME and rec.meta["recorded_path"] and rec.meta["complete"]
    assert not res.faults
    assert rec.n == own.n + TAIL  # from the trigger until the robot stopped
    np.testing.assert_allclose(rec.q_desired[:own.n], own.q, rtol=0, atol=1e-6)  # ASPos to 4 decimals
    np.testing.assert_allclose(rec.q_command, rec.q_desired, rtol=0, atol=0)  # nothing corrected
    assert np.all(rr.correction == 0.0)
    # the record is a path spec: the robot's path, with the TCP from the nominal kinematics
    path = load_path(file, robot()[1])
    assert path.meta["source_kind"] == "record" and path.n == rec.n
    np.testing.assert_allclose(path.x[:own.n], own.x, rtol=0, atol=2e-5)


def test_learned_on_the_record_and_served_on_it_runs_like_the_direct_simulation(learned):
    path, ctrl = learned
    params, model = robot()
    plan = StreamPlan.build(path, ctrl, joint_limits=params.limits, kinematics=model)
    assert np.abs(plan.total_deg).max() > 0.1  # a real modification is served
    res, rr = run(plan, own_path())
    assert not res.faults and res.complete
    assert abs(res.record.meta["time_shift_cycles"]) < 0.05
    via_rsi, straight = desired_arm(rr.record(path)), desired_arm(direct(plan))
    standard = desired_arm(direct(StreamPlan.build(path, FeedforwardController.standard(cycle_s=CYCLE_S),
                                                   joint_limits=params.limits)))
    assert abs(via_rsi - straight) <= 0.05 * straight
    assert via_rsi < 0.9 * standard  # and the learned controller did improve the path


@pytest.mark.parametrize("advance, aspos", [(3, "setpoint"), (-2, "setpoint"), (3, "applied")])
def test_a_small_time_shift_is_followed(learned, advance, aspos):
    """The trigger rises 3 cycles before (2 after) the motion: the server follows the shift from ASPos.

    Also with a robot whose ASPos includes the correction it applied (the other reading).
    """
    path, ctrl = learned
    params, model = robot()
    plan = StreamPlan.build(path, ctrl, joint_limits=params.limits, kinematics=model)
    res, rr = run(plan, own_path(), robot_kw={"trigger_advance_cycles": advance, "aspos": aspos})
    assert not res.faults and res.complete
    assert res.record.meta["time_shift_cycles"] == pytest.approx(-advance, abs=0.1)
    # once it moves (at rest the shift cannot be seen) the robot gets the modification of its own
    # sample: the same corrections as without the shift
    s = rr.path_start
    moving = int(np.argmax(np.abs(np.diff(path.q, axis=0)).max(axis=1) > 1e-9))
    a, b = moving + 15, plan.n - 10
    applied = rr.correction[s + a:s + b] * RAD_TO_DEG
    np.testing.assert_allclose(applied, plan.total_deg[a:b], atol=2e-3)
    via_rsi, straight = desired_arm(rr.record(path)), desired_arm(direct(plan))
    assert abs(via_rsi - straight) <= 0.05 * straight


def _override(path, factor: float):
    """The program at ``factor`` × speed: q(factor · t), resampled to the cycle."""
    n = path.n
    kk = np.arange(int(n / factor)) * factor
    q = np.column_stack([np.interp(kk, np.arange(n), path.q[:, j]) for j in range(6)])
    return joint_path(q, robot()[1], name=f"override {factor:g}")


@pytest.mark.parametrize("other", ["override", "another program"])
def test_an_override_or_another_program_is_refused_and_nothing_is_left_on_the_robot(learned, other):
    path, ctrl = learned
    params, model = robot()
    plan = StreamPlan.build(path, ctrl, joint_limits=params.limits, kinematics=model)
    robot_path = _override(own_path(), 0.9) if other == "override" else load_path("reference", model)
    res, rr = run(plan, robot_path)
    assert res.faults and res.faults[0]["kind"] == "path_mismatch" and not res.complete
    if other == "override":
        assert "drifts" in res.faults[0]["detail"]
    k = res.faults[0]["k"]
    # refused while the modification was still ramping in or small, and the robot's total returns to zero
    assert np.abs(rr.correction[-1]).max() < 1e-9
    assert np.abs(rr.correction[rr.path_start + k + 40:]).max() < 1e-9


def test_cli_records_the_robots_own_path_without_a_path(tmp_path, capsys):
    from flexpath.cli.main import main
    from flexpath.paths import write_path_csv

    from rsi_files import EXAMPLE
    from rsi_fixtures import free_port

    cfg = tmp_path / "RSI_EthernetConfig.xml"
    cfg.write_text(EXAMPLE.replace("<PORT>59152</PORT>", f"<PORT>{free_port()}</PORT>"))
    program = tmp_path / "krl_program.csv"  # the twin's program, as a timed TCP path
    write_path_csv(own_path(), program)
    rsi = ["--config", str(cfg), "--correction", "relative"]
    assert main(["rsi", "serve", "--controller", "standard", *rsi]) != 0  # no --path and no --record
    assert "--path missing: give the path to correct, or record the robot's own path" in capsys.readouterr().err
    first = tmp_path / "first.h5"
    codes = {}
    serve = ["rsi", "serve", "--controller", "standard", "--record", str(first), *rsi, "--trigger", "Digin",
             "--start-timeout-s", "20", "--idle-timeout-s", "0.3"]
    th = threading.Thread(target=lambda: codes.setdefault("serve", main(serve)))
    th.start()
    import time

    time.sleep(1.0)
    codes["robot"] = main(["rsi", "robot", *rsi, "--path", str(program), "--lockstep", "--tail-cycles", "5"])
    th.join(30)
    assert codes == {"serve": 0, "robot": 0}
    path = load_path(first, robot()[1])
    own = own_path()
    assert path.n == own.n + 5
    np.testing.assert_allclose(path.q[:own.n], own.q, rtol=0, atol=1e-6)


@pytest.mark.parametrize("missing, n_expected", [((40,), 120), ((40, 41), 120), ((40, 41, 42), 40)])
def test_a_recording_bridges_a_short_gap_of_telegrams_and_ends_at_a_long_one(missing, n_expected):
    """The pure server (no socket): the robot's telegrams, some never arriving."""
    import kuka_side

    cfg = config()
    params, model = robot()
    srv = RsiServer(cfg, StreamPlan.record_only(CYCLE_S), correction="relative", bind=("127.0.0.1", 0),
                    model=model, trigger="Digin")
    try:
        q = np.rad2deg(own_path().q[200:320])  # a moving stretch
        for k in range(q.shape[0]):
            if k in missing:
                continue
            reply = srv.handle(kuka_side.telegram(q[k], q[k], 0, 1, 10_000 + 12 * k), kuka_side.ADDR)
            assert np.all(kuka_side.read_reply(reply, 10_000 + 12 * k) == 0.0)  # nothing corrected
        rec = srv._result("finished", "").record
    finally:
        srv.close()
    assert rec.n == n_expected
    assert rec.meta["complete"] == (n_expected == 120)  # cut short by the long gap: not complete
    qd = np.rad2deg(rec.q_desired)
    keep = [k for k in range(n_expected) if k not in missing]
    np.testing.assert_allclose(qd[keep], q[keep], atol=6e-5)  # 4 decimals on the wire
    if n_expected == 120:
        np.testing.assert_allclose(qd[list(missing)], q[list(missing)], atol=1e-3)  # a cubic through the neighbours
