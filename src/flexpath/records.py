"""One run of a robot: desired, commanded and measured signals plus metadata.

A :class:`Record` is what every plant returns (the twin, a real robot over
RSI, a log importer) and what the learning code consumes.  Shapes follow
:mod:`flexpath.conventions`: time first, SI units.

The I/O functions (HDF5 native, CSV export/import) live in this module too.
Every writer validates the record first and writes atomically through
:func:`flexpath.io.atomic_path`: a file appears complete or not at all, and
an existing file is replaced only with ``overwrite=True``.

HDF5 layout (native, ``format_version`` 1)
------------------------------------------
::

    /                 attrs: format = "flexpath-record", format_version = 1,
                             meta = JSON string (must hold "cycle_s")
    /t                (N,)   s     attr unit
    /q_desired        (N, 6) rad   q_command, q_motor, q_arm alike
    /x_desired        (N, 3) m     x_motor, x_arm, x_external alike
    /tracker/t        (M,)   s     device clock
    /tracker/xyz      (M, 3) m     device frame, NaN where not valid
    /tracker/valid    (M,)   bool

Optional fields that are None are simply absent.  Arrays are stored with
gzip (level 4), shuffle and Fletcher-32 checksums, so a damaged chunk is
detected on load.

CSV layout (export/import, version 1)
-------------------------------------
::

    # flexpath-record v1 joints=rad tracker=no meta={"cycle_s": 0.012, ...}
    t,q_desired_1,...,q_desired_6,q_command_1,...,q_motor_6,x_desired_x,x_desired_y,
      x_desired_z,x_motor_x,...,x_motor_z[,q_arm_1..6][,x_arm_x..z][,x_external_x..z]
    0.0,0.1,...

One row per cycle, SI units (joints in degrees with ``joints=deg``), values
written with ``repr`` so that they read back bit for bit; NaN as ``nan``.
The tracker samples (their own clock) go to ``<stem>.tracker.csv`` with the
header ``t,x,y,z,valid`` (s, m, 0/1), announced by ``tracker=yes``.
Row numbers in error messages are line numbers of the file (1-based).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from flexpath.conventions import N_JOINTS, RAD_TO_DEG
from flexpath.io import atomic_path, refuse_existing

logger = logging.getLogger(__name__)

__all__ = [
    "Record",
    "TrackerData",
    "RecordError",
    "validate",
    "save_h5",
    "load_h5",
    "write_csv",
    "read_csv",
    "tracker_csv_path",
    "FORMAT_NAME",
    "FORMAT_VERSION",
]

#: Value of the root attribute ``format`` of a record HDF5 file.
FORMAT_NAME: str = "flexpath-record"

#: Version of the HDF5 and CSV layouts written (and the only one read).
FORMAT_VERSION: int = 1

#: Relative tolerance on the time step: |t[k+1] - t[k] - cycle_s| <= tol * cycle_s.
T_UNIFORM_RTOL: float = 1e-9


class RecordError(ValueError):
    """A record (in memory or on disk) is missing a field or is inconsistent.

    The message names the file (if any), the field and what is expected.
    """


@dataclass(frozen=True)
class TrackerData:
    """Raw samples of the external TCP measuring device.

    Attributes
    ----------
    t : (M,) ndarray
        Time stamps on the device's own clock, s.
    xyz : (M, 3) ndarray
        TCP positions in the device's own frame, m; NaN where ``valid`` is False.
    valid : (M,) ndarray of bool
        False for dropouts.
    """

    t: np.ndarray
    xyz: np.ndarray
    valid: np.ndarray


@dataclass(frozen=True)
class Record:
    """One run: metadata + time-first arrays on the robot clock.

    Attributes
    ----------
    t : (N,) ndarray
        Robot-clock time, s; ``t[k] = k * cycle_s``.
    q_desired, q_command, q_motor : (N, 6) ndarray
        Desired, commanded and measured (motor-side, joint units) angles, rad.
    x_desired, x_motor : (N, 3) ndarray
        Desired TCP and TCP computed from the encoders with the nominal
        kinematics, m, base frame.
    q_arm : (N, 6) ndarray or None
        True arm-side angles (only the twin knows them).
    x_arm : (N, 3) ndarray or None
        True arm-side TCP (only the twin knows it).
    x_external : (N, 3) ndarray or None
        External TCP measurement in the robot base frame on the robot clock
        (after calibration and clock synchronisation); NaN where missing.
    tracker : TrackerData or None
        The raw device samples in its own frame and clock.
    meta : dict
        ``cycle_s``, ``robot``, ``path``, ``source`` (``"twin"``, ``"rsi"``,
        ``"import"``), ``seed``, ``controller``, ``flexpath_version`` …
        Values must be JSON-serialisable.
    """

    t: np.ndarray
    q_desired: np.ndarray
    q_command: np.ndarray
    q_motor: np.ndarray
    x_desired: np.ndarray
    x_motor: np.ndarray
    q_arm: np.ndarray | None = None
    x_arm: np.ndarray | None = None
    x_external: np.ndarray | None = None
    tracker: TrackerData | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def n(self) -> int:
        """Number of cycles."""
        return int(self.t.shape[0])

    @property
    def cycle_s(self) -> float:
        """Command cycle, s."""
        return float(self.meta.get("cycle_s", self.t[1] - self.t[0]))

    def replace(self, **changes: Any) -> Record:
        """Return a copy with the given fields replaced (``dataclasses.replace``).

        Examples
        --------
        >>> rec.replace(x_external=x_ext, meta={**rec.meta, "synced": True})  # doctest: +SKIP
        """
        return dataclasses.replace(self, **changes)

    def validate(self, *, source: str | os.PathLike[str] | None = None) -> None:
        """Check shapes, dtypes, time axis and metadata; see :func:`validate`."""
        validate(self, source=source)


# --------------------------------------------------------------------------
# Field table
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class _Signal:
    """One per-cycle signal of a :class:`Record` (all except ``t``)."""

    name: str
    unit: str  # "rad" (N, 6) joints or "m" (N, 3) positions
    required: bool
    nan_allowed: bool  # NaN marks a missing sample

    @property
    def width(self) -> int:
        return N_JOINTS if self.unit == "rad" else 3

    @property
    def columns(self) -> list[str]:
        """CSV column names: ``q_motor_1..6`` or ``x_motor_x..z``."""
        if self.unit == "rad":
            return [f"{self.name}_{j + 1}" for j in range(N_JOINTS)]
        return [f"{self.name}_{axis}" for axis in "xyz"]


_SIGNALS: tuple[_Signal, ...] = (
    _Signal("q_desired", "rad", required=True, nan_allowed=False),
    _Signal("q_command", "rad", required=True, nan_allowed=False),
    _Signal("q_motor", "rad", required=True, nan_allowed=False),
    _Signal("x_desired", "m", required=True, nan_allowed=False),
    _Signal("x_motor", "m", required=True, nan_allowed=False),
    _Signal("q_arm", "rad", required=False, nan_allowed=False),
    _Signal("x_arm", "m", required=False, nan_allowed=False),
    _Signal("x_external", "m", required=False, nan_allowed=True),
)

_TRACKER_COLUMNS: tuple[str, ...] = ("t", "x", "y", "z", "valid")


# --------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------


def validate(record: Record, *, source: str | os.PathLike[str] | None = None) -> None:
    """Check that ``record`` is complete and consistent.

    Checks, in this order: ``meta`` is a dict that survives a JSON round trip
    unchanged and holds a positive ``cycle_s``; ``t`` is ``(N,)`` float64,
    finite, strictly increasing with steps equal to ``cycle_s`` within
    ``1e-9`` relative; every signal has shape ``(N, 6)`` (joints, rad) or
    ``(N, 3)`` (positions, m), dtype float64 and finite values (``x_external``
    may hold NaN for missing samples); the tracker has ``t (M,)`` float64
    finite and strictly increasing, ``xyz (M, 3)`` float64 finite where
    ``valid``, ``valid (M,)`` bool.

    Parameters
    ----------
    record : Record
        The record to check.
    source : str or PathLike, optional
        File the record comes from or goes to; it prefixes every message.

    Raises
    ------
    RecordError
        On the first problem found, e.g. ``"run.h5: field 'q_motor' has shape
        (100, 5); expected (N, 6) rad with N = 100"``.
    """
    where = f"{source}: " if source is not None else ""
    if not isinstance(record, Record):
        raise RecordError(f"{where}expected a Record, got {type(record).__name__}")

    cycle_s = _check_meta(record.meta, where)
    _check_time(record.t, "t", where, cycle_s=cycle_s)
    n = record.t.shape[0]

    for sig in _SIGNALS:
        value = getattr(record, sig.name)
        if value is None:
            if sig.required:
                raise RecordError(
                    f"{where}field '{sig.name}' is missing; expected "
                    f"(N, {sig.width}) {sig.unit} with N = {n}"
                )
            continue
        _check_float_array(
            value, sig.name, where, shape=(n, sig.width), dims=f"(N, {sig.width})",
            unit=sig.unit, size_name="N",
        )
        _check_values(value, sig.name, where, unit=sig.unit, nan_allowed=sig.nan_allowed)

    if record.tracker is not None:
        _check_tracker(record.tracker, where)


def _check_meta(meta: Any, where: str) -> float:
    """Check ``meta``; return its ``cycle_s``."""
    if not isinstance(meta, dict):
        raise RecordError(f"{where}field 'meta' is a {type(meta).__name__}; expected a dict")
    try:
        text = json.dumps(meta, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise RecordError(
            f"{where}field 'meta' is not JSON-serialisable ({exc}); use str, int, "
            "float (finite), bool, None, lists and dicts with string keys "
            "(convert numpy scalars with int()/float())"
        ) from None
    if json.loads(text) != meta:
        raise RecordError(
            f"{where}field 'meta' would change in a JSON round trip (tuples become "
            "lists, non-string keys become strings); use lists and string keys"
        )
    if "cycle_s" not in meta:
        raise RecordError(
            f"{where}field 'meta' has no key 'cycle_s'; expected the command cycle in s, "
            "e.g. meta={'cycle_s': conventions.CYCLE_S, ...}"
        )
    cycle_s = meta["cycle_s"]
    if (
        isinstance(cycle_s, bool)
        or not isinstance(cycle_s, (int, float))
        or not math.isfinite(cycle_s)
        or cycle_s <= 0
    ):
        raise RecordError(
            f"{where}meta['cycle_s'] is {cycle_s!r}; expected a positive number of seconds"
        )
    return float(cycle_s)


def _check_float_array(
    a: Any,
    name: str,
    where: str,
    *,
    shape: tuple[int | None, ...],
    dims: str,
    unit: str,
    size_name: str,
) -> None:
    """Check type, shape (``None`` = any length) and dtype float64 of ``a``."""
    size = shape[0]
    with_size = f" with {size_name} = {size}" if size is not None else ""
    expected = f"{dims} {unit}{with_size}"
    if not isinstance(a, np.ndarray):
        raise RecordError(
            f"{where}field '{name}' is a {type(a).__name__}; expected an ndarray {expected}"
        )
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
        raise RecordError(f"{where}field '{name}' has shape {a.shape}; expected {expected}")
    if a.dtype != np.float64:
        raise RecordError(
            f"{where}field '{name}' has dtype {a.dtype}; expected float64 "
            "(convert with np.asarray(a, dtype=float))"
        )


def _check_values(a: np.ndarray, name: str, where: str, *, unit: str, nan_allowed: bool) -> None:
    """Refuse inf always and NaN unless ``nan_allowed``; name the first bad entry."""
    bad = np.isinf(a) if nan_allowed else ~np.isfinite(a)
    if bad.any():
        index = tuple(int(i) for i in np.argwhere(bad)[0])
        at = f"index {index[0]}" + (f", column {index[1]}" if len(index) > 1 else "")
        expected = "finite values or NaN for missing samples" if nan_allowed else "finite values"
        value = float(a[index])
        raise RecordError(
            f"{where}field '{name}' holds {value!r} at {at}; expected {expected} in {unit}"
        )


def _check_time(
    t: Any, name: str, where: str, *, cycle_s: float | None, size_name: str = "N"
) -> None:
    """Check a time axis: (n,) float64, finite, strictly increasing, uniform at ``cycle_s``."""
    _check_float_array(t, name, where, shape=(None,), dims=f"({size_name},)", unit="s",
                       size_name=size_name)
    _check_values(t, name, where, unit="s", nan_allowed=False)
    dt = np.diff(t)
    if (dt <= 0).any():
        k = int(np.argmax(dt <= 0)) + 1
        raise RecordError(
            f"{where}field '{name}' is not strictly increasing: "
            f"{name}[{k}] = {float(t[k])!r} s after {name}[{k - 1}] = {float(t[k - 1])!r} s"
        )
    if cycle_s is None:
        return
    # |t[k+1] - t[k] - cycle_s| <= 1e-9 * cycle_s for every k
    off = np.abs(dt - cycle_s) > T_UNIFORM_RTOL * cycle_s
    if off.any():
        k = int(np.argmax(off))
        raise RecordError(
            f"{where}field '{name}' is not uniform: step {name}[{k + 1}] - {name}[{k}] = "
            f"{float(dt[k])!r} s; expected meta['cycle_s'] = {cycle_s!r} s "
            f"(t[k] = k * cycle_s; resample the signals or fix 'cycle_s')"
        )


def _check_tracker(tracker: Any, where: str) -> None:
    if not isinstance(tracker, TrackerData):
        raise RecordError(
            f"{where}field 'tracker' is a {type(tracker).__name__}; expected TrackerData or None"
        )
    _check_time(tracker.t, "tracker.t", where, cycle_s=None, size_name="M")
    m = tracker.t.shape[0]
    _check_float_array(tracker.xyz, "tracker.xyz", where, shape=(m, 3), dims="(M, 3)",
                       unit="m", size_name="M")
    valid = tracker.valid
    if not isinstance(valid, np.ndarray) or valid.shape != (m,) or valid.dtype != np.bool_:
        got = (
            f"shape {valid.shape}, dtype {valid.dtype}"
            if isinstance(valid, np.ndarray)
            else f"a {type(valid).__name__}"
        )
        raise RecordError(
            f"{where}field 'tracker.valid' has {got}; expected (M,) bool with M = {m}"
        )
    _check_values(tracker.xyz, "tracker.xyz", where, unit="m", nan_allowed=True)
    bad = valid & ~np.isfinite(tracker.xyz).all(axis=1)
    if bad.any():
        k = int(np.argmax(bad))
        raise RecordError(
            f"{where}field 'tracker.xyz' holds NaN at index {k} where tracker.valid is "
            "True; mark dropouts with valid=False"
        )


# --------------------------------------------------------------------------
# HDF5
# --------------------------------------------------------------------------

_H5_OPTIONS: dict[str, Any] = dict(
    compression="gzip", compression_opts=4, shuffle=True, fletcher32=True
)


def save_h5(record: Record, path: str | os.PathLike[str], *, overwrite: bool = False) -> Path:
    """Write ``record`` to an HDF5 file (layout in the module docstring).

    Parameters
    ----------
    record : Record
        Validated first; nothing is written if it is inconsistent.
    path : str or PathLike
        Target file, conventionally ``*.h5``.
    overwrite : bool
        Replace an existing file.  Without it an existing file is refused
        and left unchanged.

    Returns
    -------
    pathlib.Path
        The path written.

    Raises
    ------
    RecordError
        The record fails :func:`validate`.
    FileExistsError
        ``path`` exists and ``overwrite`` is False.
    """
    path = Path(path)
    validate(record, source=path)
    with atomic_path(path, overwrite=overwrite) as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = FORMAT_NAME
            f.attrs["format_version"] = FORMAT_VERSION
            f.attrs["meta"] = json.dumps(record.meta, allow_nan=False)
            _write_dataset(f, "t", record.t, unit="s")
            for sig in _SIGNALS:
                value = getattr(record, sig.name)
                if value is not None:
                    _write_dataset(f, sig.name, value, unit=sig.unit)
            if record.tracker is not None:
                group = f.create_group("tracker")
                _write_dataset(group, "t", record.tracker.t, unit="s")
                _write_dataset(group, "xyz", record.tracker.xyz, unit="m")
                _write_dataset(group, "valid", record.tracker.valid, unit=None)
    logger.info("saved record (N = %d) to %s", record.n, path)
    return path


def _write_dataset(group: h5py.Group, name: str, data: np.ndarray, *, unit: str | None) -> None:
    ds = group.create_dataset(name, data=data, **_H5_OPTIONS)
    if unit is not None:
        ds.attrs["unit"] = unit


def load_h5(path: str | os.PathLike[str]) -> Record:
    """Read a record written by :func:`save_h5` and validate it.

    Parameters
    ----------
    path : str or PathLike
        An HDF5 record file.

    Returns
    -------
    Record

    Raises
    ------
    FileNotFoundError
        ``path`` does not exist.
    RecordError
        The file is not HDF5, is truncated or corrupt, is not a flexpath
        record, has another ``format_version``, lacks a required dataset or
        holds an inconsistent record; the message names the file and field.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such record file")
    try:
        with h5py.File(path, "r") as f:
            record = _read_h5(f, path)
    except RecordError:
        raise
    except (OSError, KeyError, ValueError, RuntimeError, TypeError) as exc:
        raise RecordError(
            f"{path}: cannot be read as HDF5 ({exc}); the file is truncated, corrupt "
            "or not a record written by flexpath.records.save_h5"
        ) from exc
    validate(record, source=path)
    logger.debug("loaded record (N = %d) from %s", record.n, path)
    return record


