"""``flexpath rsi serve`` against PyPI ``rsipi``'s EchoServer, an independent KUKA-side emulator.

The EchoServer (``RSIPI/rsi_echo_server.py``) owns IPOC, applies ``AKorr``
to ``AIPos`` (relative: adds it; absolute: start pose + it), mirrors
``ASPos`` to it, counts late replies in ``Delay`` and writes its axes with
two decimals.  It has no program of its own: for the corrections stream a
thin subclass moves its pose along the path each cycle (the KRL program),
and for both streams it reports ``AIPos`` = its last command (ideal axes)
and ``ASPos`` = the setpoint + the correction applied so far.  Once the
sensor answers, the subclass waits up to :data:`REPLY_WINDOW_S` for each
reply (lock-step, as the twin's loop tests do: a loaded machine stalls
for tens of ms, and the EchoServer books a late reply in ``Delay`` one
telegram later than a KRC does, which the server's HOLDON account would
misread; late replies are tested with :mod:`kuka_side`).  Skipped when
``rsipi`` is not installed or its fixed port 50000 is taken.
"""

from __future__ import annotations

import importlib.util
import json
import threading
import time
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from flexpath.conventions import CYCLE_FAST_S, RAD_TO_DEG
from flexpath.paths import write_joint_path_csv
from flexpath.records import load_h5

from rsi_fixtures import free_port, learned_controller, make_path

pytestmark = pytest.mark.skipif(importlib.util.find_spec("RSIPI") is None, reason="rsipi is not installed")

AXES = ("A1", "A2", "A3", "A4", "A5", "A6")
CYCLE_MS = 4
START_AFTER = 10  # cycles after the first reply the program starts (Digin = 1)
TAIL = 15
REPLY_WINDOW_S = 0.5

#: A config in the controller's format (the layout of shared/rsi/RSI_EthernetConfig.example.xml, with
#: KUKA's AKorr tags, which the EchoServer applies to AIPos).
CONFIG = """<ROOT>
  <CONFIG><IP_NUMBER>127.0.0.1</IP_NUMBER><PORT>{port}</PORT><SENTYPE>ImFree</SENTYPE>
    <ONLYSEND>FALSE</ONLYSEND></CONFIG>
  <SEND><ELEMENTS>
    <ELEMENT TAG="DEF_RIst" TYPE="DOUBLE" INDX="INTERNAL" /><ELEMENT TAG="DEF_RSol" TYPE="DOUBLE" INDX="INTERNAL" />
    <ELEMENT TAG="DEF_AIPos" TYPE="DOUBLE" INDX="INTERNAL" /><ELEMENT TAG="DEF_ASPos" TYPE="DOUBLE" INDX="INTERNAL" />
    <ELEMENT TAG="DEF_Delay" TYPE="LONG" INDX="INTERNAL" /><ELEMENT TAG="Digin" TYPE="LONG" INDX="1" />
  </ELEMENTS></SEND>
  <RECEIVE><ELEMENTS>
""" + "".join(f'    <ELEMENT TAG="AKorr.{a}" TYPE="DOUBLE" INDX="{i}" HOLDON="1" />\n'
              for i, a in enumerate(AXES, 1)) + """  </ELEMENTS></RECEIVE>
</ROOT>
"""


