"""Bring your own robot and tracker: export commands, import logs, calibrate, train offline.

The file loop (each step one CLI command, one library function)::

    flexpath export --standard --path P --excitation --out c0.csv     make_commands + write_commands
        … the robot runs c0.csv; its controller logs joints.csv, the tracker exports tracker.csv …
    flexpath calibrate --tracker static.csv --joints static_joints.csv --out tracker.toml
                                                                      calibrate_logs
    flexpath import --commands c0.csv --joints j0.csv [--tracker t0.csv --calibration tracker.toml]
                    [--map columns.toml] --out run0.h5                import_run
    flexpath import --commands c0.csv --joints trace.dat …             (a KUKA.Trace export)
    flexpath import --commands c0.csv --bag run_bag/ --joints-topic /joint_states
                    [--tracker-topic /tracker/point --calibration tracker.toml] …   (a ROS 2 bag)
    flexpath train --records run0.h5 run1.h5 … --out ctrl.json        train_records
    flexpath export --controller ctrl.json --path P --excitation --out c1.csv   … and so on.

The twin can play the cell: ``flexpath simulate --commands c0.csv
--out-joints j0.csv --out-tracker t0.csv`` (:func:`~flexpath.twin.files.simulate_logs`,
:func:`~flexpath.twin.files.write_twin_logs`), ``--out-trace DIR`` (a KUKA.Trace export,
:func:`write_twin_trace`), ``--out-bag DIR`` (a ROS 2 bag, :func:`write_twin_bag`).

Its modules
-----------
* :mod:`.table` — delimited files, row-numbered issues (:class:`LogIssue`,
  :class:`LogReport`, :class:`LogError`);
* :mod:`.mapping` — ``columns.toml`` (:class:`ColumnMap`, :class:`LogFormat`);
* :mod:`.joint_log` — robot joint logs: read, check, resample, write;
* :mod:`.tracker_log` — tracker exports: read, check, write;
* :mod:`.diadem` — KUKA.Trace / DIAdem exports (``.dat`` + ``.r64`` …): read, write;
* :mod:`.rosbag` — ROS 2 bags (MCAP, sqlite3): joint states and tracker topics;
* :mod:`.commands` — command trajectories and their sidecar;
* :mod:`.importer` — :func:`import_run`, :func:`calibrate_logs`;
* :mod:`.offline` — :func:`train_records`, :class:`RecordPlant`;
The twin as the cell is :mod:`flexpath.twin.files`.
"""

from flexpath.cell.logs.commands import (
    CommandSet,
    controller_from_meta,
    make_commands,
    read_commands,
    sidecar_path,
    write_commands,
)
from flexpath.cell.logs.diadem import TraceLog, read_diadem_header, read_trace_joints, write_diadem, write_twin_trace
from flexpath.cell.logs.importer import ImportResult, LogCalibration, calibrate_logs, import_run, nominal_model
from flexpath.cell.logs.joint_log import (
    JointLog,
    check_joint_samples,
    follow_check,
    read_joint_log,
    resample_joints,
    write_joint_log,
)
from flexpath.cell.logs.mapping import ColumnMap, LogFormat
from flexpath.cell.logs.offline import (
    MissingRunError,
    OfflineResult,
    RecordPlant,
    excitation_of,
    load_records,
    path_from_record,
    train_records,
)
from flexpath.cell.logs.rosbag import (
    BagJoints,
    map_joint_names,
    read_bag_joints,
    read_bag_tracker,
    write_bag,
    write_twin_bag,
)
from flexpath.cell.logs.table import LogError, LogIssue, LogReport, format_rows, read_table
from flexpath.cell.logs.tracker_log import TrackerLog, check_tracker_samples, read_tracker_log, write_tracker_log

__all__ = [
    "BagJoints",
    "ColumnMap",
    "CommandSet",
    "ImportResult",
    "JointLog",
    "LogCalibration",
    "LogError",
    "LogFormat",
    "LogIssue",
    "LogReport",
    "MissingRunError",
    "OfflineResult",
    "RecordPlant",
    "TraceLog",
    "TrackerLog",
    "calibrate_logs",
    "check_joint_samples",
    "check_tracker_samples",
    "controller_from_meta",
    "excitation_of",
    "follow_check",
    "format_rows",
    "import_run",
    "load_records",
    "make_commands",
    "map_joint_names",
    "nominal_model",
    "path_from_record",
    "read_bag_joints",
    "read_bag_tracker",
    "read_commands",
    "read_diadem_header",
    "read_joint_log",
    "read_table",
    "read_trace_joints",
    "read_tracker_log",
    "resample_joints",
    "sidecar_path",
    "train_records",
    "write_bag",
    "write_commands",
    "write_diadem",
    "write_joint_log",
    "write_tracker_log",
    "write_twin_bag",
    "write_twin_trace",
]
