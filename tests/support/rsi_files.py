"""RSI config files of the tests: a minimal Ethernet config and a rich one."""

from __future__ import annotations

#: The layout of shared/rsi/RSI_EthernetConfig.example.xml (the file as it lies on a controller).
EXAMPLE = """<ROOT>
  <!-- the robot sends to IP_NUMBER:PORT every cycle -->
  <CONFIG>
    <IP_NUMBER>127.0.0.1</IP_NUMBER>
    <PORT>59152</PORT>
    <SENTYPE>ImFree</SENTYPE>
    <ONLYSEND>FALSE</ONLYSEND>
  </CONFIG>
  <SEND>
    <ELEMENTS>
      <ELEMENT TAG="DEF_RIst" TYPE="DOUBLE" INDX="INTERNAL" />
      <ELEMENT TAG="DEF_RSol" TYPE="DOUBLE" INDX="INTERNAL" />
      <ELEMENT TAG="DEF_AIPos" TYPE="DOUBLE" INDX="INTERNAL" />
      <ELEMENT TAG="DEF_ASPos" TYPE="DOUBLE" INDX="INTERNAL" />
      <ELEMENT TAG="DEF_Delay" TYPE="LONG" INDX="INTERNAL" />
      <ELEMENT TAG="Digin" TYPE="LONG" INDX="1" />
    </ELEMENTS>
  </SEND>
  <RECEIVE>
    <ELEMENTS>
      <ELEMENT TAG="AK.A1" TYPE="DOUBLE" INDX="1" HOLDON="1" />
      <ELEMENT TAG="AK.A2" TYPE="DOUBLE" INDX="2" HOLDON="1" />
      <ELEMENT TAG="AK.A3" TYPE="DOUBLE" INDX="3" HOLDON="1" />
      <ELEMENT TAG="AK.A4" TYPE="DOUBLE" INDX="4" HOLDON="1" />
      <ELEMENT TAG="AK.A5" TYPE="DOUBLE" INDX="5" HOLDON="1" />
      <ELEMENT TAG="AK.A6" TYPE="DOUBLE" INDX="6" HOLDON="1" />
    </ELEMENTS>
  </RECEIVE>
</ROOT>
"""

#: A richer config in KUKA's own style: AKorr tags (in a shuffled order), a digital-output
#: attribute element, an unknown internal tag, PROTOCOL, UNIT and a Timeout element.
RICH = """<?xml version="1.0" encoding="utf-8"?>
<ROOT>
  <CONFIG>
    <IP_NUMBER>192.168.1.20</IP_NUMBER>
    <PORT>49152</PORT>
    <PROTOCOL>UDP</PROTOCOL>
    <SENTYPE>FlexPath</SENTYPE>
    <ONLYSEND>FALSE</ONLYSEND>
    <TIMEOUTS>7</TIMEOUTS>
  </CONFIG>
  <SEND>
    <ELEMENTS>
      <ELEMENT TAG="DEF_AIPos" TYPE="DOUBLE" INDX="INTERNAL" UNIT="0" />
      <ELEMENT TAG="DEF_ASPos" TYPE="DOUBLE" INDX="INTERNAL" UNIT="0" />
      <ELEMENT TAG="DEF_RIst" TYPE="DOUBLE" INDX="INTERNAL" UNIT="0" />
      <ELEMENT TAG="DEF_MACur" TYPE="DOUBLE" INDX="INTERNAL" UNIT="0" />
      <ELEMENT TAG="DEF_Tech.C1" TYPE="DOUBLE" INDX="INTERNAL" UNIT="0" />
      <ELEMENT TAG="DEF_Delay" TYPE="LONG" INDX="INTERNAL" UNIT="0" />
      <ELEMENT TAG="Digin" TYPE="LONG" INDX="1" UNIT="0" />
      <ELEMENT TAG="Gripper.closed" TYPE="BOOL" INDX="2" UNIT="0" />
    </ELEMENTS>
  </SEND>
  <RECEIVE>
    <ELEMENTS>
      <ELEMENT TAG="DEF_EStr" TYPE="STRING" INDX="INTERNAL" UNIT="0" />
      <ELEMENT TAG="AKorr.A2" TYPE="DOUBLE" INDX="2" HOLDON="1" />
      <ELEMENT TAG="AKorr.A1" TYPE="DOUBLE" INDX="1" HOLDON="1" />
      <ELEMENT TAG="AKorr.A3" TYPE="DOUBLE" INDX="3" HOLDON="1" />
      <ELEMENT TAG="AKorr.A4" TYPE="DOUBLE" INDX="4" HOLDON="0" />
      <ELEMENT TAG="AKorr.A5" TYPE="DOUBLE" INDX="5" HOLDON="1" />
      <ELEMENT TAG="AKorr.A6" TYPE="DOUBLE" INDX="6" />
      <ELEMENT TAG="DiO" TYPE="LONG" INDX="7" HOLDON="1" />
    </ELEMENTS>
  </RECEIVE>
</ROOT>
"""
