"""RSI telegrams: round trips, the strict parser's verdicts, and fuzzing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flexpath.cell.rsi import (
    MAX_TELEGRAM_BYTES,
    ReplyTemplate,
    TelegramParser,
    build_telegram,
    parse_config,
    rob_layout,
    sen_layout,
)
from flexpath.cell.rsi.protocol import FATAL_KINDS

from rsi_files import EXAMPLE, RICH

CFG = parse_config(EXAMPLE)
ROB = rob_layout(CFG)
VALUES = {
    "RIst": [1203.25, -10.5, 1500.0, 179.9, -0.25, 179.5],
    "RSol": [1203.0, -10.0, 1500.0, 180.0, 0.0, 180.0],
    "AIPos": [12.3456, -91.0, 95.5, -0.0001, 44.125, 170.0],
    "ASPos": [12.3, -91.0, 95.5, 0.0, 44.0, 170.0],
    "Delay": 3,
    "Digin": 5,
}


def flat(values: dict, layout) -> list[float]:
    out = []
    for name, attrs, typ in layout.groups:
        v = values[name]
        out += list(v) if attrs and not isinstance(v, (int, float)) else [v]
    return out


def test_rob_round_trip_example_layout():
    data = build_telegram(ROB, VALUES, 4711, precision=4)
    assert data.startswith(b'<Rob TYPE="KUKA"><RIst X="1203.2500"') and data.endswith(b"<IPOC>4711</IPOC></Rob>")
    tg = TelegramParser(ROB).parse(data)
    assert tg.error is None and tg.ipoc == b"4711" and tg.type == b"KUKA"
    np.testing.assert_allclose(tg.values, flat(VALUES, ROB), atol=5e-5)
    assert tg.missing == () and tg.invalid == () and tg.extra == 0


def test_rob_round_trip_rich_layout():
    cfg = parse_config(RICH)
    lay = rob_layout(cfg)
    vals = {"AIPos": [1, 2, 3, 4, 5, 6], "ASPos": [1, 2, 3, 4, 5, 6], "RIst": [1, 2, 3, 4, 5, 6],
            "MACur": [10, 20, 30, 40, 50, 60], "Delay": 0, "Digin": 1, "Gripper": [1]}
    data = build_telegram(lay, vals, 99)
    assert b"Tech" not in data  # unknown internal elements are left out by the builder
    tg = TelegramParser(lay).parse(data)
    assert tg.error is None and tg.missing == () and tg.extra == 0
    assert tg.values[lay.index("Gripper", "closed")] == 1.0
    assert tg.values[lay.index("MACur", "A6")] == 60.0
    # a telegram that does carry the unknown element is accepted too (not read)
    with_tech = data.replace(b"<Delay", b'<Tech C11="1.5" C12="2"/><Delay')
    assert TelegramParser(lay).parse(with_tech).error is None


def test_sen_template_round_trip_with_shuffled_attributes():
    cfg = parse_config(RICH)  # AKorr attributes in the order A2, A1, A3 …; DiO LONG
    sen = sen_layout(cfg)
    tpl = ReplyTemplate(sen, "AKorr", precision=6, static={"DiO": 5})
    corr = (0.123456, -1.5, 2.0, -0.000001, 4.25, -5.0)  # A1..A6
    data = tpl.render(corr, b"123456789")
    assert data.startswith(b'<Sen Type="FlexPath"><AKorr A2="-1.500000" A1="0.123456"')
    assert b"<DiO>5</DiO>" in data and data.endswith(b"<IPOC>123456789</IPOC></Sen>")
    tg = TelegramParser(sen).parse(data)
    assert tg.error is None and tg.ipoc == b"123456789" and tg.type == b"FlexPath"
    got = [tg.values[sen.index("AKorr", f"A{j + 1}")] for j in range(6)]
    assert got == list(corr)  # six decimals survive exactly


def test_template_refuses_static_values_for_unknown_elements():
    with pytest.raises(ValueError, match="not in the RECEIVE list"):
        ReplyTemplate(sen_layout(CFG), "AK", static={"DiO": 1})


def test_general_path_reads_what_the_fast_path_reads():
    data = build_telegram(ROB, VALUES, 4711)
    fast = TelegramParser(ROB).parse(data)
    # same content, other order, extra whitespace, prolog, attribute order swapped, an extra element
    other = (b'<?xml version="1.0"?>\n<Rob TYPE="KUKA">\n  <IPOC> 4711 </IPOC>\n'
             + data[data.index(b"<AIPos"):data.index(b"<IPOC>")].replace(b"><", b">\n  <")
             + data[data.index(b"<RIst"):data.index(b"<AIPos")].replace(b'X="1203.2500" Y="-10.5000"',
                                                                     b'Y="-10.5000"  X="1203.2500"')
             + b'<Extra v="1"/></Rob>\n')
    other = other.replace(b'TYPE="KUKA"', b"TYPE='KUKA'")  # single quotes are XML too
    slow = TelegramParser(ROB).parse(other)
    assert slow.error is None and slow.extra == 1
    assert slow.values == fast.values and slow.ipoc == b"4711"


def test_wanted_fields_are_the_only_ones_converted_on_the_fast_path():
    data = build_telegram(ROB, VALUES, 1)
    idx = [ROB.index("AIPos", "A1"), ROB.index("Digin")]
    tg = TelegramParser(ROB, wanted=idx).parse(data)
    assert tg.values[idx[0]] == 12.3456 and tg.values[idx[1]] == 5.0
    assert math.isnan(tg.values[ROB.index("RSol", "X")])


GOOD = build_telegram(ROB, VALUES, 4711)


@pytest.mark.parametrize("data, error, missing, invalid, extra", [
    (b"", "malformed", (), (), 0),
    (b"\xff\xfe<Rob", "malformed", (), (), 0),
    (GOOD[:-10], "malformed", (), (), 0),
    (GOOD.replace(b"<Rob", b'<!DOCTYPE Rob [<!ENTITY a "aaaa">]><Rob'), "dtd", (), (), 0),
    (GOOD.replace(b"<Rob", b"<!ENTITY a 'x'><Rob"), "dtd", (), (), 0),
    (GOOD.replace(b"<Rob", b"<!-- hi --><Rob"), "malformed", (), (), 0),
    (GOOD.replace(b'X="1203.2500"', b'X="&a;"'), "malformed", (), (), 0),
    (GOOD.replace(b"<IPOC>4711</IPOC>", b""), "no_ipoc", (), (), 0),
    (GOOD.replace(b"<IPOC>4711", b"<IPOC>47x1"), "no_ipoc", (), (), 0),
    (GOOD.replace(b"<Rob", b"<Sen").replace(b"</Rob>", b"</Sen>"), "malformed", (), (), 0),
    (GOOD.replace(b"</Rob>", b"</Rob><Rob/>"), "malformed", (), (), 0),  # two roots
    (GOOD.replace(b"<Digin>5</Digin>", b"<Digin><x/></Digin>"), "malformed", (), (), 0),  # nesting
    (GOOD.replace(b"<Delay", b'<RIst X="1"/><Delay'), "malformed", (), (), 0),  # duplicate element
    (GOOD.replace(b' A6="170.0000"/><ASPos', b"/><ASPos"), None, ("AIPos.A6",), (), 0),
    (GOOD.replace(b'<Delay D="3"/>', b""), None, ("Delay",), (), 0),
    (GOOD.replace(b'A1="12.3456"', b'A1="abc"'), None, (), ("AIPos.A1",), 0),
    (GOOD.replace(b'A1="12.3456"', b'A1="nan"'), None, (), ("AIPos.A1",), 0),
    (GOOD.replace(b'A1="12.3456"', b'A1="1e999"'), None, (), ("AIPos.A1",), 0),
    (GOOD.replace(b'A1="12.3456"', b'A1="' + b"9" * 400 + b'"'), None, (), ("AIPos.A1",), 0),
    (GOOD.replace(b"<Digin>5</Digin>", b"<Digin>five</Digin>"), None, (), ("Digin",), 0),
    (GOOD.replace(b'<Delay D="3"/>', b'<Delay D="3" E="4"/><Foo/>'), None, (), (), 2),
    (b"x" * (MAX_TELEGRAM_BYTES + 1), "oversize", (), (), 0),
])
def test_parser_verdicts(data, error, missing, invalid, extra):
    tg = TelegramParser(ROB).parse(data)
    assert tg.error == error
    if error is None:
        assert tg.ipoc == b"4711"
        assert tg.missing == missing and tg.invalid == invalid and tg.extra == extra
        for name in missing + invalid:  # absent or bad values are NaN, never a number
            el, _, attr = name.partition(".")
            lo, hi = ROB.span(el)
            idx = [ROB.index(el, attr)] if attr else range(lo, hi)
            assert all(math.isnan(tg.values[i]) for i in idx)


def test_size_limit_is_configurable():
    assert TelegramParser(ROB, max_bytes=len(GOOD)).parse(GOOD).error is None
    assert TelegramParser(ROB, max_bytes=len(GOOD) - 1).parse(GOOD).error == "oversize"


def test_fuzzed_telegrams_never_raise():
    rng = np.random.default_rng(7)
    parser = TelegramParser(ROB)
    alphabet = np.frombuffer(b'<>/="&!? \n-.0123456789ARIPOCobDeadxyz', dtype=np.uint8)
    seen = set()
    for _ in range(3000):
        b = bytearray(GOOD)
        for _ in range(int(rng.integers(1, 6))):
            op, i = int(rng.integers(3)), int(rng.integers(len(b)))
            if op == 0:
                b[i] = int(rng.choice(alphabet))
            elif op == 1:
                del b[i]
            else:
                b.insert(i, int(rng.choice(alphabet)))
        tg = parser.parse(bytes(b))
        seen.add(tg.error)
        if tg.error is None:
            assert tg.ipoc.isdigit() and len(tg.values) == len(ROB.fields)
            assert all(math.isfinite(v) or math.isnan(v) for v in tg.values)
        else:
            assert tg.error in FATAL_KINDS
    assert {None, "malformed"} <= seen  # the fuzzer reached both outcomes
