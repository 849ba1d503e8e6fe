"""How the plant process runs: :class:`LoopSettings`, from a resolved scenario by
:func:`settings_from_config` (re-exported by :mod:`bench.loop.plant_node.process`)."""
from __future__ import annotations

import os
from dataclasses import dataclass, field

from bench.faults.send_hooks import Faults


@dataclass
class LoopSettings:
    """How the plant process runs (from the resolved configuration)."""

    duration_s: float = 600.0
    step_s: float = 1.0
    speed: float | None = None          # None = lock-step
    deadline_ms: float = 100.0
    lockstep_timeout_s: float = 2.0
    startup_timeout_s: float = 60.0
    watchdog_s: float = 3.0
    default_closed: bool = True
    faults: Faults = field(default_factory=Faults)
    #: A file the flight software writes once its kernels are in ($EDT_PEER_READY_FILE, set
    #: by edt-bench run for its edt-fsw): the start-up timeout counts only from then on.
    peer_ready_file: str | None = None
    #: SCHED_FIFO priority of the loop's thread (0: the normal scheduler; bench.loop.realtime)
    rt_priority: int = 0

    @property
    def n_steps(self) -> int:
        return int(round(self.duration_s / self.step_s))


def settings_from_config(cfg: dict) -> LoopSettings:
    """LoopSettings from a resolved scenario (bench.loop.scenario.resolve)."""
    from bench.loop.plant_node.pacing import parse_speed
    run, sw = cfg["run"], cfg["switch"]
    return LoopSettings(
        duration_s=run["duration_s"], step_s=run["step_s"], speed=parse_speed(run["speed"]),
        deadline_ms=run["deadline_ms"], lockstep_timeout_s=run["lockstep_timeout_s"],
        startup_timeout_s=run["startup_timeout_s"], watchdog_s=sw["watchdog_s"],
        default_closed=sw["default_closed"], faults=Faults.from_config(cfg["faults"]),
        peer_ready_file=os.environ.get("EDT_PEER_READY_FILE") or None,
        rt_priority=run.get("rt_priority", 0))
