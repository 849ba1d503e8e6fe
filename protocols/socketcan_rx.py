"""SocketCAN with the kernel's drop count on every received frame (``SO_RXQ_OVFL``).

python-can's :class:`can.interfaces.socketcan.SocketcanBus` reads one ancillary item per frame
(its timestamp) and refuses any other, so it cannot say *where* in the stream the kernel
dropped frames from a full receive queue. With ``SO_RXQ_OVFL`` set, the kernel attaches to
each frame the socket's drop count at the moment it queued that frame (``sk_drops``, the
counter ``SO_MEMINFO`` reads; ``socket(7)``): a frame whose count is higher than its
predecessor's has lost frames just before it. :class:`SocketcanBus` is python-can's bus with
that count read per frame: :meth:`SocketcanBus.rx_drops` is the count stamped on the last
frame received (the losses an observer has *reached* in the stream), :meth:`os_drops` the
kernel's count now (frames still queued may not have reached those losses yet).

An observer that judged by ``os_drops`` would mistake a loss still ahead in its queue for one
behind it, and the reverse: a recorder that falls behind reads frames queued before an
overflow while the count already says "lost" -- and reads the frames after the overflow at
a step it has already marked "nothing lost since" (the issue-19 run: 284 ``bad_mac`` and 1016
``implausible`` frames nobody forged). :mod:`protocols.udp_host` stamps its datagrams the same
way.
"""
from __future__ import annotations

import select
import socket
import struct

import can
from can.interfaces.socketcan import constants
from can.interfaces.socketcan.socketcan import SocketcanBus as _PythonCanSocketcan
from can.interfaces.socketcan.socketcan import dissect_can_frame

from protocols.udp_host import SO_RXQ_OVFL, socket_drops

_TIMESPEC = struct.Struct("@ll")
_DROPCOUNT = struct.Struct("@I")
_ANCILLARY_BYTES = socket.CMSG_SPACE(_TIMESPEC.size) + socket.CMSG_SPACE(_DROPCOUNT.size)


def parse_ancillary(ancillary) -> tuple[float | None, int | None]:
    """(timestamp [s], drop count) from a frame's ancillary items; None for an absent one.

    The kernel sends the drop count only when it is not zero (``sock_recv_drops``), so a
    frame without it was queued before any drop.
    """
    timestamp, dropcount = None, None
    for level, kind, data in ancillary:
        if level != socket.SOL_SOCKET:
            continue
        if kind == constants.SO_TIMESTAMPNS and len(data) >= _TIMESPEC.size:
            sec, nsec = _TIMESPEC.unpack_from(data)
            timestamp = sec + nsec * 1e-9
        elif kind == SO_RXQ_OVFL and len(data) >= _DROPCOUNT.size:
            dropcount = _DROPCOUNT.unpack_from(data)[0]
    return timestamp, dropcount


def message_from(cf: bytes, msg_flags: int, timestamp: float | None, channel) -> can.Message:
    """A :class:`can.Message` from a raw ``struct can_frame``/``canfd_frame`` (as python-can's
    ``capture_message`` builds it)."""
    can_id, can_dlc, flags, data = dissect_can_frame(cf)
    extended = bool(can_id & constants.CAN_EFF_FLAG)
    return can.Message(
        timestamp=timestamp if timestamp is not None else 0.0, channel=channel,
        arbitration_id=can_id & (0x1FFFFFFF if extended else 0x000007FF),
        is_extended_id=extended, is_remote_frame=bool(can_id & constants.CAN_RTR_FLAG),
        is_error_frame=bool(can_id & constants.CAN_ERR_FLAG),
        is_fd=len(cf) == constants.CANFD_MTU,
        # MSG_DONTROUTE: the frame was sent on this host (socketcan.rst, section 4.7.1)
        is_rx=not bool(msg_flags & socket.MSG_DONTROUTE),
        bitrate_switch=bool(flags & constants.CANFD_BRS),
        error_state_indicator=bool(flags & constants.CANFD_ESI), dlc=can_dlc, data=data)


class SocketcanBus(_PythonCanSocketcan):
    """python-can's SocketCAN bus, each received frame stamped with the kernel's drop count
    (module docstring). Same arguments as python-can's."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.socket.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
        self._rxq_ovfl = 0

    def _recv_internal(self, timeout):
        try:
            ready, _, _ = select.select([self.socket], [], [], timeout)
        except OSError as exc:          # e.g. the interface went down
            raise can.CanOperationError(f"Failed to receive: {exc.strerror}", exc.errno) \
                from exc
        if not ready:
            return None, self._is_filtered
        try:
            cf, ancillary, msg_flags, addr = self.socket.recvmsg(constants.CANFD_MTU,
                                                                 _ANCILLARY_BYTES)
        except OSError as exc:
            raise can.CanOperationError(f"Error receiving: {exc.strerror}", exc.errno) \
                from exc
        timestamp, dropcount = parse_ancillary(ancillary)
        self._rxq_ovfl = max(self._rxq_ovfl, dropcount or 0)
        channel = (addr[0] if isinstance(addr, tuple) else addr) if self.channel == "" \
            else self.channel
        return message_from(cf, msg_flags, timestamp, channel), self._is_filtered

    def rx_drops(self) -> int:
        """Frames the kernel dropped before the last frame received (its stamped count)."""
        return self._rxq_ovfl

    def os_drops(self) -> int:
        """Frames the kernel dropped from this socket's receive queue so far."""
        return max(self._rxq_ovfl, socket_drops(self.socket.fileno()) or 0)


__all__ = ["SocketcanBus", "parse_ancillary", "message_from"]
