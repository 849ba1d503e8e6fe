"""``make demo``: a one-minute story of the closed loop, on the dashboard and in plain words.

Runs the ``demo`` scenario (bench/scenarios/demo.toml) like ``edt-bench run``: the plant and
edt-fsw as two processes on the bench bus (vcan0 if present, else the host-only udp_host),
3000 s of simulated time at 60x real time. What happens, each step visible on the dashboard:

1. cold start: edt-fsw acquires the libration from a large initial angle (alpha 15 deg,
   beta 20 deg) and declares CONVERGED at ~260 s of sim time (~4 s of wall), when its 2-sigma
   band is inside 0.3 deg / 0.01 deg/s: from this start, the ascending node, the Cramer-Rao
   floor of the two TAMs allows no sooner (docs/estimator.md 5.3);
2. the Sec. V law opens the circuit while the ED torque pumps the libration and closes it when
   the torque damps it (the sign of the ED power turns with the libration phase);
3. a fault (``fsw_crash_restart``): edt-fsw is killed at t = 2200 s; the switch unit's
   watchdog falls back to closed; 30 s later a new edt-fsw starts, resumes from the old one's
   checkpoint (the NVM warm restart; from scratch without one), and the law is back in
   command.

While it runs, one line per event (:mod:`bench.loop.results.narrator`, from the frames on the bus);
at the end the run's summary and the story again, from the plant's record of the bus
(:mod:`bench.loop.results.story`): converged at, law opened/closed at, edt-fsw killed/restarted at,
re-converged and recovered at, bus integrity, ok.

The Rerun view is spawned on a desktop; with no display the recording is saved into the run
folder and the command says how to open it. ``--rerun off`` for CI, ``--rerun serve`` for the
web viewer. Every ``edt-bench run`` flag works (``--speed lockstep`` runs it as fast as the
loop allows; ``--json`` prints the summary as JSON instead).

If the plant or the flight software is missing from this checkout, it falls back to the
plant-less TAM frame stream (``edt-bench stream-demo``) and says so.
"""
from __future__ import annotations

import importlib.util
import json
import os
import sys

HELP = "a one-minute story: cold start, the law acting, edt-fsw killed and restarted"


def _loop_available() -> bool:
    return all(importlib.util.find_spec(m) is not None
               for m in ("bench.plant.simulator", "firmware_sim.process", "protocols.codec"))


def add_arguments(parser) -> None:
    from bench.commands import run as run_cmd

    run_cmd.add_arguments(parser)
    parser.set_defaults(scenario="demo")


def plan(cfg: dict) -> str:
    """What the run is about to show, from its resolved configuration."""
    run, c = cfg["run"], cfg["control"]
    text = (f"make demo: closed loop plant <-> CAN <-> edt-fsw, {run['duration_s']:g} s of "
            f"simulated time at speed {run['speed']}; {c['mode']} switch law (paper Sec. V, "
            f"V~ threshold {c['v_tilde_threshold']:g}, ED power threshold "
            f"{c['power_threshold_w']:g} W)")
    for f in cfg["faults"]:
        if f["name"] == "fsw_crash_restart":
            text += (f"; fault {f['name']}: edt-fsw killed at t = {f['at_s']:g} s, a new one "
                     f"{f['duration_s']:g} s later")
        else:
            text += f"; fault {f['name']} at t = {f['at_s']:g} s"
    return text + "."


def run(args) -> int:
    from bench.commands import run as run_cmd
    from bench.loop import scenario as sc
    from bench.loop.results import story
    from bench.loop.results.narrator import Narrator
    from bench.loop.supervisor import Supervisor, runs_dir

    cfg = sc.resolve(args.scenario, cli={"run.speed": args.speed,
                                         "run.duration_s": args.duration,
                                         "control.mode": args.control,
                                         "sensors.seed": args.seed},
                     faults=args.fault)
    log = (lambda m: print(m, file=sys.stderr, flush=True)) if args.json else \
        (lambda m: print(m, flush=True))
    log(plan(cfg))
    rerun_mode = args.rerun or os.environ.get("EDT_RERUN") or None
    narrator = Narrator(log=log)
    sup = Supervisor(cfg, args, runs_dir(args.out), rerun_mode=rerun_mode,
                     mavlink=run_cmd.ground_link(args), log=log, observers=(narrator,))
    summary = sup.run()
    if args.json:
        print(json.dumps(summary))
    else:
        print(run_cmd._human(summary))
        print("\nWhat happened (simulation time, from the plant's record of the bus):")
        print("\n".join("  " + line for line in story.describe(summary["story"], summary)))
    if not summary.get("interrupted"):
        sup.view.serve_until_interrupted()
    return run_cmd.exit_code(summary)      # the exit codes of edt-bench run


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not _loop_available():
        from bench.cli import main as cli_main
        print("make demo: the closed loop is not complete in this checkout; running the "
              "plant-less TAM frame stream decoded by a second process (edt-bench stream-demo).",
              flush=True)
        return cli_main(["stream-demo", "--json"])
    from bench.cli import run_standalone as standalone
    return standalone(sys.modules[__name__], "make demo", argv)


if __name__ == "__main__":
    sys.exit(main())
