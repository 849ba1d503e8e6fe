"""Codec: golden vectors, round trips of every frame, encode errors, DBC sanity, MACs."""
from __future__ import annotations

import hashlib
import hmac
import math

import can
import cantools
import pytest
from hypothesis import given, settings, strategies as st

from protocols.codec import DBC_PATH, Codec, FrameError

DB = cantools.database.load_file(str(DBC_PATH))
#: A fixed key for the golden vectors of the authenticated frames.
KEY = bytes(range(32))


def keyed() -> Codec:
    return Codec(key=KEY)

# The frames of docs/architecture.md ("CAN frames"): ID, counter bits, payload signals.
CONTRACT = {
    "EDT_SWITCH_CMD": (0x040, 8, {"SWITCH_CMD", "REASON", "STEP"}),
    "GND_CMD": (0x060, 4, {"PARAM", "VALUE", "STEP"}),
    "SIM_TIME": (0x080, 4, {"SIM_TIME_MS", "STEP"}),
    "TAM_SC": (0x101, 4, {"BX", "BY", "BZ", "STATUS"}),
    "TAM_TETHER": (0x102, 4, {"BX", "BY", "BZ", "STATUS"}),
    "EDT_HK": (0x110, 4, {"CURRENT", "SWITCH_STATE", "WATCHDOG", "CATHODE", "DEPLOYED_LEN"}),
    "FSW_STATE_ANG": (0x200, 4, {"ALPHA", "BETA", "STEP"}),
    "FSW_STATE_RATE": (0x201, 4, {"ALPHA_RATE", "BETA_RATE", "STEP"}),
    "FSW_HEALTH": (0x202, 4, {"V_TILDE", "NIS", "DIVERGED", "RESETS", "TAM_SC_MISSING",
                              "TAM_TET_MISSING", "CONVERGED", "STEP"}),
    "FSW_PARAMS": (0x203, 4, {"VT_TH", "P_TH", "MODE", "GND_OVR", "STEP"}),
    "PLANT_AUTH": (0x118, 4, {"LINK", "STEP", "AUTHENTICATOR"}),
    "FSW_AUTH": (0x208, 4, {"LINK", "STEP", "AUTHENTICATOR"}),
}
ENUMS = {
    ("EDT_SWITCH_CMD", "REASON"): {0: "MODE", 1: "LYAPUNOV_LOW", 2: "POWER_NEGATIVE",
                                   3: "POWER_POSITIVE", 4: "WATCHDOG", 5: "GROUND",
                                   6: "ACQUIRING"},
    ("TAM_SC", "STATUS"): {0: "VALID", 1: "SATURATED", 2: "SELFTEST_FAIL"},
    ("TAM_TETHER", "STATUS"): {0: "VALID", 1: "SATURATED", 2: "SELFTEST_FAIL"},
    ("EDT_HK", "CATHODE"): {0: "OFF", 1: "NOMINAL", 2: "FAULT"},
    ("GND_CMD", "PARAM"): {0: "GND_OVR", 1: "MODE", 2: "VT_TH", 3: "P_TH"},
    ("PLANT_AUTH", "LINK"): {0: "SIM_TIME", 1: "TAM_SC", 2: "TAM_TETHER", 3: "EDT_HK"},
    ("FSW_AUTH", "LINK"): {0: "FSW_STATE_ANG", 1: "FSW_STATE_RATE", 2: "FSW_HEALTH",
                           3: "FSW_PARAMS"},
    ("FSW_PARAMS", "MODE"): {0: "PASSIVE", 1: "ACTIVE", 2: "OPEN"},
    ("FSW_PARAMS", "GND_OVR"): {-1: "NONE", 0: "OPEN", 1: "CLOSED"},
}
# Scale (LSB) of the contract per signal, where it states one.
#: Frames that carry a MAC (protocols/secoc.py).
AUTHENTICATED = {"EDT_SWITCH_CMD", "GND_CMD"}
#: Frames sent on event (a ground command; a cryptographic PDU after each secured frame).
ON_EVENT = {"GND_CMD", "PLANT_AUTH", "FSW_AUTH"}
SCALES = {"BX": 2, "BY": 2, "BZ": 2, "CURRENT": 0.05, "DEPLOYED_LEN": 0.1, "ALPHA": 1e-6,
          "BETA": 1e-6, "ALPHA_RATE": 1e-8, "BETA_RATE": 1e-8, "V_TILDE": 2e-4, "NIS": 0.05,
          "SIM_TIME_MS": 1, "VT_TH": 0.001, "P_TH": 0.001}


