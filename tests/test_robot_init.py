"""``robot init`` on vendor URDFs: what it writes, what it refuses (fast: no training)."""

from __future__ import annotations

import pytest

from flexpath.cli.main import main
from flexpath.robot import derive
from flexpath.robot.params import load_robot

from test_simulate import vendor_urdf


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


def test_a_file_that_fails_validation_is_never_put_in_place(tmp_path, capsys, monkeypatch):
    urdf = vendor_urdf("ur5_robot.urdf")
    f = tmp_path / "ur5.toml"
    assert main(["robot", "init", "--urdf", str(urdf), "--out", str(f)]) == 0
    good = f.read_text()
    load_robot(str(f))
    real = derive.robot_file_text
    monkeypatch.setattr(derive, "robot_file_text",
                        lambda *a, **k: real(*a, **k) + "\n[bogus_section]\nx = 1\n")
    capsys.readouterr()
    assert main(["robot", "init", "--urdf", str(urdf), "--out", str(f), "--force"]) == 2
    err = _one_line(capsys)
    assert "ur5.toml" in err and ".tmp" not in err
    assert f.read_text() == good  # the old file is untouched
    g = tmp_path / "new.toml"
    assert main(["robot", "init", "--urdf", str(urdf), "--out", str(g)]) == 2
    capsys.readouterr()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ur5.toml"]  # nothing left behind


PANDA_LOCKS = ["--lock", "panda_joint7=0.785", "--lock", "panda_finger_joint2=0.02"]


@pytest.mark.parametrize("lock, needle", [
    ("panda_finger_joint1=0.05", "panda_finger_joint1 = 0.05 is outside the joint's range [0, 0.04]"),
    ("panda_finger_joint1=-0.01", "panda_finger_joint1 = -0.01 is outside the joint's range [0, 0.04]"),
])
def test_a_lock_value_outside_the_joints_urdf_range_is_one_line(tmp_path, capsys, lock, needle):
    urdf = vendor_urdf("ur5_robot.urdf").parents[2] / "panda_description/urdf/panda.urdf"
    if not urdf.is_file():
        pytest.skip("example-robot-data has no panda.urdf")
    f = tmp_path / "panda.toml"
    assert main(["robot", "init", "--urdf", str(urdf), "--tcp", "panda_hand_tcp", *PANDA_LOCKS,
                 "--lock", lock, "--out", str(f)]) == 2
    err = _one_line(capsys)
    assert needle in err and "panda.urdf" in err and not f.exists()
    assert main(["robot", "init", "--urdf", str(urdf), "--tcp", "panda_hand_tcp", *PANDA_LOCKS,
                 "--lock", "panda_finger_joint1=0.04", "--out", str(f)]) == 0  # the range's end is in it


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_a_non_finite_lock_value_is_refused(tmp_path, capsys, value):
    with pytest.raises(SystemExit):
        main(["robot", "init", "--urdf", str(vendor_urdf("ur5_robot.urdf")), "--lock", f"x={value}",
              "--out", str(tmp_path / "a.toml")])
    assert "finite VALUE" in capsys.readouterr().err


def test_without_a_tool_frame_the_file_names_the_frame_used_and_the_note_says_how_to_choose(tmp_path, capsys):
    text = vendor_urdf("ur5_robot.urdf").read_text()
    urdf = tmp_path / "ur5_bare.urdf"  # the UR5 with its tool frames renamed
    urdf.write_text(text.replace('"ee_link"', '"wrist_cap"').replace('"tool0"', '"mount_plate"'))
    f = tmp_path / "bare.toml"
    assert main(["robot", "init", "--urdf", str(urdf), "--out", str(f)]) == 0
    out = " ".join(capsys.readouterr().err.split())  # the console (stderr) wraps long lines
    note = out[out.index("no tool frame"):out.index("wrote")]
    assert "tcp_frame = 'wrist_3_joint'" in note and "wrist_cap" in note and "--tcp FRAME" in note
    written = f.read_text()
    assert 'tcp_frame = "wrist_3_joint"' in written and 'tcp_frame = "tool0"' not in written
    assert load_robot(str(f)).data["tcp_frame"] == "wrist_3_joint"
    # with a tool frame there is no such note, and the file keeps the default
    g = tmp_path / "ur5.toml"
    assert main(["robot", "init", "--urdf", str(vendor_urdf("ur5_robot.urdf")), "--out", str(g)]) == 0
    assert "no tool frame" not in capsys.readouterr().err
    assert "\ntcp_frame" not in g.read_text()


