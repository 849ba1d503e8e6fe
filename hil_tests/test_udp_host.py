"""The host-only bus ``udp_host`` (protocols/udp_host.py) on this host's loopback.

Single-process checks of what makes it host-only and CAN-like: the socket options it sends
with, what its receive socket refuses, that a bus object never hears its own frames, the
datagram format, and the receive-queue overflow count. What another host sees (nothing) is
tested across two network namespaces in ``test_bus_containment.py``.
"""
from __future__ import annotations

import random
import socket
import struct
import time

import can
import pytest

from protocols import udp_host
from protocols.udp_host import HostUdpBus, pack_message, unpack_message


@pytest.fixture
def where():
    """A group and port of this test alone (nothing else on the host uses them)."""
    rng = random.SystemRandom()
    return f"239.255.{rng.randrange(256)}.{rng.randrange(1, 255)}", rng.randrange(40000, 60000)


@pytest.fixture
def pair(where):
    group, port = where
    a = HostUdpBus(group, port)
    b = HostUdpBus(group, port)
    yield a, b
    a.shutdown()
    b.shutdown()


def frame(arb_id=0x101, data=b"\x01\x02\x03\x04\x05\x06\x07\x08", **kw):
    return can.Message(arbitration_id=arb_id, is_extended_id=False, data=data, **kw)


def recv_all(bus, timeout=0.3):
    out = []
    while (msg := bus.recv(timeout)) is not None:
        out.append(msg)
    return out


def test_registered_with_python_can_as_udp_host(where):
    assert "udp_host" in can.VALID_INTERFACES
    bus = can.Bus(interface="udp_host", channel=where[0], port=where[1])
    try:
        assert isinstance(bus, HostUdpBus)
    finally:
        bus.shutdown()


def test_frames_reach_the_other_bus_and_never_their_sender(pair):
    a, b = pair
    sent = [frame(0x100 + i, bytes([i] * 8)) for i in range(5)]
    for m in sent:
        a.send(m)
    got = recv_all(b)
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == \
        [(m.arbitration_id, bytes(m.data)) for m in sent]
    assert recv_all(a, 0.2) == []            # like SocketCAN with receive_own_messages off
    assert a.datagrams["own"] == 5 and b.datagrams == {"foreign": 0, "malformed": 0, "own": 0}
    # Kernel receive timestamps on the wall clock, within a second of now.
    assert all(abs(m.timestamp - time.time()) < 1.0 for m in got)


def test_receive_own_messages_when_asked(where):
    bus = HostUdpBus(*where, receive_own_messages=True)
    try:
        bus.send(frame())
        assert bus.recv(1.0).arbitration_id == 0x101
    finally:
        bus.shutdown()


def test_sends_on_loopback_with_hop_limit_zero(pair):
    a, _ = pair
    tx = a._tx
    assert tx.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL) == 0
    assert tx.getsockname()[0] == "127.0.0.1"
    # The receive socket is bound to the group, not to the wildcard address.
    assert a._rx.getsockname() == (a.group, a.port)
    assert "host-only" in a.describe() and "hop limit 0" in a.describe()


def test_unicast_to_the_port_is_not_read(pair):
    """python-can's udp_multicast binds ("", port): a unicast datagram to the port is a frame
    there. Here the socket is bound to the group address, so it never matches."""
    a, b = pair
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        raw.sendto(pack_message(frame(0x40)), ("127.0.0.1", b.port))
    finally:
        raw.close()
    assert recv_all(b, 0.3) == []


def test_malformed_datagrams_are_counted_and_skipped(pair):
    a, b = pair
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    raw.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
    raw.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, udp_host._mreqn(b.group, 1))
    try:
        for junk in (b"", b"xx", b"NOPE" + bytes(10), udp_host.MAGIC + bytes(200),
                     udp_host.MAGIC + bytes([0, 9, 1, 1, 0, 0]) + bytes(2)):  # DLC 9, 2 bytes
            raw.sendto(junk, (b.group, b.port))
    finally:
        raw.close()
    a.send(frame())
    got = recv_all(b)
    assert [m.arbitration_id for m in got] == [0x101]
    assert b.datagrams["malformed"] == 5


@pytest.mark.parametrize("kw", [dict(), dict(is_extended_id=True, arbitration_id=0x1ABCDEF),
                                dict(is_remote_frame=True, data=b"", dlc=8),
                                dict(is_error_frame=True),
                                dict(is_fd=True, bitrate_switch=True, data=bytes(range(64)))],
                         ids=["data", "extended", "remote", "error", "fd"])
def test_datagram_round_trip(kw):
    base = dict(arbitration_id=0x123, is_extended_id=False, data=b"\x10\x20\x30")
    base.update(kw)
    msg = can.Message(**base)
    back = unpack_message(pack_message(msg), 12.5, "ch")
    assert back.equals(can.Message(**base, timestamp=12.5, channel="ch"), timestamp_delta=None)


