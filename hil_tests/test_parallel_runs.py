"""Two runs side by side on one host, as CI pipelines start them: neither hears the other.

Nothing names the bus, so each ``edt-bench run`` takes a udp_host group and port of its own
(``protocols.bus.own_udp_host``, docs/operator.md). On the shared default each run counted
the other's frames as forged (measured before: 1496 and 1560 ``bad_mac`` for two 120 s runs,
both ``bus_not_clean``, exit 3): a run that was not attacked said it was.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = [pytest.mark.bus, pytest.mark.udp_host_only(
    reason="a fresh group and port are udp_host's; SocketCAN's vcan0 is one bus for all")]


def test_two_runs_side_by_side_are_both_clean(tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith(("CAN_", "EDT_"))}
    procs = {}
    for name in ("a", "b"):
        cmd = [sys.executable, "-m", "bench.commands.run", "-i", "udp_host", "--speed",
               "lockstep", "--duration", "60", "--rerun", "off", "--json", "--out",
               str(tmp_path / name)]
        procs[name] = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE,
                                       stderr=subprocess.PIPE, text=True)
    results = {name: p.communicate(timeout=600) for name, p in procs.items()}
    buses = set()
    for name, (out, err) in results.items():
        assert procs[name].returncode == 0, err[-3000:]
        s = json.loads((tmp_path / name / "summary.json").read_text())
        integrity = s["bus_integrity"]
        assert s["verdict"] == "ok", (name, s["verdict"])
        assert integrity["bad_mac"]["total"] == integrity["foreign_frames"]["total"] == 0
        assert "of this run's own" in s["bus"]["why"], s["bus"]["why"]
        buses.add(s["bus"]["why"].split(",")[0])      # "bus: udp_host on GROUP port P"
    assert len(buses) == 2, buses