def test_an_unreachable_home_pose_suggests_the_tool_frame(monkeypatch):
    from flexpath.paths.ik import NumericIK, PathError
    from flexpath.robot import RobotModel, RobotSpecError
    from flexpath.robot.derive import home_pose

    def never(self, *a, **k):
        raise PathError("out of reach")

    monkeypatch.setattr(NumericIK, "solve", never)
    with pytest.raises(RobotSpecError, match=r"mastering_deg by hand, or, if the tool frame .* pass --tcp FRAME"):
        home_pose(RobotModel.from_params(load_robot("kr6")))


@pytest.fixture(scope="module")
def ur5_file(tmp_path_factory):
    f = tmp_path_factory.mktemp("ur5") / "ur5.toml"
    assert main(["robot", "init", "--urdf", str(vendor_urdf("ur5_robot.urdf")), "--out", str(f)]) == 0
    return f


def test_placed_paths_keep_the_tcp_above_the_base_plane(ur5_file):
    import numpy as np

    from flexpath.paths import builtin as bi
    from flexpath.paths.io import builtin_program
    from flexpath.paths.workspace import BASE_CLEARANCE_M, arm_geometry, place_program
    from flexpath.robot import RobotModel

    model = RobotModel.from_params(load_robot(str(ur5_file)))
    path = bi.builtin_path("calibration", model)
    lift = path.meta["placement"]["lift_m"]
    assert path.x[:, 2].min() == pytest.approx(BASE_CLEARANCE_M, abs=1e-6) and lift > BASE_CLEARANCE_M
    # the same program as the rule places it, shifted up as a whole
    home = model.params.arr("kinematics", "mastering_deg")
    geo = arm_geometry(model)
    shrink = path.meta["placement"]["scale"] / geo.scale  # lifted, the full scale may not fit
    low = bi._plan("calibration", place_program(builtin_program("calibration"), geo, shrink=shrink,
                                                q_seed_deg=home), model, path.cycle_s, "x", {})
    assert low.x[:, 2].min() < 0.0  # the rule alone goes below the base plane
    # the 14 static poses, shifted up by the lift (the timing between them may differ: the joint
    # speed reserve of a placed path binds at other places on the lifted moves)
    def poses(p):
        return np.array([p.x[int(round(0.5 * (a + b) / p.cycle_s))] for a, b in p.meta["holds"]])

    assert len(path.meta["holds"]) == len(low.meta["holds"]) == 14
    np.testing.assert_allclose(poses(path) - poses(low), np.broadcast_to([0.0, 0.0, lift], (14, 3)), atol=1e-9)
    ref = bi.builtin_path("reference", model)  # high enough already: not moved
    assert "lift_m" not in ref.meta["placement"] and ref.x[:, 2].min() > BASE_CLEARANCE_M


def test_robot_check_flags_a_path_below_the_base_plane(ur5_file, monkeypatch, capsys):
    from flexpath.paths import builtin as bi

    assert main(["robot", "check", str(ur5_file)]) == 0
    assert "below the base plane" not in capsys.readouterr().out
    monkeypatch.setattr(bi, "base_lift", lambda z_min, gravity: 0.0)  # the placement rule alone
    main(["robot", "check", str(ur5_file)])
    out = " ".join(capsys.readouterr().out.split())
    assert "path calibration: the TCP goes to z = -0.0" in out and "below the base plane" in out
