"""KUKA.Trace / DIAdem exports as joint logs: hand-built files, refusals, the twin's trace, training by traces.

The DIAdem files of the first tests are built here by hand, not by
flexpath's writer: the header text from the public key definitions (200
name, 202 unit, 210 IMPLICIT/EXPLICIT, 211 data file, 213 BLOCK/CHANNEL,
214 type, 220 count, 221 first value, 222 stride, 240/241 start/step or
offset/factor, global 112 byte order) and the data with numpy ``tofile`` in
an explicit dtype and byte order.  They must land on the same joint angles
as the same samples written as a CSV joint log.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from flexpath.cli.main import main
from flexpath.method.calibration import Calibration
from flexpath.conventions import CYCLE_FAST_S, CYCLE_S, DEG_TO_RAD, RAD_TO_DEG
from flexpath.cell.logs import (
    ColumnMap,
    LogError,
    import_run,
    read_commands,
    read_joint_log,
    read_trace_joints,
    resample_joints,
    write_joint_log,
    write_twin_trace,
)

N = 200  # command cycles of the synthetic runs
EXAMPLES = Path(__file__).resolve().parents[3] / "examples"


def smooth_joints(t: np.ndarray) -> np.ndarray:
    """(len(t), 6) smooth joint angles, rad."""
    f = np.array([0.3, 0.5, 0.7, 0.2, 0.9, 0.4])
    return 0.4 * np.sin(2 * np.pi * f * t[:, None] + np.arange(6)) + np.array([0.1, -1.0, 1.5, 0.0, 0.8, 0.2])


def csv_path(tmp_path: Path, t: np.ndarray, q: np.ndarray, n: int = N) -> np.ndarray:
    """The same samples through the CSV joint log: write, read, resample onto the 12 ms cycle."""
    f = write_joint_log(tmp_path / "same.csv", t, q, overwrite=True)
    out, _ = resample_joints(read_joint_log(f), n=n, cycle_s=CYCLE_S)
    return out


def channel_block(name: str, unit: str, *, implicit: bool = False, file: str = "", layout: str = "BLOCK",
                  dtype: str = "REAL64", count: int, first: int = 1, stride: int = 1, start: float = 0.0,
                  step: float = 1.0) -> str:
    """One channel header, written by hand from the DIAdem key definitions."""
    if implicit:
        return (f"#BEGINCHANNELHEADER\n200,{name}\n201,\n202,{unit}\n210,IMPLICIT\n220,{count}\n240,{start}\n"
                f"241,{step}\n#ENDCHANNELHEADER\n")
    return (f"#BEGINCHANNELHEADER\n200,{name}\n201,trace channel\n202,{unit}\n210,EXPLICIT\n211,{file}\n"
            f"213,{layout}\n214,{dtype}\n220,{count}\n221,{first}\n222,{stride}\n240,{start}\n241,{step}\n"
            "252,NO\n#ENDCHANNELHEADER\n")


def hand_trace(d: Path, t_s: np.ndarray, q_rad: np.ndarray, *, layout: str, order: str, dtype: str = "REAL64",
               names: str = "Istposition A{j}", unit: str = "Grad", scale: float = RAD_TO_DEG,
               explicit_time: bool = False, extra: bool = True, count: int | None = None) -> Path:
    """A KUKA.Trace-like export: header text by hand, data by numpy tofile (explicit dtype and byte order)."""
    d.mkdir(parents=True, exist_ok=True)
    n = t_s.size
    count = n if count is None else count
    code = {"REAL64": "f8", "REAL32": "f4", "INT32": "i4"}[dtype]
    values = [q_rad[:, j] * scale for j in range(6)]
    names_ = [names.format(j=j + 1) for j in range(6)]
    units = [unit] * 6
    if extra:  # channels the reader must skip: a velocity and a current
        values += [np.gradient(q_rad[:, 0], t_s) * RAD_TO_DEG, np.cos(t_s)]
        names_ += ["Geschwindigkeit Ist A1", "Motor current A1"]
        units += ["Grad/s", "A"]
    if explicit_time:
        values.insert(0, t_s * 1e3)
        names_.insert(0, "Zeit")
        units.insert(0, "ms")
    m = len(values)
    stored = np.column_stack(values).astype(f"{'<' if order == 'little' else '>'}{code}")
    data = d / "trace.r64"
    (stored if layout == "BLOCK" else stored.T.copy()).tofile(data)  # BLOCK: interleaved; CHANNEL: one after another
    text = ("DIAEXTENDED  {@:ENGLISH\n#BEGINGLOBALHEADER\n1,WINDOWS 32Bit\n2,KRC trace\n"
            f"112,{'High -> Low' if order == 'little' else 'Low -> High'}\n#ENDGLOBALHEADER\n")
    if not explicit_time:
        text += channel_block("Zeit", "s", implicit=True, count=count, start=float(t_s[0]),
                              step=float(t_s[1] - t_s[0]))
    for i, (name, u) in enumerate(zip(names_, units)):
        first, stride = (i + 1, m) if layout == "BLOCK" else (i * n + 1, 1)
        text += channel_block(name, u, file="trace.r64", layout=layout, dtype=dtype, count=count, first=first,
                              stride=stride)
    (d / "trace.dat").write_bytes(text.replace("\n", "\r\n").encode("latin-1"))
    return d / "trace.dat"


# --- hand-built files ----------------------------------------------------------------------------


@pytest.mark.parametrize("layout", ["BLOCK", "CHANNEL"])
@pytest.mark.parametrize("order", ["little", "big"])
def test_hand_built_trace_lands_where_the_csv_log_does(tmp_path, layout, order):
    t = np.arange(N) * CYCLE_S
    q = smooth_joints(t)
    head = hand_trace(tmp_path / "tr", t, q, layout=layout, order=order)
    tl = read_trace_joints(head)
    assert tl.info["channels"] == [f"Istposition A{j}" for j in range(1, 7)]
    assert tl.info["layout"] == [layout] and tl.info["byte_order"] == order and tl.info["time_implicit"]
    assert tl.commanded is None and not tl.joints.report.issues
    np.testing.assert_allclose(tl.joints.t, t, atol=1e-12)
    np.testing.assert_allclose(tl.joints.q, q, atol=1e-12)  # REAL64: exact
    ours, _ = resample_joints(tl.joints, n=N, cycle_s=CYCLE_S)
    np.testing.assert_allclose(ours, csv_path(tmp_path, t, q), atol=2e-9)  # the CSV keeps 1e-7 °


def test_4ms_trace_with_explicit_ms_time_and_real32_is_resampled_like_a_csv_log(tmp_path):
    t = np.arange(3 * N) * CYCLE_FAST_S  # the trace's 4 ms grid, the commands' 12 ms cycle
    q = smooth_joints(t)
    head = hand_trace(tmp_path / "tr", t, q, layout="BLOCK", order="little", dtype="REAL32", explicit_time=True,
                      names="AxisPos_Act{j}", unit="°")
    tl = read_trace_joints(head)
    assert tl.info["time_channel"] == "Zeit" and not tl.info["time_implicit"]
    ours, rep = resample_joints(tl.joints, n=N, cycle_s=CYCLE_S)
    assert rep.info["resample"] == "interpolate" and abs(rep.info["rate_hz"] - 250.0) < 1e-6
    q32 = (q * RAD_TO_DEG).astype(np.float32).astype(float) * DEG_TO_RAD  # what REAL32 holds
    np.testing.assert_allclose(ours, csv_path(tmp_path, t, q32), atol=2e-9)
    np.testing.assert_allclose(ours, smooth_joints(np.arange(N) * CYCLE_S), atol=1e-6)


def test_increments_need_the_resolution_and_the_mapping_names_channels(tmp_path):
    t = np.arange(N) * CYCLE_S
    q = smooth_joints(t)
    res = np.array([1e-4, 2e-4, 1e-4, 5e-4, 5e-4, 1e-3])  # joint degrees per increment
    inc = np.round(q * RAD_TO_DEG / res)
    d = tmp_path / "tr"
    hand_trace(d, t, inc, layout="CHANNEL", order="big", dtype="INT32", names="Lage{j}", unit="Inkr", scale=1.0,
               extra=False)
    with pytest.raises(LogError, match=r"are in increments; give the joint degrees per increment"):
        read_trace_joints(d / "trace.dat")
    fmt = ColumnMap.from_dict({"joints": {"resolution": res.tolist()}}).joints
    tl = read_trace_joints(d / "trace.dat", fmt=fmt)
    np.testing.assert_allclose(tl.joints.q, inc * res * DEG_TO_RAD, atol=1e-12)
    assert tl.joints.report.info["unit"] == "inc" and tl.joints.report.info["increment_deg"] == res.tolist()
    # a mapping naming the channels (and a different time base) wins over the detection
    fmt = ColumnMap.from_dict({"joints": {"columns": ["Lage6", "Lage5", "Lage4", "Lage3", "Lage2", "Lage1"],
                                          "resolution": res[::-1].tolist()}}).joints
    np.testing.assert_allclose(read_trace_joints(d / "trace.dat", fmt=fmt).joints.q, (inc * res)[:, ::-1] * DEG_TO_RAD,
                               atol=1e-12)


# --- damaged files: one clear line each ------------------------------------------------------------


@pytest.fixture
def clean_trace(tmp_path):
    t = np.arange(N) * CYCLE_S
    return hand_trace(tmp_path / "tr", t, smooth_joints(t), layout="BLOCK", order="little")


def test_truncated_data_file_is_refused_naming_header_and_data_file(clean_trace):
    data = clean_trace.parent / "trace.r64"
    data.write_bytes(data.read_bytes()[:-100])
    with pytest.raises(LogError) as err:
        read_trace_joints(clean_trace)
    msg = str(err.value)
    assert "\n" not in msg and str(clean_trace) in msg and "trace.r64" in msg
    assert "the data file is short" in msg and "key 220" in msg


def test_header_with_a_wrong_count_is_refused(tmp_path):
    t = np.arange(N) * CYCLE_S
    q = smooth_joints(t)
    for count, what in ((N + 5, "the data file is short"), (N - 5, "the count in the header is smaller than the data")):
        head = hand_trace(tmp_path / f"c{count}", t, q, layout="BLOCK", order="little", count=count)
        with pytest.raises(LogError, match=what) as err:
            read_trace_joints(head)
        assert "\n" not in str(err.value) and "trace.r64" in str(err.value) and str(head) in str(err.value)


def test_missing_data_file_wrong_unit_missing_axis_and_byte_order_are_refused(clean_trace, tmp_path):
    text = clean_trace.read_text(encoding="latin-1")  # newlines read as \n
    # the data file named by key 211 is not there
    (clean_trace.parent / "trace.r64").rename(clean_trace.parent / "elsewhere.r64")
    with pytest.raises(LogError, match=r"names the data file 'trace.r64' \(key 211\), which is not next to the header"):
        read_trace_joints(clean_trace)
    (clean_trace.parent / "elsewhere.r64").rename(clean_trace.parent / "trace.r64")
    # a torque unit on the axis channels
    clean_trace.write_text(text.replace("202,Grad\n", "202,Nm\n"), encoding="latin-1")
    with pytest.raises(LogError, match=r"are in 'Nm' \(key 202\); an axis position is in °, rad or increments"):
        read_trace_joints(clean_trace)
    # only five axes
    clean_trace.write_text(text.replace("200,Istposition A6", "200,Istposition E1"), encoding="latin-1")
    with pytest.raises(LogError, match=r"no actual axis-position channel for A6 among the channels"):
        read_trace_joints(clean_trace)
    # the header claims big-endian for little-endian data: the values give it away
    clean_trace.write_text(text.replace("112,High -> Low", "112,Low -> High"), encoding="latin-1")
    with pytest.raises(LogError, match=r'plausible little-endian; set byte_order = "little"'):
        read_trace_joints(clean_trace)
    fmt = ColumnMap.from_dict({"joints": {"byte_order": "little"}}).joints
    assert read_trace_joints(clean_trace, fmt=fmt).joints.q.shape == (N, 6)


def test_cli_refuses_a_truncated_trace_with_one_line_and_writes_nothing(clean_trace, tmp_path, capsys):
    data = clean_trace.parent / "trace.r64"
    data.write_bytes(data.read_bytes()[:-100])  # the last samples of the axis channels lost
    cmd = tmp_path / "c.csv"
    assert main(["export", "--standard", "--path", "reference", "--out", str(cmd)]) == 0
    capsys.readouterr()
    out = tmp_path / "run.h5"
    assert main(["import", "--commands", str(cmd), "--joints", str(clean_trace), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "trace.r64" in err and "trace.dat" in err
    assert not out.exists()


# --- the twin's trace ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    """The twin's calibration and one measured reference run, written as CSV, trace and bag at once."""
    d = tmp_path_factory.mktemp("cell")

    def cli(*argv):
        assert main([str(a) for a in argv]) == 0

    cli("export", "--standard", "--path", "calibration", "--out", d / "cal.csv")
    cli("simulate", "--seed", 11, "--commands", d / "cal.csv", "--out-joints", d / "cal_j.csv", "--out-tracker",
        d / "cal_t.csv", "--out-trace", d / "cal_trace", "--trace-layout", "channel", "--out-bag", d / "cal_bag",
        "--bag-tracker-topic", "/tracker/point", "--json", d / "cal.json")
    cli("calibrate", "--tracker", d / "cal_t.csv", "--joints", d / "cal_j.csv", "--out", d / "csv.toml")
    cli("calibrate", "--tracker", d / "cal_t.csv", "--joints", d / "cal_trace" / "trace.dat", "--out",
        d / "trace.toml")
    cli("calibrate", "--bag", d / "cal_bag", "--tracker-topic", "/tracker/point", "--out", d / "bag.toml")
    cli("export", "--standard", "--path", "reference", "--excitation", "--out", d / "c0.csv")
    cli("simulate", "--seed", 11, "--commands", d / "c0.csv", "--out-joints", d / "j0.csv", "--out-tracker",
        d / "t0.csv", "--out-trace", d / "trace0", "--out-bag", d / "bag0", "--bag-tracker-topic", "/tracker/point",
        "--bag-storage", "sqlite3")
    return d


