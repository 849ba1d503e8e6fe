"""HIL, issue 19: the verdict stays true under load (whole ``edt-bench run`` runs on the test
bus; the pure parts are in test_verdict_under_load.py).

* a lock-step run with every core held busy by a CPU hog (``stress-ng --cpu``, or a pure-Python
  spinner per core when stress-ng is absent) is clean: exit 0, every integrity counter 0, no
  kernel drop, everything the nodes sent recorded;
* lock-step loses nothing even when the recorder stops for 3 s of wall time (SIGSTOP of the
  ``edt-bench run`` process, where the recorder thread lives) with a receive buffer that 3 s
  of lock-step traffic would overflow many times over: the plant waits for it
  (:mod:`bench.loop.backpressure`), the run is ok and the gate says it waited;
* a paced run whose recorder is starved the same way (its receive buffer the kernel's smallest,
  with the scenario's ``recorder_rcvbuf_bytes``, so that 3 s overflow it for sure) loses frames
  and says so: ``recording_incomplete``, exit 5, and zero foreign, forged, implausible or counter events.

The SIGSTOP is sent once the loop is under way: the test listens on the same bus and waits for
SIM_TIME of step :data:`STOP_AT_STEP`.
"""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

import wallclock
from hil_tests.conftest import bus_config_to_cli
from protocols.codec import Codec

ROOT = Path(__file__).resolve().parents[1]
STARTUP_S = wallclock.budget_s(120.0, "startup")
CHILD_ENV = dict(os.environ, EDT_STARTUP_TIMEOUT_S=f"{STARTUP_S:g}")
STOP_S = 3.0                      # how long the recorder is stopped [s of wall time]
STOP_AT_STEP = 20
VERDICT_KEYS = ("foreign_frames", "implausible", "bad_mac", "counter_anomalies")
ALL_KEYS = VERDICT_KEYS + ("lost_frames", "unjudged_after_loss")

pytestmark = pytest.mark.bus


@contextlib.contextmanager
def cpu_hog():
    """Every core held busy for the duration of the block: ``stress-ng --cpu N`` (Debian's
    stress-ng), else one pure-Python spinning process per core. Yields the hog's name."""
    n = os.cpu_count() or 2
    if shutil.which("stress-ng"):
        cmd, name = ["stress-ng", "--cpu", str(n), "--timeout", "600s", "--quiet"], "stress-ng"
        procs = [subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                  start_new_session=True)]
    else:
        name = "python spinner"
        procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"],
                                  start_new_session=True) for _ in range(n)]
    try:
        time.sleep(0.5)
        assert all(p.poll() is None for p in procs), f"the CPU hog ({name}) did not start"
        yield name
    finally:
        for p in procs:          # each hog its own session: its workers end with it
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGKILL)
            p.wait(timeout=30)


