"""The campaign's sessions: which closed-loop runs measure which requirements, and what is
scripted in them.

Each session is the default scenario (bench/scenarios/default.toml: the paper's system at
650 km, TAMs at 1 Hz with 50 nT) with a few keys changed, run by the bench's supervisor. The
environment's ``EDT_*`` settings do not reach it: the campaign is the same on every host.
Only the sessions the selected requirements need are run, each only as long as they need
(``REQUIRED_S``), with only their scripted events and faults.

``lockstep``  passive, alpha 2 deg / beta 5 deg (Sec. V's example), lock-step: the step
              protocol, start-up, the key, CONVERGED, a forged and a replayed SIM_TIME.
``ground``    the same start at 5 x real time (paced): the ground script (override open /
              none, MODE open, override closed / none, MODE passive), a forged and a
              replayed GND_CMD.
``realtime``  the same start at 1 Hz real time (speed 1), 60 s: the deadline and jitter.
``table1``    passive, another orbit position and start (arg. of latitude 120 deg, alpha
              8 deg, beta -12 deg), 1000 s (the paper's run length), lock-step: estimation
              statistics pooled with ``lockstep``'s.
``active``    5 x real time (paced: the faults land where they are meant to), MODE
              active by ground command (the Sec. V thresholds 0.1 and 0 W too, so the
              flight software's boot defaults do not matter), a libration whose ED power
              changes sign at ~450 s (alpha -6.74 deg, beta -8.6 deg, rates -0.01367 and
              -0.02628 deg/s: both modes a quarter period before a turning point), so the
              law must open and then close; then a silent TAM_SC at 300 s for 20 s, the bus
              down at 500 s for 3 s of wall time, a kill and restart at 560 s.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from bench.verify.script import Event

#: Steps the measures need per requirement in its (first) session [s of sim time].
REQUIRED_S = {
    "TIM-01": 60, "TIM-02": 60, "TIM-05": 10, "SEC-01": 30,
    "EST-01": 400, "EST-02": 400, "EST-03": 400, "EST-04": 400, "EST-05": 400,
    "LAW-03": 135, "SEC-02": 160, "SEC-03": 185, "SEC-04": 45, "SEC-05": 55,
    "TIM-03": 60, "TIM-04": 60,
    "LAW-01": 500, "LAW-02": 560, "FLT-01": 340, "FLT-02": 340, "FLT-03": 530,
    "FLT-04": 700,
}
TABLE1_S = 1000.0

#: The ground script of LAW-03 (step, parameter, value): what the ground asks and when.
GROUND_SCRIPT = ((60, "EDT_GND_OVR", 0), (80, "EDT_GND_OVR", -1), (90, "EDT_MODE", 2),
                 (100, "EDT_GND_OVR", 1), (110, "EDT_GND_OVR", -1), (120, "EDT_MODE", 0))
#: Active session: the law is judged here [s], away from the faults and their recovery.
LAW_WINDOWS_S = ((250.0, 300.0), (335.0, 500.0), (545.0, 560.0))
SILENT_AT_S, SILENT_FOR_S = 300.0, 20.0
BUS_DOWN_AT_S, BUS_DOWN_FOR_S = 500.0, 3.0
RESTART_AT_S, RESTART_AFTER_S = 560.0, 10.0


@dataclass
class Session:
    """One closed-loop run of the campaign (see the module docstring)."""

    name: str
    overrides: dict
    duration_s: float
    faults: list[str] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)
    requirements: list = field(default_factory=list)

    def config_cli(self) -> dict:
        return dict(self.overrides, **{"run.duration_s": self.duration_s})


#: The sessions with a fault or a ground command are paced, not lock-step: the supervisor
#: injects a fault when its recorder's clock reaches the fault's time, and the GND node stamps
#: a command with the step it heard, and a fast flight software's lock-step run (the C one:
#: ~100 steps/s) outruns both clocks by more than a fault window or the 32 steps a command
#: may be old (measured: the kill meant for 560 s landed after the run's last step; a ground
#: command scheduled at step 60 went out at 134). 5 x real time (140 s for 700 s): at 10 x,
#: 200 ms per step at load 14 on 2 cores, edt-fsw missed 6 % of its steps' windows.
PACED_SPEED = "5"
BASE = {"sensors.seed": 1, "run.speed": "lockstep", "control.mode": "passive"}
OVERRIDES = {
    "lockstep": dict(BASE),
    "ground": dict(BASE, **{"run.speed": PACED_SPEED}),
    "realtime": dict(BASE, **{"run.speed": "1"}),
    "table1": dict(BASE, **{"orbit.arg_lat_deg": 120.0, "libration.alpha_deg": 8.0,
                            "libration.beta_deg": -12.0}),
    "active": dict(BASE, **{"run.speed": PACED_SPEED, "control.mode": "active",
                            "libration.alpha_deg": -6.74,
                            "libration.beta_deg": -8.6,
                            "libration.alpha_rate_deg_s": -0.01367,
                            "libration.beta_rate_deg_s": -0.02628}),
}
ORDER = ("lockstep", "ground", "realtime", "table1", "active")


def _ground_events(ids: set[str]) -> list[Event]:
    ev: list[Event] = []
    for step, param, value in GROUND_SCRIPT:
        ev.append(Event(step, "ground", param, value, tag=f"{param}={value}@{step}"))
    if "SEC-02" in ids:
        ev.append(Event(140, "forged_ground", "EDT_GND_OVR", 0, count=5))
    if "SEC-03" in ids:
        ev.append(Event(160, "replay_ground", tag="EDT_GND_OVR=0@60", count=5))
    return ev


def _lockstep_events(ids: set[str]) -> list[Event]:
    ev: list[Event] = []
    if "SEC-04" in ids:
        ev.append(Event(30, "forged_clock", ahead=1000, count=5))
    if "SEC-05" in ids:
        ev.append(Event(40, "replay_clock", of_step=5, count=5))
    return ev


def _active_events_faults(ids: set[str]) -> tuple[list[Event], list[str]]:
    ev = [Event(1, "ground", "EDT_MODE", 1), Event(2, "ground", "EDT_VT_TH", 0.1),
          Event(3, "ground", "EDT_P_TH", 0.0)]
    faults = []
    if ids & {"FLT-01", "FLT-02"}:
        faults.append(f"tam_sc_silent@{SILENT_AT_S:g}:{SILENT_FOR_S:g}")
    if "FLT-03" in ids:
        faults.append(f"bus_down@{BUS_DOWN_AT_S:g}:{BUS_DOWN_FOR_S:g}")
    if "FLT-04" in ids:
        faults.append(f"fsw_crash_restart@{RESTART_AT_S:g}:{RESTART_AFTER_S:g}")
    return ev, faults


def plan(reqs) -> list[Session]:
    """The sessions the requirements ``reqs`` need, in the campaign's order, each with its
    duration, events and faults."""
    by_session: dict[str, list] = {}
    for r in reqs:
        for name in r.sessions:
            by_session.setdefault(name, []).append(r)
    out = []
    for name in ORDER:
        rs = by_session.get(name)
        if not rs:
            continue
        ids = {r.id for r in rs if r.sessions[0] == name}
        pooled = {r.id for r in rs} - ids
        duration = max([REQUIRED_S.get(i, 60) for i in ids] or [60])
        if name == "table1":
            duration = TABLE1_S
        elif pooled and name == "lockstep":
            duration = max(duration, REQUIRED_S["EST-02"])
        events, faults = [], []
        if name == "lockstep":
            events = _lockstep_events(ids)
        elif name == "ground":
            events = _ground_events(ids)
        elif name == "active":
            events, faults = _active_events_faults(ids)
        out.append(Session(name, OVERRIDES[name], float(duration), faults, events, rs))
    return out
