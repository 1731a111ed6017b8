"""ROS 2 bags (MCAP or sqlite3): the joint states and the tracker topic as a joint log and a tracker recording.

A ROS 2 cell (kuka_drivers, ur_robot_driver, ros2_control) records
``sensor_msgs/msg/JointState`` on ``/joint_states``; a tracker driver
often publishes ``geometry_msgs/msg/PointStamped`` (or ``PoseStamped``,
``PoseWithCovarianceStamped``, ``TransformStamped``) into the same bag.
The bag is read with the ``rosbags`` library (pure Python, no ROS
install), from its directory (``metadata.yaml`` and the ``.mcap`` or
``.db3`` storage file).

* **Time stamps**: the messages' header stamps (when the sample was taken),
  not the bag's receive times (when the recorder got it, with the
  transport's jitter); ``stamps = "receive"`` in the mapping uses the
  receive times for publishers that do not stamp.  All times are counted
  from the first joint-state stamp (integer nanoseconds, exact), the
  tracker's too: a tracker stamping on the same clock stays in sync, a
  tracker with its own clock keeps it (the import estimates the offset
  from the run's motion, as for a CSV export).
* **Joints**: ``JointState.name`` is mapped to A1…A6 by the mapping's
  ``columns`` (six names), else the robot file's URDF joint names, else
  the common spellings — ``A1``…, ``a1``…, ``joint_a1``…, ``joint_1``…,
  ``joint1``…, ``axis_1``…, ``j1``…, ``q1``… (with any namespace or prefix,
  ``kr6/joint_a1``) and the UR names ``shoulder_pan_joint`` … ``wrist_3_joint``.
  Positions in rad (REP 103; ``unit = "deg"`` in the mapping otherwise).
  Extra joints (a gripper) are ignored; a message without one of the six
  counts as a missing sample.
* **Tracker**: the point in its own frame (``header.frame_id`` is reported),
  in m; NaN = dropout.

The samples then go through the same checks as a CSV log
(:func:`~flexpath.cell.logs.joint_log.check_joint_samples`,
:func:`~flexpath.cell.logs.tracker_log.check_tracker_samples`); sample numbers
in the messages are the message's position in its topic (1-based).
"""

from __future__ import annotations

import logging
import os
import re
import secrets
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from flexpath.cell.logs.joint_log import JointLog, check_joint_samples
from flexpath.cell.logs.mapping import LogFormat
from flexpath.cell.logs.table import LogError, _Issues
from flexpath.cell.logs.tracker_log import TrackerLog, check_tracker_samples
from flexpath.conventions import N_JOINTS

logger = logging.getLogger(__name__)

__all__ = ["BagJoints", "read_bag_joints", "read_bag_tracker", "map_joint_names", "write_bag", "write_twin_bag",
           "is_bag", "JOINT_STATE", "TRACKER_TYPES", "TWIN_JOINT_NAMES", "STAMP_BASE_NS"]

JOINT_STATE = "sensor_msgs/msg/JointState"
#: Tracker message types read, and where the position is.
TRACKER_TYPES: dict[str, tuple[str, ...]] = {
    "geometry_msgs/msg/PointStamped": ("point",),
    "geometry_msgs/msg/PoseStamped": ("pose", "position"),
    "geometry_msgs/msg/PoseWithCovarianceStamped": ("pose", "pose", "position"),
    "geometry_msgs/msg/TransformStamped": ("transform", "translation"),
}
#: Joint names the twin writes (the kuka_drivers spelling).
TWIN_JOINT_NAMES: tuple[str, ...] = tuple(f"joint_a{j}" for j in range(1, N_JOINTS + 1))
#: Header stamp of the twin's first cycle, ns (2023-11-14T22:13:20Z: a plausible ROS time).
STAMP_BASE_NS: int = 1_700_000_000 * 1_000_000_000

_UR_NAMES = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint",
             "wrist_3_joint")
#: Spelling families of A1…A6: each a pattern for the (lower-cased) end of a joint name.
_FAMILIES: tuple[tuple[str, str], ...] = (
    ("A1…A6", r"(?:^|[^a-z0-9])a{j}"),
    ("joint_a1…", r"(?:^|[^a-z0-9])joint_?a_?{j}"),
    ("joint_1…", r"(?:^|[^a-z0-9])joint_?{j}"),
    ("axis_1…", r"(?:^|[^a-z0-9])(?:axis|achse)_?{j}"),
    ("j1…", r"(?:^|[^a-z0-9])j_?{j}"),
    ("q1…", r"(?:^|[^a-z0-9])q_?{j}"),
)