def _read_h5(f: h5py.File, path: Path) -> Record:
    fmt = _as_str(f.attrs.get("format"))
    if fmt != FORMAT_NAME:
        raise RecordError(
            f"{path}: root attribute 'format' is {fmt!r}; expected {FORMAT_NAME!r} "
            "(is this a flexpath record file?)"
        )
    version = f.attrs.get("format_version")
    if isinstance(version, np.generic):
        version = version.item()
    if not isinstance(version, int) or version != FORMAT_VERSION:
        hint = (
            "; it was written by a newer flexpath, upgrade flexpath to read it"
            if isinstance(version, int) and version > FORMAT_VERSION
            else ""
        )
        raise RecordError(
            f"{path}: root attribute 'format_version' is {version!r}; this flexpath "
            f"reads version {FORMAT_VERSION}{hint}"
        )
    meta_text = _as_str(f.attrs.get("meta"))
    if meta_text is None:
        raise RecordError(f"{path}: root attribute 'meta' is missing; expected a JSON object")
    try:
        meta = json.loads(meta_text)
    except json.JSONDecodeError as exc:
        raise RecordError(f"{path}: root attribute 'meta' is not valid JSON ({exc})") from None

    known = {"t", "tracker", *(sig.name for sig in _SIGNALS)}
    for key in f.keys():
        if key not in known:
            logger.warning("%s: ignoring unknown dataset or group %r", path, key)

    arrays: dict[str, np.ndarray | None] = {
        "t": _read_dataset(f, "t", path, unit="s", expected="(N,) s", required=True)
    }
    for sig in _SIGNALS:
        arrays[sig.name] = _read_dataset(
            f, sig.name, path, unit=sig.unit, expected=f"(N, {sig.width}) {sig.unit}",
            required=sig.required,
        )

    tracker = None
    if "tracker" in f:
        group = f["tracker"]
        if not isinstance(group, h5py.Group):
            raise RecordError(
                f"{path}: 'tracker' is a dataset; expected a group with t, xyz, valid"
            )
        tracker = TrackerData(
            t=_read_dataset(group, "t", path, unit="s", expected="(M,) s", required=True),
            xyz=_read_dataset(group, "xyz", path, unit="m", expected="(M, 3) m", required=True),
            valid=_read_dataset(group, "valid", path, unit=None, expected="(M,) bool",
                                required=True),
        )
    return Record(**arrays, tracker=tracker, meta=meta)


