"""``bus_down``: the bus's network interface down and up again, with ``ip link``.

On SocketCAN the interface is the channel (``vcan0``): down, every send fails with ENETDOWN and
each open socket gets the error once. On ``udp_host`` the frames travel on the loopback
interface: down, every send fails with ENETUNREACH (a socket error on the host bus, measured:
``udp_host: send failed: [Errno 101] Network is unreachable``) and nothing is received; after
``ip link set lo up`` the group memberships still hold and delivery resumes. Taking ``lo``
down cuts every local connection of that network namespace, so this is done only in a
namespace of the bench's own (``tools/netns_run.sh``, which ``make test-bus-udp`` uses), never
in the machine's.
"""
from __future__ import annotations

import os
import socket
import subprocess

from bench.errors import BenchError
from bench.netns import own_netns


class Link:
    """One interface to take down and up (``ip link set IFACE down|up``)."""

    def __init__(self, iface: str):
        self.iface = iface
        self.changes = 0

    @classmethod
    def for_bus(cls, bus_cfg: dict) -> "Link":
        """The interface of the run's bus (BenchError when it cannot or must not be done)."""
        kind = bus_cfg.get("interface")
        if os.geteuid() != 0:
            raise BenchError("fault bus_down: taking an interface down needs root "
                             "(CAP_NET_ADMIN)")
        if kind == "socketcan":
            iface = str(bus_cfg.get("channel"))
            if iface not in [name for _i, name in socket.if_nameindex()]:
                raise BenchError(f"fault bus_down: interface {iface} does not exist")
            return cls(iface)
        if kind == "udp_host":
            if not own_netns():
                raise BenchError("fault bus_down on udp_host takes the loopback interface down: "
                                 "only in a loopback-only network namespace of the bench's own "
                                 "(e.g. tools/netns_run.sh edt-bench run ...), never the "
                                 "machine's")
            return cls("lo")
        raise BenchError(f"fault bus_down: supported on socketcan and udp_host, not {kind}")

    def set(self, up: bool) -> None:
        """``ip link set IFACE up|down`` (BenchError with ip's message if it fails)."""
        state = "up" if up else "down"
        res = subprocess.run(["ip", "link", "set", self.iface, state], capture_output=True,
                             text=True)
        if res.returncode != 0:
            raise BenchError(f"ip link set {self.iface} {state}: {res.stderr.strip()}")
        self.changes += 1