# ---------------------------------------------------------------------------- DBC sanity
def test_dbc_has_exactly_the_contract_frames():
    assert {m.name: m.frame_id for m in DB.messages} == {k: v[0] for k, v in CONTRACT.items()}


@pytest.mark.parametrize("name", CONTRACT)
def test_dbc_frame_layout(name):
    msg = DB.get_message_by_name(name)
    frame_id, counter_bits, payload = CONTRACT[name]
    assert msg.length == 8 and not msg.is_extended_frame and not msg.is_fd
    assert msg.cycle_time == (None if name in ON_EVENT else 1000)
    mac = {"MAC"} if name in AUTHENTICATED else set()
    assert {s.name for s in msg.signals} == payload | {"COUNTER", "CRC"} | mac
    assert Codec().authenticated(name) == (name in AUTHENTICATED)
    occupied = 0
    for sig in msg.signals:
        assert sig.byte_order == "little_endian"
        mask = ((1 << sig.length) - 1) << sig.start
        assert mask < 1 << 64, f"{sig.name} runs past byte 7"
        assert occupied & mask == 0, f"{sig.name} overlaps another signal"
        occupied |= mask
        if sig.name in SCALES:
            assert sig.scale == SCALES[sig.name]
    crc = msg.get_signal_by_name("CRC")
    assert (crc.start, crc.length, crc.is_signed) == (56, 8, False)  # the last byte
    assert msg.get_signal_by_name("COUNTER").length == counter_bits


def test_switch_command_wins_arbitration():
    ids = {m.name: m.frame_id for m in DB.messages}
    assert min(ids, key=ids.get) == "EDT_SWITCH_CMD"


def test_dbc_value_tables():
    for (frame, sig), table in ENUMS.items():
        assert dict(DB.get_message_by_name(frame).get_signal_by_name(sig).choices) == table


def test_tam_resolution_and_range_meet_the_issue():
    # Issue 2: <= 5 nT per LSB, >= +-65 000 nT per axis; current <= 0.1 mA, >= 0..2 A.
    for name in ("TAM_SC", "TAM_TETHER"):
        for axis in ("BX", "BY", "BZ"):
            s = DB.get_message_by_name(name).get_signal_by_name(axis)
            assert s.scale <= 5 and s.minimum <= -65000 and s.maximum >= 65000
    cur = DB.get_message_by_name("EDT_HK").get_signal_by_name("CURRENT")
    assert cur.unit == "mA" and cur.scale <= 0.1 and cur.minimum <= 0 and cur.maximum >= 2000


