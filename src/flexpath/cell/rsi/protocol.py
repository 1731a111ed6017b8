"""RSI telegrams: layouts from the config, a fast strict parser, precomputed replies.

Pure functions and small immutable objects; no sockets, no state between
packets.  Units on the wire: mm and degrees.

Telegrams
---------
The robot sends, every cycle (tags as its Ethernet config's SEND list says)::

    <Rob TYPE="KUKA"><RIst X=".." Y=".." Z=".." A=".." B=".." C=".."/>
      <AIPos A1=".." … A6=".."/><Delay D=".."/><Digin>0</Digin><IPOC>123456</IPOC></Rob>

and the sensor answers (tags as the RECEIVE list says, ``Type`` = ``SENTYPE``)::

    <Sen Type="ImFree"><AKorr A1=".." … A6=".."/><IPOC>123456</IPOC></Sen>

``IPOC`` is echoed byte for byte.

Parsing (:class:`TelegramParser`)
---------------------------------
Two stages, both on ``bytes`` (no decoding, ``float`` reads bytes):

1. **Fast path**: one regular expression compiled from the layout matches a
   telegram with exactly the configured elements, in order, and captures
   every number (``[-+]?digits[.digits][e±dd]`` — ``nan``/``inf`` cannot
   match).  One ``fullmatch`` plus ``float`` per field: a few µs.
2. **General path** (only if the fast path fails): refuse anything holding
   ``<!`` (``<!DOCTYPE``, ``<!ENTITY`` → ``"dtd"``; comments, CDATA →
   ``"malformed"``) or ``&`` (no entity or character references at all);
   then a strict tokenizer accepts exactly ``<Root attrs>`` with children
   ``<E attrs/>`` or ``<E attrs>text</E>`` (no deeper nesting, no duplicate
   elements, quoted attributes, an optional ``<?xml …?>`` prolog).  It
   reports missing elements or attributes, non-numeric values and extra
   (unknown) elements or attributes instead of failing as a whole.

Asked to (``decimals_of``: the robot's ``AIPos`` and ``ASPos``), either
stage also counts the decimals the values are written with
(``Telegram.decimals``): the robot's resolution, which the checks of
:mod:`flexpath.cell.rsi.step` allow for.

No DTD is ever read, so there is no entity expansion; packets above the
size limit are refused before any parsing.  Nothing here raises on bad
input: every outcome is a :class:`Telegram` with an ``error`` kind.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Mapping, NamedTuple, Sequence

from flexpath.cell.rsi.config import AXES, RsiConfig

__all__ = [
    "Layout",
    "Telegram",
    "TelegramParser",
    "ReplyTemplate",
    "rob_layout",
    "sen_layout",
    "build_telegram",
    "MAX_TELEGRAM_BYTES",
    "RECV_BUFFER_BYTES",
    "FATAL_KINDS",
]

#: Largest telegram accepted, bytes; a datagram of 64 KiB or more is refused
#: as ``"oversize"`` (real telegrams are 0.5–3 kB, but exceed 1 kB easily).
MAX_TELEGRAM_BYTES: int = 65535

#: Receive buffer: larger than any UDP datagram, so nothing is ever truncated.
RECV_BUFFER_BYTES: int = 65536 + 1024

#: ``Telegram.error`` kinds (the packet cannot be answered: no trustworthy IPOC).
FATAL_KINDS: tuple[str, ...] = ("oversize", "dtd", "malformed", "no_ipoc")

_NUM = rb"[-+]?(?:\d{1,15}(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d{1,2})?"  # always finite as a float
_NUM_RE = re.compile(_NUM)
_NAME = rb"[A-Za-z_][A-Za-z0-9_.\-]*"
_ATTR_VAL = rb"(?:\"[^\"<&]*\"|'[^'<&]*')"
_TOKEN_RE = re.compile(
    rb"(?P<ws>\s+)"
    rb"|(?P<prolog><\?xml(?:\s[^<>&]*)?\?>)"
    rb"|<(?P<close>/)?(?P<name>" + _NAME + rb")(?P<attrs>(?:\s+" + _NAME + rb"\s*=\s*" + _ATTR_VAL
    + rb")*)\s*(?P<empty>/)?>"
    rb"|(?P<text>[^<]+)"
)
_ATTR_RE = re.compile(rb"(" + _NAME + rb")\s*=\s*(?:\"([^\"<&]*)\"|'([^'<&]*)')")
_BOOL = {b"TRUE": 1.0, b"FALSE": 0.0, b"true": 1.0, b"false": 0.0}
_NAN = math.nan


@dataclass(frozen=True)
class Layout:
    """Which elements a telegram holds, in order.

    Attributes
    ----------
    root : str
        ``"Rob"`` (robot → sensor) or ``"Sen"`` (sensor → robot).
    type_attr, type_value : str
        The root's type attribute: ``TYPE="KUKA"`` or ``Type="<SENTYPE>"``.
    groups : tuple of (name, attributes, type)
        One entry per element; a text element has no attributes; type
        ``"?"`` marks an internal element whose attributes flexpath does
        not know (tolerated, not read).
    """

    root: str
    type_attr: str
    type_value: str
    groups: tuple[tuple[str, tuple[str, ...], str], ...]

    @property
    def fields(self) -> tuple[tuple[str, str | None], ...]:
        """Flat list of values: ``(element, attribute)``, ``attribute`` None for text."""
        out: list[tuple[str, str | None]] = []
        for name, attrs, typ in self.groups:
            if typ == "?":
                continue
            if attrs:
                out.extend((name, a) for a in attrs)
            else:
                out.append((name, None))
        return tuple(out)

    def index(self, name: str, attr: str | None = None) -> int:
        """Position of a value in :attr:`fields`; ``KeyError`` if absent."""
        try:
            return self.fields.index((name, attr))
        except ValueError:
            raise KeyError(f"{self.root} telegram has no {name}{'.' + attr if attr else ''}") from None

    def span(self, name: str) -> tuple[int, int] | None:
        """``(start, stop)`` of an element's values in :attr:`fields`, None if absent."""
        idx = [i for i, (n, _) in enumerate(self.fields) if n == name]
        return (idx[0], idx[-1] + 1) if idx else None

    def has(self, name: str) -> bool:
        return any(g[0] == name for g in self.groups)


