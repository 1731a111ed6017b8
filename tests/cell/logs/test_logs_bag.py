"""ROS 2 bags as joint logs and tracker recordings.

The bags here are written with the ``rosbags`` library's own writer and
typestore (not flexpath's writer), in both storages (MCAP and sqlite3),
and must give the same samples — and the same record — as the same data
written as CSV files.  Header stamps, not receive times, are the sample
times; joints are found by their names; damage is refused or masked with
one clear line.
"""

from __future__ import annotations

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from flexpath.cli.main import main
from flexpath.conventions import CYCLE_S, DEG_TO_RAD
from flexpath.cell.logs import (
    ColumnMap,
    LogError,
    import_run,
    make_commands,
    map_joint_names,
    read_bag_joints,
    read_bag_tracker,
    read_joint_log,
    read_tracker_log,
    resample_joints,
    write_commands,
    write_joint_log,
    write_tracker_log,
)
from flexpath.twin.files import simulate_logs
from flexpath.records import TrackerData
from flexpath.twin.plant import TwinPlant

N = 200
BASE_NS = 1_765_000_000 * 10**9  # a ROS time
TS = get_typestore(Stores.ROS2_HUMBLE)
NAMES = [f"joint_a{j}" for j in range(1, 7)]


def smooth_joints(t: np.ndarray) -> np.ndarray:
    f = np.array([0.3, 0.5, 0.7, 0.2, 0.9, 0.4])
    return 0.4 * np.sin(2 * np.pi * f * t[:, None] + np.arange(6)) + np.array([0.1, -1.0, 1.5, 0.0, 0.8, 0.2])