def _read_dataset(
    group: h5py.Group, name: str, path: Path, *, unit: str | None, expected: str, required: bool
) -> np.ndarray | None:
    full = f"{group.name.rstrip('/')}/{name}".lstrip("/")
    obj = group.get(name)
    if obj is None:
        if required:
            raise RecordError(f"{path}: required dataset '{full}' is missing; expected {expected}")
        return None
    if not isinstance(obj, h5py.Dataset):
        raise RecordError(f"{path}: '{full}' is a group; expected a dataset {expected}")
    stored_unit = _as_str(obj.attrs.get("unit"))
    if unit is not None and stored_unit is not None and stored_unit != unit:
        raise RecordError(
            f"{path}: dataset '{full}' has unit {stored_unit!r}; expected {expected}"
        )
    try:
        return np.asarray(obj[()])
    except (OSError, ValueError, RuntimeError) as exc:
        raise RecordError(
            f"{path}: dataset '{full}' cannot be read ({exc}); the file is corrupt or truncated"
        ) from exc


def _as_str(value: Any) -> str | None:
    """HDF5 string attributes come back as str, bytes or numpy strings."""
    if value is None:
        return None
    if isinstance(value, bytes):
        return value.decode("utf-8", errors="replace")
    return str(value)


# --------------------------------------------------------------------------
# CSV
# --------------------------------------------------------------------------

