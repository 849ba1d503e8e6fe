"""HIL: MAVProxy, an independent ground station, reads the bench's parameters and overrides the
tether switch over signed MAVLink 2.

MAVProxy runs headless here: its interactive shell reads commands from a pipe (stdin) and
prints to stdout, which the test reads line by line. It signs with ``signing key PASSPHRASE``
(key = SHA-256 of the passphrase, MAVProxy's convention); the bench gets the same 32 bytes as
its ``--mavlink-key`` file. The run is paced and stopped with SIGINT once the station is done
(exit code 130, the summary and the flight software's report are still written).
"""
from __future__ import annotations

import hashlib
import json
import os
import queue
import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest

from hil_tests.conftest import bus_config_to_cli
from hil_tests.sockets import stop_run
from protocols.codec import Codec
from protocols.secoc import write_key_file

ROOT = Path(__file__).resolve().parents[1]
MAVPROXY = Path(sys.executable).with_name("mavproxy.py")
STARTUP_S = 90.0
PASSPHRASE = "edt-bench-mavproxy-test"

pytestmark = pytest.mark.bus


class Station:
    """MAVProxy on a pipe: ``send`` a command line, ``expect`` a line matching a pattern."""

    def __init__(self, port: int, home: Path):
        self.proc = subprocess.Popen(
            [str(MAVPROXY), f"--master=udpin:127.0.0.1:{port}", "--no-state", "--mav20",
             "--dialect", "common", "--source-system", "255"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            cwd=str(home), env=dict(os.environ, HOME=str(home)))
        self.lines: queue.Queue = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))

    def send(self, command: str) -> None:
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def expect(self, pattern: str, timeout_s: float = 10.0) -> re.Match:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.2)
            except queue.Empty:
                continue
            self.seen.append(line)
            found = re.search(pattern, line)
            if found:
                return found
        raise AssertionError(f"MAVProxy never printed /{pattern}/; it printed:\n" +
                             "\n".join(self.seen[-40:]))

    def close(self):
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)


def test_mavproxy_reads_parameters_and_overrides_the_switch(tmp_path, bus_config):
    assert MAVPROXY.exists(), "MAVProxy is a test extra: pip install -e '.[test]'"
    key_file = tmp_path / "mav.key"
    write_key_file(key_file, hashlib.sha256(PASSPHRASE.encode()).digest())
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "run"
    scenario = tmp_path / "passive.toml"
    scenario.write_text('[environment]\nionosphere = "constant"\n[control]\nmode = "passive"\n'
                        '[run]\nduration_s = 1200\nspeed = 10\n')
    run = subprocess.Popen(
        [sys.executable, "-m", "bench.commands.run", "--scenario", str(scenario), "--out",
         str(out), "--json", "--rerun", "off", "--mavlink", f"127.0.0.1:{port}",
         "--mavlink-key", str(key_file), *bus_config_to_cli(bus_config)],
        cwd=ROOT, env=dict(os.environ, EDT_STARTUP_TIMEOUT_S=f"{STARTUP_S:g}"),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    gcs = Station(port, tmp_path)
    try:
        gcs.expect(r"Detected vehicle 1:1", STARTUP_S)
        gcs.send(f"signing key {PASSPHRASE}")
        gcs.expect(r"Setup signing key")
        gcs.send("param fetch")
        gcs.expect(r"Received 4 parameters", 20.0)
        gcs.send("param show EDT*")
        shown = {}
        while len(shown) < 4:
            m = gcs.expect(r"^(?:\S*> )*(EDT_\w+)\s+(-?[\d.]+)")
            shown[m.group(1)] = float(m.group(2))
        assert shown == pytest.approx({"EDT_GND_OVR": -1.0, "EDT_MODE": 0.0, "EDT_P_TH": 0.0,
                                       "EDT_VT_TH": 0.1})
        gcs.send("param set EDT_P_TH -0.5")             # MAVProxy prints nothing on success:
        time.sleep(1.0)
        gcs.send("param fetch EDT_P_TH")                  # read it back (PARAM_REQUEST_READ)
        gcs.expect(r"EDT_P_TH\s*=\s*-0\.5", 20.0)
        gcs.send("relay set 0 0")
        gcs.expect(r"Got COMMAND_ACK: DO_SET_RELAY: ACCEPTED", 20.0)
        time.sleep(1.0)                                   # 10 steps for the switch to open
    finally:
        gcs.close()
        stop_run(run)                                     # SIGINT, SIGKILL to all if stuck
        stdout, stderr = run.communicate(timeout=60)
    assert run.returncode == 130, stderr[-3000:]          # stopped by the test, as intended
    summary = json.loads(stdout)
    assert summary["bus_integrity"]["clean"], summary["bus_integrity"]
    mav = summary["mavlink"]
    # two commands; more frames only if edt-fsw went silent for >= 4 steps on a loaded host
    # and the GND node sent the ground's values again (counted as resent)
    gnd_node = mav["gnd_node"]
    assert mav["accepted"] >= 3 and gnd_node["frames_sent"] - gnd_node["resent"] == 2
    fsw = json.loads((out / "fsw_stats.json").read_text())["ground"]
    assert fsw["law"] == {"mode": "passive", "v_tilde_threshold": 0.1,
                          "power_threshold_w": pytest.approx(-0.5), "ground_closed": False}
    codec = Codec()
    states = [codec.decode(m).signals["SWITCH_STATE"] for m in can.LogReader(str(out / "bus.log"))
              if m.arbitration_id == codec.frame_id("EDT_HK")]
    assert states[0] == 1 and states[-1] == 0            # closed (passive), then overridden
