"""The robot's own path as a path spec: joint CSV (t,A1..A6) and run records."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from flexpath.conventions import CYCLE_FAST_S, CYCLE_S, DEG_TO_RAD, RAD_TO_DEG
from flexpath.paths import PathError, load_path, write_joint_path_csv, write_path_csv
from flexpath.records import Record, save_h5, write_csv
from flexpath.robot.model import RobotModel
from flexpath.robot.params import load_robot


@pytest.fixture(scope="module")
def model() -> RobotModel:
    return RobotModel.from_params(load_robot("kr6").nominal())


@pytest.fixture(scope="module")
def ref(model):
    return load_path("reference", model)


def _rows(t, q_deg, sep=",", fmt=repr):
    return "".join(sep.join(fmt(float(v)) for v in (a, *qk)) + "\n" for a, qk in zip(t, q_deg))


def test_round_trip_on_the_cycle_grid(tmp_path, ref, model):
    f = tmp_path / "ref_joints.csv"
    write_joint_path_csv(ref, f)
    with pytest.raises(FileExistsError):
        write_joint_path_csv(ref, f)
    back = load_path(f, model)
    assert back.meta["source_kind"] == "joints" and back.meta["resample"] == "snap"
    assert back.n == ref.n and back.name == "ref_joints"
    np.testing.assert_allclose(back.q, ref.q, rtol=0, atol=1e-13)  # one rounding of the degree conversion
    # the TCP path is the nominal forward kinematics of the joints
    np.testing.assert_allclose(back.x, ref.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(back.R, ref.R, rtol=0, atol=1e-12)


def test_round_trip_at_4ms(tmp_path, model):
    fast = load_path("circles", model, cycle_s=CYCLE_FAST_S)
    f = tmp_path / "fast.csv"
    write_joint_path_csv(fast, f, unit="rad")
    back = load_path(f, model, cycle_s=CYCLE_FAST_S)
    assert back.n == fast.n and back.cycle_s == CYCLE_FAST_S
    np.testing.assert_allclose(back.q, fast.q, rtol=0, atol=1e-15)


def test_tcp_csv_is_still_a_tcp_path(tmp_path, ref, model):
    f = tmp_path / "tcp.csv"  # t,x,y,z,…,q1..q6: a TCP path, its q columns ignored
    write_path_csv(ref, f)
    back = load_path(f, model)
    assert back.meta["source_kind"] == "csv"


def test_trace_export_with_units_in_names_ms_and_other_columns(tmp_path, ref, model):
    # a KUKA.Trace-like export: ';' separated, decimal comma, time in ms, units in the names,
    # sampled every 4 ms with a 100 ms offset, an extra column ignored
    t = np.arange(0, ref.t[-1] + 1e-9, 0.004)
    q = CubicSpline(ref.t, ref.q, axis=0)(t)  # a smooth curve through the planned cycles
    body = "Zeit [ms];A1 [°];A2 [°];A3 [°];A4 [°];A5 [°];A6 [°];Strom A1 [A]\n"
    body += "".join(";".join(f"{v:.9f}".replace(".", ",") for v in (tk * 1e3 + 100.0, *qk * RAD_TO_DEG, 1.5)) + "\n"
                    for tk, qk in zip(t, q))
    f = tmp_path / "trace.csv"
    f.write_text(body, encoding="utf-8")
    back = load_path(f, model)
    assert back.meta["resample"] == "interpolate" and back.meta["units"] == ["ms", "deg"]
    assert back.meta["time_shift_s"] == pytest.approx(0.1)
    assert back.meta["ignored_columns"] == ["Strom A1 [A]"]
    n = min(back.n, ref.n)
    assert abs(back.n - ref.n) <= 1
    assert np.abs(back.q[:n] - ref.q[:n]).max() < 1e-6


def test_jittered_aspos_log_is_snapped(tmp_path, ref, model):
    # one row per cycle with stamps from the sensor PC's clock (±2 ms jitter), one row lost
    rng = np.random.default_rng(7)
    t = ref.t + 0.5 + rng.uniform(-0.002, 0.002, ref.n)
    t[0] = 0.5
    keep = np.ones(ref.n, bool)
    keep[200] = False
    body = "# units: s, deg\nt,ASPos.A1,ASPos.A2,ASPos.A3,ASPos.A4,ASPos.A5,ASPos.A6,AIPos.A1\n"
    body += "".join(",".join(repr(float(v)) for v in (tk, *qk, 0.0)) + "\n"
                    for tk, qk in zip(t[keep], ref.q[keep] * RAD_TO_DEG))
    f = tmp_path / "aspos.csv"
    f.write_text(body)
    back = load_path(f, model)
    assert back.meta["resample"] == "snap" and back.meta["bridged_cycles"] == 1
    assert back.n == ref.n
    others = np.flatnonzero(keep)
    np.testing.assert_allclose(back.q[others], ref.q[others], rtol=0, atol=1e-12)  # the samples themselves
    assert np.abs(back.q[200] - ref.q[200]).max() < 1e-5  # the lost one bridged by the spline


def test_record_as_path(tmp_path, ref, model):
    # a record's q_desired is the path (its x_desired is ignored: the TCP follows from fk)
    n = ref.n
    rec = Record(t=ref.t.copy(), q_desired=ref.q.copy(), q_command=ref.q.copy(), q_motor=ref.q.copy(),
                 x_desired=np.zeros((n, 3)), x_motor=ref.x.copy(), meta={"cycle_s": CYCLE_S, "path": "aspos",
                                                                          "source": "rsi"})
    h5 = save_h5(rec, tmp_path / "first.h5")
    back = load_path(h5, model)
    assert back.meta["source_kind"] == "record" and back.name == "first"
    assert np.array_equal(back.q, ref.q)
    np.testing.assert_allclose(back.x, ref.x, rtol=0, atol=1e-12)
    # its CSV form
    csv = write_csv(rec, tmp_path / "first.csv")
    back_csv = load_path(csv, model)
    assert back_csv.meta["source_kind"] == "record"
    np.testing.assert_allclose(back_csv.q, ref.q, rtol=0, atol=1e-15)
    # at 4 ms: resampled by the spline through the 12 ms cycles
    fast = load_path(h5, model, cycle_s=CYCLE_FAST_S)
    assert fast.meta["resample"] == "interpolate"
    np.testing.assert_allclose(fast.q[::3], ref.q[: fast.q[::3].shape[0]], rtol=0, atol=1e-12)


def test_a_damaged_record_is_refused(tmp_path, model):
    f = tmp_path / "broken.h5"
    f.write_bytes(b"not hdf5 at all")
    with pytest.raises(PathError, match=r"broken\.h5: cannot be read as HDF5.*a record path spec needs a run record"):
        load_path(f, model)


_HEAD = "t,A1,A2,A3,A4,A5,A6\n"
_OK = "0.000,0,-90,90,0,45,0\n0.012,0.1,-90,90,0,45,0\n0.024,0.2,-90,90,0,45,0\n"


@pytest.mark.parametrize("body, message", [
    ("t,A1,A2,A3,A5,A6\n0,0,-90,90,45,0\n", r"bad\.csv: row 1: column 'A4' missing; expected the header t,A1"),
    ("A1,A2,A3,A4,A5,A6\n0,-90,90,0,45,0\n", r"bad\.csv: row 1: no time column"),
    (_HEAD + "0.000,0,-90,90,0,45,0\n0.012,0.1,-90,90,0,45,0\n0.006,0.2,-90,90,0,45,0\n",
     r"bad\.csv: row 4, column 't': t = 0.006 s is not after the previous row's 0.012 s; times must increase"),
    (_HEAD + "0.000,0,-90,90,0,45,0\n0.012,0,-90,nan,0,45,0\n",
     r"bad\.csv: row 3, column 'A3': 'nan' is not finite"),
    (_HEAD + "0.000,0,-90,90,0,45,0\n0.012,0,-90,,0,45,0\n", r"bad\.csv: row 3, column 'A3': '' is not a number"),
    # A1 by 3° in one 12 ms cycle: 250°/s > 156°/s
    (_HEAD + "0.000,0,-90,90,0,45,0\n0.012,3,-90,90,0,45,0\n0.024,3,-90,90,0,45,0\n",
     r"bad\.csv: row 3 \(t = 0.012 s\): A1 moves at 250.0°/s, beyond its speed limit 156°/s"),
    (_HEAD + "0.000,0,-90,90,0,131,0\n0.012,0,-90,90,0,131,0\n",
     r"bad\.csv: row 2 \(t = 0.000 s\): A5 = 131.0° beyond its limit \+130°"),
    ("t,A1[deg],A2[deg],A3[rad],A4,A5,A6\n0,0,-90,90,0,45,0\n0.012,0,-90,90,0,45,0\n",
     r"bad\.csv: row 1: the joint columns name different units"),
    ("t,A1,ASPos.A1,A2,A3,A4,A5,A6\n", r"bad\.csv: row 1: columns 'A1' and 'ASPos.A1' both name A1"),
    (_HEAD + "0,0,-90,90,0,45,0\n12,0.1,-90,90,0,45,0\n24,0.2,-90,90,0,45,0\n",
     r"bad\.csv: column 't': median time step 12 s.*name the column 't\[ms\]'"),
    ("# units: s, mm\n" + _HEAD + _OK, r"bad\.csv: row 1: units comment 'units: s, mm'"),
    (_HEAD + "0.000,0,-90,90,0,45,0\n", r"bad\.csv: 1 sample\(s\); a joint path needs at least 2 rows"),
    (_HEAD + "0.000,0,-90,90,0,45,0\n0.012,0,-90\n", r"bad\.csv: row 3: 3 values, the header has 7 columns"),
    # a lost stretch of 5 cycles in a one-row-per-cycle log
    (_HEAD + "".join(f"{k * 0.012:.3f},0,-90,90,0,45,0\n" for k in [*range(10), *range(15, 20)]),
     r"bad\.csv: rows 11–12: 5 cycles missing \(t = 0.12 … 0.168 s\); at most 2 are bridged"),
])
def test_damaged_joint_csv_is_refused(tmp_path, model, body, message):
    f = tmp_path / "bad.csv"
    f.write_text(body)
    with pytest.raises(PathError, match=message) as err:
        load_path(f, model)
    assert "\n" not in str(err.value)


def test_units_comment_and_time_column_unit(tmp_path, model):
    q = "0,-90,90,0,45,0"
    f = tmp_path / "ms.csv"
    f.write_text(f"# units: ms, deg\nt,A1,A2,A3,A4,A5,A6\n0,{q}\n12,{q}\n24,{q}\n")
    assert load_path(f, model).n == 3
    f2 = tmp_path / "rad.csv"
    f2.write_text(f"t_ms,A1[rad],A2[rad],A3[rad],A4[rad],A5[rad],A6[rad]\n0,0,-1.5,1.5,0,0.7,0\n"
                  f"12,0,-1.5,1.5,0,0.7,0\n")
    p = load_path(f2, model)
    assert p.meta["units"] == ["ms", "rad"] and p.q[0, 1] == -1.5
    # an RSI log with the IPOC counter (ms) as its time: snapped to the cycle
    f4 = tmp_path / "rsi_log.csv"
    f4.write_text("IPOC;ASPos.A1;ASPos.A2;ASPos.A3;ASPos.A4;ASPos.A5;ASPos.A6\n"
                  + "".join(f"{100000 + 12 * k};{0.1 * k};-90;90;0;45;0\n" for k in range(5)))
    p4 = load_path(f4, model)
    assert p4.meta["units"] == ["ms", "deg"] and p4.meta["resample"] == "snap" and p4.n == 5
    assert p4.q[4, 0] == pytest.approx(0.4 * DEG_TO_RAD, rel=1e-12)
    # the same numbers without a unit are degrees
    f3 = tmp_path / "deg.csv"
    f3.write_text("t,A1,A2,A3,A4,A5,A6\n0,0,-1.5,1.5,0,0.7,0\n0.012,0,-1.5,1.5,0,0.7,0\n")
    assert load_path(f3, model).q[0, 1] == pytest.approx(-1.5 * DEG_TO_RAD)


def test_cli_takes_joint_csvs_and_records(tmp_path, capsys):
    """path show → joint CSV; simulate on it = simulate on the built-in; export from a record."""
    import json

    from flexpath.cli.main import main
    from flexpath.records import load_h5

    joints = tmp_path / "ref_joints.csv"
    assert main(["path", "show", "reference", "--joints-csv", str(joints)]) == 0
    capsys.readouterr()

    def metrics(spec, out=None):
        argv = ["simulate", "--path", spec, "--seed", "4", "--json", "-"] + (["--out", out] if out else [])
        assert main(argv) == 0
        return json.loads(capsys.readouterr().out)

    builtin, from_csv = metrics("reference"), metrics(str(joints), str(tmp_path / "run.h5"))
    for key in ("desired_motor", "motor_arm", "desired_arm"):
        # (equal up to encoder quantisation flipping on 1e-16 rad differences)
        assert from_csv[key]["rms_mm"] == pytest.approx(builtin[key]["rms_mm"], rel=1e-4)
    # the simulated run's record is a path spec too: export its desired joints as commands
    assert load_h5(tmp_path / "run.h5").meta["path"] == "ref_joints"
    out = tmp_path / "commands.csv"
    assert main(["export", "--standard", "--path", str(tmp_path / "run.h5"), "--out", str(out)]) == 0
    rows = [ln for ln in out.read_text().splitlines() if ln and not ln.startswith("#")]
    assert len(rows) == 1 + 560
