"""End-to-end protection of bench frames: CRC-8 SAE-J1850, Data ID, rolling counters.

The scheme follows AUTOSAR E2E profile 1 in spirit ("both bytes" Data ID mode):

* **CRC**: CRC-8 SAE-J1850, polynomial 0x1D (x^8 + x^4 + x^3 + x^2 + 1), initial value 0xFF,
  final XOR 0xFF, no reflection (AUTOSAR ``Crc_CalculateCRC8``; reveng ``CRC-8/SAE-J1850``).
* **Data ID**: the frame's 11-bit CAN ID, as two bytes (low byte, high byte), is fed to the
  CRC before data bytes 0..6, so a payload copied under another ID fails the check.
* **Counter**: a rolling counter (4 bit, or 8 bit for the switch command) increments by one per
  transmitted frame of that ID and wraps to 0.

The receiver's counter check (:func:`check_counter`) classifies each new counter against the
last accepted one:

========  ====================================  ==========================================
delta     meaning                               receiver action
========  ====================================  ==========================================
0         the same frame again                  reject, ``counter_repeat``
1         the next frame                        accept
2..max    ``delta - 1`` frames were lost        accept, count a gap and the lost frames
> max     stale/out-of-order, or a gap too long reject, ``counter_jump``; re-synchronise
          to tell apart                         when the next frame follows the rejected one
========  ====================================  ==========================================

``delta = (new - last) mod 2**bits`` and ``max`` (the tolerated gap, AUTOSAR's
``MaxDeltaCounter``) defaults to ``2**bits // 2 - 1`` (7 for 4 bit, 127 for 8 bit): a frame
whose counter lies in the "behind" half of the circle is treated as late rather than as a
long gap.

Pure functions and a tiny counter class; no I/O.
"""
from __future__ import annotations

from enum import Enum

CRC8_POLY = 0x1D
CRC8_INIT = 0xFF
CRC8_XOROUT = 0xFF

#: AUTOSAR SWS CRC Library, CRC-8 SAE-J1850 check table: (input bytes, CRC). Also printed in
#: docs/protocol.md; the tests carry their own copy.
AUTOSAR_CRC8_VECTORS: tuple[tuple[bytes, int], ...] = (
    (bytes.fromhex("00000000"), 0x59),
    (bytes.fromhex("F20183"), 0x37),
    (bytes.fromhex("0FAA0055"), 0x79),
    (bytes.fromhex("00FF5511"), 0xB8),
    (bytes.fromhex("332255AABBCCDDEEFF"), 0xCB),
    (bytes.fromhex("926B55"), 0x8C),
    (bytes.fromhex("FFFFFFFF"), 0x74),
)


def _make_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_TABLE = _make_table(CRC8_POLY)


def crc8_sae_j1850(data: bytes | bytearray | memoryview) -> int:
    """CRC-8 SAE-J1850 of ``data`` (poly 0x1D, init 0xFF, xor-out 0xFF), table-driven.

    Parameters
    ----------
    data : bytes-like
        The bytes to protect.

    Returns
    -------
    int
        The CRC, 0..255. ``crc8_sae_j1850(b"123456789") == 0x4B`` (the reveng check value).
    """
    crc = CRC8_INIT
    table = _TABLE
    for byte in data:
        crc = table[crc ^ byte]
    return crc ^ CRC8_XOROUT


def data_id_bytes(can_id: int) -> bytes:
    """The Data ID prepended to the CRC input: the 11-bit CAN ID as (low byte, high byte)."""
    if not 0 <= can_id <= 0x7FF:
        raise ValueError(f"CAN ID 0x{can_id:X} is not an 11-bit standard ID (0..0x7FF)")
    return bytes((can_id & 0xFF, can_id >> 8))


#: Two bytes at a time: ``_TABLE2[(crc ^ a) << 8 | b] == _TABLE[_TABLE[crc ^ a] ^ b]``.
_TABLE2 = tuple(_TABLE[_TABLE[i >> 8] ^ (i & 0xFF)] for i in range(1 << 16))


