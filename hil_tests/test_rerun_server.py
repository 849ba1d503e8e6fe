"""The Rerun server child (telemetry.rerun_server): local by default, free ports when the
defaults are taken, analytics off, and gone when we stop it or die.

What listens is read from the kernel (/proc/net/tcp and tcp6), not from what the server says.
"""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from telemetry import rerun_server
from telemetry.rerun_server import RerunServer

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.skipif(rerun_server.rerun_exe() is None,
                                reason="the rerun CLI (rerun-sdk) is not installed")


def listening(port: int) -> set[str]:
    """Local addresses (hex, as in /proc/net/tcp*) with a LISTEN socket on ``port``."""
    out = set()
    for name in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(name).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            addr, p = f[1].rsplit(":", 1)
            if f[3] == "0A" and int(p, 16) == port:  # 0A = TCP_LISTEN
                out.add(addr)
    return out


LOOPBACK_HEX = {"0100007F", "00000000000000000000000001000000"}


def test_free_port_prefers_the_default_and_falls_back():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        taken = s.getsockname()[1]
        other = rerun_server.free_port("127.0.0.1", taken)
        assert other != taken and other > 0
    assert rerun_server.free_port("127.0.0.1", taken) == taken


def test_env_turns_rerun_analytics_off():
    env = rerun_server.rerun_env({"FORCE_RERUN_ANALYTICS": "1", "HOME": "/x"})
    assert env["CI"] == "1" and "FORCE_RERUN_ANALYTICS" not in env and env["HOME"] == "/x"


def test_is_loopback():
    assert rerun_server.is_loopback("127.0.0.1") and rerun_server.is_loopback("::1")
    assert rerun_server.is_loopback("localhost") and not rerun_server.is_loopback("0.0.0.0")


def test_web_server_is_local_and_moves_off_a_taken_port(tmp_path):
    # Another program holds the preferred gRPC port: the server takes a free one instead of
    # failing or sharing it, and says which in its URLs.
    with socket.socket() as squatter:
        squatter.bind(("127.0.0.1", 0))
        squatter.listen()
        taken = squatter.getsockname()[1]
        srv = RerunServer("web", grpc_port=taken, web_port=0, log_path=tmp_path / "r.log")
        srv.start()
        try:
            assert srv.grpc_port != taken
            assert f":{srv.grpc_port}/proxy" in srv.grpc_url
            assert srv.web_url.startswith(f"http://127.0.0.1:{srv.web_port}/?url=")
            for port in (srv.grpc_port, srv.web_port):
                assert listening(port) and listening(port) <= LOOPBACK_HEX, (port,
                                                                             listening(port))
            assert not srv.exposed
            environ = Path(f"/proc/{srv.proc.pid}/environ").read_bytes().split(b"\0")
            assert b"CI=1" in environ  # Rerun's native analytics: "disabled on CI"
        finally:
            code = srv.stop()
    assert code is not None and not srv.alive()
    assert not listening(srv.grpc_port) and not listening(srv.web_port)


SCRIPT = textwrap.dedent("""
    import sys, time
    from telemetry.rerun_server import RerunServer
    s = RerunServer("web", grpc_port=0, web_port=0).start()
    print(s.proc.pid, s.grpc_port, flush=True)
    time.sleep(60)
""")


@pytest.mark.skipif(not os.path.exists("/usr/bin/setpriv"), reason="needs util-linux setpriv")
def test_server_dies_with_its_parent_even_on_sigkill():
    """A SIGKILLed supervisor cannot clean up: the kernel's parent-death signal does."""
    parent = subprocess.Popen([sys.executable, "-c", SCRIPT], stdout=subprocess.PIPE, text=True,
                              cwd=ROOT)
    try:
        pid, port = (int(x) for x in parent.stdout.readline().split())
        assert listening(port)
        parent.send_signal(signal.SIGKILL)
        parent.wait(timeout=10)
        # Budget 10 ± 0 s for SIGTERM and the server's shutdown (it takes ~0.1 s here).
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and listening(port):
            time.sleep(0.1)
        assert not listening(port), f"rerun server (pid {pid}) still listens on {port}"
    finally:
        if parent.poll() is None:
            parent.kill()


def test_serve_on_a_named_address_warns(monkeypatch, tmp_path):
    """serve:ADDR listens where the operator says, and says what that exposes. (Nothing is
    started: a test must not open a listener beyond loopback.)"""
    from bench.loop.view.rerun_session import SupervisorView

    def fake_start(self):
        self.grpc_port, self.web_port = 9876, 9090
        return self

    monkeypatch.setattr(RerunServer, "start", fake_start)
    lines = []
    view = SupervisorView("serve:0.0.0.0", "rid", tmp_path, log=lines.append)
    view._start_server()
    assert view.server.bind == "0.0.0.0" and view.server.exposed
    assert view.server.grpc_url == "rerun+http://127.0.0.1:9876/proxy"  # local clients
    assert any("warning" in m and "0.0.0.0" in m and "no authentication" in m for m in lines)
    quiet = []
    SupervisorView("serve", "rid", tmp_path, log=quiet.append)._start_server()
    assert not any("warning" in m for m in quiet)
    assert "connect:rerun+http://127.0.0.1:9876/proxy,save:" in view.child_modes()["plant"]
