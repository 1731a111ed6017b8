"""The named test paths of the generalisation benchmark: they plan, stay in the robot's limits,
and have the geometry they are documented with (plane, place, corner speed, exact stops)."""

from __future__ import annotations

import numpy as np
import pytest

from flexpath.conventions import CYCLE_S
from flexpath.paths import BUILTIN_PATHS, NAMED_PATHS, TEST_PATHS, PathError, load_path
from flexpath.paths.builtin import builtin_path
from flexpath.paths.program import builtin_program, plan_program
from flexpath.robot.model import RobotModel
from flexpath.robot.params import load_robot


@pytest.fixture(scope="module")
def model() -> RobotModel:
    return RobotModel.from_params(load_robot("kr6"))


@pytest.fixture(scope="module")
def test_paths(model):
    return {name: load_path(name, model) for name in TEST_PATHS}


def test_test_paths_are_named_but_not_builtins():
    assert set(TEST_PATHS) == {"vertical_circle", "inclined_circle", "vertical_loop", "corners", "iso9283"}
    assert not set(TEST_PATHS) & set(BUILTIN_PATHS)
    assert NAMED_PATHS == BUILTIN_PATHS + TEST_PATHS


@pytest.mark.parametrize("name", TEST_PATHS)
def test_test_paths_plan_within_the_limits(test_paths, model, name):
    p = test_paths[name]
    assert p.name == name and p.meta["builtin"] == name
    lim = model.limits
    assert np.all(p.q >= lim.lower) and np.all(p.q <= lim.upper)
    speed = np.abs(np.diff(p.q, axis=0)) / p.cycle_s
    assert np.all(speed <= lim.max_speed * (1 + 1e-3))
    # the shipped program, planned as a user's file would be
    again = plan_program(builtin_program(name), model, where=name, default_name=name)
    np.testing.assert_array_equal(again.q, p.q)
    # no TCP point in the plane of the training path 'reference' (z = 0.75 m) for long
    assert np.mean(np.abs(p.x[:, 2] - 0.75) < 0.01) < 0.2


def _tcp_speed(p):
    return np.linalg.norm(np.gradient(p.x, p.cycle_s, axis=0), axis=1)


def test_circles_lie_in_their_planes(test_paths):
    v = test_paths["vertical_circle"]
    np.testing.assert_allclose(v.x[:, 1], 0.35, atol=1e-9)  # the plane y = 0.35 m
    on = np.abs(np.linalg.norm(v.x[:, [0, 2]] - [0.95, 0.85], axis=1) - 0.15) < 1e-6
    assert on.sum() * CYCLE_S > 2.0 and np.all(_tcp_speed(v)[on] < 0.8 * 1.01)
    i = test_paths["inclined_circle"]
    n = np.array([0.0, -1.0, 1.0]) / np.sqrt(2.0)
    c = np.array([0.95, -0.19393, 0.75607])
    np.testing.assert_allclose((i.x - c) @ n, 0.0, atol=2e-5)  # the 45° plane
    on = np.abs(np.linalg.norm(i.x - c, axis=1) - 0.15) < 1e-4
    assert on.sum() * CYCLE_S > 2.0 and np.ptp(i.x[on, 2]) > 0.2


def test_vertical_loop_runs_its_tight_corners_at_speed(test_paths):
    p = test_paths["vertical_loop"]
    np.testing.assert_allclose(p.x[:, 1], -0.40, atol=1e-9)
    v = _tcp_speed(p)
    centres = [(0.87, 0.58), (0.87, 0.82), (0.53, 0.82), (0.53, 0.58)]
    for cx, cz in centres:
        on = np.abs(np.hypot(p.x[:, 0] - cx, p.x[:, 2] - cz) - 0.03) < 1e-4
        # inside the corner square of this arc
        on &= (np.sign(p.x[:, 0] - cx) == np.sign(cx - 0.70)) & (np.sign(p.x[:, 2] - cz) == np.sign(cz - 0.70))
        assert on.sum() >= 3, (cx, cz)
        assert v[on].min() > 0.5  # 0.6 m/s programmed: 12 m/s² in the corner


def test_corners_stop_exactly(test_paths):
    p = test_paths["corners"]
    v = _tcp_speed(p)
    for corner in ([1.15, 0.30, 0.95], [1.15, 0.0, 0.95], [0.85, 0.0, 0.95]):
        at = np.linalg.norm(p.x - corner, axis=1) < 1e-6  # reached (a sample within 1 µm) …
        assert at.any(), corner
        assert v[at].min() < 0.01  # … at rest: the samples either side are < 0.1 mm away
    # the zig-zag corners are rounded within 2 mm, without stopping (≈0.05 m/s: 6 m/s² on ≈1 mm)
    zig = np.linalg.norm(p.x - [1.05, -0.15, 0.95], axis=1)
    k = int(np.argmin(zig))
    assert 1e-4 < zig[k] < 2e-3 and v[k] > 0.02
    assert v.max() > 0.8


def test_unknown_name_lists_the_test_paths(model):
    with pytest.raises(PathError, match="vertical_loop"):
        builtin_path("vertical_loops", model)


def test_iso9283_lies_in_the_cubes_diagonal_plane(test_paths):
    """ISO 9283's path test: every point in the plane C1-C2-C7-C8, exact stops at E1…E4, the large
    (0.4 m) and the small (40 mm) circle about the plane's centre, run at speed."""
    p = test_paths["iso9283"]
    c = np.array([0.95, 0.0, 0.80])
    n = np.array([1.0, 0.0, -1.0]) / np.sqrt(2.0)
    np.testing.assert_allclose((p.x - c) @ n, 0.0, atol=1e-6)
    v = _tcp_speed(p)
    for corner in ([0.75, 0.20, 0.60], [1.15, 0.20, 1.00], [1.15, -0.20, 1.00]):
        at = np.linalg.norm(p.x - corner, axis=1) < 1e-6
        assert at.any() and v[at].min() < 0.01, corner
    r = np.linalg.norm(p.x - c, axis=1)
    for radius, speed in ((0.2, 0.8), (0.02, 0.15)):  # each at its centripetal limit
        on = np.abs(r - radius) < 1e-5
        assert np.ptp(p.x[on, 1]) > 1.8 * radius and np.median(v[on]) > speed, radius
    assert np.linalg.norm(p.x[-1] - c) < 1e-9 and v.max() > 1.2
