"""Receiver: every class of bad frame counted under its reason; a 100 000-frame fuzz."""
from __future__ import annotations

import json
import logging
import random

import can
import cantools
import pytest

# Independent CRC-8 SAE-J1850 reference (ICD 5.1, bit by bit; not protocols.e2e), checked
# against the AUTOSAR vectors in test_protocol_e2e.
from fsw_doubles.icd_minimal import crc8_j1850 as crc8_bitwise
from protocols.codec import DBC_PATH, REJECT_REASONS, Codec
from protocols.receiver import Receiver

DB = cantools.database.load_file(str(DBC_PATH))
KNOWN_IDS = {m.frame_id for m in DB.messages}
FUZZ_KEY = bytes(range(100, 132))


def _register(byte: int) -> int:
    """One byte through the bare MSB-first shift register (poly 0x1D), bit by bit."""
    for _ in range(8):
        byte = ((byte << 1) ^ 0x1D) & 0xFF if byte & 0x80 else (byte << 1) & 0xFF
    return byte


# The fuzz oracle needs speed: the same register, tabulated here from the bit loop above
# (not taken from protocols.e2e), equal to crc8_bitwise by construction.
_ORACLE_TABLE = [_register(b) for b in range(256)]


def crc8_fast(data: bytes) -> int:
    crc = 0xFF
    for byte in data:
        crc = _ORACLE_TABLE[crc ^ byte]
    return crc ^ 0xFF


def with_crc(frame_id: int, first7: bytes) -> bytes:
    return first7 + bytes([crc8_bitwise(bytes([frame_id & 0xFF, frame_id >> 8]) + first7)])


def tam(counter: int, status: int = 0, frame_id: int = 0x101) -> can.Message:
    """A TAM frame built by hand: BX = BY = BZ = 0, byte 6 = STATUS | COUNTER << 4."""
    return can.Message(arbitration_id=frame_id, is_extended_id=False,
                       data=with_crc(frame_id, bytes(6) + bytes([status | counter << 4])))


def only(rx: Receiver, reason: str, n: int = 1) -> bool:
    return rx.rejects[reason] == n and rx.rejected_total == n


# ---------------------------------------------------------------- each reason, deliberately
@pytest.mark.parametrize("reason, msg", [
    ("unknown_id", can.Message(arbitration_id=0x7FF, is_extended_id=False, data=bytes(8))),
    ("extended_id", can.Message(arbitration_id=0x101, is_extended_id=True,
                                data=with_crc(0x101, bytes(7)))),
    ("remote_or_error_frame", can.Message(arbitration_id=0x101, is_extended_id=False,
                                          is_remote_frame=True, dlc=8)),
    ("remote_or_error_frame", can.Message(is_error_frame=True)),
    ("bad_dlc", can.Message(arbitration_id=0x101, is_extended_id=False, data=bytes(7))),
    ("bad_dlc", can.Message(arbitration_id=0x101, is_extended_id=False, is_fd=True,
                            data=with_crc(0x101, bytes(7)))),
    ("bad_crc", can.Message(arbitration_id=0x101, is_extended_id=False,
                            data=with_crc(0x101, bytes(7))[:7] + b"\x00")),
    # STATUS = 3 has no label in VAL_ 257 STATUS.
    ("out_of_range", tam(counter=0, status=3)),
    # ALPHA raw 4 000 000 = 4 rad, beyond the DBC's +-pi: 0x3D0900 little endian.
    ("out_of_range", can.Message(arbitration_id=0x200, is_extended_id=False,
                                 data=with_crc(0x200, bytes.fromhex("00093D00000000")))),
    # REASON 9 has no label in VAL_ 64 REASON: byte 0 = 9 << 1.
    ("out_of_range", can.Message(arbitration_id=0x040, is_extended_id=False,
                                 data=with_crc(0x040, bytes.fromhex("12000000000000")))),
])
def test_each_bad_frame_is_rejected_under_its_reason(reason, msg):
    rx = Receiver(Codec())
    assert rx.feed(msg) is None
    assert only(rx, reason)
    assert rx.accepted_total == 0


