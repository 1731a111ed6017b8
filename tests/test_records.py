"""Tests of flexpath.records: validation, HDF5 and CSV round trips, refusals."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from flexpath import records
from flexpath.conventions import CYCLE_S, RAD_TO_DEG, time_axis
from flexpath.records import (
    FORMAT_NAME,
    FORMAT_VERSION,
    Record,
    RecordError,
    TrackerData,
    load_h5,
    read_csv,
    save_h5,
    tracker_csv_path,
    validate,
    write_csv,
)

N = 200
OPTIONAL = ("q_arm", "x_arm", "x_external")


def make_record(rng: np.random.Generator, *, n: int = N, full: bool = True) -> Record:
    """A synthetic run: smooth joint motion plus noise, optional fields when ``full``."""
    t = time_axis(n, CYCLE_S)
    phase = 2 * np.pi * 0.5 * t[:, None] + rng.uniform(0, 2 * np.pi, 6)
    q_desired = 0.8 * np.sin(phase)
    q_command = q_desired + 1e-3 * rng.standard_normal((n, 6))
    q_motor = q_desired + 1e-4 * rng.standard_normal((n, 6))
    x_desired = 0.5 + 0.1 * np.column_stack([np.cos(phase[:, 0]), np.sin(phase[:, 0]), t])
    x_motor = x_desired + 1e-4 * rng.standard_normal((n, 3))
    meta = {"cycle_s": CYCLE_S, "robot": "kr6-twin", "source": "twin", "seed": 7,
            "controller": {"n_d": 15, "r": [0.1, -0.25]}, "note": "ünïcode, \"quotes\"\n"}
    if not full:
        return Record(t=t, q_desired=q_desired, q_command=q_command, q_motor=q_motor,
                      x_desired=x_desired, x_motor=x_motor, meta=meta)
    x_external = x_motor + 1e-4 * rng.standard_normal((n, 3))
    x_external[rng.random(n) < 0.1] = np.nan  # missing samples
    m = n // 2
    valid = rng.random(m) > 0.15
    xyz = rng.uniform(-1, 1, (m, 3))
    xyz[~valid] = np.nan
    tracker = TrackerData(t=np.sort(rng.uniform(0, n * CYCLE_S, m)) + 1234.5, xyz=xyz, valid=valid)
    return Record(t=t, q_desired=q_desired, q_command=q_command, q_motor=q_motor,
                  x_desired=x_desired, x_motor=x_motor,
                  q_arm=q_motor + 1e-4 * rng.standard_normal((n, 6)),
                  x_arm=x_motor + 1e-5 * rng.standard_normal((n, 3)),
                  x_external=x_external, tracker=tracker, meta=meta)


@pytest.fixture
def rec() -> Record:
    return make_record(np.random.default_rng(20240611))


def assert_same(a: Record, b: Record, *, rtol: float | None = None) -> None:
    """Equal records: bitwise (rtol None) or to ``rtol`` relative, NaN where NaN."""
    assert a.meta == b.meta
    names = ["t", "q_desired", "q_command", "q_motor", "x_desired", "x_motor", *OPTIONAL]
    pairs = [(name, getattr(a, name), getattr(b, name)) for name in names]
    assert (a.tracker is None) == (b.tracker is None)
    if a.tracker is not None:
        pairs += [(f"tracker.{k}", getattr(a.tracker, k), getattr(b.tracker, k))
                  for k in ("t", "xyz", "valid")]
    for name, x, y in pairs:
        assert (x is None) == (y is None), name
        if x is None:
            continue
        assert x.shape == y.shape and x.dtype == y.dtype, name
        if rtol is None:
            assert x.tobytes() == y.tobytes(), name
        else:
            np.testing.assert_allclose(y, x, rtol=rtol, atol=0, equal_nan=True, err_msg=name)


def leftovers(directory) -> list[str]:
    """Temporary files of flexpath.io (hidden '.<name>.<hex>.tmp')."""
    return sorted(p.name for p in directory.iterdir() if p.name.endswith(".tmp"))


# --------------------------------------------------------------------------
# validate
# --------------------------------------------------------------------------


def test_valid_records_pass(rec):
    validate(rec)
    rec.validate(source="run.h5")
    validate(make_record(np.random.default_rng(1), full=False))


def test_replace_returns_a_new_record(rec):
    other = rec.replace(q_arm=None, meta={**rec.meta, "calibrated": True})
    assert other.q_arm is None and other.meta["calibrated"] is True
    assert rec.q_arm is not None and "calibrated" not in rec.meta
    assert other.q_motor is rec.q_motor


def test_wrong_shape_names_file_field_and_expectation(rec):
    bad = rec.replace(q_motor=rec.q_motor[:, :5])
    with pytest.raises(RecordError) as info:
        validate(bad, source="run.h5")
    assert str(info.value) == (
        "run.h5: field 'q_motor' has shape (200, 5); expected (N, 6) rad with N = 200"
    )


@pytest.mark.parametrize(
    "change, words",
    [
        (dict(x_motor=np.zeros((N - 1, 3))), ["'x_motor'", "(199, 3)", "(N, 3) m", "N = 200"]),
        (dict(q_command=np.zeros((N, 6), np.float32)), ["'q_command'", "float32", "float64"]),
        (dict(q_desired=[[0.0] * 6] * N), ["'q_desired'", "list", "ndarray"]),
        (dict(q_motor=None), ["'q_motor'", "missing"]),
        (dict(t=time_axis(N)[:, None]), ["'t'", "(200, 1)", "(N,) s"]),
        (dict(x_arm=np.full((N, 3), np.nan)), ["'x_arm'", "nan", "finite"]),
        (dict(meta={"robot": "kr6"}), ["'cycle_s'"]),
        (dict(meta={"cycle_s": CYCLE_S, "seed": np.int64(3)}), ["'meta'", "JSON"]),
        (dict(meta={"cycle_s": CYCLE_S, "window": (1, 2)}), ["'meta'", "tuples"]),
        (dict(meta={"cycle_s": -CYCLE_S}), ["cycle_s", "positive"]),
        (dict(meta={"cycle_s": 0.004}), ["'t'", "not uniform", "0.004"]),
        (dict(tracker=TrackerData(np.arange(3.0), np.zeros((3, 3)), np.ones(3))),
         ["'tracker.valid'", "bool"]),
        (dict(tracker=TrackerData(np.arange(3.0), np.zeros((2, 3)), np.ones(2, bool))),
         ["'tracker.xyz'", "(M, 3) m", "M = 3"]),
        (dict(tracker=TrackerData(np.array([0.0, 2.0, 1.0]), np.zeros((3, 3)), np.ones(3, bool))),
         ["'tracker.t'", "strictly increasing"]),
    ],
)
def test_inconsistent_records_are_refused(rec, change, words):
    with pytest.raises(RecordError) as info:
        validate(rec.replace(**change), source="run.h5")
    message = str(info.value)
    assert message.startswith("run.h5: ")
    for word in words:
        assert word in message


def test_non_finite_required_signal_is_refused_with_its_index(rec):
    q = rec.q_motor.copy()
    q[17, 2] = np.inf
    with pytest.raises(RecordError, match=r"'q_motor' holds inf at index 17, column 2"):
        validate(rec.replace(q_motor=q))


def test_x_external_may_hold_nan_but_not_inf(rec):
    x = rec.x_external.copy()
    x[:5] = np.nan
    validate(rec.replace(x_external=x))
    x[7, 1] = -np.inf
    with pytest.raises(RecordError, match="'x_external' holds -inf at index 7"):
        validate(rec.replace(x_external=x))


def test_tracker_nan_only_where_not_valid(rec):
    tr = rec.tracker
    k = int(np.flatnonzero(tr.valid)[3])
    xyz = tr.xyz.copy()
    xyz[k, 0] = np.nan
    with pytest.raises(RecordError, match=f"'tracker.xyz' holds NaN at index {k} where"):
        validate(rec.replace(tracker=TrackerData(tr.t, xyz, tr.valid)))


def test_non_uniform_and_non_increasing_time_are_refused(rec):
    t = rec.t.copy()
    t[50:] += 0.3 * CYCLE_S  # one step of 1.3 cycles
    with pytest.raises(RecordError, match=r"'t' is not uniform: step t\[50\] - t\[49\]"):
        validate(rec.replace(t=t))
    t = rec.t.copy()
    t[10] = t[9]
    with pytest.raises(RecordError, match=r"'t' is not strictly increasing: t\[10\]"):
        validate(rec.replace(t=t))
    # a step off by less than 1e-9 relative is accepted
    t = rec.t.copy()
    t[100:] += 1e-10 * CYCLE_S
    validate(rec.replace(t=t))


# --------------------------------------------------------------------------
# HDF5
# --------------------------------------------------------------------------


@pytest.mark.parametrize("full", [True, False])
def test_h5_round_trip_is_bitwise(tmp_path, full):
    rec = make_record(np.random.default_rng(3), full=full)
    path = save_h5(rec, tmp_path / "run.h5")
    back = load_h5(path)
    assert_same(rec, back)
    for name in OPTIONAL:
        assert (getattr(back, name) is None) == (not full)
    assert leftovers(tmp_path) == []


def test_h5_layout(tmp_path, rec):
    path = save_h5(rec, tmp_path / "run.h5")
    with h5py.File(path, "r") as f:
        assert f.attrs["format"] == FORMAT_NAME
        assert f.attrs["format_version"] == FORMAT_VERSION == 1
        assert json.loads(f.attrs["meta"]) == rec.meta
        assert f["t"].attrs["unit"] == "s"
        assert f["q_motor"].attrs["unit"] == "rad" and f["q_motor"].shape == (N, 6)
        assert f["x_external"].attrs["unit"] == "m"
        assert f["q_motor"].compression == "gzip" and f["q_motor"].shuffle
        assert set(f["tracker"].keys()) == {"t", "xyz", "valid"}
        assert f["tracker/valid"].dtype == np.bool_
    minimal = save_h5(make_record(np.random.default_rng(4), full=False), tmp_path / "min.h5")
    with h5py.File(minimal, "r") as f:
        assert set(f.keys()) == {"t", "q_desired", "q_command", "q_motor", "x_desired", "x_motor"}


def test_round_trips_of_an_empty_run(tmp_path):
    rec = make_record(np.random.default_rng(5), n=0)
    assert rec.n == 0 and rec.tracker.t.size == 0
    assert_same(rec, load_h5(save_h5(rec, tmp_path / "empty.h5")))
    assert_same(rec, read_csv(write_csv(rec, tmp_path / "empty.csv")))


@pytest.mark.parametrize("keep", [0.0, 0.02, 0.5, 0.98])
def test_truncated_h5_is_refused(tmp_path, rec, keep):
    path = save_h5(rec, tmp_path / "run.h5")
    data = path.read_bytes()
    cut = tmp_path / "cut.h5"
    cut.write_bytes(data[: int(keep * len(data))])
    with pytest.raises(RecordError, match="cut.h5"):
        load_h5(cut)


def test_file_that_is_not_hdf5_is_refused(tmp_path, rec):
    path = write_csv(rec, tmp_path / "run.csv")
    with pytest.raises(RecordError, match=r"run.csv: cannot be read as HDF5"):
        load_h5(path)


def test_missing_h5_file_is_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothere.h5"):
        load_h5(tmp_path / "nothere.h5")


def test_corrupt_data_chunk_is_refused(tmp_path, rec):
    path = save_h5(rec, tmp_path / "run.h5")
    with h5py.File(path, "r") as f:
        info = f["q_motor"].id.get_chunk_info(0)
    data = bytearray(path.read_bytes())
    for k in range(info.byte_offset + 100, info.byte_offset + 108):
        data[k] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(RecordError, match=r"run.h5: dataset 'q_motor' cannot be read"):
        load_h5(path)


def _edit(path, fn):
    with h5py.File(path, "a") as f:
        fn(f)


@pytest.mark.parametrize(
    "edit, pattern",
    [
        (lambda f: f.attrs.__setitem__("format_version", 2),
         r"'format_version' is 2; this flexpath reads version 1.*upgrade"),
        (lambda f: f.attrs.__setitem__("format", "something-else"),
         r"'format' is 'something-else'; expected 'flexpath-record'"),
        (lambda f: f.attrs.__setitem__("meta", "{not json"), r"'meta' is not valid JSON"),
        (lambda f: f.__delitem__("q_motor"),
         r"required dataset 'q_motor' is missing; expected \(N, 6\) rad"),
        (lambda f: f["tracker"].__delitem__("valid"),
         r"required dataset 'tracker/valid' is missing"),
        (lambda f: (f.__delitem__("q_motor"), f.create_dataset("q_motor", data=np.zeros((N, 5)))),
         r"field 'q_motor' has shape \(200, 5\); expected \(N, 6\) rad with N = 200"),
        (lambda f: f["x_motor"].attrs.__setitem__("unit", "mm"),
         r"dataset 'x_motor' has unit 'mm'; expected \(N, 3\) m"),
        (lambda f: f["t"].__setitem__(slice(100, None), f["t"][100:] + 0.001),
         r"field 't' is not uniform: step t\[100\] - t\[99\]"),
    ],
    ids=["version", "format", "meta", "missing", "missing-tracker", "shape", "unit", "t"],
)
def test_bad_h5_contents_are_refused(tmp_path, rec, edit, pattern):
    path = save_h5(rec, tmp_path / "run.h5")
    _edit(path, edit)
    with pytest.raises(RecordError, match=pattern) as info:
        load_h5(path)
    assert str(info.value).startswith(f"{path}: ")


def test_existing_h5_is_not_overwritten(tmp_path, rec):
    path = save_h5(rec, tmp_path / "run.h5")
    before = path.read_bytes()
    other = make_record(np.random.default_rng(99))
    with pytest.raises(FileExistsError, match=r"overwrite=True.*--force.*another name"):
        save_h5(other, path)
    assert path.read_bytes() == before
    save_h5(other, path, overwrite=True)
    assert_same(other, load_h5(path))
    assert leftovers(tmp_path) == []


def test_invalid_record_writes_nothing(tmp_path, rec):
    path = save_h5(rec, tmp_path / "run.h5")
    before = path.read_bytes()
    bad = rec.replace(q_motor=rec.q_motor[:-1])
    with pytest.raises(RecordError, match="'q_motor'"):
        save_h5(bad, path, overwrite=True)
    with pytest.raises(RecordError, match="'q_motor'"):
        save_h5(bad, tmp_path / "new.h5")
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.h5"]


def test_failure_mid_write_keeps_old_h5_and_leaves_no_temp(tmp_path, rec, monkeypatch):
    path = save_h5(rec, tmp_path / "run.h5")
    before = path.read_bytes()
    real = h5py.Group.create_dataset
    calls = []

    def failing(self, *args, **kwargs):
        calls.append(args[0])
        if len(calls) == 3:
            raise OSError("disk full (injected)")
        return real(self, *args, **kwargs)

    monkeypatch.setattr(h5py.Group, "create_dataset", failing)
    with pytest.raises(OSError, match="injected"):
        save_h5(make_record(np.random.default_rng(8)), path, overwrite=True)
    calls.clear()
    with pytest.raises(OSError, match="injected"):
        save_h5(rec, tmp_path / "new.h5")
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.h5"]


# --------------------------------------------------------------------------
# CSV
# --------------------------------------------------------------------------


@pytest.mark.parametrize("full", [True, False])
def test_csv_round_trip_in_radians_is_exact(tmp_path, full):
    rec = make_record(np.random.default_rng(11), full=full)
    q = rec.q_command.copy()
    q[0, :3] = [-0.0, 5e-324, 1.0 / 3.0]  # signed zero, subnormal, long repr
    rec = rec.replace(q_command=q)
    path = write_csv(rec, tmp_path / "run.csv")
    assert tracker_csv_path(path).exists() == full
    assert_same(rec, read_csv(path))


@pytest.mark.parametrize("full", [True, False])
def test_csv_round_trip_in_degrees(tmp_path, full):
    rec = make_record(np.random.default_rng(12), full=full)
    path = write_csv(rec, tmp_path / "run.csv", deg=True)
    back = read_csv(path)
    assert_same(rec, back, rtol=1e-15)
    assert back.x_motor.tobytes() == rec.x_motor.tobytes()  # metres untouched
    assert back.t.tobytes() == rec.t.tobytes()


def test_csv_layout(tmp_path, rec):
    path = write_csv(rec, tmp_path / "run.csv", deg=True)
    lines = path.read_text(encoding="utf-8").splitlines()
    assert lines[0].startswith("# flexpath-record v1 joints=deg tracker=yes meta=")
    assert json.loads(lines[0].partition(" meta=")[2]) == rec.meta
    header = lines[1].split(",")
    assert header[:8] == ["t", "q_desired_1", "q_desired_2", "q_desired_3", "q_desired_4",
                          "q_desired_5", "q_desired_6", "q_command_1"]
    assert header[19:25] == ["x_desired_x", "x_desired_y", "x_desired_z",
                             "x_motor_x", "x_motor_y", "x_motor_z"]
    assert header[25:] == [*(f"q_arm_{j}" for j in range(1, 7)), "x_arm_x", "x_arm_y", "x_arm_z",
                           "x_external_x", "x_external_y", "x_external_z"]
    assert len(lines) == 2 + N
    row = lines[2 + 17].split(",")
    assert float(row[0]) == rec.t[17]
    assert float(row[header.index("q_motor_3")]) == rec.q_motor[17, 2] * RAD_TO_DEG
    tracker_lines = tracker_csv_path(path).read_text().splitlines()
    assert tracker_lines[1] == "t,x,y,z,valid"
    assert len(tracker_lines) == 2 + rec.tracker.t.size
    assert {line.rsplit(",", 1)[1] for line in tracker_lines[2:]} == {"0", "1"}


def test_csv_refuses_existing_files_and_writes_nothing(tmp_path, rec):
    path = write_csv(rec, tmp_path / "run.csv")
    before = path.read_bytes()
    with pytest.raises(FileExistsError, match="overwrite=True"):
        write_csv(rec, path, deg=True)
    assert path.read_bytes() == before
    # only the tracker sibling exists: the main file must not appear either
    (tmp_path / "b.tracker.csv").write_text("keep me")
    with pytest.raises(FileExistsError, match="b.tracker.csv"):
        write_csv(rec, tmp_path / "b.csv")
    assert not (tmp_path / "b.csv").exists()
    assert (tmp_path / "b.tracker.csv").read_text() == "keep me"
    write_csv(rec, path, deg=True, overwrite=True)
    assert path.read_bytes() != before
    assert leftovers(tmp_path) == []


def test_csv_failure_mid_write_leaves_nothing(tmp_path, rec, monkeypatch):
    path = write_csv(rec, tmp_path / "run.csv")
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    real = records._csv_text
    calls = []

    def failing(head, rows):
        calls.append(head[0])
        if len(calls) == 2:  # while writing the tracker file, after the main one
            raise OSError("disk full (injected)")
        return real(head, rows)

    monkeypatch.setattr(records, "_csv_text", failing)
    with pytest.raises(OSError, match="injected"):
        write_csv(make_record(np.random.default_rng(13)), path, overwrite=True)
    calls.clear()
    with pytest.raises(OSError, match="injected"):
        write_csv(rec, tmp_path / "new.csv")
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before


def test_stale_tracker_sibling_is_ignored(tmp_path, rec):
    (tmp_path / "run.tracker.csv").write_text("t,x,y,z,valid\n0,1,2,3,1\n")
    minimal = make_record(np.random.default_rng(14), full=False)
    back = read_csv(write_csv(minimal, tmp_path / "run.csv"))
    assert back.tracker is None


def _rewrite(path, row, fn):
    lines = path.read_text(encoding="utf-8").splitlines()
    lines[row - 1] = fn(lines[row - 1])
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def _set_cell(line, column, value):
    cells = line.split(",")
    cells[column] = value
    return ",".join(cells)


@pytest.mark.parametrize(
    "row, fn, pattern",
    [
        (17, lambda s: _set_cell(s, 15, "abc"),
         r"row 17, column 'q_motor_3': 'abc' is not a number"),
        (40, lambda s: s + ",1.0", r"row 40 has 26 values; expected 25"),
        (2, lambda s: s.replace("x_motor_y", "x_motor_w"), r"row 2: unknown column 'x_motor_w'"),
        (2, lambda s: s.replace(",x_motor_y", ""), r"row 3 has 25 values; expected 24"),
        (1, lambda s: s.replace("v1", "v2"), r"row 1: version 'v2' is not supported"),
        (1, lambda s: "t,q", r"row 1 is 't,q'; expected '# flexpath-record v1"),
        (1, lambda s: s.replace("joints=rad", "joints=grad"), r"row 1: options"),
        (1, lambda s: s.replace('"cycle_s": 0.012', '"cycle_s": 0.004'),
         r"field 't' is not uniform"),
    ],
    ids=["cell", "row-length", "unknown", "header-short", "version", "magic", "option", "cycle"],
)
def test_bad_csv_is_refused_naming_row_and_column(tmp_path, row, fn, pattern):
    path = write_csv(make_record(np.random.default_rng(15), full=False), tmp_path / "run.csv")
    _rewrite(path, row, fn)
    with pytest.raises(RecordError, match=pattern) as info:
        read_csv(path)
    assert str(info.value).startswith(f"{path}: ")


def test_missing_column_everywhere_is_refused(tmp_path):
    path = write_csv(make_record(np.random.default_rng(16), full=False), tmp_path / "run.csv")
    lines = path.read_text().splitlines()
    drop = lines[1].split(",").index("x_motor_y")
    lines[1:] = [",".join(c for i, c in enumerate(s.split(",")) if i != drop) for s in lines[1:]]
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(RecordError, match=r"row 2: column 'x_motor_y' missing; expected "
                       r"x_motor_x,x_motor_y,x_motor_z in m"):
        read_csv(path)


def test_bad_tracker_file_is_refused(tmp_path, rec):
    path = write_csv(rec, tmp_path / "run.csv")
    tracker = tracker_csv_path(path)
    _rewrite(tracker, 5, lambda s: s.rsplit(",", 1)[0] + ",2")
    pattern = r"run.tracker.csv: row 5, column 'valid': 2.0 is not 0 or 1"
    with pytest.raises(RecordError, match=pattern):
        read_csv(path)
    tracker.unlink()
    with pytest.raises(RecordError, match=r"tracker=yes but .*run.tracker.csv is missing"):
        read_csv(path)