# ---------------------------------------------------------------------------- golden vectors
# Bytes worked out by hand from the DBC layout (Intel order, start bits as in edt.dbc); the CRC
# byte by the bitwise reference of test_protocol_e2e over (ID low, ID high, bytes 0..6).
GOLDEN = [
    # TAM_SC: BX 1000 nT -> raw 500 = 0x01F4; BY -2 nT -> raw -1; BZ 65534 nT -> raw 0x7FFF;
    # byte 6 = STATUS 1 (bits 48-49) | COUNTER 3 << 4 (bits 52-55) = 0x31.
    ("TAM_SC", dict(BX=1000, BY=-2, BZ=65534, STATUS=1, COUNTER=3),
     0x101, "F4 01 FF FF FF 7F 31 58"),
    # EDT_HK: CURRENT 65 mA -> raw 1300 = 0x0514; byte 2 = SWITCH_STATE 1 | CATHODE 1 << 2 |
    # low nibble of DEPLOYED_LEN raw 10000 = 0x2710 (0) << 4; byte 3 = 0x71, byte 4 = 0x02;
    # COUNTER 9 -> byte 6 = 0x90.
    ("EDT_HK", dict(CURRENT=65.0, SWITCH_STATE=1, WATCHDOG=0, CATHODE=1, DEPLOYED_LEN=1000.0,
                    COUNTER=9), 0x110, "14 05 05 71 02 00 90 FF"),
    # EDT_SWITCH_CMD: byte 0 = SWITCH_CMD 1 | REASON 2 << 1 = 0x05; STEP 0x1234; bytes 3-5 the
    # MAC with KEY (test_mac_is_the_truncated_hmac_of_the_secoc_input recomputes it); COUNTER 200.
    ("EDT_SWITCH_CMD", dict(SWITCH_CMD=1, REASON=2, STEP=0x1234, COUNTER=200),
     0x040, "05 34 12 0D 47 F3 C8 7D"),
    # SIM_TIME: SIM_TIME_MS 0x123456789 in bits 0-35; STEP 0xBEEF in bits 36-51; COUNTER 0xA.
    ("SIM_TIME", dict(SIM_TIME_MS=0x123456789, STEP=0xBEEF, COUNTER=10),
     0x080, "89 67 45 23 F1 EE AB 75"),
    # FSW_STATE_ANG: ALPHA 0.5 rad -> 500000 = 0x07A120; BETA -0.1 rad -> -100000 = 0xFE7960
    # (24-bit two's complement); byte 6 = STEP 0x3 (bits 48-51) | COUNTER 5 << 4 = 0x53.
    ("FSW_STATE_ANG", dict(ALPHA=0.5, BETA=-0.1, STEP=3, COUNTER=5), 0x200,
     "20 A1 07 60 79 FE 53 89"),
    # FSW_PARAMS: VT_TH 0.2 -> raw 200 = 0xC8 (bits 0-13); P_TH -100 W -> raw -100000, 18-bit
    # two's complement 0x27960 (bits 14-31); MODE 2 (bits 32-33); GND_OVR -1 -> 0b11 (bits
    # 34-35); STEP 0x1171 (70001 mod 65536, bits 36-51); COUNTER 7 (bits 52-55).
    ("FSW_PARAMS", dict(VT_TH=0.2, P_TH=-100.0, MODE=2, GND_OVR=-1, STEP=0x1171, COUNTER=7),
     0x203, "C8 00 58 9E 1E 17 71 3B"),
]


@pytest.mark.parametrize("name, values, frame_id, hex_bytes", GOLDEN, ids=[g[0] for g in GOLDEN])
def test_golden_encode(name, values, frame_id, hex_bytes):
    msg = keyed().encode(name, **values)
    assert msg.arbitration_id == frame_id and not msg.is_extended_id and msg.dlc == 8
    assert bytes(msg.data) == bytes.fromhex(hex_bytes)


@pytest.mark.parametrize("name, values, frame_id, hex_bytes", GOLDEN, ids=[g[0] for g in GOLDEN])
def test_golden_decode(name, values, frame_id, hex_bytes):
    msg = can.Message(arbitration_id=frame_id, is_extended_id=False,
                      data=bytes.fromhex(hex_bytes))
    frame = keyed().decode(msg)
    assert frame.name == name and frame.counter == values["COUNTER"]
    expected = {k: v for k, v in values.items() if k != "COUNTER"}
    assert frame.signals == pytest.approx(expected, rel=1e-12)


# ---------------------------------------------------------------------------- round trips
def _value_strategy(sig):
    if sig.choices:
        return st.sampled_from(sorted(int(k) for k in sig.choices))
    if sig.scale == 1 and sig.offset == 0:
        return st.integers(int(sig.minimum), int(sig.maximum))
    return st.floats(sig.minimum, sig.maximum, allow_nan=False, allow_infinity=False)


def _frame_strategy(msg):
    payload = {s.name: _value_strategy(s) for s in msg.signals
               if s.name not in ("COUNTER", "CRC", "MAC")}
    counter = msg.get_signal_by_name("COUNTER")
    payload["COUNTER"] = st.integers(0, (1 << counter.length) - 1)
    return st.fixed_dictionaries(payload)


@pytest.mark.parametrize("name", CONTRACT)
def test_round_trip_within_one_lsb(name):
    msg_def = DB.get_message_by_name(name)
    codec = keyed()
    lsb = {s.name: s.scale for s in msg_def.signals}

    @settings(max_examples=150, deadline=None)
    @given(_frame_strategy(msg_def))
    def check(values):
        frame = codec.decode(codec.encode(name, **values))
        assert frame.name == name and frame.counter == values["COUNTER"]
        assert codec.verify(frame, values.get("STEP", 0))
        for key, value in values.items():
            if key == "COUNTER":
                continue
            # Round-to-nearest packing errs by at most half an LSB (the issue asks <= 1 LSB);
            # 1e-9 LSB absorbs the binary representation of decimal scales like 0.05.
            assert abs(frame.signals[key] - value) <= lsb[key] * (0.5 + 1e-9), key

    check()


