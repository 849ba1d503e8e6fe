"""The MAVLink 2 ground link without processes: a pymavlink ground station on 127.0.0.1 talks
to :class:`bench.loop.ground.mavlink_link.MavlinkLink`, whose GND node sends on a python-can virtual
bus that the test reads; the test plays edt-fsw's side of it (FSW_PARAMS, secured by its
FSW_AUTH, with the table it chooses). Signed telemetry, the heartbeat's wall-time rate, the
PARAM protocol answered with what the flight software reports, DO_SET_RELAY acknowledged once
applied, commands not applied (a flight software that keeps its value, or is silent), a
restarted one's defaults, forged and replayed reports, and the refusal (and count) of
unsigned, wrongly signed, replayed and keyless commands."""
import math
import os
import time

import can
import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from bench.loop.ground.node import (ANSWER_STEPS, CONFIRM_CYCLES, GroundNode,  # noqa: E402
                                    initial_parameters)
from bench.loop.ground.mavlink_link import MavlinkLink, parse_target, resolve  # noqa: E402
from protocols.codec import Codec  # noqa: E402
from protocols.secoc import new_key, write_key_file  # noqa: E402

CFG = {"control": {"mode": "active", "v_tilde_threshold": 0.1, "power_threshold_w": 0.0},
       "run": {"step_s": 1.0}}
LATEST = {"EDT_HK": {"CURRENT": 61.25, "SWITCH_STATE": 1, "WATCHDOG": 0, "CATHODE": 1,
                     "DEPLOYED_LEN": 100.0},
          "FSW_STATE_ANG": {"ALPHA": 0.1, "BETA": -0.05},
          "FSW_STATE_RATE": {"ALPHA_RATE": 1e-3, "BETA_RATE": -2e-3},
          "FSW_HEALTH": {"V_TILDE": 0.08, "NIS": 2.5, "DIVERGED": 0, "RESETS": 0,
                         "TAM_SC_MISSING": 0, "TAM_TET_MISSING": 1, "CONVERGED": 1},
          "EDT_SWITCH_CMD": {"SWITCH_CMD": 1, "REASON": 1}}


class Bench:
    """A link + GND node on a virtual bus, a pymavlink ground station, and a bus listener."""

    def __init__(self, key, gcs_key, tmp_name):
        self.run_key = new_key()
        self.node_bus = can.Bus(interface="virtual", channel=tmp_name, receive_own_messages=False)
        self.listener = can.Bus(interface="virtual", channel=tmp_name, receive_own_messages=False)
        self.fsw_bus = can.Bus(interface="virtual", channel=tmp_name, receive_own_messages=False)
        self.fsw = Codec(key=self.run_key)          # edt-fsw's side: FSW_PARAMS + FSW_AUTH
        #: the table the played edt-fsw reports (the configuration's: active, 0.1, 0 W, none)
        self.table = {"VT_TH": 0.1, "P_TH": 0.0, "MODE": 1, "GND_OVR": -1}
        self.node = GroundNode(self.node_bus, Codec(key=self.run_key), initial_parameters(CFG),
                               log=lambda m: None)
        self.gcs = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255,
                                              dialect="common")
        port = self.gcs.port.getsockname()[1]
        self.link = MavlinkLink("127.0.0.1", port, key=key, ground=self.node,
                                log=lambda m: None).start()
        self.codec = Codec(key=self.run_key)
        # The ground station learns the link's address from its first datagram; a station
        # without the right key cannot check that signature, so it signs only from then on.
        assert self.recv("HEARTBEAT") is not None
        if gcs_key is not None:
            self.gcs.setup_signing(gcs_key, sign_outgoing=True)

    def recv(self, kind, timeout_s=3.0, **match):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            msg = self.gcs.recv_match(type=kind, blocking=True, timeout=0.1)
            if msg is not None and all(getattr(msg, k) == v for k, v in match.items()):
                return msg
        return None

    def frames(self, wait_s=0.5):
        out, deadline = [], time.monotonic() + wait_s
        while time.monotonic() < deadline:
            msg = self.listener.recv(timeout=0.05)
            if msg is not None:
                f = self.codec.decode(msg)
                if f.name == "GND_CMD":          # not the played edt-fsw's own reports
                    out.append(f)
        return out

    def report(self, step, key=None, pdu=True, **changes):
        """Step ``step`` (the recorder's) and the played edt-fsw's cycle of it: FSW_PARAMS
        with the table (``changes`` applied first), then its FSW_AUTH (with ``key``: another
        key's; ``pdu`` False: none). Returns the messages sent."""
        self.link.update(float(step), LATEST)
        self.table.update(changes)
        msg = self.fsw.encode("FSW_PARAMS", STEP=step, **self.table)
        sent = [msg]
        if pdu:
            signer = self.fsw if key is None else Codec(key=key)
            sent.append(signer.crypto_pdu(msg, step))
        for m in sent:
            self.fsw_bus.send(m)
        time.sleep(0.1)
        return sent


    def close(self):
        self.link.close()
        self.listener.shutdown()
        self.fsw_bus.shutdown()
        self.gcs.close()


