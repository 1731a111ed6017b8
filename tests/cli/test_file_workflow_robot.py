"""The file workflow takes the robot and the calibration from what it is given (issue 26, items 1, 2, 4, 6).

One module-scoped UR10 cell (the twin playing it, as ``examples/file_loop.sh`` does): a robot file from
example-robot-data's URDF, the calibration run, one measured run with excitation, imported.
"""

from __future__ import annotations

import contextlib
import json
import shutil

import pytest

from flexpath.cli.main import main
from urdfs import vendor_urdf


def _cli(capsys, *argv) -> tuple[int, str]:
    capsys.readouterr()
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out + out.err


@pytest.fixture(scope="module")
def ur10_cell(tmp_path_factory):
    """A UR10 cell through files, made in ``cell/`` with relative names (as a user types them)."""
    d = tmp_path_factory.mktemp("ur10") / "cell"
    d.mkdir()
    with contextlib.chdir(d):
        steps = [
            ["robot", "init", "--urdf", str(vendor_urdf("ur10_robot.urdf")), "--out", "ur10.toml"],
            ["export", "--standard", "--path", "calibration", "--robot", "ur10.toml", "--out", "cal.csv"],
            ["simulate", "--commands", "cal.csv", "--robot", "ur10.toml", "--seed", "11",
             "--out-joints", "cal_joints.csv", "--out-tracker", "cal_tracker.csv"],
            ["calibrate", "--tracker", "cal_tracker.csv", "--joints", "cal_joints.csv", "--robot", "ur10.toml",
             "--out", "tracker.toml"],
            ["export", "--standard", "--path", "reference", "--excitation", "--robot", "ur10.toml",
             "--out", "c0.csv"],
            ["simulate", "--commands", "c0.csv", "--robot", "ur10.toml", "--seed", "11",
             "--out-joints", "j0.csv", "--out-tracker", "t0.csv"],
            ["import", "--commands", "c0.csv", "--joints", "j0.csv", "--tracker", "t0.csv",
             "--calibration", "tracker.toml", "--out", "run0.h5"],
        ]
        for argv in steps:
            assert main(argv) == 0, argv
    return d


# --- item 1: calibrate takes the robot from the commands' sidecar; a wrong robot is refused ---------------


def test_calibrate_takes_the_robot_from_the_commands_sidecar(ur10_cell, capsys, tmp_path):
    out = tmp_path / "cal.toml"
    code, text = _cli(capsys, "calibrate", "--tracker", ur10_cell / "cal_tracker.csv", "--joints",
                      ur10_cell / "cal_joints.csv", "--commands", ur10_cell / "cal.csv", "--out", out, "--json", "-")
    assert code == 0, text
    doc = json.loads(text[text.index("{"):])
    assert doc["rms_residual_mm"] < 2.0, doc["rms_residual_mm"]  # the UR10's kinematics, not the KR6's


def test_calibrate_with_the_wrong_robot_refuses_naming_the_causes(ur10_cell, capsys, tmp_path):
    out = tmp_path / "cal.toml"
    code, text = _cli(capsys, "calibrate", "--tracker", ur10_cell / "cal_tracker.csv", "--joints",
                      ur10_cell / "cal_joints.csv", "--out", out)  # no --robot, no --commands: the KR6 assumed
    assert code != 0, text
    assert not out.exists()
    err = text[text.index("error:"):]
    causes = [err.index(w) for w in ("robot", "tool frame", "pair", "unit")]
    assert causes == sorted(causes), err  # named in this order


def test_a_contradiction_of_sidecar_and_robot_is_refused_naming_both(ur10_cell, capsys, tmp_path):
    code, text = _cli(capsys, "calibrate", "--tracker", ur10_cell / "cal_tracker.csv", "--joints",
                      ur10_cell / "cal_joints.csv", "--commands", ur10_cell / "cal.csv", "--robot", "kr6",
                      "--out", tmp_path / "cal.toml")
    assert code != 0 and "kr6#" in text and "ur10#" in text, text


# --- item 2: a record read from another directory ----------------------------------------------------


