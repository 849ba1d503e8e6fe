"""edt-fsw as a process on the test bus: frames in, commands and state out, clean exits.

The test plays the plant: per step k it sends TAM_SC, TAM_TETHER, EDT_HK, SIM_TIME (encoded
with protocols.codec) for a known tether libration (the flight model from alpha = 2 deg,
beta = 5 deg) in a synthetic rotating field, and reads EDT_SWITCH_CMD / FSW_STATE_* back.
"""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest

from firmware_sim import ekf, model
from firmware_sim.config import FSWConfig
from protocols.codec import Codec
from protocols.receiver import Receiver

from hil_tests.fsw_proc import FswProc, send_secured
import wallclock

ROOT = Path(__file__).resolve().parents[1]
W0 = FSWConfig().omega0_resolved_rad_s
# edt-fsw start-up (Python + numpy + numba + cache load): ~1 s on the host; generous so a loaded
# CI host does not fail it either, and times the vcan stage's measured slowdown (wallclock.py).
STARTUP_S = wallclock.budget_s(60.0, "startup")
STEP_S = wallclock.budget_s(5.0, "roundtrip")


def field_orb_t(t_s):
    u = 0.7 + W0 * t_s
    i = math.radians(65)
    return 2.5e-5 * np.array([-2 * math.sin(i) * math.sin(u), math.sin(i) * math.cos(u),
                              -math.cos(i)])


def _take(f, answers, states, health):
    """File one received frame by the step it answers (the FSW sends EDT_SWITCH_CMD, then the
    estimate frames, then FSW_HEALTH of the same step)."""
    if f.name == "EDT_SWITCH_CMD":
        answers[f.signals["STEP"]] = f.signals
        states["last"] = f.signals["STEP"]
    elif f.name == "FSW_STATE_ANG":
        states[states["last"]] = (f.signals["ALPHA"], f.signals["BETA"])
    elif f.name == "FSW_HEALTH":
        health[f.signals["STEP"]] = f.signals


