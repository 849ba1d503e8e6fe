"""``udp_host``: a CAN bus between the processes of one host, over IPv4 multicast on loopback.

python-can's ``udp_multicast`` cannot be made host-only: its receive socket binds the wildcard
address (a unicast datagram from any host that reaches the port is read as a CAN frame), it
joins its group on the default interface, and its default groups are routed onto the LAN
(hop limit 1). This bus is registered with python-can through the ``can.interface`` entry
point (``pyproject.toml``), so ``-i udp_host`` selects it in every python-can tool.

Scope ``host`` (the default) — nothing leaves the host, nothing from another host is read:

* sending: a socket of its own bound to ``127.0.0.1:<ephemeral>``, ``IP_MULTICAST_IF`` = ``lo``,
  ``IP_MULTICAST_TTL`` = 0 (hop_limit 0: the kernel delivers to local members and transmits
  nothing);
* receiving: a socket bound to the *group* address (not the wildcard: unicast datagrams to
  the port never match), the group joined on ``lo`` only, ``IP_MULTICAST_ALL`` = 0 (no
  delivery of groups other sockets joined elsewhere), and every datagram's arrival interface
  (``IP_PKTINFO``) checked: one that did not arrive on ``lo`` is dropped and counted as
  ``foreign_datagrams``.

Scope ``lan`` (``--bus-kwargs scope=lan [hop_limit=N]``) is the explicit opt-in for a bench
that spans hosts: the group is joined on the interface of the route to it, sent with hop limit
``N`` (default 1); :meth:`HostUdpBus.describe` says so, and ``protocols.bus`` prints it.

Like SocketCAN (``receive_own_messages=False``), a bus object never receives the frames it sent
itself: its datagrams are recognised by their source, the send socket's exclusive address. So a
node that receives a frame under one of its own IDs knows another node sent it.

Receive-queue overflows are counted: ``SO_RXQ_OVFL`` reports the kernel's drop count with the
datagrams that follow a drop, and ``SO_MEMINFO`` reads it at any time (:func:`socket_drops`).

The datagram format, one frame or a batch of frames: :mod:`protocols.udp_datagram`.

The receive timestamp is the kernel's (``SO_TIMESTAMPNS``, ``time.time`` clock).
"""
from __future__ import annotations

import errno
import ipaddress
import select
import socket
import struct
import time
from typing import Any

import can
from can import BusABC, CanProtocol, Message

# the datagram format (re-exported: protocols.udp_host.pack_message ... as before)
from protocols.udp_datagram import (BATCH_MAX, MAGIC, MAX_DATAGRAM, RECORD_BYTES, batchable,
                                    pack_batch, pack_message, unpack_batch, unpack_message)

INTERFACE = "udp_host"
#: In the IPv4 Local Scope 239.255.0.0/16 (RFC 2365); 69.84 = "ET".
DEFAULT_GROUP = "239.255.69.84"
DEFAULT_PORT = 43190
SCOPES = ("host", "lan")
_RECEIVE_BYTES = max(MAX_DATAGRAM, RECORD_BYTES * BATCH_MAX)

# Linux socket options the socket module does not name.
IP_PKTINFO = 8
IP_MULTICAST_ALL = 49
SO_TIMESTAMPNS = 35
SO_RXQ_OVFL = 40
SO_MEMINFO = 55
SK_MEMINFO_DROPS = 8
_ANCILLARY_BYTES = 256


