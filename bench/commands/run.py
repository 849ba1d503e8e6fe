"""The closed loop: the plant and the flight software as two processes on one CAN bus, supervised.

Starts the flight software (edt-fsw unless --fsw says otherwise), the plant (edt-bench plant)
and a passive recorder on the chosen bus, waits for the run to end, and prints the summary. Everything goes to a run folder
(runs/<UTC timestamp>/, or $EDT_RUNS_DIR/<timestamp>, or --out): config.json (the resolved
configuration), bus.log (candump format), truth.npz, the processes' stats and logs,
summary.json and the Rerun recording.

Time modes (--speed): lockstep = the plant waits for the command of step k before step k+1
(deterministic, as fast as the loop allows); 1 = real time (1 Hz); N = N x real time, paced.
Configuration precedence: CLI flag > environment (EDT_SPEED, EDT_DURATION_S, EDT_CONTROL_MODE,
EDT_SEED) > scenario TOML > built-in defaults. See docs/operator.md.

examples:
  edt-bench run --speed lockstep --duration 600 --json
  edt-bench run --scenario active --rerun save:/tmp/active.rrd
  edt-bench run --speed 1 --duration 30 -i udp_host -c 239.255.10.20 --json
  edt-bench run --scenario watchdog --json       (fault injection: edt-fsw killed at t = 20 s)
  edt-bench run --fsw '.build/edt-fsw-c -i {interface} -c {channel} --key-file {key_file}'
  edt-bench run --fsw external --key-file board.key -i socketcan -c can0 --fsw-wait 300

The flight software under test (--fsw, docs/icd.md): edt-fsw (default), any command line CMD
(split with shlex, never run through a shell; {interface} {channel} {port} {key_file}
{run_dir} {step_s} replaced and exported as EDT_BUS_INTERFACE, EDT_BUS_CHANNEL, EDT_BUS_PORT,
EDT_KEY_FILE, EDT_RUN_DIR, EDT_STEP_S; the scenario's [fsw] settings are in {run_dir}/fsw.toml, to use or
ignore), or external (nothing started: the plant waits --fsw-wait s for the first
authenticated answer of a flight software you run, keyed with --key-file). The summary's
not_applicable lists the figures that need frames the flight software did not send.

Each run makes a fresh key for the authenticated EDT_SWITCH_CMD and hands it to both processes
(a 0600 file, removed at the end), unless --key-file names one. The summary's bus_integrity counts what the bench's nodes
and the passive recorder refused: frames no bench node sent, implausible frames, bad MACs,
counter anomalies, lost frames. The summary's faults says how each injected fault was met
(--fault, the scenario's [faults]; docs/faults.md).

Exit codes: 0 the run completed and the bus carried only the bench's own, plausible frames;
1 a process crashed, the run hung or the flight software never answered step 0 (the summary
says which, with the last lines of its log, or what the plant heard instead: startup_error);
2 bad input; 3 the run completed but the bus carried foreign, implausible or forged (bad MAC)
frames (summary "ok": false, see "bus_integrity"); 4 the run completed but an injected fault
missed its catalogued bound ("faults": "passed": false) or the run folder did not take every
record ("not_recorded"); 5 the run completed and nothing forged or implausible was seen, but an
observer (the recorder, the plant or edt-fsw) lost frames from its full receive queue, so the
recording and the verdict cover less than the whole bus ("bus_integrity":
"recording_incomplete"; the frames it could not judge are "unjudged_after_loss", never counted
as forged): an overloaded machine, not an attack; 130 interrupted (the summary is still
written). The summary's "verdict" names the case: ok, not_completed, fault_bound_missed,
bus_not_clean, recording_incomplete or interrupted.
"""
from __future__ import annotations

import json
import sys

from bench.errors import BenchError
from bench.loop.results.verdict import (EXIT_BUS_NOT_CLEAN, EXIT_FAULT_BOUND,  # noqa: F401 (re-exported)
                                EXIT_RECORDING_INCOMPLETE, VERDICT_EXIT, exit_code, verdict)

HELP = ("closed loop: plant <-> CAN <-> flight software (edt-fsw or --fsw CMD), recorded, with "
        "the Rerun view and a summary")