def test_twin_trace_round_trips_to_the_csv_record(cell):
    csv = import_run(cell / "c0.csv", cell / "j0.csv", tracker=cell / "t0.csv", calibration=cell / "csv.toml").record
    res = import_run(cell / "c0.csv", cell / "trace0" / "trace.dat", tracker=cell / "t0.csv",
                     calibration=cell / "trace.toml")
    rec = res.record
    np.testing.assert_allclose(rec.q_motor, csv.q_motor, atol=2e-9)
    np.testing.assert_array_equal(rec.q_command, csv.q_command)
    ok = np.isfinite(csv.x_external).all(axis=1)
    np.testing.assert_array_equal(np.isfinite(rec.x_external).all(axis=1), ok)
    np.testing.assert_allclose(rec.x_external[ok], csv.x_external[ok], atol=1e-6)
    j = rec.meta["joints_log"]
    assert j["format"] == "DIAdem (KUKA.Trace)" and j["trace_commands"]["rms_deg"] < 1e-9
    assert [f["name"] for f in rec.meta["files"]["joints"]] == ["trace.dat", "trace.r64"]
    # the calibration from the trace is the calibration from the CSV log
    a, b = (Calibration.from_toml(cell / f) for f in ("csv.toml", "trace.toml"))
    np.testing.assert_allclose(b.R, a.R, atol=1e-9)
    np.testing.assert_allclose(b.p, a.p, atol=1e-9)
    assert abs(b.clock_offset_s - a.clock_offset_s) < 1e-6


