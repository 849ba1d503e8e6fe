"""Containment: a bench run's frames stay on its host, and another host cannot talk to it.

Two network namespaces stand for two hosts on one LAN: ``A`` runs the bench, ``B`` is the
neighbour, joined by a veth pair (A has a default route through it, like a lab machine). A
packet sniffer in B (an ``AF_PACKET`` socket on B's end: an independent reading of the wire)
counts every UDP datagram and IGMP report arriving from A.

* A default ``edt-bench run`` in A (no bus flags: udp_host, host-only) completes, and B sees
  **0** datagrams.
* The same run with the opt-in ``--bus-kwargs scope=lan`` completes too, and B sees its frames:
  the sniffer works and the first result is not an accident of the set-up.
* Datagrams B sends to the bench's port (unicast to A's address, and to the group) reach A — a
  wildcard-bound socket in A reads them, as python-can's udp_multicast would — but the bench's
  bus in A receives none of them.

Needs root (``ip netns``); runs on the ``udp_host`` bus stage.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
import time
import uuid
from pathlib import Path

import pytest

from protocols.udp_host import DEFAULT_GROUP, DEFAULT_PORT

ROOT = Path(__file__).resolve().parents[1]
A_ADDR, B_ADDR = "10.213.0.1", "10.213.0.2"

pytestmark = [
    pytest.mark.bus,
    pytest.mark.udp_host_only(reason="udp_host's containment (its frames stay on the host): "
                              "a vcan has no wire to leak onto"),
    pytest.mark.skipif(os.geteuid() != 0 or shutil.which("ip") is None,
                       reason="needs root and iproute2 to make two network namespaces"),
]

# Counts, on interface argv[1], IPv4/IPv6 UDP datagrams and IGMP packets until SIGTERM, then
# prints {"udp": n, "igmp": n, "udp_ports": {...}} (Ethernet frames parsed by hand: no tcpdump).
SNIFFER = textwrap.dedent("""
    import json, signal, socket, struct, sys
    s = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(0x0003))
    s.bind((sys.argv[1], 0))
    s.settimeout(0.2)
    counts = {"udp": 0, "igmp": 0, "udp_ports": {}}
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    print("ready", flush=True)
    while not stop:
        try:
            pkt, addr = s.recvfrom(65535)
        except socket.timeout:
            continue
        if addr[2] == socket.PACKET_OUTGOING:
            continue
        eth = struct.unpack("!H", pkt[12:14])[0]
        port = None
        if eth == 0x0800:
            ihl = (pkt[14] & 0x0F) * 4
            proto = pkt[23]
            if proto == 2:
                counts["igmp"] += 1
            elif proto == 17:
                port = struct.unpack("!H", pkt[14 + ihl + 2:14 + ihl + 4])[0]
        elif eth == 0x86DD and pkt[20] == 17:
            port = struct.unpack("!H", pkt[54 + 2:54 + 4])[0]
        if port is not None:
            counts["udp"] += 1
            counts["udp_ports"][str(port)] = counts["udp_ports"].get(str(port), 0) + 1
    print(json.dumps(counts), flush=True)
""")

# In A: a wildcard-bound socket joined to the group on va (what python-can's udp_multicast
# does) and the bench's own bus, both listening on the bench's port; prints what each read.
LISTENERS = textwrap.dedent("""
    import json, select, socket, struct, sys, time
    from protocols.udp_host import HostUdpBus
    group, port = sys.argv[1], int(sys.argv[2])
    wild = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    wild.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    wild.bind(("", port))
    wild.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
                    socket.inet_aton(group) + socket.inet_aton("0.0.0.0"))
    bench = HostUdpBus(group, port)
    print("ready", flush=True)
    got = {"wildcard_socket": 0, "bench_bus": 0}
    end = time.monotonic() + float(sys.argv[3])
    while time.monotonic() < end:
        if select.select([wild], [], [], 0.05)[0]:
            wild.recv(4096)
            got["wildcard_socket"] += 1
        if bench.recv(0.05) is not None:
            got["bench_bus"] += 1
    got["bench_foreign_datagrams"] = bench.datagrams["foreign"]
    bench.shutdown()
    print(json.dumps(got), flush=True)
