"""Network namespaces of the bench's own: which one a process is in, and a new one for this
process.

A loopback-only namespace (``unshare --net``, ``lo`` up) is a machine of its own as far as the
host-only bus is concerned: a ``udp_host`` group and port there reach nobody outside, and
taking its ``lo`` down (fault ``bus_down``, :mod:`bench.faults.link`) cuts nothing but the
processes inside. ``tools/netns_run.sh`` makes one for a whole command; :func:`enter_own_netns`
moves the calling process into one (each pytest-xdist worker of the udp_host stage, each
parallel session of ``edt-bench verify --jobs``).
"""
from __future__ import annotations

import ctypes
import os
import socket
import subprocess
import threading
from pathlib import Path

#: ``unshare(2)``'s flag for a new network namespace (<sched.h>; Python 3.11 has no os.unshare).
CLONE_NEWNET = 0x40000000


def netns_of(pid: int | str = "self") -> str | None:
    """The network namespace of a process (``net:[inode]``), or None when unreadable."""
    try:
        return os.readlink(f"/proc/{pid}/ns/net")
    except OSError:
        return None


def _parent(pid: int | str) -> int:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("PPid:"):
                return int(line.split()[1])
    except (OSError, ValueError):
        pass
    return 0


def own_netns() -> bool:
    """True in a network namespace of the bench's own: it holds no interface but ``lo``, and
    it was made below one of this process's ancestors (``unshare --net``), so taking ``lo``
    down there cuts nothing of the machine's."""
    if [name for _i, name in socket.if_nameindex()] != ["lo"]:
        return False
    mine, pid = netns_of("self"), _parent("self")
    while pid > 1:
        theirs = netns_of(pid)
        if theirs is not None and theirs != mine:
            return True
        pid = _parent(pid)
    return False


def _refused() -> str | None:
    """Why this process may not make a network namespace of its own (None: it may try)."""
    if os.environ.get("EDT_NO_NETNS") == "1":
        return "EDT_NO_NETNS=1 (no namespace of the bench's own)"
    if os.geteuid() != 0:
        return "not root (a network namespace needs CAP_SYS_ADMIN)"
    return None


def can_enter_own_netns() -> bool:
    """Whether a process here could make a network namespace of its own: not refused (root,
    ``EDT_NO_NETNS`` unset) and ``unshare --net`` works (not a container without
    CAP_SYS_ADMIN)."""
    if _refused() is not None:
        return False
    try:
        return subprocess.run(["unshare", "--net", "true"], capture_output=True,
                              timeout=10).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


def enter_own_netns() -> str | None:
    """Move this process into a new network namespace with ``lo`` up; None when done, else
    why not (nothing changed). Call it from the main thread, before any socket is opened:
    unshare moves only the calling thread, and a socket stays in the namespace it was made in.

    Raises
    ------
    RuntimeError
        If the namespace was made but its ``lo`` cannot be brought up (every bus in it would
        fail).
    """
    why = _refused()
    if why is not None:
        return why
    if threading.current_thread() is not threading.main_thread():
        return "not called from the main thread (/proc/self would name another namespace)"
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.unshare(CLONE_NEWNET) != 0:
        return f"unshare(CLONE_NEWNET) failed: {os.strerror(ctypes.get_errno())}"
    res = subprocess.run(["ip", "link", "set", "lo", "up"], capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"a new network namespace, but 'ip link set lo up' failed: "
                           f"{res.stderr.strip() or res.returncode}")
    return None