_CSV_MAGIC = "# flexpath-record"
_TRACKER_MAGIC = "# flexpath-tracker"


def tracker_csv_path(path: str | os.PathLike[str]) -> Path:
    """The sibling file holding the tracker samples: ``run.csv`` → ``run.tracker.csv``."""
    path = Path(path)
    return path.with_name(f"{path.stem}.tracker.csv")


def write_csv(
    record: Record, path: str | os.PathLike[str], *, overwrite: bool = False, deg: bool = False
) -> Path:
    """Export ``record`` as a wide CSV (layout in the module docstring).

    Parameters
    ----------
    record : Record
        Validated first; nothing is written if it is inconsistent.
    path : str or PathLike
        Target file, conventionally ``*.csv``.  Tracker samples, if any, go
        to :func:`tracker_csv_path` ``(path)``.
    overwrite : bool
        Replace existing files.  Without it, if the file or its tracker
        sibling exists, nothing is written.
    deg : bool
        Write joint columns in degrees (said as ``joints=deg`` in the first
        line); positions stay in metres, time in seconds.

    Returns
    -------
    pathlib.Path
        The main file written.

    Raises
    ------
    RecordError
        The record fails :func:`validate`.
    FileExistsError
        A target exists and ``overwrite`` is False.

    Notes
    -----
    Values are written with ``repr``, the shortest text that reads back to
    the same float: the round trip is exact in radians, and within one or
    two ulp (< 1e-15 relative) in degrees.  The tracker file is moved into
    place just before the main file, so a main file never announces a
    tracker file that is not there.
    """
    path = Path(path)
    validate(record, source=path)
    tracker_path = tracker_csv_path(path)
    refuse_existing(path, overwrite=overwrite)
    if record.tracker is not None:
        refuse_existing(tracker_path, overwrite=overwrite)
    elif tracker_path.exists():
        logger.warning("%s: %s is not part of this record and is ignored", path, tracker_path)

    header = ["t"]
    blocks = [record.t[:, None]]
    for sig in _SIGNALS:
        value = getattr(record, sig.name)
        if value is None:
            continue
        header += sig.columns
        # joints leave the library in degrees only when asked: q_deg = q_rad * 180/pi
        blocks.append(value * RAD_TO_DEG if (deg and sig.unit == "rad") else value)
    table = np.hstack(blocks)
    first = (
        f"{_CSV_MAGIC} v{FORMAT_VERSION} joints={'deg' if deg else 'rad'} "
        f"tracker={'yes' if record.tracker is not None else 'no'} "
        f"meta={json.dumps(record.meta, allow_nan=False)}"
    )
    main_text = _csv_text([first, ",".join(header)], table.tolist())

    with atomic_path(path, overwrite=overwrite) as tmp:
        tmp.write_bytes(main_text.encode("utf-8"))
        if record.tracker is not None:
            tr = record.tracker
            rows = np.column_stack([tr.t, tr.xyz, tr.valid.astype(float)]).tolist()
            for row in rows:
                row[4] = int(row[4])  # valid as 0/1
            tracker_text = _csv_text(
                [
                    f"{_TRACKER_MAGIC} v{FORMAT_VERSION} device clock and frame; "
                    "t in s, x y z in m (nan for dropouts), valid 0/1",
                    ",".join(_TRACKER_COLUMNS),
                ],
                rows,
            )
            with atomic_path(tracker_path, overwrite=overwrite) as tmp_tracker:
                tmp_tracker.write_bytes(tracker_text.encode("utf-8"))
    logger.info("exported record (N = %d) to %s", record.n, path)
    return path


