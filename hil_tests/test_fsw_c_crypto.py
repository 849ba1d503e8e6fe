"""The C flight software's SHA-256, HMAC-SHA256, SecOC MACs, key file, CRC and counters
(firmware_sim/c) against their references: the RFC 4231 and FIPS 180-4 vectors, Python's
``hashlib``/``hmac`` on random keys and messages, and the bench's own Python modules
(protocols/secoc.py, protocols/e2e.py), which define the bus. About 3 s.
"""
from __future__ import annotations

import ctypes
import hashlib
import hmac
import random

import pytest

from hil_tests.fsw_c_build import library
from protocols import e2e, secoc

# RFC 4231 section 4: (key, data, HMAC-SHA-256); test case 5's output is truncated to 128 bits.
RFC4231 = [
    (b"\x0b" * 20, b"Hi There",
     "b0344c61d8db38535ca8afceaf0bf12b881dc200c9833da726e9376c2e32cff7"),
    (b"Jefe", b"what do ya want for nothing?",
     "5bdcc146bf60754e6a042426089575c75a003f089d2739839dec58b964ec3843"),
    (b"\xaa" * 20, b"\xdd" * 50,
     "773ea91e36800e46854db8ebd09181a72959098b3ef8c122d9635514ced565fe"),
    (bytes(range(1, 26)), b"\xcd" * 50,
     "82558a389a443c0ea4cc819899f2083a85f0faa3e578f8077a2e3ff46729665b"),
    (b"\x0c" * 20, b"Test With Truncation", "a3b6167473100ee06e0c796c2955552b"),
    (b"\xaa" * 131, b"Test Using Larger Than Block-Size Key - Hash Key First",
     "60e431591ee0b67f0d8a26aacbf5b77f8e0bc6213728c5140546040f0ee37f54"),
    (b"\xaa" * 131, b"This is a test using a larger than block-size key and a larger than "
     b"block-size data. The key needs to be hashed before being used by the HMAC algorithm.",
     "9b09ffa71b942fcb27635fbcd5b0e944bfdc63644f0713938a7f51535c3a35e2"),
]
# FIPS 180-4 examples (NIST CSRC "SHA256.pdf", "SHA256_2.pdf")
FIPS_SHA256 = [
    (b"abc", "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"),
    (b"abcdbcdecdefdefgefghfghighijhijkijkljklmklmnlmnomnopnopq",
     "248d6a61d20638b8e5c026930c3e6039a33ce45964ff2167f6ecedd419db06c1"),
    (b"", "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"),
]


@pytest.fixture(scope="module")
def lib():
    return library()


def _hmac_c(lib, key: bytes, msg: bytes) -> bytes:
    out = ctypes.create_string_buffer(32)
    lib.h_hmac(key, len(key), msg, len(msg), out)
    return out.raw


def _sha_c(lib, msg: bytes) -> bytes:
    out = ctypes.create_string_buffer(32)
    lib.h_sha256(msg, len(msg), out)
    return out.raw


@pytest.mark.parametrize("key, msg, tag", RFC4231)
def test_hmac_rfc4231(lib, key, msg, tag):
    assert _hmac_c(lib, key, msg).hex()[: len(tag)] == tag


@pytest.mark.parametrize("msg, digest", FIPS_SHA256)
def test_sha256_fips(lib, msg, digest):
    assert _sha_c(lib, msg).hex() == digest


def test_sha256_million_a(lib):
    assert _sha_c(lib, b"a" * 1_000_000).hex() == \
        "cdc76e5c9914fb9281a1c7e284d73e67f1809a48a497200e046d39ccc7112cd0"


def test_hmac_and_sha_against_python_on_random_inputs(lib):
    """Every key length 0..200 and message length 0..300 (the block edges 55/56/64 and
    the hashed long key among them), random bytes."""
    rng = random.Random(4231)
    for key_len in range(201):
        for msg_len in (0, 1, 55, 56, 63, 64, 65, 119, 120, 128, rng.randrange(301)):
            key, msg = rng.randbytes(key_len), rng.randbytes(msg_len)
            assert _hmac_c(lib, key, msg) == hmac.new(key, msg, hashlib.sha256).digest()
            assert _sha_c(lib, msg) == hashlib.sha256(msg).digest()


