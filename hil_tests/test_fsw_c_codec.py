"""The C flight software's codec (firmware_sim/c: cantools' generated pack/unpack behind
codec.c's rules) against the bench's Python codec (protocols/codec.py), which defines the truth.

- encode: 100 000 random frames per frame of edt.dbc (every signal random at once: inside
  the range, on the raw grid, on half-LSB ties, at and beyond the edges, infinities, NaN,
  non-label enum values, steps to wrap), byte for byte, and the same verdict where one refuses;
- decode: 100 000 random payloads per frame (one in ten with a wrong CRC) plus 10 000 valid
  frames the encode test made: the same verdict (accepted / bad CRC / out of range) and the same values;
- cantools' own generated ``_encode`` differs from the Python codec where its issues #635
  (truncation instead of rounding) and #679 (a value outside an unsigned signal's range) say;
  the values below pin those differences, which codec.c does not have.

About 40 s on the shared 2-core machine (the Python codec encodes ~40 000 frames/s).
"""
from __future__ import annotations

import math

import can
import numpy as np
import pytest

from hil_tests.fsw_c_build import library
from protocols.codec import Codec, FrameError

N_FRAMES = 100_000
#: Of the valid frames the encode test made, decoded again by both (the random payloads are
#: mostly out of range for the frames with enums and narrow ranges).
N_DECODE_ENCODED = 10_000
SEED = 20261224
EDT_OK, EDT_E_BAD_CRC, EDT_E_OUT_OF_RANGE = 0, -2, -3


@pytest.fixture(scope="module")
def lib():
    return library()


@pytest.fixture(scope="module")
def codec():
    return Codec()


def _edges(sig) -> list[float]:
    lo, hi, lsb = float(sig.minimum), float(sig.maximum), float(sig.scale)
    return [lo, hi, 0.0, -0.0, lo - lsb / 2, hi + lsb / 2, math.nextafter(lo, -math.inf),
            math.nextafter(hi, math.inf), math.inf, -math.inf, lo * 10 - 1, hi * 10 + 1,
            lsb / 2, -lsb / 2, 1.5 * lsb, -2.5 * lsb, math.nan]


def _random_values(sig, n: int, rng) -> np.ndarray:
    """n random physical values of one cantools signal, in the categories of the docstring."""
    bits = sig.length
    if sig.name in ("COUNTER", "MAC", "CRC"):
        return rng.integers(0, 1 << bits, n).astype(float) if sig.name != "CRC" else np.zeros(n)
    if sig.name == "STEP":
        span = float(1 << bits)
        steps = rng.integers(-3 * (1 << bits), 3 * (1 << bits), n).astype(float)
        big = rng.integers(0, 1 << 40, n).astype(float)
        frac = rng.uniform(-3 * span, 3 * span, n)
        pick = rng.integers(0, 3, n)
        return np.where(pick == 0, steps, np.where(pick == 1, big, frac))
    lo, hi, lsb = float(sig.minimum), float(sig.maximum), float(sig.scale)
    if sig.choices:
        labels = np.array(sorted(int(k) for k in sig.choices), dtype=float)
        odd = np.array([lo - 1, hi + 1, lo + 0.5, hi - 0.5, math.nan, 1e9])
        pick = rng.integers(0, 8, n)
        return np.where(pick < 7, rng.choice(labels, n), rng.choice(odd, n))
    k_lo, k_hi = math.ceil(lo / lsb), math.floor(hi / lsb)
    grid = rng.integers(k_lo, k_hi + 1, n) * lsb
    cats = [rng.uniform(lo, hi, n), grid, grid + lsb / 2, rng.choice(np.array(_edges(sig)), n),
            rng.uniform(lo - (hi - lo) / 2, hi + (hi - lo) / 2, n)]
    pick = rng.integers(0, len(cats), n)
    return np.choose(pick, cats)


def _python_encode(codec, msg, values: np.ndarray):
    """The Python codec's bytes of each row (None where it refuses)."""
    names = [s.name for s in msg.signals]
    out = []
    for row in values.tolist():
        kw = {name: v for name, v in zip(names, row) if name != "CRC"}
        kw["COUNTER"] = int(kw["COUNTER"])
        if "MAC" in kw:
            kw["MAC"] = int(kw["MAC"])
        try:
            out.append(bytes(codec.encode(msg.name, saturate=True, **kw).data))
        except FrameError:
            out.append(None)
    return out


def _c_encode(lib, msg, values: np.ndarray):
    n = values.shape[0]
    phys = np.ascontiguousarray(values, dtype=np.float64)
    data = np.zeros((n, 8), dtype=np.uint8)
    rc = np.zeros(n, dtype=np.int32)
    lib.h_encode_many(msg.frame_id, n, phys.ctypes.data, data.ctypes.data,
                      rc.ctypes.data_as(__import__("ctypes").POINTER(__import__("ctypes").c_int)))
    return data, rc


def _c_decode(lib, msg, payloads: np.ndarray):
    import ctypes
    n = payloads.shape[0]
    data = np.ascontiguousarray(payloads, dtype=np.uint8)
    phys = np.zeros((n, len(msg.signals)), dtype=np.float64)
    rc = np.zeros(n, dtype=np.int32)
    lib.h_decode_many(msg.frame_id, n, data.ctypes.data, phys.ctypes.data,
                      rc.ctypes.data_as(ctypes.POINTER(ctypes.c_int)))
    return phys, rc


def test_signal_table_is_the_dbc(lib, codec):
    """The generated table names every signal of every frame in DBC order."""
    for msg in codec.db.messages:
        assert lib.h_nsig(msg.frame_id) == len(msg.signals)
        names = [lib.h_signal_name(msg.frame_id, j).decode() for j in range(len(msg.signals))]
        assert names == [s.name for s in msg.signals]


