"""Authenticated frames in the style of AUTOSAR SecOC: a truncated HMAC-SHA256 per frame.

**How a frame opts in.** A frame of ``edt.dbc`` is authenticated when it carries a signal named
``MAC`` (unsigned, inside bytes 0..6) and a ``STEP`` signal: the codec
(:class:`protocols.codec.Codec`) then computes the MAC on encode and can verify it on receive;
``protocols.receiver.Receiver`` rejects a frame whose MAC fails as ``bad_mac``. Nothing else is
needed: a new authenticated frame (e.g. a ground command) adds the two signals to its
``BO_`` in the DBC.

**The MAC** (AUTOSAR SecOC profile style: authenticator over Data ID, payload and freshness,
truncated)::

    tag = HMAC-SHA256(key, b"EDT-SecOC-1" || ID (2 bytes, little-endian)
                              || data bytes 0..6 with the MAC field set to 0
                              || freshness (8 bytes, little-endian))
    MAC = the first bits(MAC) bits of tag, read as a big-endian integer

The data bytes include the rolling counter, so the counter is authenticated too. The CRC
(byte 7) is computed last, over the MAC as well.

**Separate cryptographic PDUs** (SecOC's "secured I-PDU collection"). The measurement frames
keep the flight TAM layout and have no room for a MAC, and neither do the estimate frames nor
SIM_TIME: each of them travels unchanged and is followed by a cryptographic PDU of its
transmitter (``PLANT_AUTH``, ``FSW_AUTH``: a frame of ``edt.dbc`` with the signals ``LINK``,
``STEP`` and ``AUTHENTICATOR``) carrying the message linker (``LINK``: which frame), the low
8 bits of the step (truncated freshness) and a 40-bit authenticator::

    tag = HMAC-SHA256(key, b"EDT-SecOC-PDU-1" || ID (2 bytes, little-endian) || DLC (1 byte)
                              || the 8 data bytes as sent (counter and CRC included)
                              || freshness (8 bytes, little-endian))
    AUTHENTICATOR = the first 40 bits of tag

One cryptographic PDU per authentic frame, so a frame lost or corrupted on the way loses only
itself. How receivers pair them: :mod:`protocols.secured`.

**Freshness** is the full step number of the frame's ``STEP`` (the frame carries its low
bits, like SecOC's truncated freshness value); a receiver rebuilds the full value from its own
step counter (:func:`full_step`). A frame replayed from another step fails the MAC or, if the
step resolves to an old one, the receiver's plausibility check.

**The key** is 32 random bytes per run (``edt-bench run`` makes one, hands both processes its
file and removes it at the end), stored as 64 hex digits in a file that only its owner may
read (mode 0600; a file readable by others is refused). Never logged. By hand::

    python -m protocols.secoc new-key FILE
"""
from __future__ import annotations

import os
import secrets
import stat
import sys
from pathlib import Path

from protocols.mac import hmac_sha256

MAC_SIGNAL = "MAC"
FRESHNESS_SIGNAL = "STEP"
LABEL = b"EDT-SecOC-1"
#: The signals of a cryptographic PDU (a frame that has them is one).
LINK_SIGNAL = "LINK"
AUTHENTICATOR_SIGNAL = "AUTHENTICATOR"
PDU_LABEL = b"EDT-SecOC-PDU-1"
KEY_BYTES = 32


class KeyFileError(ValueError):
    """A key file that cannot be used; the message says what to do."""


def _tag(key, label: bytes, header: bytes, body: bytes, freshness: int, bits: int) -> int:
    """The leading ``bits`` bits of HMAC-SHA-256(key, label | header | body | freshness as 8
    bytes little-endian): the MAC of a frame and of a cryptographic PDU alike."""
    if freshness < 0:
        raise ValueError(f"freshness must be >= 0 (got {freshness})")
    tag = hmac_sha256(key, label + header + body + int(freshness).to_bytes(8, "little"))
    return int.from_bytes(tag, "big") >> (256 - bits)


def mac(key: bytes, frame_id: int, data7: bytes, freshness: int, bits: int) -> int:
    """The truncated MAC of one frame (see the module docstring).

    Parameters
    ----------
    key : bytes or protocols.mac.KeyedHmac
        The run's key (or its keyed HMAC: the same tag, faster).
    frame_id : int
        11-bit CAN ID.
    data7 : bytes
        Data bytes 0..6 with the MAC field zeroed.
    freshness : int
        Full step number (>= 0).
    bits : int
        MAC length (<= 256).
    """
    return _tag(key, LABEL, bytes((frame_id & 0xFF, frame_id >> 8)), bytes(data7[:7]),
                freshness, bits)


def pdu_mac(key: bytes, frame_id: int, data: bytes, freshness: int, bits: int) -> int:
    """The authenticator of a cryptographic PDU for one authentic frame (module docstring).

    The parameters are :func:`mac`'s, but for ``frame_id`` and ``data``: the authentic
    frame's ID and all its data bytes as sent (the DLC is their number), and ``bits`` the
    authenticator's length.
    """
    data = bytes(data)
    return _tag(key, PDU_LABEL, bytes((frame_id & 0xFF, frame_id >> 8, len(data))), data,
                freshness, bits)


def full_step(step_lo: int, reference: int, bits: int) -> int:
    """The full step whose low ``bits`` bits are ``step_lo``, nearest at or before ``reference``."""
    return reference - ((reference - int(step_lo)) % (1 << bits))


def new_key() -> bytes:
    """32 bytes from the OS's cryptographic random source."""
    return secrets.token_bytes(KEY_BYTES)


def write_key_file(path: str | Path, key: bytes | None = None) -> bytes:
    """Create ``path`` (mode 0600, must not exist) holding ``key`` (a new one by default)."""
    key = new_key() if key is None else key
    fd = os.open(str(path), os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(key.hex() + "\n")
    return key


def load_key_file(path: str | Path) -> bytes:
    """The key in ``path``; raises KeyFileError for a missing, open or malformed file."""
    p = Path(path)
    try:
        st = p.stat()
    except OSError as exc:
        raise KeyFileError(f"key file {p}: {exc.strerror}; make one with 'python -m "
                           f"protocols.secoc new-key {p}' (edt-bench run makes its own)") from None
    if not stat.S_ISREG(st.st_mode):
        raise KeyFileError(f"key file {p} is not a regular file")
    if st.st_mode & 0o077:
        raise KeyFileError(f"key file {p} can be read by others (mode "
                           f"{stat.S_IMODE(st.st_mode):04o}); chmod 600 {p}")
    text = p.read_text().strip()
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != KEY_BYTES:
        raise KeyFileError(f"key file {p} must hold {2 * KEY_BYTES} hex digits "
                           f"({KEY_BYTES} bytes)")
    return key


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2 or argv[0] != "new-key":
        print("usage: python -m protocols.secoc new-key FILE", file=sys.stderr)
        return 2
    try:
        write_key_file(argv[1])
    except OSError as exc:
        print(f"error: cannot create {argv[1]}: {exc.strerror}", file=sys.stderr)
        return 2
    print(f"wrote a new key to {argv[1]} (mode 0600)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
