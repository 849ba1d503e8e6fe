"""The plant as its own process on the bench bus (normally started by ``edt-bench run``).

Integrates the truth (orbit, field, ionosphere, bare-tether current, libration), sends TAM_SC,
TAM_TETHER, EDT_HK and SIM_TIME once per step of simulation time (1 Hz), applies EDT_SWITCH_CMD
the moment it arrives (switch watchdog: default closed after 3 s of sim time without a
command), and stores the flight software's estimate (FSW_STATE_*, FSW_HEALTH) beside the truth.
It waits for edt-fsw to answer step 0 before it starts (start-up handshake).

EDT_SWITCH_CMD is authenticated (a truncated HMAC, protocols/secoc.py): both processes need the
run's key file (--key-file or EDT_KEY_FILE; edt-bench run makes one per run). A command that
fails its MAC, or does not answer the step just emitted, is not applied; frames under the
plant's own IDs are foreign; both are counted in plant_stats.json.

Output in --out: truth.npz (per step), plant_stats.json.
Exit codes: 0 done, 2 bad input, 4 edt-fsw never answered, 130 interrupted.

examples:
  python -m protocols.secoc new-key /tmp/run.key
  edt-fsw -i udp_host --mode active --key-file /tmp/run.key &
  edt-bench plant -i udp_host --scenario active --duration 120 --key-file /tmp/run.key \
      --out /tmp/p --json
  edt-bench plant --config runs/<ts>/config.json --out runs/<ts>   (what edt-bench run does)
"""
from __future__ import annotations

import json
import signal
import sys
import time
from pathlib import Path

HELP = "the plant as a bus process: sensors out at 1 Hz sim time, switch commands in"


def add_arguments(parser) -> None:
    from firmware_sim.options import add_key_file_argument, add_rerun_arguments
    from protocols.bus import add_bus_arguments

    from bench import options as opt

    add_bus_arguments(parser)
    src = parser.add_mutually_exclusive_group()
    src.add_argument("--config", metavar="CONFIG.json",
                     help="resolved configuration written by 'edt-bench run' (config.json)")
    opt.add_loop_arguments(parser, scenario_target=src)
    add_key_file_argument(parser, "verifies the flight software's EDT_SWITCH_CMD and "
                          "authenticates the plant's frames")
    opt.add_out_argument(parser, "truth.npz and plant_stats.json", default=".",
                         shown="the current folder")
    add_rerun_arguments(parser, "the plant")
    opt.add_json_argument(parser, "plant_stats")
    parser.add_argument("--recorder-fd", type=int, metavar="FD",
                        help="lock-step backpressure: the read end of a pipe on which the "
                        "recorder reports each SIM_TIME it read; step k is emitted only once "
                        "it read step k-2 (edt-bench run passes it; docs/architecture.md)")


def _warm_up(plant, step_s: float) -> None:
    """Run one step on a throw-away copy, so numba's JIT/cache load happens before the loop
    (a first ``step`` can take seconds; the copy keeps the real plant's state and RNG)."""
    import copy
    twin = copy.deepcopy(plant)
    twin.truth()
    twin.measure()
    twin.set_switch(False)
    twin.step(step_s / 3.0)
    twin.set_switch(True)
    twin.step(step_s)


def run(args) -> int:
    from bench.loop.plant_node.factory import build_plant
    from bench.loop.plant_node.process import PlantLoop, settings_from_config
    from protocols.codec import Codec

    cfg = _load_config(args)
    key = load_run_key(args.key_file, "plant")
    settings = settings_from_config(cfg)
    out = Path(args.out)
    t0 = time.monotonic()
    print(f"plant: building the plant ({cfg['environment']['ionosphere']} ionosphere, "
          f"IGRF degree {cfg['environment']['igrf_degree']})", file=sys.stderr, flush=True)
    from jitcache.watch import GcWatch, KernelWatch, announce_ready
    jit, gcw = KernelWatch().start(), GcWatch()
    plant = build_plant(cfg)
    _warm_up(plant, settings.step_s)
    bus, why = _open_bus(args)
    print(f"plant: {why}; {settings.n_steps} steps of {settings.step_s:g} s, speed "
          f"{cfg['run']['speed']}; ready after {time.monotonic() - t0:.1f} s",
          file=sys.stderr, flush=True)
    telemetry, gate = _telemetry(args, cfg), _recorder_gate(args)
    loop = PlantLoop(plant, bus, Codec(key=key), settings, telemetry=telemetry, gate=gate)
    # SIGINT/SIGTERM finish the current step, then the outputs are written
    signal.signal(signal.SIGINT, loop.request_stop)
    signal.signal(signal.SIGTERM, loop.request_stop)
    jit.mark()
    gcw.mark()
    rt = _realtime(settings.rt_priority)
    announce_ready({"jit": jit.report()})
    t_loop = time.monotonic()
    try:
        loop.run()
    finally:
        # The loop's own wall time: the start-up handshake (waiting for edt-fsw) excluded.
        sync = loop.sync_wall_s if loop.sync_wall_s == loop.sync_wall_s else 0.0
        loop_wall = time.monotonic() - t_loop - sync
        stats = loop.stats()   # before the bus closes: it reads the socket's drop count
        stats["jit"], stats["gc"] = jit.report(), gcw.report()
        stats["loop_scheduler"] = rt
        _close(bus, telemetry)
        stats = _write(loop, stats, out, loop_wall, telemetry)
    print(f"plant: {loop.steps_done} steps in {loop_wall:.1f} s wall, "
          f"{loop.deadline_misses} deadline misses, {loop.lockstep_timeouts} lock-step "
          f"timeouts, watchdog trips {loop.switch.watchdog_trips}", file=sys.stderr, flush=True)
    if args.json:
        print(json.dumps(stats))
    if loop.startup_error:
        return 4
    if loop.stop_requested and loop.steps_done < settings.n_steps:
        return 130
    return 0


