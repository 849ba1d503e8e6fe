"""The supervisor's side of :class:`bench.faults.children.Children`: its children as the
process faults may touch them, and nothing else of the supervisor."""
from __future__ import annotations

import signal
from pathlib import Path

from telemetry.child import signal_child


class RunChildren:
    """:class:`bench.faults.children.Children` over a supervisor's process table.

    Parameters
    ----------
    procs : dict
        name -> subprocess.Popen, the supervisor's (read at each call: a restart replaces one).
    spawn : callable
        ``spawn(name)`` starts child ``name``'s command (again).
    run_dir, env, bus_cfg
        The run folder, the children's environment, the resolved bus configuration.
    events : list
        The run's event list; ``log`` tells the operator.
    """

    def __init__(self, procs: dict, spawn, run_dir: Path, env, bus_cfg, events: list, log):
        self._procs = procs
        self._spawn = spawn
        self.run_dir = Path(run_dir)
        self.env = env
        self.bus_cfg = bus_cfg
        self._events = events
        self._log = log

    def _signal(self, name: str, sig: int) -> None:
        # the flight software's whole process group: a wrapper script's programs too (the
        # plant's may hold a Rerun viewer it spawned, which outlives it on purpose)
        signal_child(self._procs[name], sig, group=name == "fsw")

    def kill(self, name: str) -> int:
        self._signal(name, signal.SIGKILL)
        return self._procs[name].pid

    def stop(self, name: str) -> None:
        self._signal(name, signal.SIGSTOP)

    def cont(self, name: str) -> None:
        self._signal(name, signal.SIGCONT)

    def respawn(self, name: str) -> int:
        self._procs[name].wait(timeout=5)
        self._spawn(name)
        return self._procs[name].pid

    def event(self, text: str) -> None:
        self._events.append(text)
        self._log(f"edt-bench run: {text}")