@pytest.fixture
def signed(request):
    key = new_key()
    b = Bench(key, key, f"gcs-{request.node.name}")
    yield b, key
    b.close()


def _command(send):
    """A command from the ground station; the node relays it within its current step."""
    send()
    time.sleep(0.3)


def _send_then_step(b, send, step=5):
    send()
    time.sleep(0.2)
    b.link.update(float(step), LATEST)


def test_signed_telemetry_maps_the_frames(signed):
    b, _key = signed
    b.link.update(12.0, LATEST)
    got = {}
    deadline = time.monotonic() + 3.0
    want = {"ATTITUDE", "RELAY_STATUS", "SYS_STATUS", "NAMED_VALUE_FLOAT:current_ma"}
    while time.monotonic() < deadline and not want <= got.keys():
        msg = b.gcs.recv_match(blocking=True, timeout=0.1)
        if msg is None:
            continue
        assert msg.get_signed(), msg.get_type()      # every message out is signed
        kind = msg.get_type()
        got[kind + (":" + msg.name if kind.startswith("NAMED_VALUE") else "")] = msg
    att = got["ATTITUDE"]
    # float32 on the wire
    assert math.isclose(att.pitch, 0.1, rel_tol=1e-6) and math.isclose(att.roll, -0.05, rel_tol=1e-6)
    assert math.isclose(att.pitchspeed, 1e-3, rel_tol=1e-5) and att.time_boot_ms == 12000
    assert got["RELAY_STATUS"].on == 1 and got["RELAY_STATUS"].present == 1
    assert math.isclose(got["NAMED_VALUE_FLOAT:current_ma"].value, 61.25, rel_tol=1e-6)
    st = got["SYS_STATUS"]
    m = mavutil.mavlink
    assert st.onboard_control_sensors_health & m.MAV_SYS_STATUS_SENSOR_3D_MAG
    assert not st.onboard_control_sensors_health & m.MAV_SYS_STATUS_SENSOR_3D_MAG2  # missing


def test_heartbeat_is_1_hz_of_wall_time(signed):
    b, _key = signed
    times = []
    deadline = time.monotonic() + 3.6
    while time.monotonic() < deadline:
        b.link.update(1.0, LATEST)      # telemetry at 10 Hz must not speed the heartbeat up
        if b.recv("HEARTBEAT", timeout_s=0.05) is not None:
            times.append(time.monotonic())
    gaps = [t1 - t0 for t0, t1 in zip(times, times[1:])]
    assert len(gaps) >= 2, times
    # 1 s ± 0.25 s: the link thread wakes every 20 ms; a shared 2-core machine adds jitter
    assert all(abs(g - 1.0) < 0.25 for g in gaps), gaps


def read_list(b):
    b.gcs.mav.param_request_list_send(1, 1)
    values = {}
    deadline = time.monotonic() + 3.0
    while len(values) < 4 and time.monotonic() < deadline:
        msg = b.recv("PARAM_VALUE", timeout_s=0.2)
        if msg is not None:
            values[msg.param_id] = msg.param_value
    return values


