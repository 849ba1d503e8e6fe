"""HIL: a ground station commands the running bench over signed MAVLink 2.

``edt-bench run`` (passive scenario, paced) with its ground link pointed at a pymavlink ground
station in this test, on 127.0.0.1. The station lists and sets parameters and overrides the
tether switch (DO_SET_RELAY relay 0 = open); before that it sends the same commands unsigned
and signed with a wrong key. Outcomes checked after the run, from the recording:

* the wrongly signed and unsigned commands changed nothing (no GND_CMD on the bus before the
  genuine ones, the switch closed) and are counted in ``summary.json``'s ``mavlink``;
* each genuine command crossed the bus as one GND_CMD frame, edt-fsw applied it
  (``fsw_stats.json``) and answered with reason GROUND; the plant's EDT_HK shows the switch
  open within two steps of the GND_CMD;
* the station's PARAM_VALUE with the new value and its COMMAND_ACK ACCEPTED (after an
  IN_PROGRESS) came only after edt-fsw's FSW_PARAMS showed the value (and its FSW_AUTH was on
  the bus), never on the relay alone;
* while the run was up, no socket of its processes was bound to anything but loopback (or
  the run's own host-only bus group).

A second run kills edt-fsw (the supervisor's ``fsw_crash_restart`` fault) and checks what the
station is told while it is dead (the unchanged value, ACK FAILED, counted ``not_applied``)
and after a new one started (its own values, then the ground's it was sent again). A third
spoofs FSW_PARAMS (``edt-bench inject``, no key) while the station reads the table: nothing
it reads changes, and every forgery is counted.
"""
from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest

import wallclock

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from hil_tests.conftest import bus_config_to_cli  # noqa: E402
from hil_tests.sockets import bound_sockets, descendants, exposed, stop_run  # noqa: E402
from protocols.codec import Codec  # noqa: E402
from protocols.secoc import new_key, write_key_file  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
# 120 s of simulation at 10x, 12 s of wall while the station works (about 5 s of it).
DURATION_S, SPEED = 120, 10
STARTUP_S = wallclock.budget_s(90.0, "startup")
#: Wait for an answer [s of wall]: a step is 0.1 s here (times the vcan stage's round-trip
#: slowdown, wallclock.py).
ANSWER_S = wallclock.budget_s(5.0, "roundtrip")
CHILD_ENV = dict(os.environ, EDT_STARTUP_TIMEOUT_S=f"{STARTUP_S:g}")
M = mavutil.mavlink


