"""Lock-step loses nothing: the plant does not run ahead of the passive recorder.

In lock-step the plant emits step ``k`` as soon as edt-fsw answered step ``k-1``, so the loop
runs as fast as the two processes allow. The recorder (a thread of the supervisor) reads the
same bus on its own socket and has no say in that pace: on a loaded or slow machine it fell
behind, its receive queue overflowed and the run lost frames from the recording (issue 19:
1752 kernel drops in a 600 s lock-step run under User-Mode Linux). Lock-step promises a
complete, deterministic record, so here the recorder holds the plant back (*backpressure*):

* the recorder reports, through a pipe to the plant, the ``STEP`` of every ``SIM_TIME`` it has
  read (:class:`StepReporter`; before any judgement, one 4-byte write per step);
* before it emits step ``k``, the plant waits until the recorder has read ``SIM_TIME`` of step
  ``k - 1 - LAG_STEPS`` (:class:`ObserverGate`). The recorder's queue then holds at most the
  frames of ``LAG_STEPS + 2`` steps (~20 frames each: 200 with ``LAG_STEPS`` 8, about 200 kB
  of kernel memory as SocketCAN frames, 30 datagrams on a batching udp_host; the recorder's
  buffer, :func:`protocols.bus.enlarge_rcvbuf`, is at least twice the kernel's default
  ``net.core.rmem_max`` of 212992 bytes), so however late it is descheduled (a CPU hog,
  SIGSTOP) it cannot overflow: the loop waits. The lag is a slack, not a delay: the recorder
  shares the supervisor's GIL with the ground link and is descheduled for a millisecond now
  and then; with ``LAG_STEPS`` 1 each such pause stopped the plant, with 8 it can catch up.
  Measured (issue 21, ``bench.perf.lockstep_speed``, the lags alternated run by run): at
  13:50 UTC lag 1 against 16 with edt-fsw-c 1650/1607x against 2025/2194x, and lag 1 against
  8 with edt-fsw 928/905x against 1077/1085x; at 14:45 UTC, the machine slower as a whole,
  1 against 8 gave no difference beyond the spread (edt-fsw-c medians 1200 and 1224x,
  edt-fsw 694 and 610x, each of three runs spread by 20-35 %);
* edt-fsw needs no gate: the plant waits for its command of step ``k-1``, which it sends only
  after it read everything up to ``SIM_TIME`` ``k-1``; the plant reads its own queue.

A gate is not a hang: when the recorder ends (the pipe's other end closes) or has not moved for
:data:`WAIT_MAX_S`, the gate opens for the rest of the run (counted in ``timeouts``; frames the
recorder then loses are ``recording_incomplete`` in the summary, not forgery). Paced runs have
no gate: their clock is the wall's, and an overloaded observer is reported, not waited for.

Why this design and not the others (docs/architecture.md, "Lock-step loses nothing"): recording
inside the plant process would put the recorder's work on the plant's critical path and make it
no longer an independent third observer; a larger buffer and a faster recorder only move the
limit (a recorder stopped for a few seconds overflows any buffer at lock-step rates).
"""
from __future__ import annotations

import errno
import os
import select
import struct
import time

#: Steps the recorder may lag behind the plant's last emitted step before the plant waits.
LAG_STEPS = 8
#: The longest the plant waits for the recorder in one step before the gate opens for good [s].
WAIT_MAX_S = 30.0
_REPORT = struct.Struct("<I")
_STEP_MOD = 1 << 16              # SIM_TIME's STEP is 16 bits wide


class StepReporter:
    """The recorder's end: ``report(step)`` for every SIM_TIME read (never blocks)."""

    def __init__(self, fd: int):
        self.fd = fd
        os.set_blocking(fd, False)
        self.reports = 0
        self.full = 0                # reports the pipe had no room for (the plant not reading)

    def report(self, step: int) -> None:
        try:
            os.write(self.fd, _REPORT.pack(int(step) % _STEP_MOD))
            self.reports += 1
        except BlockingIOError:
            self.full += 1
        except OSError as exc:       # the plant has gone (EPIPE): nothing to hold back
            if exc.errno != errno.EPIPE:
                raise

    def close(self) -> None:
        try:
            os.close(self.fd)
        except OSError:
            pass


class ObserverGate:
    """The plant's end: :meth:`wait_for` blocks until the recorder has read a step.

    Parameters
    ----------
    fd : int
        The read end of the recorder's pipe.
    wait_max_s : float
        :data:`WAIT_MAX_S`.
    clock_ns : callable
        Monotonic clock [ns].
    """

    def __init__(self, fd: int, wait_max_s: float = WAIT_MAX_S, clock_ns=time.monotonic_ns):
        self.fd = fd
        os.set_blocking(fd, False)
        self.wait_max_ns = int(wait_max_s * 1e9)
        self.clock_ns = clock_ns
        self.seen: int | None = None     # the last STEP (16 bits) the recorder read
        self.open = False                # True: no more waiting (the recorder ended, timed out)
        self.waits = 0                   # steps the plant had to wait in
        self.wait_ns = 0
        self.max_wait_ns = 0
        self.timeouts = 0
        self.closed = False              # the recorder's end closed

    def has_seen(self, step: int) -> bool:
        """True when the recorder read SIM_TIME ``step`` or a later one (16-bit circle)."""
        if step < 0:
            return True
        return self.seen is not None and (self.seen - step) % _STEP_MOD < _STEP_MOD // 2

    def before_emit(self, k: int) -> None:
        """The plant's call before it emits step ``k``: wait for SIM_TIME ``k - 1 -``
        :data:`LAG_STEPS`."""
        self.wait_for(k - 1 - LAG_STEPS)

    def wait_for(self, step: int) -> None:
        """Return once the recorder has read SIM_TIME ``step`` (or the gate is open)."""
        self._drain(0.0)
        if self.open or self.has_seen(step):
            return
        t0 = self.clock_ns()
        deadline = t0 + self.wait_max_ns
        while not (self.open or self.has_seen(step)):
            now = self.clock_ns()
            if now >= deadline:
                self.timeouts += 1
                self.open = True
                break
            self._drain(min((deadline - now) / 1e9, 0.5))
        waited = self.clock_ns() - t0
        self.waits += 1
        self.wait_ns += waited
        self.max_wait_ns = max(self.max_wait_ns, waited)

    def _drain(self, timeout_s: float) -> None:
        """Read every report queued (waiting up to ``timeout_s`` for the first)."""
        if timeout_s > 0:
            try:
                ready, _, _ = select.select([self.fd], [], [], timeout_s)
            except InterruptedError:
                return
            if not ready:
                return
        while True:
            try:
                data = os.read(self.fd, 4096)
            except BlockingIOError:
                return
            except OSError:
                data = b""
            if not data:                 # EOF: the recorder has ended
                self.closed = self.open = True
                return
            usable = len(data) - len(data) % _REPORT.size
            for (step,) in _REPORT.iter_unpack(data[:usable]):
                # the furthest step read, not the last: a replayed SIM_TIME (an old STEP, read
                # before any judgement) must not set the gate back (edt-bench verify's SEC-05
                # stalled the plant 30 s on one)
                if self.seen is None or (step - self.seen) % _STEP_MOD < _STEP_MOD // 2:
                    self.seen = step

    def counts(self) -> dict:
        """For plant_stats.json: how often and how long the recorder held the plant back."""
        return {"waits": self.waits, "wait_s": round(self.wait_ns / 1e9, 6),
                "max_wait_s": round(self.max_wait_ns / 1e9, 6), "timeouts": self.timeouts,
                "recorder_ended": self.closed, "lag_steps": LAG_STEPS}
