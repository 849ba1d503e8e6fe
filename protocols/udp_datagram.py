"""The ``udp_host`` datagram: one CAN frame, or a batch of classical frames (docs/icd.md 2.2).

Datagram (all integers little-endian)::

    b"EDT1" | flags u8 (1 extended, 2 remote, 4 error, 8 FD, 16 BRS, 32 ESI) | dlc u8 |
    arbitration_id u32 | data (0..64 bytes)

A *batch* carries 2..:data:`BATCH_MAX` classical data frames of 8 bytes (flags 0, DLC 8) in one
datagram: their 18-byte datagrams back to back (36, 54, ... bytes; no valid frame's datagram
has such a length), read in order (:meth:`protocols.udp_host.HostUdpBus.send_batch`; docs/icd.md 2.2). One
``sendto`` per step instead of one per frame: on loopback a datagram costs its sender ~10 us
plus ~4 us per receiving socket, and every receiver a wake-up and a ``recvmsg``. A batch lost
to a full receive queue is one drop (``SO_RXQ_OVFL`` counts datagrams); the receivers judge
loss by a change of that count, not by its size.
"""
from __future__ import annotations

import struct

from can import Message

MAGIC = b"EDT1"
_HEADER = struct.Struct("<4sBBI")
_FLAG_EXT, _FLAG_RTR, _FLAG_ERR, _FLAG_FD, _FLAG_BRS, _FLAG_ESI = 1, 2, 4, 8, 16, 32
MAX_DATAGRAM = _HEADER.size + 64
#: Bytes of one classical 8-byte data frame's datagram: the record of a batch.
RECORD_BYTES = _HEADER.size + 8
#: Frames in one batch at most (docs/icd.md 2.2).
BATCH_MAX = 16
#: The receive timestamps of a batch's frames step by this [s] (the candump log's resolution).
BATCH_STAMP_S = 1e-6


def pack_message(msg: Message) -> bytes:
    """The datagram of one CAN message (see the module docstring)."""
    flags = ((_FLAG_EXT if msg.is_extended_id else 0) | (_FLAG_RTR if msg.is_remote_frame else 0)
             | (_FLAG_ERR if msg.is_error_frame else 0) | (_FLAG_FD if msg.is_fd else 0)
             | (_FLAG_BRS if msg.bitrate_switch else 0)
             | (_FLAG_ESI if msg.error_state_indicator else 0))
    data = bytes(msg.data or b"")
    return _HEADER.pack(MAGIC, flags, msg.dlc & 0xFF, msg.arbitration_id & 0xFFFFFFFF) + data


def unpack_message(datagram: bytes, timestamp: float, channel: str | None = None
                   ) -> Message | None:
    """The CAN message of a datagram, or None when it is not one of ours (wrong magic/size)."""
    if len(datagram) < _HEADER.size or len(datagram) > MAX_DATAGRAM:
        return None
    magic, flags, dlc, arb_id = _HEADER.unpack_from(datagram)
    if magic != MAGIC:
        return None
    data = datagram[_HEADER.size:]
    try:
        return Message(timestamp=timestamp, arbitration_id=arb_id,
                       is_extended_id=bool(flags & _FLAG_EXT),
                       is_remote_frame=bool(flags & _FLAG_RTR),
                       is_error_frame=bool(flags & _FLAG_ERR), is_fd=bool(flags & _FLAG_FD),
                       bitrate_switch=bool(flags & _FLAG_BRS),
                       error_state_indicator=bool(flags & _FLAG_ESI), dlc=dlc, data=data,
                       channel=channel, check=True)
    except (ValueError, TypeError):
        return None


def batchable(msg: Message) -> bool:
    """True for a frame a batch may carry: a classical data frame of 8 bytes, standard ID."""
    return (msg.dlc == 8 and msg.arbitration_id <= 0x7FF and len(msg.data) == 8 and not msg.is_extended_id
            and not msg.is_remote_frame and not msg.is_error_frame and not msg.is_fd)


def pack_batch(msgs) -> bytes:
    """The datagram of a batch: each frame's 18-byte datagram, back to back (all batchable)."""
    return b"".join([_HEADER.pack(MAGIC, 0, 8, m.arbitration_id) + bytes(m.data)
                     for m in msgs])


def unpack_batch(datagram: bytes, timestamp: float) -> list[Message] | None:
    """The frames of a batch datagram, in order, or None when it is not a well-formed batch
    (2..BATCH_MAX records, each ``EDT1``, flags 0, DLC 8). Frame ``i`` is stamped
    ``timestamp + i * BATCH_STAMP_S``: as on a CAN bus, where no two frames share an instant,
    a log (1 us resolution) keeps their order, and what places a frame by its time (a refused
    frame on the timeline of the SIM_TIMEs: bench.faults.observe) places it as if it had come
    alone."""
    n, rest = divmod(len(datagram), RECORD_BYTES)
    if rest or not 2 <= n <= BATCH_MAX:
        return None
    out = []
    for off in range(0, len(datagram), RECORD_BYTES):
        magic, flags, dlc, arb_id = _HEADER.unpack_from(datagram, off)
        if magic != MAGIC or flags or dlc != 8 or arb_id > 0x7FF:
            return None
        out.append(Message(timestamp=timestamp + len(out) * BATCH_STAMP_S,
                           arbitration_id=arb_id, is_extended_id=False,
                           dlc=8, data=datagram[off + _HEADER.size:off + RECORD_BYTES],
                           channel=None, check=False))
    return out


__all__ = ["MAGIC", "MAX_DATAGRAM", "RECORD_BYTES", "BATCH_MAX", "BATCH_STAMP_S", "pack_message",
           "unpack_message", "batchable", "pack_batch", "unpack_batch"]
