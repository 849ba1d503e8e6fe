"""Pacing of the 1 Hz loop against absolute deadlines on the monotonic clock.

The loop never calls ``sleep(period)``: cycle ``k`` is due at ``t0 + k * period / speed`` on
``time.monotonic_ns``, so a late cycle does not push later ones back. The pacer sleeps to
``spin_ns`` before the deadline and then spins on the clock; ``bench/perf/loop_latency.py``
measures what the spin buys on this machine (Linux ``nanosleep`` wakes ~50-100 µs late, and
on these VMs now and then more; a 300 µs spin removes most of that, 1 ms nearly all, at the
cost of 0.03 % and 0.1 % of one core at 1 Hz: :func:`spin_ns_for`).

Time modes (one flag, ``--speed``): ``1`` real time, ``N`` N-times faster and paced,
``lockstep`` no pacing at all (the plant waits for the command of step k before step k+1).

The clock and the sleep are injected, so tests drive the pacer with simulated time.
"""
from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable

from bench.errors import BenchError

LOCKSTEP = "lockstep"
# Default spin window before each deadline [ns] (see module docstring; measured by
# bench/perf/loop_latency.py --spin-us).
SPIN_NS_DEFAULT = 300_000
# The plant's spin in a slow paced run: up to 1 ms, a hundredth of the period at most (0.1 % of
# one core at 1 Hz, 1 % at 10x), never under SPIN_NS_DEFAULT. Measured on this 2-core VM
# (2026-12-25 08:58 UTC, load 0.2-1, 400 cycles each at 10 Hz of an absolute-deadline loop
# like bench/perf/loop_latency's noise loop): a 300 us spin left lateness p99 0.054 ms and
# max 0.092 ms, 1 ms p99 0.0002 ms and max 0.002 ms; issue 21's 10-minute 1 Hz run had
# lateness p99 0.37 ms with 300 us (its goal: 0.2 ms); the same 10-minute run of the C flight
# software with the 1 ms spin (09:00 UTC, load 0.1): p99 0.001 ms, max 0.036 ms.
SPIN_NS_MAX = 1_000_000