def _typestore():
    return get_typestore(Stores.ROS2_HUMBLE)


def is_bag(path: str | os.PathLike[str]) -> bool:
    """A ROS 2 bag directory (``metadata.yaml`` inside) or one of its storage files."""
    p = Path(path)
    return (p.is_dir() and (p / "metadata.yaml").is_file()) or p.suffix.lower() in (".mcap", ".db3")


def _bag_dir(bag: str | os.PathLike[str]) -> Path:
    p = Path(bag)
    if p.is_file() and p.suffix.lower() in (".mcap", ".db3") and (p.parent / "metadata.yaml").is_file():
        return p.parent
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such bag (give the bag directory, with its metadata.yaml)")
    if not p.is_dir() or not (p / "metadata.yaml").is_file():
        raise LogError(f"{p}: not a ROS 2 bag directory (no metadata.yaml); give the directory that "
                       "ros2 bag record wrote (with metadata.yaml and the .mcap or .db3 file)")
    return p


@dataclass(frozen=True)
class _Topic:
    stamps_ns: np.ndarray     # header (or receive) stamps, int64
    receive_ns: np.ndarray
    msgs: list
    msgtype: str


def _read_topic(bag: Path, topic: str, types: Sequence[str], *, option: str) -> _Topic:
    try:
        reader = Reader(bag)
        reader.open()
    except Exception as exc:  # rosbags raises ReaderError and storage errors
        raise LogError(f"{bag}: cannot open the bag ({exc}); is it complete (ros2 bag record stopped cleanly)?") \
            from None
    try:
        cons = [c for c in reader.connections if c.topic == topic]
        if not cons:
            have = ", ".join(f"{c.topic} ({c.msgtype})" for c in reader.connections) or "no topics"
            raise LogError(f"{bag}: no topic {topic!r} in the bag (it has {have}); pass the right one with {option}")
        bad = [c.msgtype for c in cons if c.msgtype not in types]
        if bad:
            raise LogError(f"{bag}: topic {topic} carries {bad[0]}; expected {' or '.join(types)}")
        ts = _typestore()
        msgs, stamps, recv = [], [], []
        for con, t_recv, raw in reader.messages(connections=cons):
            try:
                msg = ts.deserialize_cdr(raw, con.msgtype)
            except Exception as exc:
                raise LogError(f"{bag}: message {len(msgs) + 1} of {topic} cannot be decoded as {con.msgtype} "
                               f"({exc})") from None
            msgs.append(msg)
            st = msg.header.stamp
            stamps.append(int(st.sec) * 1_000_000_000 + int(st.nanosec))
            recv.append(int(t_recv))
    finally:
        reader.close()
    if not msgs:
        raise LogError(f"{bag}: topic {topic} holds no messages")
    return _Topic(stamps_ns=np.asarray(stamps, np.int64), receive_ns=np.asarray(recv, np.int64), msgs=msgs,
                  msgtype=cons[0].msgtype)


def _stamps(topic: _Topic, fmt: LogFormat, bag: Path, name: str) -> np.ndarray:
    if fmt.stamps == "receive":
        return topic.receive_ns
    if not np.any(topic.stamps_ns):
        raise LogError(f"{bag}: the header stamps of {name} are all zero (the publisher does not stamp its "
                       "messages); set stamps = \"receive\" in the mapping to use the bag's receive times (less "
                       "exact: they carry the transport's jitter)")
    return topic.stamps_ns


def map_joint_names(names: Sequence[str], *, columns: Sequence[str] | None = None,
                    urdf_names: Sequence[str] | None = None, where: str = "JointState") -> tuple[list[str], str]:
    """The six joint names of A1…A6 among ``names``, and how they were found.

    Raises
    ------
    LogError
        A named joint is not in ``names``, or no spelling finds all six
        (the message names the missing axis and the names seen).
    """
    seen = list(dict.fromkeys(names))
    hint = "name the six joints in the mapping: [joints] columns = [\"…\", …] (--map)"
    if columns is not None:
        missing = [c for c in columns if c not in seen]
        if missing:
            raise LogError(f"{where}: the joint {missing[0]!r} (from the mapping) is not among the names "
                           f"({', '.join(seen)})")
        return list(columns), "the mapping"
    if urdf_names is not None and all(n in seen for n in urdf_names):
        return list(urdf_names), "the robot's URDF"
    lowered = [n.lower() for n in seen]
    best: tuple[int, str, list[str | None]] | None = None
    for label, pattern in _FAMILIES:
        found: list[str | None] = []
        for j in range(1, N_JOINTS + 1):
            rx = re.compile(pattern.format(j=j) + r"$")
            hits = [seen[i] for i, n in enumerate(lowered) if rx.search(n)]
            found.append(hits[0] if len(hits) == 1 else None)
        score = sum(f is not None for f in found)
        if score == N_JOINTS and len(set(found)) == N_JOINTS:
            return [f for f in found if f is not None], label
        if best is None or score > best[0]:
            best = (score, label, found)
    ur = [n for n in _UR_NAMES if n in seen]
    if len(ur) == N_JOINTS:
        return list(_UR_NAMES), "the UR names"
    if best is not None and best[0] >= 3:
        missing = [f"A{j + 1}" for j, f in enumerate(best[2]) if f is None]
        raise LogError(f"{where}: no joint for {', '.join(missing)} among the names ({', '.join(seen)}; read as "
                       f"{best[1]}); JointState must hold all six axes — or {hint}")
    raise LogError(f"{where}: cannot tell A1…A6 among the joint names ({', '.join(seen)}); {hint}")