def add_arguments(parser) -> None:
    from bench.loop.fsw_command import add_fsw_arguments
    from protocols.bus import add_bus_arguments

    from bench import options as opt

    add_bus_arguments(parser)
    add_fsw_arguments(parser)
    opt.add_loop_arguments(parser)
    parser.add_argument("--control", choices=("passive", "active", "open"),
                        help="flight-software switch mode (default passive; scenario "
                        "[control] mode)")
    opt.add_seed_argument(parser, "the sensor noise", shown="the scenario's [sensors] seed, 1")
    parser.add_argument("--fault", action="append", default=[], metavar="NAME[@T_S][:DURATION_S]",
                        help="inject a fault of the catalogue (edt-bench faults lists them) at "
                        "T_S s of sim time for DURATION_S s, both optional (the catalogue's "
                        "defaults); repeatable, added to the scenario's [faults]; the summary's "
                        "faults says how each was met")
    parser.add_argument("--rerun", metavar="MODE",
                        help="live view: spawn (viewer on this desktop), serve[:ADDR] (web "
                        "viewer, bound to 127.0.0.1 unless ADDR is given; prints the URL), "
                        "save[:FILE.rrd], off. Every mode but off saves run.rrd in the run "
                        "folder. Default: spawn with a display, else save")
    parser.add_argument("--mavlink", metavar="off|ADDR:PORT",
                        help="MAVLink 2 ground link: telemetry, parameters and the switch "
                        "override, sent to ADDR:PORT, replies read on the same socket "
                        "(default 127.0.0.1:14550, env EDT_MAVLINK; a non-loopback ADDR "
                        "binds all interfaces and prints a warning)")
    parser.add_argument("--mavlink-key", metavar="FILE",
                        help="MAVLink signing key (64 hex digits = 32 bytes, mode 0600; env "
                        "EDT_MAVLINK_KEY): telemetry signed, only commands signed with it "
                        "accepted. Without a key no command is accepted")
    opt.add_out_argument(parser, "the run's files (config.json, bus.log, summary.json ...)",
                         shown="runs/<UTC timestamp>, or under "
                         "$EDT_RUNS_DIR")
    opt.add_json_argument(parser, "the summary")


def _fmt(v, fmt="{:.3g}") -> str:
    return "n/a" if v is None else fmt.format(v)


def _human(s: dict) -> str:
    """The summary as the operator reads it: the run's figures, then what went wrong."""
    f = _fmt
    lat, late = s.get("latency_ms", {}), s.get("lateness_ms", {})
    ee = s.get("estimate_error", {})
    lines = [
        f"run folder        {s.get('run_folder')}",
        f"flight software   {(s.get('flight_software') or {}).get('fsw', 'edt-fsw')}",
        f"bus               {s.get('bus', {}).get('why')}",
        f"sim / wall        {f(s.get('sim_time_s'))} s / {f(s.get('wall_s'))} s "
        f"(speed {s.get('speed')})",
        f"max |alpha|, |beta|  {f(s.get('max_abs_alpha_deg'))} deg, "
        f"{f(s.get('max_abs_beta_deg'))} deg",
        "estimate error    " + ", ".join(
            f"{k} not applicable" if not isinstance(ee.get(k), dict) else
            f"{k} {f(ee[k].get('mean'))} ± {f(ee[k].get('sigma'))}"
            for k in ("alpha", "beta", "alpha_rate", "beta_rate")) + " (deg, deg/s)",
        f"switch open       {f(s.get('switch_open_fraction'))} of the time; watchdog trips "
        f"{s.get('watchdog_trips')}",
        f"altitude lost     {f(s.get('altitude_lost_m'))} m",
        f"latency ms        p50 {f(lat.get('p50'))} p99 {f(lat.get('p99'))} "
        f"max {f(lat.get('max'))}; lateness p99 {f(late.get('p99'))}; "
        f"deadline misses {s.get('deadline_misses')}",
    ]
    gate = s.get("recorder_gate")
    if gate and gate.get("waits"):
        lines.append(f"recorder gate     the plant waited {gate['waits']} times for the recorder, "
                     f"{f(gate.get('wait_s'))} s (max {f(gate.get('max_wait_s'))} s)")
    return "\n".join(lines + _integrity_lines(s) + _problem_lines(s))