def rob_layout(config: RsiConfig) -> Layout:
    """Layout of the robot's telegram (``<Rob TYPE="KUKA">``) from the SEND list."""
    return Layout("Rob", "TYPE", "KUKA", config.send_groups())


def sen_layout(config: RsiConfig) -> Layout:
    """Layout of the sensor's reply (``<Sen Type=SENTYPE>``) from the RECEIVE list."""
    return Layout("Sen", "Type", config.sentype, config.receive_groups())


class Telegram(NamedTuple):
    """Outcome of parsing one datagram.

    Attributes
    ----------
    error : str or None
        A kind of :data:`FATAL_KINDS`, or None if the telegram can be answered.
    ipoc : bytes or None
        The IPOC digits exactly as received.
    type : bytes or None
        The root's type attribute value.
    values : list of float or None
        One per :attr:`Layout.fields`, NaN where missing or invalid.
    missing : tuple of str
        Elements or ``element.attribute`` of the layout that were absent.
    invalid : tuple of str
        Fields whose value is not a finite number.
    extra : int
        Elements or attributes present but not in the layout (ignored).
    decimals : int
        The most decimals any value of the parser's ``decimals_of`` fields
        carries as written (``"-12.35"``: 2; ``"1.5e-3"``: 4): the robot's
        resolution is ``10**-decimals``.  -1 when not asked or when none of
        them has a decimal point (an integer tells nothing: its trailing
        zeros may have been dropped).
    """

    error: str | None
    ipoc: bytes | None = None
    type: bytes | None = None
    values: list[float] | None = None
    missing: tuple[str, ...] = ()
    invalid: tuple[str, ...] = ()
    extra: int = 0
    decimals: int = -1


