"""PlantLoop (bench.loop.plant_node.process) in one process: python-can's virtual bus, a fake plant
and a scripted fake flight software in a thread. Checks the machinery (lock-step, paced
application of commands at their arrival time, watchdog by sim time, faults, handshake)
independently of the real plant and FSW."""
from __future__ import annotations

import threading
import time
import uuid

import can
import numpy as np
import pytest

from bench.loop.plant_node.process import Faults, LoopSettings, PlantLoop
from protocols.codec import Codec
from protocols.receiver import Receiver
from protocols.secoc import new_key

#: The key of these tests' runs (the FSW's commands are authenticated with it).
KEY = new_key()


class FakePlant:
    """Records every call; truth/measure carry the time so frames can be traced."""

    def __init__(self):
        self.t_s = 0.0
        self.closed = True
        self.calls = []

    def set_switch(self, closed):
        self.closed = bool(closed)
        self.calls.append(("switch", self.t_s, self.closed))

    def step(self, dt_s):
        self.calls.append(("step", self.t_s, dt_s))
        self.t_s += dt_s

    def truth(self):
        return {"t_s": self.t_s, "alt_m": 650e3 - self.t_s, "alpha_rad": 0.01 * self.t_s,
                "beta_rad": 0.0, "alpha_rate_rad_s": 0.01, "beta_rate_rad_s": 0.0,
                "switch_closed": self.closed, "r_eci_m": [7.0e6, 0.0, 0.0],
                "v_eci_m_s": [0.0, 7.5e3, 0.0]}

    def measure(self):
        return {"tam_sc_nt": [self.t_s, 2.0, 4.0], "tam_tet_nt": [6.0, 8.0, 10.0],
                "tam_sc_status": 0, "tam_tet_status": 0, "current_a": 0.05,
                "deployed_length_m": 2400.0, "cathode_status": 1}


class FakeFsw(threading.Thread):
    """Answers each SIM_TIME like edt-fsw: EDT_SWITCH_CMD (STEP = k), STATE_ANG/RATE, HEALTH.

    ``closed(k)`` is the command for step k; it stops answering from ``stop_at`` on, does not
    answer the steps in ``silent`` (as edt-fsw with a SIM_TIME it refused) and starts
    listening only after ``start_delay_s``; ``delay_s`` is a reply delay (wall).
    """

    def __init__(self, bus_kwargs, closed=lambda k: k % 2 == 0, stop_at=None, delay_s=0.0,
                 start_delay_s=0.0, silent=(), first_delay_s=0.0):
        super().__init__(daemon=True)
        self.bus_kwargs = bus_kwargs
        self.bus = None if start_delay_s else can.Bus(**bus_kwargs)
        self.codec = Codec(key=KEY)
        self.rx = Receiver(self.codec)
        self.closed, self.stop_at, self.delay_s = closed, stop_at, delay_s
        self.silent = set(silent)
        self.start_delay_s = start_delay_s
        self.first_delay_s = first_delay_s      # the answer to step 0 only (a slow first cycle)
        self.seen = {"TAM_SC": [], "TAM_TETHER": [], "SIM_TIME": []}
        self.pending = {}
        self.halt = threading.Event()

    def run(self):
        time.sleep(self.start_delay_s)
        if self.bus is None:  # a late FSW hears nothing sent before it joined the bus
            self.bus = can.Bus(**self.bus_kwargs)
        while not self.halt.is_set():
            msg = self.bus.recv(timeout=0.05)
            if msg is None:
                continue
            f = self.rx.feed(msg)
            if f is None:
                continue
            if f.name in ("TAM_SC", "TAM_TETHER"):
                self.pending[f.name] = f.signals
            if f.name != "SIM_TIME":
                continue
            k = int(f.signals["STEP"])
            for name in ("TAM_SC", "TAM_TETHER"):
                self.seen[name].append((k, self.pending.pop(name, None)))
            self.seen["SIM_TIME"].append(k)
            if self.stop_at is not None and k >= self.stop_at or k in self.silent:
                continue
            if self.delay_s:
                time.sleep(self.delay_s)
            if k == 0 and self.first_delay_s:
                time.sleep(self.first_delay_s)
            self.bus.send(self.codec.encode("EDT_SWITCH_CMD", SWITCH_CMD=int(self.closed(k)),
                                            REASON=0, STEP=k))
            for msg in (self.codec.encode("FSW_STATE_ANG", ALPHA=1e-3 * k, BETA=-1e-3 * k,
                                          STEP=k),
                        self.codec.encode("FSW_STATE_RATE", ALPHA_RATE=1e-5, BETA_RATE=0.0,
                                          STEP=k),
                        self.codec.encode("FSW_HEALTH", V_TILDE=0.05, NIS=1.0, DIVERGED=0,
                                          RESETS=0, TAM_SC_MISSING=0, TAM_TET_MISSING=0,
                                          CONVERGED=1, STEP=k)):
                self.bus.send(msg)
                self.bus.send(self.codec.crypto_pdu(msg, k))     # its FSW_AUTH

    def close(self):
        self.halt.set()
        self.join(timeout=2)
        if self.bus is not None:
            self.bus.shutdown()


