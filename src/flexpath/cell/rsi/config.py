"""The controller's RSI files: the Ethernet config XML and (optionally) the RSI context.

flexpath never hard-codes telegram tags: it reads the same files the KUKA
controller reads.

Ethernet config (``RSI_EthernetConfig.xml``, the ``ConfigFile`` of the
context's ETHERNET object)::

    <ROOT>
      <CONFIG>
        <IP_NUMBER>192.168.1.2</IP_NUMBER>   address of *this* PC (the robot sends here)
        <PORT>59152</PORT>
        <PROTOCOL>UDP</PROTOCOL>             optional; only UDP is supported
        <SENTYPE>ImFree</SENTYPE>            our reply is <Sen Type="ImFree">
        <ONLYSEND>FALSE</ONLYSEND>           TRUE: the robot ignores replies (refused)
        <TIMEOUT>100</TIMEOUT>               optional flexpath extension, see below
      </CONFIG>
      <SEND>     what the robot sends:   <ELEMENT TAG="DEF_AIPos" TYPE="DOUBLE" INDX="INTERNAL"/>
                                         <ELEMENT TAG="Digin" TYPE="LONG" INDX="1"/>
      <RECEIVE>  what the robot reads:   <ELEMENT TAG="AKorr.A1" TYPE="DOUBLE" INDX="1" HOLDON="1"/>
    </ROOT>

Tag names map to telegram elements as RSI does it:

* ``DEF_<Name>`` (``INDX="INTERNAL"``) are the robot's internal signals,
  see :data:`INTERNAL_SEND`: ``DEF_AIPos`` → ``<AIPos A1=".." … A6=".."/>``;
* ``Name.Attr`` → attribute ``Attr`` of element ``<Name …/>`` (all tags with
  the same ``Name`` share one element, in the order of the file), e.g.
  ``AKorr.A1`` … ``AKorr.A6`` → ``<AKorr A1=".." … A6=".."/>``;
* ``Name`` → a text element ``<Name>value</Name>`` (``Digin``).

The axis corrections are the RECEIVE element whose attributes are exactly
``A1`` … ``A6`` (``AK`` in the example config, ``AKorr`` in KUKA's own).

RSI context (``*.rsi.xml`` of RSI 3, ``*.rsix`` of RSI 4+), optional
-------------------------------------------------------------------
From the context flexpath reads what bounds the robot side enforces:

* ETHERNET object ``Timeout`` — the number of late or missing replies RSI
  tolerates before it breaks off and stops the robot (in cycles);
* AXISCORR ``LowerLimA1..6`` / ``UpperLimA1..6`` and AXISCORRMON
  ``MaxA1..6`` — the robot's correction limits, degrees.  flexpath's own
  safety limits are clamped to them (:meth:`flexpath.cell.rsi.safety.SafetyLimits.within`).

Timeout budget: where it comes from
-----------------------------------
KUKA keeps ``Timeout`` in the context, not in the Ethernet config, so the
example config has none.  The budget is taken from, in this order:

1. the context's ETHERNET object parameter ``Timeout`` (``--context``);
2. a ``<TIMEOUT>n</TIMEOUT>`` or ``<TIMEOUTS>n</TIMEOUTS>`` element (any
   letter case) in ``<CONFIG>`` or ``<ROOT>`` of the Ethernet config — a
   flexpath extension for cells that keep everything in one file;
3. :data:`DEFAULT_TIMEOUT_CYCLES` = 100 (KUKA's usual template value).

The config records which one was used (:attr:`RsiConfig.timeout_source`).

Safety of the parser
--------------------
Files are read with ``xml.etree`` after a pre-check that refuses any
``<!DOCTYPE`` or ``<!ENTITY`` (no DTD, so no entity expansion) and files
over :data:`MAX_FILE_BYTES`.
"""

from __future__ import annotations

import logging
import os
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path as FsPath

