"""Pacing of the 1 Hz loop against absolute deadlines on the monotonic clock.

The loop never calls ``sleep(period)``: cycle ``k`` is due at ``t0 + k * period / speed`` on
``time.monotonic_ns``, so a late cycle does not push later ones back. The pacer sleeps to
``spin_ns`` before the deadline and then spins on the clock; ``bench/perf/loop_latency.py``
measures what the spin buys on this machine (Linux ``nanosleep`` wakes ~50-100 µs late; a
300 µs spin removes most of that at the cost of ~0.03 % of one core at 1 Hz).

Time modes (one flag, ``--speed``): ``1`` real time, ``N`` N-times faster and paced,
``lockstep`` no pacing at all (the plant waits for the command of step k before step k+1).

The clock and the sleep are injected, so tests drive the pacer with simulated time.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

from bench.errors import BenchError

LOCKSTEP = "lockstep"
# Default spin window before each deadline [ns] (see module docstring; measured by
# bench/perf/loop_latency.py --spin-us).
SPIN_NS_DEFAULT = 300_000


def parse_speed(text: str | float | int | None) -> float | None:
    """Parse a ``--speed`` value: ``lockstep`` -> None, otherwise a factor > 0.

    Raises
    ------
    BenchError
        If the text is neither ``lockstep`` nor a positive number.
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
