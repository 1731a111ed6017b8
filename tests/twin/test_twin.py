"""The digital twin against the paper: calibration figures, step convergence, scatter."""

from __future__ import annotations

import numpy as np
import pytest

from flexpath.evaluate.metrics import path_metrics
from flexpath.evaluate.metrics import motion_mask
from flexpath.paths import load_path
from flexpath.records import load_h5, save_h5
from flexpath.robot.params import load_robot
from flexpath.twin.plant import TwinPlant, simulate_path

#: Table 1, standard controller: (rms, max) mm of desired−motor, motor−arm, desired−arm
PAPER_STANDARD = {
    "reference": {"desired_motor": (0.766, 5.450), "motor_arm": (0.261, 1.509), "desired_arm": (0.626, 5.075)},
    "circles": {"desired_motor": (1.834, 2.431), "motor_arm": (0.599, 1.223), "desired_arm": (1.325, 2.200)},
}


@pytest.fixture(scope="module")
def plant():
    return TwinPlant("kr6", seed=3)


@pytest.fixture(scope="module")
def reference(plant):
    return load_path("reference", plant.nominal_model)


@pytest.mark.parametrize("path_name", ["reference", "circles"])
def test_standard_controller_lands_within_factor_two_of_table1(path_name):
    rec = simulate_path("kr6", path_name, seed=0)
    m = path_metrics(rec)
    for key, (p_rms, p_max) in PAPER_STANDARD[path_name].items():
        stats = getattr(m, key)
        assert p_rms / 2 <= stats.rms_mm <= 2 * p_rms, (key, stats)
        assert p_max / 2 <= stats.max_mm <= 2 * p_max, (key, stats)


def test_halving_the_integration_step_changes_desired_arm_by_less_than_one_percent(reference):
    p = load_robot("kr6")
    runs = []
    for substeps in (2, 4):
        plant = TwinPlant(p.updated({"controller": {"substeps": substeps}}), seed=0)
        runs.append(path_metrics(plant.run(reference)).desired_arm.rms_mm)
    assert abs(runs[1] - runs[0]) / runs[1] < 0.01


def test_halving_gear_stiffness_at_least_doubles_motor_arm(reference):
    p = load_robot("kr6")
    soft = p.updated({"joints": {"gear_stiffness": (p.arr("joints", "gear_stiffness") / 2).tolist()}})
    stiff_ma = path_metrics(TwinPlant(p, seed=0).run(reference)).motor_arm.rms_mm
    soft_ma = path_metrics(TwinPlant(soft, seed=0).run(reference)).motor_arm.rms_mm
    assert soft_ma >= 2 * stiff_ma


def test_ten_repeats_scatter_like_a_real_robot(plant, reference):
    mask = motion_mask(reference.x, reference.cycle_s)
    X = np.array([plant.run(reference).x_arm[mask] for _ in range(10)])
    scatter = np.linalg.norm(X.std(axis=0), axis=1).mean() * 1e3  # mm, mean over the path
    assert 0.01 <= scatter <= 0.05


def test_same_seed_same_run_other_seed_other_run(reference):
    a = TwinPlant("kr6", seed=11).run(reference)
    b = TwinPlant("kr6", seed=11).run(reference)
    c = TwinPlant("kr6", seed=12).run(reference)
    np.testing.assert_array_equal(a.q_motor, b.q_motor)
    assert np.abs(a.q_motor - c.q_motor).max() > 0


def test_4ms_cycle_runs_the_same_motion():
    m12 = path_metrics(simulate_path("kr6", "reference", seed=0, cycle_s=0.012))
    m4 = path_metrics(simulate_path("kr6", "reference", seed=0, cycle_s=0.004))
    # same gears: the elastic part agrees; a shorter command cycle means less
    # delay between command and interpolator, so the servo lag error is smaller
    assert abs(m4.motor_arm.rms_mm - m12.motor_arm.rms_mm) / m12.motor_arm.rms_mm < 0.15
    assert 0.3 * m12.desired_motor.rms_mm < m4.desired_motor.rms_mm < m12.desired_motor.rms_mm


def test_variant_robot_differs_but_stays_in_family(reference):
    std = path_metrics(TwinPlant("kr6", seed=0).run(reference))
    var = path_metrics(TwinPlant("kr6:variant=7", seed=0).run(reference))
    assert var.motor_arm.rms_mm != pytest.approx(std.motor_arm.rms_mm, rel=1e-3)
    assert 0.5 < var.desired_arm.rms_mm / std.desired_arm.rms_mm < 2.0


def test_external_measurement_tracks_the_true_arm(plant, reference):
    rec = plant.run(reference, external=True)
    ok = np.all(np.isfinite(rec.x_external), axis=1)
    err = np.linalg.norm(rec.x_external[ok] - rec.x_arm[ok], axis=1)
    assert ok.mean() > 0.95
    # the device's accuracy after calibration is about 0.1 mm, like the paper's
    assert np.sqrt(np.mean(err**2)) < 0.25e-3
    m = path_metrics(rec)
    assert abs(m.desired_external.rms_mm - m.desired_arm.rms_mm) < 0.1


def test_twin_record_round_trips_through_hdf5(plant, reference, tmp_path):
    rec = plant.run(reference, external=True)
    f = tmp_path / "run.h5"
    save_h5(rec, f)
    back = load_h5(f)
    np.testing.assert_array_equal(back.q_motor, rec.q_motor)
    np.testing.assert_array_equal(back.tracker.xyz, rec.tracker.xyz)
    assert back.meta["robot"] == "kr6"
    with pytest.raises(FileExistsError):
        save_h5(rec, f)