@pytest.fixture
def vbus():
    return {"interface": "virtual", "channel": f"loop-{uuid.uuid4()}",
            "receive_own_messages": False}


def make_loop(vbus, plant=None, **kw):
    bus = can.Bus(**vbus)
    plant = plant if plant is not None else FakePlant()
    loop = PlantLoop(plant, bus, Codec(key=KEY), LoopSettings(**kw), log=lambda m: None)
    return loop, plant, bus


def run_to_end(loop, bus, fsw=None):
    """Run ``loop`` to its end; then close the fake flight software ``fsw`` and the bus."""
    try:
        loop.run()
    finally:
        if fsw is not None:
            fsw.close()
        bus.shutdown()


def run_loop(vbus, fsw=None, **kw):
    """Start ``fsw`` (a FakeFsw, or None: nobody answers), then run make_loop(vbus, **kw) to
    its end (run_to_end); returns (loop, plant)."""
    if fsw is not None:
        fsw.start()
    loop, plant, bus = make_loop(vbus, **kw)
    run_to_end(loop, bus, fsw)
    return loop, plant


def test_lockstep_every_step_answered_and_applied(vbus):
    fsw = FakeFsw(vbus)
    loop, plant = run_loop(vbus, fsw, duration_s=40, speed=None, lockstep_timeout_s=2.0,
                           startup_timeout_s=10)
    a = loop.arrays()
    assert loop.steps_done == 40 and loop.lockstep_timeouts == 0
    assert np.all(a["cmd_rx_ns"] > 0) and np.all(a["cmd_apply_ns"] >= a["cmd_rx_ns"])
    # The estimate stored beside the truth of step k is the one the FSW sent for step k.
    assert np.allclose(a["est_alpha_rad"], 1e-3 * np.arange(40), atol=1e-6)  # 1 LSB = 1e-6
    assert np.allclose(a["est_v_tilde"], 0.05, atol=2e-4)
    # Lock-step: command k is applied at t_k, so the state at step k+1 is command k.
    assert np.array_equal(a["switch_closed"][1:], a["cmd_closed"][:-1])
    assert np.array_equal(a["cmd_closed"], (np.arange(40) % 2 == 0).astype(int))
    assert np.all(a["watchdog"] == 0)
    # Integration covers the run exactly: 40 s in steps of 1 s.
    steps = [c[2] for c in plant.calls if c[0] == "step"]
    assert sum(steps) == pytest.approx(40.0) and len(steps) == 40
    # Frames carried the plant's measurement of their own step (TAM_SC BX = t_k).
    bx = [sig["BX"] for k, sig in fsw.seen["TAM_SC"][-39:]]
    assert np.allclose(bx, np.arange(1, 40), atol=1.0)  # 2 nT LSB
    assert loop.sent["SIM_TIME"] >= 40
    assert np.all(a["latency_ns"][1:] > 0)  # every timed step has its emit -> apply latency