def test_tx_counter_rolls_per_frame():
    codec = keyed()
    sc = [codec.decode(codec.encode("TAM_SC", BX=0, BY=0, BZ=0, STATUS=0)).counter
          for _ in range(18)]
    tet = codec.decode(codec.encode("TAM_TETHER", BX=0, BY=0, BZ=0, STATUS=0)).counter
    assert sc == [i % 16 for i in range(18)] and tet == 0
    cmd = [codec.decode(codec.encode("EDT_SWITCH_CMD", SWITCH_CMD=0, REASON=0, STEP=0)).counter
           for _ in range(257)]
    assert cmd[255] == 255 and cmd[256] == 0


def test_explicit_counter_sets_the_sequence():
    import numpy as np

    codec = Codec()
    codec.encode("TAM_SC", BX=0, BY=0, BZ=0, STATUS=0, COUNTER=7)
    assert codec.next_counter("TAM_SC") == 8
    msg = codec.encode("TAM_SC", BX=np.float64(2.0), BY=0, BZ=0, STATUS=0, COUNTER=np.int64(15))
    assert codec.decode(msg).counter == 15 and codec.next_counter("TAM_SC") == 0


def test_step_wraps_modulo_2_16_and_labels_encode():
    codec = keyed()
    f = codec.decode(codec.encode("EDT_SWITCH_CMD", SWITCH_CMD="CLOSED", REASON="WATCHDOG",
                                  STEP=70000))
    assert f.signals == {"SWITCH_CMD": 1, "REASON": 4, "STEP": 70000 - 65536}
    assert codec.choices("EDT_SWITCH_CMD", "REASON")[4] == "WATCHDOG"


# ---------------------------------------------------------------------------- encode errors
@pytest.mark.parametrize("name, values, reason, text", [
    ("NO_SUCH", {}, "unknown_frame", "no frame"),
    ("FSW_STATE_ANG", dict(ALPHA=0.1), "missing_signal", "BETA"),
    ("FSW_STATE_ANG", dict(ALPHA=0.1, BETA=0, GAMMA=1), "unknown_signal", "GAMMA"),
    ("FSW_STATE_ANG", dict(ALPHA=4.0, BETA=0), "out_of_range", "ALPHA"),
    ("FSW_STATE_ANG", dict(ALPHA=math.nan, BETA=0), "out_of_range", "NaN"),
    ("TAM_SC", dict(BX=0, BY=0, BZ=0, STATUS=3), "out_of_range", "STATUS = 3"),
    ("TAM_SC", dict(BX=0, BY=0, BZ=0, STATUS="BROKEN"), "out_of_range", "label"),
    ("TAM_SC", dict(BX=0, BY=0, BZ=0, STATUS=1.5), "out_of_range", "label"),
    ("TAM_SC", dict(BX="x", BY=0, BZ=0, STATUS=0), "out_of_range", "BX"),
    ("TAM_SC", dict(BX=0, BY=0, BZ=0, STATUS=0, COUNTER=16), "out_of_range", "COUNTER"),
    ("TAM_SC", dict(BX=0, BY=0, BZ=0, STATUS=0, COUNTER=5.0), "out_of_range", "COUNTER"),
    ("TAM_SC", dict(BX=0, BY=0, BZ=0, STATUS=0, COUNTER=True), "out_of_range", "COUNTER"),
])
def test_encode_errors_are_frame_errors(name, values, reason, text):
    with pytest.raises(FrameError, match=text) as info:
        Codec().encode(name, **values)
    assert info.value.reason == reason


def test_saturate_clips_to_the_dbc_range():
    codec = Codec()
    f = codec.decode(codec.encode("TAM_SC", BX=1e6, BY=-1e6, BZ=0, STATUS=1, saturate=True))
    assert (f.signals["BX"], f.signals["BY"]) == (65534, -65536)