""")


def ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True, timeout=30)


@pytest.fixture
def two_hosts():
    """Namespaces A (the bench host) and B (its neighbour), joined by veth; removed after."""
    tag = uuid.uuid4().hex[:6]
    a, b, va, vb = f"edt-a-{tag}", f"edt-b-{tag}", f"edta{tag}", f"edtb{tag}"
    try:
        ip("netns", "add", a)
        ip("netns", "add", b)
        ip("link", "add", va, "type", "veth", "peer", "name", vb)
        ip("link", "set", va, "netns", a)
        ip("link", "set", vb, "netns", b)
        for ns, dev, addr in ((a, va, A_ADDR), (b, vb, B_ADDR)):
            ip("-n", ns, "link", "set", "lo", "up")
            ip("-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
            ip("-n", ns, "link", "set", dev, "up")
        ip("-n", a, "route", "add", "default", "via", B_ADDR)
        yield {"a": a, "b": b, "va": va, "vb": vb}
    finally:
        for ns in (a, b):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=30)


def in_ns(ns: str, *cmd: str, **kw) -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    env["PYTHONUNBUFFERED"] = "1"
    return subprocess.Popen(["ip", "netns", "exec", ns, *cmd], cwd=ROOT, env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, **kw)


def started(proc: subprocess.Popen, what: str) -> None:
    line = proc.stdout.readline()
    assert line.strip() == "ready", f"{what} did not start: {line!r} {proc.stderr.read()}"


def sniff_during(hosts: dict, action) -> dict:
    sniffer = in_ns(hosts["b"], sys.executable, "-c", SNIFFER, hosts["vb"])
    started(sniffer, "the sniffer in B")
    try:
        action()
        time.sleep(0.5)  # let the last datagrams cross the veth
    finally:
        sniffer.terminate()
        out, err = sniffer.communicate(timeout=30)
    return json.loads(out.strip().splitlines()[-1])


def bench_run(hosts: dict, tmp_path: Path, name: str, *bus_flags: str) -> dict:
    scenario = tmp_path / "s.toml"
    scenario.write_text('[environment]\nionosphere = "constant"\n[run]\nduration_s = 10\n'
                        'speed = "lockstep"\n')
    proc = in_ns(hosts["a"], sys.executable, "-m", "bench.commands.run", "--scenario",
                 str(scenario), "--out", str(tmp_path / name), "--json", "--rerun", "off",
                 *bus_flags)
    out, err = proc.communicate(timeout=240)
    assert proc.returncode == 0, err[-3000:]
    return json.loads(out)


def test_default_run_sends_nothing_to_the_neighbour_and_the_opt_in_does(two_hosts, tmp_path):
    runs = {}
    seen = sniff_during(two_hosts, lambda: runs.update(
        default=bench_run(two_hosts, tmp_path, "default")))
    s = runs["default"]
    assert s["ok"] and s["bus"]["interface"] == "udp_host" and "host-only" in s["bus"]["why"]
    assert s["frames"]["SIM_TIME"]["received"] >= 10       # the loop did run, on loopback
    assert seen["udp"] == 0 and seen["igmp"] == 0, seen

    seen_lan = sniff_during(two_hosts, lambda: runs.update(
        # the port named: a run that names neither takes a fresh one of its own (ICD 2.2);
        # one frame per datagram (batch=0), so that the datagrams sniffed count the frames
        lan=bench_run(two_hosts, tmp_path, "lan", "--bus-kwargs", "scope=lan",
                      f"port={DEFAULT_PORT}", "batch=0")))
    s = runs["lan"]
    assert s["ok"] and "SPANS HOSTS" in s["bus"]["why"]
    # Every frame the plant and edt-fsw sent crossed the wire (the recorder's count).
    sent = sum(f["sent"] for f in s["frames"].values())
    assert seen_lan["udp_ports"].get(str(DEFAULT_PORT), 0) >= sent > 0, (seen_lan, sent)


def test_datagrams_from_the_neighbour_are_not_received(two_hosts):
    listeners = in_ns(two_hosts["a"], sys.executable, "-c", LISTENERS, DEFAULT_GROUP,
                      str(DEFAULT_PORT), "3.0")
    started(listeners, "the listeners in A")
    sender = textwrap.dedent(f"""
        import socket
        from protocols.udp_host import pack_message
        import can
        d = pack_message(can.Message(arbitration_id=0x40, is_extended_id=False, data=bytes(8)))
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
        s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("{B_ADDR}"))
        for _ in range(3):
            s.sendto(d, ("{A_ADDR}", {DEFAULT_PORT}))        # unicast to the bench host
            s.sendto(d, ("{DEFAULT_GROUP}", {DEFAULT_PORT}))  # the bench's group
    """)
    subprocess.run(["ip", "netns", "exec", two_hosts["b"], sys.executable, "-c", sender],
                   check=True, cwd=ROOT, timeout=60)
    out, err = listeners.communicate(timeout=60)
    got = json.loads(out.strip().splitlines()[-1])
    assert got["wildcard_socket"] == 6, (got, err)  # they arrived: a wildcard bind reads them
    assert got["bench_bus"] == 0, got