def test_lockstep_watchdog_when_fsw_goes_silent(vbus):
    fsw = FakeFsw(vbus, closed=lambda k: False, stop_at=10)
    fsw.start()
    loop, plant, bus = make_loop(vbus, duration_s=25, speed=None, lockstep_timeout_s=0.3,
                                 startup_timeout_s=10, watchdog_s=3.0, default_closed=True)
    t0 = time.monotonic()
    run_to_end(loop, bus, fsw)
    wall = time.monotonic() - t0
    a = loop.arrays()
    assert loop.steps_done == 25
    # Last command: step 9 at t = 9 s; fallback at t >= 12 s (3 s of sim time).
    assert np.all(a["watchdog"][:12] == 0) and np.all(a["watchdog"][12:] == 1)
    assert np.all(a["switch_closed"][1:12] == 0) and np.all(a["switch_closed"][12:] == 1)
    assert loop.switch.watchdog_trips == 1 and loop.lockstep_timeouts == 15
    # Bounded wall wait: 3 full timeouts, then 50 ms per step (12 more) plus the answered
    # steps; 3 x 0.3 + 12 x 0.05 = 1.5 s, budget 1.5 s ± 2 s for a loaded host.
    assert wall < 3.5
    assert loop.deadline_misses == 15


def test_lockstep_slow_fsw_answered_again_after_three_silent_steps(vbus):
    """A flight software slower than the shortened wait (as under TCG in the micro-VM, or on a
    starved host: ~100-250 ms per answer) that skips three steps (SIM_TIMEs it refused) and then
    answers again: its first answer after the gap is waited for and applied, and so is every
    one after it. The shortened wait is for an FSW that stopped; it must not outlast a live
    one's answers (before: 50 ms, so every later answer came late and the plant never waited
    long enough again, the rest of the run without a command)."""
    silent = range(10, 13)
    fsw = FakeFsw(vbus, delay_s=0.15, silent=silent)
    loop, plant = run_loop(vbus, fsw, duration_s=25, speed=None, lockstep_timeout_s=1.0,
                           startup_timeout_s=10, watchdog_s=3.0)
    a = loop.arrays()
    assert loop.steps_done == 25
    missed = np.flatnonzero(a["cmd_rx_ns"] < 0).tolist()
    assert missed == list(silent), missed
    assert loop.lockstep_timeouts == 3 and loop.checks.late["EDT_SWITCH_CMD"] == 0
    assert loop.stats()["lockstep"]["shortened_waits"] == 1, loop.stats()["lockstep"]


def test_paced_command_applied_at_its_arrival_sim_time(vbus):
    # 10 x real time: a step is 100 ms wall; the FSW answers 20 ms after SIM_TIME, which is
    # 0.2 s of simulation time: the plant integrates to that instant, then switches.
    fsw = FakeFsw(vbus, closed=lambda k: k % 2 == 1, delay_s=0.02)
    loop, plant = run_loop(vbus, fsw, duration_s=12, speed=10.0, startup_timeout_s=10)
    a = loop.arrays()
    assert loop.steps_done == 12
    # the FSW's 20 ms reply delay is in every answered step's latency; a step the fake flight
    # software (a thread of this process) answered past its cut-off on a loaded host has none
    # (-1: failed 3 runs in 4 beside three other jobs), most steps are answered
    answered = a["cmd_rx_ns"][1:] >= 0
    lat_ms = a["latency_ns"][1:][answered] / 1e6
    assert answered.sum() >= 8 and np.all(lat_ms >= 20.0), (answered, lat_ms)
    # The switch unit's own per-step set_switch calls fall on whole seconds; a command lands
    # inside its step, at the simulation time of its arrival: (receive time - deadline_k) x
    # speed. The plant reads the clock again after decoding: allow 5 ms wall = 0.05 s sim.
    # Checked on the nominal steps (this and the previous emission < 10 ms late): a host stall
    # past a step's cut-off defers its command to the next step start, by design. At least 6
    # of the 11 timed steps must be nominal even on a loaded host.
    late_ms = a["lateness_ns"] / 1e6
    nominal = [k for k in range(2, 12) if late_ms[k] < 10 and late_ms[k - 1] < 10]
    assert len(nominal) >= 6, late_ms
    for k in nominal:
        inside = [t for kind, t, c in plant.calls
                  if kind == "switch" and k < t < k + 1]
        expect = (a["cmd_rx_ns"][k] - loop.pacer.deadline_ns(k)) * 10 / 1e9
        assert len(inside) == 1, (k, inside)
        assert abs(inside[0] - k - expect) < 0.05 and inside[0] - k >= 0.2 - 1e-3, \
            (k, inside, expect)
    total = sum(c[2] for c in plant.calls if c[0] == "step")
    assert total == pytest.approx(12.0)
    assert np.all(a["lateness_ns"] >= 0)


