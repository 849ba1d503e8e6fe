"""Processes of a run and their sockets (Linux ``/proc``): what they are bound to, how to stop them.

``bound_sockets(pids)`` reads each process's open file descriptors (``socket:[inode]``) and
its network namespace's ``/proc/<pid>/net/{udp,udp6,tcp,tcp6}`` tables, and returns every
UDP socket (a bound UDP socket receives from anyone who can reach it) and every TCP socket
in the LISTEN state, with its local address. Used by the ground-station tests to check that a
run listens on loopback only.
"""
from __future__ import annotations

import ipaddress
import os
import signal
import subprocess
from dataclasses import dataclass
from pathlib import Path

TCP_LISTEN = "0A"


@dataclass(frozen=True)
class Bound:
    pid: int
    proto: str
    address: ipaddress.IPv4Address | ipaddress.IPv6Address
    port: int


def descendants(pid: int) -> list[int]:
    """``pid`` and every live process below it."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        children.setdefault(ppid, []).append(int(entry.name))
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        todo.extend(children.get(p, []))
    return out


def _inodes(pid: int) -> set[str]:
    found = set()
    try:
        fds = os.listdir(f"/proc/{pid}/fd")
    except OSError:
        return found
    for fd in fds:
        try:
            link = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if link.startswith("socket:["):
            found.add(link[8:-1])
    return found


def _address(hex_addr: str):
    raw = bytes.fromhex(hex_addr)
    if len(raw) == 4:
        return ipaddress.IPv4Address(raw[::-1])
    # IPv6: four 32-bit words, each in host (little-endian) order
    return ipaddress.IPv6Address(b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4)))


def bound_sockets(pids) -> list[Bound]:
    """Every UDP socket and listening TCP socket of ``pids`` with its local address."""
    out = []
    for pid in pids:
        inodes = _inodes(pid)
        for proto in ("udp", "udp6", "tcp", "tcp6"):
            try:
                lines = Path(f"/proc/{pid}/net/{proto}").read_text().splitlines()[1:]
            except OSError:
                continue
            for line in lines:
                cols = line.split()
                local, state, inode = cols[1], cols[3], cols[9]
                if inode not in inodes or (proto.startswith("tcp") and state != TCP_LISTEN):
                    continue
                addr, port = local.split(":")
                out.append(Bound(pid, proto, _address(addr), int(port, 16)))
    return out


def exposed(sockets: list[Bound], bus_group: str | None = None) -> list[Bound]:
    """The sockets bound to anything but loopback (or the run's own bus group, when the bus
    channel is a udp_host group address; a SocketCAN channel such as vcan0 has none)."""
    try:
        group = ipaddress.ip_address(bus_group) if bus_group else None
    except ValueError:
        group = None
    return [s for s in sockets if not s.address.is_loopback and s.address != group]


def stop_run(proc) -> None:
    """Stop a run the test gives up on: SIGINT (the supervisor stops its children, which live
    in sessions of their own), then SIGKILL to it and every process below it. Killing only
    the supervisor would leave its edt-fsw answering the next test's SIM_TIMEs (on vcan0 all
    tests share one bus)."""
    if proc.poll() is not None:
        return
    family = descendants(proc.pid)
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        for pid in family:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        proc.wait(timeout=10)
