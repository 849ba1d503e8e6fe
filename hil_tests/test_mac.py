"""protocols.mac.KeyedHmac: the same HMAC-SHA256 tags as the hmac module, the RFC's vectors."""
from __future__ import annotations

import hashlib
import hmac
import random

from protocols import secoc
from protocols.mac import KeyedHmac, hmac_sha256

# RFC 4231, test cases 1, 2, 6 and 7 (HMAC-SHA-256): key, data, tag
RFC4231 = (
    (b"\x0b" * 20, b"Hi There",
     "b0344c61d8db38535ca8afceaf0bf12b881dc200c9833da726e9376c2e32cff7"),
    (b"Jefe", b"what do ya want for nothing?",
     "5bdcc146bf60754e6a042426089575c75a003f089d2739839dec58b964ec3843"),
    (b"\xaa" * 131, b"Test Using Larger Than Block-Size Key - Hash Key First",
     "60e431591ee0b67f0d8a26aacbf5b77f8e0bc6213728c5140546040f0ee37f54"),
    (b"\xaa" * 131, b"This is a test using a larger than block-size key and a larger than "
     b"block-size data. The key needs to be hashed before being used by the HMAC algorithm.",
     "9b09ffa71b942fcb27635fbcd5b0e944bfdc63644f0713938a7f51535c3a35e2"),
)


def test_rfc4231_vectors():
    for key, data, tag in RFC4231:
        assert KeyedHmac(key).digest(data).hex() == tag
        assert hmac_sha256(key, data).hex() == tag


def test_same_tags_as_hmac_on_every_key_length_and_reused_states():
    rng = random.Random(4231)
    for n in range(0, 201):
        key = rng.randbytes(n)
        keyed = KeyedHmac(key)
        for _ in range(3):        # the keyed states are copied, never consumed
            msg = rng.randbytes(rng.randrange(0, 150))
            assert keyed.digest(msg) == hmac.new(key, msg, hashlib.sha256).digest()
    assert "secret" not in repr(KeyedHmac(b"secret")) and "736563" not in repr(KeyedHmac(b"secret"))


def test_secoc_macs_identical_with_either_key_form():
    rng = random.Random(5)
    for _ in range(500):
        key = rng.randbytes(32)
        keyed = KeyedHmac(key)
        fid, step = rng.randrange(0x800), rng.randrange(1 << 40)
        d7, d8 = rng.randbytes(7), rng.randbytes(8)
        assert secoc.mac(keyed, fid, d7, step, 24) == secoc.mac(key, fid, d7, step, 24)
        assert secoc.pdu_mac(keyed, fid, d8, step, 40) == secoc.pdu_mac(key, fid, d8, step, 40)
    assert secoc.mac(keyed, 1, d7, 2, 24) != secoc.mac(KeyedHmac(rng.randbytes(32)), 1, d7, 2, 24)
