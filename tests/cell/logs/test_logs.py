"""The file workflow on the twin: export → twin plays the cell → calibrate → import → train by files.

The twin writes what a real controller log and a real tracker export hold
(``t_ms,A1..A6`` in degrees; ``time_ms,X,Y,Z`` in mm in the tracker's own
frame and clock, dropouts as missing rows).  The module fixture runs the
calibration through the command line once; the other tests reuse it.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flexpath.cli.main import main
from flexpath.conventions import DEG_TO_RAD
from flexpath.evaluate.metrics import path_metrics
from flexpath.training.settings import TrainSettings
from flexpath.cell.logs import (
    LogError,
    MissingRunError,
    RecordPlant,
    calibrate_logs,
    excitation_of,
    import_run,
    load_records,
    make_commands,
    read_commands,
    train_records,
    write_commands,
    write_tracker_log,
)
from flexpath.twin.files import measure_run, simulate_logs, write_twin_logs
from flexpath.method.calibration import Calibration
from flexpath.twin.tracker import TrackerParams
from flexpath.paths import load_path
from flexpath.twin.plant import TwinPlant


def cli(*argv: str) -> None:
    assert main([str(a) for a in argv]) == 0


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    """Calibration of the twin's tracker through the CLI; the reference run's commands."""
    d = tmp_path_factory.mktemp("cell")
    cli("export", "--standard", "--path", "calibration", "--out", d / "calib.csv")
    cli("simulate", "--seed", 1, "--commands", d / "calib.csv", "--out-joints", d / "calib_j.csv",
        "--out-tracker", d / "calib_t.csv", "--json", d / "truth.json")
    cli("calibrate", "--tracker", d / "calib_t.csv", "--joints", d / "calib_j.csv", "--out", d / "tracker.toml",
        "--json", d / "calibration.json")
    return d


def pose_error_mm(cal: Calibration, R_true: np.ndarray, p_true: np.ndarray) -> float:
    """Largest distance between the calibrated and the true map over the KR6 workspace, mm."""
    x = np.random.default_rng(0).uniform([0.6, -0.6, 0.3], [1.4, 0.6, 1.2], (500, 3))
    x_tracker = (x - p_true) @ R_true
    return float(np.max(np.linalg.norm(cal.to_robot_frame(x_tracker) - x, axis=1))) * 1e3


def test_calibration_recovers_tracker_pose_and_clock(cell):
    truth = json.loads((cell / "truth.json").read_text())["tracker_truth"]
    cal = Calibration.from_toml(cell / "tracker.toml")
    assert pose_error_mm(cal, np.array(truth["R"]), np.array(truth["p_m"])) < 0.05
    assert abs(cal.clock_offset_s - truth["clock_offset_s"]) < 0.2e-3
    assert abs(cal.clock_drift - truth["clock_drift"]) < 5e-6
    report = json.loads((cell / "calibration.json").read_text())
    assert len(report["residuals_mm"]) == 14 and not report["poorly_spread"]
    # the window pairing alone is coarse: the motion fit is what gets below 0.2 ms
    assert abs(report["coarse_offset_s"] - truth["clock_offset_s"]) > 10 * abs(
        cal.clock_offset_s - truth["clock_offset_s"])


def test_round_trip_export_twin_import_train_by_files(cell, tmp_path):
    d = tmp_path
    cli("export", "--standard", "--path", "reference", "--excitation", "--out", d / "c0e.csv")
    cli("simulate", "--seed", 11, "--commands", d / "c0e.csv", "--out-joints", d / "j0e.csv")
    cli("import", "--commands", d / "c0e.csv", "--joints", d / "j0e.csv", "--out", d / "r0e.h5")
    cli("export", "--standard", "--path", "reference", "--out", d / "c0.csv")
    cli("simulate", "--seed", 12, "--commands", d / "c0.csv", "--out-joints", d / "j0.csv",
        "--out-tracker", d / "t0.csv")
    cli("import", "--commands", d / "c0.csv", "--joints", d / "j0.csv", "--tracker", d / "t0.csv",
        "--calibration", cell / "tracker.toml", "--out", d / "r0.h5", "--json", d / "import.json")
    cli("train", "--records", d / "r0e.h5", d / "r0.h5", "--out", d / "ctrl1.json", "--json", d / "train.json")
    r0e, r0 = load_records([d / "r0e.h5", d / "r0.h5"])
    # the imported record is the twin's run: same motor angles as the twin itself records
    plant = TwinPlant("kr6", seed=12)
    path = load_path("reference", plant.nominal_model)
    twin = plant.run(path, read_commands(d / "c0.csv").q_command)
    np.testing.assert_allclose(r0.q_motor, twin.q_motor, atol=1e-8)
    # x_external (tracker → robot frame and clock) matches the true arm to the device noise
    ok = np.isfinite(r0.x_external).all(axis=1)
    assert ok.mean() > 0.95
    assert np.sqrt(np.mean(np.sum((r0.x_external[ok] - twin.x_arm[ok]) ** 2, axis=1))) < 0.2e-3
    # the excitation recorded at export is what the trainer subtracts
    np.testing.assert_allclose(excitation_of(r0e), read_commands(d / "c0e.csv").excitation, atol=1e-12)
    assert excitation_of(r0) is None
    trained = json.loads((d / "train.json").read_text())
    assert trained["id_records"] == [0] and trained["delta_x_record"] == 1
    # the next command trajectory comes from the learned controller; it halves the error on the twin
    cli("export", "--controller", d / "ctrl1.json", "--path", "reference", "--out", d / "c1.csv", "--deg")
    c1 = read_commands(d / "c1.csv")
    assert c1.meta["controller"]["file"] == "ctrl1.json" and c1.meta["units"]["q"] == "deg"
    run = TwinPlant("kr6", seed=99).run(path, c1.q_command)
    std = TwinPlant("kr6", seed=99).run(path)
    assert path_metrics(run).desired_arm.rms_mm < 0.5 * path_metrics(std).desired_arm.rms_mm


@pytest.fixture(scope="module")
def two_trackers(cell, tmp_path_factory):
    """One calibration run and one reference run, each measured by a clean and a messy tracker."""
    d = tmp_path_factory.mktemp("trackers")
    base = TrackerParams()
    clean = dataclasses.replace(base, R=np.eye(3), p=np.zeros(3), stations_m=base.stations_robot_m,
                                clock_offset_s=0.0, clock_drift=0.0)
    R = Rotation.from_euler("ZYX", [-75.0, 8.0, 170.0], degrees=True).as_matrix()
    p = np.array([-1.3, 2.2, 0.4])
    messy = dataclasses.replace(base, R=R, p=p, stations_m=(base.stations_robot_m - p) @ R,
                                clock_offset_s=0.037, clock_drift=20e-6)
    plant = TwinPlant("kr6", seed=5)
    calib = make_commands("calibration")
    write_commands(calib, d / "calib.csv")
    sim = plant.simulate(calib.q_command, fine_rate_hz=base.sample_rate_hz)
    logs = {}
    for name, params, units in (("clean", clean, ("m", "s")), ("messy", messy, ("mm", "ms"))):
        cal_logs = measure_run(plant, sim, tracker_params=params, clock_spread_s=0.0)
        write_twin_logs(cal_logs, d / f"calib_j_{name}.csv", None)
        write_tracker_log(d / f"calib_t_{name}.csv", cal_logs.tracker, unit=units[0], time_unit=units[1])
        cal = calibrate_logs(d / f"calib_j_{name}.csv", d / f"calib_t_{name}.csv", commands=d / "calib.csv")
        logs[name] = (params, cal_logs, cal.calibration, units)
    c0e, c0 = make_commands("reference", excite=True, seed=3), make_commands("reference")
    write_commands(c0e, d / "c0e.csv")
    write_commands(c0, d / "c0.csv")
    write_twin_logs(simulate_logs(TwinPlant("kr6", seed=6), c0e.q_command, tracker=False), d / "j0e.csv")
    ref = TwinPlant("kr6", seed=7)
    sim = ref.simulate(c0.q_command, fine_rate_hz=base.sample_rate_hz)
    runs = {}
    for name, (params, _, cal, units) in logs.items():
        run_logs = measure_run(ref, sim, tracker_params=params, clock_spread_s=0.0)
        write_twin_logs(run_logs, d / "j0.csv", None, overwrite=True)
        write_tracker_log(d / f"t0_{name}.csv", run_logs.tracker, unit=units[0], time_unit=units[1],
                          time_name="t" if units[1] == "s" else None, names=("x", "y", "z"))
        runs[name] = import_run(d / "c0.csv", d / "j0.csv", tracker=d / f"t0_{name}.csv", calibration=cal)
    r0e = import_run(d / "c0e.csv", d / "j0e.csv").record
    return d, logs, runs, r0e


def test_messy_tracker_trains_as_well_as_a_clean_one(two_trackers):
    d, logs, runs, r0e = two_trackers
    # both calibrations find their tracker
    for name, (params, cal_logs, cal, _) in logs.items():
        assert pose_error_mm(cal, cal_logs.R_registered, cal_logs.p_registered) < 0.05, name
        assert abs(cal.clock_offset_s - params.clock_offset_s) < 0.2e-3, name
    assert runs["messy"].reports[1].info["unit"] == "mm" and runs["clean"].reports[1].info["unit"] == "m"
    # the same run seen through both trackers lands on the same x_external
    xa, xb = runs["clean"].record.x_external, runs["messy"].record.x_external
    ok = np.isfinite(xa).all(axis=1) & np.isfinite(xb).all(axis=1)
    assert ok.mean() > 0.9
    assert np.sqrt(np.mean(np.sum((xa[ok] - xb[ok]) ** 2, axis=1))) < 0.3e-3
    # … and trains the same controller
    out = {name: train_records([r0e, run.record]) for name, run in runs.items()}
    assert abs(out["messy"].error_rms_mm - out["clean"].error_rms_mm) < 0.05 * out["clean"].error_rms_mm
    kin = TwinPlant("kr6").nominal_model
    path = load_path("reference", kin)
    limits = TwinPlant("kr6").params.limits
    rms = {}
    for name, o in out.items():
        rec = TwinPlant("kr6", seed=99).run(path, o.controller.apply(path.q, limits=limits, kinematics=kin))
        rms[name] = path_metrics(rec).desired_arm.rms_mm
    std = path_metrics(TwinPlant("kr6", seed=99).run(path)).desired_arm.rms_mm
    assert rms["clean"] < 0.5 * std
    assert abs(rms["messy"] - rms["clean"]) < 0.05 * rms["clean"]


def test_wrong_or_missing_calibration_and_foreign_logs_are_refused(two_trackers):
    d, logs, runs, r0e = two_trackers
    clean_cal = logs["clean"][2]
    with pytest.raises(LogError, match=r"needs the tracker calibration"):
        import_run(d / "c0.csv", d / "j0.csv", tracker=d / "t0_messy.csv")
    with pytest.raises(LogError, match=r"does not belong to this set-up|match the robot motion for no clock"):
        import_run(d / "c0.csv", d / "j0.csv", tracker=d / "t0_messy.csv", calibration=clean_cal)
    # a joint log with two columns swapped does not follow the commands
    lines = (d / "j0.csv").read_text().splitlines()
    cells = [ln.split(",") for ln in lines]
    swapped = [lines[0]] + [",".join([c[0], c[2], c[1], *c[3:]]) for c in cells[1:]]  # data only
    (d / "j0_swapped.csv").write_text("\n".join(swapped) + "\n")
    with pytest.raises(LogError, match=r"does not follow the commands: .* worst joint A[12]"):
        import_run(d / "c0.csv", d / "j0_swapped.csv")
    # a joint log of another (shorter) run does not cover these commands
    with pytest.raises(LogError, match=r"the log covers 0 … 6.708 s .* needs 0 … 26.18 s"):
        import_run(make_commands("calibration"), d / "j0.csv")


def test_offline_training_needs_one_path_and_a_measured_run(two_trackers):
    _, _, runs, r0e = two_trackers
    with pytest.raises(LogError, match=r"external mode needs a record with tracker data"):
        train_records([r0e])
    internal = train_records([r0e], settings=TrainSettings(mode="internal"))
    assert internal.delta_x_record is None and internal.id_records == (0,)
    short = r0e.replace(t=r0e.t[:300], q_desired=r0e.q_desired[:300], q_command=r0e.q_command[:300],
                        q_motor=r0e.q_motor[:300], x_desired=r0e.x_desired[:300], x_motor=r0e.x_motor[:300])
    with pytest.raises(LogError, match=r"another path or cycle"):
        train_records([short, runs["clean"].record])
    # without any excitation the model is identified on the plain runs, with a warning
    plain = train_records([runs["clean"].record])
    assert any("no record carries excitation" in m for m in plain.messages)


def test_record_plant_replays_recorded_runs(two_trackers):
    _, _, runs, r0e = two_trackers
    measured = runs["clean"].record
    plant = RecordPlant([r0e, measured])
    path = load_path("reference", TwinPlant("kr6").nominal_model)
    assert plant.run(path, r0e.q_command) is r0e
    assert plant.run(path, external=True) is measured  # the standard controller's measured run
    with pytest.raises(MissingRunError, match=r"no recorded run of 'reference' .* with tracker"):
        plant.run(path, r0e.q_command, external=True)
    with pytest.raises(MissingRunError):
        plant.run(path, path.q + 1e-3 * DEG_TO_RAD)
