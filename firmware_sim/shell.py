"""The I/O shell of ``edt-fsw``: the receive path and its plausibility, the loop, the report.

:func:`serve` runs until SIGINT/SIGTERM, ``--max-cycles``, ``--exit-after-idle`` or a bus that
keeps failing. Every received message goes through the protocol receiver
(:class:`protocols.receiver.Receiver`: frames under the flight software's own IDs are foreign,
then CRC, ranges, plausibility, counter) and only accepted frames reach the node
(:class:`firmware_sim.process.FswNode`). SIGUSR1 writes the report at once.

Plausibility (:class:`FswGuard`, so that no single frame can move the flight software's state
out of what it can know):

* ``SIM_TIME`` must be the plant's next step (:class:`protocols.plausibility.StepClock`: time
  consistent with the step, the next step, step 0 again during the start-up handshake, a few
  ahead only after this process's receive queue overflowed); an implausible one is rejected
  and counted, never adopted, so a forged clock cannot freeze the filter. The node gets the
  *full* step number in ``STEP``.
* ``TAM_SC``, ``TAM_TETHER`` and ``EDT_HK`` once per step: they are candidates, held (before
  their counter check) until their ``SIM_TIME`` arrives. The plant sends them right before
  it, so of several candidates of one kind the last one that passes the counter check is
  used and the others are rejected as implausible; the first to arrive cannot take the
  counter (a replayed or forged frame sent between two steps loses). If the kernel dropped
  frames from this process's receive queue since the last ``SIM_TIME`` (``drops``), a
  ``SIM_TIME`` between two candidates was probably lost: both are the plant's, settled in
  order, the newer used.

Exit codes: 0 clean exit, 3 the bus died (``--max-bus-errors`` consecutive receive errors).
"""
from __future__ import annotations

import json
import os
import signal
import sys
import time

from firmware_sim.latency import LatencyStats
from protocols.ground_cmd import FRAME as GROUND_FRAME, CommandWindow
from protocols.plausibility import StepClock

#: Receive slice [s]: how often the loop looks at its flags while the bus is quiet.
RECV_TIMEOUT_S = 0.05
#: Pause after a failed receive [s], so that a dead bus does not spin the CPU.
BUS_ERROR_PAUSE_S = 0.01
EXIT_BUS_DIED = 3


WINDOW_FRAMES = ("TAM_SC", "TAM_TETHER", "EDT_HK")


class FswGuard:
    """The flight software's plausibility rules (see the module docstring).

    Parameters
    ----------
    period_ms : float
        The plant's step [ms of simulation time].
    drops : callable, optional
        The bus's cumulative receive-queue overflow count (None: unknown).
    """

    def __init__(self, period_ms: float, drops=lambda: None):
        self.clock = StepClock(period_ms)
        self._drops = drops
        self._drops_at_step = None
        self._held: dict[str, list] = {}
        self.contested = dict.fromkeys(WINDOW_FRAMES, 0)
        self.after_loss = dict.fromkeys(WINDOW_FRAMES, 0)
        self.ground = CommandWindow()

    def freshness(self, frame) -> int:
        """The receiver's ``freshness``: a ground command's step resolved against the clock."""
        if frame.name == GROUND_FRAME:
            return self.ground.full_step(frame.signals["STEP"], self.clock.step)
        return int(frame.signals.get("STEP", -1))

    def check(self, frame) -> str | None:
        """The receiver's ``check``: why ``frame`` is implausible, or None."""
        if frame.name == GROUND_FRAME:
            return self.ground.check(frame.signals, self.clock.step)
        if frame.name == "SIM_TIME":
            why, _k = self.clock.check(frame.signals["SIM_TIME_MS"], frame.signals["STEP"],
                                       lossy=self._lost_since_step())
            return why
        return None

    @staticmethod
    def defer(frame) -> bool:
        """The receiver's ``defer``: measurements are candidates until their SIM_TIME."""
        return frame.name in WINDOW_FRAMES

    def hold(self, frame) -> None:
        """Keep a measurement candidate until its SIM_TIME."""
        self._held.setdefault(frame.name, []).append(frame)

    def step(self, sim_time, receiver) -> tuple[list, int]:
        """An accepted SIM_TIME: adopt its step and choose its measurements (settled with
        ``receiver``); returns (the measurements, the full step)."""
        k = self.clock.full_step(sim_time.signals["SIM_TIME_MS"], sim_time.signals["STEP"])
        self.clock.commit(k)
        lossy = self._lost_since_step()
        chosen = [self._choose(name, cands, receiver, lossy)
                  for name, cands in self._held.items()]
        self._held = {}
        self._drops_at_step = self._drops()
        return [f for f in chosen if f is not None], k

    def _choose(self, name: str, cands: list, receiver, lossy: bool):
        if len(cands) == 1:
            return receiver.settle(cands[0])
        if lossy:
            # A SIM_TIME between them was probably lost in a full receive queue: they are the
            # plant's, of consecutive steps; the newest is this step's.
            self.after_loss[name] += 1
            settled = [f for f in cands if receiver.settle(f) is not None]
            return settled[-1] if settled else None
        # The plant sends its measurements right before their SIM_TIME: the last candidate
        # that passes the counter check is the plant's, the others were not.
        self.contested[name] += 1
        pick = None
        for frame in reversed(cands):
            if pick is None and receiver.settle(frame) is not None:
                pick = frame
            elif frame is not pick:
                receiver.refuse(frame, "implausible", f"a second {name} in one step")
        return pick

    def _lost_since_step(self) -> bool:
        now = self._drops()
        return now is not None and now != self._drops_at_step

    def counts(self) -> dict:
        return {"reanchors": self.clock.reanchors, "contested_steps": dict(self.contested),
                "held_over_a_loss": dict(self.after_loss)}


