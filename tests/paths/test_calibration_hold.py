"""The hold time of the built-in ``calibration`` path's poses (issue 26, item 3): ``hold_s`` and ``export --hold-s``."""

from __future__ import annotations

import numpy as np
import pytest

from flexpath.cell.logs import read_commands
from flexpath.cli.main import main
from flexpath.paths import load_path
from flexpath.paths.builtin import builtin_path
from flexpath.paths.path import PathError
from flexpath.robot.model import RobotModel
from flexpath.robot.params import load_robot


@pytest.fixture(scope="module")
def model():
    return RobotModel.from_params(load_robot("kr6").nominal())


def test_hold_s_sets_every_hold_and_default_is_unchanged(model):
    default = builtin_path("calibration", model)
    assert np.array_equal(builtin_path("calibration", model, hold_s=1.0).q, default.q)
    held = builtin_path("calibration", model, hold_s=2.5)
    holds = np.array(held.meta["holds"])
    assert len(holds) == 14 and np.all(np.diff(holds, axis=1) >= 2.48)
    assert held.n * held.cycle_s == pytest.approx(default.n * default.cycle_s + 14 * 1.5, abs=0.05)
    with pytest.raises(PathError, match="calibration"):
        builtin_path("reference", model, hold_s=2.0)
    with pytest.raises(PathError, match="0.5"):
        builtin_path("calibration", model, hold_s=0.1)


def test_export_hold_s_writes_the_held_path_and_its_commands(tmp_path, model):
    out = tmp_path / "cal.csv"
    assert main(["export", "--standard", "--path", "calibration", "--hold-s", "2", "--out", str(out)]) == 0
    commands = read_commands(out)
    planned = builtin_path("calibration", model, hold_s=2.0)
    np.testing.assert_allclose(commands.q_command, planned.q, atol=1e-12)
    assert load_path(str(tmp_path / "cal.path.csv"), model).n == planned.n
    assert main(["export", "--standard", "--path", "reference", "--hold-s", "2", "--out",
                 str(tmp_path / "ref.csv")]) != 0