def start_run(tmp_path: Path, bus: dict, gcs_port: int, key_file: Path, name: str,
              extra: str = "", duration_s: float = DURATION_S):
    scenario = tmp_path / f"{name}.toml"
    scenario.write_text('[environment]\nionosphere = "constant"\n[control]\nmode = "passive"\n'
                        f'[run]\nduration_s = {duration_s}\nspeed = {SPEED}\n{extra}')
    out = tmp_path / name
    proc = subprocess.Popen(
        [sys.executable, "-m", "bench.commands.run", "--scenario", str(scenario), "--out",
         str(out), "--json", "--rerun", "off", "--mavlink", f"127.0.0.1:{gcs_port}",
         "--mavlink-key", str(key_file), *bus_config_to_cli(bus)],
        cwd=ROOT, env=CHILD_ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return proc, out


def finish(proc, duration_s: float = DURATION_S, codes=(0,)) -> dict:
    stdout, stderr = proc.communicate(timeout=STARTUP_S + 4 * duration_s / SPEED)
    assert proc.returncode in codes, stderr[-3000:]
    return json.loads(stdout)


def recorded(out: Path) -> list:
    """bus.log decoded: (frame, full step of the last SIM_TIME before it)."""
    codec, step, frames = Codec(), -1, []
    for msg in can.LogReader(str(out / "bus.log")):
        f = codec.decode(msg)
        if f.name == "SIM_TIME":
            step = f.signals["SIM_TIME_MS"] // 1000
        frames.append((f, step))
    return frames


def hk_steps_after(frames, index: int) -> list[tuple[int, int]]:
    """(step, SWITCH_STATE) of each EDT_HK after ``frames[index]`` (EDT_HK precedes its
    SIM_TIME: its step is the last SIM_TIME's + 1)."""
    return [(k + 1, f.signals["SWITCH_STATE"]) for f, k in frames[index + 1:]
            if f.name == "EDT_HK"]


def wait_for(gcs, kind: str, timeout_s: float, test=lambda m: True):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = gcs.recv_match(type=kind, blocking=True, timeout=0.2)
        if msg is not None and test(msg):
            return msg
    return None


def final_ack(gcs, timeout_s: float):
    """The COMMAND_ACK after IN_PROGRESS: (the IN_PROGRESS one, the final one, its time)."""
    first = wait_for(gcs, "COMMAND_ACK", timeout_s)
    assert first is not None and first.result == M.MAV_RESULT_IN_PROGRESS, first
    final = wait_for(gcs, "COMMAND_ACK", timeout_s,
                     lambda m: m.result != M.MAV_RESULT_IN_PROGRESS)
    return first, final, time.time()


def first_report(frames, start: int, test):
    """(index, frame) of the first FSW_PARAMS after ``frames[start]`` that passes ``test``."""
    return next((i, f) for i, (f, _k) in enumerate(frames)
                if i > start and f.name == "FSW_PARAMS" and test(f.signals))


def read_params(gcs) -> dict:
    gcs.mav.param_request_list_send(1, 1)
    values, deadline = {}, time.monotonic() + ANSWER_S
    while len(values) < 4 and time.monotonic() < deadline:
        msg = wait_for(gcs, "PARAM_VALUE", 0.5)
        if msg is not None:
            values[msg.param_id] = round(msg.param_value, 6)
    return values


@pytest.mark.bus
def test_a_pymavlink_ground_station_commands_the_bench(tmp_path, bus_config):
    key = new_key()
    key_file = tmp_path / "mav.key"
    write_key_file(key_file, key)
    gcs = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, dialect="common")
    proc, out = start_run(tmp_path, bus_config, gcs.port.getsockname()[1], key_file, "gcs")
    try:
        assert wait_for(gcs, "HEARTBEAT", STARTUP_S) is not None, "no heartbeat"
        gcs.setup_signing(key, sign_outgoing=True)
        assert wait_for(gcs, "NAMED_VALUE_FLOAT", STARTUP_S,
                        lambda m: m.name == "sim_t_s" and m.value >= 2) is not None
        socks = bound_sockets(descendants(proc.pid))
        exposed_now = exposed(socks, bus_config["channel"])
        assert read_params(gcs) == {"EDT_GND_OVR": -1.0, "EDT_MODE": 0.0, "EDT_VT_TH": 0.1,
                                    "EDT_P_TH": 0.0}
        # forged: signed with another key, then unsigned
        for forged_key in (new_key(), None):
            if forged_key is None:
                gcs.disable_signing()
            else:
                gcs.setup_signing(forged_key, sign_outgoing=True)
            gcs.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_RELAY, 0, 0, 0, 0, 0, 0, 0, 0)
            gcs.mav.param_set_send(1, 1, b"EDT_MODE", 2, M.MAV_PARAM_TYPE_REAL32)
        time.sleep(10.0 / SPEED)                       # 10 steps: nothing may happen
        gcs.setup_signing(key, sign_outgoing=True)
        gcs.mav.param_set_send(1, 1, b"EDT_VT_TH", 0.2, M.MAV_PARAM_TYPE_REAL32)
        pv = wait_for(gcs, "PARAM_VALUE", ANSWER_S, lambda m: m.param_id == "EDT_VT_TH")
        t_pv = time.time()
        assert pv is not None and pv.param_value == pytest.approx(0.2)
        gcs.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_RELAY, 0, 0, 0, 0, 0, 0, 0, 0)
        _first, ack, t_ack = final_ack(gcs, ANSWER_S)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        relay = wait_for(gcs, "RELAY_STATUS", ANSWER_S, lambda m: m.on == 0)
        assert relay is not None, "the telemetry never showed the switch open"
        summary = finish(proc)
    finally:
        stop_run(proc)
        gcs.close()
    assert exposed_now == [], exposed_now
    # not vacuous: the supervisor holds the MAVLink socket on 127.0.0.1, and on udp_host the
    # supervisor, the plant and edt-fsw each hold bus sockets (SocketCAN ones are not IP)
    assert any(s.pid == proc.pid and str(s.address) == "127.0.0.1" for s in socks), socks
    if bus_config["interface"] == "udp_host":
        assert len({s.pid for s in socks}) >= 3, socks
    assert summary["ok"] and summary["bus_integrity"]["clean"]
    mav = summary["mavlink"]
    assert mav["signed"] and mav["bound"] == "127.0.0.1"
    assert (mav["rejected"]["bad_signature"], mav["rejected"]["unsigned"]) == (2, 2)
    assert mav["rejected"]["total"] == 4 and mav["accepted"] == 3   # list, set, relay
    assert mav["applied"] == 2 and mav["rejected"]["not_applied"] == 0
    assert mav["gnd_node"]["fsw_reported"] and mav["gnd_node"]["awaiting"] == 0
    frames = recorded(out)
    gnd, seen = [], set()
    for i, (f, k) in enumerate(frames):
        if f.name == "GND_CMD":
            cmd = (f.signals["PARAM"], f.signals["VALUE"])
            # a value sent again (edt-fsw silent for >= 4 steps on a loaded host) is no new
            # command: counted as resent
            if cmd not in seen:
                gnd.append((i, f, k))
            seen.add(cmd)
    assert len([1 for f, _k in frames if f.name == "GND_CMD"]) == \
        len(gnd) + summary["mavlink"]["gnd_node"]["resent"]
    assert [(f.signals["PARAM"], f.signals["VALUE"]) for _i, f, _k in gnd] == \
        [(2, pytest.approx(0.2)), (0, 0.0)]                 # VT_TH 0.2, then GND_OVR open
    # the answers came once edt-fsw showed the value (its FSW_PARAMS and the FSW_AUTH after
    # it on the bus: the recorder's receive times, the same clock as the station's), and every
    # report before the command showed the old one
    for (i_cmd, _f, _k), signal, value, t_answer in ((gnd[0], "VT_TH", 0.2, t_pv),
                                                       (gnd[1], "GND_OVR", 0, t_ack)):
        shown = lambda sig, s=signal, v=value: abs(sig[s] - v) < 5e-4  # noqa: E731
        i_rep, rep = first_report(frames, i_cmd, shown)
        pdu = next(f for f, _k in frames[i_rep + 1:] if f.name == "FSW_AUTH")
        assert pdu.timestamp <= t_answer, (signal, pdu.timestamp, t_answer)
        assert not any(shown(f.signals) for f, _k in frames[:i_cmd] if f.name == "FSW_PARAMS")
    i_ovr, f_ovr, last = gnd[1]
    k_ovr = last - ((last - f_ovr.signals["STEP"]) % 256)   # the step the GND node stamped
    # edt-fsw applies it at its next cycle: its first GROUND answer is for the next step
    i_gr, (f_gr, k_at_gr) = next((i, fk) for i, fk in enumerate(frames) if i > i_ovr and
                                 fk[0].name == "EDT_SWITCH_CMD" and fk[0].signals["REASON"] == 5)
    j = f_gr.signals["STEP"]
    assert last - 1 <= k_ovr <= last and j <= last + 1, (k_ovr, last, j)
    # ... and the plant's EDT_HK shows it within two steps of the step the command came in,
    # plus the steps that answer came late (edt-fsw descheduled on a loaded host: the plant
    # applies a late answer when it arrives). Late in the plant's steps, as the plant judged
    # it (its truth row k has a command only if the answer to k came within step k), not by
    # where the recorder's log put the answer (under TCG the plant was a step further on):
    # by step m, the first from j on the plant got its answer in time, answer j (sent before
    # m's on the one bus) had arrived, so EDT_HK(m + 1) shows it at the latest.
    rx = np.load(out / "truth.npz")["cmd_rx_ns"]
    m = next((k for k in range(j, len(rx)) if rx[k] >= 0), len(rx))
    late = m - j
    hk = hk_steps_after(frames, i_ovr)
    first_open = next(k for k, state in hk if state == 0)
    assert first_open - last <= 2 + late, (last, j, late, k_at_gr, hk[:4])
    assert j < first_open <= m + 1, (j, m, first_open)   # the first EDT_HK after it is open
    assert all(state == 0 for k, state in hk if k >= first_open)   # the override holds
    before = [state for f, _k in frames[:gnd[0][0]] if f.name == "EDT_HK"
              for state in [f.signals["SWITCH_STATE"]]]
    assert before and all(before), "the switch opened before the genuine command"
    answers = [(f.signals["STEP"], f.signals["REASON"]) for f, _k in frames
               if f.name == "EDT_SWITCH_CMD" and f.signals["STEP"] >= j]
    assert all(reason == 5 for _step, reason in answers)
    fsw = json.loads((out / "fsw_stats.json").read_text())["ground"]
    assert fsw["applied"] == {"GND_OVR": 1, "MODE": 0, "VT_TH": 1, "P_TH": 0}
    assert fsw["law"] == {"mode": "passive", "v_tilde_threshold": pytest.approx(0.2),
                          "power_threshold_w": 0.0, "ground_closed": False}


