"""One injected fault's life in the supervisor: pending -> active -> done.

:class:`Action` is the base of every process-level fault (:mod:`bench.faults.process`) and of
the attacks (:mod:`bench.faults.attack`): it starts the fault when the run's simulation time
reaches ``at_s``, ends it after ``duration_s`` (of simulation or wall time), and keeps the
report the verdict reads. Subclasses say what starting and stopping do.
"""
from __future__ import annotations

from bench.errors import BenchError


class Action:
    """One injection's life: pending -> active -> done."""

    wall_duration = False   # the duration counts wall time (else simulation time)

    def __init__(self, inj, runner: "bench.faults.process.ProcessFaults"):
        self.inj = inj
        self.r = runner
        self.state = "pending"
        self.report = {"name": inj.name, "requested_at_s": inj.at_s,
                       "duration_s": inj.duration_s, "at_s": None, "end_s": None,
                       "wall_s": None, "error": None}
        self._t_wall = 0.0
        self._end_seen_s: float | None = None   # sim time seen when a wall-time fault ended

    def poll(self, t_s: float, wall: float) -> None:
        if self._end_seen_s is not None and t_s > self._end_seen_s:
            # The first step seen after a wall-time fault (the recorder heard nothing while
            # the bus was down or the plant stopped): the fault's end in simulation time.
            self.report["end_s"] = t_s
            self._end_seen_s = None
        if self.state == "pending" and t_s >= self.inj.at_s:
            self.state = "active"
            self._t_wall = wall
            self.report["at_s"] = t_s
            self._do(self.start, t_s)
            if not self.has_end():
                self.state = "done"
        elif self.state == "active" and self.due(t_s, wall):
            self.end(t_s, wall)

    def due(self, t_s: float, wall: float) -> bool:
        """The fault's duration is over (wall or simulation time, :attr:`wall_duration`)."""
        if self.wall_duration:
            return wall - self._t_wall >= self.inj.duration_s
        return t_s >= self.report["at_s"] + self.inj.duration_s

    def end(self, t_s: float, wall: float) -> None:
        self.state = "done"
        self.report["end_s"] = t_s
        if self.wall_duration:
            self._end_seen_s = t_s
        self.report["wall_s"] = round(wall - self._t_wall, 3)
        self._do(self.stop, t_s)

    def _do(self, fn, t_s: float) -> None:
        try:
            fn(t_s)
        except (OSError, BenchError) as exc:
            self.report["error"] = f"{type(exc).__name__}: {exc}"
            self.r.event(f"fault {self.inj.name}: {self.report['error']}")

    def has_end(self) -> bool:
        return True

    def start(self, t_s: float) -> None:
        raise NotImplementedError

    def stop(self, t_s: float) -> None:
        """Undo the fault (default: nothing to undo)."""