def test_trace_started_before_the_first_command_is_aligned_by_its_commanded_channels(cell, tmp_path):
    from flexpath.cell.logs.diadem import read_channel, read_diadem_header

    head = read_diadem_header(cell / "trace0" / "trace.dat")
    t_ms = read_channel(head, "Time")
    q = np.column_stack([read_channel(head, f"Axis position actual A{j}") for j in range(1, 7)]) * DEG_TO_RAD
    qc = np.column_stack([read_channel(head, f"Axis position command A{j}") for j in range(1, 7)]) * DEG_TO_RAD
    pad = 7  # the trace was triggered 7 cycles before the program sent its first command
    t2 = np.arange(t_ms.size + pad) * CYCLE_S + 1.5
    q2 = np.vstack([np.repeat(q[:1], pad, axis=0), q])
    qc2 = np.vstack([np.repeat(qc[:1], pad, axis=0), qc])
    write_twin_trace(tmp_path / "early", t2, q2, qc2)
    early = import_run(cell / "c0.csv", tmp_path / "early" / "trace.dat")
    plain = import_run(cell / "c0.csv", cell / "trace0" / "trace.dat")
    np.testing.assert_allclose(early.record.q_motor, plain.record.q_motor, atol=1e-12)
    notes = early.reports[0].of_kind("alignment")
    assert len(notes) == 1 and "start 7 cycle(s) after the trace" in notes[0].message
    # commanded channels of another run are refused
    other = read_commands(cell / "cal.csv").q_command[: q.shape[0]]
    write_twin_trace(tmp_path / "other", t_ms / 1e3, q, other)
    with pytest.raises(LogError, match=r"commanded channels\): does not follow the commands"):
        import_run(cell / "c0.csv", tmp_path / "other" / "trace.dat")


