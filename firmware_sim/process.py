"""``edt-fsw``: the flight software as its own process on the bench CAN bus.

It knows only what the bus tells it.  Per plant step k the plant sends TAM_SC, TAM_TETHER,
EDT_HK and then SIM_TIME (each followed by its PLANT_AUTH); on each authenticated SIM_TIME
frame this process runs one cycle
(:class:`firmware_sim.cycle.FlightSoftware`) on the measurements that arrived since the
previous SIM_TIME (a frame that did not arrive or was rejected by the protocol layer is absent;
the step itself treats a STATUS other than VALID as missing) and answers with EDT_SWITCH_CMD
(STEP = k; sent every cycle, it doubles as the heartbeat), then -- only while the estimate has
converged -- FSW_STATE_ANG and FSW_STATE_RATE, then FSW_PARAMS (the ground parameters the
cycle's law used, :meth:`firmware_sim.ground.GroundCommands.table`), then FSW_HEALTH, each of
the last four followed by its FSW_AUTH (CONVERGED says whether the
estimate and V_TILDE are valid; V_TILDE is 0 while not).

Each cycle is timestamped (``time.perf_counter_ns``) at receive of SIM_TIME, compute done and
send; per-stage p50/p99/max are written on exit (SIGINT/SIGTERM, ``--max-cycles``,
``--exit-after-idle``) and on SIGUSR1, as JSON to ``--stats-file`` and one line on stderr.

The receive path and its plausibility checks are the shell's (:mod:`firmware_sim.shell`):
frames under this process's own IDs are foreign, a ``SIM_TIME`` that is not the plant's next
step is never adopted, a measurement twice in one step is not used. Every frame is
authenticated with the run's key (``--key-file``, :mod:`protocols.secoc`): ``EDT_SWITCH_CMD``
carries its truncated HMAC, and each of FSW_STATE_ANG, FSW_STATE_RATE, FSW_PARAMS and FSW_HEALTH
is followed by its cryptographic PDU ``FSW_AUTH``; the plant's frames are used only once their
``PLANT_AUTH`` verifies them (:mod:`firmware_sim.rx_guard`).

Exit codes: 0 clean exit, 2 bad configuration, no key or bus that cannot be opened, 3 the bus
died (``--max-bus-errors`` consecutive receive errors).
"""
from __future__ import annotations

import signal

#: A SIGINT/SIGTERM that came while edt-fsw was still importing: honoured by main() as soon as
#: it can write its report (a run folder always gets fsw_stats.json).
_EARLY_STOP: list[str] = []
if __name__ == "__main__":
    for _sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(_sig, lambda signum, _frame: _EARLY_STOP.append(f"signal {signum}"))

import argparse  # noqa: E402 - after the early signal handlers, on purpose
import os  # noqa: E402
import sys  # noqa: E402

from firmware_sim.config import FSWConfig, ConfigError, load_config  # noqa: E402
from firmware_sim.options import (BY_FIELD as FSW_FIELDS, add_fsw_arguments,  # noqa: E402
                                  add_key_file_argument, add_rerun_arguments, fsw_overrides)
from firmware_sim.control import REASON_NAMES  # noqa: E402
from firmware_sim.cycle import FlightSoftware  # noqa: E402
from firmware_sim.node import FSW_FRAMES, FswNode  # noqa: E402,F401 - re-exported
from firmware_sim.shell import FswGuard, serve, write_json_atomic  # noqa: E402

EPILOG = """\
configuration precedence: command-line flag > environment EDT_FSW_<FIELD> (e.g.
EDT_FSW_MODE=open) > [fsw] table of --config FILE.toml > defaults (paper Sec. V).

examples:
  edt-fsw --key-file run.key                default bus, active law, until SIGINT/SIGTERM
  edt-fsw -i udp_host --mode passive --key-file run.key --stats-file runs/fsw_stats.json
  edt-fsw --config scenario.toml --v-tilde-threshold 0.2 --exit-after-idle 10
  edt-fsw --nvm runs/fsw_nvm.bin             checkpoint every cycle; warm restart from it
  kill -USR1 <pid>                          print and write the latency report now
"""

