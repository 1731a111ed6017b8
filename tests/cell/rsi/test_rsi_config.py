"""RSI config and context files: tags, timeout budget, correction limits, refusals."""

from __future__ import annotations

import numpy as np
import pytest

from flexpath.cell.rsi import (
    DEFAULT_TIMEOUT_CYCLES,
    RsiConfigError,
    SafetyLimits,
    load_config,
    load_context,
    parse_config,
    parse_context,
)
from rsi_files import EXAMPLE, RICH

#: An RSI 3 context (.rsi.xml) as the KRC4 reads it.
CONTEXT_RSI3 = """<?xml version="1.0" encoding="UTF-8" standalone="yes"?>
<RSIObjects xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance">
  <RSIObject ObjType="AXISCORR" ObjTypeID="33" ObjID="AXISCORR1">
    <Parameters>
      <Parameter Name="LowerLimA1" ParamID="1" ParamValue="-3.0" />
      <Parameter Name="LowerLimA2" ParamID="2" ParamValue="-5" />
      <Parameter Name="LowerLimA3" ParamID="3" ParamValue="-5" />
      <Parameter Name="LowerLimA4" ParamID="4" ParamValue="-5" />
      <Parameter Name="LowerLimA5" ParamID="5" ParamValue="-5" />
      <Parameter Name="LowerLimA6" ParamID="6" ParamValue="-5" />
      <Parameter Name="UpperLimA1" ParamID="13" ParamValue="4.0" />
      <Parameter Name="UpperLimA2" ParamID="14" ParamValue="5" />
      <Parameter Name="UpperLimA3" ParamID="15" ParamValue="5" />
      <Parameter Name="UpperLimA4" ParamID="16" ParamValue="5" />
      <Parameter Name="UpperLimA5" ParamID="17" ParamValue="5" />
      <Parameter Name="UpperLimA6" ParamID="18" ParamValue="5" />
    </Parameters>
  </RSIObject>
  <RSIObject ObjType="ETHERNET" ObjTypeID="64" ObjID="ETHERNET1">
    <Parameters>
      <Parameter Name="ConfigFile" ParamID="1" ParamValue="RSI_EthernetConfig.xml" IsRuntime="false" />
      <Parameter Name="Timeout" ParamID="1" ParamValue="12" />
      <Parameter Name="Flag" ParamID="4" ParamValue="1" />
    </Parameters>
  </RSIObject>
  <RSIObject ObjType="AXISCORRMON" ObjTypeID="82" ObjID="AXISCORRMON1">
    <Parameters>
      <Parameter Name="MaxA1" ParamID="1" ParamValue="10" />
      <Parameter Name="MaxA2" ParamID="2" ParamValue="2.5" />
      <Parameter Name="MaxA3" ParamID="3" ParamValue="10" />
      <Parameter Name="MaxA4" ParamID="4" ParamValue="10" />
      <Parameter Name="MaxA5" ParamID="5" ParamValue="10" />
      <Parameter Name="MaxA6" ParamID="6" ParamValue="10" />
    </Parameters>
  </RSIObject>
</RSIObjects>
"""

#: An RSI 4+ context (.rsix) with namespaces and mixed-case object types, Timeout only.
CONTEXT_RSIX = """<?xml version="1.0" encoding="utf-8"?>
<RsiContext SchemaVersion="2.0.0" xmlns="RsiContext">
  <RsiObjects xmlns="RsiDriver">
    <RsiObject ObjTypeId="64" ObjType="Ethernet" ObjId="Ethernet_1">
      <Parameters>
        <Parameter IsRuntime="false" Name="ConfigFile" ParamId="0" ParamValue="flexpath_ethernet.xml" />
        <Parameter Name="Timeout" ParamId="0" ParamValue="40" />
      </Parameters>
    </RsiObject>
  </RsiObjects>
</RsiContext>
"""


def test_example_config_tags_and_layout(tmp_path):
    f = tmp_path / "RSI_EthernetConfig.xml"
    f.write_text(EXAMPLE)
    cfg = load_config(f)
    assert (cfg.ip, cfg.port, cfg.sentype, cfg.onlysend) == ("127.0.0.1", 59152, "ImFree", False)
    assert [e.tag for e in cfg.send] == ["DEF_RIst", "DEF_RSol", "DEF_AIPos", "DEF_ASPos", "DEF_Delay", "Digin"]
    assert cfg.send[0].internal and not cfg.send[-1].internal and cfg.send[-1].index == 1
    groups = cfg.send_groups()
    assert [g[0] for g in groups] == ["RIst", "RSol", "AIPos", "ASPos", "Delay", "Digin"]
    assert groups[0][1] == ("X", "Y", "Z", "A", "B", "C")
    assert groups[2][1] == ("A1", "A2", "A3", "A4", "A5", "A6")
    assert groups[4][1] == ("D",) and groups[5][1] == ()  # Digin is a text element
    assert cfg.receive_groups() == (("AK", ("A1", "A2", "A3", "A4", "A5", "A6"), "DOUBLE"),)
    assert cfg.correction_element == "AK"
    assert all(e.holdon for e in cfg.receive)
    # the example has no Timeout: KUKA's template default
    assert (cfg.timeout_cycles, cfg.timeout_source) == (DEFAULT_TIMEOUT_CYCLES, "default")