def _csv_text(head: list[str], rows: list[list[float]]) -> str:
    lines = head + [",".join(map(repr, row)) for row in rows]
    return "\n".join(lines) + "\n"


def read_csv(path: str | os.PathLike[str]) -> Record:
    """Import a record written by :func:`write_csv` (and its tracker sibling).

    Parameters
    ----------
    path : str or PathLike
        The main CSV file.

    Returns
    -------
    Record
        In SI units (degrees converted back to radians), validated.

    Raises
    ------
    FileNotFoundError
        ``path`` does not exist.
    RecordError
        Bad first line, unknown or missing columns, a cell that is not a
        number, a row of the wrong length, a missing tracker file or an
        inconsistent record; the message names the file, row and column.
    """
    path = Path(path)
    lines = _read_lines(path)
    if not lines:
        raise RecordError(f"{path}: file is empty; expected a record CSV written by write_csv")
    joints, has_tracker, meta = _parse_first_line(lines[0], path)
    if len(lines) < 2:
        raise RecordError(f"{path}: row 2: header missing; expected t,q_desired_1,...")
    header = [name.strip() for name in lines[1].split(",")]
    table, _ = _parse_rows(lines, header, path, first_row=3)
    index = _column_index(header, path)

    arrays: dict[str, np.ndarray | None] = {"t": table[:, index["t"]].copy()}
    for sig in _SIGNALS:
        cols = [index.get(c) for c in sig.columns]
        if all(c is None for c in cols) and not sig.required:
            arrays[sig.name] = None
            continue
        missing = [c for c, i in zip(sig.columns, cols) if i is None]
        if missing:
            unit = "deg" if (joints == "deg" and sig.unit == "rad") else sig.unit
            raise RecordError(
                f"{path}: row 2: column '{missing[0]}' missing; expected "
                f"{','.join(sig.columns)} in {unit}"
            )
        value = table[:, cols]
        if joints == "deg" and sig.unit == "rad":
            # q_rad = q_deg / (180/pi): inverts the export to within one ulp
            value = value / RAD_TO_DEG
        arrays[sig.name] = value

    tracker = None
    if has_tracker:
        tracker_path = tracker_csv_path(path)
        if not tracker_path.is_file():
            raise RecordError(
                f"{path}: says tracker=yes but {tracker_path} is missing; put the tracker "
                "file next to it or set tracker=no in the first line"
            )
        tracker = _read_tracker_csv(tracker_path)
    record = Record(**arrays, tracker=tracker, meta=meta)
    validate(record, source=path)
    return record


