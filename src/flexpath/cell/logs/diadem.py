"""KUKA.Trace exports (DIAdem ``.dat`` header + binary channel files): read the joints, write a trace.

KUKA.Trace writes what it records as DIAdem files: a text header
``trace.dat`` and binary data files (``.r64``, ``.r32``, …) beside it.
The header holds a global block and one block per channel::

    DIAEXTENDED  {@:ENGLISH
    #BEGINGLOBALHEADER
    1,WINDOWS 32Bit
    112,High -> Low              byte order of the data files (see below)
    #ENDGLOBALHEADER
    #BEGINCHANNELHEADER
    200,Time                     name
    202,ms                       unit
    210,IMPLICIT                 IMPLICIT: value k = 240 + k·241, nothing stored
    220,2182                     number of values
    240,0                        start (implicit) / offset (explicit)
    241,12                       step (implicit) / factor (explicit)
    #ENDCHANNELHEADER
    #BEGINCHANNELHEADER
    200,Axis position actual A1
    202,°
    210,EXPLICIT                 EXPLICIT: stored in a data file
    211,trace.r64                the data file (next to the header)
    213,BLOCK                    BLOCK: samples interleaved; CHANNEL: one channel after the other
    214,REAL64                   REAL64, REAL32, INT16, INT32, WORD8, WORD16, WORD32
    220,2182
    221,1                        position of the channel's first value in the file (1-based, in values)
    222,12                       BLOCK: values from one sample of the channel to the next
    240,0                        physical value = 240 + 241 · stored value
    241,1
    252,NO                       YES: values equal to 254 (or the global 111) are "no value" (NaN here)
    #ENDCHANNELHEADER

(the key numbers are DIAdem's public header definitions; other keys are
ignored).  ``IMPLIZIT``/``EXPLIZIT`` (German exports) are accepted.  Byte
order: global key 112 ``High -> Low`` is the PC (Intel, little-endian)
order DIAdem writes by default, ``Low -> High`` the interchanged
(big-endian) one; ``byte_order = "little"|"big"`` in the mapping
overrides it, and values that are implausible in the header's order but
plausible in the other refuse the file with that hint.

Channels
--------
The axis positions are found by their names and units (200, 202): a
position (``pos``, ``position``, ``angle``, ``winkel``, ``lage`` …) of
axis 1…6 (``A1``, ``Axis 1``, ``Achse1``, ``joint_1``, ``…Cmd1``), actual
(``act``, ``actual``, ``ist``, ``meas``, ``feedback``) or commanded
(``cmd``, ``command``, ``soll``, ``set``, ``setpoint``, ``target``),
axis side or motor side (``motor``, ``mot``); velocities, torques,
currents, following errors are skipped.  The actual axis-side positions
are the joint log (the encoder angles in joint units, as the CSV joint log
holds); motor-side channels are used only with ``resolution`` (joint
degrees per motor degree or per increment) in the mapping.  Units: ``°``
/ ``deg`` / ``grad``, ``rad``, increments (``inc``, ``Inkr`` …, with
``resolution``).  The time base is an explicit time channel (``time``,
``zeit``, ``t`` in s or ms) or the implicit channel.  ``--map`` overrides
any of it: ``[joints] time = "…"``, ``columns = [six actual channels]``,
``commands = [six commanded channels]``, ``unit``, ``resolution``,
``byte_order``.

The commanded positions, when the trace has them, are checked against
the command file (they must be the commands the robot ran) and, if they
start later than the trace, give the time of the first command (``t0``).

The samples then go through exactly the checks and the resampling of the
CSV joint log (:func:`flexpath.cell.logs.joint_log.check_joint_samples`,
:func:`~flexpath.cell.logs.joint_log.resample_joints`): a trace on the 1 ms,
4 ms or 12 ms grid lands on the command cycle by the same rules.
"""

from __future__ import annotations

import logging
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from flexpath.cell.logs.joint_log import JointLog, check_joint_samples
from flexpath.cell.logs.mapping import LogFormat
from flexpath.cell.logs.table import LogError, _Issues, read_log_text
from flexpath.conventions import N_JOINTS, RAD_TO_DEG
from flexpath.io import atomic_write_bytes, atomic_write_text, refuse_existing

logger = logging.getLogger(__name__)

__all__ = ["DiademChannel", "DiademHeader", "TraceLog", "is_diadem_header", "read_diadem_header",
           "read_channel", "read_trace_joints", "write_diadem", "write_twin_trace", "DIADEM_TYPES"]

#: DIAdem data types (key 214) read and written, with their numpy type codes.
DIADEM_TYPES: dict[str, str] = {"REAL64": "f8", "REAL32": "f4", "INT16": "i2", "INT32": "i4", "WORD8": "u1",
                                "WORD16": "u2", "WORD32": "u4"}