@dataclass(frozen=True)
class BagJoints:
    """The joint states of a bag.

    Attributes
    ----------
    log : JointLog
        Times from the first stamp, s; angles, rad.
    t_ref_ns : int
        The stamp counted as time 0, ns (the tracker's times use it too).
    names : tuple of str
        The JointState names read as A1…A6.
    """

    log: JointLog
    t_ref_ns: int
    names: tuple[str, ...]


def read_bag_joints(
    bag: str | os.PathLike[str],
    *,
    topic: str = "/joint_states",
    fmt: LogFormat | None = None,
    urdf_names: Sequence[str] | None = None,
    q_reference: np.ndarray | None = None,
    duration_s: float | None = None,
) -> BagJoints:
    """Read the ``sensor_msgs/msg/JointState`` topic of a bag as a checked joint log.

    Parameters
    ----------
    bag : str or PathLike
        The bag directory (or its ``.mcap`` / ``.db3`` file).
    topic : str
        The joint-state topic.
    fmt : LogFormat, optional
        The ``[joints]`` table of the mapping (``columns`` = joint names,
        ``unit``, ``stamps``, ``t0`` …).
    urdf_names : sequence of 6 str, optional
        The robot file's URDF joint names.
    q_reference, duration_s :
        As in :func:`flexpath.cell.logs.read_joint_log`.

    Returns
    -------
    BagJoints

    Raises
    ------
    LogError
        No such topic (the message lists the bag's topics), a joint missing
        from JointState, unstamped messages, or a refusal of the checks.
    """
    fmt = fmt or LogFormat()
    d = _bag_dir(bag)
    top = _read_topic(d, topic, (JOINT_STATE,), option="--joints-topic")
    all_names = [n for m in top.msgs for n in m.name]
    names, how = map_joint_names(all_names, columns=[str(c) for c in fmt.columns] if fmt.columns else None,
                                 urdf_names=urdf_names, where=f"{d}: {topic}")
    stamps = _stamps(top, fmt, d, topic)
    ref = int(stamps.min())
    q = np.full((len(top.msgs), N_JOINTS), np.nan)
    index_cache: dict[tuple[str, ...], list[int | None]] = {}
    for k, msg in enumerate(top.msgs):
        key = tuple(msg.name)
        idx = index_cache.get(key)
        if idx is None:
            pos = {n: i for i, n in enumerate(key)}
            idx = index_cache[key] = [pos.get(n) for n in names]
        p = np.asarray(msg.position, float)
        for j, i in enumerate(idx):
            if i is not None and i < p.size:
                q[k, j] = p[i]
    t = (stamps - ref).astype(float) * 1e-9
    info: dict[str, Any] = {"format": "ROS 2 bag", "topic": topic, "joint_names": names, "names_from": how,
                            "stamps": fmt.stamps, "storage": _storage(d)}
    log = check_joint_samples(t, q, np.arange(1, t.size + 1), issues=_Issues(d), n_rows=t.size, names=names,
                              time_name="header.stamp", time_unit="s", unit=fmt.unit or "rad",
                              q_reference=q_reference, duration_s=duration_s, info=info, noun="message",
                              resolution_deg=fmt.resolution)
    return BagJoints(log=log, t_ref_ns=ref, names=tuple(names))


