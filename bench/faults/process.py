"""The faults the supervisor injects: processes killed, stopped, restarted; the bus link; disk.

:class:`ProcessFaults` watches the run's simulation time (the recorder's last ``SIM_TIME``
step, every millisecond, so a lock-step run is hit within a step or two) and acts when an
injection is due:

=====================  ==================================================================
``fsw_crash``          SIGKILL the flight software (not restarted)
``fsw_crash_restart``  SIGKILL the flight software; ``duration_s`` of sim time later the
                       same command again (:meth:`bench.faults.children.Children.respawn`)
``fsw_hang``           SIGSTOP the flight software; SIGCONT after ``duration_s`` of sim time
``plant_stall``        SIGSTOP the plant; SIGCONT after ``duration_s`` of *wall* time (the
                       plant owns the simulation clock: it stands still meanwhile)
``bus_down``           the bus interface down, up after ``duration_s`` of wall time
                       (:mod:`bench.faults.link`)
``disk_full``          the run folder's file system filled (:mod:`bench.faults.storage`)
``spoof``, ``replay``, an ``edt-bench inject`` child on the run's bus for ``duration_s`` of
``babble``             wall time (:mod:`bench.faults.attack`)
=====================  ==================================================================

What it did, when, goes into :meth:`reports` (the verdict's ``at_s``/``end_s`` of these faults
are the times observed here, not the requested ones). :meth:`finish` undoes whatever is still
in effect (SIGCONT, link up) before the supervisor stops the children.
"""
from __future__ import annotations

import threading
import time

from bench.faults.action import Action
from bench.faults.children import Children

#: How often the watcher looks at the simulation time [s].
WATCH_S = 0.001
#: The names this module injects (the attacks through bench.faults.attack).
NAMES = ("fsw_crash", "fsw_crash_restart", "fsw_hang", "plant_stall", "bus_down", "disk_full",
         "spoof", "replay", "babble")


class _FswCrash(Action):
    def has_end(self) -> bool:
        return self.inj.name == "fsw_crash_restart"

    def start(self, t_s):
        self.r.killed_pids.add(self.r.children.kill("fsw"))   # not a crash (:meth:`killed`)
        self.r.event(f"fault {self.inj.name}: the flight software killed (SIGKILL) at sim t = "
                     f"{t_s:g} s")

    def stop(self, t_s):
        pid = self.r.children.respawn("fsw")
        self.r.event(f"fault {self.inj.name}: the flight software started again at sim t = "
                     f"{t_s:g} s (pid {pid})")


class _Stop(Action):
    """SIGSTOP a child, SIGCONT it at the end."""

    def __init__(self, inj, runner, child: str, wall: bool):
        super().__init__(inj, runner)
        self.child = child
        self.wall_duration = wall

    def start(self, t_s):
        self.r.children.stop(self.child)
        self.r.event(f"fault {self.inj.name}: {self._who()} stopped (SIGSTOP) at sim t = "
                     f"{t_s:g} s")

    def stop(self, t_s):
        self.r.children.cont(self.child)
        self.r.event(f"fault {self.inj.name}: {self._who()} continued (SIGCONT) after "
                     f"{self.report['wall_s']:g} s wall")

    def _who(self) -> str:
        return "the flight software" if self.child == "fsw" else "the plant"


class _Link(Action):
    wall_duration = True

    def start(self, t_s):
        self.r.link.set(False)
        self.r.event(f"fault bus_down: {self.r.link.iface} down at sim t = {t_s:g} s")

    def stop(self, t_s):
        self.r.link.set(True)
        self.r.event(f"fault bus_down: {self.r.link.iface} up after {self.report['wall_s']:g} s "
                     f"wall")


class _Disk(Action):
    def has_end(self) -> bool:
        return False

    def start(self, t_s):
        self.r.storage.fill()
        self.r.event(f"fault disk_full: the run folder's file system is full from sim t = "
                     f"{t_s:g} s")


def _attack(inj, runner) -> Action:
    from bench.faults.attack import Attack   # imports the inject command's argument rules
    return Attack(inj, runner)