# ---------------------------------------------------------------------------- MAC (SecOC)
def _reference_mac(frame_id: int, data: bytes, freshness: int) -> int:
    """The MAC of protocols/secoc.py's docstring, computed here from its definition."""
    zeroed = bytearray(data)
    zeroed[3:6] = b"\x00\x00\x00"          # EDT_SWITCH_CMD's MAC: bits 24..47 = bytes 3..5
    msg = b"EDT-SecOC-1" + frame_id.to_bytes(2, "little") + bytes(zeroed[:7]) + \
        freshness.to_bytes(8, "little")
    return int.from_bytes(hmac.new(KEY, msg, hashlib.sha256).digest()[:3], "big")


def test_mac_is_the_truncated_hmac_of_the_secoc_input():
    msg = keyed().encode("EDT_SWITCH_CMD", SWITCH_CMD=1, REASON=2, STEP=0x1234, COUNTER=200)
    data = bytes(msg.data)
    assert int.from_bytes(data[3:6], "little") == _reference_mac(0x040, data, 0x1234)
    # The golden vector of the CRC covers the MAC: byte 7 is the E2E CRC over bytes 0..6.
    from protocols.e2e import frame_crc
    assert data[7] == frame_crc(0x040, data)


def test_mac_binds_payload_counter_and_full_step():
    codec = keyed()
    frame = codec.decode(codec.encode("EDT_SWITCH_CMD", SWITCH_CMD=0, REASON=1, STEP=70000))
    assert frame.signals["STEP"] == 70000 % 65536
    assert codec.verify(frame, 70000)                       # the full step is the freshness
    assert not codec.verify(frame, 70000 % 65536)           # the same low bits, another step
    assert not codec.verify(frame, 70001)
    assert not Codec(key=bytes(32)).verify(frame, 70000)    # another run's key
    assert not Codec().verify(frame, 70000)                 # no key: never verified
    from protocols.e2e import frame_crc
    # A flipped bit anywhere in bytes 0..6 (SWITCH_CMD, STEP, the MAC itself, the counter),
    # with the CRC made valid again: the MAC fails.
    for byte, bit in ((0, 0x01), (1, 0x10), (2, 0x10), (3, 0x01), (5, 0x80), (6, 0x10)):
        tampered = bytearray(frame.data)
        tampered[byte] ^= bit
        tampered[7] = frame_crc(0x40, tampered)
        forged = codec.decode(can.Message(arbitration_id=0x40, is_extended_id=False,
                                          data=tampered))
        assert not codec.verify(forged, 70000), byte


def test_authenticated_frame_needs_the_key_or_an_explicit_mac():
    with pytest.raises(FrameError, match="needs the run's key") as info:
        Codec().encode("EDT_SWITCH_CMD", SWITCH_CMD=1, REASON=0, STEP=5)
    assert info.value.reason == "no_key"
    msg = Codec().encode("EDT_SWITCH_CMD", SWITCH_CMD=1, REASON=0, STEP=5, MAC=0xABCDEF)
    assert Codec().decode(msg).mac == 0xABCDEF                # the injector's forged MAC
    with pytest.raises(FrameError, match="24-bit"):
        Codec().encode("EDT_SWITCH_CMD", SWITCH_CMD=1, REASON=0, STEP=5, MAC=1 << 24)


def test_a_frame_opts_in_by_carrying_mac_and_step(tmp_path):
    """The generic mechanism: any DBC frame with a MAC signal (and a STEP) is authenticated."""
    dbc = DBC_PATH.read_text().replace(
        ' SG_ STEP : 48|4@1+ (1,0) [0|15] "" PLANT\n SG_ COUNTER : 52|4@1+ (1,0) [0|15] "" PLANT\n'
        ' SG_ CRC : 56|8@1+ (1,0) [0|255] "" PLANT\n\nBO_ 513',
        ' SG_ STEP : 48|4@1+ (1,0) [0|15] "" PLANT\n SG_ COUNTER : 52|4@1+ (1,0) [0|15] "" PLANT\n'
        ' SG_ CRC : 56|8@1+ (1,0) [0|255] "" PLANT\n\nBO_ 513', 1)
    # FSW_STATE_RATE gets a 4-bit MAC in bits 44..47 (BETA_RATE shrinks to 20 bits).
    dbc = dbc.replace(' SG_ BETA_RATE : 24|24@1- (1e-08,0) [-0.08388608|0.08388607] "rad/s" PLANT',
                      ' SG_ BETA_RATE : 24|20@1- (1e-08,0) [-0.005|0.005] "rad/s" PLANT\n'
                      ' SG_ MAC : 44|4@1+ (1,0) [0|15] "" PLANT')
    path = tmp_path / "edt_mac.dbc"
    path.write_text(dbc)
    codec = Codec(path, key=KEY)
    assert codec.authenticated("FSW_STATE_RATE") and not codec.authenticated("FSW_STATE_ANG")
    frame = codec.decode(codec.encode("FSW_STATE_RATE", ALPHA_RATE=1e-4, BETA_RATE=0.0, STEP=9))
    assert codec.verify(frame, 9) and frame.mac is not None
    assert "MAC" not in frame.signals