def test_param_set_and_relay_are_answered_once_the_fsw_applied_them(signed):
    b, _key = signed
    m = mavutil.mavlink
    # before edt-fsw's first report: the configuration's values, what it is started with
    assert read_list(b) == pytest.approx({"EDT_GND_OVR": -1.0, "EDT_MODE": 1.0,
                                          "EDT_VT_TH": 0.1, "EDT_P_TH": 0.0})
    assert not b.node.stats()["fsw_reported"]
    b.report(4)
    _command(lambda: b.gcs.mav.param_set_send(1, 1, b"EDT_VT_TH", 0.25,
                                              m.MAV_PARAM_TYPE_REAL32))
    frames = b.frames()
    assert [(f.signals["PARAM"], f.signals["VALUE"], f.signals["STEP"]) for f in frames] == \
        [(2, pytest.approx(0.25), 4)]
    assert b.codec.verify(frames[0], 4)            # authenticated with the run's key, step 4
    # relayed, not applied yet: no answer
    assert b.recv("PARAM_VALUE", timeout_s=0.5, param_id="EDT_VT_TH") is None
    b.report(5, VT_TH=0.25)                         # edt-fsw's next cycle shows it
    pv = b.recv("PARAM_VALUE", param_id="EDT_VT_TH")
    assert pv is not None and pv.param_value == pytest.approx(0.25)
    b.report(6)
    _command(lambda: b.gcs.mav.command_long_send(1, 1, m.MAV_CMD_DO_SET_RELAY, 0, 0, 0, 0, 0,
                                                 0, 0, 0))
    ack = b.recv("COMMAND_ACK")
    assert ack.command == m.MAV_CMD_DO_SET_RELAY and ack.result == m.MAV_RESULT_IN_PROGRESS
    assert [(f.signals["PARAM"], f.signals["VALUE"]) for f in b.frames()] == [(0, 0.0)]
    assert b.recv("COMMAND_ACK", timeout_s=0.5) is None
    b.report(7, GND_OVR=0)
    ack = b.recv("COMMAND_ACK")
    assert ack.command == m.MAV_CMD_DO_SET_RELAY and ack.result == m.MAV_RESULT_ACCEPTED
    st = b.link.stats()
    assert st["accepted"] == 3 and st["applied"] == 2 and st["rejected"]["total"] == 0
    assert st["gnd_node"]["fsw_params"] == {"verified": 4, "unverified": 0, "bad_pdu": 0,
                                            "stale": 0}
    assert st["gnd_node"]["fsw_reported"] and st["gnd_node"]["report_step"] == 7


def test_a_command_the_fsw_does_not_apply_is_answered_with_its_value(signed):
    """edt-fsw keeps reporting the old value (the frame was refused, lost, or it restarted):
    PARAM_VALUE carries the old value, DO_SET_RELAY is FAILED, both counted not_applied,
    once the report of cycle step + CONFIRM_CYCLES still shows the old value, not before."""
    b, _key = signed
    m = mavutil.mavlink
    b.report(3)
    _command(lambda: b.gcs.mav.param_set_send(1, 1, b"EDT_P_TH", 5.0, m.MAV_PARAM_TYPE_REAL32))
    assert len(b.frames()) == 1
    for k in range(4, 3 + CONFIRM_CYCLES):
        b.report(k)
    assert b.recv("PARAM_VALUE", timeout_s=0.5, param_id="EDT_P_TH") is None
    b.report(3 + CONFIRM_CYCLES)
    pv = b.recv("PARAM_VALUE", param_id="EDT_P_TH")
    assert pv is not None and pv.param_value == 0.0          # unchanged: what edt-fsw has
    k = 4 + CONFIRM_CYCLES
    b.report(k)
    _command(lambda: b.gcs.mav.command_long_send(1, 1, m.MAV_CMD_DO_SET_RELAY, 0, 0, 1, 0, 0,
                                                 0, 0, 0))
    assert b.recv("COMMAND_ACK").result == m.MAV_RESULT_IN_PROGRESS
    for j in range(k + 1, k + CONFIRM_CYCLES + 1):
        b.report(j)
    assert b.recv("COMMAND_ACK").result == m.MAV_RESULT_FAILED
    st = b.link.stats()
    assert st["rejected"]["not_applied"] == 2 and st["applied"] == 0 and st["accepted"] == 2
    assert b.node.parameters["EDT_P_TH"] == 0.0 and b.node.parameters["EDT_GND_OVR"] == -1.0
    assert b.node.ground_set == {}                 # nothing to send a restarted edt-fsw


