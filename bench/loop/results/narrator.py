"""Live progress of a run in the operator's words: one line per event, from the bus.

A :class:`Narrator` is a supervisor observer (``Supervisor(observers=...)``): it polls the
passive recorder's last accepted frames every :data:`POLL_S` of wall time and prints a line
when something the operator cares about changes:

- ``FSW_HEALTH.CONVERGED`` 0 -> 1 (estimate converged; re-converged after a silence);
- ``EDT_HK.SWITCH_STATE`` changed on a command of the Sec. V law, and held for
  :data:`bench.loop.results.story.SETTLE_S` of simulation time (the law opened / closed the circuit);
- ``EDT_HK.WATCHDOG`` tripped or cleared;
- no ``EDT_SWITCH_CMD`` for the last :data:`SILENT_STEPS` steps (edt-fsw silent), and its
  first command again;
- a fault the supervisor injected (:meth:`bench.faults.process.ProcessFaults.reports`: e.g.
  edt-fsw killed, a new edt-fsw started).

The same events go into the run's Rerun recording, when there is one, as text entries at
their simulation time (``story/events``: add a text-log view to read them), and each injected
fault as a lane, :data:`FAULT_LANE` high from its start to its end (``story/fault``: the
dashboard's "whole run: the story" with the plant's lanes, :data:`bench.loop.view.rerun_view.
STORY_LANES`). The end-of-run story (:mod:`bench.loop.results.story`) is computed again from the
plant's record, not from these lines.
"""
from __future__ import annotations

import math
import threading
import time

from bench.loop.results.story import LAW_REASONS, SETTLE_S, SILENCE_MIN_S, fault_text

POLL_S = 0.1
#: Height of the fault lane in the story panel, above the plant's lanes (0..4).
FAULT_LANE = 5.0
FAULT_PATH = "story/fault"
#: Steps without an EDT_SWITCH_CMD before edt-fsw is called silent (a loaded host makes it
#: miss a few in a row): :data:`bench.loop.results.story.SILENCE_MIN_S` at the default 1 s step.
SILENT_STEPS = int(SILENCE_MIN_S)


def fault_style():
    """The fault lane's legend and colour (:func:`telemetry.rerun_stream.style`)."""
    from telemetry.rerun_stream import PINK, style

    return style((f"{FAULT_LANE:g} fault", PINK, 6.0), step=True)