def spin_ns_for(period_ns: int) -> int:
    """The spin window [ns] of a pacer with this wall-clock period (:data:`SPIN_NS_MAX`)."""
    return max(SPIN_NS_DEFAULT, min(SPIN_NS_MAX, period_ns // 100))
# Paced speeds the loop can keep [sim s per wall s]: below 0.01 a 1 s step takes over 100 s of
# wall time (a run that seems to stand still); above 1000 a step has 1 ms, less than the plant
# needs to integrate it (lock-step is then the faster mode).
SPEED_MIN = 0.01
SPEED_MAX = 1000.0


def parse_speed(text: str | float | int | None) -> float | None:
    """Parse a ``--speed`` value: ``lockstep`` -> None, otherwise a factor in
    :data:`SPEED_MIN` .. :data:`SPEED_MAX`.

    Raises
    ------
    BenchError
        If the text is neither ``lockstep`` nor a number in that range.
    """
    if text is None:
        return None
    if isinstance(text, (int, float)) and not isinstance(text, bool):
        value = float(text)
    else:
        s = str(text).strip().lower()
        if s in (LOCKSTEP, "lock-step", "ls"):
            return None
        try:
            value = float(s.rstrip("x"))
        except ValueError:
            raise BenchError(f"--speed must be 'lockstep' or a positive factor like 1 or 20 "
                             f"(got {text!r})") from None
    if not (value > 0.0) or value != value or value == float("inf"):
        raise BenchError(f"--speed must be 'lockstep' or a positive factor like 1 or 20 "
                         f"(got {text!r})")
    if not SPEED_MIN <= value <= SPEED_MAX:
        raise BenchError(f"--speed must be in {SPEED_MIN:g}..{SPEED_MAX:g} (a 1 s step every "
                         f"{1 / SPEED_MIN:g} s .. {1e3 / SPEED_MAX:g} ms of wall time), "
                         f"or 'lockstep' for as fast as the loop goes (got {text!r})")
    return value


def speed_label(speed: float | None) -> str:
    """The inverse of :func:`parse_speed` for logs and summaries."""
    return LOCKSTEP if speed is None else f"{speed:g}"


@dataclass
class Pacer:
    """Absolute-deadline pacer.

    Parameters
    ----------
    period_s : float
        Simulation time between cycles [s] (1.0 for the 1 Hz loop).
    speed : float
        Simulation seconds per wall second (> 0). Lock-step runs have no pacer.
    spin_ns : int
        Sleep until this long before the deadline, then spin [ns]. 0 disables the spin.
    clock_ns, sleep_s :
        Injected monotonic clock [ns] and sleep [s] (defaults: the real ones).
    """

    period_s: float
    speed: float = 1.0
    spin_ns: int = SPIN_NS_DEFAULT
    clock_ns: Callable[[], int] = time.monotonic_ns
    sleep_s: Callable[[float], None] = time.sleep
    t0_ns: int | None = None
    overruns: int = 0
    lateness_ns: list[int] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not self.period_s > 0 or not self.speed > 0:
            raise BenchError(f"pacer needs period_s > 0 and speed > 0 (got {self.period_s}, "
                             f"{self.speed})")
        self.period_ns = int(round(self.period_s / self.speed * 1e9))

    def start(self, t0_ns: int | None = None) -> int:
        """Fix the time origin (cycle 0 is due at ``t0_ns``); returns it."""
        self.t0_ns = self.clock_ns() if t0_ns is None else int(t0_ns)
        return self.t0_ns

    def deadline_ns(self, k: int) -> int:
        """Monotonic time [ns] at which cycle ``k`` is due."""
        if self.t0_ns is None:
            self.start()
        return self.t0_ns + k * self.period_ns

    def wait(self, k: int) -> int:
        """Block until cycle ``k`` is due; return its lateness [ns] (>= 0 when on time).

        A call made after the deadline has passed returns at once and counts an overrun
        (the previous cycle's work did not fit in its period).
        """
        deadline = self.deadline_ns(k)
        now = self.clock_ns()
        if now > deadline:
            self.overruns += 1
        else:
            coarse = deadline - self.spin_ns - now
            if coarse > 0:
                self.sleep_s(coarse / 1e9)
            now = self.clock_ns()
            while now < deadline:
                now = self.clock_ns()
        late = now - deadline
        self.lateness_ns.append(late)
        return late


# The plant was not running for longer than this (stopped, starved): a stall, accounted to the
# plant, and a paced run re-anchors its deadlines after it instead of bursting to catch up [ns].
STALL_MIN_NS = 250_000_000
# Lock-step wait once the flight software has missed 3 steps in a row: at least this [s] ...
DEGRADED_WAIT_S = 0.05
# ... and at least this many times the slowest of its last ANSWER_WINDOW answers (so the
# shortened wait never ends before a live flight software's answer: under TCG in the micro-VM
# edt-fsw answers in 100-300 ms, and a 50 ms wait then never saw an answer again).
ANSWER_MARGIN = 3.0
ANSWER_WINDOW = 32
# A paced run stops receiving this long before the next deadline (a blocking recv can return
# a few ms after its timeout on a loaded host, which would make the next emission late) [ns].
RECV_MARGIN_NS = 5_000_000


@dataclass
class StepTiming:
    """When the plant loop waits for the flight software, in either time mode.

    Lock-step (``speed=None``): the wait for the command of step k is bounded by
    ``lockstep_timeout_s`` of wall time; after three timeouts in a row it shrinks (so a
    stopped flight software costs little wall time) until the flight software answers again:
    to :data:`ANSWER_MARGIN` times the slowest of its last :data:`ANSWER_WINDOW` answers, at
    least :data:`DEGRADED_WAIT_S`, at most the full timeout. Any command accepted during a
    wait, even one that answers an earlier step (late), is an answer: the next step waits the
    full timeout again (a flight software slower than the shortened wait would otherwise
    never be waited for again, the rest of the run without a command). Paced (``speed=N``):
    step k starts at the :class:`Pacer`'s deadline k; the wait for its command ends early
    enough to integrate the rest of the step (3x the integration time's running average, at
    least 5 ms) before deadline k+1, and receiving continues until :data:`RECV_MARGIN_NS`
    before it.

    Parameters
    ----------
    step_s : float
        Simulation time per step [s].
    speed : float or None
        Simulation seconds per wall second; None = lock-step.
    lockstep_timeout_s : float
        Lock-step wait for one command [s wall].
    clock_ns : callable
        Monotonic clock [ns].
    """

    step_s: float
    speed: float | None
    lockstep_timeout_s: float
    clock_ns: Callable[[], int] = time.monotonic_ns
    pacer: Pacer | None = None
    lockstep_timeouts: int = 0
    consecutive_timeouts: int = 0
    shortened_waits: int = 0             # lock-step waits that were shortened
    late_recoveries: int = 0             # shortened waits ended by a late answer
    answer_ns: deque = field(default_factory=lambda: deque(maxlen=ANSWER_WINDOW))
    _wait_start_ns: int | None = None
    _wait_ns: int = 0
    integrate_ns_ewma: float = 0.0
    stalls: list = field(default_factory=list)

    def start(self, origin_ns: int) -> None:
        """Paced: step 0 was emitted at ``origin_ns`` (the handshake's answer)."""
        if self.speed is not None:
            period_ns = int(round(self.step_s / self.speed * 1e9))
            self.pacer = Pacer(period_s=self.step_s, speed=self.speed, clock_ns=self.clock_ns,
                               spin_ns=spin_ns_for(period_ns))
            self.pacer.start(origin_ns)

    def wait_step(self, k: int) -> int:
        """Block until step ``k`` is due (paced); its lateness [ns], 0 in lock-step.

        A step later than :data:`STALL_MIN_NS`, or than half its period (:meth:`stall_ns`),
        means the plant was not running: the stall is recorded and the deadlines re-anchored
        (:meth:`stalled`), so the steps after it are paced from now on instead of sent in a
        burst without waiting for their commands.
        """
        if self.pacer is None:
            return 0
        late = self.pacer.wait(k)
        if late > self.stall_ns():
            self.stalled(k, late)
        return late

    def stall_ns(self) -> int:
        """How late a paced step may be before it is the plant's stall [ns]: at most
        :data:`STALL_MIN_NS`, and at most half a period, the part the step's command keeps to
        arrive in (measured: at 10x on a loaded host a step left 107 ms late, the next one 0.5
        ms after it, before the flight software's answer to the first, which came late and
        unrecorded: no burst is left to the catch-up)."""
        return STALL_MIN_NS if self.pacer is None else min(STALL_MIN_NS,
                                                           self.pacer.period_ns // 2)

    def stalled(self, k: int, over_ns: int) -> int:
        """The plant was not running for ``over_ns`` [ns] during step ``k``: record it and
        move the pacer's origin by as much (sim time did not advance meanwhile, so neither
        do the deadlines); returns the shift [ns] for a wait in progress."""
        self.stalls.append({"step": k, "t_s": k * self.step_s, "wall_s": over_ns / 1e9})
        if self.pacer is not None:
            self.pacer.t0_ns += over_ns
        return over_ns

    def command_deadline_ns(self, k: int) -> int:
        """Until when to wait for the command of step ``k`` [ns, monotonic]."""
        if self.pacer is None:
            self._wait_start_ns = self.clock_ns()
            self._wait_ns = int(self.lockstep_wait_s() * 1e9)
            if self.consecutive_timeouts >= 3:
                self.shortened_waits += 1
            return self._wait_start_ns + self._wait_ns
        margin_ns = max(5_000_000, int(3 * self.integrate_ns_ewma))
        return self.pacer.deadline_ns(k + 1) - margin_ns

    def lockstep_wait_s(self) -> float:
        """The lock-step wait for the next command [s wall] (the class docstring)."""
        if self.consecutive_timeouts < 3:
            return self.lockstep_timeout_s
        slowest_s = max(self.answer_ns, default=0) / 1e9
        return min(self.lockstep_timeout_s, max(DEGRADED_WAIT_S, ANSWER_MARGIN * slowest_s))

    def command_wait_ended(self, answered: bool, heard: bool = False) -> None:
        """Count a lock-step timeout (a paced step never waits past its cut-off).

        ``answered``: the step's command came within the wait (how long it took is kept for
        the shortened wait); ``heard``: a command of an earlier step was accepted during the
        wait (late), so the flight software is alive."""
        if self.pacer is not None:
            return
        if answered:
            if self._wait_start_ns is not None:
                self.answer_ns.append(max(0, self.clock_ns() - self._wait_start_ns))
            self.consecutive_timeouts = 0
        else:
            self.lockstep_timeouts += 1
            if heard:
                if self.consecutive_timeouts >= 3:
                    self.late_recoveries += 1
                self.consecutive_timeouts = 0
            else:
                self.consecutive_timeouts += 1
        self._wait_start_ns = None

    def lockstep_counts(self) -> dict:
        """The lock-step waits' figures (``plant_stats.json``: what the plant waited for)."""
        return {"timeouts": self.lockstep_timeouts, "shortened_waits": self.shortened_waits,
                "late_recoveries": self.late_recoveries,
                "slowest_answer_s": round(max(self.answer_ns, default=0) / 1e9, 4),
                "shortened_wait_s": round(min(self.lockstep_timeout_s, max(
                    DEGRADED_WAIT_S, ANSWER_MARGIN * max(self.answer_ns, default=0) / 1e9)), 4)}

    def integrated(self, k: int, dt_ns: int) -> None:
        """The plant took ``dt_ns`` to integrate step ``k`` (running average for the cut-off)."""
        self.integrate_ns_ewma = dt_ns if k == 0 else 0.9 * self.integrate_ns_ewma + 0.1 * dt_ns

    def receive_until_ns(self, k: int) -> int | None:
        """Paced: keep receiving after step ``k``'s integration until this time; lock-step None."""
        if self.pacer is None:
            return None
        return self.pacer.deadline_ns(k + 1) - min(RECV_MARGIN_NS, self.pacer.period_ns // 10)

    def sim_time_of(self, rx_ns: int, k: int) -> float:
        """Simulation time [s] of wall time ``rx_ns`` during step ``k`` (paced; clamped to the
        step); lock-step: the step's start."""
        if self.pacer is None:
            return k * self.step_s
        dt = (rx_ns - self.pacer.deadline_ns(k)) * 1e-9 * self.pacer.speed
        return k * self.step_s + min(max(dt, 0.0), self.step_s)

    @property
    def overruns(self) -> int:
        return self.pacer.overruns if self.pacer is not None else 0
