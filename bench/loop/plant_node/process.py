"""The plant as its own process: truth integration, sensor frames out, switch commands in.

One cycle ``k`` (simulation time ``t_k = k * step_s``):

1. the switch unit's watchdog is advanced to ``t_k`` (:mod:`bench.loop.plant_node.switch_unit`);
2. the truth and the sensors are sampled and ``TAM_SC``, ``TAM_TETHER``, ``EDT_HK``,
   ``SIM_TIME`` (``STEP = k``) leave on the bus, in that order (:mod:`bench.loop.plant_node.bus`;
   the fault hooks of :mod:`bench.faults.hooks` may drop or corrupt some);
3. frames are received and checked (MACs -- the command's own, the estimates' FSW_AUTH --
   and plausibility: :mod:`bench.loop.plant_node.checks`):
   ``EDT_SWITCH_CMD`` answering step ``k`` goes to the switch unit at once, the first time;
   ``FSW_STATE_ANG``/``FSW_STATE_RATE``/``FSW_HEALTH`` are stored beside the truth of their step
   (:mod:`bench.loop.plant_node.records`);
4. the plant is integrated to ``t_{k+1}``.

Time modes (:class:`bench.loop.plant_node.pacing.StepTiming`): **lock-step** (``speed=None``)
waits in step 3 until the command of step ``k`` has arrived (its FSW_STATE/FSW_HEALTH frames
are picked up during the next step's wait), at most ``lockstep_timeout_s`` of wall time; after
three timeouts in a row the wait shrinks (to 3x the FSW's slowest recent answer, at least
50 ms) until the flight software answers again (any command, a late one too), so a dead FSW
costs little wall time while the switch watchdog counts simulation steps. **Paced**
(``speed=N``): step 2 starts at absolute deadlines (:class:`~.pacing.Pacer`); a command is
applied at the simulation time of its arrival (the plant is integrated up to that instant
first), so "the moment it arrives" holds in simulation time too.

Before step 0 the plant repeats the step-0 frames, the same readings each time (after 0.5, 1,
2, then every 4 s) until the flight software answers (start-up handshake, bounded by
``startup_timeout_s``; with a ready file, :class:`LoopSettings` ``peer_ready_file``, from the
moment it exists, and nothing is sent before); the pacer's origin is that answer. A handshake that times out says
what it heard instead (:mod:`bench.loop.plant_node.startup`: answers refused for a bad MAC,
for the wrong step, or nothing).

Per cycle it records emit time, command receive and apply times (``time.monotonic_ns``, the
same clock in every process of the host), end-to-end latency (``TAM_SC`` emitted -> command
applied) and emission lateness; the run folder gets ``truth.npz`` and ``plant_stats.json``.
"""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import Any, Callable

from bench.faults.send_hooks import Faults
from bench.loop.plant_node.bus import SENT_FRAMES, PlantBus
from bench.loop.plant_node.checks import ESTIMATE_FRAMES, EstimateAuth, PlantChecks
from bench.loop.plant_node.integration import Integration
from bench.loop.plant_node.pacing import StepTiming
from bench.loop.plant_node.records import StepRecords, final_truth, plant_stats, write_outputs
from bench.loop.plant_node.settings import LoopSettings, settings_from_config
from bench.loop.plant_node.startup import StartupHearing
from bench.loop.plant_node.switch_unit import SwitchUnit
from protocols.bus import rx_drops
from protocols.receiver import Receiver

SYNC_REPEAT_S, SYNC_REPEAT_MAX_S = 0.5, 4.0
PEER_POLL_S = 0.05          # how often the handshake looks for the flight software's ready file
FINAL_COLLECT_S = 0.2       # after the last step: its estimate frames, collected this long

__all__ = ["Faults", "LoopSettings", "PlantLoop", "SENT_FRAMES", "settings_from_config"]


