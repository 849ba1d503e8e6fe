"""HIL: ``edt-bench run --rerun serve`` for real — the run's own Rerun server on 127.0.0.1,
on free ports when the defaults are taken, the recording saved, and one Ctrl-C (SIGINT)
stopping everything: the plant, edt-fsw and the server, during the run or after it.

What listens is read from the kernel (/proc/net/tcp*), which processes live from /proc.
"""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path
from urllib.parse import parse_qs, urlparse

import pytest

from test_rerun_server import LOOPBACK_HEX, listening

ROOT = Path(__file__).resolve().parents[1]
CHILD_ENV = dict(os.environ, EDT_STARTUP_TIMEOUT_S="90")

pytestmark = pytest.mark.bus


def _bus_flags(bus_config: dict) -> list[str]:
    flags = ["-i", bus_config["interface"], "-c", str(bus_config["channel"])]
    extra = [f"{k}={v}" for k, v in bus_config.items()
             if k not in ("interface", "channel", "receive_own_messages")]
    return flags + (["--bus-kwargs", *extra] if extra else [])


def _start(tmp_path, bus_config, body: str) -> subprocess.Popen:
    sc = tmp_path / "s.toml"
    sc.write_text('[environment]\nionosphere = "constant"\n' + body)
    cmd = [sys.executable, "-m", "bench.commands.run", "--scenario", str(sc), "--out",
           str(tmp_path / "run"), "--json", "--rerun", "serve", *_bus_flags(bus_config)]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=open(tmp_path / "err", "w"),
                            text=True, cwd=ROOT, env=CHILD_ENV)


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(d.name))
    return out


def _gone(pid: int) -> bool:
    try:
        return "zombie" in Path(f"/proc/{pid}/status").read_text().lower()
    except OSError:
        return True


def _wait_gone(pids, timeout_s: float) -> list[int]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not all(_gone(p) for p in pids):
        time.sleep(0.1)
    return [p for p in pids if not _gone(p)]


def _hold(port: int):
    """Hold 127.0.0.1:port if it is free (else someone holds it already): it is taken."""
    s = socket.socket()
    try:
        s.bind(("127.0.0.1", port))
        s.listen()
    except OSError:
        s.close()
        return None
    return s


def test_serve_is_local_saves_and_one_ctrl_c_stops_it(tmp_path, bus_config):
    squat = [_hold(9876), _hold(9090)]  # the defaults are taken: the run must move off them
    try:
        proc = _start(tmp_path, bus_config, '[run]\nduration_s = 120\nspeed = "lockstep"\n')
        try:
            line = proc.stdout.readline()  # the summary: the run is over, the server serves
            assert line, (tmp_path / "err").read_text()[-3000:]
            s = json.loads(line)
            assert s["ok"], (tmp_path / "err").read_text()[-3000:]
            srv = s["rerun"]["server"]
            assert srv["bind"] == "127.0.0.1" and not srv["exposed"]
            grpc_port = int(srv["grpc_url"].rsplit(":", 1)[1].split("/")[0])
            web_port = int(srv["web_url"].split("/")[2].split(":")[1])
            assert grpc_port != 9876 and web_port != 9090
            for port in (grpc_port, web_port):
                assert listening(port) and listening(port) <= LOOPBACK_HEX, port
            rrd = Path(s["rerun"]["file"])
            assert rrd.stat().st_size > 0 and not (rrd.parent / "plant.rrd").exists()
            # After the run the page server also serves the saved recording, on the web port.
            saved = urlparse(s["rerun"]["saved_url"])
            assert (saved.hostname, saved.port) == ("127.0.0.1", web_port), saved
            file_url = parse_qs(saved.query)["url"][0]
            assert file_url == f"http://127.0.0.1:{web_port}/recordings/run.rrd"
            with urllib.request.urlopen(file_url, timeout=30) as r:
                assert r.read() == rrd.read_bytes()
            assert f"edt-bench view {rrd}" == s["rerun"]["web_view_with"]
            proc.send_signal(signal.SIGINT)
            assert proc.wait(timeout=15) == 0
        finally:
            if proc.poll() is None:
                proc.kill()
        # Budget 5 ± 0 s for the server's own shutdown after the supervisor exited.
        assert not _wait_gone([srv["pid"]], 5.0)
        assert not listening(grpc_port) and not listening(web_port)
    finally:
        for s in squat:
            if s is not None:
                s.close()


def test_ctrl_c_during_the_run_stops_children_and_server(tmp_path, bus_config):
    proc = _start(tmp_path, bus_config, '[run]\nduration_s = 3000\nspeed = 10\n')
    err = tmp_path / "err"
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and "sim t =" not in err.read_text():
            assert proc.poll() is None, err.read_text()[-3000:]
            time.sleep(0.5)
        kids = _children(proc.pid)  # edt-fsw, the plant, the Rerun server (via setpriv)
        assert len(kids) >= 3, kids
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 130
        s = json.loads(proc.stdout.readline())
        assert s["interrupted"] and s["rerun"]["file"]
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not _wait_gone(kids, 10.0), "a child outlived Ctrl-C"
