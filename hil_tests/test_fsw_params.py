"""FSW_PARAMS, edt-fsw's report of the ground parameters its law uses: what it carries (every
value a ground command can set reads back exactly, through GND_CMD, edt-fsw and FSW_PARAMS),
and who believes it (the plant and the recorder only once its FSW_AUTH verifies it; edt-fsw
calls one it did not send foreign). The GND node's side: test_loop_mavlink.py and
test_ground_resend.py; a real run: test_ground_station.py."""
from __future__ import annotations

import can
import pytest

from firmware_sim.cycle import FlightSoftware
from firmware_sim.ground import GroundCommands
from firmware_sim.process import FSW_FRAMES
from protocols.codec import Codec
from protocols.ground_cmd import BY_ID, PARAMETERS
from protocols.receiver import Receiver
from protocols.secoc import new_key

from plant_receive import plant_receive_path

KEY = bytes(range(32))
DEFAULTS = {"VT_TH": 0.1, "P_TH": 0.0, "MODE": 1, "GND_OVR": -1}   # FSWConfig's (active)

# Values a ground command can carry: each range's ends, and values on GND_CMD's 0.001 grid
# whose binary floats are not (0.1, 0.2, 13.099: a float VALUE * 1000 is not an integer).
CASES = [("EDT_VT_TH", v) for v in (0.0, 0.1, 0.2, 0.999, 13.099, 13.1)] + \
        [("EDT_P_TH", v) for v in (-100.0, -0.5, -0.001, 0.0, 0.3, 99.999, 100.0)] + \
        [("EDT_MODE", v) for v in (0, 1, 2)] + [("EDT_GND_OVR", v) for v in (-1, 0, 1)]


@pytest.mark.parametrize("mavlink_id, value", CASES)
def test_a_commanded_value_reads_back_exactly(mavlink_id, value):
    """GND_CMD -> edt-fsw applies it -> FSW_PARAMS -> decoded: the same value on the 0.001
    grid (the two frames share VALUE's LSB), the other parameters unchanged."""
    codec = Codec(key=KEY)
    param = BY_ID[mavlink_id]
    cmd = codec.decode(codec.encode("GND_CMD", PARAM=param.code, VALUE=value, STEP=7))
    ground = GroundCommands(FlightSoftware())
    assert ground.table() == pytest.approx(DEFAULTS)
    ground.apply(cmd.signals)
    report = codec.decode(codec.encode("FSW_PARAMS", STEP=7, **ground.table())).signals
    assert report.pop("STEP") == 7
    assert report == {**DEFAULTS, param.label: pytest.approx(value, abs=1e-9)}


def test_every_ground_parameter_has_its_fsw_params_signal_with_its_range():
    codec = Codec()
    scale = codec.signal("GND_CMD", "VALUE").scale
    for p in PARAMETERS:
        sig = codec.signal("FSW_PARAMS", p.label)
        assert sig.minimum <= p.minimum and sig.maximum >= p.maximum, p.label
        assert sig.scale == (1.0 if p.integer else scale), p.label


def test_fsw_params_is_secured_by_fsw_auth_and_edt_fsws_own():
    codec = Codec()
    assert codec.secured_by("FSW_PARAMS") == "FSW_AUTH"
    assert "FSW_PARAMS" in FSW_FRAMES
    rx = Receiver(Codec(key=KEY), produces=FSW_FRAMES)   # edt-fsw's receiver
    assert rx.feed(Codec(key=KEY).encode("FSW_PARAMS", STEP=3, **DEFAULTS)) is None
    assert rx.rejects["foreign"] == 1                      # a bus object never hears its own


def plant():
    """The plant's receive path for edt-fsw's frames (plant_receive_path with the run's key)."""
    return plant_receive_path(KEY)