_OVERSIZE = Telegram("oversize")
_DTD = Telegram("dtd")
_MALFORMED = Telegram("malformed")
_NO_IPOC = Telegram("no_ipoc")


class TelegramParser:
    """Strict parser of one telegram layout (see the module docstring).

    Parameters
    ----------
    layout : Layout
        What to expect.
    max_bytes : int
        Larger datagrams are refused as ``"oversize"``.

    wanted : sequence of int, optional
        Indices of :attr:`Layout.fields` the caller uses: on the fast path
        only these are converted to float (every other value has been checked
        to be a number by the regex and is returned as NaN).  Default: all.
    decimals_of : sequence of int, optional
        Indices of :attr:`Layout.fields` whose decimals :meth:`parse` counts
        (``Telegram.decimals``: the robot's resolution, e.g. its ``AIPos``
        and ``ASPos``).  Default: none.

    Notes
    -----
    :meth:`parse` is called once per cycle; the fast path allocates the
    match object, the list of values and the result tuple, nothing else
    (counting decimals, when asked, reads the matched bytes in place).
    """

    def __init__(self, layout: Layout, *, max_bytes: int = MAX_TELEGRAM_BYTES,
                 wanted: Sequence[int] | None = None, decimals_of: Sequence[int] | None = None):
        self.layout = layout
        self.max_bytes = int(max_bytes)
        self._fields = layout.fields
        self._n = len(self._fields)
        self._slot = {f: i for i, f in enumerate(self._fields)}
        self._fast, self._numeric = self._compile_fast(layout)
        self._groups = {g[0]: g for g in layout.groups}
        # fast path: convert only the wanted fields (the regex has already checked every number)
        self._wanted: tuple[tuple[int, int], ...] | None = None
        if wanted is not None and len(self._numeric) == self._n:
            self._wanted = tuple((int(i), self._numeric[int(i)] - 1) for i in sorted(set(wanted)))
        # field i is the value group grp[i + 1] of the fast match (grp[0] is the root's type)
        self._dec_fields = frozenset(int(i) for i in decimals_of or ())
        self._dec_groups = tuple(i + 1 for i in sorted(self._dec_fields))

    # ------------------------------------------------------------ fast path
    @staticmethod
    def _compile_fast(layout: Layout) -> tuple[re.Pattern[bytes], tuple[int, ...]]:
        parts = [rb"\s*(?:<\?xml(?:\s[^<>&]*)?\?>\s*)?<", layout.root.encode(), rb"\s+",
                 layout.type_attr.encode(), rb'="([^"<&]*)"\s*>']
        numeric: list[int] = []  # regex groups (1-based, after the type group) that are numbers
        g = 1
        for name, attrs, typ in layout.groups:
            n = re.escape(name.encode())
            parts.append(rb"\s*<" + n)
            if typ == "?":
                parts.append(rb"(?:\s+" + _NAME + rb'="[^"<&]*")*\s*(?:/>|>[^<&]*</' + n + rb">)")
                continue
            if attrs:
                for a in attrs:
                    parts.append(rb"\s+" + re.escape(a.encode()) + rb'="(' + _NUM + rb')"')
                    g += 1
                    numeric.append(g)
                parts.append(rb"\s*/>")
            elif typ == "STRING":
                parts.append(rb">([^<&]*)</" + n + rb">")
                g += 1
            else:
                parts.append(rb">\s*(" + _NUM + rb")\s*</" + n + rb">")
                g += 1
                numeric.append(g)
        parts.append(rb"\s*<IPOC>\s*(\d{1,18})\s*</IPOC>\s*</" + layout.root.encode() + rb">\s*")
        return re.compile(b"".join(parts)), tuple(numeric)

    def parse(self, data: bytes, decimals: bool = True) -> Telegram:
        """Parse one datagram; never raises on bad input.

        ``decimals=False`` skips counting the decimals of the ``decimals_of``
        fields (``Telegram.decimals`` is then -1): the caller knows enough.
        """
        if len(data) > self.max_bytes:
            return _OVERSIZE
        m = self._fast.fullmatch(data)
        if m is not None:
            grp = m.groups()
            if self._wanted is not None:
                values = [_NAN] * self._n
                for i, g in self._wanted:
                    values[i] = float(grp[g])
            elif len(self._numeric) == self._n:
                values = [float(grp[i - 1]) for i in self._numeric]
            else:
                values = self._fill_fast(grp)
            if decimals and self._dec_groups:
                return Telegram(None, grp[-1], grp[0], values, (), (), 0,
                                _most_decimals([grp[g] for g in self._dec_groups]))
            return Telegram(None, grp[-1], grp[0], values)
        return self._parse_general(data, decimals)

    def _fill_fast(self, grp: tuple) -> list[float]:
        # layouts with STRING text elements: walk fields and groups together
        out: list[float] = []
        g = 1
        for name, attrs, typ in self.layout.groups:
            if typ == "?":
                continue
            for _ in attrs or (None,):
                out.append(float(grp[g]) if typ != "STRING" else _NAN)
                g += 1
        return out

    # --------------------------------------------------------- general path
    def _parse_general(self, data: bytes, decimals: bool = True) -> Telegram:
        if b"<!" in data:
            up = data.upper()
            return _DTD if (b"<!DOCTYPE" in up or b"<!ENTITY" in up) else _MALFORMED
        if b"&" in data:
            return _MALFORMED
        tree = _tokenize(data)
        if tree is None:
            return _MALFORMED
        root_name, root_attrs, children = tree
        if root_name != self.layout.root.encode():
            return _MALFORMED
        ipoc_el = children.pop(b"IPOC", None)
        if ipoc_el is None or ipoc_el[0] or ipoc_el[1] is None:
            return _NO_IPOC
        ipoc = ipoc_el[1].strip()
        if not ipoc.isdigit() or len(ipoc) > 18:
            return _NO_IPOC
        typ = root_attrs.get(self.layout.type_attr.encode())
        extra = sum(1 for k in root_attrs if k != self.layout.type_attr.encode())
        values = [_NAN] * self._n
        missing: list[str] = []
        invalid: list[str] = []
        dec_fields = self._dec_fields if decimals else ()
        dec_raw: list[bytes] = []
        for name, attrs, gtype in self.layout.groups:
            el = children.pop(name.encode(), None)
            if gtype == "?":
                continue
            if el is None:
                missing.append(name)
                continue
            el_attrs, text = el
            if attrs:
                for a in attrs:
                    raw = el_attrs.pop(a.encode(), None)
                    if raw is None:
                        missing.append(f"{name}.{a}")
                        continue
                    v = _number(raw, gtype)
                    if v is None:
                        invalid.append(f"{name}.{a}")
                    else:
                        slot = self._slot[(name, a)]
                        values[slot] = v
                        if slot in dec_fields:
                            dec_raw.append(raw.strip())
                extra += len(el_attrs)
            else:
                extra += len(el_attrs)
                if gtype == "STRING":
                    continue
                v = _number((text or b"").strip(), gtype)
                if v is None:
                    invalid.append(name)
                else:
                    slot = self._slot[(name, None)]
                    values[slot] = v
                    if slot in dec_fields:
                        dec_raw.append((text or b"").strip())
        extra += len(children)
        return Telegram(None, ipoc, typ, values, tuple(missing), tuple(invalid), extra,
                        _most_decimals(dec_raw) if dec_raw else -1)