import numpy as np

from flexpath.conventions import N_JOINTS

logger = logging.getLogger(__name__)

__all__ = [
    "RsiConfigError",
    "RsiElement",
    "RsiConfig",
    "RsiContext",
    "load_config",
    "parse_config",
    "load_context",
    "parse_context",
    "INTERNAL_SEND",
    "INTERNAL_RECEIVE",
    "DEFAULT_TIMEOUT_CYCLES",
    "MAX_FILE_BYTES",
    "AXES",
]

#: Timeout budget (late or missing replies) when no file names one, cycles.
DEFAULT_TIMEOUT_CYCLES: int = 100

#: Largest config or context file read, bytes (a generated ``.rsix`` is ~120 kB).
MAX_FILE_BYTES: int = 4 * 1024 * 1024

#: Axis attribute names of the six robot axes.
AXES: tuple[str, ...] = tuple(f"A{j + 1}" for j in range(N_JOINTS))

_CART = ("X", "Y", "Z", "A", "B", "C")
_EXT = tuple(f"E{j + 1}" for j in range(6))

#: Internal SEND signals (robot → sensor): ``DEF_<key>`` → element and attributes.
#: Positions in mm, angles in degrees; ``Delay`` counts late packets.
INTERNAL_SEND: dict[str, tuple[str, tuple[str, ...]]] = {
    "RIst": ("RIst", _CART),    # actual TCP (with corrections)
    "RSol": ("RSol", _CART),    # programmed TCP setpoint
    "AIPos": ("AIPos", AXES),   # actual axis positions (with corrections)
    "ASPos": ("ASPos", AXES),   # programmed axis setpoint
    "EIPos": ("EIPos", _EXT),   # external axes, actual
    "ESPos": ("ESPos", _EXT),   # external axes, setpoint
    "MACur": ("MACur", AXES),   # motor currents of the axes
    "MECur": ("MECur", _EXT),   # motor currents of the external axes
    "Delay": ("Delay", ("D",)),  # late packets counted by the robot
}

#: Internal RECEIVE signals (sensor → robot) flexpath knows; it never sends them.
INTERNAL_RECEIVE: dict[str, tuple[str, tuple[str, ...]]] = {
    "EStr": ("EStr", ()),  # message text shown on the teach pendant
}

_TYPES = ("DOUBLE", "LONG", "BOOL", "STRING")
_NAME = r"[A-Za-z_][A-Za-z0-9_]*"
_TAG_RE = re.compile(rf"^(DEF_)?({_NAME})(?:\.({_NAME}))?$")
_TIMEOUT_NAMES = ("TIMEOUT", "TIMEOUTS")


class RsiConfigError(ValueError):
    """An RSI config or context file is unreadable or inconsistent.

    The message names the file, the element and what to change.
    """


@dataclass(frozen=True)
class RsiElement:
    """One ``<ELEMENT>`` of the SEND or RECEIVE list.

    Attributes
    ----------
    tag : str
        As written in the file: ``"DEF_AIPos"``, ``"AKorr.A1"``, ``"Digin"``.
    type : str
        ``"DOUBLE"``, ``"LONG"``, ``"BOOL"`` or ``"STRING"``.
    index : int or None
        ``INDX`` (the RSI object's channel), None for ``INTERNAL``.
    holdon : bool or None
        ``HOLDON`` of a RECEIVE element: True keeps the last value when a
        reply is late, False resets it to 0; None if not given.
    """

    tag: str
    type: str
    index: int | None
    holdon: bool | None = None

    @property
    def internal(self) -> bool:
        """True for ``DEF_`` tags (``INDX="INTERNAL"``)."""
        return self.index is None

    @property
    def name(self) -> str:
        """Element name in the telegram: ``AIPos``, ``AKorr``, ``Digin``."""
        m = _TAG_RE.match(self.tag)
        assert m is not None  # checked on construction by the parser
        return m.group(2)

    @property
    def attr(self) -> str | None:
        """Attribute in the telegram (``A1`` of ``AKorr.A1``), None for a text element."""
        m = _TAG_RE.match(self.tag)
        assert m is not None
        return m.group(3)

    @property
    def numeric(self) -> bool:
        """True unless ``STRING``."""
        return self.type != "STRING"