def test_training_by_trace_and_by_bag_lands_within_2_points_of_the_csv_loop(cell):
    from flexpath.evaluate.metrics import path_metrics
    from flexpath.cell.logs import train_records
    from flexpath.paths import load_path
    from flexpath.twin.plant import TwinPlant

    runs = {
        "csv": import_run(cell / "c0.csv", cell / "j0.csv", tracker=cell / "t0.csv", calibration=cell / "csv.toml"),
        "trace": import_run(cell / "c0.csv", cell / "trace0" / "trace.dat", tracker=cell / "t0.csv",
                            calibration=cell / "trace.toml"),
        "bag": import_run(cell / "c0.csv", bag=cell / "bag0", tracker_topic="/tracker/point",
                          calibration=cell / "bag.toml"),
    }
    plant = TwinPlant("kr6")
    kin, limits = plant.nominal_model, plant.params.limits
    path = load_path("reference", kin)
    std = path_metrics(TwinPlant("kr6", seed=5).run(path)).desired_arm.rms_mm
    reduction = {}
    for name, res in runs.items():
        ctrl = train_records([res.record]).controller
        rec = TwinPlant("kr6", seed=5).run(path, ctrl.apply(path.q, limits=limits, kinematics=kin))
        reduction[name] = 100 * (1 - path_metrics(rec).desired_arm.rms_mm / std)
    assert reduction["csv"] > 60
    assert abs(reduction["trace"] - reduction["csv"]) < 2 and abs(reduction["bag"] - reduction["csv"]) < 2


@pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")
def test_trace_file_loop_example(tmp_path):
    env = {**os.environ, "FLEXPATH": f"{sys.executable} -m flexpath", "COLUMNS": "100"}
    res = subprocess.run(["bash", str(EXAMPLES / "file_loop_trace.sh"), str(tmp_path / "cell"), "0"],
                         capture_output=True, text=True, env=env, timeout=900)
    assert res.returncode == 0, res.stderr[-2000:]
    cell = tmp_path / "cell"
    assert (cell / "trace0" / "trace.r64").exists() and (cell / "run0.h5").exists()
    ev = subprocess.run([sys.executable, "-m", "flexpath", "evaluate", "--controller", str(cell / "ctrl1.json"),
                         "--robot", "kr6", "--path", "reference", "--seed", "5", "--json", "-"],
                        capture_output=True, text=True, timeout=300)
    assert json.loads(ev.stdout)["reduction"]["desired_arm"] > 0.6


def test_simulate_never_overwrites_a_recorded_trace_or_bag(tmp_path, capsys):
    cmd = tmp_path / "c.csv"
    assert main(["export", "--standard", "--path", "reference", "--out", str(cmd)]) == 0
    (tmp_path / "tr").mkdir()
    recorded = tmp_path / "tr" / "trace.dat"
    recorded.write_text("a trace from the cell\n")
    (tmp_path / "bag").mkdir()
    (tmp_path / "bag" / "metadata.yaml").write_text("a bag from the cell\n")
    capsys.readouterr()
    assert main(["simulate", "--commands", str(cmd), "--out-trace", str(tmp_path / "tr")]) == 2
    assert "trace.dat" in capsys.readouterr().err
    assert main(["simulate", "--commands", str(cmd), "--out-bag", str(tmp_path / "bag")]) == 2
    assert "bag" in capsys.readouterr().err
    assert recorded.read_text() == "a trace from the cell\n"
    assert (tmp_path / "bag" / "metadata.yaml").read_text() == "a bag from the cell\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bag", "c.csv", "c.meta.json", "tr"]


