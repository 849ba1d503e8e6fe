"""HMAC-SHA256 with the key schedule done once: the keyed inner and outer SHA-256 states copied.

HMAC (RFC 2104, FIPS 198-1) is ``H((K0 ^ opad) || H((K0 ^ ipad) || msg))`` with ``K0`` the
key padded with zeros to the block (64 bytes; a longer key is hashed first). The two keyed
prefixes are the same for every message of a run, so :class:`KeyedHmac` hashes them once and
each tag costs two ``copy()`` of those states, two updates and two digests -- about half of
``hmac.new(key, msg, sha256).digest()``, which re-keys every time. The tags are the same bytes
(``hil_tests/test_mac.py``: RFC 4231's vectors and ``hmac`` itself on keys of 0..200 bytes).
:mod:`protocols.secoc` takes either a key (bytes) or a :class:`KeyedHmac` of it.
"""
from __future__ import annotations

import hashlib
import hmac

BLOCK = 64


class KeyedHmac:
    """HMAC-SHA256 under one key (see the module docstring). ``key`` holds the raw key."""

    __slots__ = ("key", "_inner", "_outer")

    def __init__(self, key: bytes) -> None:
        self.key = bytes(key)
        k0 = hashlib.sha256(self.key).digest() if len(self.key) > BLOCK else self.key
        k0 = k0.ljust(BLOCK, b"\0")
        self._inner = hashlib.sha256(bytes(b ^ 0x36 for b in k0))
        self._outer = hashlib.sha256(bytes(b ^ 0x5C for b in k0))

    def digest(self, msg: bytes) -> bytes:
        """The 32-byte HMAC-SHA256 tag of ``msg``."""
        inner = self._inner.copy()
        inner.update(msg)
        outer = self._outer.copy()
        outer.update(inner.digest())
        return outer.digest()

    def __repr__(self) -> str:               # never the key
        return "KeyedHmac(<key>)"


def hmac_sha256(key, msg: bytes) -> bytes:
    """The HMAC-SHA256 tag of ``msg`` under ``key``: a :class:`KeyedHmac` or the key's bytes
    (then ``hmac.new``, the reference)."""
    if type(key) is KeyedHmac:
        return key.digest(msg)
    return hmac.new(key, msg, hashlib.sha256).digest()


__all__ = ["KeyedHmac", "hmac_sha256"]