@dataclass(frozen=True)
class RsiContext:
    """What the RSI context (``.rsi.xml`` / ``.rsix``) says about the robot's bounds.

    Attributes
    ----------
    timeout_cycles : int or None
        ETHERNET object ``Timeout``: late or missing replies tolerated, cycles.
    config_file : str or None
        ETHERNET object ``ConfigFile``.
    lower_deg, upper_deg : (6,) ndarray or None
        AXISCORR ``LowerLimA1..6`` / ``UpperLimA1..6``, degrees.
    max_deg : (6,) ndarray or None
        AXISCORRMON ``MaxA1..6``: beyond it the robot stops, degrees.
    source : str
        File name.
    """

    timeout_cycles: int | None = None
    config_file: str | None = None
    lower_deg: np.ndarray | None = None
    upper_deg: np.ndarray | None = None
    max_deg: np.ndarray | None = None
    source: str = ""

    def correction_bound_deg(self) -> np.ndarray | None:
        """Largest symmetric total correction the robot accepts per axis, degrees (6,).

        ``min(MaxA_j, |LowerLimA_j|, UpperLimA_j)`` over what the context gives.
        """
        bounds = []
        if self.max_deg is not None:
            bounds.append(np.abs(self.max_deg))
        if self.lower_deg is not None:
            bounds.append(np.abs(np.minimum(self.lower_deg, 0.0)))
        if self.upper_deg is not None:
            bounds.append(np.maximum(self.upper_deg, 0.0))
        if not bounds:
            return None
        return np.min(np.vstack(bounds), axis=0)