class SlowPlant(FakePlant):
    """A plant whose every integration takes ``SLOW_STEP_S`` of wall time."""
    SLOW_STEP_S = 0.03

    def step(self, dt_s):
        time.sleep(self.SLOW_STEP_S)
        super().step(dt_s)


def test_paced_command_is_taken_before_the_plant_integrates_to_its_arrival(vbus):
    """A paced command applies at the simulation time of its arrival (the plant integrated to
    that instant with the old switch, then switched), but the switch unit takes it at once:
    the 30 ms the plant needs to integrate to the arrival are not in its apply stamp."""
    fsw = FakeFsw(vbus, closed=lambda k: k % 2 == 1, delay_s=0.02)
    loop, plant = run_loop(vbus, fsw, plant=SlowPlant(), duration_s=8, speed=2.0,
                           startup_timeout_s=10)
    a = loop.arrays()
    answered = [k for k in range(1, 8) if a["cmd_rx_ns"][k] >= 0]
    assert len(answered) >= 4, a["cmd_rx_ns"]
    taken_ms = (a["cmd_apply_ns"][answered] - a["cmd_rx_ns"][answered]) / 1e6
    # an integration is 30 ms: the stamp came before it (a loaded host: 20 ms to decode)
    assert np.all(taken_ms < 20.0), taken_ms
    # each command changes the switch (the fake answers open and closed in turn): inside its
    # step, after an integration that ends exactly at it
    calls = plant.calls
    inside = [i for i, c in enumerate(calls) if c[0] == "switch" and int(c[1]) in answered
              and c[1] > int(c[1])]
    assert len(inside) >= 3, calls
    for i in inside:
        prev, k = calls[i - 1], int(calls[i][1])
        assert prev[0] == "step" and prev[1] + prev[2] == pytest.approx(calls[i][1]), calls[i - 1:i + 1]
        assert calls[i][2] == bool(a["cmd_closed"][k])
    total = sum(c[2] for c in calls if c[0] == "step")
    assert total == pytest.approx(8.0)


class MeasureClockPlant(FakePlant):
    """Notes the monotonic clock of every measure() (one per emission of a step)."""

    def __init__(self):
        super().__init__()
        self.measured_ns = []

    def measure(self):
        self.measured_ns.append(time.monotonic_ns())
        return super().measure()


def test_paced_frames_are_made_before_the_deadline_and_leave_at_it(vbus):
    """Paced: a step's frames are made (measured, encoded, MACs) before its deadline and sent
    at it, so TAM_SC leaves at the deadline plus the pacer's lateness, not after the encoding
    of the frames before it."""
    loop, plant = run_loop(vbus, FakeFsw(vbus), plant=MeasureClockPlant(), duration_s=8,
                           speed=5.0, startup_timeout_s=10)
    a = loop.arrays()
    assert loop.steps_done == 8
    measured = plant.measured_ns[-7:]         # steps 1..7 (the handshake measured step 0)
    for k, m_ns in zip(range(1, 8), measured):
        due = loop.pacer.deadline_ns(k)
        assert m_ns < due <= a["emit_ns"][k], (k, m_ns - due, a["emit_ns"][k] - due)
        # TAM_SC leaves at the deadline: its lateness plus one send (loaded host: 5 ms)
        assert a["emit_ns"][k] - due - a["lateness_ns"][k] < 5e6, (k, a["emit_ns"][k] - due)


