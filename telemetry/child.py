"""Stopping a child process: the one routine for every child the bench starts.

The supervisor's children (the plant, the flight software, the ground node) and the ``rerun``
server are stopped the same way: a signal (SIGINT or SIGTERM, each child's documented clean
stop), up to a grace period for it to exit, then SIGKILL. It lives in the lowest room that both
the supervisor (``bench``) and the Rerun server (``telemetry``) may import.
"""
from __future__ import annotations

import os
import signal
import subprocess
from typing import NamedTuple

#: After SIGKILL, how long to wait for the kernel to reap the child (s).
KILL_WAIT_S = 5.0


class Stopped(NamedTuple):
    """How a child ended: its exit code (None if it never ran), and whether it had to be killed."""
    returncode: int | None
    killed: bool


def signal_child(p: subprocess.Popen, sig: int, group: bool = False) -> None:
    """Send ``sig`` to ``p``, or with ``group`` to its whole process group when ``p`` leads one
    (started with ``start_new_session=True``): a wrapper script and the programs it runs get
    it together, so none is left behind on the bus. ``ProcessLookupError`` when none is left."""
    if group:
        try:
            if os.getpgid(p.pid) == p.pid:
                os.killpg(p.pid, sig)
                return
        except ProcessLookupError:
            if p.poll() is not None:
                raise
    p.send_signal(sig)


def stop_child(p: subprocess.Popen | None, sig: int = signal.SIGTERM,
               grace_s: float = 5.0, group: bool = False) -> Stopped:
    """Stop ``p``: ``sig``, then SIGKILL after ``grace_s`` if it is still running.

    With ``group`` (a child started in a session of its own) both signals go to its process
    group (:func:`signal_child`), and whatever of the group outlives the child is killed.
    A child that has already exited is only reaped. A child that vanished between the check
    and the signal (``ProcessLookupError``) is not an error."""
    if p is None:
        return Stopped(None, False)
    killed = False
    if p.poll() is None:
        try:
            signal_child(p, sig, group)
            p.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            killed = True
            signal_child(p, signal.SIGKILL, group)
            p.wait(timeout=KILL_WAIT_S)
        except ProcessLookupError:
            pass
    if group:
        try:
            os.killpg(p.pid, signal.SIGKILL)    # the group's stragglers (none: ESRCH)
        except (ProcessLookupError, PermissionError):
            pass
    return Stopped(p.returncode, killed)