@pytest.mark.bus
def test_edt_fsw_answers_every_step_and_estimates_the_attitude(bus_config, tmp_path, key_file,
                                                              run_key):
    proc = FswProc(bus_config, key_file, tmp_path / "stats.json")
    codec = Codec(key=run_key)
    rx = Receiver(codec)   # the commands' MACs are checked with STEP = k as freshness
    try:
        assert proc.ready.wait(STARTUP_S), "edt-fsw did not start:\n" + "".join(proc.lines)
        bus = can.Bus(**bus_config)
        time.sleep(0.3)        # udp_host: let the group joins settle (no handshake exists)
        cfg = FSWConfig()
        p = model.make_params(W0, cfg.inertia_kg_m2, cfg.d_ed_m, 1000.0, 0.0)
        x = np.array([math.radians(2), math.radians(5), 0.0, 0.0])
        rng = np.random.default_rng(0)
        answers, states, health = {}, {}, {}
        n_steps = 80
        for k in range(n_steps):
            b = field_orb_t(k)
            sc = b * 1e9 + rng.normal(0, 50, 3)
            tet = ekf.rts(x[0], x[1]) @ b * 1e9 + rng.normal(0, 50, 3)
            send_secured(bus, codec, codec.encode("TAM_SC", BX=sc[0], BY=sc[1], BZ=sc[2],
                                                  STATUS="VALID"), k)
            # The PDU is made by the producer before the wire (and after TAM_SC's, so that
            # PLANT_AUTH's counter runs in the order sent, as the candump check expects).
            tet_msg = codec.encode("TAM_TETHER", BX=tet[0], BY=tet[1], BZ=tet[2], STATUS="VALID")
            tet_pdu = codec.crypto_pdu(tet_msg, k)
            if k == 40:
                tet_msg.data[7] ^= 0x5A            # corrupt the CRC: rejected, predict only
            bus.send(tet_msg)
            bus.send(tet_pdu)
            send_secured(bus, codec, codec.encode("EDT_HK", CURRENT=0.0, SWITCH_STATE=1,
                                                  WATCHDOG=0, CATHODE="NOMINAL",
                                                  DEPLOYED_LEN=2400.0), k)
            send_secured(bus, codec, codec.encode("SIM_TIME", SIM_TIME_MS=1000 * k, STEP=k), k)
            deadline = time.monotonic() + (STARTUP_S if k == 0 else STEP_S)   # 1st cycle: numba
            while k not in answers and time.monotonic() < deadline:
                f = rx.feed(bus.recv(timeout=0.2))
                if f is None:
                    continue
                _take(f, answers, states, health)
            assert k in answers, f"no EDT_SWITCH_CMD for step {k}:\n" + "".join(proc.lines)
            x = model.rk4_propagate(x, p, b, 0.005, 200)
        # let the last state frames arrive
        t_end = time.monotonic() + 1.0
        while time.monotonic() < t_end:
            f = rx.feed(bus.recv(timeout=0.1))
            if f is not None:
                _take(f, answers, states, health)
        proc.p.send_signal(signal.SIGUSR1)
        t_end = time.monotonic() + 10
        while not proc.stats.exists() and time.monotonic() < t_end:
            time.sleep(0.1)
        mid = json.loads(proc.stats.read_text())
        assert mid["final"] is False and mid["cycles"] == n_steps
        rc = proc.stop()
        bus.shutdown()
    finally:
        if proc.p.poll() is None:
            proc.p.kill()
    assert rc == 0, "".join(proc.lines)
    # every command answers its own step; until the estimate converged (~30 samples on this
    # case, test_fsw_step.py) the law holds its safe state, closed, with reason ACQUIRING and
    # no estimate goes out: FSW_STATE_ANG only with CONVERGED = 1 in the same step's health
    assert sorted(answers) == list(range(n_steps))
    assert all(answers[k]["REASON"] == 6 and answers[k]["SWITCH_CMD"] == 1 for k in range(5))
    assert all(answers[k]["REASON"] not in (4, 6) for k in range(60, n_steps))
    assert all(health[k]["CONVERGED"] == 0 and health[k]["V_TILDE"] == 0 for k in range(5))
    assert all(health[k]["CONVERGED"] == 1 for k in range(60, n_steps))
    assert sorted(health) == list(range(n_steps))
    states.pop("last")
    for k, h in health.items():
        assert (k in states) == (h["CONVERGED"] == 1), k
    # estimate of the last step against the truth before the last propagation: the filter
    # converges in < 60 samples on this case (test_ekf); 0.3 deg covers the 1e-6 rad wire LSB,
    # the 2 nT TAM LSB and the 50 nT noise (~0.1 deg per sample before filtering)
    alpha, beta = states[n_steps - 1]
    # the truth at the last sampled step
    x_t = np.array([math.radians(2), math.radians(5), 0.0, 0.0])
    for k in range(n_steps - 1):
        x_t = model.rk4_propagate(x_t, p, field_orb_t(k), 0.005, 200)
    assert abs(math.degrees(alpha - x_t[0])) < 0.3
    assert abs(math.degrees(beta - x_t[1])) < 0.3
    final = json.loads(proc.stats.read_text())
    assert final["final"] is True and final["cycles"] == n_steps
    assert final["receiver"]["rejects"]["bad_crc"] >= 1
    lat = final["latency"]
    assert lat["compute"]["count"] == n_steps
    # generous bound on a shared 2-core machine (the real figure: bench/perf/fsw_cycle.py)
    assert lat["compute"]["p50_us"] < 20_000
    assert any("cycles" in line and "p99" in line for line in proc.lines)