def test_faults_silent_and_bit_flip(vbus):
    """Two catalogue faults through the send-hook chain: TAM_TETHER silent for 3 steps (never
    produced), 2 TAM_SC frames with one bit flipped (the receiver rejects them: bad_crc)."""
    from bench.faults.spec import make
    faults = Faults([make("tam_tether_silent", 5.0, 3.0),
                     make("bit_flip", 10.0, None, {"count": 2})])
    fsw = FakeFsw(vbus)
    loop, plant = run_loop(vbus, fsw, duration_s=15, speed=None, startup_timeout_s=10,
                           faults=faults)
    reports = {r["name"]: r for r in faults.reports()}
    assert reports["tam_tether_silent"]["counts"] == {"silent": 3}
    assert reports["tam_tether_silent"]["first_s"] == 5.0
    assert reports["tam_tether_silent"]["last_s"] == 7.0
    assert reports["bit_flip"]["counts"] == {"flipped": 2}
    missing_tet = [k for k, sig in fsw.seen["TAM_TETHER"] if sig is None]
    assert missing_tet == [5, 6, 7]
    missing_sc = [k for k, sig in fsw.seen["TAM_SC"] if sig is None]
    assert missing_sc == [10, 11] and fsw.rx.rejects["bad_crc"] == 2
    assert loop.steps_done == 15


class StallingPlant(FakePlant):
    """Its measure() at step ``at`` makes 1.5 s of the injected clock vanish: a plant stopped
    while it sends that step's frames (after TAM_SC is encoded, before SIM_TIME goes out)."""

    def __init__(self, offset, at):
        super().__init__()
        self.offset, self.at = offset, at

    def measure(self):
        if abs(self.t_s - self.at) < 1e-9 and not self.offset[1]:
            self.offset[0] += 1_500_000_000
            self.offset[1] = True
        return super().measure()


@pytest.mark.parametrize("where", ["while waiting", "while sending"])
def test_paced_stall_is_the_plants_no_burst_no_watchdog(vbus, where):
    """A plant that is not running for 1.5 s of a 10x paced run (its clock jumps, as after
    SIGSTOP/SIGCONT), while it waits for step 10's command or while it sends step 10's frames:
    the stall is recorded for that step, the deadlines re-anchor (no burst: every later step
    waits for and gets its command), the switch watchdog does not trip and no deadline miss is
    blamed on the flight software."""
    offset = [0, False]
    clock = lambda: time.monotonic_ns() + offset[0]  # noqa: E731
    fsw = FakeFsw(vbus)
    fsw.start()
    bus = can.Bus(**vbus)
    plant = StallingPlant(offset, 10.0 if where == "while sending" else -1.0)
    loop = PlantLoop(plant, bus, Codec(key=KEY),
                     LoopSettings(duration_s=30, speed=10.0, startup_timeout_s=10,
                                  watchdog_s=3.0), clock_ns=clock, log=lambda m: None)

    def stall():  # 1.5 s of wall time vanish while the plant waits in step 10
        while loop.k < 10:
            time.sleep(0.001)
        time.sleep(0.02)
        offset[0] += 1_500_000_000
        offset[1] = True
    if where == "while waiting":
        threading.Thread(target=stall, daemon=True).start()
    run_to_end(loop, bus, fsw)
    assert offset[1] and loop.steps_done == 30
    # A loaded host can starve the loop's thread (GIL, other jobs) for a few 100 ms: those are
    # stalls too, and recorded; the injected one is the only one of more than 1 s.
    stalls = [st for st in loop.timing.stalls if st["wall_s"] > 1.0]
    assert len(stalls) == 1 and 10 <= stalls[0]["step"] <= 11, loop.timing.stalls
    # 1.5 s jump, less the part of the wait slice it fell into (at most one 0.1 s step at 10x),
    # plus a receive that returns late on a busy host (50 ms)
    assert 1.5 - 0.2 <= stalls[0]["wall_s"] <= 1.5 + 0.05, stalls
    a = loop.arrays()
    # no burst: no step left less than half a period (100 ms at 10x) after the one before
    gaps_ms = np.diff(a["emit_ns"][1:]) / 1e6
    assert gaps_ms.min() > 40.0, np.round(gaps_ms, 1)
    # so every step got its command, but for one the fake flight software (a thread of this
    # process, starved on a loaded host) sent after the next step left: counted late, not lost
    unanswered = np.flatnonzero(a["cmd_rx_ns"][1:] <= 0) + 1
    assert len(unanswered) <= loop.checks.late["EDT_SWITCH_CMD"], (unanswered, loop.checks.late)
    assert np.all(a["watchdog"] == 0) and loop.switch.watchdog_trips == 0
    assert loop.deadline_misses == 0 and loop.records.stall_misses <= len(loop.timing.stalls)
    assert a["plant_stall"][stalls[0]["step"]] == 1


