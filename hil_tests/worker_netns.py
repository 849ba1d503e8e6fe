"""Each pytest-xdist worker of the udp_host bus stage in a network namespace of its own.

Why: fault ``bus_down`` on udp_host takes the loopback interface down for a few seconds
(``ip link set lo down``: :mod:`bench.faults.link`), and with it every bus of that network
namespace, whoever's it is: the sends of every plant there fail with ENETUNREACH, so whole
steps never reach the wire. ``test_faults_bus.py::test_bus_down`` and the verify campaign's
``active`` session (FLT-03, in ``test_verify_fsw.py``'s whole campaigns) take it down. When
every worker shared ``tools/netns_run.sh``'s one namespace, that outage reached the tests the
other workers ran meanwhile, runs that were attacked by nobody: their receivers saw an
authentic SIM_TIME 30 steps ahead of the last one heard, with nothing lost in their own
receive queues, and refused it as implausible until they re-anchored, as they must
(docs/faults.md, ``bus_down``). Measured: the clean-clone ``make test`` of 2026-12-25 03:10
UTC with 3 workers, ``test_verdict_runs.py``'s starved-recorder run with 16 frames edt-fsw
refused as implausible (2 SIM_TIMEs and 3 measurements each, with their PLANT_AUTHs) and
``test_soak_smoke_15s`` with 13 of 15 SIM_TIMEs sent; the same 16 when lo is taken down for 3 s
beside that run alone.

So each worker moves itself (the thread that runs its tests, and every process it starts from
then on) into a new network namespace with ``lo`` up, before its first test: a test's link
fault reaches only its own worker, which runs one test at a time. The workers talk to the
controller over pipes, not the network. Only for ``EDT_TEST_BUS=udp_host`` (vcan0 lives in the
namespace the tests were started in) and as root (CAP_SYS_ADMIN; without it bus_down cannot
take ``lo`` down either, so nothing can reach another worker).
"""
from __future__ import annotations

import ctypes
import os
import subprocess
import threading

#: ``unshare(2)``'s flag for a new network namespace (<sched.h>; Python 3.11 has no os.unshare).
CLONE_NEWNET = 0x40000000


def netns_of(pid: int | str = "self") -> str | None:
    """The network namespace of a process (``net:[inode]``), or None when unreadable."""
    try:
        return os.readlink(f"/proc/{pid}/ns/net")
    except OSError:
        return None


def enter_own_netns() -> str | None:
    """Move this process into a new network namespace with ``lo`` up; None when done, else
    why not (nothing changed). Call it from the main thread, before any socket is opened:
    unshare moves only the calling thread, and a socket stays in the namespace it was made in.

    Raises
    ------
    RuntimeError
        If the namespace was made but its ``lo`` cannot be brought up (every bus test in it
        would fail).
    """
    if os.environ.get("EDT_NO_NETNS") == "1":
        return "EDT_NO_NETNS=1 (no namespace of the tests' own)"
    if os.geteuid() != 0:
        return "not root (a network namespace needs CAP_SYS_ADMIN)"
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