def test_with_the_fsw_silent_a_set_is_answered_unchanged_after_answer_steps(signed):
    """No FSW_PARAMS at all after the command (edt-fsw dead): ANSWER_STEPS steps of the
    node's clock later the unchanged value, counted not_applied; ACK FAILED."""
    b, _key = signed
    m = mavutil.mavlink
    b.report(2, VT_TH=0.3)                          # the last report edt-fsw made
    b.link.update(3.0, LATEST)
    _command(lambda: b.gcs.mav.param_set_send(1, 1, b"EDT_VT_TH", 0.5,
                                              m.MAV_PARAM_TYPE_REAL32))
    b.link.update(4.0, LATEST)
    _command(lambda: b.gcs.mav.command_long_send(1, 1, m.MAV_CMD_DO_SET_RELAY, 0, 0, 0, 0, 0,
                                                 0, 0, 0))
    assert b.recv("COMMAND_ACK").result == m.MAV_RESULT_IN_PROGRESS
    assert len(b.frames()) == 2
    b.link.update(3.0 + ANSWER_STEPS - 1, LATEST)
    assert b.recv("PARAM_VALUE", timeout_s=0.5, param_id="EDT_VT_TH") is None
    b.link.update(3.0 + ANSWER_STEPS, LATEST)
    pv = b.recv("PARAM_VALUE", param_id="EDT_VT_TH")
    assert pv is not None and pv.param_value == pytest.approx(0.3)
    b.link.update(4.0 + ANSWER_STEPS, LATEST)
    assert b.recv("COMMAND_ACK").result == m.MAV_RESULT_FAILED
    assert b.link.stats()["rejected"]["not_applied"] == 2


def test_a_restarted_fsw_shows_its_own_values(signed):
    """The ground set VT_TH 0.25 and edt-fsw applied it; a new edt-fsw (its configuration's
    0.1) reports that: PARAM_REQUEST_LIST shows 0.1, not what the ground once relayed."""
    b, _key = signed
    m = mavutil.mavlink
    b.report(2)
    _command(lambda: b.gcs.mav.param_set_send(1, 1, b"EDT_VT_TH", 0.25,
                                              m.MAV_PARAM_TYPE_REAL32))
    b.report(3, VT_TH=0.25)
    assert b.recv("PARAM_VALUE", param_id="EDT_VT_TH").param_value == pytest.approx(0.25)
    assert read_list(b)["EDT_VT_TH"] == pytest.approx(0.25)
    b.fsw = Codec(key=b.run_key)                    # a new edt-fsw: its counters start again
    b.report(9, VT_TH=0.1)
    assert read_list(b) == pytest.approx({"EDT_GND_OVR": -1.0, "EDT_MODE": 1.0,
                                          "EDT_VT_TH": 0.1, "EDT_P_TH": 0.0})


