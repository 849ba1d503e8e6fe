"""Stopping a child process: the one routine for every child the bench starts.

The supervisor's children (the plant, the flight software, the ground node) and the ``rerun``
server are stopped the same way: a signal (SIGINT or SIGTERM, each child's documented clean
stop), up to a grace period for it to exit, then SIGKILL. It lives in the lowest room that both
the supervisor (``bench``) and the Rerun server (``telemetry``) may import.
"""
from __future__ import annotations

import signal
import subprocess
from typing import NamedTuple

#: After SIGKILL, how long to wait for the kernel to reap the child (s).
KILL_WAIT_S = 5.0


class Stopped(NamedTuple):
    """How a child ended: its exit code (None if it never ran), and whether it had to be killed."""
    returncode: int | None
    killed: bool


def stop_child(p: subprocess.Popen | None, sig: int = signal.SIGTERM,
               grace_s: float = 5.0) -> Stopped:
    """Stop ``p``: ``sig``, then SIGKILL after ``grace_s`` if it is still running.

    A child that has already exited is only reaped. A child that vanished between the check
    and the signal (``ProcessLookupError``) is not an error."""
    if p is None:
        return Stopped(None, False)
    killed = False
    if p.poll() is None:
        try:
            p.send_signal(sig)
            p.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            killed = True
            p.kill()
            p.wait(timeout=KILL_WAIT_S)
        except ProcessLookupError:
            pass
    return Stopped(p.returncode, killed)