def test_secoc_macs_against_protocols_secoc(lib):
    rng = random.Random(68)
    for _ in range(3000):
        key = rng.randbytes(32)
        frame_id = rng.randrange(0x800)
        data = rng.randbytes(8)
        fresh = rng.choice([0, 1, 255, 256, 65535, 65536, rng.randrange(1 << 40),
                            (1 << 63) - 1])
        bits = rng.choice([24, 40, 1, 64])
        assert lib.h_mac(key, frame_id, data[:7], fresh, bits) == \
            secoc.mac(key, frame_id, data[:7], fresh, bits)
        assert lib.h_pdu_mac(key, frame_id, data, 8, fresh, bits) == \
            secoc.pdu_mac(key, frame_id, data, fresh, bits)


def test_full_step_against_protocols_secoc(lib):
    rng = random.Random(9)
    for _ in range(20000):
        bits = rng.choice([4, 8, 16])
        lo = rng.randrange(1 << bits)
        ref = rng.randrange(-300, 1 << 20)
        assert lib.h_full_step(lo, ref, bits) == secoc.full_step(lo, ref, bits)


def _load_c(lib, path):
    key = ctypes.create_string_buffer(32)
    err = ctypes.create_string_buffer(512)
    rc = lib.h_load_key(str(path).encode(), key, err, len(err))
    return rc, key.raw, err.value.decode()


def test_key_file_as_protocols_secoc_reads_it(lib, tmp_path):
    good = tmp_path / "good.key"
    key = secoc.write_key_file(good)
    assert _load_c(lib, good) == (0, key, "")
    spaced = tmp_path / "spaced.key"                 # bytes.fromhex skips whitespace
    spaced.write_text("  " + " ".join(f"{b:02x}" for b in key).upper() + "\n\n")
    spaced.chmod(0o600)
    assert secoc.load_key_file(spaced) == key
    assert _load_c(lib, spaced)[:2] == (0, key)


@pytest.mark.parametrize("text, mode, why", [
    ("ab" * 32, 0o644, "can be read by others"),
    ("ab" * 31, 0o600, "must hold 64 hex digits"),
    ("ab" * 33, 0o600, "must hold 64 hex digits"),
    ("zz" * 32, 0o600, "must hold 64 hex digits"),
    ("a" + "ab" * 32, 0o600, "must hold 64 hex digits"),
])
def test_key_file_refusals_match(lib, tmp_path, text, mode, why):
    path = tmp_path / "k.key"
    path.write_text(text)
    path.chmod(mode)
    with pytest.raises(secoc.KeyFileError, match=why):
        secoc.load_key_file(path)
    rc, _key, err = _load_c(lib, path)
    assert rc == -1 and why in err


def test_key_file_missing_and_not_regular(lib, tmp_path):
    assert "No such file" in _load_c(lib, tmp_path / "none.key")[2]
    assert "not a regular file" in _load_c(lib, tmp_path)[2]


def test_crc8_vectors_and_frame_crc(lib):
    for data, crc in e2e.AUTOSAR_CRC8_VECTORS:
        assert lib.h_crc8(data, len(data)) == crc
    assert lib.h_crc8(b"123456789", 9) == 0x4B
    rng = random.Random(1850)
    for _ in range(20000):
        frame_id, data = rng.randrange(0x800), rng.randbytes(8)
        assert lib.h_frame_crc(frame_id, data) == e2e.frame_crc(frame_id, data)


@pytest.mark.parametrize("bits", [4, 8])
def test_counter_check_as_the_receiver(lib, bits):
    """Random counter sequences (repeats, gaps, jumps, restarts): the C verdicts are those of
    protocols/e2e.py's check_counter and protocols/receiver.py's re-synchronisation."""
    rng = random.Random(bits)
    mod = 1 << bits
    values = [rng.randrange(mod)]
    for _ in range(5000):
        values.append((values[-1] + rng.choice([1, 1, 1, 0, 2, 3, mod // 2, rng.randrange(mod)]))
                      % mod)
    out = (ctypes.c_int * len(values))()
    arr = (ctypes.c_uint * len(values))(*values)
    lib.h_counter_seq(arr, len(values), bits, out)
    expected, last, candidate = [], None, None
    for v in values:                                  # Receiver._check_counter, by hand
        kind, _ = e2e.check_counter(last, v, bits)
        if kind is e2e.CounterCheck.JUMP:
            if candidate is not None and \
                    e2e.check_counter(candidate, v, bits)[0] is e2e.CounterCheck.OK:
                kind = "resync"
            else:
                candidate = v
                expected.append("jump")
                continue
        if kind is e2e.CounterCheck.REPEAT:
            expected.append("repeat")
            continue
        expected.append(kind if kind == "resync" else kind.value)
        last, candidate = v, None
    names = {0: "first", 1: "ok", 2: "gap", 3: "repeat", 4: "jump", 5: "resync"}
    assert [names[o] for o in out] == expected