def start_run(tmp_path: Path, bus: dict, body: str, name: str) -> tuple[subprocess.Popen, Path]:
    scenario = tmp_path / f"{name}.toml"
    scenario.write_text('[environment]\nionosphere = "constant"\n[control]\nmode = "passive"\n'
                        + body)
    out = tmp_path / name
    proc = subprocess.Popen(
        [sys.executable, "-m", "bench.commands.run", "--scenario", str(scenario), "--out",
         str(out), "--json", "--rerun", "off", "--mavlink", "off", *bus_config_to_cli(bus)],
        cwd=ROOT, env=CHILD_ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return proc, out


def finish(proc: subprocess.Popen, budget_s: float) -> tuple[int, dict, str]:
    stdout, stderr = proc.communicate(timeout=2 * STARTUP_S + budget_s)
    lines = [ln for ln in stdout.splitlines() if ln.strip()]
    assert len(lines) == 1, f"rc {proc.returncode}; stdout {stdout!r}; stderr {stderr[-3000:]}"
    return proc.returncode, json.loads(lines[0]), stderr


def wait_for_step(bus: dict, step: int, proc: subprocess.Popen) -> None:
    """Listen on the run's bus until SIM_TIME of ``step`` (or later) goes by."""
    codec = Codec()
    sim_id = codec.frame_id("SIM_TIME")
    deadline = time.monotonic() + 2 * STARTUP_S
    with can.Bus(**bus) as listener:
        while time.monotonic() < deadline:
            assert proc.poll() is None, "the run ended before the recorder could be stopped"
            msg = listener.recv(timeout=0.5)
            if msg is not None and msg.arbitration_id == sim_id and \
                    codec.decode(msg).signals["STEP"] >= step:
                return
    pytest.fail(f"no SIM_TIME of step {step} within {2 * STARTUP_S:g} s")


def starve(proc: subprocess.Popen, seconds: float) -> None:
    """SIGSTOP the ``edt-bench run`` process (the recorder's thread with it) for ``seconds``."""
    os.kill(proc.pid, signal.SIGSTOP)
    try:
        time.sleep(seconds)
    finally:
        os.kill(proc.pid, signal.SIGCONT)


def run_with_recorder_stopped(tmp_path: Path, bus: dict, body: str, name: str,
                              budget_s: float) -> tuple[int, dict, str, Path]:
    """start_run, the recorder stopped for STOP_S at step STOP_AT_STEP (starve), finish: the
    exit code, summary, stderr and run folder."""
    proc, out = start_run(tmp_path, bus, body, name)
    try:
        wait_for_step(bus, STOP_AT_STEP, proc)
        starve(proc, STOP_S)
    finally:
        rc, s, err = finish(proc, budget_s)
    return rc, s, err, out


def totals(bi: dict, keys=ALL_KEYS) -> dict:
    return {k: bi[k]["total"] for k in keys}


def test_lockstep_under_a_cpu_hog_is_clean(tmp_path, bus_config):
    with cpu_hog() as hog:
        proc, out = start_run(tmp_path, bus_config, '[run]\nduration_s = 150\nspeed = '
                              '"lockstep"\n', "hog")
        rc, s, err = finish(proc, 300.0)
    bi = s["bus_integrity"]
    assert rc == 0 and s["ok"] and s["verdict"] == "ok", (hog, s["verdict"], bi, err[-2000:])
    assert totals(bi) == dict.fromkeys(ALL_KEYS, 0), (hog, bi)
    assert set(bi["os_drops"].values()) <= {0}, bi["os_drops"]
    assert not bi["recording_incomplete"] and bi["time_faults"] == 0
    for name, f in s["frames"].items():
        assert f["recorded"] == f["sent"], (hog, name, f)


def test_lockstep_loses_nothing_while_the_recorder_is_stopped(tmp_path, bus_config):
    # a small buffer (the kernel doubles it, to at most twice net.core.rmem_max: 400-500 frames
    # or datagrams with their overhead):
    # it holds the gate's lag (LAG_STEPS + 2 = 10 steps, ~200 frames), not 3 s of lock-step
    # traffic (~80 steps/s here, ~4000 frames): without the gate the stop overflows it
    rc, s, err, out = run_with_recorder_stopped(
        tmp_path, bus_config, '[run]\nduration_s = 400\nspeed = "lockstep"\n'
        'recorder_rcvbuf_bytes = 262144\n', "stopped", 300.0)
    bi = s["bus_integrity"]
    assert rc == 0 and s["verdict"] == "ok", (s["verdict"], bi, err[-2000:])
    assert bi["os_drops"]["recorder"] == 0 and totals(bi) == dict.fromkeys(ALL_KEYS, 0), bi
    for name, f in s["frames"].items():
        assert f["recorded"] == f["sent"], (name, f)
    gate = s["recorder_gate"]
    assert gate == json.loads((out / "plant_stats.json").read_text())["recorder_gate"]
    # the plant waited for the stopped recorder (most of the 3 s in one step), never gave up
    assert gate["timeouts"] == 0 and gate["max_wait_s"] >= 0.5 * STOP_S, gate


def test_a_starved_recorder_in_a_paced_run_is_recording_incomplete_not_an_attack(
        tmp_path, bus_config):
    # the kernel's smallest buffer (a few frames): the 3 s stop overflows it at any pace the
    # machine keeps (a slow guest runs "10x" nearer 1x); it may lose frames without the stop too
    rc, s, err, out = run_with_recorder_stopped(
        tmp_path, bus_config, '[run]\nduration_s = 150\nspeed = 10\n'
        'recorder_rcvbuf_bytes = 1024\n', "starved", 150 / 10 + 60.0)
    bi = s["bus_integrity"]
    assert s["completed"] and not s["ok"], (s["verdict"], bi, err[-2000:])
    # zero implausible frames holds for a bus that carried every frame the plant sent: with the
    # link down (another test's bus_down in this namespace, the 3-worker run of 03:10 UTC) whole
    # steps never reach the wire, and edt-fsw rightly refuses the SIM_TIMEs after the gap
    plant = json.loads((out / "plant_stats.json").read_text())
    assert plant["send_errors"] == 0, ("the plant's sends failed: the bus itself was down",
                                       plant["send_errors"], err[-2000:])
    assert bi["os_drops"]["recorder"] > 0, bi["os_drops"]
    assert totals(bi, VERDICT_KEYS) == dict.fromkeys(VERDICT_KEYS, 0), bi
    assert bi["clean"] and bi["recording_incomplete"] and bi["time_faults"] == 0
    assert rc == 5 and s["verdict"] == "recording_incomplete", (rc, s["verdict"])
    assert s["recorder_gate"] is None              # paced: no gate, the wall clock's pace
    # the plant and edt-fsw lost nothing: only the recorder's view has the hole
    for who in ("plant", "edt_fsw"):
        assert bi["os_drops"][who] == 0, bi["os_drops"]
    missing = sum(f["sent"] - f["recorded"] for f in s["frames"].values())
    assert missing > 0