def test_a_payload_copied_to_another_id_fails_the_crc():
    good = tam(counter=0)
    moved = can.Message(arbitration_id=0x102, is_extended_id=False, data=good.data)
    rx = Receiver(Codec())
    assert rx.feed(moved) is None and only(rx, "bad_crc")
    assert rx.rejects_by_frame == {"TAM_TETHER": {"bad_crc": 1}}


def test_counter_repeat_is_rejected():
    rx = Receiver(Codec())
    assert rx.feed(tam(5)) is not None
    assert rx.feed(tam(5)) is None and only(rx, "counter_repeat")


def test_counter_wrap_is_continuous():
    rx = Receiver(Codec())
    frames = [rx.feed(tam(c % 16)) for c in range(40)]
    assert all(f is not None for f in frames)
    assert rx.rejected_total == 0 and rx.gaps["TAM_SC"] == 0


def test_small_gap_is_accepted_and_counted():
    rx = Receiver(Codec())
    rx.feed(tam(0))
    assert rx.feed(tam(3)) is not None       # frames 1 and 2 lost
    assert rx.gaps["TAM_SC"] == 1 and rx.lost_frames["TAM_SC"] == 2 and rx.rejected_total == 0


def test_stale_frame_is_a_counter_jump_and_resync_costs_one_frame():
    rx = Receiver(Codec())
    for c in (0, 1, 2):
        rx.feed(tam(c))
    assert rx.feed(tam(1)) is None and only(rx, "counter_jump")   # one behind: late frame
    assert rx.feed(tam(3)) is not None                            # the stream goes on
    # A sender restart far ahead: the first is rejected, the next one re-synchronises.
    assert rx.feed(tam(12)) is None and rx.rejects["counter_jump"] == 2
    assert rx.feed(tam(13)) is not None and rx.resyncs["TAM_SC"] == 1


def test_counters_are_per_frame():
    rx = Receiver(Codec())
    assert rx.feed(tam(4, frame_id=0x101)) is not None
    assert rx.feed(tam(4, frame_id=0x102)) is not None   # same counter, other ID: fine
    assert rx.rejected_total == 0


def test_none_and_garbage_never_raise():
    rx = Receiver(Codec())
    assert rx.feed(None) is None and rx.rejected_total == 0
    assert rx.feed("not a message") is None
    assert rx.rejects["decode_error"] == 1


def test_reject_log_is_rate_limited():
    records: list[str] = []

    class ListHandler(logging.Handler):
        def emit(self, record):
            records.append(record.getMessage())

    logger = logging.getLogger("test_protocol_receiver.rate")
    logger.propagate = False
    logger.addHandler(ListHandler())
    now = [0.0]
    rx = Receiver(Codec(), logger=logger, log_interval_s=1.0, clock=lambda: now[0])
    bad = can.Message(arbitration_id=0x7FF, is_extended_id=False, data=bytes(8))
    for _ in range(5):
        rx.feed(bad)
    rx.feed(tam(0, status=3))                     # another reason logs at once
    now[0] = 1.5
    rx.feed(bad)
    assert len(records) == 3
    assert records[0].startswith("rejected 0x7FF: unknown_id")
    assert "out_of_range" in records[1]
    assert "+4 more unknown_id suppressed" in records[2]
    assert rx.rejects["unknown_id"] == 6       # counting is never rate-limited


def test_stats_are_json():
    rx = Receiver(Codec())
    rx.feed(tam(0))
    rx.feed(tam(0))
    rx.feed(can.Message(arbitration_id=0x7AB, is_extended_id=False, data=bytes(8)))
    stats = json.loads(json.dumps(rx.stats()))
    assert stats["accepted"]["TAM_SC"] == 1 and stats["rejects"]["counter_repeat"] == 1
    assert stats["unknown_ids"] == {"0x7AB": 1}
    assert set(stats["rejects"]) == set(REJECT_REASONS)