def _read_lines(path: Path) -> list[str]:
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    try:
        return path.read_text(encoding="utf-8").splitlines()
    except UnicodeDecodeError as exc:
        raise RecordError(f"{path}: not a UTF-8 text file ({exc}); expected a CSV") from None


def _parse_first_line(line: str, path: Path) -> tuple[str, bool, dict[str, Any]]:
    """Parse ``# flexpath-record v1 joints=rad tracker=no meta={...}``."""
    expected = (
        f"expected '{_CSV_MAGIC} v{FORMAT_VERSION} joints=rad|deg tracker=yes|no meta={{...}}'"
    )
    head, sep, meta_text = line.partition(" meta=")
    words = head.split()
    if not line.startswith(_CSV_MAGIC) or not sep or len(words) < 3:
        raise RecordError(f"{path}: row 1 is {line[:60]!r}; {expected}")
    if words[2] != f"v{FORMAT_VERSION}":
        raise RecordError(
            f"{path}: row 1: version {words[2]!r} is not supported; this flexpath reads "
            f"v{FORMAT_VERSION}"
        )
    options = dict(word.partition("=")[::2] for word in words[3:])
    joints = options.get("joints")
    tracker = options.get("tracker")
    if joints not in ("rad", "deg") or tracker not in ("yes", "no"):
        raise RecordError(f"{path}: row 1: options {' '.join(words[3:])!r}; {expected}")
    try:
        meta = json.loads(meta_text)
    except json.JSONDecodeError as exc:
        raise RecordError(f"{path}: row 1: meta is not valid JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise RecordError(
            f"{path}: row 1: meta is a JSON {type(meta).__name__}; expected an object"
        )
    return joints, tracker == "yes", meta