@pytest.mark.parametrize("forgery", ["no_pdu", "other_key", "replayed"])
def test_the_plant_takes_only_reports_their_fsw_auth_verifies(forgery):
    checks, auth, rx, feed, taken = plant()
    fsw = Codec(key=KEY)
    genuine = {}
    for k in (0, 1):
        checks.emitted_step(k)
        auth.new_step(rx)
        feed(fsw.encode("EDT_SWITCH_CMD", SWITCH_CMD=1, REASON=0, STEP=k))
        if k == 1 and forgery != "replayed":
            forger = Codec(key=new_key() if forgery == "other_key" else None)
            fake = forger.encode("FSW_PARAMS", STEP=1, **dict(DEFAULTS, MODE=2))
            feed(fake)
            if forgery == "other_key":
                feed(forger.crypto_pdu(fake, 1))
        if k == 1 and forgery == "replayed":
            for msg in genuine[0]:                  # step 0's report and PDU again
                feed(msg)
        msg = fsw.encode("FSW_PARAMS", STEP=k, **DEFAULTS)
        genuine[k] = (msg, fsw.crypto_pdu(msg, k))
        for m in genuine[k]:
            feed(m)
    reports = [(step, sig["MODE"]) for name, step, sig in taken if name == "FSW_PARAMS"]
    assert reports == [(0, 1), (1, 1)]              # the genuine two, each once
    rej = rx.rejects_by_frame
    if forgery == "replayed":                       # authentic, but step 0 was answered
        assert rej["FSW_PARAMS"] == {"implausible": 1} and rej["FSW_AUTH"] == {"implausible": 1}
    else:                                           # left behind by the genuine one
        assert rej["FSW_PARAMS"] == {"bad_mac": 1}
        assert rej.get("FSW_AUTH", {}) == ({"bad_mac": 1} if forgery == "other_key" else {})


def test_the_plant_resolves_a_restarted_fsws_report_without_its_command():
    """A new edt-fsw's counters start again, so the plant refuses its first command as a
    counter jump; its FSW_PARAMS (a 16-bit STEP, like FSW_HEALTH) still verifies at the
    step it names, not at the step of the last command taken (the old edt-fsw's)."""
    checks, auth, rx, feed, taken = plant()
    old = Codec(key=KEY)
    for k in range(3):
        checks.emitted_step(k)
        feed(old.encode("EDT_SWITCH_CMD", SWITCH_CMD=1, REASON=0, STEP=k))
    new = Codec(key=KEY)                            # counters from 0: after 2, a jump
    for k in range(3, 300):                         # edt-fsw dead for almost 300 steps
        checks.emitted_step(k)
        auth.new_step(rx)
    feed(new.encode("EDT_SWITCH_CMD", SWITCH_CMD=1, REASON=0, STEP=299))
    msg = new.encode("FSW_PARAMS", STEP=299, **DEFAULTS)
    feed(msg)
    feed(new.crypto_pdu(msg, 299))
    assert rx.rejects_by_frame["EDT_SWITCH_CMD"] == {"counter_jump": 1}
    assert [(n, s) for n, s, _sig in taken if n == "FSW_PARAMS"] == [("FSW_PARAMS", 299)]
    assert rx.rejects["bad_mac"] == 0


def test_the_recorder_records_a_report_only_with_its_fsw_auth(tmp_path):
    from bench.loop.recorder.node import Recorder

    bus = can.Bus(interface="virtual", channel=f"rec-{tmp_path.name}")
    rec = Recorder(bus, tmp_path / "bus.log", channel="udp0", key=KEY)
    plant_codec, fsw, forger = Codec(key=KEY), Codec(key=KEY), Codec()
    s0, s1 = (plant_codec.encode("SIM_TIME", SIM_TIME_MS=1000 * k, STEP=k) for k in (0, 1))
    report = fsw.encode("FSW_PARAMS", STEP=0, **DEFAULTS)
    forged = forger.encode("FSW_PARAMS", STEP=0, **dict(DEFAULTS, GND_OVR=0))
    try:
        for msg in (s0, plant_codec.crypto_pdu(s0, 0),
                    fsw.encode("EDT_SWITCH_CMD", SWITCH_CMD=1, REASON=0, STEP=0), forged,
                    report, fsw.crypto_pdu(report, 0), s1, plant_codec.crypto_pdu(s1, 1)):
            rec._take(msg)
    finally:
        stats = rec.stop()
    logged = [(m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(rec.log_path))]
    assert (0x203, bytes(report.data)) in logged
    assert (0x203, bytes(forged.data)) not in logged
    assert [(m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(rec.rejected_path))] \
        == [(0x203, bytes(forged.data))]
    assert stats["rejects_by_frame"]["FSW_PARAMS"] == {"bad_mac": 1}