class Narrator:
    """Print the run's events as they happen (see the module docstring).

    Parameters
    ----------
    log : callable
        Where the lines go (one string per call).
    """

    def __init__(self, log):
        self.log = log
        self.lines: list[tuple[float, str]] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._rec = None
        self._seen_faults: dict[int, set] = {}
        self.short_trips = 0
        self._fault_styled = False
        self._state = {"converged": 0, "watchdog": 0, "silent": False, "switch": None,
                       "pending": None, "ever_converged": False}

    # ---- observer protocol (bench.loop.supervisor.Supervisor) ------------------------------
    def start(self, supervisor, recorder) -> None:
        self.sup, self.recorder = supervisor, recorder
        self._rec = getattr(getattr(supervisor, "view", None), "rec", None)
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="narrator", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    # ---- the events ------------------------------------------------------------------------
    def say(self, t_s: float, text: str) -> None:
        """One event: a printed line and, with a recording, a text entry at ``t_s``."""
        self.lines.append((t_s, text))
        self.log(f"make demo: t = {t_s:6.0f} s (wall {time.monotonic() - self._t0:4.0f} s)  "
                 f"{text}")
        if self._rec is not None:
            import rerun as rr

            self._rec.set_time("sim_time", duration=float(t_s))
            self._rec.log("story/events", rr.TextLog(text, level=rr.TextLogLevel.INFO))

    def _run(self) -> None:
        while not self._stop.wait(POLL_S):
            t_s = getattr(self.recorder, "sim_time_s", -1.0)
            if t_s is None or t_s < 0:
                continue
            latest = dict(getattr(self.recorder, "latest", {}) or {})
            step = getattr(self.recorder, "last_step", -1)
            self._faults()
            self.poll(t_s, step, latest)

    def _faults(self) -> None:
        pf = getattr(self.sup, "process_faults", None)
        for i, f in enumerate(pf.reports() if pf is not None else []):
            seen = self._seen_faults.setdefault(i, set())
            for key in ("at_s", "end_s"):
                if f.get(key) is not None and key not in seen:
                    seen.add(key)
                    self._fault_lane(f[key], FAULT_LANE if key == "at_s" else math.nan,
                                     f["name"])
                    text = fault_text(f["name"], key)
                    if text:
                        self.say(f[key], text)

    def _fault_lane(self, t_s: float, value: float, name: str) -> None:
        if self._rec is None:
            return
        import rerun as rr

        from telemetry.rerun_stream import send_styles

        if not self._fault_styled:
            send_styles(self._rec, {FAULT_PATH: fault_style()})
            self._fault_styled = True
        self._rec.set_time("sim_time", duration=float(t_s))
        self._rec.log(FAULT_PATH, rr.Scalars(value))

    def poll(self, t_s: float, step: int, latest: dict) -> None:
        """Compare the last accepted frames with the state seen before; say what changed."""
        st = self._state
        health, hk = latest.get("FSW_HEALTH") or {}, latest.get("EDT_HK") or {}
        cmd = latest.get("EDT_SWITCH_CMD") or {}
        conv = int(health.get("CONVERGED", 0))
        silent = bool(cmd) and step >= 0 and (step - int(cmd.get("STEP", step))) % 65536 \
            >= SILENT_STEPS
        if silent != st["silent"]:
            st["silent"] = silent
            self.say(t_s, "the flight software silent on the bus (no EDT_SWITCH_CMD)"
                     if silent
                     else "the flight software answering again")
            if silent:
                st["converged"] = 0
        if conv != st["converged"] and not silent:
            st["converged"] = conv
            if conv:
                self.say(t_s, "estimate re-converged" if st["ever_converged"]
                         else "estimate converged (the flight software says CONVERGED)")
                st["ever_converged"] = True
        self._watchdog(t_s, int(hk.get("WATCHDOG", 0)), hk)
        self._switch(t_s, hk, cmd)

    def _watchdog(self, t_s: float, wd: int, hk: dict) -> None:
        """A watchdog trip is said once it has lasted SILENCE_MIN_S (or edt-fsw fell silent);
        shorter ones (edt-fsw late, e.g. on a loaded host) are counted and said in one line,
        and the switch state they forced is no law action."""
        st = self._state
        if wd and not st["watchdog"]:
            st["watchdog"], st["wd_since"] = 1, (t_s, st["switch"])
        elif wd and st["watchdog"] == 1 and (st["silent"] or t_s - st["wd_since"][0] >=
                                               SILENCE_MIN_S):
            st["watchdog"] = 2
            self.say(st["wd_since"][0], "switch watchdog tripped: the switch falls back to "
                                        "closed")
        elif not wd and st["watchdog"]:
            if st["watchdog"] == 2:
                self.say(t_s, "switch watchdog cleared")
            else:
                self.short_trips += 1
                st["switch"] = st["wd_since"][1]   # back where the law had it
                if self.short_trips in (1, 10, 100) or self.short_trips % 100 == 0:
                    self.say(t_s, f"{self.short_trips} short switch watchdog trip(s) so far "
                                  f"(the flight software late for > 3 s, e.g. on a loaded host)")
            st["watchdog"] = 0

    def _switch(self, t_s: float, hk: dict, cmd: dict) -> None:
        """A law action, once the new state has held SETTLE_S (the law chatters while the
        ED power's estimate crosses its threshold)."""
        st = self._state
        if "SWITCH_STATE" not in hk:
            return
        closed = int(hk["SWITCH_STATE"])
        reason = int(cmd.get("REASON", -1))
        if st["switch"] is None:
            st["switch"] = closed
        if closed != st["switch"] and st["watchdog"] == 0 and reason in LAW_REASONS:
            if st["pending"] is None or st["pending"][0] != closed:
                st["pending"] = (closed, t_s, LAW_REASONS[reason])
        elif closed == st["switch"]:
            st["pending"] = None
        if closed != st["switch"] and st["watchdog"]:
            st["switch"], st["pending"] = closed, None   # the watchdog's doing, said above
        pend = st["pending"]
        if pend is not None and t_s - pend[1] >= SETTLE_S:
            st["switch"], st["pending"] = pend[0], None
            self.say(pend[1], f"the law {'closed' if pend[0] else 'opened'} the circuit "
                              f"({pend[2]})")
