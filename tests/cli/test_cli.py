"""The command line, called as a user would (patched argv through main())."""

from __future__ import annotations

import json

import numpy as np
import pytest

from flexpath.cli.main import main


def _json(capsys, argv):
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def test_simulate_json_has_table1_keys_and_iso9283(capsys):
    out = _json(capsys, ["simulate", "--robot", "kr6", "--path", "reference", "--repeats", "3", "--json", "-"])
    for key in ("desired_motor", "motor_arm", "desired_arm"):
        assert set(out[key]) >= {"rms_mm", "max_mm"} and out[key]["rms_mm"] > 0
    assert 0 < out["iso9283"]["rt_p_mm"] < out["iso9283"]["at_p_mm"]


def test_robot_show_prints_the_variant(capsys):
    assert main(["robot", "show", "kr6:variant=7"]) == 0
    text = capsys.readouterr().out
    assert "variant_seed = 7" in text and "gear_stiffness" in text


def test_path_show_writes_csv(tmp_path, capsys):
    f = tmp_path / "ref.csv"
    assert main(["path", "show", "reference", "--csv", str(f)]) == 0
    header = [ln for ln in f.read_text().splitlines() if not ln.startswith("#")][0]
    assert header.startswith("t,x,y,z")


def test_train_then_evaluate(tmp_path, capsys):
    ctrl = tmp_path / "ctrl.json"
    out = _json(capsys, ["train", "--robot", "kr6", "--path", "reference", "--mode", "internal", "--frame", "pose",
                         "--max-iterations", "2", "--out", str(ctrl), "--json", "-"])
    assert out["tracker_runs"] == 0 and out["encoder_runs"] >= 2
    assert out["settings"]["frame"] == "pose"
    ev = _json(capsys, ["evaluate", "--controller", str(ctrl), "--robot", "kr6", "--path", "reference",
                        "--json", "-"])
    assert set(ev) >= {"standard", "controller", "reduction"}
    assert ev["reduction"]["desired_motor"] > 0.5
    split = ev["band_split"]
    assert split["split_hz"] == 6.0
    for who in ("standard", "controller"):  # the two parts make up the desired−arm rms
        parts = np.hypot(split[who]["below_rms_mm"], split[who]["above_rms_mm"])
        assert parts == pytest.approx(ev[who]["desired_arm"]["rms_mm"], rel=0.1)
    # an existing controller file is not overwritten
    assert main(["train", "--path", "reference", "--out", str(ctrl)]) == 2
    assert "exists" in capsys.readouterr().err


def test_train_with_the_generalisation_structure_writes_version_3(tmp_path, capsys):
    ctrl = tmp_path / "ctrl.json"
    out = _json(capsys, ["train", "--robot", "kr6", "--path", "reference", "--max-iterations", "2",
                         "--schedule-feature", "joint_inertia", "--model-inverse-below-deg", "15", "--no-static",
                         "--model-prior", "1e-3", "--out", str(ctrl), "--json", "-"])
    assert out["settings"]["schedule_feature"] == "joint_inertia" and out["settings"]["model_prior"] == 1e-3
    assert out["settings"]["model_inverse_below_deg"] == 15.0 and out["settings"]["static"] is False
    doc = json.loads(ctrl.read_text())
    assert doc["version"] == 6 and doc["schedule"]["feature"] == "joint_inertia" and "static" not in doc
    ev = _json(capsys, ["evaluate", "--controller", str(ctrl), "--path", "vertical_loop", "--seed", "100",
                        "--json", "-"])
    assert ev["reduction"]["desired_arm"] > 0.3  # applied (a 2-iteration controller)


@pytest.mark.parametrize("argv, needle", [
    (["simulate", "--robot", "kr9", "--path", "reference"], "unknown robot"),
    (["simulate", "--path", "nowhere"], "nowhere"),
    (["evaluate", "--controller", "missing.json", "--path", "reference"], "missing.json"),
    (["train", "--path", "reference", "--frame", "pose", "--out", "never.json"], "--frame applies to --mode internal"),
    (["train", "--path", "reference", "--model-inverse-below-deg", "-1", "--out", "never.json"],
     "--model-inverse-below-deg must be >= 0"),
    (["train", "--path", "reference", "--model-prior", "-1", "--out", "never.json"], "--model-prior must be >= 0"),
])
def test_bad_input_gives_a_clear_error(capsys, argv, needle):
    assert main(argv) == 2
    assert needle in capsys.readouterr().err


def test_cli_defaults_are_the_settings_defaults():
    """`train` and `refine` spell their defaults out (the CLI imports no learning code to build its
    parser); each must be the settings dataclass's own, so a changed default cannot drift apart."""
    from flexpath.cli import train as train_cli
    from flexpath.cli.main import build_parser
    from flexpath.training.settings import TrainSettings
    from flexpath.training.refine import RefineSettings

    parser = build_parser()
    args = parser.parse_args(["train", "--path", "reference", "--out", "c.json"])
    ts = TrainSettings()
    structure = train_cli._structure(args)
    assert args.mode == ts.mode and args.frame == ts.frame and args.max_iterations == ts.max_iterations
    for key, value in structure.items():
        assert value == getattr(ts, key), key
    assert args.schedule_feature is None and not ts.schedule
    args = parser.parse_args(["refine", "--path", "reference", "--out", "r.json"])
    rs = RefineSettings()
    assert (args.mode, args.max_encoder_runs, args.arm_model, args.step, not args.no_final_check) == (
        rs.train.mode, rs.max_encoder_runs, rs.arm_model, rs.step, rs.final_check)