def test_force_replaces_only_a_bag_and_never_a_plain_file_or_other_directory(tmp_path, capsys):
    cmd = tmp_path / "c.csv"
    assert main(["export", "--standard", "--path", "reference", "--out", str(cmd)]) == 0
    work = tmp_path / "work"  # a directory of the user's that is no bag
    work.mkdir()
    (work / "notes.txt").write_text("mine\n")
    plain = tmp_path / "plain.txt"
    plain.write_text("mine too\n")
    fake = tmp_path / "fake"  # metadata.yaml, but also something else
    fake.mkdir()
    (fake / "metadata.yaml").write_text("x\n")
    (fake / "calib.toml").write_text("y\n")
    capsys.readouterr()
    for target in (work, plain, fake):
        assert main(["simulate", "--commands", str(cmd), "--out-bag", str(target), "--force"]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "not replaced" in err and "Errno" not in err, err
    assert (work / "notes.txt").read_text() == "mine\n" and plain.read_text() == "mine too\n"
    assert (fake / "calib.toml").exists()
    assert main(["simulate", "--commands", str(cmd), "--out-trace", str(plain), "--force"]) == 2
    err = capsys.readouterr().err.strip()
    assert "not a directory" in err and "Errno" not in err and plain.read_text() == "mine too\n"
    # a bag flexpath wrote is replaced with --force
    bag = tmp_path / "bag"
    assert main(["simulate", "--commands", str(cmd), "--out-bag", str(bag)]) == 0
    assert main(["simulate", "--commands", str(cmd), "--out-bag", str(bag), "--force"]) == 0
    assert (bag / "metadata.yaml").exists()


def test_ambiguous_commanded_channels_do_not_block_the_joint_log(clean_trace):
    text = clean_trace.read_text(encoding="latin-1")
    text = text.replace("200,Geschwindigkeit Ist A1", "200,Sollposition A1").replace("200,Motor current A1",
                                                                                    "200,Sollwert Position A1")
    clean_trace.write_text(text, encoding="latin-1")
    tl = read_trace_joints(clean_trace)
    assert tl.commanded is None and "several commanded-position channels" in tl.info["command_channels_skipped"]
    assert tl.joints.q.shape == (N, 6)


@pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")
@pytest.mark.parametrize("script", ["file_loop_trace.sh", "file_loop_bag.sh"])
def test_every_command_of_the_example_loops_is_a_valid_command_line(tmp_path, script):
    """The loops' command lines against the parser (cheap; the trace loop also runs in full above)."""
    stub = tmp_path / "stub.py"
    # the parser of the one sub-command named, as `flexpath` itself builds it (not all twelve: each
    # would import every sub-command's dependencies, seconds per command line)
    stub.write_text("import sys\nfrom flexpath.cli.main import build_parser, chosen_command\n"
                    "args = build_parser(chosen_command(sys.argv[1:]) or '').parse_args(sys.argv[1:])\n"
                    "open(sys.argv[0] + '.log', 'a').write(args.command + '\\n')\n")
    env = {**os.environ, "FLEXPATH": f"{sys.executable} {stub}"}
    res = subprocess.run(["bash", str(EXAMPLES / script), str(tmp_path / "cell"), "2"], capture_output=True,
                         text=True, env=env, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    ran = (tmp_path / "stub.py.log").read_text().split()
    assert ran == ["export", "simulate", "calibrate", "export", "simulate", "import", "train"] + \
        ["export", "simulate", "import", "train"] * 2 + ["evaluate"]


def test_motor_side_channels_need_the_gear_ratio_and_mapping_keys_are_checked(tmp_path):
    t = np.arange(N) * CYCLE_S
    q = smooth_joints(t)
    gear = np.array([120.0, 160.0, 100.0, 80.0, 60.0, 50.0])  # motor degrees per joint degree
    head = hand_trace(tmp_path / "mot", t, q * gear, layout="BLOCK", order="little", names="Motor position actual A{j}",
                      unit="°", extra=False)
    with pytest.raises(LogError, match=r"only motor-side positions found .* give the joint degrees per motor degree"):
        read_trace_joints(head)
    fmt = ColumnMap.from_dict({"joints": {"resolution": (1 / gear).tolist()}}).joints
    tl = read_trace_joints(head, fmt=fmt)
    assert tl.info["motor_side"]
    np.testing.assert_allclose(tl.joints.q, q, atol=1e-12)
    for key, val, what in (("byte_order", "middle", "byte_order = 'middle'; use one of 'little', 'big'"),
                           ("resolution", [1, 2], "resolution = \\[1, 2\\]; give the joint degrees per increment"),
                           ("commands", ["A1"], "commands = \\['A1'\\]; give the 6 commanded-position channel"),
                           ("stamps", "bag", "stamps = 'bag'; use one of 'header', 'receive'")):
        with pytest.raises(LogError, match=what):
            ColumnMap.from_dict({"joints": {key: val}})
