"""Real-time priority for the loop: ``run.rt_priority`` (``edt-bench run --rt-priority N``).

With ``N`` > 0 the plant's loop thread and the flight software's process run under Linux's
``SCHED_FIFO`` at priority ``N``: a waking one runs at once instead of after the slice of
whatever else holds the core (the recorder, the ground link, a compiler). On the shared 2-core
machine the bench is measured on, that is where a 1 Hz step's latency tail came from: the
command was on the wire and the plant was not running yet (docs/architecture.md, "The 1 Hz
loop's latency"). The plant's other threads (its Rerun telemetry) and the observers keep the
normal scheduler; so does everything when ``N`` is 0, the default.

Needs root or ``CAP_SYS_NICE`` (or an ``RLIMIT_RTPRIO`` of at least ``N``): :func:`check`
says so before anything starts. A flight software run this way must block while it waits
for frames (never spin), or it holds a core from everything of lower priority.
"""
from __future__ import annotations

import os
import threading

from bench.errors import BenchError

POLICY_NAMES = {os.SCHED_OTHER: "SCHED_OTHER", os.SCHED_FIFO: "SCHED_FIFO",
                os.SCHED_RR: "SCHED_RR", os.SCHED_BATCH: "SCHED_BATCH",
                os.SCHED_IDLE: "SCHED_IDLE"}


def check(priority: int) -> None:
    """Raise BenchError unless this process may schedule a thread ``SCHED_FIFO priority``
    (tried on a short-lived thread of its own; nothing else changes)."""
    if priority <= 0:
        return
    result: list[BaseException | None] = [None]

    def probe():
        try:
            enter(priority)
        except OSError as exc:
            result[0] = exc

    t = threading.Thread(target=probe, name="rt-probe")
    t.start()
    t.join()
    if result[0] is not None:
        raise BenchError(
            f"run.rt_priority {priority} (--rt-priority): this process may not use SCHED_FIFO "
            f"({result[0].strerror or result[0]}); it needs root, CAP_SYS_NICE or an "
            f"RLIMIT_RTPRIO of at least {priority} (ulimit -r), or leave it 0")


def apply_to(pid: int, priority: int) -> None:
    """Process ``pid``'s main thread to ``SCHED_FIFO priority`` (threads it starts afterwards
    inherit it); pid 0: the calling thread (Linux)."""
    os.sched_setscheduler(pid, os.SCHED_FIFO, os.sched_param(priority))


def enter(priority: int) -> None:
    """The calling thread to ``SCHED_FIFO priority``."""
    apply_to(0, priority)


def child_under(pid: int, priority: int, events: list) -> str:
    """A child just started (the flight software) under ``SCHED_FIFO priority`` when it is
    above 0; the policy it runs under. A refusal is an event of the run, not its end."""
    if priority > 0:
        try:
            apply_to(pid, priority)
        except OSError as exc:
            events.append(f"the flight software could not be given SCHED_FIFO {priority}: "
                          f"{exc.strerror or exc}")
    return describe(pid)


def describe(pid: int = 0) -> str:
    """``"SCHED_FIFO 10"``, ``"SCHED_OTHER"``: the policy of thread or process ``pid`` (0: the
    calling thread); ``"gone"`` when it no longer exists."""
    try:
        policy = os.sched_getscheduler(pid)
        prio = os.sched_getparam(pid).sched_priority
    except OSError:
        return "gone"
    name = POLICY_NAMES.get(policy, str(policy))
    return f"{name} {prio}" if prio else name