def test_paced_origin_is_the_handshakes_answer(vbus):
    """A first answer slower than a period (0.3 s at 10x: three periods): step 1 is due one
    period after that answer, not after step 0's emission. Before, steps 1 and 2 left 200 and
    100 ms late in a burst, unanswered, and the watchdog tripped at t = 3 s (issue 23, the
    quiet make test of 00:00 UTC)."""
    fsw = FakeFsw(vbus, first_delay_s=0.3)
    loop, plant = run_loop(vbus, fsw, duration_s=6, speed=10.0, startup_timeout_s=10)
    tr = loop.arrays()
    assert loop.steps_done == 6 and 0.25 <= loop.sync_wall_s < 2.0
    assert tr["lateness_ns"][1:].max() < 50e6, tr["lateness_ns"]
    assert np.all(tr["cmd_rx_ns"][1:] >= 0) and tr["watchdog"].max() == 0


def test_handshake_waits_for_late_fsw_and_times_out_without(vbus):
    fsw = FakeFsw(vbus, start_delay_s=1.2)
    loop, plant = run_loop(vbus, fsw, duration_s=3, speed=None, startup_timeout_s=10)
    # FSW listening from 1.2 s: step 0 sent at 0, 0.5, 1.5 (back-off 0.5, 1 s), answered at 1.5
    assert loop.steps_done == 3 and loop.sent["SIM_TIME"] == 3 + 2
    assert 1.4 <= loop.sync_wall_s < 3.0
    loop, plant = run_loop(vbus, None, duration_s=3, speed=None, startup_timeout_s=1.0)
    assert loop.steps_done == 0 and "did not answer step 0 within 1 s" in loop.startup_error
    assert "nothing heard from it at all" in loop.startup_error and "check the key" in \
        loop.startup_error


class NoisyPlant(FakePlant):
    """A fake plant whose readings carry seeded noise, as the real plant's sensors do."""

    def __init__(self):
        super().__init__()
        self.rng = np.random.default_rng(7)

    def measure(self):
        m = super().measure()
        m["tam_sc_nt"] = [v + 100.0 * self.rng.standard_normal() for v in m["tam_sc_nt"]]
        return m


def test_the_readings_do_not_depend_on_how_long_the_handshake_took(vbus):
    """The step-0 repeats carry step 0's readings again: a fresh draw per repeat made every
    later reading of the run depend on how long the flight software took to answer (CI's
    make test: edt-fsw and edt-fsw-c, flown on one scenario, got different estimates)."""
    heard = {}
    for delay_s in (0.0, 1.2):
        fsw = FakeFsw(vbus, start_delay_s=delay_s)
        fsw.start()
        bus = can.Bus(**vbus)
        loop = PlantLoop(NoisyPlant(), bus, Codec(key=KEY),
                         LoopSettings(duration_s=5, speed=None, startup_timeout_s=10),
                         log=lambda m: None)
        try:
            loop.run()
        finally:
            fsw.close()
            bus.shutdown()
        assert loop.steps_done == 5
        heard[delay_s] = dict(fsw.seen["TAM_SC"])      # step -> the readings it heard last
    assert loop.sent["SIM_TIME"] > 5                    # the late one needed repeats of step 0
    assert heard[0.0] == heard[1.2] and sorted(heard[0.0]) == [0, 1, 2, 3, 4]


