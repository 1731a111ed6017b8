"""``robot init`` on vendor URDFs: what it writes, what it refuses (fast: no training)."""

from __future__ import annotations

import pytest

from flexpath.cli.main import main
from flexpath.robot import derive
from flexpath.robot.params import load_robot

from urdfs import vendor_urdf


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
    from flexpath.robot.model import RobotModel
    from flexpath.robot.params import RobotSpecError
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
    from flexpath.paths.program import builtin_program
    from flexpath.paths.workspace import BASE_CLEARANCE_M, arm_geometry, place_program
    from flexpath.robot.model import RobotModel

    model = RobotModel.from_params(load_robot(str(ur5_file)))
    path = bi.builtin_path("calibration", model)
    place = path.meta["placement"]
    assert place["raised_to_m"] == BASE_CLEARANCE_M and "lift_m" not in place
    assert path.x[:, 2].min() == pytest.approx(BASE_CLEARANCE_M, abs=1e-6)
    home = model.params.arr("kinematics", "mastering_deg")
    geo = arm_geometry(model)
    assert place["scale"] == geo.scale  # the full box: nothing shrunk
    low = bi._plan("calibration", place_program(builtin_program("calibration"), geo, q_seed_deg=home),
                   model, path.cycle_s, "x", {})
    assert low.x[:, 2].min() < 0.0  # the rule alone goes below the base plane

    # the 14 static poses: those below the clearance raised to it, the others where the rule put them
    def poses(p):
        return np.array([p.x[int(round(0.5 * (a + b) / p.cycle_s))] for a, b in p.meta["holds"]])

    a, b = poses(path), poses(low)
    assert a.shape == b.shape == (14, 3)
    np.testing.assert_allclose(a[:, :2], b[:, :2], atol=1e-9)
    np.testing.assert_allclose(a[:, 2], np.maximum(b[:, 2], BASE_CLEARANCE_M), atol=1e-9)
    assert np.sum(b[:, 2] < BASE_CLEARANCE_M) == 5 and np.sum(a[:, 2] > BASE_CLEARANCE_M + 0.1) == 5
    ref = bi.builtin_path("reference", model)  # high enough already: not moved
    assert "lift_m" not in ref.meta["placement"] and ref.x[:, 2].min() > BASE_CLEARANCE_M


def test_a_path_is_lifted_as_a_whole_and_only_pose_programs_are_raised_pose_by_pose(ur5_file, monkeypatch):
    import numpy as np

    from flexpath.paths import builtin as bi
    from flexpath.paths.program import builtin_program
    from flexpath.paths.workspace import is_pose_program, raise_poses
    from flexpath.robot.model import RobotModel

    assert is_pose_program(builtin_program("calibration"))
    assert not is_pose_program(builtin_program("reference")) and not is_pose_program(builtin_program("circles"))
    prog = {"start": [0.0, 0.0, -0.1], "move": [{"type": "LIN", "to": [0.1, 0.0, 0.3]}, {"type": "WAIT", "time": 1.0}],
            "limits": {"blend": 0.0}}
    up = raise_poses(prog, 0.05)
    assert up["start"] == [0.0, 0.0, 0.05] and up["move"][0]["to"] == [0.1, 0.0, 0.3] and prog["start"][2] == -0.1
    assert not is_pose_program({**prog, "limits": {}})  # the default blend rounds the corners over
    model = RobotModel.from_params(load_robot(str(ur5_file)))
    ref = bi.builtin_path("reference", model)
    monkeypatch.setattr(bi, "base_lift", lambda z_min, gravity: 0.02)  # pretend reference is too low
    lifted = bi.builtin_path("reference", model)
    assert lifted.meta["placement"]["lift_m"] == 0.02 and "raised_to_m" not in lifted.meta["placement"]
    np.testing.assert_allclose(lifted.x.min(0) - ref.x.min(0), [0.0, 0.0, 0.02], atol=1e-6)
    np.testing.assert_allclose(lifted.x.max(0) - ref.x.max(0), [0.0, 0.0, 0.02], atol=1e-6)


def test_robot_check_flags_a_path_below_the_base_plane(ur5_file, monkeypatch, capsys):
    from flexpath.paths import builtin as bi

    assert main(["robot", "check", str(ur5_file)]) == 0
    assert "below the base plane" not in capsys.readouterr().out
    monkeypatch.setattr(bi, "base_lift", lambda z_min, gravity: 0.0)  # the placement rule alone
    main(["robot", "check", str(ur5_file)])
    out = " ".join(capsys.readouterr().out.split())
    assert "path calibration: the TCP goes to z = -0.0" in out and "below the base plane" in out


def _switch_lines(text: str) -> dict[tuple[str, str], object]:
    """The ``key = value`` lines of the optional physics in a robot file, by section."""
    import re
    import tomllib

    out, sec = {}, None
    for line in text.splitlines():
        if m := re.match(r"^\[(\w+)\]", line):
            sec = m.group(1)
        elif (m := re.match(r"^(\w+) = (.+)$", line)) and (sec, m.group(1)) in derive.SWITCH_RULES:
            out[(sec, m.group(1))] = tomllib.loads(f"v = {m.group(2)}")["v"]
    return out


def test_the_switch_rules_give_back_the_kr6_files_own_values():
    from importlib.resources import files

    from flexpath.robot.params import PHYSICS_SWITCHES, _builtin_data

    text = (files("flexpath.robot") / "data" / "kr6.toml").read_text(encoding="utf-8")
    values = _switch_lines(text)
    assert set(values) == set(derive.SWITCH_RULES) == set(PHYSICS_SWITCHES)  # every switch is on in kr6.toml
    assert derive.physics_switches(_builtin_data("kr6")) == values