@dataclass(frozen=True)
class RsiConfig:
    """A parsed Ethernet config (plus the timeout budget and optional context).

    Attributes
    ----------
    ip : str
        ``IP_NUMBER``: the address of the sensor PC the robot sends to.
    port : int
        ``PORT``.
    sentype : str
        ``SENTYPE``: the ``Type`` attribute of every reply.
    onlysend : bool
        ``ONLYSEND``: True if the robot does not read replies.
    send, receive : tuple of RsiElement
        The SEND (robot → sensor) and RECEIVE (sensor → robot) elements.
    timeout_cycles : int
        Late or missing replies the robot tolerates (see the module docs).
    timeout_source : str
        ``"context"``, ``"config"`` or ``"default"``.
    context : RsiContext or None
        The RSI context, if one was read.
    source : str
        File name.
    """

    ip: str
    port: int
    sentype: str
    onlysend: bool
    send: tuple[RsiElement, ...]
    receive: tuple[RsiElement, ...]
    timeout_cycles: int = DEFAULT_TIMEOUT_CYCLES
    timeout_source: str = "default"
    context: RsiContext | None = None
    source: str = ""
    _layout_cache: dict = field(default_factory=dict, repr=False, compare=False)

    # ------------------------------------------------------------ telegram layouts
    def send_groups(self) -> tuple[tuple[str, tuple[str, ...], str], ...]:
        """Elements of the robot's telegram, in order: ``(name, attributes, type)``.

        A text element has no attributes.  Internal tags expand to their
        attributes (:data:`INTERNAL_SEND`); unknown internal tags are kept
        with no attributes known (``("Tech", (), "?")``) so that a parser
        tolerates them.
        """
        return self._groups("send")

    def receive_groups(self) -> tuple[tuple[str, tuple[str, ...], str], ...]:
        """Elements of our reply (non-internal RECEIVE tags), in order: ``(name, attributes, type)``."""
        return self._groups("receive")

    def _groups(self, which: str) -> tuple[tuple[str, tuple[str, ...], str], ...]:
        if which in self._layout_cache:
            return self._layout_cache[which]
        elements = self.send if which == "send" else self.receive
        order: list[str] = []
        attrs: dict[str, list[str]] = {}
        types: dict[str, str] = {}
        for el in elements:
            if el.internal:
                if which == "receive":
                    continue  # internal RECEIVE signals (EStr) are never sent by flexpath
                name, names = INTERNAL_SEND.get(el.name, (el.name, ()))
                if name not in attrs:
                    order.append(name)
                    attrs[name] = list(names)
                    types[name] = el.type if el.name in INTERNAL_SEND else "?"
                continue
            if el.name not in attrs:
                order.append(el.name)
                attrs[el.name] = []
                types[el.name] = el.type
            if el.attr is not None:
                attrs[el.name].append(el.attr)
        groups = tuple((n, tuple(attrs[n]), types[n]) for n in order)
        self._layout_cache[which] = groups
        return groups

    def send_has(self, name: str) -> bool:
        """True if the robot's telegram holds element ``name`` (``"AIPos"``, ``"Digin"`` …)."""
        return any(g[0] == name for g in self.send_groups())

    @property
    def correction_element(self) -> str:
        """Name of the RECEIVE element carrying the axis corrections (``AK``, ``AKorr`` …).

        Raises
        ------
        RsiConfigError
            If no RECEIVE element has exactly the attributes ``A1`` … ``A6``,
            or more than one has.
        """
        hits = [g[0] for g in self.receive_groups() if set(g[1]) == set(AXES) and len(g[1]) == N_JOINTS]
        if len(hits) == 1:
            return hits[0]
        where = self.source or "RSI config"
        if not hits:
            partial = [g[0] for g in self.receive_groups() if set(g[1]) & set(AXES)]
            extra = (f" ({', '.join(partial)} has only some of them: add the missing axes)"
                     if partial else "")
            raise RsiConfigError(
                f"{where}: no RECEIVE element carries all six axis corrections{extra}; add "
                "<ELEMENT TAG=\"AKorr.A1\" TYPE=\"DOUBLE\" INDX=\"1\" HOLDON=\"1\"/> … AKorr.A6 "
                "(and wire them to an AXISCORR object in the RSI context)")
        raise RsiConfigError(
            f"{where}: RECEIVE elements {', '.join(hits)} all carry A1..A6; flexpath needs exactly "
            "one axis-correction element")


# --------------------------------------------------------------------------
# reading XML safely
# --------------------------------------------------------------------------