#: The crash run: edt-fsw killed at sim 40 s, a new one 40 s later (then its start-up, seconds of
#: wall = tens of steps at 10x); the station reads the table at sim 200 s, well after it is back.
CRASH_AT_S, DEAD_S, CRASH_DURATION_S, READ_AT_S = 40, 40, 240, 200


@pytest.mark.bus
def test_a_dead_and_a_restarted_fsw_are_what_the_station_is_told(tmp_path, bus_config):
    """While edt-fsw is dead a PARAM_SET is answered with the unchanged value and
    DO_SET_RELAY with FAILED (after IN_PROGRESS), both counted not_applied; the new edt-fsw
    reports its own defaults first (the table follows it), then the value the ground had set
    before the crash, sent again by the GND node; never the value it was not sent."""
    key = new_key()
    key_file = tmp_path / "mav.key"
    write_key_file(key_file, key)
    gcs = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, dialect="common")
    proc, out = start_run(tmp_path, bus_config, gcs.port.getsockname()[1], key_file, "crash",
                          f'[faults]\nfsw_crash_restart = "{CRASH_AT_S}:{DEAD_S}"\n',
                          CRASH_DURATION_S)

    def sim_at_least(t_s, timeout_s):
        return wait_for(gcs, "NAMED_VALUE_FLOAT", timeout_s,
                        lambda m: m.name == "sim_t_s" and m.value >= t_s)
    try:
        assert wait_for(gcs, "HEARTBEAT", STARTUP_S) is not None, "no heartbeat"
        gcs.setup_signing(key, sign_outgoing=True)
        assert sim_at_least(2, STARTUP_S) is not None
        gcs.mav.param_set_send(1, 1, b"EDT_VT_TH", 0.2, M.MAV_PARAM_TYPE_REAL32)
        pv = wait_for(gcs, "PARAM_VALUE", ANSWER_S, lambda m: m.param_id == "EDT_VT_TH")
        assert pv is not None and pv.param_value == pytest.approx(0.2)
        # edt-fsw is killed at sim 40 s (the fault watcher acts within a step or two)
        assert sim_at_least(CRASH_AT_S + 3, 4 * CRASH_AT_S / SPEED + ANSWER_S) is not None
        gcs.mav.param_set_send(1, 1, b"EDT_P_TH", 5.0, M.MAV_PARAM_TYPE_REAL32)
        pv = wait_for(gcs, "PARAM_VALUE", ANSWER_S, lambda m: m.param_id == "EDT_P_TH")
        assert pv is not None and pv.param_value == 0.0       # unchanged: not applied
        gcs.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_RELAY, 0, 0, 0, 0, 0, 0, 0, 0)
        _first, ack, _t = final_ack(gcs, ANSWER_S)
        assert ack is not None and ack.result == M.MAV_RESULT_FAILED
        assert sim_at_least(READ_AT_S, 4 * CRASH_DURATION_S / SPEED) is not None
        listed = read_params(gcs)
        # exit 4 when the fault missed its own bounds (the estimate's re-convergence after the
        # restart, judged by test_faults_process), not this test's subject
        summary = finish(proc, CRASH_DURATION_S, codes=(0, 4))
    finally:
        stop_run(proc)
        gcs.close()
    # both answers came before the new edt-fsw (sim 80 s and its start-up): the bound is the
    # node's, not the restart's
    assert summary["completed"] and summary["bus_integrity"]["clean"], summary["bus_integrity"]
    (fault,) = summary["faults"]
    assert fault["reaction"]["fsw_reset_at_s"] is not None       # the new edt-fsw answered
    mav = summary["mavlink"]
    node = mav["gnd_node"]
    assert mav["rejected"]["not_applied"] == 2 and mav["applied"] == 1, mav
    assert node["fsw_returns"] >= 1 and node["resent"] >= 1 and node["awaiting"] == 0, node
    # what the station read at sim 200 s is the new edt-fsw's table: the ground's VT_TH sent
    # again, the P_TH and the override it never got
    assert listed == {"EDT_GND_OVR": -1.0, "EDT_MODE": 0.0, "EDT_VT_TH": 0.2, "EDT_P_TH": 0.0}
    # edt-fsw's reports as the recorder saw them, refused ones too: it refuses the new
    # edt-fsw's first frames as counter jumps (its counters start again; bus_rejected.log)
    codec = Codec()
    reports = sorted((msg.timestamp, f.signals["STEP"], f.signals)
                     for log in ("bus.log", "bus_rejected.log")
                     for msg in can.LogReader(str(out / log))
                     for f in [codec.decode(msg)] if f.name == "FSW_PARAMS")
    reports = [(k, sig) for _t, k, sig in reports]
    assert all(abs(sig["P_TH"]) < 5e-4 and sig["GND_OVR"] == -1 for _k, sig in reports)
    # the reports stop while edt-fsw is dead, and the new one's first shows its defaults
    gap = max(range(1, len(reports)), key=lambda i: reports[i][0] - reports[i - 1][0])
    assert reports[gap][0] - reports[gap - 1][0] >= DEAD_S - 2, reports[gap - 1:gap + 1]
    assert reports[gap - 1][1]["VT_TH"] == pytest.approx(0.2)
    assert reports[gap][1]["VT_TH"] == pytest.approx(0.1)     # its configuration's value
    assert reports[-1][1]["VT_TH"] == pytest.approx(0.2)      # the ground's, sent again