def test_receive_queue_overflow_is_counted(where):
    """Frames the kernel drops from a full receive queue show in os_drops: received plus
    dropped is exactly what was sent."""
    a = HostUdpBus(*where)
    b = HostUdpBus(*where)
    try:
        b._rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # a few datagrams
        n = 300
        for i in range(n):
            a.send(frame(0x101, struct.pack("<Q", i)))
        got = recv_all(b, 0.3)
        assert 0 < len(got) < n
        assert len(got) + b.os_drops() == n, (len(got), b.os_drops())
    finally:
        a.shutdown()
        b.shutdown()


@pytest.mark.parametrize("kw, text", [
    (dict(channel="vcan0"), "not an IP address"),
    (dict(channel="ff01::1"), "not an IPv4 multicast group"),
    (dict(channel="10.0.0.1"), "not an IPv4 multicast group"),
    (dict(port=0), "port must be 1..65535"),
    (dict(scope="galaxy"), "scope must be one of host, lan"),
    (dict(hop_limit=1), "scope=lan hop_limit=1"),
    (dict(scope="lan", hop_limit=0), "hop_limit 1..255"),
])
def test_bad_options_are_clear_errors(kw, text):
    with pytest.raises(can.CanInitializationError, match=text):
        HostUdpBus(**kw)


def test_reading_the_drop_count_leaks_no_descriptor(pair):
    """os_drops() is read at every step by edt-fsw and the recorder: it must not leak the
    descriptor it duplicates (1024 of them end a process under a default ulimit)."""
    import os

    a, _ = pair
    before = len(os.listdir("/proc/self/fd"))
    for _ in range(2000):
        a.os_drops()
    assert len(os.listdir("/proc/self/fd")) == before


def test_a_batch_arrives_as_its_frames_in_order(pair):
    """send_batch: runs of classical 8-byte frames go in batches of up to BATCH_MAX per
    datagram, any other frame alone, and the receiver hands them back one by one, in order."""
    a, b = pair
    msgs = [frame(0x100 + i, bytes([i]) * 8) for i in range(udp_host.BATCH_MAX + 9)]
    msgs.insert(4, can.Message(arbitration_id=0x1ABCDEF, data=b"\x01\x02", is_extended_id=True))
    msgs.insert(7, frame(0x222, b"\x09\x08\x07"))
    sent = []
    real = a._sendto
    a._sendto = lambda datagram, timeout: (sent.append(len(datagram)), real(datagram, timeout))
    assert a.send_batch(msgs) == []
    got = recv_all(b)
    assert [(m.arbitration_id, bytes(m.data), m.is_extended_id) for m in got] == \
        [(m.arbitration_id, bytes(m.data), m.is_extended_id) for m in msgs]
    # 4 frames, the extended one alone, 2, the 3-byte one alone, 16, then the last 3
    rec = udp_host.RECORD_BYTES
    assert sent == [4 * rec, 12, 2 * rec, 13, 16 * rec, 3 * rec]
    assert b.datagrams == {"foreign": 0, "malformed": 0, "own": 0}


def test_batch_layout_and_malformed_batches():
    msgs = [frame(0x101 + i, bytes(range(i, i + 8))) for i in range(3)]
    datagram = udp_host.pack_batch(msgs)
    assert datagram == b"".join(pack_message(m) for m in msgs)     # the single datagrams
    back = udp_host.unpack_batch(datagram, 3.0)
    assert [m.equals(can.Message(arbitration_id=o.arbitration_id, is_extended_id=False,
                                 data=o.data), timestamp_delta=None)
            for m, o in zip(back, msgs)] == [True] * 3
    # stamped a microsecond apart, in order (a log keeps the order, as on a CAN bus)
    assert [m.timestamp for m in back] == [3.0, 3.0 + 1e-6, 3.0 + 2e-6]
    rec = udp_host.RECORD_BYTES
    bad_magic = datagram[:rec] + b"NOPE" + datagram[rec + 4:]
    bad_dlc = datagram[:rec + 5] + b"\x07" + datagram[rec + 6:]
    too_many = udp_host.pack_batch([msgs[0]] * (udp_host.BATCH_MAX + 1))
    for junk in (bad_magic, bad_dlc, too_many, datagram[:-1], datagram[:rec]):
        assert udp_host.unpack_batch(junk, 0.0) is None


def test_a_malformed_batch_is_one_malformed_datagram(pair):
    a, b = pair
    good = udp_host.pack_batch([frame(0x101), frame(0x102)])
    a._sendto(good[:udp_host.RECORD_BYTES] + b"NOPE" + good[udp_host.RECORD_BYTES + 4:], None)
    a.send(frame(0x103))
    assert [m.arbitration_id for m in recv_all(b)] == [0x103]
    assert b.datagrams["malformed"] == 1
