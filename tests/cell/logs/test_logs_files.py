"""File-level tests of flexpath.cell.logs: damaged joint logs and tracker exports, mappings, command files.

No simulation here: the signals are smooth synthetic trajectories, so every
test runs in milliseconds.  Each kind of damage is either refused with its
row numbers in the message or reported (with rows) and handled as
documented — masked, never invented.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from flexpath.conventions import CYCLE_FAST_S, CYCLE_S, DEG_TO_RAD
from flexpath.cell.logs import (
    ColumnMap,
    LogError,
    format_rows,
    make_commands,
    read_commands,
    read_joint_log,
    read_table,
    read_tracker_log,
    resample_joints,
    sidecar_path,
    write_commands,
    write_joint_log,
    write_tracker_log,
)
from flexpath.cell.logs.mapping import split_unit
from flexpath.method.calibration import Calibration
from flexpath.method.clock import to_robot
from flexpath.records import TrackerData

N = 200  # command cycles of the synthetic runs


def smooth_joints(t: np.ndarray) -> np.ndarray:
    """(len(t), 6) smooth joint angles, rad."""
    f = np.array([0.3, 0.5, 0.7, 0.2, 0.9, 0.4])
    return 0.4 * np.sin(2 * np.pi * f * t[:, None] + np.arange(6)) + np.array([0.1, -1.0, 1.5, 0.0, 0.8, 0.2])


def tcp_track(t: np.ndarray) -> np.ndarray:
    """(len(t), 3) TCP in a tracker frame, m (about 1.5 m from its origin)."""
    return np.c_[1.2 + 0.1 * np.cos(2 * t), -0.8 + 0.1 * np.sin(2 * t), 0.5 + 0.05 * t]


@pytest.fixture
def joint_lines(tmp_path):
    """Lines of a clean joint log (t_ms, A1..A6 in degrees) of N cycles, and the true q."""
    t = np.arange(N) * CYCLE_S
    q = smooth_joints(t)
    path = write_joint_log(tmp_path / "clean.csv", t, q, names=tuple(f"A{j}_deg" for j in range(1, 7)))
    return path.read_text().splitlines(), q


def write_lines(tmp_path, name: str, lines: list[str]):
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return path


def resampled(path, **kwargs):
    log = read_joint_log(path, **kwargs)
    q, report = resample_joints(log, n=N, cycle_s=CYCLE_S)
    return q, report


# --- tables, names, mappings -------------------------------------------------------------------


def test_format_rows_and_unit_suffixes():
    assert format_rows([7]) == "row 7"
    assert format_rows([9, 7, 8, 12]) == "rows 7–9, 12"
    assert split_unit("t_ms") == ("t", "ms")
    assert split_unit("X [mm]") == ("x", "mm")
    assert split_unit("A1 (°)") == ("a1", "deg")
    assert split_unit("A1") == ("a1", None)
    assert split_unit("time") == ("time", None)


def test_separator_decimal_comma_and_truncated_last_line(tmp_path):
    path = write_lines(tmp_path, "eu.csv", ["# preamble", "Zeit;X;Y;Z", "0,004;1,5;2,0;0,25",
                                           "0,008;1,6;2,1;0,26", "0,012;1,7"])
    table = read_table(path, decimal=",")
    assert table.header == ("Zeit", "X", "Y", "Z")
    np.testing.assert_allclose(table.values, [[0.004, 1.5, 2.0, 0.25], [0.008, 1.6, 2.1, 0.26]])
    assert table.rows.tolist() == [3, 4]
    assert [i.kind for i in table.issues] == ["truncated"] and table.issues[0].rows == (5,)


def test_bad_cells_and_rows_are_refused_with_row_and_column(tmp_path):
    path = write_lines(tmp_path, "bad.csv", ["t,A1,A2,A3,A4,A5,A6", "0,1,2,3,4,5,6", "12,1,2,x3,4,5,6"])
    with pytest.raises(LogError, match=r"row 3, column 'A3': 'x3' is not a number"):
        read_table(path)
    path = write_lines(tmp_path, "short.csv", ["t,A1,A2,A3,A4,A5,A6", "0,1,2,3,4,5", "12,1,2,3,4,5,6"])
    with pytest.raises(LogError, match=r"row 2 has 6 values but the header has 7 columns"):
        read_table(path)


def test_mapping_file_selects_columns_units_and_separator(tmp_path):
    t = np.arange(N) * CYCLE_S
    q = smooth_joints(t)
    lines = ["controller export v2", "garbage;line"]  # two preamble lines, then no header
    lines += [";".join([f"{1000 * tk:.3f}", "7", *(f"{v:.10f}".replace(".", ",") for v in row)])
              for tk, row in zip(t, q)]
    path = write_lines(tmp_path, "krc.txt", lines)
    mapping = write_lines(tmp_path, "columns.toml", [
        "[joints]", 'separator = ";"', 'decimal = ","', "skip_rows = 2", "header = false",
        "time = 1", "time_unit = \"ms\"", "columns = [3, 4, 5, 6, 7, 8]", 'unit = "rad"'])
    cmap = ColumnMap.from_toml(mapping)
    q_back, _ = resampled(path, fmt=cmap.joints)
    np.testing.assert_allclose(q_back, q, atol=1e-9)


def test_mapping_mistakes_are_refused_naming_the_key(tmp_path):
    bad = write_lines(tmp_path, "m1.toml", ["[joints]", 'unit = "grad"'])
    with pytest.raises(LogError, match=r"\[joints\]: unit = 'grad'; use one of 'rad', 'deg'"):
        ColumnMap.from_toml(bad)
    bad = write_lines(tmp_path, "m2.toml", ["[tracker]", 'colums = ["X", "Y", "Z"]'])
    with pytest.raises(LogError, match=r"unknown key 'colums'"):
        ColumnMap.from_toml(bad)
    bad = write_lines(tmp_path, "m3.toml", ["[joints]", 'columns = ["A1", "A2"]'])
    with pytest.raises(LogError, match="6 joint columns"):
        ColumnMap.from_toml(bad)


# --- joint logs ---------------------------------------------------------------------------------


def test_clean_joint_log_round_trip(tmp_path, joint_lines):
    lines, q = joint_lines
    q_back, report = resampled(write_lines(tmp_path, "j.csv", lines))
    np.testing.assert_allclose(q_back, q, atol=1e-8)  # 7 decimals of a degree
    assert report.issues == () and report.info["resample"] == "snap"
    assert report.info["unit"] == "deg" and report.info["time_unit"] == "ms"


def test_joint_units_inferred_from_the_commands(tmp_path):
    t = np.arange(N) * CYCLE_S
    q = 0.05 * smooth_joints(t)  # small angles: |q| < 2π in degrees too
    path = write_joint_log(tmp_path / "j.csv", t, q, unit="deg", time_unit="s", time_name="time")
    log = read_joint_log(path, q_reference=q, duration_s=N * CYCLE_S)
    np.testing.assert_allclose(log.q, q, atol=1e-8)
    notes = log.report.of_kind("unit")
    assert len(notes) == 2 and "read as s" in notes[0].message and "read as deg" in notes[1].message
    assert all(i.is_note for i in notes)


def test_nan_row_is_reported_and_one_missing_cycle_bridged(tmp_path, joint_lines):
    lines, q = joint_lines
    cells = lines[50].split(",")
    cells[3] = "nan"
    lines[50] = ",".join(cells)  # line 51 = cycle 49
    q_back, report = resampled(write_lines(tmp_path, "j.csv", lines))
    nan = report.of_kind("nan")
    assert nan[0].rows == (51,) and "A3_deg" in nan[0].message
    gap = report.of_kind("gap")
    assert any("bridged by a cubic spline" in g.message for g in gap)
    linear = 0.5 * (q[48] + q[50])
    assert np.max(np.abs(q_back[49] - q[49])) < 0.05 * np.max(np.abs(linear - q[49]))  # better than a chord
    np.testing.assert_allclose(np.delete(q_back, 49, 0), np.delete(q, 49, 0), atol=1e-8)


def test_many_lost_rows_are_bridged_and_reported_once(tmp_path, joint_lines):
    lines, q = joint_lines
    lost = set(range(20, 190, 10))  # 17 isolated rows lost
    kept = [ln for i, ln in enumerate(lines) if i not in lost]
    q_back, report = resampled(write_lines(tmp_path, "j.csv", kept))
    gaps = report.of_kind("gap")
    assert len(gaps) == 2  # one finding when reading, one when resampling: not one per gap
    assert "17 gap(s)" in gaps[0].message and "17 command cycle(s) missing in 17 stretch(es)" in gaps[1].message
    assert np.max(np.abs(q_back - q)) < 2e-5  # one 12 ms cycle bridged on a smooth motion


def test_long_gap_is_refused_not_invented(tmp_path, joint_lines):
    lines, _ = joint_lines
    del lines[60:65]  # cycles 59–63: lines 60 and 61 of the damaged file bracket the gap
    log = read_joint_log(write_lines(tmp_path, "j.csv", lines))
    assert log.report.of_kind("gap")[0].rows == (60, 61)
    with pytest.raises(LogError, match=r"rows 60–61: 5 command cycles missing .* never invents") as info:
        resample_joints(log, n=N, cycle_s=CYCLE_S)
    assert info.value.report.fatal[0].kind == "gap"


def test_duplicated_stamps_dropped_or_refused(tmp_path, joint_lines):
    lines, q = joint_lines
    same = lines[:31] + [lines[30]] + lines[31:]  # line 32 repeats line 31
    q_back, report = resampled(write_lines(tmp_path, "dup.csv", same))
    assert report.of_kind("duplicate")[0].rows == (32,)
    np.testing.assert_allclose(q_back, q, atol=1e-8)
    other = lines[30].split(",")
    other[1] = "0.0"
    diff = lines[:31] + [",".join(other)] + lines[31:]
    with pytest.raises(LogError, match=r"rows 31–32: the same time stamp .* different joint angles"):
        read_joint_log(write_lines(tmp_path, "dup2.csv", diff))


def test_out_of_order_rows_are_sorted_and_reported(tmp_path, joint_lines):
    lines, q = joint_lines
    lines[40], lines[41] = lines[41], lines[40]
    q_back, report = resampled(write_lines(tmp_path, "ooo.csv", lines))
    assert report.of_kind("out_of_order")[0].rows == (42,)
    np.testing.assert_allclose(q_back, q, atol=1e-8)


def test_second_recording_in_one_file_is_refused(tmp_path, joint_lines):
    lines, _ = joint_lines
    twice = lines + lines[1:]
    with pytest.raises(LogError, match=rf"row {len(lines) + 1}: time goes back by 2.388 s .*two recordings"):
        read_joint_log(write_lines(tmp_path, "twice.csv", twice))


def test_log_that_does_not_cover_the_run_is_refused(tmp_path, joint_lines):
    lines, _ = joint_lines
    log = read_joint_log(write_lines(tmp_path, "short.csv", lines[:-20]))
    with pytest.raises(LogError, match=r"covers 0 … 2.148 s .* needs 0 … 2.388 s"):
        resample_joints(log, n=N, cycle_s=CYCLE_S)


def test_stamp_jitter_snaps_and_other_rates_interpolate(tmp_path):
    rng = np.random.default_rng(3)
    t = np.arange(N) * CYCLE_S
    q = smooth_joints(t)
    jittered = t + rng.uniform(-0.003, 0.003, N)  # the controller's stamps jitter by ±3 ms
    log = read_joint_log(write_joint_log(tmp_path / "jit.csv", jittered, q, unit="rad"))
    q_back, report = resample_joints(log, n=N, cycle_s=CYCLE_S, t0_s=0.0)
    np.testing.assert_allclose(q_back, q, atol=1e-9)  # the samples belong to their cycles
    assert report.info["resample"] == "snap" and report.of_kind("jitter")
    t4 = np.arange(3 * N) * CYCLE_FAST_S  # a log at 4 ms of a 12 ms run
    log = read_joint_log(write_joint_log(tmp_path / "fast.csv", t4, smooth_joints(t4), unit="rad"))
    q_back, report = resample_joints(log, n=N, cycle_s=CYCLE_S)
    assert report.info["resample"] == "interpolate"
    np.testing.assert_allclose(q_back, q, atol=1e-7)


# --- tracker exports ----------------------------------------------------------------------------


@pytest.fixture
def tracker_lines(tmp_path):
    """A clean tracker export (time_ms, X, Y, Z in mm) at 250 Hz over 2.4 s."""
    t = np.arange(600) * 0.004 + 0.037
    xyz = tcp_track(t)
    data = TrackerData(t=t, xyz=xyz, valid=np.ones(t.size, bool))
    path = write_tracker_log(tmp_path / "clean_t.csv", data)
    return path.read_text().splitlines(), data


def test_clean_tracker_round_trip_and_unit_inference(tmp_path, tracker_lines):
    lines, data = tracker_lines
    log = read_tracker_log(write_lines(tmp_path, "t.csv", lines))
    np.testing.assert_allclose(log.data.t, data.t, atol=1e-9)
    np.testing.assert_allclose(log.data.xyz, data.xyz, atol=1e-7)
    assert log.report.info["unit"] == "mm" and [i.kind for i in log.report.issues] == ["unit"]


def test_tracker_dropouts_are_reported_and_masked_not_bridged(tmp_path, tracker_lines):
    lines, data = tracker_lines
    lines[100] = lines[100].split(",")[0] + ",,,"  # line 101: empty X/Y/Z
    del lines[300:310]  # 10 samples lost (line of sight): lines 300 and 301 bracket them now
    log = read_tracker_log(write_lines(tmp_path, "t.csv", lines))
    dropouts = log.report.of_kind("dropout")
    assert dropouts[0].rows == (101,)
    assert dropouts[1].rows == (300, 301) and "masked, not bridged" in dropouts[1].message
    assert not log.data.valid[99] and np.isnan(log.data.xyz[99]).all()
    # on the robot clock nothing is invented across the lost rows
    cal = Calibration(R=np.eye(3), p=np.zeros(3), clock_offset_s=0.037)
    t_robot = np.arange(150) * CYCLE_S
    x = to_robot(log.data, cal, t_robot)
    t_dev = t_robot + 0.037
    lost = ((t_dev > 0.037 + 298 * 0.004) & (t_dev < 0.037 + 309 * 0.004)) | (np.abs(t_dev - 0.433) < 0.004)
    away = (np.abs(t_dev - 0.433) > 0.008) & ((t_dev < 0.037 + 297 * 0.004) | (t_dev > 0.037 + 310 * 0.004))
    assert np.isnan(x[lost]).all() and np.isfinite(x[away]).all()


def test_tracker_duplicates_and_disorder_and_status_column(tmp_path, tracker_lines):
    lines, data = tracker_lines
    lines = [lines[0] + ",status"] + [ln + ",1" for ln in lines[1:]]
    lines[50] = lines[50][:-1] + "0"  # line 51: the device says invalid
    lines[200], lines[201] = lines[201], lines[200]
    lines = lines[:401] + [lines[400]] + lines[401:]  # line 402 repeats line 401
    log = read_tracker_log(write_lines(tmp_path, "t.csv", lines))
    assert log.report.of_kind("dropout")[0].rows == (51,) and not log.data.valid[49]
    assert log.report.of_kind("out_of_order")[0].rows == (202,)
    assert log.report.of_kind("duplicate")[0].rows == (402,)
    assert np.all(np.diff(log.data.t) > 0) and log.data.t.size == data.t.size
    np.testing.assert_allclose(log.data.xyz[log.data.valid], data.xyz[log.data.valid], atol=1e-7)


def test_unusable_tracker_exports_are_refused(tmp_path, tracker_lines):
    lines, _ = tracker_lines
    few = lines[:1] + [ln.split(",")[0] + ",,," for ln in lines[1:-10]] + lines[-10:]
    with pytest.raises(LogError, match=r"only 10 valid samples"):
        read_tracker_log(write_lines(tmp_path, "few.csv", few))
    small = ["time_ms,X,Y,Z"] + [f"{4 * k},30.0,{k * 0.01},1.0" for k in range(100)]
    with pytest.raises(LogError, match=r"fits neither m nor mm; set unit"):
        read_tracker_log(write_lines(tmp_path, "small.csv", small))
    mapping = ColumnMap.from_dict({"tracker": {"unit": "mm"}})
    log = read_tracker_log(write_lines(tmp_path, "small.csv", small), fmt=mapping.tracker)
    assert log.data.xyz[0, 0] == pytest.approx(0.03)
    no_xyz = ["time_ms,A,B,C"] + small[1:]
    with pytest.raises(LogError, match=r"no column for X .* --map"):
        read_tracker_log(write_lines(tmp_path, "noxyz.csv", no_xyz))


# --- command files ------------------------------------------------------------------------------


def test_commands_round_trip_with_excitation(tmp_path):
    cs = make_commands("reference", excite=True, seed=5)
    csv_path, meta_path = write_commands(cs, tmp_path / "c.csv")
    assert meta_path == sidecar_path(csv_path) and meta_path.name == "c.meta.json"
    assert csv_path.read_text().splitlines()[0] == "t,q1,q2,q3,q4,q5,q6"
    back = read_commands(csv_path)
    np.testing.assert_array_equal(back.q_command, cs.q_command)  # bit for bit in rad
    np.testing.assert_array_equal(back.excitation, cs.excitation)
    assert back.meta["excitation"]["seed"] == 5 and back.meta["controller"]["standard"]
    # the excitation is exactly what was added to the (standard) controller's commands
    assert 0.02 < np.sqrt(np.mean(back.excitation**2)) / DEG_TO_RAD < 0.06
    deg = write_commands(cs, tmp_path / "d.csv", deg=True)[0]
    np.testing.assert_allclose(read_commands(deg).q_command, cs.q_command, rtol=0, atol=1e-15)
    with pytest.raises(FileExistsError):
        write_commands(cs, tmp_path / "c.csv")


def test_changed_or_orphaned_command_files_are_refused(tmp_path):
    cs = make_commands("reference")
    csv_path, meta_path = write_commands(cs, tmp_path / "c.csv")
    text = csv_path.read_text().splitlines()
    text[10] = text[10].replace("0.", "0.0", 1)
    csv_path.write_text("\n".join(text) + "\n")
    with pytest.raises(LogError, match=r"changed after export .* re-export"):
        read_commands(csv_path)
    meta_path.unlink()
    with pytest.raises(LogError, match=r"sidecar c.meta.json is missing; .* --path"):
        read_commands(csv_path)
    meta = json.loads(json.dumps({"format": "other"}))
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(LogError, match="not a flexpath commands sidecar"):
        read_commands(csv_path)