#: The spoof run: a forged FSW_PARAMS (no FSW_AUTH: the forger has no key) at 20 Hz for 3 s of
#: wall time (30 steps at 10x) while the station reads the table. The run is long enough (15 s
#: of wall time) for an injector that takes seconds to start on a loaded host to spoof inside
#: it: with 6 s, one started 5.3 s after sim t = 2 s (07:49 UTC, 3 bus workers) and sent 50 of
#: its 59 forgeries after the last genuine report, which no report could leave behind.
SPOOF_S, SPOOF_HZ, SPOOF_RUN_S = 3.0, 20, 150


@pytest.mark.bus
def test_spoofed_fsw_params_change_nothing_the_station_reads(tmp_path, bus_config):
    """edt-bench inject spoofs FSW_PARAMS (MODE open, VT_TH 13.1, the override closed; a
    valid CRC, the genuine counter, the live STEP, but no FSW_AUTH): every read meanwhile
    shows edt-fsw's real table, the GND node counts the forgeries as unverified, the plant
    and the recorder refuse them (bad_mac), and the run is not clean (exit 3)."""
    key = new_key()
    key_file = tmp_path / "mav.key"
    write_key_file(key_file, key)
    gcs = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, dialect="common")
    proc, out = start_run(tmp_path, bus_config, gcs.port.getsockname()[1], key_file, "spoof",
                          duration_s=SPOOF_RUN_S)
    inject = None
    try:
        assert wait_for(gcs, "HEARTBEAT", STARTUP_S) is not None, "no heartbeat"
        gcs.setup_signing(key, sign_outgoing=True)
        assert wait_for(gcs, "NAMED_VALUE_FLOAT", STARTUP_S,
                        lambda m: m.name == "sim_t_s" and m.value >= 2) is not None
        inject = subprocess.Popen(
            [sys.executable, "-m", "bench.commands.inject", "spoof", "FSW_PARAMS", "VT_TH=13.1",
             "P_TH=0", "MODE=2", "GND_OVR=1", "--rate", str(SPOOF_HZ), "--duration",
             f"{SPOOF_S:g}", "--log", str(tmp_path / "spoof.log"), *bus_config_to_cli(bus_config)],
            cwd=ROOT, env=CHILD_ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        reads = []
        deadline = time.monotonic() + SPOOF_S + 2.0
        while time.monotonic() < deadline:
            reads.append(read_params(gcs))
        inj_out, inj_err = inject.communicate(timeout=60 + SPOOF_S)
        assert inject.returncode == 0, inj_err[-2000:]
        summary = finish(proc, SPOOF_RUN_S, codes=(3,))  # not clean: the forgeries are counted
    finally:
        stop_run(proc)
        if inject is not None and inject.poll() is None:
            inject.kill()
        gcs.close()
    sent = json.loads(inj_out)["sent"].get("FSW_PARAMS", 0)
    assert sent >= SPOOF_HZ * SPOOF_S * 0.5, inj_out
    real = {"EDT_GND_OVR": -1.0, "EDT_MODE": 0.0, "EDT_VT_TH": 0.1, "EDT_P_TH": 0.0}
    assert len(reads) >= 3 and all(r == real for r in reads), reads
    node = summary["mavlink"]["gnd_node"]
    assert node["parameters"] == real
    # each forgery sent before edt-fsw's last report is left behind by the next genuine report
    # (verified), at most the last few still held, or dropped by the kernel from the node's
    # full receive queue (its os_drops); none verified. One sent after the last report stays
    # held: the node has no later report to settle it by (wall clock of the same host)
    last_report = max(m.timestamp for m in can.LogReader(str(out / "bus.log"))
                      if m.arbitration_id == Codec().frame_id("FSW_PARAMS"))
    live = sum(m.timestamp < last_report for m in can.LogReader(str(tmp_path / "spoof.log")))
    assert live >= SPOOF_HZ * SPOOF_S * 0.5, (live, sent)
    drops = node["os_drops"] or 0
    assert live - 3 - drops <= node["fsw_params"]["unverified"] <= sent, \
        (live, sent, node["fsw_params"], drops)
    assert node["fsw_params"]["stale"] == node["fsw_params"]["bad_pdu"] == 0
    bi = summary["bus_integrity"]
    for observer in ("recorder", "plant"):
        assert 1 <= bi["by_observer"][observer]["bad_mac"]["FSW_PARAMS"] <= sent, observer
    assert not bi["clean"]
    assert bi["by_observer"]["edt_fsw"]["foreign_frames"]["FSW_PARAMS"] >= 1   # its own ID
    recorded_params = {bytes(f.data) for f, _k in recorded(out) if f.name == "FSW_PARAMS"}
    spoofed = {bytes(m.data) for m in can.LogReader(str(tmp_path / "spoof.log"))}
    assert spoofed and not spoofed & recorded_params


def test_the_socket_check_sees_a_wildcard_bind():
    """The loopback check above can fail: a socket of this process on 0.0.0.0 is exposed."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("0.0.0.0", 0))
    try:
        found = exposed(bound_sockets([os.getpid()]))
        assert any(b.port == s.getsockname()[1] for b in found)
    finally:
        s.close()
