"""The tether-current switch unit of the bench: command in, switch state and watchdog out.

Pure (no clock, no bus): the plant process calls :meth:`SwitchUnit.command` the moment a valid
``EDT_SWITCH_CMD`` arrives and :meth:`SwitchUnit.tick` with the simulation time, and reports
``state()`` in ``EDT_HK`` (``SWITCH_STATE``, ``WATCHDOG``).

Watchdog (safety behaviour)
---------------------------
If no valid command has arrived for ``watchdog_s`` of *simulation* time (default 3 s, i.e.
three missed 1 Hz commands), the unit falls back to its configured default state
(``default_closed``; default closed, because the passive configuration is stable with the
current on and keeps deorbiting) and reports ``WATCHDOG = 1``. The timer starts at the
first tick (the start of the run). The next valid command is applied at once and clears the
watchdog. Simulation time, not wall time, drives the timer, so a lock-step run behaves the
same however fast the host is.
"""
from __future__ import annotations

from dataclasses import dataclass

from bench.errors import BenchError

WATCHDOG_S_DEFAULT = 3.0


@dataclass
class SwitchState:
    """What ``EDT_HK`` reports: the switch as applied and whether the watchdog fired."""

    closed: bool
    watchdog: bool


class SwitchUnit:
    """Applies switch commands; falls back to ``default_closed`` after ``watchdog_s``.

    Parameters
    ----------
    watchdog_s : float
        Simulation time without a valid command after which the unit falls back [s] (> 0).
    default_closed : bool
        The fallback (and initial) state: True = circuit closed (current flows).
    """

    def __init__(self, watchdog_s: float = WATCHDOG_S_DEFAULT, default_closed: bool = True):
        if not (watchdog_s > 0):
            raise BenchError(f"switch watchdog_s must be > 0 s (got {watchdog_s})")
        self.watchdog_s = float(watchdog_s)
        self.default_closed = bool(default_closed)
        self.closed = self.default_closed
        self.watchdog = False
        self.last_command_t_s: float | None = None
        self.commands = 0
        self.watchdog_trips = 0

    def command(self, closed: bool, t_s: float) -> SwitchState:
        """Apply a valid command received at simulation time ``t_s`` [s]."""
        self.closed = bool(closed)
        self.watchdog = False
        self.last_command_t_s = float(t_s)
        self.commands += 1
        return self.state()

    def tick(self, t_s: float) -> SwitchState:
        """Advance the watchdog to simulation time ``t_s`` [s]; returns the state."""
        if self.last_command_t_s is None:
            self.last_command_t_s = float(t_s)  # the timer starts with the run
        if not self.watchdog and t_s - self.last_command_t_s >= self.watchdog_s - 1e-9:
            # 1e-9 s: sim times are sums of 1 s steps; keep 3 missed steps = 3 s exact.
            self.watchdog = True
            self.watchdog_trips += 1
            self.closed = self.default_closed
        return self.state()

    def state(self) -> SwitchState:
        return SwitchState(closed=self.closed, watchdog=self.watchdog)
