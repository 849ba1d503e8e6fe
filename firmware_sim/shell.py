"""The I/O shell of ``edt-fsw``: the receive path and its plausibility, the loop, the report.

:func:`serve` runs until SIGINT/SIGTERM, ``--max-cycles``, ``--exit-after-idle`` or a bus that
keeps failing. Every received message goes through the protocol receiver
(:class:`protocols.receiver.Receiver`: frames under the flight software's own IDs are foreign,
then CRC, ranges, plausibility, counter) and only accepted frames reach the node
(:class:`firmware_sim.node.FswNode`). SIGUSR1 writes the report at once.

Authentication and plausibility: :class:`firmware_sim.rx_guard.FswGuard` (re-exported here).

Exit codes: 0 clean exit, 3 the bus died (``--max-bus-errors`` consecutive receive errors).
"""
from __future__ import annotations

import gc
import json
import os
import signal
import sys
import time

from firmware_sim.latency import LatencyStats
from firmware_sim.rx_guard import WINDOW_FRAMES, FswGuard  # noqa: F401 - re-exported
from protocols.ground_cmd import FRAME as GROUND_FRAME

#: Receive slice [s]: how often the loop looks at its flags while the bus is quiet.
RECV_TIMEOUT_S = 0.05
#: Pause after a failed receive [s], so that a dead bus does not spin the CPU.
BUS_ERROR_PAUSE_S = 0.01
EXIT_BUS_DIED = 3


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


def write_json_atomic(path: str, obj) -> bool:
    """``obj`` as JSON in ``path``, whole or not at all (a temporary file renamed); on an
    OSError (a full disk) a warning on stderr, the temporary file removed, and False: the
    flight software keeps flying."""
    tmp = path + ".tmp"
    try:
        with open(tmp, "w") as fh:
            json.dump(obj, fh, indent=1)
        os.replace(tmp, path)
        return True
    except OSError as exc:
        print(f"edt-fsw: warning: cannot write the report {path}: {exc.strerror or exc}",
              file=sys.stderr, flush=True)
        try:
            os.unlink(tmp)
        except OSError:
            pass
        return False


def write_report(node, receiver, cfg, stats_file: str | None, final: bool,
                 extra: dict | None = None) -> None:
    """The node's report (plus ``extra``) as JSON in ``stats_file`` (atomically) and one
    line on stderr."""
    rep = node.report(receiver)
    rep.update(extra or {})
    rep["final"] = final
    rep["config"] = cfg.as_dict()
    if stats_file:
        write_json_atomic(stats_file, rep)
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

    # What the start-up made (imports, numba's kernels and types, the DBC) goes to the cyclic
    # collector's permanent generation: neither its runs in the loop nor the interpreter's
    # exit walk it again (that walk made an exit take ~0.9 s, and a replay waits for two).
    gc.freeze()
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
    parent = os.getppid() if getattr(args, "exit_with_parent", False) else None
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
            if parent is not None and os.getppid() != parent:
                print("edt-fsw: the process that started it is gone, exiting", file=sys.stderr)
                return 0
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
    """Hand a frame from the receiver to the node the way the guard says: SIM_TIME, the
    measurements and the plant's cryptographic PDUs are held by the guard; an authenticated,
    plausible SIM_TIME brings its step's measurements along and gets its full step number in
    ``STEP``. True when a cycle ran."""
    if guard.defer(frame):
        sim_time = guard.take(frame, receiver)
        if sim_time is None:
            return False
        held, sim_time.signals["STEP"] = guard.step(sim_time, receiver)
        for measurement in held:
            node.on_frame(measurement, t_recv_ns)
        return node.on_frame(sim_time, t_recv_ns)
    if frame.name == GROUND_FRAME:
        guard.ground.commit(frame.signals, guard.clock.step)
    return node.on_frame(frame, t_recv_ns)