def read_bag_tracker(
    bag: str | os.PathLike[str],
    *,
    topic: str,
    t_ref_ns: int,
    fmt: LogFormat | None = None,
    duration_s: float | None = None,
) -> TrackerLog:
    """Read a tracker topic (PointStamped, PoseStamped, …) in its own frame and clock.

    Parameters
    ----------
    bag : str or PathLike
    topic : str
    t_ref_ns : int
        The stamp counted as time 0 (:attr:`BagJoints.t_ref_ns`).
    fmt : LogFormat, optional
        The ``[tracker]`` table (``unit``, ``stamps``).
    duration_s : float, optional

    Returns
    -------
    TrackerLog
    """
    fmt = fmt or LogFormat()
    d = _bag_dir(bag)
    top = _read_topic(d, topic, tuple(TRACKER_TYPES), option="--tracker-topic")
    stamps = _stamps(top, fmt, d, topic)
    path = TRACKER_TYPES[top.msgtype]
    xyz = np.empty((len(top.msgs), 3))
    frames = set()
    for k, msg in enumerate(top.msgs):
        obj = msg
        for attr in path:
            obj = getattr(obj, attr)
        xyz[k] = (obj.x, obj.y, obj.z)
        frames.add(msg.header.frame_id)
    t = (stamps - int(t_ref_ns)).astype(float) * 1e-9
    info = {"format": "ROS 2 bag", "topic": topic, "msgtype": top.msgtype, "frame_id": sorted(frames),
            "stamps": fmt.stamps}
    return check_tracker_samples(t, xyz, np.arange(1, t.size + 1), issues=_Issues(d), n_rows=t.size,
                                 names=[f"{'.'.join(path)}.{a}" for a in "xyz"], time_unit="s", unit=fmt.unit or "m",
                                 duration_s=duration_s, info=info, noun="message")


def _storage(d: Path) -> str:
    if any(d.glob("*.mcap")):
        return "mcap"
    if any(d.glob("*.db3")):
        return "sqlite3"
    return "unknown"


# --- writing ---------------------------------------------------------------------------------------


def write_bag(
    directory: str | os.PathLike[str],
    joint_stamps_ns: np.ndarray,
    q: np.ndarray,
    *,
    joint_names: Sequence[str] = TWIN_JOINT_NAMES,
    joints_topic: str = "/joint_states",
    tracker: tuple[np.ndarray, np.ndarray] | None = None,
    tracker_topic: str = "/tracker/point",
    tracker_frame: str = "tracker",
    joint_receive_ns: np.ndarray | None = None,
    tracker_receive_ns: np.ndarray | None = None,
    storage: str = "mcap",
    overwrite: bool = False,
) -> Path:
    """Write joint states (and tracker points) as a ROS 2 bag directory.

    The bag is written into a hidden directory next to ``directory`` and
    moved into place when complete; an existing bag only with ``overwrite``.

    Parameters
    ----------
    directory : str or PathLike
        The bag directory to create.
    joint_stamps_ns : (M,) ndarray of int
        Header stamps of the joint states, ns.
    q : (M, 6) ndarray
        Joint angles, rad.
    tracker : ((K,) int ndarray, (K, 3) ndarray), optional
        Header stamps (ns) and points (m, tracker frame) of
        ``geometry_msgs/msg/PointStamped`` messages.
    joint_receive_ns, tracker_receive_ns : ndarray of int, optional
        The recorder's receive times (the bag's message times); default the
        header stamps.
    storage : {"mcap", "sqlite3"}

    Returns
    -------
    pathlib.Path
    """
    if storage not in ("mcap", "sqlite3"):
        raise ValueError("storage must be 'mcap' or 'sqlite3'")
    target = Path(directory)
    if target.exists() or target.is_symlink():
        if not overwrite:
            raise FileExistsError(f"{target}: exists; not overwritten (use --force to replace it)")
        _refuse_non_bag(target)
    ts = _typestore()
    T = ts.types
    JS, H, Time = T[JOINT_STATE], T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    PS, P = T["geometry_msgs/msg/PointStamped"], T["geometry_msgs/msg/Point"]

    def stamp(ns: int):
        return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))

    stamps = np.asarray(joint_stamps_ns, np.int64)
    recv = stamps if joint_receive_ns is None else np.asarray(joint_receive_ns, np.int64)
    events = [(int(recv[k]), 0, k) for k in range(stamps.size)]
    if tracker is not None:
        t_st = np.asarray(tracker[0], np.int64)
        t_rx = t_st if tracker_receive_ns is None else np.asarray(tracker_receive_ns, np.int64)
        events += [(int(t_rx[k]), 1, k) for k in range(t_st.size)]
    events.sort()
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp_parent = target.parent / f".{target.name}.{secrets.token_hex(4)}.tmp"
    tmp_parent.mkdir()
    tmp = tmp_parent / target.name
    empty = np.zeros(0)
    try:
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        with Writer(tmp, version=9, storage_plugin=plugin) as w:
            cj = w.add_connection(joints_topic, JOINT_STATE, typestore=ts)
            ct = w.add_connection(tracker_topic, PS.__msgtype__, typestore=ts) if tracker is not None else None
            names = list(joint_names)
            for t_recv, kind, k in events:
                if kind == 0:
                    msg = JS(header=H(stamp=stamp(int(stamps[k])), frame_id=""), name=names,
                             position=np.asarray(q[k], float), velocity=empty, effort=empty)
                    w.write(cj, t_recv, ts.serialize_cdr(msg, JOINT_STATE))
                else:
                    x = tracker[1][k]
                    msg = PS(header=H(stamp=stamp(int(t_st[k])), frame_id=tracker_frame),
                             point=P(x=float(x[0]), y=float(x[1]), z=float(x[2])))
                    w.write(ct, t_recv, ts.serialize_cdr(msg, PS.__msgtype__))
        if target.exists():
            shutil.rmtree(target)
        os.replace(tmp, target)
    finally:
        shutil.rmtree(tmp_parent, ignore_errors=True)
    logger.info("wrote bag %s (%s): %d joint states%s", target, storage, stamps.size,
                "" if tracker is None else f", {len(tracker[0])} tracker points")
    return target