@pytest.mark.parametrize("fault", ["wrong key", "wrong step", "no command"])
def test_a_failed_handshake_says_what_it_heard(vbus, fault):
    """The start-up error names why the answers were refused (docs/icd.md, Start-up)."""
    fsw = FakeFsw(vbus, stop_at=0 if fault == "no command" else None)
    if fault == "wrong key":
        fsw.codec = Codec(key=new_key())
    elif fault == "wrong step":            # signed right, for STEP k + 7
        encode = fsw.codec.encode
        fsw.codec.encode = lambda name, **sig: encode(
            name, **dict(sig, STEP=sig["STEP"] + 7) if name == "EDT_SWITCH_CMD" else sig)
    fsw.start()
    loop, plant, bus = make_loop(vbus, duration_s=3, speed=None, startup_timeout_s=1.2)
    if fault == "no command":              # only an optional frame, never the command
        def health_only():
            b = can.Bus(**vbus)
            c = Codec(key=KEY)
            for _ in range(3):
                time.sleep(0.3)
                b.send(c.encode("FSW_HEALTH", V_TILDE=0.0, NIS=0.0, DIVERGED=0, RESETS=0,
                                TAM_SC_MISSING=0, TAM_TET_MISSING=0, CONVERGED=0, STEP=0))
            b.shutdown()
        threading.Thread(target=health_only, daemon=True).start()
    run_to_end(loop, bus, fsw)
    err = loop.startup_error
    assert loop.steps_done == 0 and err.startswith(
        "the flight software did not answer step 0 within 1.2 s: "), err
    want = {"wrong key": "refused for a bad MAC (check the key",
            "wrong step": "refused for the wrong step (STEP 7;",
            "no command": "heard FSW_HEALTH x3 but no EDT_SWITCH_CMD"}[fault]
    assert want in err, err
    heard = loop.stats()["startup_heard"]["answers"]     # step 0 sent at 0, 0.5 (, 1.2) s
    assert heard == 0 if fault == "no command" else 2 <= heard <= 3


def test_handshake_timeout_counts_from_the_flight_softwares_ready_file(vbus, tmp_path):
    """Issue 23: edt-fsw compiling its kernels (no ready file yet) is waited for past the
    start-up timeout; once the file exists the timeout runs as before."""
    import threading

    ready = tmp_path / "fsw.ready"
    fsw = FakeFsw(vbus, start_delay_s=2.5)          # answers from 2.5 s, ready at 2.0 s
    fsw.start()
    timer = threading.Timer(2.0, ready.write_text, args=("{}",))
    timer.start()
    loop, plant, bus = make_loop(vbus, duration_s=3, speed=None, startup_timeout_s=1.0,
                                 peer_ready_file=str(ready))
    try:
        loop.run()
    finally:
        timer.cancel()
        fsw.close()
        bus.shutdown()
    assert loop.startup_error is None and loop.steps_done == 3 and loop.sync_wall_s >= 2.4
    loop, plant, bus = make_loop(vbus, duration_s=3, speed=None, startup_timeout_s=1.0,
                                 peer_ready_file=str(ready))   # ready, nobody answers
    try:
        loop.run()
    finally:
        bus.shutdown()
    assert loop.steps_done == 0 and "did not answer step 0 within 1 s" in loop.startup_error