def _integrity_lines(s: dict) -> list[str]:
    """The bus-integrity lines of :func:`_human` (none without a bus_integrity record)."""
    bi = s.get("bus_integrity") or {}
    if not bi:
        return []
    totals = ", ".join(f"{k} {(bi.get(k) or {}).get('total', 0)}" for k in
                       ("foreign_frames", "implausible", "bad_mac", "counter_anomalies",
                        "lost_frames", "unjudged_after_loss"))
    lines = [f"bus integrity     {'clean' if bi.get('clean') else 'NOT CLEAN'}: {totals}"]
    if bi.get("recording_incomplete"):
        drops = ", ".join(f"{k} {v}" for k, v in (bi.get("os_drops") or {}).items() if v)
        lines.append(f"RECORDING INCOMPLETE  an observer lost frames from its full receive "
                     f"queue (os_drops: {drops or 'none'}): not an attack; the machine "
                     f"was too loaded for it")
    return lines


def _problem_lines(s: dict) -> list[str]:
    """What :func:`_human` adds after the figures: figures not applicable, a failed start-up,
    the faults' outcomes, what was not recorded, a crash, and where the Rerun view is."""
    lines = []
    if s.get("not_applicable"):
        by_why: dict = {}
        for k, why in s["not_applicable"].items():
            by_why.setdefault(why, []).append(k)
        lines.append("not applicable    " + "; ".join(f"{', '.join(ks)} ({why})"
                                                      for why, ks in by_why.items()))
    if s.get("startup_error"):
        lines.append(f"START-UP FAILED   {s['startup_error']}")
    for fl in s.get("faults") or []:
        lines.append(f"fault {fl['name']:<17} at {_fmt(fl.get('at_s'), '{:g}')} s: "
                     f"{'met its bound' if fl['passed'] else 'FAILED: ' + '; '.join(fl['failures'])}")
    if s.get("not_recorded"):
        lines.append("NOT RECORDED      " + "; ".join(f"{k}: {v}"
                                                      for k, v in s["not_recorded"].items()))
    if s.get("crash"):
        c = s["crash"]
        lines.append(f"CRASH             {c.get('command') or c['process']} exit code {c['exit_code']}:\n"
                     f"{c.get('stderr_tail', '')}")
    if s.get("rerun") and s["rerun"].get("open_with"):
        lines.append(f"Rerun             {s['rerun']['open_with']}"
                     + (f"  (web: {s['rerun']['web_view_with']})"
                        if s["rerun"].get("web_view_with") else ""))
    return lines


def run(args) -> int:
    from bench.loop import scenario as sc
    from bench.loop.fsw_command import from_args
    from bench.loop.supervisor import Supervisor, runs_dir

    fsw = from_args(args)
    cfg = sc.resolve(args.scenario, cli={"run.speed": args.speed,
                                         "run.duration_s": args.duration,
                                         "control.mode": args.control,
                                         "sensors.seed": args.seed,
                                         "run.startup_timeout_s": fsw.wait_s,
                                         "run.rt_priority": args.rt_priority},
                     faults=args.fault)
    out = runs_dir(args.out)
    import os
    rerun_mode = args.rerun or os.environ.get("EDT_RERUN") or None
    sup = Supervisor(cfg, args, out, rerun_mode=rerun_mode, mavlink=ground_link(args), fsw=fsw)
    summary = sup.run()
    if args.json:
        print(json.dumps(summary))
    else:
        print(_human(summary))
    if not summary.get("interrupted"):
        sup.view.serve_until_interrupted()  # serve: the operator may still be watching
    return exit_code(summary)


def ground_link(args):
    """``--mavlink``/``--mavlink-key`` (else their environment) resolved for the supervisor:
    ``(host, port, key)`` or None when off (:func:`bench.loop.ground.mavlink_link.resolve`); bad
    input is a BenchError. ``make demo`` resolves them here too."""
    from bench.loop.ground.mavlink_link import resolve as resolve_mavlink
    try:
        return resolve_mavlink(args.mavlink, args.mavlink_key)
    except ValueError as exc:
        raise BenchError(str(exc)) from None


if __name__ == "__main__":
    from bench.cli import run_standalone as _main
    sys.exit(_main(sys.modules[__name__], "edt-bench run"))