@pytest.mark.bus
def test_edt_fsw_exits_cleanly_when_idle(bus_config, tmp_path, key_file):
    proc = FswProc(bus_config, key_file, tmp_path / "stats.json", "--exit-after-idle", "1.5")
    try:
        assert proc.ready.wait(STARTUP_S), "".join(proc.lines)
        rc = proc.p.wait(30)
    finally:
        if proc.p.poll() is None:
            proc.p.kill()
    assert rc == 0
    rep = json.loads(proc.stats.read_text())
    assert rep["cycles"] == 0 and rep["final"] is True


def test_bad_config_is_an_error_message_not_a_traceback(tmp_path, key_file):
    toml = tmp_path / "bad.toml"
    toml.write_text('[fsw]\nmode = "sometimes"\n')
    out = subprocess.run([sys.executable, "-m", "firmware_sim.process", "-i", "virtual",
                          "--key-file", str(key_file), "--config", str(toml)], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    assert out.stderr.startswith("error: ") and "mode must be passive" in out.stderr
    assert "Traceback" not in out.stderr


def test_node_cycle_on_a_virtual_bus(run_key):
    """The node in-process (no subprocess): frames -> one cycle -> the frames out; the
    command's MAC is made with the full step it answers (70001 > 2**16) as freshness."""
    from firmware_sim.cycle import FlightSoftware
    from firmware_sim.node import FswNode
    from firmware_sim.shell import FswGuard, deliver
    chan = f"fsw-node-{os.getpid()}"
    a = can.Bus(interface="virtual", channel=chan)
    b = can.Bus(interface="virtual", channel=chan)
    codec = Codec(key=run_key)
    node = FswNode(FlightSoftware(), codec, a)
    guard = FswGuard(1000.0, codec)
    rx_in = Receiver(codec, check=guard.check, defer=guard.defer)
    rx_out = Receiver(Codec(key=run_key), freshness=lambda f: 70001)
    plant = Codec(key=run_key)
    for m in (plant.encode("TAM_SC", BX=20000, BY=1000, BZ=-20000, STATUS="VALID"),
              plant.encode("TAM_TETHER", BX=20000, BY=1000, BZ=-20000, STATUS="SATURATED"),
              plant.encode("EDT_HK", CURRENT=80.0, SWITCH_STATE=1, WATCHDOG=0, CATHODE=1,
                           DEPLOYED_LEN=2400.0),
              plant.encode("SIM_TIME", SIM_TIME_MS=70001000, STEP=70001)):
        for msg in (m, plant.crypto_pdu(m, 70001)):
            deliver(node, guard, rx_in, rx_in.feed(msg), time.perf_counter_ns())
    got, frames, order = {}, {}, []
    while (m := b.recv(timeout=0.2)) is not None:
        f = rx_out.feed(m)
        got[f.name] = f.signals
        frames[f.name] = f
        order.append(f)
    a.shutdown()
    b.shutdown()
    # not converged: the command, the parameters and the health (each secured one followed
    # by its FSW_AUTH), no estimate
    assert [f.name for f in order] == ["EDT_SWITCH_CMD", "FSW_PARAMS", "FSW_AUTH",
                                       "FSW_HEALTH", "FSW_AUTH"]
    assert rx_out.codec.verify_pdu(order[2], frames["FSW_PARAMS"], 70001)
    assert rx_out.codec.verify_pdu(order[4], frames["FSW_HEALTH"], 70001)
    # the defaults the law uses (active, Vtilde 0.1, 0 W, no override)
    assert got["FSW_PARAMS"] == pytest.approx({"VT_TH": 0.1, "P_TH": 0.0, "MODE": 1,
                                               "GND_OVR": -1, "STEP": 70001 % 65536})
    assert rx_out.rejects["bad_mac"] == 0
    assert got["EDT_SWITCH_CMD"]["STEP"] == 70001 % 65536
    assert got["EDT_SWITCH_CMD"]["REASON"] == 6           # no update yet: ACQUIRING
    assert got["FSW_HEALTH"]["CONVERGED"] == 0
    assert node.status_rejects == 1                        # the SATURATED tether TAM
    assert node.fsw.updates == 0
    assert node.fsw.state["i_mean_a"][0] == pytest.approx(0.08 * 0.6)


@pytest.mark.parametrize("mode, text", [(None, "needs the run's key"),
                                         (0o644, "can be read by others"),
                                         ("short", "must hold 64 hex digits")])
def test_edt_fsw_refuses_to_run_without_a_usable_key(tmp_path, mode, text):
    args = [sys.executable, "-m", "firmware_sim.process", "-i", "virtual"]
    if mode is not None:
        key = tmp_path / "k"
        key.write_text("abcd\n" if mode == "short" else "00" * 32 + "\n")
        key.chmod(0o600 if mode == "short" else mode)
        args += ["--key-file", str(key)]
    env = {k: v for k, v in os.environ.items() if k != "EDT_KEY_FILE"}
    out = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=120, env=env)
    assert out.returncode == 2 and out.stderr.startswith("error: ") and text in out.stderr
    assert "Traceback" not in out.stderr