def _column_index(header: list[str], path: Path) -> dict[str, int]:
    """Map column names to positions; refuse duplicates and unknown names."""
    known = {"t", *(c for sig in _SIGNALS for c in sig.columns)}
    index: dict[str, int] = {}
    for i, name in enumerate(header):
        if name not in known:
            raise RecordError(
                f"{path}: row 2: unknown column {name!r}; expected t, q_desired_1..6, "
                "q_command_1..6, q_motor_1..6, x_desired_x..z, x_motor_x..z and optionally "
                "q_arm_1..6, x_arm_x..z, x_external_x..z"
            )
        if name in index:
            raise RecordError(f"{path}: row 2: column {name!r} appears twice")
        index[name] = i
    if "t" not in index:
        raise RecordError(f"{path}: row 2: column 't' missing; expected robot-clock time in s")
    return index


def _parse_rows(
    lines: list[str], header: list[str], path: Path, *, first_row: int
) -> tuple[np.ndarray, list[int]]:
    """Parse data lines ``lines[first_row - 1:]`` (blank ones skipped).

    Returns the ``(n, len(header))`` float array and the row number
    (1-based line number) of each of its rows.
    """
    rows: list[list[float]] = []
    row_numbers: list[int] = []
    for row_no, line in enumerate(lines[first_row - 1 :], start=first_row):
        if not line.strip():
            continue
        cells = line.split(",")
        if len(cells) != len(header):
            raise RecordError(
                f"{path}: row {row_no} has {len(cells)} values; expected {len(header)}, "
                "one per header column"
            )
        try:
            rows.append([float(cell) for cell in cells])
            row_numbers.append(row_no)
        except ValueError:
            for name, cell in zip(header, cells):
                try:
                    float(cell)
                except ValueError:
                    raise RecordError(
                        f"{path}: row {row_no}, column '{name}': {cell.strip()!r} is not a number"
                    ) from None
    return np.array(rows, dtype=np.float64).reshape(len(rows), len(header)), row_numbers


def _read_tracker_csv(path: Path) -> TrackerData:
    lines = _read_lines(path)
    k = 0
    while k < len(lines) and lines[k].startswith("#"):
        k += 1
    if k == len(lines):
        raise RecordError(f"{path}: header missing; expected {','.join(_TRACKER_COLUMNS)}")
    header = [name.strip() for name in lines[k].split(",")]
    if header != list(_TRACKER_COLUMNS):
        raise RecordError(
            f"{path}: row {k + 1}: header is {lines[k]!r}; expected "
            f"{','.join(_TRACKER_COLUMNS)} in s, m, m, m, 0/1"
        )
    table, row_numbers = _parse_rows(lines, header, path, first_row=k + 2)
    valid = table[:, 4]
    bad = (valid != 0) & (valid != 1)
    if bad.any():
        i = int(np.argmax(bad))
        raise RecordError(
            f"{path}: row {row_numbers[i]}, column 'valid': {float(valid[i])!r} is not 0 or 1"
        )
    return TrackerData(t=table[:, 0].copy(), xyz=table[:, 1:4].copy(), valid=valid == 1)