def echo_class():
    """The EchoServer with a KRL program: its pose moves along ``program`` (deg, (M, 6)) from the trigger on."""
    from RSIPI.rsi_echo_server import EchoServer

    class ProgramEcho(EchoServer):
        def __init__(self, config_file, program_deg, *, mode):
            super().__init__(str(config_file), delay_ms=CYCLE_MS, mode=mode)
            self.program = np.asarray(program_deg, float)
            start = dict(zip(AXES, self.program[0].tolist()))
            for key in ("AIPos", "ASPos"):  # the robot stands at the path's start (PTP before RSI_ON)
                self.state[key].update(start)
                self.base_pose[key].update(start)
            self.k: int | None = None  # program sample of the last telegram (None: not started)
            self.replies = 0
            self.sent: list[tuple[int, list[float]]] = []  # (k, AIPos as written)

        def receive_and_process(self):
            if not self._attached:  # (its own cycle until the sensor answers)
                return super().receive_and_process()
            cycle, self.delay_ms = self.delay_ms, REPLY_WINDOW_S  # the reply window; the sleep stays one cycle
            try:
                return super().receive_and_process()
            finally:
                self.delay_ms = cycle

        def process_reply(self, xml_string):
            ok = super().process_reply(xml_string)
            self.replies += bool(ok)
            return ok

        def generate_message(self):
            step = np.zeros(len(AXES))
            if self.k is None and self.replies >= START_AFTER:
                self.k = 0
                self.state["Digin"] = 1
            elif self.k is not None:
                self.k += 1
                M = len(self.program)
                step = self.program[min(self.k, M - 1)] - self.program[min(self.k - 1, M - 1)]
                for j, a in enumerate(AXES):  # the program moves the setpoint (and the correction with it)
                    self.state["AIPos"][a] += step[j]
                    self.base_pose["AIPos"][a] += step[j]
            # AIPos: the last command reached (ideal axes); ASPos: this cycle's setpoint + the correction so far
            cmd = dict(self.state["AIPos"])
            for j, a in enumerate(AXES):
                self.state["ASPos"][a] = cmd[a]
                cmd[a] -= step[j]
            shown, self.state["AIPos"] = self.state["AIPos"], cmd
            try:
                msg = super().generate_message()
            finally:
                self.state["AIPos"] = shown
            if self.k is not None:
                el = ET.fromstring(msg).find("AIPos")
                self.sent.append((self.k, [float(el.get(a)) for a in AXES]))
            return msg

    return ProgramEcho


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """The controller, the path (a joint CSV) and export's commands for them, at 4 ms."""
    from flexpath.cli.main import main

    d = tmp_path_factory.mktemp("echo")
    path = make_path(CYCLE_FAST_S, rest_s=0.4, move_s=1.2, name="echo")
    ctrl = d / "ctrl.json"
    learned_controller(CYCLE_FAST_S).save(ctrl)
    path_csv = d / "path.csv"
    write_joint_path_csv(path, path_csv)
    commands = d / "commands.csv"
    assert main(["export", "--controller", str(ctrl), "--path", str(path_csv), "--cycle-ms", str(CYCLE_MS),
                 "--deg", "--out", str(commands)]) == 0
    q_c = np.loadtxt(commands, delimiter=",", comments="#", skiprows=1)[:, 1:]
    return {"ctrl": ctrl, "path": path_csv, "q_d": path.q * RAD_TO_DEG, "q_c": q_c}


@pytest.mark.parametrize("stream", ["path", "corrections"])
@pytest.mark.parametrize("correction", ["relative", "absolute"])
def test_serve_runs_the_path_on_rsipis_echo_server(files, stream, correction, tmp_path, monkeypatch):
    from flexpath.cli.main import main

    monkeypatch.chdir(tmp_path)  # RSIPI writes logs/echo_server.log into the working directory
    Echo = echo_class()
    port = free_port()
    cfg = tmp_path / "RSI_EthernetConfig.xml"
    cfg.write_text(CONFIG.format(port=port))
    q_d, q_c = files["q_d"], files["q_c"]
    n = q_d.shape[0]
    program = q_d if stream == "corrections" else q_d[:1]
    out, run_h5 = tmp_path / "serve.json", tmp_path / "run.h5"
    serve = ["rsi", "serve", "--controller", str(files["ctrl"]), "--path", str(files["path"]), "--config", str(cfg),
             "--cycle-ms", str(CYCLE_MS), "--stream", stream, "--correction", correction, "--trigger", "Digin",
             "--record", str(run_h5), "--start-timeout-s", "20", "--idle-timeout-s", "0.3", "--json", str(out)]
    try:
        echo = Echo(cfg, program, mode=correction)  # it binds 0.0.0.0:50000 (sends nothing before start())
    except OSError as exc:
        pytest.skip(f"the EchoServer cannot bind its port 50000: {exc}")
    codes = {}
    th = threading.Thread(target=lambda: codes.setdefault("serve", main(serve)))
    th.start()
    try:
        echo.start()
        t_end = time.monotonic() + 30
        while (echo.k is None or echo.k < n + TAIL) and th.is_alive() and time.monotonic() < t_end:
            time.sleep(0.05)
    finally:
        echo.stop()  # the robot stops sending: the server idles out
        th.join(30)
    res = json.loads(out.read_text())
    assert codes == {"serve": 0}, (res["faults"][:2], res["counters"])
    assert res["complete"] and not res["faults"]
    assert load_h5(run_h5).meta["aspos_reading"] == "setpoint+correction"
    # the peer's axes: AIPos of telegram k + 1 is its command of cycle k, within 0.05° of export's
    sent = dict(echo.sent)
    peer = np.array([sent[k + 1] for k in range(n)])
    err = np.abs(peer - q_c).max()
    assert err < 0.05, err
    assert np.abs(q_c - q_d).max() > 0.2  # the learned modification ran (not the desired path)