class _DeadBus:
    """A bus whose receive always fails (cable pulled, interface down)."""

    channel_info = "dead"

    def __init__(self):
        self.sent = 0

    def recv(self, timeout=None):
        raise can.CanOperationError("interface down")

    def send(self, msg):
        raise can.CanOperationError("interface down")

    def shutdown(self):
        pass


def test_dead_bus_exits_3_with_a_message(monkeypatch, tmp_path, capsys, key_file):
    import protocols.bus
    from firmware_sim import process
    monkeypatch.setattr(protocols.bus, "open_bus", lambda args: (_DeadBus(), "bus: fake"))
    rc = process.main(["-i", "virtual", "--max-bus-errors", "3", "--key-file", str(key_file),
                       "--stats-file", str(tmp_path / "s.json")])
    err = capsys.readouterr().err
    assert rc == 3
    assert "error: the CAN bus failed 3 times in a row" in err
    assert json.loads((tmp_path / "s.json").read_text())["final"] is True


def test_send_errors_are_counted_not_fatal(run_key):
    from firmware_sim.cycle import FlightSoftware
    from firmware_sim.node import FswNode
    codec = Codec(key=run_key)
    node = FswNode(FlightSoftware(), codec, _DeadBus())
    node.on_frame(Receiver(codec).feed(codec.encode("SIM_TIME", SIM_TIME_MS=0, STEP=0)),
                  time.perf_counter_ns())
    # command, parameters and health, each of the last two with its FSW_AUTH (not converged)
    assert node.cycles == 1 and node.send_errors == 5


def test_repeated_sim_time_is_answered_without_a_second_update(run_key):
    """The plant re-sends SIM_TIME(STEP = 0) until edt-fsw answers: each copy gets an answer,
    the filter sees the sample once."""
    from firmware_sim.cycle import FlightSoftware
    from firmware_sim.node import FswNode
    chan = f"fsw-dup-{os.getpid()}"
    a, b = can.Bus(interface="virtual", channel=chan), can.Bus(interface="virtual", channel=chan)
    codec = Codec(key=run_key)
    node = FswNode(FlightSoftware(), codec, a)
    rx = Receiver(codec)
    for _ in range(3):
        for m in (codec.encode("TAM_SC", BX=20000, BY=1000, BZ=-20000, STATUS="VALID"),
                  codec.encode("TAM_TETHER", BX=20000, BY=1000, BZ=-20000, STATUS="VALID"),
                  codec.encode("SIM_TIME", SIM_TIME_MS=0, STEP=0)):
            node.on_frame(rx.feed(m), time.perf_counter_ns())
    cmds = []
    while (m := b.recv(timeout=0.2)) is not None:
        if m.arbitration_id == codec.frame_id("EDT_SWITCH_CMD"):
            cmds.append(m)
    a.shutdown()
    b.shutdown()
    assert len(cmds) == 3 and node.duplicates == 2
    assert node.fsw.updates == 1 and node.fsw.time_faults == 0