@pytest.mark.parametrize("how", ["other_key", "no_pdu", "replayed"])
def test_forged_or_replayed_reports_change_nothing(signed, how):
    """A report the node cannot verify with the run's key at its step (another key's PDU, no
    PDU, an older genuine one sent again) neither changes the table nor confirms a command."""
    b, _key = signed
    m = mavutil.mavlink
    old = b.report(2)                               # a genuine report, captured
    b.report(3)
    _command(lambda: b.gcs.mav.param_set_send(1, 1, b"EDT_MODE", 2, m.MAV_PARAM_TYPE_REAL32))
    if how == "replayed":
        for msg in old:                             # the report of step 2, byte for byte
            b.fsw_bus.send(msg)
        time.sleep(0.2)
    else:
        genuine = dict(b.table)
        b.report(4, key=new_key() if how == "other_key" else None, pdu=how != "no_pdu",
                  MODE=2)
        b.table = genuine
    assert b.recv("PARAM_VALUE", timeout_s=0.5, param_id="EDT_MODE") is None
    assert b.node.parameters["EDT_MODE"] == 1.0
    b.report(5)                                     # the genuine next cycle: still 1
    # another key's: its PDU verifies no held report, and the forged report it came with is
    # left behind by the genuine one of step 5; no PDU: only the latter; a replay of step 2's
    # report verifies (the run's key, its own step) but is older than step 3's, taken already
    expected = {"other_key": {"bad_pdu": 1, "unverified": 1}, "no_pdu": {"unverified": 1},
                "replayed": {"stale": 1}}[how]
    assert b.node.stats()["fsw_params"] == {"verified": 3, "unverified": 0, "bad_pdu": 0,
                                            "stale": 0, **expected}
    assert b.node.parameters["EDT_MODE"] == 1.0 and b.link.stats()["applied"] == 0