def _realtime(priority: int) -> str:
    """The loop's thread (this one) under SCHED_FIFO ``priority`` when it is above 0 (its
    telemetry thread, started before, keeps the normal scheduler); the policy it runs under."""
    from bench.errors import BenchError
    from bench.loop import realtime

    if priority > 0:
        try:
            realtime.enter(priority)
        except OSError as exc:
            raise BenchError(f"run.rt_priority {priority}: SCHED_FIFO refused "
                             f"({exc.strerror or exc}); it needs root or CAP_SYS_NICE") from None
    return realtime.describe()


def _telemetry(args, cfg: dict):
    """The plant's Rerun telemetry of ``--rerun`` (None when off)."""
    if not args.rerun or args.rerun == "off":
        return None
    from bench.loop.view.rerun_view import PlantTelemetry
    return PlantTelemetry.start(args.rerun, args.rerun_recording_id, cfg)


def _recorder_gate(args):
    """The lock-step backpressure of ``--recorder-fd`` (None without it)."""
    if args.recorder_fd is None:
        return None
    from bench.errors import BenchError
    from bench.loop.backpressure import ObserverGate
    try:
        return ObserverGate(args.recorder_fd)
    except OSError as exc:
        raise BenchError(f"plant: --recorder-fd {args.recorder_fd}: {exc.strerror or exc}") \
            from None


def load_run_key(path: str | None, who: str) -> bytes:
    """The run's key from ``path`` or ``$EDT_KEY_FILE`` (BenchError when there is none)."""
    import os

    from bench.errors import BenchError
    from protocols.secoc import KeyFileError, load_key_file

    path = path or os.environ.get("EDT_KEY_FILE")
    if not path:
        raise BenchError(f"{who}: no key file: EDT_SWITCH_CMD is authenticated; pass "
                         f"--key-file FILE (edt-bench run makes one per run; by hand: python "
                         f"-m protocols.secoc new-key FILE)")
    try:
        return load_key_file(path)
    except KeyFileError as exc:
        raise BenchError(f"{who}: {exc}") from None


def _load_config(args) -> dict:
    """The resolved configuration: ``--config`` (edt-bench run's) with the speed/duration
    flags applied, or ``--scenario`` resolved here."""
    from bench.loop import scenario as sc

    flags = {"run.speed": args.speed, "run.duration_s": args.duration,
             "run.rt_priority": args.rt_priority}
    if not args.config:
        return sc.resolve(args.scenario, cli=flags)
    cfg = sc.load_resolved(args.config)
    for dotted, v in flags.items():
        if v is not None:
            s, k = dotted.split(".")
            cfg[s][k] = sc._coerce(s, k, sc.SCHEMA[s][k], v, "command line")
    return cfg


def _open_bus(args):
    """(bus, why): the bench bus with a large receive buffer (a descheduled plant must not
    lose the FSW's frames) and the one-line reason for it."""
    from bench.errors import BenchError
    from protocols.bus import enlarge_rcvbuf, open_bus

    try:
        bus, why = open_bus(args)
    except Exception as exc:  # noqa: BLE001
        raise BenchError(f"plant: {exc}") from None
    enlarge_rcvbuf(bus)
    return bus, why


def _close(bus, telemetry) -> None:
    try:
        bus.shutdown()
    except Exception:  # noqa: BLE001
        pass
    if telemetry is not None:
        telemetry.close()


def _write(loop, stats: dict, out: Path, loop_wall_s: float, telemetry) -> dict:
    """``truth.npz`` and ``plant_stats.json`` (``stats`` with the loop's wall time added);
    returns the stats as JSON-able values."""
    from bench.loop.plant_node.records import jsonable, write_outputs

    stats["loop_wall_s"] = loop_wall_s
    stats["telemetry_drops"] = getattr(telemetry, "dropped", 0)
    try:
        write_outputs(out, loop.arrays(), stats)
    except OSError as exc:  # a full disk must not turn a completed run into a crash
        print(f"plant: warning: cannot write truth.npz / plant_stats.json into {out}: "
              f"{exc.strerror or exc} (not recorded)", file=sys.stderr, flush=True)
    return jsonable(stats)


if __name__ == "__main__":
    from bench.cli import run_standalone as _main
    sys.exit(_main(sys.modules[__name__], "edt-bench plant"))