def test_a_record_is_read_from_another_directory(ur10_cell, capsys, tmp_path):
    with contextlib.chdir(tmp_path):
        code, text = _cli(capsys, "train", "--records", ur10_cell / "run0.h5", "--mode", "external",
                          "--calibration", ur10_cell / "tracker.toml", "--out", "ctrl.json", "--json", "-")
        assert code == 0, text
        assert json.loads(text[text.index("{"):])["robot"].endswith("ur10.toml")
        # another ur10.toml here, of another type (a KR6 under that name): refused, naming both
        (tmp_path / "ur10.toml").write_text('base = "kr6"\nname = "ur10"\n')
        (tmp_path / "c0.csv").write_bytes((ur10_cell / "c0.csv").read_bytes())
        meta = json.loads((ur10_cell / "c0.meta.json").read_text())
        meta["robot"] = "ur10.toml"  # as a sidecar written before the paths were stored resolved would say
        (tmp_path / "c0.meta.json").write_text(json.dumps(meta))
        code, text = _cli(capsys, "import", "--commands", "c0.csv", "--joints", ur10_cell / "j0.csv",
                          "--out", "run.h5")
    assert code != 0, text
    assert text.count("ur10#") >= 2 and "type" in text, text


# --- item 6: train --records takes the calibration from the records -----------------------------------


def test_train_records_takes_the_calibration_of_the_records(ur10_cell, capsys, tmp_path):
    given, found = tmp_path / "given.json", tmp_path / "found.json"
    code, text = _cli(capsys, "train", "--records", ur10_cell / "run0.h5", "--mode", "external",
                      "--calibration", ur10_cell / "tracker.toml", "--out", given)
    assert code == 0, text
    code, text = _cli(capsys, "train", "--records", ur10_cell / "run0.h5", "--mode", "external", "--out", found)
    assert code == 0, text
    assert "static compensation" in text and "tracker.toml" in text, text
    assert json.loads(found.read_text())["static"] == json.loads(given.read_text())["static"]
    # the calibration file changed since the import, or is gone: said, and refused
    cal = tmp_path / "tracker.toml"
    shutil.copy(ur10_cell / "tracker.toml", cal)
    code, text = _cli(capsys, "import", "--commands", ur10_cell / "c0.csv", "--joints", ur10_cell / "j0.csv",
                      "--tracker", ur10_cell / "t0.csv", "--calibration", cal, "--out", tmp_path / "run0.h5")
    assert code == 0, text
    with open(cal, "a") as f:
        f.write("\n# edited\n")
    code, text = _cli(capsys, "train", "--records", tmp_path / "run0.h5", "--mode", "external",
                      "--out", tmp_path / "x.json")
    assert code != 0 and "changed" in text and "tracker.toml" in text, text
    cal.unlink()
    code, text = _cli(capsys, "train", "--records", tmp_path / "run0.h5", "--mode", "external",
                      "--out", tmp_path / "x.json")
    assert code != 0 and "gone" in text and "--calibration" in text, text
    code, text = _cli(capsys, "train", "--records", tmp_path / "run0.h5", "--mode", "external", "--no-static",
                      "--out", tmp_path / "y.json")
    assert code == 0 and "static compensation off" in text, text


# --- item 4: every printed error says which one it is ----------------------------------------------


def test_printed_errors_are_named(ur10_cell, capsys, tmp_path):
    code, text = _cli(capsys, "import", "--commands", ur10_cell / "c0.csv", "--joints", ur10_cell / "j0.csv",
                      "--tracker", ur10_cell / "t0.csv", "--calibration", ur10_cell / "tracker.toml",
                      "--out", tmp_path / "r.h5")
    assert code == 0, text
    assert "desired−external" in text and "desired−motor" in text
    assert "desired−arm" not in text  # an import has no true arm: its "arm" would only repeat the tracker
    code, text = _cli(capsys, "train", "--records", ur10_cell / "run0.h5", "--mode", "external",
                      "--calibration", ur10_cell / "tracker.toml", "--out", tmp_path / "c.json")
    assert code == 0, text
    flat = " ".join(text.split())  # (the console wraps long lines)
    assert "error of run0.h5 (desired−external estimated as encoders + Δx from run0.h5" in flat, flat