def _most_decimals(nums: list[bytes]) -> int:
    """The most decimals among numbers as written (``b"-12.35"``: 2, ``b"1.5e-3"``: 4), -1 if none has a point.

    The resolution of a number is ``10**-decimals``: the digits after the
    point, less the exponent.  A number without a point is skipped (an
    integer may have lost its trailing zeros).
    """
    best = -1
    for s in nums:
        i = s.find(b".")
        if i < 0:
            continue
        n = len(s) - i - 1
        if n > best:
            e = s.find(b"e", i)
            if e < 0:
                e = s.find(b"E", i)
            if e >= 0:
                n = e - i - 1 - int(s[e + 1:])
                if n <= best:
                    continue
            best = n
    return best


def _number(raw: bytes, typ: str) -> float | None:
    """A finite number from an attribute or text, or None."""
    raw = raw.strip()
    if typ == "BOOL" and raw in _BOOL:
        return _BOOL[raw]
    if _NUM_RE.fullmatch(raw) is None:
        return None
    v = float(raw)
    return v if math.isfinite(v) else None


def _tokenize(data: bytes) -> tuple[bytes, dict[bytes, bytes], dict[bytes, tuple[dict, bytes | None]]] | None:
    """Strict two-level XML: ``(root, root_attrs, {child: (attrs, text)})`` or None."""
    pos, n = 0, len(data)
    depth = 0
    root: bytes | None = None
    root_attrs: dict[bytes, bytes] = {}
    children: dict[bytes, tuple[dict, bytes | None]] = {}
    current: bytes | None = None
    cur_attrs: dict[bytes, bytes] = {}
    cur_text: bytes | None = None
    done = False
    first = True
    match = _TOKEN_RE.match
    while pos < n:
        m = match(data, pos)
        if m is None:
            return None
        pos = m.end()
        kind = m.lastgroup
        if kind == "ws":
            if depth == 2:
                cur_text = (cur_text or b"") + m.group("ws")
            continue
        if kind == "prolog":
            if not first:
                return None
            first = False
            continue
        first = False
        if done:
            return None  # anything but whitespace after the root
        if kind == "text":
            if depth != 2:
                return None
            cur_text = (cur_text or b"") + m.group("text")
            continue
        # a tag; attrs/empty/close are sub-groups of the tag alternative
        name = m.group("name")
        attrs_raw = m.group("attrs") or b""
        attrs: dict[bytes, bytes] = {}
        for am in _ATTR_RE.finditer(attrs_raw):
            if am.group(1) in attrs:
                return None  # duplicate attribute
            attrs[am.group(1)] = am.group(2) if am.group(2) is not None else am.group(3)
        closing = m.group("close") is not None
        empty = m.group("empty") is not None
        if closing:
            if attrs_raw.strip() or empty:
                return None
            if depth == 2 and name == current:
                children[current] = (cur_attrs, cur_text)
                depth, current = 1, None
            elif depth == 1 and name == root:
                depth, done = 0, True
            else:
                return None
            continue
        if depth == 0:
            if root is not None or empty:
                return None
            root, root_attrs, depth = name, attrs, 1
        elif depth == 1:
            if name in children or name == current:
                return None  # duplicate element
            if empty:
                children[name] = (attrs, None)
            else:
                current, cur_attrs, cur_text, depth = name, attrs, None, 2
        else:
            return None  # nested deeper than root/child
    if not done or root is None:
        return None
    return root, root_attrs, children