def _refuse_non_bag(target: Path) -> None:
    """Raise unless ``target`` is a bag directory that ``overwrite`` may replace.

    Replacing a bag removes the whole directory, so only a directory that
    holds ``metadata.yaml`` and nothing but ``*.mcap`` / ``*.db3`` storage
    files (and that metadata) is replaced; anything else is left untouched.
    """
    if target.is_symlink() or not target.is_dir():
        raise FileExistsError(f"{target}: exists and is not a bag directory; not replaced, even with --force "
                              "(remove it yourself or choose another name)")
    entries = list(target.iterdir())
    names = {e.name for e in entries}
    others = sorted(e.name for e in entries if e.name != "metadata.yaml"
                    and not (e.is_file() and not e.is_symlink() and e.suffix in (".mcap", ".db3")))
    if "metadata.yaml" not in names or others:
        what = "no metadata.yaml" if "metadata.yaml" not in names else f"it also holds {', '.join(others[:3])}" + (
            " …" if len(others) > 3 else "")
        raise FileExistsError(f"{target}: exists and is not a ROS 2 bag directory ({what}); not replaced, even "
                              "with --force (remove it yourself or choose another name)")


def write_twin_bag(
    directory: str | os.PathLike[str],
    logs,
    *,
    joints_topic: str = "/joint_states",
    tracker_topic: str | None = None,
    storage: str = "mcap",
    seed: int = 0,
    overwrite: bool = False,
) -> Path:
    """The twin's run as a ROS 2 cell records it.

    Joint states ``joint_a1…joint_a6`` stamped at the command cycle
    (:data:`STAMP_BASE_NS` + k·T); the tracker's valid samples as
    ``PointStamped`` (frame ``tracker``) stamped on the device clock
    (:data:`STAMP_BASE_NS` + t_dev), lost samples not published.  The bag's
    receive times lag the stamps by a random 0.2–1.5 ms (joints) and
    0.5–2.5 ms (tracker), drawn from ``seed``: only the header stamps are exact.

    Parameters
    ----------
    directory : str or PathLike
    logs : TwinLogs
        From :func:`flexpath.twin.files.simulate_logs`.
    tracker_topic : str, optional
        Write the tracker samples to this topic (``logs`` must hold them).
    storage : {"mcap", "sqlite3"}
    seed : int
        Seed of the receive-time jitter.

    Returns
    -------
    pathlib.Path
    """
    rng = np.random.default_rng([seed, 2718])
    t_ns = STAMP_BASE_NS + np.round(np.asarray(logs.t, float) * 1e9).astype(np.int64)
    recv = t_ns + rng.integers(200_000, 1_500_000, t_ns.size)
    tracker = None
    t_rx = None
    if tracker_topic is not None:
        if logs.tracker is None:
            raise ValueError("no tracker samples to write: simulate with tracker=True")
        ok = np.asarray(logs.tracker.valid, bool)
        st = STAMP_BASE_NS + np.round(np.asarray(logs.tracker.t, float)[ok] * 1e9).astype(np.int64)
        tracker = (st, np.asarray(logs.tracker.xyz, float)[ok])
        t_rx = st + rng.integers(500_000, 2_500_000, st.size)
    return write_bag(directory, t_ns, logs.q_motor, joints_topic=joints_topic, tracker=tracker,
                     tracker_topic=tracker_topic or "/tracker/point", joint_receive_ns=recv, tracker_receive_ns=t_rx,
                     storage=storage, overwrite=overwrite)