# ------------------------------------------------------------------ cryptographic PDUs
def test_crypto_pdu_is_the_truncated_hmac_of_the_secured_frame():
    """PLANT_AUTH over TAM_SC: LINK, the step's low 8 bits and 40 bits of HMAC-SHA256 over
    label, ID (2 bytes LE), DLC, the 8 data bytes as sent and the full step (8 bytes LE),
    recomputed here with hmac/hashlib from the documented layout."""
    codec = keyed()
    tam = codec.encode("TAM_SC", BX=1000, BY=-2, BZ=65534, STATUS=1, COUNTER=3)
    pdu = codec.decode(codec.crypto_pdu(tam, 70000))
    assert pdu.name == "PLANT_AUTH" and codec.link_of(pdu) == "TAM_SC"
    assert pdu.signals["LINK"] == 1 and pdu.signals["STEP"] == 70000 % 256
    text = b"EDT-SecOC-PDU-1" + bytes((0x01, 0x01, 8)) + bytes(tam.data) + \
        (70000).to_bytes(8, "little")
    tag = hmac.new(KEY, text, hashlib.sha256).digest()
    assert pdu.signals["AUTHENTICATOR"] == int.from_bytes(tag[:5], "big")
    # the frame's bits 12..51 carry it (Intel order); the CRC covers it
    assert (int.from_bytes(pdu.data, "little") >> 12) & ((1 << 40) - 1) == \
        pdu.signals["AUTHENTICATOR"]


def test_crypto_pdu_binds_frame_bytes_step_and_key():
    codec = keyed()
    tam = codec.encode("TAM_TETHER", BX=100, BY=200, BZ=300, STATUS=0)
    frame, pdu = codec.decode(tam), codec.decode(codec.crypto_pdu(tam, 5))
    assert codec.verify_pdu(pdu, frame, 5)
    assert not codec.verify_pdu(pdu, frame, 5 + 256)       # the same low bits, another step
    assert not codec.verify_pdu(pdu, frame, 6)
    assert not Codec(key=bytes(32)).verify_pdu(pdu, frame, 5)   # another run's key
    assert not Codec().verify_pdu(pdu, frame, 5)                # no key
    other = codec.decode(codec.encode("TAM_TETHER", BX=102, BY=200, BZ=300, STATUS=0))
    assert not codec.verify_pdu(pdu, other, 5)              # another payload (and counter)
    sc = codec.decode(codec.encode("TAM_SC", BX=100, BY=200, BZ=300, STATUS=0))
    assert not codec.verify_pdu(pdu, sc, 5)                 # linked to TAM_TETHER only


def test_every_secured_frame_has_one_crypto_pdu_of_its_own_transmitter():
    codec = Codec()
    secured = {n: codec.secured_by(n) for n in codec.names if codec.secured_by(n)}
    assert secured == {"SIM_TIME": "PLANT_AUTH", "TAM_SC": "PLANT_AUTH",
                       "TAM_TETHER": "PLANT_AUTH", "EDT_HK": "PLANT_AUTH",
                       "FSW_STATE_ANG": "FSW_AUTH", "FSW_STATE_RATE": "FSW_AUTH",
                       "FSW_HEALTH": "FSW_AUTH", "FSW_PARAMS": "FSW_AUTH"}
    for name, pdu in secured.items():
        assert DB.get_message_by_name(name).senders == DB.get_message_by_name(pdu).senders
    with pytest.raises(FrameError) as exc:
        Codec().crypto_pdu(codec.encode("TAM_SC", BX=0, BY=0, BZ=0, STATUS=0), 1)
    assert exc.value.reason == "no_key"