def test_the_first_rejects_of_each_reason_are_kept_through_a_flood():
    """What a verdict rests on stays readable (stats' first_rejects): a flood of one reason
    neither pushes out its own first lines nor another reason's, and a deferred frame
    refused by a holding pen names its STEP."""
    rx = Receiver(Codec())
    rx.feed(tam(0))
    rx.feed(tam(0))                                     # one counter repeat first
    for _ in range(40):                                 # then a flood of unknown IDs
        rx.feed(can.Message(arbitration_id=0x7AB, is_extended_id=False, data=bytes(8)))
    health = Codec().decode(Codec().encode("FSW_HEALTH", V_TILDE=0.1, NIS=1.0, DIVERGED=0,
                                           RESETS=0, TAM_SC_MISSING=0, TAM_TET_MISSING=0,
                                           CONVERGED=1, STEP=2500))
    rx.refuse(health, "bad_mac", "not followed by its FSW_AUTH")
    first = rx.stats()["first_rejects"]
    assert len(first["unknown_id"]) == 5
    assert len(first["counter_repeat"]) == 1
    assert first["counter_repeat"][0].startswith("rejected TAM_SC: counter_repeat")
    assert first["bad_mac"] == ["rejected FSW_HEALTH: bad_mac (not followed by its FSW_AUTH; "
                                "STEP 2500)"]
    assert not any("counter_repeat" in line for line in rx.recent)   # the flood's alone


# ---------------------------------------------------------------- fuzz
N_FUZZ = 100_000


def _oracle(msg: can.Message) -> str:
    """Independent classification of the stateless checks, in the documented order."""
    if msg.is_error_frame or msg.is_remote_frame:
        return "remote_or_error_frame"
    if msg.is_extended_id:
        return "extended_id"
    if msg.arbitration_id not in KNOWN_IDS:
        return "unknown_id"
    if msg.dlc != 8 or len(msg.data) != 8 or msg.is_fd:
        return "bad_dlc"
    fid, data = msg.arbitration_id, bytes(msg.data)
    if crc8_fast(bytes([fid & 0xFF, fid >> 8]) + data[:7]) != data[7]:
        return "bad_crc"
    # Range check through cantools and the DBC directly (not the codec's own tables).
    mdef = DB.get_message_by_frame_id(fid)
    raw = mdef.decode(data, decode_choices=False, scaling=False)
    for sig in mdef.signals:
        value = raw[sig.name] * sig.scale + sig.offset
        if sig.choices and raw[sig.name] not in sig.choices:
            return "out_of_range"
        if value < sig.minimum - sig.scale / 2 or value > sig.maximum + sig.scale / 2:
            return "out_of_range"
    if "MAC" in raw:
        # SecOC MAC (protocols/secoc.py), recomputed here from its definition with the
        # frame's own STEP as freshness (the receiver's default).
        import hashlib
        import hmac
        mac = mdef.get_signal_by_name("MAC")
        bits = int.from_bytes(data, "little") & ~(((1 << mac.length) - 1) << mac.start)
        zeroed = bits.to_bytes(8, "little")[:7]
        tag = hmac.new(FUZZ_KEY, b"EDT-SecOC-1" + fid.to_bytes(2, "little") + zeroed +
                       int(raw["STEP"]).to_bytes(8, "little"), hashlib.sha256).digest()
        if int.from_bytes(tag, "big") >> (256 - mac.length) != raw["MAC"]:
            return "bad_mac"
    return "valid"


