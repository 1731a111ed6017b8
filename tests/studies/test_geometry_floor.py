"""The geometry floor: what a unit's link lengths and encoder zeros leave under any controller of its type."""

from __future__ import annotations

import pytest

from flexpath.studies.compare import compare
from flexpath.studies.geometry import geometry_floor
from rsi_fixtures import make_path, trained_controller

#: A KR6 type whose units differ only in geometry (link lengths, encoder zeros), ``SCALE`` × the KR6's tolerances.
TYPE_TOML = """\
base = "kr6"
name = "{name}"
[variant]
gear_stiffness_rel = 0.0
gear_damping_rel = 0.0
friction_rel = 0.0
motor_inertia_rel = 0.0
link_length_abs = {link}
encoder_offset_abs_deg = {zero}
"""


def geometry_type(tmp_path, scale: float) -> str:
    f = tmp_path / f"geo{scale:g}.toml"
    f.write_text(TYPE_TOML.format(name=f"geo{scale:g}", link=0.0005 * scale, zero=0.01 * scale))
    return str(f)


def test_the_nominal_robot_has_no_floor_and_a_units_floor_scales_with_its_geometry(tmp_path):
    path = make_path(0.012, name="training")
    assert geometry_floor("kr6", path).rms_mm == 0.0
    one = geometry_floor(geometry_type(tmp_path, 1.0) + ":variant=3", path).rms_mm
    two = geometry_floor(geometry_type(tmp_path, 2.0) + ":variant=3", path).rms_mm
    # the same draws, twice the deviations: the floor is the (linear) geometry error, nothing else
    assert 0.02 < one < 0.5
    assert two == pytest.approx(2.0 * one, rel=0.02)
    # the gears' scatter moves only the mastering offset: a KR6 unit's floor is near its geometry-only twin's
    assert geometry_floor("kr6:variant=3", path).rms_mm == pytest.approx(one, rel=0.3)


def test_no_controller_of_the_type_beats_a_units_floor_and_without_the_geometry_it_does(tmp_path):
    path = make_path(0.012, name="training")
    ctrl = trained_controller(0.012)
    floor = geometry_floor("kr6:variant=3", path).rms_mm
    on_unit = compare(ctrl, "kr6:variant=3", path, seed=100).controller.desired_arm.rms_mm
    no_geo = geometry_type(tmp_path, 0.0) + ":variant=3"
    on_nominal_geometry = compare(ctrl, no_geo, path, seed=100).controller.desired_arm.rms_mm
    assert geometry_floor(no_geo, path).rms_mm == 0.0
    assert on_unit >= 0.9 * floor          # the unit's geometry is a floor ...
    # ... and the same unit without it (same gears, friction, scatter) gains at least half the floor
    assert on_nominal_geometry < on_unit - 0.5 * floor
