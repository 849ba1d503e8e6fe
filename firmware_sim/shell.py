"""The I/O shell of ``edt-fsw``: the receive path and its plausibility, the loop, the report.

:func:`serve` runs until SIGINT/SIGTERM, ``--max-cycles``, ``--exit-after-idle`` or a bus that
keeps failing. Every received message goes through the protocol receiver
(:class:`protocols.receiver.Receiver`: frames under the flight software's own IDs are foreign,
then CRC, ranges, plausibility, counter) and only accepted frames reach the node
(:class:`firmware_sim.process.FswNode`). SIGUSR1 writes the report at once.

Plausibility (:class:`FswGuard`, so that no single frame can move the flight software's state
out of what it can know):

* ``SIM_TIME`` must be the plant's next step (:class:`protocols.plausibility.StepClock`: time
  consistent with the step, the next step or a few ahead after a loss, step 0 again during
  the start-up handshake); an implausible one is rejected and counted, never adopted, so a
  forged clock cannot freeze the filter. The node gets the *full* step number in ``STEP``.
* ``TAM_SC``, ``TAM_TETHER`` and ``EDT_HK`` at most once between two ``SIM_TIME`` frames. They
  are held until their ``SIM_TIME`` arrives; a second one of a kind in one step is rejected as
  implausible and the one held is dropped too (one of the two was not the plant's: the cycle
  runs without that measurement) -- unless the kernel dropped frames from this process's
  receive queue since the last ``SIM_TIME`` (``drops``): then the ``SIM_TIME`` between the two
  was probably lost, and the newer frame replaces the older one.

Exit codes: 0 clean exit, 3 the bus died (``--max-bus-errors`` consecutive receive errors).
"""
from __future__ import annotations

import json
import os
import signal
import sys
import time

from firmware_sim.latency import LatencyStats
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
        self._held: dict[str, object] = {}
        self._void: set[str] = set()
        self.voided = dict.fromkeys(WINDOW_FRAMES, 0)
        self.replaced = dict.fromkeys(WINDOW_FRAMES, 0)

    def check(self, frame) -> str | None:
        """The receiver's ``check``: why ``frame`` is implausible, or None."""
        name = frame.name
        if name == "SIM_TIME":
            why, _k = self.clock.check(frame.signals["SIM_TIME_MS"], frame.signals["STEP"])
            return why
        if name in WINDOW_FRAMES and (name in self._held or name in self._void):
            if name in self._held and self._lost_since_step():
                self.replaced[name] += 1          # :meth:`hold` puts the newer one in
                return None
            if self._held.pop(name, None) is not None:
                self.voided[name] += 1
            self._void.add(name)
            return f"a second {name} before the next SIM_TIME"
        return None

    def _lost_since_step(self) -> bool:
        now = self._drops()
        return now is not None and now != self._drops_at_step

    def hold(self, frame) -> None:
        """Keep an accepted measurement frame until its SIM_TIME."""
        self._held[frame.name] = frame

    def step(self, sim_time) -> tuple[list, int]:
        """An accepted SIM_TIME: adopt its step; returns (the frames held for it, the step)."""
        k = self.clock.full_step(sim_time.signals["SIM_TIME_MS"], sim_time.signals["STEP"])
        self.clock.commit(k)
        self._drops_at_step = self._drops()
        held = list(self._held.values())
        self._held, self._void = {}, set()
        return held, k

    def counts(self) -> dict:
        return {"reanchors": self.clock.reanchors, "voided": dict(self.voided),
                "replaced_after_loss": dict(self.replaced)}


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
        with open(tmp, "w") as fh:
            json.dump(rep, fh, indent=1)
        os.replace(tmp, stats_file)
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
        if deliver(node, guard, frame, t_recv) and args.max_cycles and \
                node.cycles >= args.max_cycles:
            return 0
    return 0


def deliver(node, guard: FswGuard, frame, t_recv_ns: int) -> bool:
    """Hand an accepted frame to the node the way the guard says: measurements at their
    SIM_TIME, the SIM_TIME with its full step number in ``STEP``. True when a cycle ran."""
    if frame.name in WINDOW_FRAMES:
        guard.hold(frame)
        return False
    if frame.name == "SIM_TIME":
        held, frame.signals["STEP"] = guard.step(frame)
        for measurement in held:
            node.on_frame(measurement, t_recv_ns)
    return node.on_frame(frame, t_recv_ns)