_EXTENSIONS = {"REAL64": ".r64", "REAL32": ".r32", "INT16": ".i16", "INT32": ".i32", "WORD8": ".w8",
               "WORD16": ".w16", "WORD32": ".w32"}
_KINDS = {"IMPLICIT": "IMPLICIT", "IMPLIZIT": "IMPLICIT", "EXPLICIT": "EXPLICIT", "EXPLIZIT": "EXPLICIT"}
#: |value| above which a float channel read in the header's byte order is taken as garbage.
_IMPLAUSIBLE = 1e12


@dataclass(frozen=True)
class DiademChannel:
    """One ``#BEGINCHANNELHEADER … #ENDCHANNELHEADER`` block.

    Attributes
    ----------
    number : int
        Position of the block in the header (1-based).
    line : int
        Line of its ``#BEGINCHANNELHEADER``.
    name, comment, unit : str
        Keys 200, 201, 202.
    implicit : bool
        Key 210 (IMPLICIT: ``start + k·step``, no data file).
    count : int
        Key 220.
    start, step : float
        Keys 240, 241 (implicit: start and step; explicit: offset and factor).
    file : str or None
        Key 211 (explicit).
    layout : str or None
        Key 213, ``"BLOCK"`` or ``"CHANNEL"``.
    dtype : str or None
        Key 214.
    first : int
        Key 221, position of the first value in the file (1-based, in values).
    stride : int or None
        Key 222 (BLOCK: values from one sample to the next); None = not given.
    novalue : float or None
        The "no value" marker (252 = YES, value 254 or the global 111).
    """

    number: int
    line: int
    name: str
    comment: str = ""
    unit: str = ""
    implicit: bool = False
    count: int = 0
    start: float = 0.0
    step: float = 1.0
    file: str | None = None
    layout: str | None = None
    dtype: str | None = None
    first: int = 1
    stride: int | None = None
    novalue: float | None = None


@dataclass(frozen=True)
class DiademHeader:
    """A parsed DIAdem header.

    Attributes
    ----------
    file : pathlib.Path
    global_keys : dict of int to str
        The global block.
    channels : tuple of DiademChannel
    byte_order : str
        ``"little"`` or ``"big"`` (global key 112).
    """

    file: Path
    global_keys: dict[int, str]
    channels: tuple[DiademChannel, ...]
    byte_order: str = "little"

    def channel(self, name: str) -> DiademChannel:
        """The channel of this name (case-insensitive); LogError naming the channels if none."""
        hits = [c for c in self.channels if c.name.strip().lower() == name.strip().lower()]
        if not hits:
            raise LogError(f"{self.file}: no channel {name!r} (key 200); the header has "
                           f"{', '.join(repr(c.name) for c in self.channels)}")
        if len(hits) > 1:
            raise LogError(f"{self.file}: {len(hits)} channels are named {name!r} (lines "
                           f"{', '.join(str(c.line) for c in hits)}); rename them in the header")
        return hits[0]


def is_diadem_header(file: str | os.PathLike[str]) -> bool:
    """True if the file starts like a DIAdem header (``DIAEXTENDED`` or ``#BEGINGLOBALHEADER``/``#BEGINCHANNELHEADER``)."""
    path = Path(file)
    if not path.is_file():
        return path.suffix.lower() == ".dat"
    with path.open("rb") as f:
        head = f.read(4096).decode("latin-1").upper()
    return "#BEGINCHANNELHEADER" in head or "#BEGINGLOBALHEADER" in head or head.lstrip().startswith("DIAEXTENDED")


def _byte_order(value: str | None) -> str:
    text = (value or "").strip().upper().replace(" ", "")
    if text.startswith("LOW->HIGH") or text in ("BIG", "MOTOROLA", "BIG-ENDIAN"):
        return "big"
    return "little"