def test_robot_init_writes_the_switches_on_and_commented_out_they_are_off(tmp_path, capsys):
    import numpy as np
    from urdfs import SHARED_URDF

    from flexpath.robot.model import RobotModel
    from flexpath.robot.stability import check_dynamics

    urdf = SHARED_URDF / "kuka_kr6_r900_2.urdf"
    if not urdf.is_file():
        pytest.skip(f"{urdf} not beside the checkout")
    f = tmp_path / "kr6r900.toml"
    assert main(["robot", "init", "--urdf", str(urdf), "--out", str(f)]) == 0
    text = f.read_text()
    on = load_robot(str(f))
    switches = _switch_lines(text)
    assert set(switches) == set(derive.SWITCH_RULES)
    assert all(on.data[sec][key] == switches[(sec, key)] for sec, key in derive.SWITCH_RULES)  # on
    assert switches == derive.physics_switches(on.data)  # the rules on this robot's own values
    assert on.data["controller"]["interpolation"] == "cubic_lookahead"
    tau = np.asarray(on.data["joints"]["torque_limit"], float)
    np.testing.assert_allclose(switches[("joints", "stiffness_knee_torque")], 0.1 * tau, rtol=5e-3)
    check_dynamics(on, RobotModel.from_params(on)).raise_if_invalid()  # the derived switches are a stable servo
    capsys.readouterr()
    assert main(["robot", "check", str(f)]) == 0
    out = capsys.readouterr().out
    # the rules' switches, and a KR AGILUS's wrist coupling (its published machine data)
    assert out.count("switched on, derived") == len(derive.SWITCH_RULES) + 1, out
    assert on.data["joints"]["wrist_coupling"] == list(derive.AGILUS_WRIST_COUPLING)
    assert "joints.wrist_coupling          switched on, derived (a KR AGILUS wrist" in out
    # commented out, a switch is off: the base kr6's own values (sized for its gears) are not inherited
    off_file = tmp_path / "off.toml"
    off_file.write_text("\n".join("# " + line if (line.split(" = ")[0] in {k for _, k in derive.SWITCH_RULES})
                                  else line for line in text.splitlines()) + "\n")
    off = load_robot(str(off_file))
    assert all(key not in off.data[sec] for sec, key in derive.SWITCH_RULES)
    capsys.readouterr()
    assert main(["robot", "check", str(off_file)]) == 0
    out = capsys.readouterr().out
    assert out.count("OFF (not in the file") == len(derive.SWITCH_RULES), out


def test_robot_init_couples_the_wrist_of_a_kuka_and_of_no_other_make(tmp_path, capsys):
    from urdfs import SHARED_URDF

    agilus = SHARED_URDF / "kuka_kr6_r900_2.urdf"
    if not agilus.is_file():
        pytest.skip(f"{agilus} not beside the checkout")
    # another KUKA: the same file named as a KR 16 from a support package that is not the AGILUS's
    kr16 = tmp_path / "kr16_2.urdf"
    kr16.write_text(agilus.read_text().replace('name="kr6_r900_2"', 'name="kr16_2"')
                    .replace("kuka_agilus_support", "kuka_kr16_support"))
    wrote = {}
    for urdf in (kr16, SHARED_URDF / "abb_irb120_3_58.urdf", SHARED_URDF / "fanuc_lrmate200id.urdf"):
        f = tmp_path / f"{urdf.stem}.toml"
        assert main(["robot", "init", "--urdf", str(urdf), "--out", str(f)]) == 0
        wrote[urdf.stem] = load_robot(str(f))
        capsys.readouterr()
        assert main(["robot", "check", str(f)]) == 0
        wrote[urdf.stem + ".check"] = capsys.readouterr().out
    ratios = wrote["kr16_2"].data["joints"]["gear_ratio"]
    assert wrote["kr16_2"].data["joints"]["wrist_coupling"] == derive.kuka_wrist_coupling(ratios)
    assert "switched on, derived (a KUKA wrist, the KR16's couplings per gear ratio)" in wrote["kr16_2.check"]
    for other in ("abb_irb120_3_58", "fanuc_lrmate200id"):
        assert "wrist_coupling" not in wrote[other].data["joints"]  # the base kr6's is not inherited
        assert "joints.wrist_coupling          OFF (not a KUKA robot" in wrote[other + ".check"]


@pytest.mark.parametrize("name, package, expect", [
    ("kr6_r900_2", "kuka_agilus_support", "agilus"),
    ("kuka_kr6r900sixx", "kuka_kr6_support", "agilus"),   # first-generation AGILUS: sixx
    ("kr10_r1100_2", "kuka_kr10_support", "agilus"),      # a KR 10 R1100 by its name alone
    ("kr210_r2700_2", "kuka_kr210_support", "kuka"),
    ("my_cell", "kuka_kr16_support", "kuka"),             # the packages say KUKA
    ("kr16_2", "cell_meshes", "kuka"),                    # the name says KUKA
    ("ur5", "ur_description", None),
    ("krypton_arm", "krypton_description", None),         # "kr" without a number is no KUKA
])
def test_the_wrist_coupling_rule_reads_the_make_from_the_urdfs_name_and_packages(tmp_path, name, package, expect):
    urdf = tmp_path / "a.urdf"
    urdf.write_text(f'<robot name="{name}"><link name="base"><visual><geometry>'
                    f'<mesh filename="package://{package}/meshes/base.stl"/></geometry></visual></link></robot>')
    ratios = [160.0, 160.0, 150.0, 100.0, 100.0, 80.0]
    coupling, why = derive.wrist_coupling_rule(urdf, ratios)
    want = {"agilus": list(derive.AGILUS_WRIST_COUPLING), "kuka": derive.kuka_wrist_coupling(ratios), None: None}
    assert coupling == want[expect], why