@pytest.mark.parametrize("name", Codec().names)
def test_encode_agrees_byte_for_byte(lib, codec, name):
    msg = codec.db.get_message_by_name(name)
    rng = np.random.default_rng([SEED, msg.frame_id])
    values = np.column_stack([_random_values(s, N_FRAMES, rng) for s in msg.signals])
    data, rc = _c_encode(lib, msg, values)
    expected = _python_encode(codec, msg, values)
    refused = [i for i, e in enumerate(expected) if e is None]
    assert [i for i in range(N_FRAMES) if rc[i] != EDT_OK] == refused
    assert set(rc[refused].tolist()) <= {EDT_E_OUT_OF_RANGE}
    bad = [(i, values[i].tolist(), expected[i].hex(), bytes(data[i]).hex())
           for i, e in enumerate(expected) if e is not None and bytes(data[i]) != e]
    assert not bad, f"{len(bad)} frames differ, first: {bad[:3]}"
    assert N_FRAMES - len(refused) > N_FRAMES // 2      # most rows are valid frames
    valid = [list(e) for e in expected if e is not None][:N_DECODE_ENCODED]
    _decode_agrees(lib, codec, msg, np.array(valid, dtype=np.uint8))


def _python_decode(codec, msg, payload: bytes):
    try:
        frame = codec.decode(can.Message(arbitration_id=msg.frame_id, is_extended_id=False,
                                         dlc=8, data=payload))
    except FrameError as exc:
        return {"bad_crc": EDT_E_BAD_CRC, "out_of_range": EDT_E_OUT_OF_RANGE}[exc.reason], None
    values = dict(frame.signals, COUNTER=frame.counter)
    if frame.mac is not None:
        values["MAC"] = frame.mac
    return EDT_OK, values


def _decode_agrees(lib, codec, msg, payloads: np.ndarray) -> None:
    phys, rc = _c_decode(lib, msg, payloads)
    names = [s.name for s in msg.signals]
    for i, row in enumerate(payloads):
        want_rc, want = _python_decode(codec, msg, bytes(row))
        assert rc[i] == want_rc, (msg.name, bytes(row).hex())
        if want is not None:
            got = {n: phys[i, j] for j, n in enumerate(names) if n != "CRC"}
            assert got == want, (msg.name, bytes(row).hex())


@pytest.mark.parametrize("name", Codec().names)
def test_decode_agrees_on_random_payloads(lib, codec, name):
    msg = codec.db.get_message_by_name(name)
    rng = np.random.default_rng([SEED, msg.frame_id, 2])
    payloads = rng.integers(0, 256, (N_FRAMES, 8), dtype=np.uint8)
    for row in payloads[: N_FRAMES * 9 // 10]:
        row[7] = lib.h_frame_crc(msg.frame_id, bytes(row))
    _decode_agrees(lib, codec, msg, payloads)


# cantools' generated _encode against the Python codec: (frame, signal, value, Python raw,
# cantools raw): truncation (#635) and a value beyond the signal's range (#679 and its kin)
CANTOOLS_TRAPS = [
    ("GND_CMD", "VALUE", 0.0029, 3, 2),              # 2.9 LSB: round 3, truncate 2
    ("GND_CMD", "VALUE", -0.0029, -3, -2),
    ("FSW_PARAMS", "P_TH", -0.0007, -1, 0),
    ("FSW_HEALTH", "V_TILDE", 0.00039, 2, 1),        # 1.95 LSB
    ("FSW_HEALTH", "NIS", 300.0, 4095, 6000 & 0xFFF),  # beyond 12 bits: wraps, not clipped
    ("FSW_HEALTH", "V_TILDE", -1.0, 0, 0),            # negative, unsigned: both 0 (#679 fix)
    ("EDT_HK", "CURRENT", -0.07, 0, 0),
]


def _raw_field(codec, name, signal, data: bytes) -> int:
    sig = codec.db.get_message_by_name(name).get_signal_by_name(signal)
    raw = (int.from_bytes(data, "little") >> sig.start) & ((1 << sig.length) - 1)
    if sig.is_signed and raw >> (sig.length - 1):
        raw -= 1 << sig.length
    return raw


@pytest.mark.parametrize("name, signal, value, python_raw, cantools_raw", CANTOOLS_TRAPS)
def test_cantools_encode_traps(lib, codec, name, signal, value, python_raw, cantools_raw):
    import ctypes
    msg = codec.db.get_message_by_name(name)
    phys = [0.0] * len(msg.signals)
    for j, s in enumerate(msg.signals):
        if s.choices:
            phys[j] = float(min(int(k) for k in s.choices))
        if s.name == signal:
            phys[j] = value
    arr = (ctypes.c_double * len(phys))(*phys)
    ours, theirs = ctypes.create_string_buffer(8), ctypes.create_string_buffer(8)
    assert lib.h_encode(msg.frame_id, arr, ours) == EDT_OK
    assert lib.h_encode_cantools(msg.frame_id, arr, theirs) == EDT_OK
    kw = {s.name: p for s, p in zip(msg.signals, phys) if s.name not in ("CRC",)}
    kw["COUNTER"] = 0
    if "MAC" in kw:
        kw["MAC"] = 0
    truth = bytes(codec.encode(name, saturate=True, **kw).data)
    assert ours.raw == truth
    assert _raw_field(codec, name, signal, truth) == python_raw
    assert _raw_field(codec, name, signal, theirs.raw) == cantools_raw
