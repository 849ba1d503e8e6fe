"""E2E layer: CRC-8 SAE-J1850 against published vectors and a bitwise reference; counters."""
from __future__ import annotations

import random

import pytest
from hypothesis import given, strategies as st

# The independent reference: the textbook MSB-first shift register, one bit at a time, of the
# flight software written from docs/icd.md alone (ICD 5.1), not protocols.e2e.
from fsw_doubles.icd_minimal import crc8_j1850 as crc8_bitwise
from protocols.e2e import (CounterCheck, RollingCounter, check_counter, crc8_sae_j1850,
                           data_id_bytes, default_max_delta, frame_crc, frame_crc_bytewise)

# AUTOSAR SWS CRC Library (R4.x), CRC-8 SAE-J1850 "check" table, copied from the specification.
AUTOSAR_VECTORS = [
    ("00 00 00 00", 0x59),
    ("F2 01 83", 0x37),
    ("0F AA 00 55", 0x79),
    ("00 FF 55 11", 0xB8),
    ("33 22 55 AA BB CC DD EE FF", 0xCB),
    ("92 6B 55", 0x8C),
    ("FF FF FF FF", 0x74),
]


@pytest.mark.parametrize("hex_in, expected", AUTOSAR_VECTORS)
def test_crc_autosar_vectors(hex_in, expected):
    assert crc8_sae_j1850(bytes.fromhex(hex_in)) == expected
    assert crc8_bitwise(bytes.fromhex(hex_in)) == expected  # the reference itself is right


def test_crc_reveng_check_value():
    # reveng catalogue, CRC-8/SAE-J1850: check = 0x4B over the ASCII "123456789".
    assert crc8_sae_j1850(b"123456789") == 0x4B


@given(st.binary(min_size=0, max_size=64))
def test_crc_table_equals_bitwise(data):
    assert crc8_sae_j1850(data) == crc8_bitwise(data)


@given(st.integers(0, 0x7FF), st.binary(min_size=8, max_size=8))
def test_frame_crc_is_data_id_low_high_then_bytes_0_to_6(can_id, data):
    expected = crc8_bitwise(bytes([can_id & 0xFF, can_id >> 8]) + data[:7])
    assert frame_crc(can_id, data) == expected
    assert frame_crc(can_id, data[:7]) == expected  # the CRC slot is ignored


def test_two_byte_table_crc_equals_the_bytewise_one():
    """frame_crc (two bytes per look-up) against frame_crc_bytewise: every ID, random data,
    short payloads too (those take the bytewise path)."""
    rng = random.Random(1850)
    for can_id in range(0x800):
        data = rng.randbytes(8)
        assert frame_crc(can_id, data) == frame_crc_bytewise(can_id, data)
        assert frame_crc(can_id, bytearray(data)) == frame_crc_bytewise(can_id, data)
    for n in range(0, 8):
        data = rng.randbytes(n)
        assert frame_crc(0x101, data) == frame_crc_bytewise(0x101, data) == \
            crc8_bitwise(bytes([0x01, 0x01]) + data[:7])


def test_data_id_rejects_extended_ids():
    assert data_id_bytes(0x101) == b"\x01\x01"
    with pytest.raises(ValueError, match="11-bit"):
        data_id_bytes(0x800)


def test_crc_detects_every_single_bit_error_in_a_frame():
    rng = random.Random(7)
    for _ in range(50):
        can_id = rng.randrange(0x800)
        data = bytes(rng.randrange(256) for _ in range(7))
        good = frame_crc(can_id, data)
        for bit in range(56):
            bad = bytearray(data)
            bad[bit // 8] ^= 1 << (bit % 8)
            assert frame_crc(can_id, bad) != good


def test_same_payload_under_another_id_fails():
    data = bytes(range(7))
    assert frame_crc(0x101, data) != frame_crc(0x102, data)


@pytest.mark.parametrize("bits", [4, 8])
def test_rolling_counter_wraps(bits):
    c = RollingCounter(bits)
    values = [c.next() for _ in range(3 * (1 << bits))]
    assert values == [i % (1 << bits) for i in range(3 * (1 << bits))]


def test_rolling_counter_set_continues_after_value():
    c = RollingCounter(4)
    c.set(15)
    assert c.next() == 0 and c.peek() == 1


@pytest.mark.parametrize("bits", [4, 8])
def test_check_counter_classes(bits):
    m = 1 << bits
    md = default_max_delta(bits)
    assert md == m // 2 - 1
    assert check_counter(None, 3, bits) == (CounterCheck.FIRST, 0)
    assert check_counter(m - 1, 0, bits) == (CounterCheck.OK, 1)          # wrap is continuous
    assert check_counter(5, 5, bits) == (CounterCheck.REPEAT, 0)
    assert check_counter(5, (5 + 2) % m, bits) == (CounterCheck.GAP, 2)
    assert check_counter(5, (5 + md) % m, bits) == (CounterCheck.GAP, md)
    assert check_counter(5, (5 + md + 1) % m, bits) == (CounterCheck.JUMP, md + 1)
    assert check_counter(5, 4, bits) == (CounterCheck.JUMP, m - 1)        # one behind: stale
    assert check_counter(5, 9, bits, max_delta=3)[0] is CounterCheck.JUMP
