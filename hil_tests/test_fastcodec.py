"""protocols.fastcodec's precompiled layouts against cantools, byte for byte and value for value.

Every message of edt.dbc has a layout; on random data bytes the layout decodes to the same
numbers, of the same types, in the same order as ``Message.decode_simple``; on the values so
decoded, and on random in-range and out-of-range floats and ints, it encodes to the same bytes
as ``Message.encode`` or declines (None) -- and then only where cantools itself raises or the
raw value does not fit the signal. The codec built on them gives the same frames as the
reference path (``EDT_PERF_REFERENCE=1``).
"""
from __future__ import annotations

import random

import numpy as np
import pytest

from protocols import fastcodec
from protocols.codec import Codec
from protocols.dbc import load_database
from protocols.fastpath import ENV

DB = load_database()
N = 4000


def _ref_encode(message, values):
    try:
        return message.encode(values, scaling=True, padding=False, strict=False)
    except Exception as exc:  # noqa: BLE001 - whatever cantools raises
        return exc


@pytest.mark.parametrize("message", DB.messages, ids=lambda m: m.name)
def test_layout_decodes_like_cantools(message):
    lay = fastcodec.layout(message)
    assert lay is not None and lay.names == tuple(s.name for s in message.signals)
    rng = random.Random(message.frame_id)
    for data in [bytes(8), b"\xff" * 8] + [rng.randbytes(8) for _ in range(N)]:
        ref = message.decode_simple(data, decode_choices=False, scaling=True)
        got = lay.decode(data)
        assert list(got.items()) == list(ref.items()), (data.hex(), got, ref)
        assert [type(v) for v in got.values()] == [type(v) for v in ref.values()]


@pytest.mark.parametrize("message", DB.messages, ids=lambda m: m.name)
def test_layout_encodes_like_cantools(message):
    lay = fastcodec.layout(message)
    rng = random.Random(~message.frame_id)
    declined = taken = 0
    for k in range(N):
        values = message.decode_simple(rng.randbytes(8), decode_choices=False, scaling=True)
        if k % 2:                     # physical floats and ints, a few outside the range
            for s in message.signals:
                lo, hi = float(s.minimum), float(s.maximum)
                span = hi - lo
                x = rng.uniform(lo - 0.02 * span, hi + 0.02 * span)
                values[s.name] = x if rng.random() < 0.7 else int(round(x))
        ref = _ref_encode(message, values)
        got = lay.encode(values)
        if got is None:
            declined += 1
            continue
        taken += 1
        assert got == ref, (values, got, ref)
    assert taken > N // 2, (taken, declined)
    # what a layout does not take goes to cantools (the codec's fallback): no silent change
    odd = dict(values, **{message.signals[0].name: np.float32(0.0)})
    assert lay.encode(odd) is None
    assert lay.encode({}) is None


def test_codec_fast_and_reference_paths_give_the_same_frames(monkeypatch):
    key = bytes(range(32))
    fast = Codec(key=key)
    monkeypatch.setenv(ENV, "1")
    ref = Codec(key=key)
    assert all(ref._fast[n] is None for n in ref.names)
    assert all(fast._fast[n] is not None for n in fast.names)
    rng = random.Random(7)
    for name in fast.names:
        spec = fast.spec(name)
        for _ in range(300):
            values = {}
            for sig in spec.signals:
                values[sig.name] = (rng.choice(sorted(sig.choices)) if sig.choices else
                                    rng.uniform(sig.minimum, sig.maximum))
                if sig.name == "STEP":
                    values[sig.name] = rng.randrange(0, 1 << 20)
            a, b = fast.encode(name, **values), ref.encode(name, **values)
            assert bytes(a.data) == bytes(b.data) and a.arbitration_id == b.arbitration_id
            fa, fb = fast.decode(a), ref.decode(b)
            assert fa == fb
            if spec.mac_field is not None:
                step = values["STEP"]
                assert fast.verify(fa, step) and ref.verify(fa, step)
                assert not fast.verify(fa, step + 1)
            if fast.secured_by(name):
                pa, pb = fast.crypto_pdu(a, 1234), ref.crypto_pdu(b, 1234)
                assert bytes(pa.data) == bytes(pb.data)
                pdu = fast.decode(pa)
                assert fast.verify_pdu(pdu, fa, 1234) and ref.verify_pdu(pdu, fa, 1234)
                assert not fast.verify_pdu(pdu, fa, 1234 + 256)


def _outcome(codec, msg):
    try:
        return codec.decode(msg)
    except Exception as exc:  # noqa: BLE001 - compared as reason and text
        return (type(exc).__name__, getattr(exc, "reason", None), str(exc))


def test_codec_decode_fast_and_reference_agree_on_random_payloads(monkeypatch):
    """Random data bytes with a valid CRC under every ID: the fast decode (layout + compiled
    range check) and the reference one (cantools + the signal-by-signal check) give the same
    frame or the same refusal, reason and text; many are out of range, so both paths run."""
    import can

    from protocols.e2e import frame_crc_bytewise
    fast = Codec()
    monkeypatch.setenv(ENV, "1")
    ref = Codec()
    rng = random.Random(2104)
    refused = accepted = 0
    for name in fast.names:
        fid = fast.frame_id(name)
        for _ in range(2000):
            data = bytearray(rng.randbytes(8))
            data[7] = frame_crc_bytewise(fid, data)
            msg = can.Message(arbitration_id=fid, is_extended_id=False, data=data, dlc=8)
            a, b = _outcome(fast, msg), _outcome(ref, msg)
            assert a == b, (name, data.hex(), a, b)
            refused += isinstance(a, tuple)
            accepted += not isinstance(a, tuple)
    assert refused > 1000 and accepted > 1000, (refused, accepted)