def test_nothing_is_sent_before_the_flight_softwares_ready_file(vbus, tmp_path):
    """A flight software that listens before its ready file exists hears no step 0 until then:
    one it joined halfway would be frames lost to it in an undisturbed run (a clean run's
    lost_frames 1, 2026-12-25 12:35 UTC: a TAM_SC missed, its PLANT_AUTH heard)."""
    import threading

    ready = tmp_path / "fsw.ready"
    fsw = FakeFsw(vbus)                              # listens and answers from the start
    timer = threading.Timer(1.0, ready.write_text, args=("{}",))
    timer.start()
    try:
        loop, plant = run_loop(vbus, fsw, duration_s=3, speed=None, startup_timeout_s=5.0,
                               peer_ready_file=str(ready))
    finally:
        timer.cancel()
    assert loop.startup_error is None and loop.steps_done == 3
    assert loop.sync_wall_s >= 0.9 and loop.sync_sends == 1, (loop.sync_wall_s, loop.sync_sends)
    assert fsw.seen["SIM_TIME"].count(0) == 1, fsw.seen["SIM_TIME"]


class BatchingBus:
    """A virtual bus that asks for batches (as udp_host's ``batch=1``) and records each
    ``send_batch``; ``fail``: the batches it refuses (every frame of them fails)."""

    def __init__(self, inner, fail=lambda n: False):
        self.inner, self.fail = inner, fail
        self.batch = True
        self.batches: list[list[int]] = []

    def send_batch(self, msgs):
        msgs = list(msgs)
        self.batches.append([m.arbitration_id for m in msgs])
        if self.fail(len(self.batches)):
            return [(m, can.CanOperationError("full")) for m in msgs]
        for m in msgs:
            self.inner.send(m)
        return []

    def __getattr__(self, name):
        return getattr(self.inner, name)


def test_batched_steps_leave_in_one_datagram_each_in_order(vbus):
    """With a bus that batches, each step's four frames and their PLANT_AUTHs leave in one
    send_batch, in the order they leave one by one, and the loop flies as before."""
    fsw = FakeFsw(vbus)
    fsw.start()
    bus = BatchingBus(can.Bus(**vbus))
    codec = Codec(key=KEY)
    loop = PlantLoop(FakePlant(), bus, codec, LoopSettings(duration_s=20, speed=None,
                                                           startup_timeout_s=10),
                     log=lambda m: None)
    run_to_end(loop, bus, fsw)
    ids = [codec.frame_id(n) for n in ("TAM_SC", "PLANT_AUTH", "TAM_TETHER", "PLANT_AUTH",
                                       "EDT_HK", "PLANT_AUTH", "SIM_TIME", "PLANT_AUTH")]
    assert loop.steps_done == 20 and loop.lockstep_timeouts == 0
    assert bus.batches and all(b == ids for b in bus.batches)
    assert len(bus.batches) == loop.sent["SIM_TIME"] and loop.sent["PLANT_AUTH"] == \
        4 * loop.sent["SIM_TIME"]
    assert fsw.seen["SIM_TIME"][-20:] == list(range(20))
    assert np.all(loop.arrays()["latency_ns"][1:] > 0)


def test_a_failed_batch_counts_each_of_its_frames():
    from bench.faults.hooks import SendChain
    from bench.loop.plant_node.bus import PlantBus

    bus = BatchingBus(can.Bus(interface="virtual", channel=f"b-{uuid.uuid4()}"),
                      fail=lambda n: n == 2)
    codec = Codec(key=KEY)
    io = PlantBus(bus, codec, Receiver(codec), SendChain([]), time.monotonic_ns, lambda m: None)
    m = {"tam_sc_nt": [1.0, 2.0, 3.0], "tam_tet_nt": [1.0, 2.0, 3.0]}
    assert io.emit_step(0, 0.0, m, True, False) > 0
    before = dict(io.sent)
    io.emit_step(1, 1.0, m, True, False)          # refused: none of its 8 frames left
    assert io.sent == before and io.send_errors == 8
    io.emit_step(2, 2.0, m, True, False)
    assert io.sent["SIM_TIME"] == 2 and io.sent["PLANT_AUTH"] == 8 and io.send_errors == 8
    bus.inner.shutdown()