def frame_crc(can_id: int, data: bytes | bytearray | memoryview) -> int:
    """The E2E CRC of one bench frame: over ``data_id_bytes(can_id)`` then ``data[0:7]``.

    ``data`` may be the full 8-byte payload (its last byte, the CRC slot, is ignored) or just
    the first 7 bytes. Two bytes per table look-up (:data:`_TABLE2`); the same value as
    :func:`frame_crc_bytewise` (``hil_tests/test_protocol_e2e.py``).
    """
    if len(data) < 7 or not 0 <= can_id <= 0x7FF:
        return frame_crc_bytewise(can_id, data)
    t2 = _TABLE2
    crc = t2[((CRC8_INIT ^ (can_id & 0xFF)) << 8) | (can_id >> 8)]
    crc = t2[((crc ^ data[0]) << 8) | data[1]]
    crc = t2[((crc ^ data[2]) << 8) | data[3]]
    crc = t2[((crc ^ data[4]) << 8) | data[5]]
    return _TABLE[crc ^ data[6]] ^ CRC8_XOROUT


def frame_crc_bytewise(can_id: int, data: bytes | bytearray | memoryview) -> int:
    """:func:`frame_crc` one byte per look-up (the reference)."""
    crc = _TABLE[_TABLE[CRC8_INIT ^ (can_id & 0xFF)] ^ (can_id >> 8)]
    table = _TABLE
    for byte in data[:7]:
        crc = table[crc ^ byte]
    return crc ^ CRC8_XOROUT


class CounterCheck(str, Enum):
    """Outcome of :func:`check_counter`."""

    FIRST = "first"      # no previous counter: accept
    OK = "ok"            # delta 1: accept
    GAP = "gap"          # 2..max_delta: accept, frames were lost
    REPEAT = "repeat"    # delta 0: reject
    JUMP = "jump"        # beyond max_delta: reject (stale or unknowable gap)


def default_max_delta(bits: int) -> int:
    """The tolerated counter gap for a ``bits``-bit counter: half the circle minus one."""
    return (1 << bits) // 2 - 1


def check_counter(last: int | None, new: int, bits: int, max_delta: int | None = None
                  ) -> tuple[CounterCheck, int]:
    """Classify a received rolling counter against the last accepted one.

    Parameters
    ----------
    last : int or None
        Counter of the last accepted frame of this ID, or None before the first.
    new : int
        Counter of the frame just received.
    bits : int
        Counter width (4 or 8).
    max_delta : int, optional
        Largest delta still accepted as a gap; default :func:`default_max_delta`.

    Returns
    -------
    (CounterCheck, int)
        The outcome and the delta ``(new - last) mod 2**bits`` (0 for FIRST).
    """
    if last is None:
        return CounterCheck.FIRST, 0
    modulus = 1 << bits
    delta = (new - last) % modulus
    if max_delta is None:
        max_delta = modulus // 2 - 1
    if delta == 1:
        return CounterCheck.OK, 1
    if delta == 0:
        return CounterCheck.REPEAT, 0
    if delta <= max_delta:
        return CounterCheck.GAP, delta
    return CounterCheck.JUMP, delta


class RollingCounter:
    """Transmit-side rolling counter: 0, 1, ..., 2**bits - 1, 0, ...

    Parameters
    ----------
    bits : int
        Counter width in bits (4 or 8 on this bus).
    start : int
        First value returned by :meth:`next`.
    """

    __slots__ = ("bits", "_modulus", "_value")

    def __init__(self, bits: int, start: int = 0) -> None:
        if bits <= 0:
            raise ValueError(f"counter width must be positive (got {bits})")
        self.bits = bits
        self._modulus = 1 << bits
        self._value = start % self._modulus

    def next(self) -> int:
        """Return the current value and advance by one (wrapping)."""
        value = self._value
        self._value = (value + 1) % self._modulus
        return value

    def peek(self) -> int:
        """The value the next :meth:`next` call returns."""
        return self._value

    def set(self, value: int) -> None:
        """Make ``value`` the last one sent: the next call returns ``value + 1``."""
        self._value = (value + 1) % self._modulus