def read_diadem_header(file: str | os.PathLike[str]) -> DiademHeader:
    """Parse a DIAdem header (``.dat``).

    Raises
    ------
    FileNotFoundError
        No such file.
    LogError
        Not a DIAdem header, a line that is not ``key,value``, a channel
        block that is not closed, or a channel without the keys it needs
        (the message names the line and the key).
    """
    path = Path(file)
    text = read_log_text(path)
    glob: dict[int, str] = {}
    blocks: list[tuple[int, dict[int, str]]] = []
    section: str | None = None
    current: dict[int, str] = {}
    opened = 0
    for lineno, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped:
            continue
        up = stripped.upper()
        if up.startswith("#BEGINGLOBALHEADER"):
            section = "global"
            continue
        if up.startswith("#ENDGLOBALHEADER"):
            section = None
            continue
        if up.startswith("#BEGINCHANNELHEADER"):
            if section == "channel":
                raise LogError(f"{path}: line {lineno}: a new #BEGINCHANNELHEADER before the #ENDCHANNELHEADER of the "
                               f"channel opened at line {opened}; repair the header")
            section, current, opened = "channel", {}, lineno
            continue
        if up.startswith("#ENDCHANNELHEADER"):
            if section != "channel":
                raise LogError(f"{path}: line {lineno}: #ENDCHANNELHEADER without #BEGINCHANNELHEADER")
            blocks.append((opened, current))
            section = None
            continue
        if section is None or stripped.startswith("#"):
            continue  # the DIAEXTENDED line, comments, unknown sections
        key, sep, value = line.partition(",")
        try:
            number = int(key.strip())
        except ValueError:
            raise LogError(f"{path}: line {lineno}: {stripped[:40]!r} is not 'key,value' (a DIAdem key number, a "
                           "comma, the value)") from None
        target = glob if section == "global" else current
        target[number] = value.strip() if number not in (230,) else value
    if section == "channel":
        raise LogError(f"{path}: the channel header opened at line {opened} has no #ENDCHANNELHEADER (file cut off?)")
    if not blocks:
        raise LogError(f"{path}: no #BEGINCHANNELHEADER block: not a DIAdem (KUKA.Trace) header")
    channels = tuple(_channel(path, i + 1, line, keys, glob) for i, (line, keys) in enumerate(blocks))
    names = [c.name.lower() for c in channels]
    for c in channels:
        if names.count(c.name.lower()) > 1:
            logger.info("%s: channel name %r appears %d times", path.name, c.name, names.count(c.name.lower()))
    return DiademHeader(file=path, global_keys=glob, channels=channels, byte_order=_byte_order(glob.get(112)))


def _channel(path: Path, number: int, line: int, keys: dict[int, str], glob: dict[int, str]) -> DiademChannel:
    where = f"{path}: channel {number} (line {line})"
    name = keys.get(200, "").strip()
    if not name:
        raise LogError(f"{where}: no name (key 200)")
    where = f"{path}: channel {name!r} (line {line})"
    kind_text = keys.get(210, "EXPLICIT").strip().upper()
    kind = _KINDS.get(kind_text)
    if kind is None:
        raise LogError(f"{where}: key 210 = {kind_text!r}; expected IMPLICIT or EXPLICIT")

    def number_of(key: int, conv, default=None, required: bool = False):
        if key not in keys or keys[key].strip() == "":
            if required:
                raise LogError(f"{where}: key {key} is missing")
            return default
        try:
            return conv(keys[key].strip().replace(",", ".") if conv is float else keys[key].strip())
        except ValueError:
            raise LogError(f"{where}: key {key} = {keys[key]!r} is not a number") from None

    count = number_of(220, int, required=True)
    if count < 1:
        raise LogError(f"{where}: key 220 (number of values) = {count}; the channel is empty")
    start = number_of(240, float, 0.0)
    step = number_of(241, float, None, required=(kind == "IMPLICIT"))
    novalue = None
    if keys.get(252, "NO").strip().upper() in ("YES", "JA"):
        novalue = number_of(254, float, None)
        if novalue is None and 111 in glob:
            try:
                novalue = float(glob[111].replace(",", "."))
            except ValueError:
                novalue = None
    if kind == "IMPLICIT":
        return DiademChannel(number=number, line=line, name=name, comment=keys.get(201, ""), unit=keys.get(202, ""),
                             implicit=True, count=count, start=start, step=step)
    file = keys.get(211, "").strip()
    if not file:
        raise LogError(f"{where}: an explicit channel without a data file (key 211)")
    layout = keys.get(213, "").strip().upper()
    if layout not in ("BLOCK", "CHANNEL"):
        raise LogError(f"{where}: key 213 = {layout!r}; expected BLOCK or CHANNEL")
    dtype = keys.get(214, "").strip().upper()
    if dtype not in DIADEM_TYPES:
        raise LogError(f"{where}: data type (key 214) {dtype or 'missing'!r} is not supported; use one of "
                       f"{', '.join(DIADEM_TYPES)} (export the trace as binary, not ASCII)")
    first = number_of(221, int, 1)
    stride = number_of(222, int, None)
    if first < 1 or (stride is not None and stride < 1):
        raise LogError(f"{where}: keys 221/222 = {first}/{stride}; both count values from 1")
    return DiademChannel(number=number, line=line, name=name, comment=keys.get(201, ""), unit=keys.get(202, ""),
                         implicit=False, count=count, start=start, step=1.0 if step is None else step, file=file,
                         layout=layout, dtype=dtype, first=first, stride=stride, novalue=novalue)


