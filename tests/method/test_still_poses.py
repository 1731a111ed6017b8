"""Still poses of a robot whose wrist creeps after each stop (issue 26, item 3).

The twin runs the built-in ``calibration`` path with a slow creep of 3 mrad/s added to A4–A6 in
every hold (friction letting the wrist drift after a stop; the arm really moves, so the device sees
it too).  Joints at 5.2 mrad/s never pass the 5 mrad/s stillness threshold: ``flexpath calibrate``
must still find the 14 poses (the device sees them still) and calibrate the frame; too few poses is
an error that says what to do.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from flexpath.cell.logs import make_commands, write_commands
from flexpath.cell.logs.tracker_log import write_tracker_log
from flexpath.cli.main import main
from flexpath.method.calibration import Calibration
from flexpath.records import TrackerData
from flexpath.twin.files import simulate_logs, write_twin_logs
from flexpath.twin.plant import TwinPlant

CREEP_RAD_S = np.array([0.0, 0.0, 0.0, 3e-3, -3e-3, 3e-3])


def creeping(q_command: np.ndarray, cycle_s: float) -> np.ndarray:
    """The commands with the wrist creeping at ``CREEP_RAD_S`` whenever the path holds a pose."""
    still = np.r_[True, np.all(np.diff(q_command, axis=0) == 0.0, axis=1)]
    creep = np.cumsum(still[:, None] * CREEP_RAD_S * cycle_s, axis=0)
    return q_command + creep


@pytest.fixture(scope="module")
def creeping_cell(tmp_path_factory):
    d = tmp_path_factory.mktemp("creep")
    calib = make_commands("calibration")
    write_commands(calib, d / "calib.csv")
    plant = TwinPlant("kr6", seed=3)
    logs = simulate_logs(plant, creeping(calib.q_command, calib.cycle_s), clock_spread_s=0.0)
    write_twin_logs(logs, d / "j.csv", d / "t.csv")
    return d, logs


def test_creeping_wrist_gives_all_poses(creeping_cell):
    d, logs = creeping_cell
    # the joints really do creep faster than the default threshold in the holds
    assert np.linalg.norm(CREEP_RAD_S) > 5e-3
    code = main(["calibrate", "--tracker", str(d / "t.csv"), "--joints", str(d / "j.csv"), "--out",
                 str(d / "tracker.toml"), "--json", str(d / "cal.json")])
    assert code == 0
    report = json.loads((d / "cal.json").read_text())
    assert len(report["residuals_mm"]) == 14
    cal = Calibration.from_toml(d / "tracker.toml")
    x = np.random.default_rng(0).uniform([0.6, -0.6, 0.3], [1.4, 0.6, 1.2], (200, 3))
    x_tracker = (x - logs.p_registered) @ logs.R_registered
    assert np.max(np.linalg.norm(cal.to_robot_frame(x_tracker) - x, axis=1)) < 0.1e-3
    assert abs(cal.clock_offset_s - logs.tracker_params.clock_offset_s) < 0.2e-3


def test_too_few_still_poses_is_an_error_that_says_what_to_do(tmp_path, capsys):
    d = tmp_path
    calib = make_commands("calibration")
    logs = simulate_logs(TwinPlant("kr6", seed=4), calib.q_command, clock_spread_s=0.0)
    write_twin_logs(logs, d / "j.csv", None)
    # the device recorded only the first 4 poses: a calibration of them would be no use downstream
    # (the static compensation needs 8); it used to be written with a warning
    tr = logs.tracker
    k = tr.t <= logs.tracker_params.device_time(8.0)
    write_tracker_log(d / "t_short.csv", TrackerData(t=tr.t[k], xyz=tr.xyz[k], valid=tr.valid[k]), unit="mm")
    code = main(["calibrate", "--tracker", str(d / "t_short.csv"), "--joints", str(d / "j.csv"), "--out",
                 str(d / "short.toml")])
    assert code != 0
    err = capsys.readouterr()
    text = err.out + err.err
    assert "--hold-s" in text and "--still-rad-s" in text
    assert not (d / "short.toml").exists()