def test_two_commands_in_one_step_leave_in_two_steps(signed):
    b, _key = signed
    b.gcs.mav.param_set_send(1, 1, b"EDT_MODE", 2, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
    b.gcs.mav.param_set_send(1, 1, b"EDT_P_TH", -0.5, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
    time.sleep(0.2)
    b.link.update(3.0, LATEST)
    first = b.frames()
    b.link.update(4.0, LATEST)
    second = b.frames()
    assert [(f.signals["PARAM"], f.signals["STEP"]) for f in first] == [(1, 3)]
    assert [(f.signals["PARAM"], f.signals["STEP"]) for f in second] == [(3, 4)]


def test_bad_values_are_refused_and_counted(signed):
    b, _key = signed
    m = mavutil.mavlink
    b.gcs.mav.param_set_send(1, 1, b"EDT_MODE", 3, m.MAV_PARAM_TYPE_REAL32)
    b.gcs.mav.param_set_send(1, 1, b"EDT_GND_OVR", 0.5, m.MAV_PARAM_TYPE_REAL32)
    b.gcs.mav.command_long_send(1, 1, m.MAV_CMD_DO_SET_RELAY, 0, 1, 1, 0, 0, 0, 0, 0)  # relay 1
    ack = b.recv("COMMAND_ACK")
    assert ack.result == m.MAV_RESULT_DENIED
    b.gcs.mav.command_long_send(1, 1, m.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    assert b.recv("COMMAND_ACK").result == m.MAV_RESULT_UNSUPPORTED
    time.sleep(0.2)
    b.link.update(5.0, LATEST)
    assert b.frames() == []
    rej = b.link.stats()["rejected"]
    assert (rej["bad_value"], rej["unsupported"]) == (3, 1)


@pytest.mark.parametrize("how", ["unsigned", "wrong_key", "replayed"])
def test_commands_not_signed_with_the_key_change_nothing(request, how):
    key = new_key()
    b = Bench(key, None if how == "unsigned" else (new_key() if how == "wrong_key" else key),
              f"gcs-{request.node.name}")
    try:
        m = mavutil.mavlink
        if how == "replayed":
            # a genuine signed command, captured, then sent again byte for byte
            msg = b.gcs.mav.command_long_encode(1, 1, m.MAV_CMD_DO_SET_RELAY, 0, 0, 1, 0, 0,
                                                0, 0, 0)
            raw = msg.pack(b.gcs.mav)
            b.gcs.write(raw)
            _send_then_step(b, lambda: None, step=2)
            assert b.recv("COMMAND_ACK").result == m.MAV_RESULT_IN_PROGRESS
            assert len(b.frames()) == 1
            b.report(3, GND_OVR=1)
            assert b.recv("COMMAND_ACK").result == m.MAV_RESULT_ACCEPTED
            b.gcs.write(raw)
            b.gcs.write(raw)
        else:
            b.gcs.mav.command_long_send(1, 1, m.MAV_CMD_DO_SET_RELAY, 0, 0, 1, 0, 0, 0, 0, 0)
            b.gcs.mav.param_set_send(1, 1, b"EDT_MODE", 2, m.MAV_PARAM_TYPE_REAL32)
        _send_then_step(b, lambda: None, step=3)
        assert b.frames() == []                      # nothing reached the bus
        assert b.recv("COMMAND_ACK", timeout_s=0.5) is None   # and nothing is answered
        reason = "unsigned" if how == "unsigned" else "bad_signature"
        st = b.link.stats()
        assert st["rejected"][reason] >= 2 and st["rejected"]["total"] == st["rejected"][reason]
        assert b.node.parameters["EDT_MODE"] == 1.0
    finally:
        b.close()


def test_without_a_key_no_command_is_accepted(request):
    b = Bench(None, None, f"gcs-{request.node.name}")
    try:
        m = mavutil.mavlink
        hb = b.recv("HEARTBEAT")
        assert hb is not None and not hb.get_header().incompat_flags & m.MAVLINK_IFLAG_SIGNED
        b.gcs.mav.command_long_send(1, 1, m.MAV_CMD_DO_SET_RELAY, 0, 0, 1, 0, 0, 0, 0, 0)
        assert b.recv("COMMAND_ACK").result == m.MAV_RESULT_DENIED
        b.gcs.mav.param_set_send(1, 1, b"EDT_VT_TH", 0.3, m.MAV_PARAM_TYPE_REAL32)
        pv = b.recv("PARAM_VALUE", param_id="EDT_VT_TH")
        assert pv.param_value == pytest.approx(0.1)          # unchanged
        _send_then_step(b, lambda: None, step=4)
        assert b.frames() == []
        assert b.link.stats()["rejected"]["no_key"] == 2
    finally:
        b.close()


def test_target_parsing_and_key_files(tmp_path):
    assert parse_target(None) == ("127.0.0.1", 14550)
    assert parse_target("off") is None
    assert parse_target("127.0.0.1:14551") == ("127.0.0.1", 14551)
    assert parse_target("udpout:localhost:14552") == ("localhost", 14552)
    for bad in ("14550", "127.0.0.1:0", "127.0.0.1:x", "nosuchhost.invalid:14550"):
        with pytest.raises(ValueError):
            parse_target(bad)
    with pytest.raises(ValueError, match="--mavlink-key"):
        resolve(None, str(tmp_path / "missing.key"), environ={})
    path = tmp_path / "mav.key"
    key = new_key()
    write_key_file(path, key)
    assert resolve("127.0.0.1:1234", str(path), environ={}) == ("127.0.0.1", 1234, key)
    assert resolve(None, None, environ={"EDT_MAVLINK": "off"}) is None


def test_a_non_loopback_target_binds_all_interfaces_only_then():
    loop = MavlinkLink("127.0.0.1", 9, log=lambda m: None)
    far = MavlinkLink("192.0.2.1", 9, log=lambda m: None)   # TEST-NET-1: never started
    try:
        assert loop.conn.port.getsockname()[0] == "127.0.0.1"
        assert far.conn.port.getsockname()[0] == "0.0.0.0"
    finally:
        loop.close()
        far.close()


def test_a_non_loopback_target_prints_a_warning(monkeypatch):
    from bench.loop.ground import node as ground_node
    lines = []
    monkeypatch.setattr(MavlinkLink, "start", lambda self: self)   # never sends to TEST-NET
    link = ground_node.open_ground_link(
        ("192.0.2.1", 14550, None), {"interface": "virtual", "channel": "gcs-warn"}, new_key(),
        CFG, lines.append)
    try:
        assert any("warning: the MAVLink socket binds all interfaces" in m for m in lines), lines
        assert link.bind_host == "0.0.0.0"
    finally:
        link.close()
