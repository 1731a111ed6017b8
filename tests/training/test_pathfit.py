"""Level 3 on path mode's commands (flexpath.training.pathfit): the refit, and what it buys on untrained paths."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from flexpath.cli.main import main
from flexpath.controller.feedforward import FeedforwardController
from flexpath.controller.files import load_controller
from flexpath.paths import load_path
from flexpath.studies.compare import compare
from flexpath.studies.twin import train_twin
from flexpath.training.pathfit import path_fit, refit_to_commands
from flexpath.training.settings import TrainSettings
from flexpath.twin.plant import TwinPlant


@pytest.fixture(scope="module")
def trained():
    """The same training without and with the refit (seed 0, external)."""
    off, path = train_twin("kr6", "reference", settings=TrainSettings(mode="external"), seed=0)
    on, _ = train_twin("kr6", "reference", settings=TrainSettings(mode="external", path_fit_runs=2), seed=0)
    return off, on, path


def test_the_refit_reproduces_the_commands_of_a_controller_of_that_form():
    """Commands an Eq. 4 controller made are fitted back exactly by one of its structure."""
    plant = TwinPlant("kr6", seed=0)
    nm = plant.nominal_model
    path = load_path("reference", nm, cycle_s=plant.cycle_s)
    rng = np.random.default_rng(3)
    blank = FeedforwardController(cycle_s=path.cycle_s, n_d=8, r=np.zeros((8, 6)),
                                  gear_compliance=1.0 / plant.params.arr("joints", "gear_stiffness"))
    truth = blank.with_theta(rng.normal(scale=0.05, size=(8, 6)))
    q = truth.commands(path.q, kinematics=nm)
    fitted = refit_to_commands(blank, path, q, nm, ridge=1e-12)
    assert np.max(np.abs(fitted.commands(path.q, kinematics=nm) - q)) < 1e-8  # rad (the ridge, 1e-12, biases a little)
    assert fitted.gear_compliance is blank.gear_compliance or np.array_equal(fitted.gear_compliance,
                                                                             blank.gear_compliance)


def test_off_leaves_the_result_as_it_is():
    result = SimpleNamespace(settings=TrainSettings(path_fit_runs=0))
    assert path_fit(None, None, None, result) is result


def test_the_refit_lifts_the_paths_it_never_saw(trained, tmp_path):
    """On the twin: +2.7 / +3.3 points on vertical_loop / corners (2026-12-25), two encoder runs more."""
    off, on, _ = trained
    assert on.encoder_runs == off.encoder_runs + 2 and on.tracker_runs == off.tracker_runs
    assert any("refitted to path mode's commands" in m for m in on.messages)
    assert on.controller.trained_on["path_fit"]["encoder_runs"] == 2
    gains = {}
    for p in ("vertical_loop", "corners", "reference"):
        r_off, r_on = (compare(r.controller, "kr6", p, seed=100).reduction["desired_arm"] for r in (off, on))
        gains[p] = r_on - r_off
    print({k: f"{100 * v:+.1f} points" for k, v in gains.items()})
    assert gains["vertical_loop"] > 0.01 and gains["corners"] > 0.01 and gains["reference"] > -0.01
    # the refitted controller is an ordinary controller file
    on.controller.save(tmp_path / "c.json")
    again = load_controller(tmp_path / "c.json")
    assert np.array_equal(again.r, on.controller.r) and again.servo is not None


def test_settings_and_command_line_refuse_what_cannot_run(capsys):
    with pytest.raises(ValueError, match="path_fit_runs"):
        TrainSettings(path_fit_runs=-1)
    assert main(["train", "--records", "run0.h5", "--path-fit-runs", "2", "--out", "c.json"]) == 2
    assert "with --records there is none" in capsys.readouterr().err