def socket_drops(fd: int) -> int | None:
    """Datagrams/frames the kernel dropped on socket ``fd`` (full receive queue), or None.

    ``SO_MEMINFO``'s ``SK_MEMINFO_DROPS``: the counter ``SO_RXQ_OVFL`` reports, readable at
    any time and for any socket (UDP or SocketCAN raw).
    """
    try:
        dup = socket.socket(fileno=socket.dup(fd))
    except (OSError, TypeError, ValueError):
        return None
    try:
        raw = dup.getsockopt(socket.SOL_SOCKET, SO_MEMINFO, 4 * (SK_MEMINFO_DROPS + 1))
        return struct.unpack(f"{len(raw) // 4}I", raw[: len(raw) // 4 * 4])[SK_MEMINFO_DROPS]
    except (OSError, struct.error, IndexError):
        return None
    finally:
        dup.close()  # the duplicate only: the bus keeps its own descriptor


def yes_no(name: str, value) -> bool:
    """A yes/no bus option as ``--bus-kwargs`` gives it (1/0, true/false) or as a bool."""
    text = str(value).strip().lower()
    if text in ("1", "true", "yes", "on"):
        return True
    if text in ("0", "false", "no", "off", ""):
        return False
    raise can.CanInitializationError(f"udp_host: {name} must be 0 or 1 (got {value!r})")


def _mreqn(group: str, ifindex: int) -> bytes:
    """``struct ip_mreqn`` (group, any local address, interface index)."""
    return socket.inet_aton(group) + socket.inet_aton("0.0.0.0") + struct.pack("@i", ifindex)


def _source_address_towards(group: str, port: int) -> str:
    """The local address the kernel would send from towards ``group`` (its route)."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.connect((group, port))
        return probe.getsockname()[0]
    finally:
        probe.close()


class HostUdpBus(BusABC):
    """CAN frames between the processes of this host (see the module docstring).

    Parameters
    ----------
    channel : str
        IPv4 multicast group (224.0.0.0/4); default ``239.255.69.84``.
    port : int
        UDP port; default 43190.
    scope : {"host", "lan"}
        ``host`` (default): loopback only, hop limit 0. ``lan``: spans hosts (opt-in).
    hop_limit : int, optional
        IPv4 TTL of sent datagrams: must be 0 in scope ``host``; default 1 in scope ``lan``.
    receive_own_messages : bool
        Receive this bus object's own frames too (default False, as on SocketCAN).
    fd : bool
        Allow CAN FD frames (default False: the bench bus is classical CAN).
    batch : bool
        Tell the bench's plant to send each step's frames as one batch (``batch=1``; the
        :attr:`batch` attribute, which only the plant reads: every receiver takes batches, and
        :meth:`send_batch` batches whatever this is). For a flight software that reads
        batches (docs/icd.md 2.2): ``edt-bench run`` sets it for its own edt-fsw.
    """

    def __init__(self, channel: str = DEFAULT_GROUP, port: int = DEFAULT_PORT,
                 scope: str = "host", hop_limit: int | None = None,
                 receive_own_messages: bool = False, fd: bool = False,
                 batch: bool | int | str = False, **kwargs: Any) -> None:
        self.group, self.port, self.scope = self._check(channel, port, scope)
        self.batch = yes_no("batch", batch)
        if hop_limit is None:
            hop_limit = 0 if self.scope == "host" else 1
        self.hop_limit = int(hop_limit)
        if self.scope == "host" and self.hop_limit != 0:
            raise can.CanInitializationError(
                f"udp_host: scope 'host' sends with hop_limit 0 (got {hop_limit}); to span "
                f"hosts say so: --bus-kwargs scope=lan hop_limit={hop_limit}")
        if self.scope == "lan" and not 1 <= self.hop_limit <= 255:
            raise can.CanInitializationError(f"udp_host: scope 'lan' needs hop_limit 1..255 "
                                             f"(got {hop_limit})")
        self.receive_own_messages = bool(receive_own_messages)
        self._can_protocol = CanProtocol.CAN_FD if fd else CanProtocol.CAN_20
        self.channel_info = f"udp_host {self.group}:{self.port} ({self.scope})"
        #: Datagrams dropped before they became frames: not from this host (``foreign``), not
        #: in this bus's format (``malformed``), this bus object's own (``own``).
        self.datagrams = {"foreign": 0, "malformed": 0, "own": 0}
        self._rxq_ovfl = 0
        self._batched: list[Message] = []     # the rest of the last batch received, reversed
        self._lo_index = socket.if_nametoindex("lo")
        self._rx = self._tx = None
        self._tx_timeout: object = ()          # not yet set (None is a timeout: blocking)
        try:
            self._tx = self._open_tx()
            self._own = self._tx.getsockname()
            self._rx = self._open_rx()
        except OSError as exc:
            self._close()
            raise can.CanInitializationError(
                f"udp_host: cannot open group {self.group} port {self.port} ({self.scope}): "
                f"{exc}") from exc
        super().__init__(channel=self.group, **kwargs)

    @staticmethod
    def _check(channel, port, scope) -> tuple[str, int, str]:
        try:
            group = ipaddress.ip_address(str(channel))
        except ValueError:
            raise can.CanInitializationError(
                f"udp_host: channel {channel!r} is not an IP address; give an IPv4 multicast "
                f"group, e.g. {DEFAULT_GROUP}") from None
        if group.version != 4 or not group.is_multicast:
            raise can.CanInitializationError(
                f"udp_host: channel {channel} is not an IPv4 multicast group (224.0.0.0/4; "
                f"Linux delivers no IPv6 multicast over loopback), e.g. {DEFAULT_GROUP}")
        try:
            port = int(port)
        except (TypeError, ValueError):
            port = -1
        if not 1 <= port <= 65535:
            raise can.CanInitializationError(f"udp_host: port must be 1..65535 (got {port!r})")
        if scope not in SCOPES:
            raise can.CanInitializationError(f"udp_host: scope must be one of "
                                             f"{', '.join(SCOPES)} (got {scope!r})")
        return str(group), port, scope

    def _open_tx(self) -> socket.socket:
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, self.hop_limit)
        tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
        if self.scope == "host":
            tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF,
                          _mreqn(self.group, self._lo_index))
            # No SO_REUSEADDR: the address is this bus object's alone, so a datagram from
            # it is this bus object's own frame.
            tx.bind(("127.0.0.1", 0))
        else:
            tx.bind((_source_address_towards(self.group, self.port), 0))
        return tx

    def _open_rx(self) -> socket.socket:
        rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        rx.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        rx.setsockopt(socket.IPPROTO_IP, IP_MULTICAST_ALL, 0)
        rx.bind((self.group, self.port))
        ifindex = self._lo_index if self.scope == "host" else 0
        rx.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, _mreqn(self.group, ifindex))
        rx.setsockopt(socket.IPPROTO_IP, IP_PKTINFO, 1)
        rx.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        rx.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
        return rx

    def describe(self) -> str:
        """One line: where frames go and where they are accepted from."""
        if self.scope == "host":
            return (f"host-only: group {self.group} port {self.port} on loopback, hop limit 0, "
                    f"datagrams from other hosts refused"
                    + ("; the plant batches each step's frames" if self.batch else ""))
        return (f"SPANS HOSTS (scope=lan): group {self.group} port {self.port} leaves this host "
                f"with hop limit {self.hop_limit}, from {self._own[0]}; any host of the network "
                f"can send frames to this bench")

    # -- python-can BusABC ---------------------------------------------------------------
    def _recv_internal(self, timeout: float | None) -> tuple[Message | None, bool]:
        # The rest of a batch first; a queued datagram is read at once (one syscall); select
        # only when the queue is empty.
        if self._batched:
            return self._batched.pop(), False
        end = None if timeout is None else time.monotonic() + timeout
        while True:
            try:
                datagram, ancillary, _flags, sender = self._rx.recvmsg(
                    _RECEIVE_BYTES + 1, _ANCILLARY_BYTES, socket.MSG_DONTWAIT)
            except BlockingIOError:
                wait = None if end is None else end - time.monotonic()
                if wait is not None and wait <= 0:
                    return None, False
                try:
                    ready, _, _ = select.select([self._rx], [], [], wait)
                except OSError as exc:
                    raise can.CanOperationError(f"udp_host: receive failed: {exc}") from exc
                if not ready:
                    return None, False
                continue
            except OSError as exc:
                raise can.CanOperationError(f"udp_host: receive failed: {exc}") from exc
            msg = self._accept(datagram, ancillary, sender)
            if msg is not None:
                return msg, False
            if end is not None and time.monotonic() >= end:
                return None, False

    def _accept(self, datagram: bytes, ancillary, sender) -> Message | None:
        timestamp, ifindex = None, None
        for level, kind, data in ancillary:
            if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                sec, nsec = struct.unpack("@ll", data[: struct.calcsize("@ll")])
                timestamp = sec + nsec * 1e-9
            elif level == socket.IPPROTO_IP and kind == IP_PKTINFO:
                ifindex = struct.unpack_from("@i", data)[0]
            elif level == socket.SOL_SOCKET and kind == SO_RXQ_OVFL:
                self._rxq_ovfl = max(self._rxq_ovfl, struct.unpack_from("@I", data)[0])
        if self.scope == "host" and ifindex != self._lo_index:
            self.datagrams["foreign"] += 1
            return None
        if tuple(sender[:2]) == tuple(self._own) and not self.receive_own_messages:
            self.datagrams["own"] += 1
            return None
        # channel None, as python-can's udp_multicast leaves it: log writers then use their own
        # channel name (the recorder's "udp0") instead of a string with spaces.
        stamp = timestamp if timestamp is not None else time.time()
        if len(datagram) >= 2 * RECORD_BYTES and len(datagram) % RECORD_BYTES == 0:
            batch = unpack_batch(datagram, stamp)
            if batch is None:
                self.datagrams["malformed"] += 1
                return None
            batch.reverse()
            msg = batch.pop()
            self._batched = batch
            return msg
        msg = unpack_message(datagram, stamp, None)
        if msg is None or (msg.is_fd and self._can_protocol is not CanProtocol.CAN_FD):
            self.datagrams["malformed"] += 1
            return None
        return msg

    def send(self, msg: Message, timeout: float | None = None) -> None:
        if msg.is_fd and self._can_protocol is not CanProtocol.CAN_FD:
            raise can.CanOperationError("udp_host: CAN FD frame on a bus opened without fd=True")
        self._sendto(pack_message(msg), timeout)

    def _sendto(self, datagram: bytes, timeout: float | None) -> None:
        if timeout != self._tx_timeout:    # settimeout is a syscall: only on a change
            self._tx.settimeout(timeout)
            self._tx_timeout = timeout
        try:
            self._tx.sendto(datagram, (self.group, self.port))
        except TimeoutError:
            raise can.CanTimeoutError("udp_host: send timed out") from None
        except OSError as exc:
            if exc.errno in (errno.ENOBUFS, errno.EAGAIN):
                raise can.CanOperationError(f"udp_host: send buffer full: {exc}") from exc
            raise can.CanOperationError(f"udp_host: send failed: {exc}") from exc

    def send_batch(self, msgs, timeout: float | None = None) -> list[tuple[Message, Exception]]:
        """Send ``msgs`` in order, the runs of batchable frames in batches of up to
        :data:`BATCH_MAX` (one datagram each), any other frame alone; returns the messages
        whose datagram failed, with the error (a send error is never raised)."""
        failed: list[tuple[Message, Exception]] = []
        run: list[Message] = []
        for msg in list(msgs) + [None]:
            if msg is not None and batchable(msg) and len(run) < BATCH_MAX:
                run.append(msg)
                continue
            if run:
                self._send_datagram(run[0] if len(run) == 1 else None, run, timeout, failed)
                run = []
            if msg is not None and batchable(msg):
                run = [msg]
            elif msg is not None:
                self._send_datagram(msg, [msg], timeout, failed)
        return failed

    def _send_datagram(self, single, msgs, timeout, failed) -> None:
        try:
            if single is not None:
                self.send(single, timeout)
            else:
                self._sendto(pack_batch(msgs), timeout)
        except can.CanError as exc:
            failed.extend((m, exc) for m in msgs)

    def fileno(self) -> int:
        """The receive socket's file descriptor."""
        return self._rx.fileno()

    def rx_drops(self) -> int:
        """Datagrams the kernel dropped before the last one received (its stamped
        ``SO_RXQ_OVFL`` count): the losses the reader has reached in the stream."""
        return self._rxq_ovfl

    def os_drops(self) -> int:
        """Datagrams the kernel dropped from this bus's full receive queue so far.

        Read on the receive socket itself (one ``getsockopt``; the receivers ask for it with
        every frame), not through :func:`socket_drops`' duplicate of the descriptor."""
        meminfo = None
        if self._rx is not None:
            try:
                raw = self._rx.getsockopt(socket.SOL_SOCKET, SO_MEMINFO,
                                          4 * (SK_MEMINFO_DROPS + 1))
                meminfo = struct.unpack_from("@I", raw, 4 * SK_MEMINFO_DROPS)[0]
            except (OSError, struct.error):
                meminfo = None
        return max(self._rxq_ovfl, meminfo or 0)

    def _close(self) -> None:
        for sock in (self._rx, self._tx):
            if sock is not None:
                try:
                    sock.close()
                except OSError:
                    pass

    def shutdown(self) -> None:
        super().shutdown()
        self._close()

    @staticmethod
    def _detect_available_configs() -> list[dict]:
        return [{"interface": INTERFACE, "channel": DEFAULT_GROUP}]


__all__ = ["HostUdpBus", "INTERFACE", "DEFAULT_GROUP", "DEFAULT_PORT", "BATCH_MAX",
           "socket_drops", "pack_message", "unpack_message", "pack_batch", "unpack_batch",
           "batchable"]