def _random_frames(n: int, seed: int):
    rng = random.Random(seed)
    codec = Codec(key=FUZZ_KEY)
    names = codec.names
    known = sorted(KNOWN_IDS)
    last_valid = None
    pool: list[can.Message] = []
    for _ in range(n):
        kind = rng.random()
        if kind < 0.05:          # noise under a bench ID with a correct CRC: range checks
            fid = rng.choice(known)
            yield can.Message(arbitration_id=fid, is_extended_id=False,
                              data=with_crc(fid, rng.randbytes(7)))
            continue
        if kind < 0.35:          # random frame, biased to the bench's IDs
            extended = rng.random() < 0.05
            fid = rng.getrandbits(29) if extended else (
                rng.choice(known) if rng.random() < 0.6 else rng.getrandbits(11))
            dlc = 8 if rng.random() < 0.7 else rng.randrange(9)
            yield can.Message(arbitration_id=fid, is_extended_id=extended,
                              is_remote_frame=rng.random() < 0.01,
                              is_error_frame=rng.random() < 0.01, dlc=dlc,
                              data=rng.randbytes(dlc))
            continue
        if kind < 0.55 or not pool:
            # a fresh valid frame of a random kind, random in-range values, the codec's
            # rolling counter (continuity varies with the mix)
            name = rng.choice(names)
            values = {}
            for sig in codec.spec(name).signals:
                if sig.choices:
                    values[sig.name] = rng.choice(sorted(sig.choices))
                else:
                    values[sig.name] = rng.uniform(sig.minimum, sig.maximum)
            msg = codec.encode(name, **values)
            if len(pool) < 512:
                pool.append(msg)
            else:
                pool[rng.randrange(512)] = msg
            last_valid = msg
            yield msg
            continue
        msg = rng.choice(pool)   # mutations start from an earlier valid frame
        if kind < 0.75:                               # 1..3 flipped bits anywhere
            data = bytearray(msg.data)
            for _ in range(rng.randint(1, 3)):
                bit = rng.randrange(64)
                data[bit // 8] ^= 1 << (bit % 8)
            yield can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False,
                              data=data)
        elif kind < 0.82:                             # truncated
            cut = rng.randrange(8)
            yield can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False,
                              dlc=cut, data=msg.data[:cut])
        elif kind < 0.89:                             # moved to another ID (incl. unknown)
            fid = rng.choice(known + [rng.getrandbits(11)])
            yield can.Message(arbitration_id=fid, is_extended_id=False, data=msg.data)
        elif kind < 0.95:                             # replay of the last valid frame
            yield last_valid
        else:                                         # an old frame again: repeat or stale
            yield msg


def test_oracle_crc_matches_bitwise():
    rng = random.Random(1)
    for _ in range(2000):
        data = rng.randbytes(9)
        assert crc8_fast(data) == crc8_bitwise(data)


def test_fuzz_100k_frames_no_exception_and_right_reasons():
    rx = Receiver(Codec(key=FUZZ_KEY))
    expected = dict.fromkeys(REJECT_REASONS, 0)
    valid = 0
    returned_bad = 0
    for msg in _random_frames(N_FUZZ, seed=20261214):
        verdict = _oracle(msg)
        frame = rx.feed(msg)                 # any exception here fails the test
        if verdict == "valid":
            valid += 1
        else:
            expected[verdict] += 1
            returned_bad += frame is not None
    assert returned_bad == 0                  # a bad frame is never handed out
    for reason in ("remote_or_error_frame", "extended_id", "unknown_id", "bad_dlc", "bad_crc",
                   "out_of_range", "bad_mac"):
        assert rx.rejects[reason] == expected[reason], reason
    assert rx.rejects["decode_error"] == 0
    # Frames with a good CRC and values in range are accepted or fail only the counter check.
    assert rx.accepted_total + rx.rejects["counter_repeat"] + rx.rejects["counter_jump"] == valid
    assert rx.accepted_total + rx.rejected_total == N_FUZZ
    # The mix must exercise every class (else the fuzz proves little).
    assert min(expected[r] for r in expected if r not in (
        "decode_error", "counter_repeat", "counter_jump", "foreign", "implausible",
        "unjudged_after_loss")) > 50          # no loss here: nothing is unjudged
    assert rx.rejects["counter_repeat"] > 50 and rx.rejects["counter_jump"] > 50