class Flags:
    """What the signal handlers ask of the loop."""

    def __init__(self) -> None:
        self.stop = False
        self.report = False

    def install(self) -> "Flags":
        """SIGINT/SIGTERM: stop; SIGUSR1: write the report now."""
        signal.signal(signal.SIGINT, lambda *_: setattr(self, "stop", True))
        signal.signal(signal.SIGTERM, lambda *_: setattr(self, "stop", True))
        if hasattr(signal, "SIGUSR1"):
            signal.signal(signal.SIGUSR1, lambda *_: setattr(self, "report", True))
        return self


def write_report(node, receiver, cfg, stats_file: str | None, final: bool,
                 extra: dict | None = None) -> None:
    """The node's report (plus ``extra``) as JSON in ``stats_file`` (atomically) and one
    line on stderr."""
    rep = node.report(receiver)
    rep.update(extra or {})
    rep["final"] = final
    rep["config"] = cfg.as_dict()
    if stats_file:
        tmp = stats_file + ".tmp"
        try:
            with open(tmp, "w") as fh:
                json.dump(rep, fh, indent=1)
            os.replace(tmp, stats_file)
        except OSError as exc:  # a full disk: report it, keep flying
            print(f"edt-fsw: warning: cannot write the report {stats_file}: "
                  f"{exc.strerror or exc}", file=sys.stderr, flush=True)
            try:
                os.unlink(tmp)
            except OSError:
                pass
    rejects = sum(receiver.rejects.values()) if hasattr(receiver, "rejects") else 0
    print(f"edt-fsw: {node.cycles} cycles, {rejects} frames rejected, "
          f"{node.send_errors} send errors, {node.fsw.resets} filter resets; "
          f"{LatencyStats.human(rep['latency'])}", file=sys.stderr, flush=True)


def serve(node, receiver, guard: FswGuard, bus, args, cfg, telemetry=None) -> int:
    """Run the receive loop; on the way out write the final report and close everything.

    ``receiver`` judges with ``guard.check``; ``args`` carries ``stats_file``,
    ``exit_after_idle``, ``max_cycles``, ``max_bus_errors``.
    """
    from protocols.bus import os_drops

    flags = Flags().install()

    def report(final: bool) -> None:
        write_report(node, receiver, cfg, args.stats_file, final,
                     {"rx_guard": guard.counts(), "os_drops": os_drops(bus)})
    try:
        return _loop(node, receiver, guard, bus, args, flags, lambda: report(False))
    finally:
        report(True)
        if telemetry:
            try:
                telemetry.close()
            except Exception as exc:  # noqa: BLE001 - telemetry must not mask the exit
                print(f"edt-fsw: warning: telemetry close failed: {exc}", file=sys.stderr)
        try:
            bus.shutdown()
        except Exception:  # noqa: BLE001
            pass


def _loop(node, receiver, guard: FswGuard, bus, args, flags: Flags, report) -> int:
    import can

    bus_errors = 0
    last_frame = time.monotonic()
    while not flags.stop:
        if flags.report:
            flags.report = False
            report()
        try:
            msg = bus.recv(timeout=RECV_TIMEOUT_S)
            bus_errors = 0
        except (can.CanError, OSError) as exc:
            bus_errors += 1
            if bus_errors >= args.max_bus_errors:
                print(f"error: the CAN bus failed {bus_errors} times in a row ({exc}); "
                      "giving up", file=sys.stderr)
                return EXIT_BUS_DIED
            time.sleep(BUS_ERROR_PAUSE_S)
            continue
        now = time.monotonic()
        if msg is None:
            if args.exit_after_idle > 0 and now - last_frame > args.exit_after_idle:
                print(f"edt-fsw: no frame for {args.exit_after_idle:g} s, exiting",
                      file=sys.stderr)
                return 0
            continue
        t_recv = time.perf_counter_ns()
        last_frame = now
        frame = receiver.feed(msg)
        if frame is None:
            continue
        if deliver(node, guard, receiver, frame, t_recv) and args.max_cycles and \
                node.cycles >= args.max_cycles:
            return 0
    return 0


def deliver(node, guard: FswGuard, receiver, frame, t_recv_ns: int) -> bool:
    """Hand a frame from the receiver to the node the way the guard says: measurements (held
    candidates) at their SIM_TIME, the SIM_TIME with its full step number in ``STEP``. True
    when a cycle ran."""
    if guard.defer(frame):
        guard.hold(frame)
        return False
    if frame.name == GROUND_FRAME:
        guard.ground.commit(frame.signals, guard.clock.step)
    if frame.name == "SIM_TIME":
        held, frame.signals["STEP"] = guard.step(frame, receiver)
        for measurement in held:
            node.on_frame(measurement, t_recv_ns)
    return node.on_frame(frame, t_recv_ns)
