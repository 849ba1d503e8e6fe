"""The supervisor-side machinery of the faults, without a closed loop: a child's output through a
full disk, the storage bookkeeping, the watcher's simulation clock, the link guard."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from bench.errors import BenchError
from bench.faults.link import Link, own_netns
from bench.faults.process import ProcessFaults
from bench.faults.spec import make
from bench.faults.storage import not_recorded, trim_to_last_line
from bench.loop.child_output import LogPump


def _child(pump: LogPump, code: str) -> int:
    p = subprocess.Popen([sys.executable, "-c", code], stdout=pump.fd, stderr=subprocess.STDOUT)
    pump.started()
    rc = p.wait(timeout=30)
    pump.close()
    return rc


def test_log_pump_copies_a_childs_output_and_keeps_its_tail(tmp_path):
    pump = LogPump(tmp_path / "x.stderr")
    assert _child(pump, "import sys\nfor i in range(100): print('line', i, file=sys.stderr)") == 0
    text = (tmp_path / "x.stderr").read_text().splitlines()
    assert text[0] == "line 0" and text[-1] == "line 99" and len(text) == 100
    assert pump.last_lines(2) == "line 98\nline 99" and pump.error is None


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full (Linux)")
def test_log_pump_on_a_full_disk_the_child_never_notices(tmp_path):
    """Writes to /dev/full fail with ENOSPC, like a full file system: the child's prints all
    succeed (it exits 0), the pump counts what it could not write and keeps the tail."""
    pump = LogPump(Path("/dev/full"))
    rc = _child(pump, "for i in range(2000): print('x' * 60, i)")
    assert rc == 0
    assert pump.error and "space" in pump.error.lower()
    assert pump.lost_bytes > 2000 * 60 and pump.last_lines(1).endswith(" 1999")


def test_trim_to_last_line_and_not_recorded(tmp_path):
    log = tmp_path / "bus.log"
    log.write_bytes(b"(1.0) udp0 101#00 R\n(2.0) udp0 10")          # half a line at the end
    assert trim_to_last_line(log) == len(b"(2.0) udp0 10")
    assert log.read_bytes() == b"(1.0) udp0 101#00 R\n"
    (tmp_path / "config.json").write_text("{}")
    rec = {"log_error": "No space left on device", "frames_not_logged": 7,
           "log_error_at_s": 12.0}
    got = not_recorded(tmp_path, rec, {"plant.stderr": "No space left on device",
                                       "fsw.stderr": None}, {"plant": 0, "fsw": -9})
    assert got["bus.log"].startswith("7 frames not logged from sim t = 12 s")
    assert got["truth.npz"] == got["plant_stats.json"] == "not written"
    assert "fsw_stats.json" not in got          # edt-fsw was killed: the crash tells it
    assert got["plant.stderr"].startswith("incomplete")
    assert not_recorded(tmp_path, {}, {}, {"plant": -9, "fsw": -9}) == {}


class _Rec:
    last_step = -1


def test_watcher_clock_unwraps_the_16_bit_step():
    pf = ProcessFaults([], children=None, step_s=1.0)
    rec = _Rec()
    assert pf.sim_time_s(rec) == -1.0
    seen = []
    for k in list(range(65530, 65536)) + list(range(0, 5)):
        rec.last_step = k
        seen.append(pf.sim_time_s(rec))
    assert seen == [float(k) for k in range(65530, 65541)]


def test_link_fault_refuses_the_machines_loopback():
    """bus_down on udp_host needs a loopback-only namespace of the bench's own; the test
    process (here, outside one) is refused before anything is touched."""
    if own_netns():
        pytest.skip("this test process runs in a namespace of its own (make test-bus-udp)")
    import os
    if os.geteuid() != 0:
        with pytest.raises(BenchError, match="needs root"):
            Link.for_bus({"interface": "udp_host"})
        return
    with pytest.raises(BenchError, match="never the machine's"):
        Link.for_bus({"interface": "udp_host", "channel": "239.255.1.1"})
    with pytest.raises(BenchError, match="supported on socketcan and udp_host"):
        Link.for_bus({"interface": "virtual"})


def test_extra_wall_time_of_the_faults():
    pf = ProcessFaults([make("plant_stall", 10, 4), make("fsw_crash_restart", 20, 5),
                        make("tam_stuck", 30, 10)], children=None, step_s=1.0)
    assert [a.inj.name for a in pf.actions] == ["plant_stall", "fsw_crash_restart"]
    assert pf.extra_wall_s() == 4.0 + 120.0


def test_recorder_listens_past_a_receive_error(tmp_path):
    """A link going down (SocketCAN reports ENETDOWN once to every open socket) is counted;
    the recorder keeps listening and takes the frames after it (fault bus_down)."""
    import time

    import can

    from bench.loop.recorder.node import Recorder
    from protocols.codec import Codec

    from protocols.secoc import new_key

    class FlakyBus:
        """A bus whose second receive fails, then delivers two frames, then is quiet."""

        def __init__(self, *msgs):
            self.calls, self.msgs = 0, list(msgs)

        def recv(self, timeout=None):
            self.calls += 1
            if self.calls == 2:
                raise can.CanOperationError("Error receiving: Network is down [Error Code 100]")
            if self.calls >= 3 and self.msgs:
                return self.msgs.pop(0)
            time.sleep(0.01)
            return None

    key = new_key()
    plant = Codec(key=key)
    msg = plant.encode("SIM_TIME", SIM_TIME_MS=0, STEP=0)
    rec = Recorder(FlakyBus(msg, plant.crypto_pdu(msg, 0)), tmp_path / "bus.log",
                   channel="vcan0", key=key).start()
    deadline = time.monotonic() + 5.0
    while rec.frames_seen < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    stats = rec.stop()
    assert stats["error"] is None and stats["recv_errors"] == 1, stats
    assert rec.frames_seen == 2 and rec.last_step == 0          # SIM_TIME and its PLANT_AUTH


class _FakeChildren:
    """A :class:`bench.faults.children.Children` that only records what it is asked."""

    def __init__(self, tmp_path):
        self.run_dir, self.env, self.bus_cfg = tmp_path, {}, {"interface": "udp_host"}
        self.calls, self.events, self._pid = [], [], 100

    def kill(self, name):
        self.calls.append(("kill", name))
        return self._pid

    def stop(self, name):
        self.calls.append(("stop", name))

    def cont(self, name):
        self.calls.append(("cont", name))

    def respawn(self, name):
        self.calls.append(("respawn", name))
        self._pid += 1
        return self._pid

    def event(self, text):
        self.events.append(text)


def test_process_faults_act_through_the_children_interface_only(tmp_path):
    """Kill, restart, stop and continue by name, in sim time (hang) or wall time (stall);
    a killed pid is not a crash, the restarted one is."""
    kids = _FakeChildren(tmp_path)
    pf = ProcessFaults([make("fsw_crash_restart", 20, 5), make("fsw_hang", 40, 3),
                        make("plant_stall", 60, 2)], children=kids, step_s=1.0)
    for t_s, wall in [(19, 0.0), (20, 0.1), (24, 0.2), (25, 0.3), (40, 0.4), (43, 0.5),
                      (60, 1.0), (60, 2.5), (61, 3.5)]:
        for action in pf.actions:
            action.poll(float(t_s), wall)
    assert kids.calls == [("kill", "fsw"), ("respawn", "fsw"), ("stop", "fsw"), ("cont", "fsw"),
                          ("stop", "plant"), ("cont", "plant")]
    assert pf.killed(100) and not pf.killed(101)
    reports = {r["name"]: r for r in pf.reports()}
    assert reports["fsw_crash_restart"]["at_s"] == 20 and reports["fsw_crash_restart"]["end_s"] == 25
    assert reports["fsw_hang"]["at_s"] == 40 and reports["fsw_hang"]["end_s"] == 43
    assert reports["plant_stall"]["wall_s"] == 2.5 and reports["plant_stall"]["end_s"] == 61
    assert any("pid 101" in e for e in kids.events)


def test_the_faults_never_see_the_supervisor():
    """bench.faults reaches the run only through bench.faults.children.Children."""
    root = Path(__file__).resolve().parents[1] / "bench" / "faults"
    for path in root.glob("*.py"):
        text = path.read_text()
        for banned in (".sup.", "procs[", "Supervisor", "child_env"):
            assert banned not in text, f"{path.name} uses {banned!r}"