def build_parser() -> argparse.ArgumentParser:
    from protocols.bus import add_bus_arguments

    ap = argparse.ArgumentParser(
        prog="edt-fsw",
        description="Micro-EDOARD flight software: libration EKF (paper Sec. V, information "
        "form, two TAMs) and the tether-current switch law, one cycle per SIM_TIME frame on "
        "the bench CAN bus.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_bus_arguments(ap)
    ap.add_argument("--config", metavar="FILE.toml", help="TOML file with an [fsw] table")
    add_fsw_arguments(ap, [f for f in FSW_FIELDS if f != "nvm_file"],
                      title="flight software (flags > environment > TOML [fsw] > defaults)")
    add_key_file_argument(ap, "verifies the plant's frames and authenticates the answers")
    ap.add_argument("--sim-period-s", type=float, metavar="S",
                    help="the plant's step in simulation time, for the SIM_TIME plausibility "
                    "check (default: the DBC's SIM_TIME cycle, 1 s)")
    add_fsw_arguments(ap, ["nvm_file"])
    ap.add_argument("--stats-file", metavar="FILE.json",
                    help="write the latency report (JSON) here on exit and on SIGUSR1")
    ap.add_argument("--exit-after-idle", type=float, default=0.0, metavar="S",
                    help="exit cleanly when no frame arrived for S seconds (default 0 = never)")
    ap.add_argument("--exit-with-parent", action="store_true",
                    help="exit cleanly once the process that started edt-fsw is gone (an "
                    "orphan; edt-bench run passes it)")
    ap.add_argument("--max-cycles", type=int, default=0, metavar="N",
                    help="exit cleanly after N cycles (default 0 = no limit)")
    ap.add_argument("--max-bus-errors", type=int, default=50, metavar="N",
                    help="give up (exit 3) after N consecutive bus receive errors (default 50)")
    add_rerun_arguments(ap, "the flight software (firmware_sim.rerun_log)")
    ap.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    return ap


def resolve_config(args: argparse.Namespace, env=None) -> FSWConfig:
    """CLI flags > environment > TOML > defaults."""
    overrides = fsw_overrides(args)
    return load_config(args.config, env=env, overrides=overrides)


def warm_up(cfg: FSWConfig) -> None:
    """Load (or compile) every numba kernel edt-fsw calls before the first SIM_TIME: the
    first call of each compiled function costs ~1-3 s (cache load; 10-60 s to compile),
    which must not land on a control cycle. ``fsw_step`` holds every path of a cycle
    (acquisition, the law, a ground override, the warm check); ``coast`` is the warm
    restart's, first reached by a *restarted* edt-fsw: compiled here by the first one, so
    that the restart only loads it from the cache (issue 23)."""
    from firmware_sim import step

    scratch = FlightSoftware(cfg)
    b = (20000.0, 1000.0, -20000.0)
    scratch.cycle(0.0, b, b, 50.0)
    scratch.cycle(1.0, b, b, 50.0)
    step.coast(scratch.state.copy(), scratch.cfg, 3.0)


def _start_telemetry(args):
    if not args.rerun or args.rerun == "off":
        return None
    try:
        from firmware_sim import rerun_log
    except ImportError as exc:
        print(f"edt-fsw: warning: Rerun telemetry unavailable ({exc}); continuing without",
              file=sys.stderr)
        return None
    return rerun_log.start(args.rerun, args.rerun_recording_id)


def _interrupt(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")


def startup_report(stats_file: str | None, signum_text: str) -> None:
    """The report of an edt-fsw stopped before its loop ran (SIGINT/SIGTERM while it starts
    up): zero cycles, said so, so that a run folder always has ``fsw_stats.json``."""
    if stats_file:
        write_json_atomic(stats_file, {"cycles": 0, "latency": {}, "send_errors": 0,
                                       "final": True, "stopped_during_startup": signum_text})


def _rerun_usage_error(mode: str | None) -> str | None:
    """Why ``--rerun MODE`` is unusable, or None: checked before the bus opens."""
    if not mode or mode == "off":
        return None
    from telemetry.rerun_stream import parse_mode

    try:
        parse_mode(mode)
    except ValueError as exc:
        return str(exc)
    return None


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    bad_rerun = _rerun_usage_error(args.rerun)
    if bad_rerun:
        print(f"error: {bad_rerun}", file=sys.stderr)
        return 2
    # Until serve() installs its own handlers (stop after the current cycle), SIGINT and SIGTERM
    # end the start-up (imports, kernel warm-up, bus) with a report: never a run folder
    # without fsw_stats.json.
    signal.signal(signal.SIGINT, _interrupt)
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        if _EARLY_STOP:
            raise KeyboardInterrupt(_EARLY_STOP[0])
        return _main(args)
    except ConfigError as exc:
        if args.debug:
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        # stopping already: a second SIGINT/SIGTERM (the supervisor's stop, a repeated Ctrl-C)
        # must not end the report with a traceback and a signal exit
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)
        print(f"edt-fsw: stopped during start-up ({exc})", file=sys.stderr)
        startup_report(args.stats_file, str(exc))
        return 0


def _main(args) -> int:
    from protocols.bus import enlarge_rcvbuf, open_bus, rx_drops
    from protocols.codec import Codec
    from protocols.receiver import Receiver

    from jitcache.watch import GcWatch, KernelWatch, announce_ready

    cfg = resolve_config(args)
    key = _load_key(args)
    if key is None:
        return 2
    jit = KernelWatch().start()
    warm_up(cfg)
    fsw = FlightSoftware(cfg)
    codec = Codec(key=key)
    try:
        bus, why = open_bus(args)
    except Exception as exc:  # noqa: BLE001 - any backend failure is "cannot open"
        if args.debug:
            raise
        print(f"error: cannot open the CAN bus: {exc}", file=sys.stderr)
        return 2
    guard = FswGuard(1000.0 * (args.sim_period_s or codec.spec("SIM_TIME").cycle_time_s),
                     codec, drops=lambda: rx_drops(bus))
    receiver = Receiver(codec, produces=FSW_FRAMES, check=guard.check, defer=guard.defer,
                        freshness=guard.freshness, drops=lambda: rx_drops(bus))
    enlarge_rcvbuf(bus)  # a descheduled edt-fsw must not lose the plant's frames
    print(f"edt-fsw: {why}; mode {cfg.mode}, "
          f"Vtilde_th {cfg.v_tilde_threshold}, P_th {cfg.power_threshold_w} W, "
          f"step {cfg.step_s} s, estimator {cfg.estimator}, "
          f"omega0 {cfg.omega0_resolved_rad_s:.6e} rad/s, pid {os.getpid()}",
          file=sys.stderr, flush=True)
    telemetry = _start_telemetry(args)
    nvm = None
    if cfg.nvm_file:
        from firmware_sim.nvm import Checkpointer
        from protocols.fastpath import reference
        # file work off the cycle (EDT_PERF_REFERENCE=1, benchmarks only: in the cycle)
        nvm = Checkpointer(cfg.nvm_file, fsw, background=not reference())
    node = FswNode(fsw, codec, bus, telemetry, nvm=nvm)
    node.jit, node.gc = jit, GcWatch()
    jit.mark()
    node.gc.mark()
    announce_ready({"jit": jit.report()})
    try:
        return serve(node, receiver, guard, bus, args, cfg, telemetry)
    finally:
        if nvm is not None:
            nvm.close()


def _load_key(args) -> bytes | None:
    """The run's key (``--key-file``, else ``$EDT_KEY_FILE``); None after printing why not."""
    from protocols.secoc import KeyFileError, load_key_file

    path = args.key_file or os.environ.get("EDT_KEY_FILE")
    if not path:
        print("error: edt-fsw needs the run's key: the bench frames are authenticated; pass "
              "--key-file FILE (edt-bench run makes one per run; by hand: python -m "
              "protocols.secoc new-key FILE)", file=sys.stderr)
        return None
    try:
        return load_key_file(path)
    except KeyFileError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return None


__all__ = ["main", "build_parser", "resolve_config", "FswNode", "REASON_NAMES"]

if __name__ == "__main__":
    sys.exit(main())