def _data_file(header: DiademHeader, ch: DiademChannel) -> Path:
    target = header.file.parent / ch.file
    if target.is_file():
        return target
    # Windows exports name files case-insensitively (TRACE.R64 for trace.r64)
    low = Path(ch.file).name.lower()
    for cand in header.file.parent.iterdir():
        if cand.name.lower() == low and cand.is_file():
            return cand
    raise LogError(f"{header.file}: channel {ch.name!r} (line {ch.line}) names the data file {ch.file!r} (key 211), "
                   f"which is not next to the header ({target} is missing); copy the trace's data files along "
                   "with the .dat file")


def _stride(header: DiademHeader, ch: DiademChannel) -> int:
    if ch.layout == "CHANNEL":
        return 1
    if ch.stride is not None:
        return ch.stride
    # BLOCK without 222: the explicit channels of this file are interleaved
    same = [c for c in header.channels if not c.implicit and c.file and c.file.lower() == ch.file.lower()]
    return len(same)


def _positions(header: DiademHeader, ch: DiademChannel) -> np.ndarray:
    """0-based positions (in values) of the channel's values in its data file."""
    return (ch.first - 1) + _stride(header, ch) * np.arange(ch.count)


def read_channel(header: DiademHeader, ch: DiademChannel | str, *, byte_order: str | None = None,
                 _cache: dict | None = None) -> np.ndarray:
    """The physical values of one channel, float64 (NaN for "no value").

    Explicit channels: ``240 + 241 · stored``; implicit: ``240 + k · 241``.

    Parameters
    ----------
    header : DiademHeader
        From :func:`read_diadem_header`.
    ch : DiademChannel or str
        The channel, or its name (key 200).
    byte_order : {"little", "big"}, optional
        Override the header's (key 112).

    Returns
    -------
    (count,) ndarray

    Raises
    ------
    LogError
        The data file is missing, shorter than the header says, holds more
        samples than the header says, or its values are implausible in the
        header's byte order.
    """
    if isinstance(ch, str):
        ch = header.channel(ch)
    if ch.implicit:
        return ch.start + ch.step * np.arange(ch.count, dtype=float)
    order = byte_order or header.byte_order
    data = _data_file(header, ch)
    code = DIADEM_TYPES[ch.dtype]
    item = np.dtype(code).itemsize
    size = data.stat().st_size
    pos = _positions(header, ch)
    need = int(pos[-1] + 1) * item
    if need > size:
        raise LogError(
            f"{header.file}: channel {ch.name!r} (line {ch.line}) needs {ch.count} values, up to byte {need} of "
            f"{data.name}, but {data.name} holds {size} bytes ({size // item} {ch.dtype} values): the data file is "
            "short (cut off while copying?) or the header's count (key 220) is wrong")
    _check_file_length(header, data, size)
    key = (str(data), code, order)
    cache = {} if _cache is None else _cache
    if key not in cache:
        cache[key] = np.fromfile(data, dtype=np.dtype(("<" if order == "little" else ">") + code),
                                 count=size // item)
    raw = cache[key][pos]
    values = raw.astype(float)
    if ch.novalue is not None:
        values[values == ch.novalue] = np.nan
    if code.startswith("f"):
        finite = values[np.isfinite(values)]
        if finite.size and np.max(np.abs(finite)) > _IMPLAUSIBLE:
            swapped = raw.byteswap().astype(float)
            ok = swapped[np.isfinite(swapped)]
            other = "big" if order == "little" else "little"
            if ok.size and np.max(np.abs(ok)) < _IMPLAUSIBLE:
                raise LogError(
                    f"{header.file}: channel {ch.name!r}: the values of {data.name} read as {order}-endian (key 112 "
                    f"= {header.global_keys.get(112, 'not given')!r}) reach {np.max(np.abs(finite)):.3g} but are "
                    f"plausible {other}-endian; set byte_order = \"{other}\" in the [joints] table of the mapping "
                    "(--map)")
    return ch.start + ch.step * values


def _check_file_length(header: DiademHeader, data: Path, size: int) -> None:
    """Refuse a data file holding whole samples more than its channels' counts (key 220 too small)."""
    users = [c for c in header.channels if not c.implicit and c.file and _same_file(header, c, data)]
    if not users or len({c.dtype for c in users}) != 1:
        return
    item = np.dtype(DIADEM_TYPES[users[0].dtype]).itemsize
    used = max(int(_positions(header, c)[-1] + 1) for c in users) * item
    per_sample = len(users) * item  # one more value of every channel in the file
    if size - used >= per_sample:
        counts = sorted({c.count for c in users})
        raise LogError(
            f"{header.file}: {data.name} holds {size} bytes but the header's {len(users)} channel(s) in it use only "
            f"{used} (key 220 = {', '.join(map(str, counts))} values): the count in the header is smaller than the "
            f"data — the header belongs to another recording, or was edited; export the trace again")


def _same_file(header: DiademHeader, ch: DiademChannel, data: Path) -> bool:
    return (header.file.parent / ch.file).name.lower() == data.name.lower()


# --- which channel is what -----------------------------------------------------------------------

_TOKEN_RE = re.compile(r"[A-Z]?[a-z]+|[A-Z]+(?![a-z])|\d+|[°]")
_CMD = ("cmd", "command", "commanded", "set", "setpoint", "target", "desired", "demand", "ref", "reference",
        "kommandiert", "vorgabe")
_ACT = ("act", "actual", "meas", "measured", "feedback", "fbk", "is", "real")
_POS = ("pos", "position", "angle", "winkel", "lage", "posi")
_SKIP = ("vel", "velocity", "speed", "geschw", "acc", "torque", "moment", "current", "strom", "temp", "error",
         "fehler", "schlepp", "diff", "dev", "deviation", "drehzahl", "force", "kraft", "lag", "jerk", "power",
         "voltage", "spannung")
_AXIS_WORDS = ("a", "ax", "axis", "achse", "joint", "gelenk", "j", "q")
_TIME_WORDS = ("t", "time", "zeit", "timestamp", "stamp", "samplingtime")


def _tokens(text: str) -> list[str]:
    return [t.lower() for t in _TOKEN_RE.findall(text)]


@dataclass(frozen=True)
class _Role:
    axis: int            # 1..6
    kind: str | None     # "cmd", "act" or None (not said)
    motor: bool


def _role(ch: DiademChannel) -> _Role | None:
    """Axis, commanded/actual and side of an axis-position channel; None for any other channel."""
    toks = _tokens(ch.name)
    if not toks:
        return None
    words = [t for t in toks if not t.isdigit()]
    if any(w.startswith(s) for w in words for s in _SKIP if len(s) > 3) or any(w in _SKIP for w in words):
        return None
    is_pos = any(w in _POS or "position" in w or w.endswith("pos") or w.startswith("pos") or "winkel" in w
                 for w in words)
    if not is_pos:
        return None
    axis = None
    for i, t in enumerate(toks):
        m = re.fullmatch(r"(?:a|ax|axis|achse|joint|j|q)([1-6])", t)
        if m:
            axis = int(m.group(1))
            break
        if t.isdigit() and i > 0 and toks[i - 1] in _AXIS_WORDS and 1 <= int(t) <= 6:
            axis = int(t)
            break
    if axis is None and toks[-1].isdigit() and len(toks[-1]) == 1 and 1 <= int(toks[-1]) <= 6:
        axis = int(toks[-1])
    if axis is None or any(w in ("e", "ext", "external") for w in words):
        return None
    kind = None
    if any(w in _CMD or w.startswith("soll") for w in words):
        kind = "cmd"
    elif any(w in _ACT or w.startswith("ist") for w in words):
        kind = "act"
    motor = any(w in ("motor", "mot") or w.startswith("motor") for w in words)
    return _Role(axis=axis, kind=kind, motor=motor)


def _unit(text: str) -> str | None:
    u = text.strip().strip("[]()").strip().lower()
    if u in ("°", "deg", "degree", "degrees", "grad", "grd", "°(deg)"):
        return "deg"
    if u in ("rad", "radian", "radians"):
        return "rad"
    if u in ("inc", "incr", "increments", "increment", "inkr", "inkremente", "ink", "counts", "cnt"):
        return "inc"
    if u in ("s", "sec", "second", "seconds"):
        return "s"
    if u in ("ms", "msec", "millisecond", "milliseconds"):
        return "ms"
    if u == "":
        return None
    return "other:" + text.strip()


def _select(header: DiademHeader, kind: str) -> tuple[list[DiademChannel] | None, str]:
    """The six channels of ``kind`` ("act" or "cmd"), axis side preferred; (None, why) if not all found."""
    roles = [(c, _role(c)) for c in header.channels if not c.implicit]
    out: list[DiademChannel] = []
    for j in range(1, N_JOINTS + 1):
        cands = [(c, r) for c, r in roles if r is not None and r.axis == j]
        tiers = ([x for x in cands if x[1].kind == kind and not x[1].motor],
                 [x for x in cands if x[1].kind == kind and x[1].motor])
        if kind == "act":  # a position channel that says neither: taken as actual
            tiers += ([x for x in cands if x[1].kind is None and not x[1].motor],
                      [x for x in cands if x[1].kind is None and x[1].motor])
        tier = next((t for t in tiers if t), [])
        if not tier:
            return None, f"A{j}"
        if len(tier) > 1:
            raise LogError(f"{header.file}: axis A{j}: several {'actual' if kind == 'act' else 'commanded'}-position "
                           f"channels ({', '.join(repr(c.name) for c, _ in tier)}); name the six in the mapping: "
                           f"[joints] {'columns' if kind == 'act' else 'commands'} = [\"…\", …] (--map)")
        out.append(tier[0][0])
    return out, ""


def _time_channel(header: DiademHeader, fmt: LogFormat, count: int) -> DiademChannel:
    if isinstance(fmt.time, str):
        return header.channel(fmt.time)
    if isinstance(fmt.time, int):
        if not 1 <= fmt.time <= len(header.channels):
            raise LogError(f"{header.file}: time channel number {fmt.time} is out of range (1…{len(header.channels)})")
        return header.channels[fmt.time - 1]
    explicit = [c for c in header.channels if not c.implicit and any(t in _TIME_WORDS for t in _tokens(c.name))
                and _unit(c.unit) in ("s", "ms", None)]
    if len(explicit) == 1:
        return explicit[0]
    implicit = [c for c in header.channels if c.implicit and c.count == count]
    if implicit:
        timeish = [c for c in implicit if any(t in _TIME_WORDS for t in _tokens(c.name))]
        return (timeish or implicit)[0]
    raise LogError(f"{header.file}: no time base found: no implicit channel with {count} values and "
                   f"{'several' if explicit else 'no'} explicit time channels "
                   f"({', '.join(repr(c.name) for c in explicit) or 'time, zeit, t in s or ms'}); name it in the "
                   "mapping: [joints] time = \"…\" (--map)")


def _joint_values(header: DiademHeader, chans: Sequence[DiademChannel], fmt: LogFormat, order: str | None,
                  cache: dict) -> tuple[np.ndarray, str | None, tuple[float, ...] | None]:
    """(M, 6) values, the unit to hand to the checks, and the increment resolution."""
    units = {_unit(fmt.unit) if fmt.unit else _unit(c.unit) for c in chans}
    if len(units) > 1:
        raise LogError(f"{header.file}: the axis channels {', '.join(repr(c.name) for c in chans)} have different "
                       f"units ({', '.join(repr(c.unit) for c in chans)}); use one unit or set unit in the mapping")
    unit = units.pop()
    if unit is not None and unit not in ("deg", "rad", "inc"):
        raise LogError(f"{header.file}: the axis channels {', '.join(repr(c.name) for c in chans)} are in "
                       f"{unit.split(':', 1)[-1]!r} (key 202); an axis position is in °, rad or increments — a linear "
                       "axis or another quantity? Name the right channels in the mapping (--map)")
    q = np.column_stack([read_channel(header, c, byte_order=order, _cache=cache) for c in chans])
    motor = [c.name for c in chans if (r := _role(c)) is not None and r.motor]
    if motor and unit in ("deg", "rad"):
        if fmt.resolution is None:
            raise LogError(f"{header.file}: only motor-side positions found for {', '.join(motor)} (motor "
                           f"{unit}); give the joint degrees per motor degree (1 / gear ratio) as resolution = […] in "
                           "the [joints] table of the mapping, or name axis-side channels (--map)")
        q = q * (RAD_TO_DEG if unit == "rad" else 1.0) * np.asarray(fmt.resolution, float)
        return q, "deg", None
    return q, unit, fmt.resolution


@dataclass(frozen=True)
class TraceLog:
    """The joints of a KUKA.Trace export.

    Attributes
    ----------
    joints : JointLog
        The actual axis positions, checked like a CSV joint log.
    commanded : JointLog or None
        The commanded axis positions, if the trace holds them.
    header : DiademHeader
    """

    joints: JointLog
    commanded: JointLog | None
    header: DiademHeader
    info: dict[str, Any] = field(default_factory=dict)


def read_trace_joints(
    file: str | os.PathLike[str],
    *,
    fmt: LogFormat | None = None,
    q_reference: np.ndarray | None = None,
    duration_s: float | None = None,
) -> TraceLog:
    """Read the axis positions of a KUKA.Trace (DIAdem) export.

    Parameters
    ----------
    file : str or PathLike
        The header ``trace.dat``; its data files next to it.
    fmt : LogFormat, optional
        The ``[joints]`` table of the mapping (channel names, unit,
        resolution, byte order, t0, resample).
    q_reference, duration_s :
        As in :func:`flexpath.cell.logs.read_joint_log` (units not in the header).

    Returns
    -------
    TraceLog
        ``commanded`` is None when the trace has no commanded positions, or
        when they are ambiguous or sampled differently (``info`` says why).

    Raises
    ------
    LogError
        An unusable header or data file (naming both), channels not found or
        ambiguous, counts that differ between the channels, or any refusal of
        the joint-log checks.
    """
    fmt = fmt or LogFormat()
    header = read_diadem_header(file)
    order = fmt.byte_order
    cache: dict = {}
    if fmt.columns is not None:
        act = [header.channels[c - 1] if isinstance(c, int) else header.channel(c) for c in fmt.columns]
    else:
        act, missing = _select(header, "act")
        if act is None:
            names = ", ".join(f"{c.name!r} [{c.unit}]" for c in header.channels)
            raise LogError(f"{header.file}: no actual axis-position channel for {missing} among the channels "
                           f"({names}); name the six in the mapping: [joints] columns = [\"…\", …] (--map)")
    skipped = None
    if fmt.commands is not None:
        cmd = [header.channel(c) for c in fmt.commands]
    else:
        try:
            cmd, _ = _select(header, "cmd")
        except LogError as exc:  # ambiguous commanded channels: the joint log does not need them
            cmd, skipped = None, str(exc)
        if cmd is not None and any(c.count != act[0].count for c in cmd):
            cmd, skipped = None, "the commanded channels have another number of values than the actual ones"
    tch = _time_channel(header, fmt, act[0].count)
    used = [tch, *act, *(cmd or [])]
    counts = {c.count for c in used}
    if len(counts) > 1:
        detail = ", ".join(f"{c.name!r}: {c.count}" for c in used)
        raise LogError(f"{header.file}: the channels have different numbers of values (key 220: {detail}); a "
                       "joint log needs one time base for all axes — export them in one trace")
    t = read_channel(header, tch, byte_order=order, _cache=cache)
    time_unit = fmt.time_unit or _unit(tch.unit)
    if time_unit not in (None, "s", "ms"):
        raise LogError(f"{header.file}: the time base {tch.name!r} is in {tch.unit!r} (key 202); expected s or ms "
                       "(or set time_unit in the mapping)")
    q, unit, res = _joint_values(header, act, fmt, order, cache)
    files = sorted({c.file for c in used if c.file})
    info: dict[str, Any] = {
        "format": "DIAdem (KUKA.Trace)", "channels": [c.name for c in act], "time_channel": tch.name,
        "time_implicit": tch.implicit, "layout": sorted({c.layout for c in act if c.layout}),
        "data_types": sorted({c.dtype for c in act if c.dtype}), "byte_order": order or header.byte_order,
        "data_files": files, "motor_side": any((r := _role(c)) is not None and r.motor for c in act),
    }
    if skipped:
        info["command_channels_skipped"] = skipped
        logger.info("%s: commanded channels not used: %s", header.file.name, skipped)
    rows = np.arange(1, t.size + 1)
    names = [c.name for c in act]
    joints = check_joint_samples(t, q, rows, issues=_Issues(header.file), n_rows=t.size, names=names,
                                 time_name=tch.name, time_unit=time_unit, unit=unit, q_reference=q_reference,
                                 duration_s=duration_s, info=info, noun="sample", resolution_deg=res)
    commanded = None
    if cmd is not None:
        qc, cunit, cres = _joint_values(header, cmd, fmt, order, cache)
        commanded = check_joint_samples(t, qc, rows, issues=_Issues(header.file), n_rows=t.size,
                                        names=[c.name for c in cmd], time_name=tch.name, time_unit=time_unit,
                                        unit=cunit, q_reference=q_reference, duration_s=duration_s,
                                        info={"channels": [c.name for c in cmd]}, noun="sample", resolution_deg=cres)
        info["command_channels"] = [c.name for c in cmd]
    return TraceLog(joints=joints, commanded=commanded, header=header, info=info)


# --- writing ---------------------------------------------------------------------------------------


def write_diadem(
    file: str | os.PathLike[str],
    channels: Sequence[tuple[str, str, np.ndarray]],
    *,
    time_step: float,
    time_name: str = "Time",
    time_unit: str = "s",
    time_start: float = 0.0,
    layout: str = "BLOCK",
    dtype: str = "REAL64",
    byte_order: str = "little",
    comment: str = "",
    overwrite: bool = False,
) -> tuple[Path, Path]:
    """Write a DIAdem header and one binary data file: an implicit time base and explicit channels.

    Parameters
    ----------
    file : str or PathLike
        The header (``….dat``); the data file gets the same stem and the
        type's extension (``.r64`` for REAL64).  Both are written
        atomically; existing files only with ``overwrite``.
    channels : sequence of (name, unit, (M,) array)
        The explicit channels, in the units given.
    time_step, time_start : float
        The implicit time base ``time_start + k·time_step`` (``time_unit``).
    layout : {"BLOCK", "CHANNEL"}
        Samples interleaved (BLOCK, key 222 = number of channels) or one
        channel after the other (CHANNEL, key 221 = its first value).
    dtype : str
        A key of :data:`DIADEM_TYPES`.
    byte_order : {"little", "big"}
        Key 112 ``High -> Low`` (little) or ``Low -> High`` (big).

    Returns
    -------
    (header path, data path)
    """
    layout, dtype = layout.upper(), dtype.upper()
    if layout not in ("BLOCK", "CHANNEL") or dtype not in DIADEM_TYPES or byte_order not in ("little", "big"):
        raise ValueError("layout must be BLOCK or CHANNEL, dtype one of DIADEM_TYPES, byte_order little or big")
    head_path = Path(file)
    data_path = head_path.with_suffix(_EXTENSIONS[dtype])
    refuse_existing(head_path, overwrite=overwrite)
    refuse_existing(data_path, overwrite=overwrite)
    values = np.column_stack([np.asarray(v, float) for _, _, v in channels])
    n, m = values.shape
    code = ("<" if byte_order == "little" else ">") + DIADEM_TYPES[dtype]
    stored = values if layout == "BLOCK" else values.T
    lines = ["DIAEXTENDED  {@:ENGLISH", "", "#BEGINGLOBALHEADER", "  1,WINDOWS 32Bit", "  2,flexpath",
             f"101,{comment}", "111,9.900000e+034", f"112,{'High -> Low' if byte_order == 'little' else 'Low -> High'}",
             "#ENDGLOBALHEADER", "", "#BEGINCHANNELHEADER", f"200,{time_name}", "201,time base", f"202,{time_unit}",
             "210,IMPLICIT", "213,BLOCK", f"214,{dtype}", f"220,{n}", f"240,{time_start!r}", f"241,{time_step!r}",
             "252,NO", "253,increasing", "260,Time", "#ENDCHANNELHEADER", ""]
    for i, (name, unit, _) in enumerate(channels):
        first, stride = (i + 1, m) if layout == "BLOCK" else (i * n + 1, 1)
        lines += ["#BEGINCHANNELHEADER", f"200,{name}", "201,", f"202,{unit}", "210,EXPLICIT",
                  f"211,{data_path.name}", f"213,{layout}", f"214,{dtype}", f"220,{n}", f"221,{first}",
                  f"222,{stride}", "240,0", "241,1", "252,NO", "260,Numeric", "#ENDCHANNELHEADER", ""]
    raw = np.ascontiguousarray(stored, dtype=code).tobytes()
    dp = atomic_write_bytes(data_path, raw, overwrite=overwrite)
    hp = atomic_write_text(head_path, "\r\n".join(lines) + "\r\n", overwrite=overwrite)
    return hp, dp


def write_twin_trace(
    directory: str | os.PathLike[str],
    t_s: np.ndarray,
    q_motor: np.ndarray,
    q_command: np.ndarray | None = None,
    *,
    name: str = "trace",
    layout: str = "BLOCK",
    byte_order: str = "little",
    overwrite: bool = False,
) -> tuple[Path, Path]:
    """The twin's joint log as a KUKA.Trace export ``DIR/trace.dat`` + ``DIR/trace.r64``.

    An implicit time base in ms at the command cycle, the actual axis
    positions ``Axis position actual A1…A6`` (°, encoder angles in joint
    units) and, if given, the commanded ones ``Axis position command A1…A6``.

    Returns
    -------
    (header path, data path)
    """
    d = Path(directory)
    if d.exists() and not d.is_dir():
        raise FileExistsError(f"{d}: exists and is not a directory; a trace export is a directory "
                              f"({name}.dat + {name}.r64): choose another name")
    d.mkdir(parents=True, exist_ok=True)
    t_s = np.asarray(t_s, float)
    step = float(np.median(np.diff(t_s)))
    chans = [(f"Axis position actual A{j + 1}", "°", np.asarray(q_motor)[:, j] * RAD_TO_DEG) for j in range(N_JOINTS)]
    if q_command is not None:
        chans += [(f"Axis position command A{j + 1}", "°", np.asarray(q_command)[:, j] * RAD_TO_DEG)
                  for j in range(N_JOINTS)]
    return write_diadem(d / f"{name}.dat", chans, time_step=round(step * 1e3, 9), time_unit="ms",
                        time_start=round(float(t_s[0]) * 1e3, 9), layout=layout, byte_order=byte_order,
                        comment="flexpath twin", overwrite=overwrite)