def _read_xml(path: str | os.PathLike[str], what: str) -> tuple[ET.Element, str]:
    p = FsPath(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such {what} file")
    size = p.stat().st_size
    if size > MAX_FILE_BYTES:
        raise RsiConfigError(f"{p}: {size} bytes; an RSI {what} file is at most {MAX_FILE_BYTES} bytes")
    return _parse_xml(p.read_bytes(), str(p), what), str(p)


def _parse_xml(data: bytes, where: str, what: str) -> ET.Element:
    upper = data.upper()
    if b"<!DOCTYPE" in upper or b"<!ENTITY" in upper:
        raise RsiConfigError(
            f"{where}: contains <!DOCTYPE or <!ENTITY; RSI {what} files have no DTD and flexpath "
            "refuses them (entity expansion); remove the declaration")
    try:
        return ET.fromstring(data)
    except ET.ParseError as exc:
        raise RsiConfigError(f"{where}: not well-formed XML ({exc}); fix the file") from None


def _local(tag: str) -> str:
    """Element name without namespace: ``{RsiDriver}RsiObject`` → ``RsiObject``."""
    return tag.rsplit("}", 1)[-1]


def _child(el: ET.Element, name: str) -> ET.Element | None:
    for c in el:
        if _local(c.tag).upper() == name.upper():
            return c
    return None


def _text(el: ET.Element | None) -> str | None:
    if el is None or el.text is None:
        return None
    return el.text.strip()


# --------------------------------------------------------------------------
# Ethernet config
# --------------------------------------------------------------------------


def load_config(path: str | os.PathLike[str], *, context: str | os.PathLike[str] | None = None) -> RsiConfig:
    """Read an RSI Ethernet config XML (and optionally the RSI context).

    Parameters
    ----------
    path : str or PathLike
        The Ethernet config, e.g. ``RSI_EthernetConfig.xml``.
    context : str or PathLike, optional
        The RSI context (``.rsi.xml`` or ``.rsix``) for the timeout budget
        and the robot's correction limits.

    Returns
    -------
    RsiConfig

    Raises
    ------
    FileNotFoundError
        A file does not exist.
    RsiConfigError
        Not well-formed, a DTD, a missing or invalid field; the message
        names the file and the element.
    """
    root, where = _read_xml(path, "Ethernet config")
    ctx = load_context(context) if context is not None else None
    cfg = _config_from_root(root, where, ctx)
    if ctx is not None and ctx.config_file and FsPath(ctx.config_file).stem != FsPath(where).stem:
        logger.warning("%s names ConfigFile %r, but the config read is %s", ctx.source,
                       ctx.config_file, where)
    return cfg


def parse_config(text: str | bytes, *, source: str = "RSI config",
                 context: RsiContext | None = None) -> RsiConfig:
    """Parse Ethernet config XML from a string (see :func:`load_config`)."""
    data = text.encode("utf-8") if isinstance(text, str) else text
    return _config_from_root(_parse_xml(data, source, "Ethernet config"), source, context)


def _config_from_root(root: ET.Element, where: str, context: RsiContext | None) -> RsiConfig:
    if _local(root.tag).upper() != "ROOT":
        raise RsiConfigError(f"{where}: top element is <{root.tag}>; expected <ROOT> with <CONFIG>, "
                             "<SEND> and <RECEIVE>")
    conf = _child(root, "CONFIG")
    if conf is None:
        raise RsiConfigError(f"{where}: <CONFIG> missing; expected IP_NUMBER, PORT, SENTYPE, ONLYSEND")

    def need(name: str) -> str:
        value = _text(_child(conf, name))
        if not value:
            raise RsiConfigError(f"{where}: <CONFIG><{name}> missing or empty")
        return value

    ip = need("IP_NUMBER")
    port_text = need("PORT")
    try:
        port = int(port_text)
    except ValueError:
        port = -1
    if not 0 < port < 65536:
        raise RsiConfigError(f"{where}: <PORT> is {port_text!r}; expected a UDP port 1..65535")
    sentype = need("SENTYPE")
    if not re.fullmatch(r"[A-Za-z0-9_.\-]+", sentype):
        raise RsiConfigError(f"{where}: <SENTYPE> {sentype!r} must be letters, digits, '_', '.', '-'")
    only = (_text(_child(conf, "ONLYSEND")) or "FALSE").upper()
    if only not in ("TRUE", "FALSE"):
        raise RsiConfigError(f"{where}: <ONLYSEND> is {only!r}; expected TRUE or FALSE")
    protocol = (_text(_child(conf, "PROTOCOL")) or "UDP").upper()
    if protocol != "UDP":
        raise RsiConfigError(f"{where}: <PROTOCOL> is {protocol}; flexpath speaks RSI over UDP only — "
                             "set <PROTOCOL>UDP</PROTOCOL>")

    send = _elements(root, "SEND", where)
    receive = _elements(root, "RECEIVE", where)

    timeout, source = DEFAULT_TIMEOUT_CYCLES, "default"
    cfg_timeout = _config_timeout(root, conf, where)
    if cfg_timeout is not None:
        timeout, source = cfg_timeout, "config"
    if context is not None and context.timeout_cycles is not None:
        if cfg_timeout is not None and cfg_timeout != context.timeout_cycles:
            logger.warning("%s says Timeout %d but the context %s says %d; the context wins (it is "
                           "what the controller uses)", where, cfg_timeout, context.source,
                           context.timeout_cycles)
        timeout, source = context.timeout_cycles, "context"
    return RsiConfig(ip=ip, port=port, sentype=sentype, onlysend=only == "TRUE", send=send,
                     receive=receive, timeout_cycles=timeout, timeout_source=source,
                     context=context, source=where)


def _config_timeout(root: ET.Element, conf: ET.Element, where: str) -> int | None:
    for parent in (conf, root):
        for name in _TIMEOUT_NAMES:
            el = _child(parent, name)
            if el is None:
                continue
            text = _text(el)
            try:
                value = int(text or "")
            except ValueError:
                raise RsiConfigError(f"{where}: <{_local(el.tag)}> is {text!r}; expected the number "
                                     "of late packets tolerated, an integer >= 0") from None
            if value < 0:
                raise RsiConfigError(f"{where}: <{_local(el.tag)}> is {value}; expected >= 0")
            return value
    return None


def _elements(root: ET.Element, section: str, where: str) -> tuple[RsiElement, ...]:
    sec = _child(root, section)
    if sec is None:
        raise RsiConfigError(f"{where}: <{section}> missing; expected <{section}><ELEMENTS>…")
    box = _child(sec, "ELEMENTS")
    if box is None:
        raise RsiConfigError(f"{where}: <{section}><ELEMENTS> missing")
    out: list[RsiElement] = []
    seen: set[str] = set()
    for n, el in enumerate(c for c in box if _local(c.tag).upper() == "ELEMENT"):
        at = {k.upper(): v.strip() for k, v in el.attrib.items()}
        here = f"{where}: <{section}> element {n + 1}"
        tag = at.get("TAG")
        if not tag:
            raise RsiConfigError(f"{here}: TAG missing")
        m = _TAG_RE.match(tag)
        if m is None:
            raise RsiConfigError(f"{here}: TAG {tag!r} is not NAME, NAME.ATTR or DEF_NAME")
        typ = at.get("TYPE", "").upper()
        if typ not in _TYPES:
            raise RsiConfigError(f"{here} ({tag}): TYPE {at.get('TYPE')!r}; expected one of {', '.join(_TYPES)}")
        indx = at.get("INDX", "")
        is_def = m.group(1) is not None
        if indx.upper() == "INTERNAL":
            if not is_def:
                raise RsiConfigError(f"{here}: TAG {tag!r} has INDX=\"INTERNAL\"; internal signals are "
                                     "named DEF_<signal> (e.g. DEF_AIPos)")
            index = None
        else:
            try:
                index = int(indx)
            except ValueError:
                raise RsiConfigError(f"{here} ({tag}): INDX {indx!r}; expected INTERNAL or a channel "
                                     "number >= 1") from None
            if index < 1:
                raise RsiConfigError(f"{here} ({tag}): INDX {index}; expected >= 1")
            if is_def:
                raise RsiConfigError(f"{here}: TAG {tag!r} is internal (DEF_) but INDX is {index}; "
                                     "use INDX=\"INTERNAL\"")
        holdon_text = at.get("HOLDON")
        holdon = None
        if holdon_text is not None:
            if holdon_text not in ("0", "1"):
                raise RsiConfigError(f"{here} ({tag}): HOLDON {holdon_text!r}; expected 0 or 1")
            holdon = holdon_text == "1"
        if tag in seen:
            raise RsiConfigError(f"{here}: TAG {tag!r} appears twice")
        seen.add(tag)
        element = RsiElement(tag=tag, type=typ, index=index, holdon=holdon)
        if is_def:
            table = INTERNAL_SEND if section == "SEND" else INTERNAL_RECEIVE
            if m.group(2) not in table:
                logger.warning("%s: internal tag %s is not known to flexpath; its values are ignored",
                               here, tag)
        out.append(element)
    return tuple(out)


# --------------------------------------------------------------------------
# RSI context
# --------------------------------------------------------------------------


def load_context(path: str | os.PathLike[str]) -> RsiContext:
    """Read an RSI context file (``.rsi.xml`` of RSI 3 or ``.rsix`` of RSI 4+).

    Reads the ETHERNET object's ``Timeout`` and ``ConfigFile``, the AXISCORR
    limits and the AXISCORRMON maxima (object and parameter names are matched
    without regard to letter case or XML namespace).

    Raises
    ------
    FileNotFoundError, RsiConfigError
    """
    root, where = _read_xml(path, "context")
    return _context_from_root(root, where)


def parse_context(text: str | bytes, *, source: str = "RSI context") -> RsiContext:
    """Parse an RSI context from a string (see :func:`load_context`)."""
    data = text.encode("utf-8") if isinstance(text, str) else text
    return _context_from_root(_parse_xml(data, source, "context"), source)


def _context_from_root(root: ET.Element, where: str) -> RsiContext:
    objects: dict[str, list[dict[str, str]]] = {}
    for el in root.iter():
        if _local(el.tag).upper() != "RSIOBJECT":
            continue
        typ = next((v for k, v in el.attrib.items() if k.upper() == "OBJTYPE"), "").upper()
        params: dict[str, str] = {}
        for p in el.iter():
            if _local(p.tag).upper() != "PARAMETER":
                continue
            a = {k.upper(): v for k, v in p.attrib.items()}
            if "NAME" in a and "PARAMVALUE" in a:
                params[a["NAME"].upper()] = a["PARAMVALUE"].strip()
        objects.setdefault(typ, []).append(params)
    if not objects:
        raise RsiConfigError(f"{where}: no <RSIObject> found; expected an RSI context (.rsi.xml or .rsix)")

    def number(params: dict[str, str], key: str, what: str) -> float | None:
        if key not in params:
            return None
        try:
            return float(params[key])
        except ValueError:
            raise RsiConfigError(f"{where}: {what} parameter {key} is {params[key]!r}; expected a number") from None

    timeout = config_file = None
    eth = objects.get("ETHERNET", [])
    if len(eth) > 1:
        logger.warning("%s: %d ETHERNET objects; using the first one's Timeout", where, len(eth))
    if eth:
        t = number(eth[0], "TIMEOUT", "ETHERNET")
        if t is not None:
            if t < 0 or t != int(t):
                raise RsiConfigError(f"{where}: ETHERNET Timeout {t:g}; expected an integer >= 0")
            timeout = int(t)
        config_file = eth[0].get("CONFIGFILE")

    def axes(obj: str, prefix: str) -> np.ndarray | None:
        objs = objects.get(obj, [])
        if not objs:
            return None
        vals = [number(objs[0], f"{prefix}A{j + 1}".upper(), obj) for j in range(N_JOINTS)]
        if all(v is None for v in vals):
            return None
        if any(v is None for v in vals):
            raise RsiConfigError(f"{where}: {obj} gives {prefix}A1..A6 only in part; give all six")
        return np.array(vals, dtype=float)

    lower = axes("AXISCORR", "LowerLim")
    upper = axes("AXISCORR", "UpperLim")
    mx = axes("AXISCORRMON", "Max")
    if lower is not None and upper is not None and np.any(lower > upper):
        j = int(np.argmax(lower > upper))
        raise RsiConfigError(f"{where}: AXISCORR LowerLimA{j + 1} {lower[j]:g} > UpperLimA{j + 1} {upper[j]:g}")
    return RsiContext(timeout_cycles=timeout, config_file=config_file, lower_deg=lower,
                      upper_deg=upper, max_deg=mx, source=where)