def rosbags_bag(path, storage: str, joints=(), tracker=(), *, joints_topic="/joint_states",
                tracker_topic="/tracker/point", tracker_type="geometry_msgs/msg/PointStamped"):
    """Write a bag with rosbags' own Writer: joints = [(stamp_ns, recv_ns, names, positions)],
    tracker = [(stamp_ns, recv_ns, xyz)]; messages in receive order."""
    T = TS.types
    H, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]

    def header(ns, frame=""):
        return H(stamp=Time(sec=int(ns // 10**9), nanosec=int(ns % 10**9)), frame_id=frame)

    events = [(r, 0, (s, n, p)) for s, r, n, p in joints] + [(r, 1, (s, x)) for s, r, x in tracker]
    events.sort(key=lambda e: (e[0], e[1]))
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as w:
        cj = w.add_connection(joints_topic, "sensor_msgs/msg/JointState", typestore=TS) if joints else None
        ct = w.add_connection(tracker_topic, tracker_type, typestore=TS) if tracker else None
        for recv, kind, item in events:
            if kind == 0:
                s, names, pos = item
                msg = T["sensor_msgs/msg/JointState"](header=header(s), name=list(names),
                                                      position=np.asarray(pos, float), velocity=np.zeros(0),
                                                      effort=np.zeros(0))
                w.write(cj, recv, TS.serialize_cdr(msg, msg.__msgtype__))
            else:
                s, x = item
                P = T["geometry_msgs/msg/Point"](x=float(x[0]), y=float(x[1]), z=float(x[2]))
                Q = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
                if tracker_type.endswith("PointStamped"):
                    msg = T[tracker_type](header=header(s, "laser_tracker"), point=P)
                elif tracker_type.endswith("TransformStamped"):
                    V = T["geometry_msgs/msg/Vector3"](x=P.x, y=P.y, z=P.z)
                    msg = T[tracker_type](header=header(s, "laser_tracker"), child_frame_id="smr",
                                          transform=T["geometry_msgs/msg/Transform"](translation=V, rotation=Q))
                elif tracker_type.endswith("PoseWithCovarianceStamped"):
                    pose = T["geometry_msgs/msg/PoseWithCovariance"](pose=T["geometry_msgs/msg/Pose"](
                        position=P, orientation=Q), covariance=np.zeros(36))
                    msg = T[tracker_type](header=header(s, "laser_tracker"), pose=pose)
                else:
                    pose = T["geometry_msgs/msg/Pose"](position=P, orientation=T["geometry_msgs/msg/Quaternion"](
                        x=0.0, y=0.0, z=0.0, w=1.0))
                    msg = T[tracker_type](header=header(s, "laser_tracker"), pose=pose)
                w.write(ct, recv, TS.serialize_cdr(msg, tracker_type))
    return path


def joint_msgs(t, q, *, names=NAMES, rng=None, jitter_ns=(200_000, 1_500_000), extra=True):
    rng = rng or np.random.default_rng(0)
    stamps = BASE_NS + np.round(t * 1e9).astype(np.int64)
    recv = stamps + rng.integers(*jitter_ns, t.size)
    out = []
    for k in range(t.size):
        order = rng.permutation(6)  # drivers do not promise an order
        nm = [names[i] for i in order] + (["gripper_finger"] if extra else [])
        pos = list(q[k, order]) + ([0.01] if extra else [])
        out.append((int(stamps[k]), int(recv[k]), nm, pos))
    return out


def csv_resampled(tmp_path, t, q, n=N):
    f = write_joint_log(tmp_path / "same.csv", t, q, overwrite=True)
    return resample_joints(read_joint_log(f), n=n, cycle_s=CYCLE_S)[0]


@pytest.mark.parametrize("storage, tracker_type", [
    ("mcap", "geometry_msgs/msg/PointStamped"), ("sqlite3", "geometry_msgs/msg/PointStamped"),
    ("mcap", "geometry_msgs/msg/PoseStamped"), ("sqlite3", "geometry_msgs/msg/PoseStamped"),
    ("mcap", "geometry_msgs/msg/PoseWithCovarianceStamped"), ("sqlite3", "geometry_msgs/msg/TransformStamped"),
])
def test_rosbags_written_bag_gives_the_csv_samples(tmp_path, storage, tracker_type):
    t = np.arange(N) * CYCLE_S
    q = smooth_joints(t)
    td = 0.0371 + np.arange(3 * N) * 0.004  # the tracker's own clock and rate
    xyz = np.c_[1.2 + 0.1 * np.cos(2 * td), -0.8 + 0.1 * np.sin(2 * td), 0.5 + 0.05 * td]
    lost = np.zeros(td.size, bool)
    lost[100:106] = True
    tr = [(BASE_NS + int(round(s * 1e9)), BASE_NS + int(round(s * 1e9)) + 900_000, x)
          for s, x, gone in zip(td, xyz, lost) if not gone]
    bag = rosbags_bag(tmp_path / "run", storage, joint_msgs(t, q), tr, tracker_type=tracker_type)
    bj = read_bag_joints(bag)
    assert bj.t_ref_ns == BASE_NS and bj.names == tuple(NAMES) and not bj.log.report.issues
    assert bj.log.report.info["storage"] == storage
    np.testing.assert_allclose(bj.log.t, t, atol=1e-12)
    np.testing.assert_array_equal(bj.log.q, q)
    ours = resample_joints(bj.log, n=N, cycle_s=CYCLE_S)[0]
    np.testing.assert_allclose(ours, csv_resampled(tmp_path, t, q), atol=2e-9)
    # the tracker, in its own frame and clock, is what its CSV export holds
    tl = read_bag_tracker(bag, topic="/tracker/point", t_ref_ns=bj.t_ref_ns)
    csv = write_tracker_log(tmp_path / "t.csv", TrackerData(t=td, xyz=xyz, valid=~lost))
    ref = read_tracker_log(csv)
    np.testing.assert_allclose(tl.data.t, ref.data.t, atol=1e-6)
    np.testing.assert_allclose(tl.data.xyz, ref.data.xyz, atol=1e-7)
    assert tl.report.info["frame_id"] == ["laser_tracker"] and tl.report.info["msgtype"] == tracker_type
    assert [i.kind for i in tl.report.issues] == [i.kind for i in ref.report.issues if not i.is_note] == ["dropout"]


def test_header_stamps_are_used_not_receive_times(tmp_path):
    t = np.arange(N) * CYCLE_S
    q = smooth_joints(t)
    bag = rosbags_bag(tmp_path / "run", "mcap", joint_msgs(t, q, jitter_ns=(0, 8_000_000)))  # a loaded network
    header, rep = resample_joints(read_bag_joints(bag).log, n=N, cycle_s=CYCLE_S)
    assert rep.info["resample"] == "snap" and rep.info["max_jitter_ms"] < 1e-6
    np.testing.assert_allclose(header, q, atol=1e-12)
    fmt = ColumnMap.from_dict({"joints": {"stamps": "receive"}}).joints
    recv_log = read_bag_joints(bag, fmt=fmt).log
    recv, rep = resample_joints(recv_log, n=N, cycle_s=CYCLE_S)
    assert rep.info["resample"] == "interpolate"  # the receive times wander by up to 2/3 of a cycle
    assert np.abs(recv - q).max() > 1e-3  # … and the transport's jitter is taken for motion
    # zero stamps (a publisher that does not stamp) are refused with the way out
    msgs = [(0, r, n, p) for _, r, n, p in joint_msgs(t, q)]
    bag0 = rosbags_bag(tmp_path / "zero", "sqlite3", msgs)
    with pytest.raises(LogError, match=r'header stamps of /joint_states are all zero .* stamps = "receive"'):
        read_bag_joints(bag0)
    assert read_bag_joints(bag0, fmt=fmt).log.t.size == N


@pytest.mark.parametrize("names", [
    ["A1", "A2", "A3", "A4", "A5", "A6"],
    ["joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6"],
    ["kr6/joint_a1", "kr6/joint_a2", "kr6/joint_a3", "kr6/joint_a4", "kr6/joint_a5", "kr6/joint_a6"],
    ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint", "wrist_3_joint"],
])
def test_common_joint_spellings_map_to_a1_a6(names):
    shuffled = [names[i] for i in (3, 0, 5, 1, 4, 2)] + ["gripper"]
    found, _ = map_joint_names(shuffled)
    assert found == names


def test_urdf_and_mapping_names_win_and_a_missing_joint_is_one_line(tmp_path):
    urdf = ["base_to_shoulder", "shoulder_to_arm", "arm_to_elbow", "elbow_to_wrist", "wrist_bend", "flange_turn"]
    assert map_joint_names(urdf[::-1], urdf_names=urdf)[0] == urdf
    with pytest.raises(LogError, match=r"cannot tell A1…A6 among the joint names"):
        map_joint_names(urdf)
    assert map_joint_names(urdf, columns=urdf[::-1])[0] == urdf[::-1]
    t = np.arange(N) * CYCLE_S
    q = smooth_joints(t)
    five = [(s, r, [n for n in nm if n != "joint_a6"], [p for n, p in zip(nm, pos) if n != "joint_a6"])
            for s, r, nm, pos in joint_msgs(t, q)]
    bag = rosbags_bag(tmp_path / "five", "mcap", five)
    with pytest.raises(LogError) as err:
        read_bag_joints(bag)
    assert "\n" not in str(err.value) and "no joint for A6 among the names" in str(err.value)
    # named in the mapping but not in the bag
    fmt = ColumnMap.from_dict({"joints": {"columns": [*NAMES[:5], "joint_a7"]}}).joints
    with pytest.raises(LogError, match=r"the joint 'joint_a7' \(from the mapping\) is not among the names"):
        read_bag_joints(bag, fmt=fmt)


def test_damaged_joint_states_are_masked_or_refused_like_a_csv_log(tmp_path):
    t = np.arange(N) * CYCLE_S
    q = smooth_joints(t)
    msgs = joint_msgs(t, q, extra=False)
    # one message lacks A3 (masked, bridged), one is NaN (masked), one is repeated (dropped)
    s, r, nm, pos = msgs[50]
    msgs[50] = (s, r, [n for n in nm if n != "joint_a3"], [p for n, p in zip(nm, pos) if n != "joint_a3"])
    s, r, nm, pos = msgs[90]
    msgs[90] = (s, r, nm, [np.nan] * 6)
    msgs.insert(121, (msgs[120][0], msgs[120][1] + 1, msgs[120][2], msgs[120][3]))
    bag = rosbags_bag(tmp_path / "damaged", "sqlite3", msgs)
    log = read_bag_joints(bag).log
    kinds = [i.kind for i in log.report.issues]
    assert kinds == ["nan", "duplicate", "gap"]
    assert "messages 51, 91: missing or non-finite values in joint_a1" in log.report.issues[0].message
    out, rep = resample_joints(log, n=N, cycle_s=CYCLE_S)
    assert rep.info["bridged_cycles"] == 2
    np.testing.assert_allclose(out, q, atol=1e-5)
    # a stamp that jumps back a lot (a clock reset) refuses the bag, naming the message
    back = joint_msgs(t, q)
    s, r, nm, pos = back[150]
    back[150] = (s - 10**9, r, nm, pos)
    with pytest.raises(LogError, match=r"message 151: time goes back by 0.988 s"):
        read_bag_joints(rosbags_bag(tmp_path / "back", "mcap", back))
    # a bag of degrees read as the ROS convention (rad) would not follow; the mapping says so
    fmt = ColumnMap.from_dict({"joints": {"unit": "deg"}}).joints
    degbag = rosbags_bag(tmp_path / "deg", "mcap", joint_msgs(t, q / DEG_TO_RAD))
    np.testing.assert_allclose(read_bag_joints(degbag, fmt=fmt).log.q, q, atol=1e-12)


def test_missing_topic_and_not_a_bag_are_one_line(tmp_path, capsys):
    t = np.arange(N) * CYCLE_S
    bag = rosbags_bag(tmp_path / "run", "mcap", joint_msgs(t, smooth_joints(t)))
    with pytest.raises(LogError, match=r"no topic '/robot/joint_states' in the bag \(it has /joint_states "
                                       r"\(sensor_msgs/msg/JointState\)\); pass the right one with --joints-topic"):
        read_bag_joints(bag, topic="/robot/joint_states")
    with pytest.raises(LogError, match=r"no topic '/tracker/pose' .* --tracker-topic"):
        read_bag_tracker(bag, topic="/tracker/pose", t_ref_ns=0)
    with pytest.raises(LogError, match=r"carries sensor_msgs/msg/JointState; expected geometry_msgs"):
        read_bag_tracker(bag, topic="/joint_states", t_ref_ns=0)
    (tmp_path / "empty").mkdir()
    with pytest.raises(LogError, match=r"not a ROS 2 bag directory \(no metadata.yaml\)"):
        read_bag_joints(tmp_path / "empty")
    cmd = tmp_path / "c.csv"
    assert main(["export", "--standard", "--path", "reference", "--out", str(cmd)]) == 0
    capsys.readouterr()
    out = tmp_path / "run.h5"
    assert main(["import", "--commands", str(cmd), "--bag", str(bag), "--joints-topic", "/js", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no topic '/js'" in err and not out.exists()


@pytest.fixture(scope="module")
def twin_run(tmp_path_factory):
    """The twin running the reference commands (joints only): its samples, and the commands file."""
    d = tmp_path_factory.mktemp("twin")
    cs = make_commands("reference")
    write_commands(cs, d / "c0.csv")
    logs = simulate_logs(TwinPlant("kr6", seed=4), cs.q_command, tracker=False)
    return d, logs


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_rosbags_written_bag_of_the_twin_imports_to_the_csv_record(twin_run, tmp_path, storage):
    d, logs = twin_run
    write_joint_log(tmp_path / "j0.csv", logs.t, logs.q_motor)
    csv = import_run(d / "c0.csv", tmp_path / "j0.csv").record
    names = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint",
             "wrist_3_joint"]
    bag = rosbags_bag(tmp_path / "bag", storage, joint_msgs(logs.t, logs.q_motor, names=names))
    res = import_run(d / "c0.csv", bag=bag)
    rec = res.record
    np.testing.assert_allclose(rec.q_motor, csv.q_motor, atol=2e-9)
    np.testing.assert_array_equal(rec.q_command, csv.q_command)
    np.testing.assert_allclose(rec.x_motor, csv.x_motor, atol=1e-8)
    j = rec.meta["joints_log"]
    assert j["format"] == "ROS 2 bag" and j["joint_names"] == names and j["names_from"] == "the UR names"
    assert j["follow"]["lag_cycles"] == csv.meta["joints_log"]["follow"]["lag_cycles"]
    # the joints given twice are refused
    with pytest.raises(LogError, match=r"either as a bag .* or as a file"):
        import_run(d / "c0.csv", tmp_path / "j0.csv", bag=bag)