# --------------------------------------------------------------------------
# building telegrams
# --------------------------------------------------------------------------


def _fmt_value(v: float | int | str, typ: str, precision: int) -> str:
    if typ == "STRING":
        s = str(v)
        if any(c in s for c in '<>&"'):
            raise ValueError(f"string value {s!r} holds one of < > & \"")
        return s
    if typ in ("LONG", "BOOL"):
        return str(int(v))
    return f"{float(v):.{precision}f}"


def build_telegram(layout: Layout, values: Mapping[str, float | str | Sequence[float]], ipoc: int | bytes,
                   *, precision: int = 4, skip_unknown: bool = True) -> bytes:
    """Build a telegram of ``layout`` (the robot side, tests and tools).

    Parameters
    ----------
    layout : Layout
        Which elements, in order.
    values : mapping
        Element name → sequence of values aligned with its attributes, or a
        scalar for a text element (mm, degrees, counts).
    ipoc : int or bytes
        The IPOC to send.
    precision : int
        Decimals of DOUBLE values.
    skip_unknown : bool
        Leave out internal elements flexpath does not know (type ``"?"``).

    Raises
    ------
    KeyError
        If ``values`` lacks an element of the layout.
    """
    parts = [f'<{layout.root} {layout.type_attr}="{layout.type_value}">']
    for name, attrs, typ in layout.groups:
        if typ == "?":
            if skip_unknown:
                continue
            parts.append(f"<{name}/>")
            continue
        v = values[name]
        if attrs:
            seq = [v] if isinstance(v, (int, float)) and len(attrs) == 1 else list(v)  # type: ignore[arg-type]
            if len(seq) != len(attrs):
                raise ValueError(f"{name}: {len(seq)} values for attributes {attrs}")
            body = " ".join(f'{a}="{_fmt_value(x, typ, precision)}"' for a, x in zip(attrs, seq))
            parts.append(f"<{name} {body}/>")
        else:
            parts.append(f"<{name}>{_fmt_value(v, typ, precision)}</{name}>")  # type: ignore[arg-type]
    ip = ipoc.decode() if isinstance(ipoc, bytes) else str(int(ipoc))
    parts.append(f"<IPOC>{ip}</IPOC></{layout.root}>")
    return "".join(parts).encode("ascii")