def test_rich_config_akorr_digin_timeout():
    cfg = parse_config(RICH, source="rich.xml")
    assert (cfg.ip, cfg.port, cfg.sentype) == ("192.168.1.20", 49152, "FlexPath")
    assert (cfg.timeout_cycles, cfg.timeout_source) == (7, "config")
    assert cfg.correction_element == "AKorr"
    names = [g[0] for g in cfg.send_groups()]
    assert names == ["AIPos", "ASPos", "RIst", "MACur", "Tech", "Delay", "Digin", "Gripper"]
    tech = cfg.send_groups()[4]
    assert tech[2] == "?"  # unknown internal: tolerated, not read
    assert cfg.send_groups()[7] == ("Gripper", ("closed",), "BOOL")
    # RECEIVE: internal EStr is not part of our reply; AKorr keeps the file's attribute order
    groups = cfg.receive_groups()
    assert [g[0] for g in groups] == ["AKorr", "DiO"]
    assert groups[0][1] == ("A2", "A1", "A3", "A4", "A5", "A6")
    holdon = {e.attr: e.holdon for e in cfg.receive if e.name == "AKorr"}
    assert holdon == {"A1": True, "A2": True, "A3": True, "A4": False, "A5": True, "A6": None}


def test_context_rsi3_limits_and_timeout(tmp_path):
    ctx_file = tmp_path / "flexpath.cell.rsi.xml"
    ctx_file.write_text(CONTEXT_RSI3)
    cfg_file = tmp_path / "RSI_EthernetConfig.xml"
    cfg_file.write_text(RICH)  # says 7, the context says 12: the context wins
    cfg = load_config(cfg_file, context=ctx_file)
    assert (cfg.timeout_cycles, cfg.timeout_source) == (12, "context")
    ctx = cfg.context
    np.testing.assert_allclose(ctx.lower_deg, [-3, -5, -5, -5, -5, -5])
    np.testing.assert_allclose(ctx.upper_deg, [4, 5, 5, 5, 5, 5])
    np.testing.assert_allclose(ctx.max_deg, [10, 2.5, 10, 10, 10, 10])
    # the robot accepts at most min(Max, |Lower|, Upper) per axis
    np.testing.assert_allclose(ctx.correction_bound_deg(), [3, 2.5, 5, 5, 5, 5])
    lim = SafetyLimits.for_corrections().within(ctx)  # default 5° everywhere
    np.testing.assert_allclose(lim.max_correction_deg, [3, 2.5, 5, 5, 5, 5])
    assert ctx.config_file == "RSI_EthernetConfig.xml"


def test_context_rsix_namespaces():
    ctx = parse_context(CONTEXT_RSIX, source="flexpath.rsix")
    assert ctx.timeout_cycles == 40 and ctx.config_file == "flexpath_ethernet.xml"
    assert ctx.max_deg is None and ctx.correction_bound_deg() is None
    cfg = parse_config(EXAMPLE, context=ctx)
    assert (cfg.timeout_cycles, cfg.timeout_source) == (40, "context")
    # no limits in the context: the safety limits stay as they are
    lim = SafetyLimits.for_corrections()
    assert lim.within(ctx) is lim


def test_timeout_element_in_config_case_insensitive():
    cfg = parse_config(EXAMPLE.replace("<ONLYSEND>", "<Timeout>3</Timeout><ONLYSEND>"))
    assert (cfg.timeout_cycles, cfg.timeout_source) == (3, "config")
    with pytest.raises(RsiConfigError, match="TIMEOUT.*integer"):
        parse_config(EXAMPLE.replace("<ONLYSEND>", "<TIMEOUT>many</TIMEOUT><ONLYSEND>"))


@pytest.mark.parametrize("change, match", [
    (("<!-- the robot", '<!DOCTYPE r [<!ENTITY x "y">]><!-- the robot'), "DOCTYPE"),
    (("<SENTYPE>ImFree</SENTYPE>", ""), "SENTYPE"),
    (("<PORT>59152</PORT>", "<PORT>70000</PORT>"), "PORT"),
    (('TAG="AK.A6" TYPE="DOUBLE"', 'TAG="AK.A6" TYPE="FLOAT"'), "TYPE"),
    (('TAG="AK.A6"', 'TAG="AK.A5"'), "twice"),
    (('TAG="Digin" TYPE="LONG" INDX="1"', 'TAG="Digin" TYPE="LONG" INDX="INTERNAL"'), "DEF_"),
    (('TAG="DEF_Delay" TYPE="LONG" INDX="INTERNAL"', 'TAG="DEF_Delay" TYPE="LONG" INDX="3"'), "INTERNAL"),
    (("<ONLYSEND>FALSE", "<PROTOCOL>TCP</PROTOCOL><ONLYSEND>FALSE"), "UDP"),
    (("</ROOT>", ""), "well-formed"),
])
def test_bad_configs_are_refused_with_a_reason(change, match):
    old, new = change
    assert old in EXAMPLE
    with pytest.raises(RsiConfigError, match=match):
        parse_config(EXAMPLE.replace(old, new))


def test_partial_axis_corrections_are_refused():
    cfg = parse_config(EXAMPLE.replace('<ELEMENT TAG="AK.A6" TYPE="DOUBLE" INDX="6" HOLDON="1" />', ""))
    with pytest.raises(RsiConfigError, match="only some of them"):
        cfg.correction_element


def test_context_refusals():
    with pytest.raises(RsiConfigError, match="no <RSIObject>"):
        parse_context("<RsiContext/>")
    partial = CONTEXT_RSI3.replace('<Parameter Name="MaxA6" ParamID="6" ParamValue="10" />', "")
    with pytest.raises(RsiConfigError, match="in part"):
        parse_context(partial)
    with pytest.raises(FileNotFoundError):
        load_context("/nonexistent/flexpath.cell.rsi.xml")