class PlantLoop:
    """The plant side of the closed loop (bus, clock and plant injected).

    Parameters
    ----------
    plant :
        Object with ``set_switch(closed)``, ``step(dt_s)``, ``truth() -> dict``,
        ``measure() -> dict`` (bench.plant.simulator.Plant or a test fake).
    bus : can.BusABC
        The bench bus.
    codec : protocols.codec.Codec
        With the run's key (EDT_SWITCH_CMD is authenticated). The loop makes its receiver:
        the plant's own IDs are foreign, FSW frames pass :class:`PlantChecks`.
    settings : LoopSettings
    clock_ns : callable
        Monotonic clock [ns].
    telemetry : object or None
        Optional Rerun logger with a non-blocking ``log_step(row: dict)``.
    log : callable, optional
        Progress and error lines (default: stderr).
    gate : bench.loop.backpressure.ObserverGate, optional
        Lock-step only: step ``k`` is emitted once the recorder has read SIM_TIME ``k - 1 -
        LAG_STEPS`` (backpressure: lock-step loses nothing).
    """

    def __init__(self, plant, bus, codec, settings: LoopSettings,
                 clock_ns: Callable[[], int] = time.monotonic_ns, telemetry=None,
                 log: Callable[[str], None] | None = None, gate=None):
        self.plant = settings.faults.wrap_plant(plant)
        self.gate = gate if settings.speed is None else None
        self.s = settings
        self.clock_ns = clock_ns
        self.telemetry = telemetry
        self.log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
        self.records = StepRecords(settings.n_steps, settings.deadline_ms)
        self.checks = PlantChecks(codec, self.records)
        # judged by the drop count stamped on the last frame read (protocols.bus.rx_drops)
        self.auth = EstimateAuth(codec, self.checks, drops=lambda: rx_drops(bus))
        receiver = Receiver(codec, produces=SENT_FRAMES, check=self.auth.check,
                            freshness=self.checks.freshness, defer=self.auth.defer,
                            drops=lambda: rx_drops(bus))
        self.io = PlantBus(bus, codec, receiver, settings.faults.chain, clock_ns, self.log)
        self.timing = StepTiming(settings.step_s, settings.speed, settings.lockstep_timeout_s,
                                 clock_ns)
        self.switch = SwitchUnit(settings.watchdog_s, settings.default_closed)
        self.stop_requested = False
        self.steps_done = 0
        self.t_s = 0.0
        self.k = 0
        self.integ = Integration(self.plant)   # the plant integrated to (sim time), switches
        self._emit_started_ns: int | None = None   # when the current step's frames began
        self.cmd_seen_step = -1       # the highest step an accepted command answered
        self.health_seen_step = -1
        self.sync_wall_s = float("nan")
        self.sync_sends = 0  # step-0 sends of the handshake (those before edt-fsw listened are lost to it)
        self.final_truth: dict[str, Any] = {}
        self.startup_error: str | None = None
        self.hearing: StartupHearing | None = None    # set while the handshake runs
        self.startup_heard: dict | None = None
        self.plant.set_switch(self.switch.closed)

    # ---- the parts' figures under the names the commands and tests use ----------------------
    @property
    def sent(self) -> dict[str, int]:
        return self.io.sent

    @property
    def pacer(self):
        return self.timing.pacer

    @property
    def lockstep_timeouts(self) -> int:
        return self.timing.lockstep_timeouts

    @property
    def deadline_misses(self) -> int:
        return self.records.deadline_misses

    # ---- the loop --------------------------------------------------------------------------
    def run(self) -> None:
        """Run all steps (or until :meth:`request_stop`)."""
        if not self._start():
            return
        for k in range(self.s.n_steps):
            if self.stop_requested:
                break
            self._step(k)
        self._finish()

    def _start(self) -> bool:
        """Step 0's truth, the handshake, the pacer's origin; False when the run cannot go on."""
        if self.s.n_steps == 0:
            return False
        self.switch.tick(0.0)
        self._record_truth(0)
        if not self._sync():
            return False
        # Paced: the origin is the handshake's answer (step 1 is due one period after it), not
        # step 0's emission: a first answer slower than a period (0.3 s measured at 10x, a
        # 0.1 s period) would send steps 1, 2 in a burst that no answer can keep up with.
        answered = self.records.rows.get("cmd_apply_ns", 0, -1)
        self.timing.start(int(answered) if answered >= 0 else self.clock_ns())
        return True

    def _step(self, k: int) -> None:
        rows = self.records.rows
        self.k = k
        self.t_s = k * self.s.step_s
        if k > 0:
            # Step k's frames are made before its deadline and leave at it: nothing is
            # received in between (the pacer only waits), so the switch and the truth at t_k
            # are what they would be after the wait.
            st = self.switch.tick(self.t_s)
            self.plant.set_switch(st.closed)
            self._record_truth(k)
            self._prepare(k)
            if self.gate is not None:
                self.gate.before_emit(k)
            rows.set("lateness_ns", k, self.timing.wait_step(k))
            if self.timing.stalls and self.timing.stalls[-1]["step"] == k:
                self.records.stalled(k)
            self._emit_started_ns = self.clock_ns()
            rows.set("emit_ns", k, self._release(k))
            self._apply_held(k)
        else:
            rows.set("lateness_ns", 0, 0)
        rows.set("watchdog", k, int(self.switch.watchdog))
        rows.set("applied_closed_at_emit", k, int(self.switch.closed))
        self.integ.to = self.t_s
        self._wait_for_command(k)
        self._integrate_rest(k)
        until = self.timing.receive_until_ns(k)
        if until is not None:
            # Paced: keep receiving (FSW_STATE frames, late commands) until shortly before
            # the next deadline.
            self._recv_until(until, lambda: False, k)
        self.steps_done = k + 1
        self.records.latency(k)
        if self.telemetry is not None and k > 0:
            # Row k-1 is complete now: its estimate frames arrived before command k.
            self.telemetry.log_step(self.records.row(k - 1))

    def _finish(self) -> None:
        if self.steps_done:
            last = self.steps_done - 1
            # The last step's estimate frames follow its command: collect them.
            self._recv_until(self.clock_ns() + int(FINAL_COLLECT_S * 1e9),
                             lambda: self.health_seen_step >= last, last)
            if self.telemetry is not None:
                self.telemetry.log_step(self.records.row(last))
        self.integ.catch_up()
        self.t_s = self.steps_done * self.s.step_s
        self.final_truth = final_truth(self.plant.truth())

    def _wait_for_command(self, k: int) -> None:
        """Receive until the command of step ``k`` is in, or the time mode's limit.

        Lock-step: no wait for FSW_STATE_*/FSW_HEALTH(k): they follow command k on the bus
        and arrive while the plant integrates (in-order delivery on one bus), so they are
        stored in row k during the next step's receive (pipelined with the FSW).
        """
        # A stall from the start of the step's emission on is seen (the plant stopped while
        # it sent): the wait then moves with the deadlines instead of ending at once.
        before = self.cmd_seen_step
        got = self._recv_until(self.timing.command_deadline_ns(k),
                               lambda: self.cmd_seen_step >= k, k, since_ns=self._emit_started_ns)
        # a late command (an earlier step's) heard meanwhile: edt-fsw is alive, only slow
        self.timing.command_wait_ended(got, heard=self.cmd_seen_step > before)

    def _integrate_rest(self, k: int) -> None:
        t_int = self.clock_ns()
        self.integ.run_to((k + 1) * self.s.step_s)
        dt_int = self.clock_ns() - t_int
        self.timing.integrated(k, dt_int)
        self.records.rows.set("integrate_ns", k, dt_int)

    def _sync(self) -> bool:
        """Start-up handshake: repeat step 0 until the flight software answers it."""
        self.hearing = StartupHearing(self.auth.codec)
        try:
            return self._handshake()
        finally:
            self.startup_heard = self.hearing.counts()
            self.hearing = None

    def _handshake(self) -> bool:
        t_start = self.clock_ns()
        timeout_ns = int(self.s.startup_timeout_s * 1e9)
        # the timeout counts from the flight software's kernels in (LoopSettings.peer_ready_file)
        limit = t_start + timeout_ns if self._peer_ready() else None
        tries = 0
        repeat_s = SYNC_REPEAT_S
        parent = os.getppid()
        # measured once: a fresh draw per repeat made the run's noise depend on the answer's delay
        step0 = self.plant.measure()
        while not self.stop_requested:
            if limit is None and os.getppid() != parent:
                self.startup_error = "edt-bench run is gone (waiting for the flight software)"
                self.log(f"plant: {self.startup_error}")
                return False
            if limit is None and not self._peer_ready():
                # Nothing goes out before the flight software's ready file: its bus is open
                # by then, and a step 0 it joined halfway would be frames lost to it in a run
                # nobody disturbed (a TAM_SC missed, its PLANT_AUTH heard: lost_frames 1).
                self._recv_until(self.clock_ns() + int(PEER_POLL_S * 1e9), lambda: False, 0)
                continue
            if limit is None:
                limit = self.clock_ns() + timeout_ns
            tries += 1
            self.records.rows.set("emit_ns", 0, self._emit(0, step0))
            # Back off (0.5, 1, 2, 4 s): an FSW that is up but still compiling its first cycle
            # would otherwise run one cycle per repeat of step 0.
            nxt = self.clock_ns() + int(repeat_s * 1e9)
            repeat_s = min(2 * repeat_s, SYNC_REPEAT_MAX_S)
            if self._recv_until(min(nxt, limit), lambda: self.cmd_seen_step >= 0, 0):
                self.sync_wall_s = (self.clock_ns() - t_start) / 1e9
                self.sync_sends = tries
                if tries > 1:
                    self.log(f"plant: the flight software answered after "
                             f"{self.sync_wall_s:.1f} s ({tries} step-0 sends)")
                return True
            if self.clock_ns() >= limit:
                self.startup_error = self.hearing.failure(self.s.startup_timeout_s)
                self.log(f"plant: {self.startup_error}")
                return False
        return False

    def _peer_ready(self) -> bool:
        """True without a peer ready file, else once it exists (LoopSettings)."""
        return self.s.peer_ready_file is None or os.path.exists(self.s.peer_ready_file)

    def _record_truth(self, k: int) -> None:
        self.records.truth(k, self.plant.truth(), self.switch.closed)

    def _prepare(self, k: int, measured: dict | None = None) -> None:
        """Make step ``k``'s frames (sent by :meth:`_release`)."""
        st = self.switch.state()
        self.io.prepare_step(k, self.t_s, self.plant.measure() if measured is None
                             else measured, st.closed, st.watchdog)

    def _release(self, k: int) -> int:
        """Send step ``k``'s frames; the time TAM_SC left [ns]."""
        self.checks.emitted_step(k)
        self.auth.new_step(self.io.receiver)
        return self.io.release_step()

    def _emit(self, k: int, measured: dict | None = None) -> int:
        self._prepare(k, measured)
        return self._release(k)

    def request_stop(self, *_):
        self.stop_requested = True

    # ---- receiving -------------------------------------------------------------------------
    def _recv_until(self, deadline_ns: int, done: Callable[[], bool], k: int,
                    since_ns: int | None = None) -> bool:
        return self.io.recv_until(deadline_ns, done, lambda msg, rx_ns: self._handle(msg, rx_ns, k),
                                  lambda: self.stop_requested, self._stalled, since_ns)

    def _stalled(self, over_ns: int) -> int:
        """The plant was not running for ``over_ns`` while it waited in step ``self.k``: the
        step's lateness is the plant's (not the FSW's), the deadlines move (pacing.StepTiming)."""
        self.records.stalled(self.k)
        return self.timing.stalled(self.k, over_ns)

    def _handle(self, msg, rx_ns: int, k: int) -> None:
        if self.hearing is not None:
            self.hearing.heard(msg)
        frame = self.auth.receive(msg, self.io.receiver)      # secured: verified by FSW_AUTH
        if frame is None:
            return
        step = self.checks.accepted(frame)
        if frame.name == "EDT_SWITCH_CMD":
            if self.checks.hold(frame, step):      # early: applied when its step is emitted
                return
            self.cmd_seen_step = max(self.cmd_seen_step, step)
            self.records.late_command(step, k, rx_ns)     # an answer after its step, if so
            if self.checks.command(step):
                self._apply_command(frame, step, rx_ns, k)
        elif frame.name in ESTIMATE_FRAMES:
            if self.checks.estimate(frame.name, step):
                self.records.estimate(frame.name, step, frame.signals)
                if frame.name == "FSW_HEALTH":
                    self.checks.health(step, frame.signals)
            if frame.name == "FSW_HEALTH":
                self.health_seen_step = max(self.health_seen_step, step)

    def _apply_held(self, k: int) -> None:
        """Step ``k`` is out: a command that answered it early (plant_checks) applies now."""
        held = self.checks.take_held(k)
        if held is not None:
            self.cmd_seen_step = max(self.cmd_seen_step, k)
            if self.checks.command(k):
                self._apply_command(held[0], k, self.clock_ns(), k)

    def _apply_command(self, frame, step: int, rx_ns: int, k: int) -> None:
        """Switch as the command of ``step`` says, at once (its row: when it is step k's).

        Paced, during its step: at the simulation time of its arrival; the switch unit takes it
        now (``cmd_apply_ns``), the plant's switch changes when its integration reaches that
        instant (:mod:`bench.loop.plant_node.integration`)."""
        sig = frame.signals
        closed = bool(int(sig["SWITCH_CMD"]))
        t_cmd = max(self.integ.reached(), self.t_s)
        if self.pacer is not None and self.records.n and self.steps_done == k \
                and self.integ.to < (k + 1) * self.s.step_s - 1e-12:
            t_cmd = max(t_cmd, self.timing.sim_time_of(rx_ns, k))
        self.switch.command(closed, t_cmd)
        self.integ.switch_at(t_cmd, self.switch.closed)
        apply_ns = self.clock_ns()
        if 0 <= step < self.records.n and step == k:
            self.records.command(step, rx_ns, apply_ns, closed, int(sig.get("REASON", -1)))

    # ---- outputs ---------------------------------------------------------------------------
    def arrays(self):
        return self.records.arrays(self.steps_done)

    def stats(self) -> dict:
        """The figures of ``plant_stats.json`` (:func:`~.records.plant_stats`)."""
        return plant_stats(self)

    def write(self, out_dir: Path) -> None:
        write_outputs(Path(out_dir), self.arrays(), self.stats())