class ReplyTemplate:
    """The sensor's reply, precomputed: per cycle only six numbers and the IPOC change.

    Parameters
    ----------
    layout : Layout
        Reply layout (:func:`sen_layout`).
    correction : str
        Element holding the axis corrections ``A1..A6`` (``AK``, ``AKorr``).
    precision : int
        Decimals of the corrections, degrees (6 → 1e-6° ≈ 1.7e-8 rad).
    static : mapping, optional
        Values of the other RECEIVE elements (name → scalar or sequence);
        unlisted ones are sent as 0 (a constant, never a computed value).

    Examples
    --------
    >>> tpl.render((0.1, 0, 0, 0, 0, 0), b"123")  # doctest: +SKIP
    b'<Sen Type="ImFree"><AK A1="0.100000" A2="0.000000" ... /><IPOC>123</IPOC></Sen>'
    """

    def __init__(self, layout: Layout, correction: str, *, precision: int = 6,
                 static: Mapping[str, float | str | Sequence[float]] | None = None):
        if not 0 <= precision <= 12:
            raise ValueError(f"precision {precision} must be 0..12 decimals")
        static = dict(static or {})
        self.layout, self.correction, self.precision = layout, correction, precision
        parts: list[bytes] = [f'<{layout.root} {layout.type_attr}="{layout.type_value}">'.encode()]
        found = False
        for name, attrs, typ in layout.groups:
            if name == correction:
                found = True
                body = " ".join(f'{a}="%.{precision}f"' for a in attrs)
                parts.append(f"<{name} {body}/>".encode())
                continue
            if typ == "?":
                continue
            v = static.pop(name, None)
            if attrs:
                seq = [0.0] * len(attrs) if v is None else list(v)  # type: ignore[arg-type]
                body = " ".join(f'{a}="{_fmt_value(x, typ, precision)}"' for a, x in zip(attrs, seq))
                parts.append(f"<{name} {body}/>".replace("%", "%%").encode())
            else:
                val = ("" if typ == "STRING" else 0) if v is None else v
                parts.append(f"<{name}>{_fmt_value(val, typ, precision)}</{name}>".replace("%", "%%").encode())
        if not found:
            raise ValueError(f"reply layout has no element {correction!r}")
        if static:
            raise ValueError(f"static values for elements not in the RECEIVE list: {sorted(static)}")
        parts.append(f"<IPOC>%s</IPOC></{layout.root}>".encode())
        self._fmt = b"".join(parts)
        attrs = next(g[1] for g in layout.groups if g[0] == correction)
        if sorted(attrs) != sorted(AXES):
            raise ValueError(f"element {correction!r} has attributes {attrs}; expected A1..A6")
        perm = tuple(AXES.index(a) for a in attrs)
        self._perm = None if perm == tuple(range(len(AXES))) else perm

    def render(self, corr: Sequence[float], ipoc: bytes) -> bytes:
        """Reply bytes for the axis corrections ``corr`` = (A1, …, A6), degrees."""
        if self._perm is None:
            return self._fmt % (*corr, ipoc)
        return self._fmt % (*(corr[i] for i in self._perm), ipoc)