#: Fault name -> how its action is made (``factory(injection, runner)``).
ACTIONS = {
    "fsw_crash": _FswCrash,
    "fsw_crash_restart": _FswCrash,
    "fsw_hang": lambda inj, r: _Stop(inj, r, "fsw", wall=False),
    "plant_stall": lambda inj, r: _Stop(inj, r, "plant", wall=True),
    "bus_down": _Link,
    "disk_full": _Disk,
    **dict.fromkeys(("spoof", "replay", "babble"), _attack),
}
assert set(ACTIONS) == set(NAMES)


class ProcessFaults:
    """The supervisor's injector (see the module docstring).

    Parameters
    ----------
    injections : list of bench.faults.spec.Injection
        All of the run's; the ones of :data:`NAMES` are acted on here.
    children : bench.faults.children.Children
        The run's children as the faults may touch them (spawn, kill, stop, continue), the
        run folder, their environment, the bus configuration and the event log.
    step_s : float
        Simulation time per step [s].
    """

    def __init__(self, injections, children: Children | None, step_s: float):
        self.children = children
        self.step_s = step_s
        self.killed_pids: set[int] = set()
        self.link = None
        self.storage = None
        mine = [i for i in injections if i.name in NAMES]
        self.actions = [self._action(i) for i in mine]
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._step_hi = 0            # unwrapped STEP: the recorder sees its low 16 bits
        self._last_lo = -1

    def _action(self, inj) -> Action:
        return ACTIONS[inj.name](inj, self)

    def prepare(self) -> None:
        """Before the run folder is written: check what the faults need (BenchError: exit 2)
        and set up the link and storage faults."""
        names = {a.inj.name for a in self.actions}
        if "bus_down" in names:
            from bench.faults.link import Link
            self.link = Link.for_bus(self.children.bus_cfg)
        if "disk_full" in names:
            from bench.faults.storage import SmallDisk
            self.storage = SmallDisk.mount(self.children.run_dir)

    def killed(self, pid: int) -> bool:
        """True when the child of ``pid`` exited because a fault killed it (not a crash)."""
        return pid in self.killed_pids

    def event(self, text: str) -> None:
        self.children.event(text)

    def sim_time_s(self, recorder) -> float:
        """The recorder's last step, unwrapped, as simulation time (-1 before step 0)."""
        lo = recorder.last_step
        if lo < 0:
            return -1.0
        if self._last_lo >= 0 and lo < self._last_lo - 32768:
            self._step_hi += 65536
        self._last_lo = lo
        return (self._step_hi + lo) * self.step_s

    def start(self, recorder) -> None:
        """Watch ``recorder`` in a thread until :meth:`finish`."""
        if not self.actions:
            return
        self._thread = threading.Thread(target=self._watch, args=(recorder,),
                                        name="fault-injector", daemon=True)
        self._thread.start()

    def _watch(self, recorder) -> None:
        while not self._stop.is_set():
            t_s = self.sim_time_s(recorder)
            with self._lock:
                for action in self.actions:
                    if not self._stop.is_set():
                        action.poll(t_s, time.monotonic())
            if all(a.state == "done" and a._end_seen_s is None for a in self.actions):
                return
            time.sleep(WATCH_S)

    def finish(self, recorder=None) -> None:
        """Stop watching; undo what is still in effect (SIGCONT, link up)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
        t_s = self.sim_time_s(recorder) if recorder is not None else -1.0
        for action in self.actions:
            if action.state == "active" and not isinstance(action, _FswCrash):
                action.end(t_s, time.monotonic())

    def extra_wall_s(self) -> float:
        """Wall time the faults add to a run (stalls, outages, a restart's start-up) [s]."""
        extra = 0.0
        for a in self.actions:
            if a.wall_duration:
                extra += a.inj.duration_s
            if a.inj.name == "fsw_crash_restart":
                extra += 120.0
        return extra

    def release_storage(self) -> None:
        """Copy the full run folder back to the real one and unmount it (disk_full)."""
        if self.storage is not None:
            self.storage.release()

    def reports(self) -> list[dict]:
        """What each injection did: ``at_s``/``end_s`` observed, wall time, error."""
        out = []
        for a in self.actions:
            rep = dict(a.report, state=a.state)
            if a.inj.name == "disk_full" and self.storage is not None:
                rep["filled"] = self.storage.filled
            out.append(rep)
        return out
