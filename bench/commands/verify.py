"""Conformance campaign: does a flight software meet the bench's interface (docs/icd.md)?

Runs the flight software under test (--fsw, as for edt-bench run) through closed-loop
sessions on the bench bus and judges it against each requirement of the campaign: timing,
estimation (CONVERGED honest, the paper's Table 1), the Sec. V control law and the ground
override, security (forged and replayed commands and clocks, the run's key) and faults (a
silent TAM, the bus down, a restart). Every figure comes from what the bench observes on the
bus and in the plant, never from the flight software's own reports. --list shows the
requirements; docs/verify.md explains each.

Sessions (each only when a selected requirement needs it, only as long as it needs):
  lockstep  400 s lock-step   the step protocol, start-up, the key, CONVERGED, forged clocks
  ground    185 s at 5 x      the ground override and MODE, forged / replayed GND_CMD
  realtime   60 s at 1 Hz     the deadline and the jitter in real time
  table1   1000 s lock-step   the estimate's Table 1 statistics
  active    700 s at 5 x      the Sec. V law; a silent TAM, the bus down, a restart
(the scripted sessions are paced: in lock-step a fast flight software outruns the bench's
fault and ground clocks). bus_down needs root or a network namespace of the bench's own
(tools/netns_run.sh edt-bench verify ...): elsewhere FLT-03 is not measured. With --fsw
external, (re)start your flight software when each session says so (each plant starts at
step 0 again, which a flight software that answered later steps must refuse as a replay);
FLT-04 (a restart) is not measured. With --jobs N (udp_host) up to N sessions run at once,
each on a group and port of its own and, as root, in a network namespace of its own (so
bus_down reaches only its session, and FLT-03 is measured without tools/netns_run.sh).

A requirement that needs a frame the flight software does not send (the estimates and
FSW_HEALTH are optional) is not applicable: reported as skipped, never as passed.

Output: a summary table on stdout (--json: one JSON object instead), progress on stderr,
the JUnit XML (--junit FILE: one testcase per requirement, the requirement ID, the measured
value and the bound as properties), and every session's run folder under --out.

examples:
  edt-bench verify --list
  edt-bench verify --junit verify.xml            (edt-fsw, the bench's own)
  edt-bench verify --jobs 2 --junit verify.xml   (2 sessions at a time: ~150 s, not ~250 s)
  edt-bench verify --fsw '.build/edt-fsw-c -i {interface} -c {channel} --key-file {key_file}'
                   -i udp_host --junit c.xml
  edt-bench verify --fsw 'python3 my_fsw.py' --only TIM,SEC-01 --json

Exit codes: 0 every selected requirement passed; 1 a requirement failed or could not be
measured; 2 bad input; 3 none failed but some were not applicable (select the applicable
ones with --only to judge only those); 130 interrupted.
"""
from __future__ import annotations

import json
import sys

from bench.errors import BenchError

HELP = "conformance campaign of a flight software against docs/icd.md, JUnit XML verdict"
EXIT_FAILED = 1
EXIT_NOT_APPLICABLE = 3


def add_arguments(parser) -> None:
    from protocols.bus import add_bus_arguments

    from bench import options as opt
    from bench.loop.fsw_command import add_fsw_arguments

    add_bus_arguments(parser)
    add_fsw_arguments(parser)
    parser.add_argument("--list", action="store_true",
                        help="list the requirements (ID, title, bound, ICD section, text, how "
                        "measured) and exit")
    parser.add_argument("--only", metavar="IDS",
                        help="comma-separated requirement IDs or groups (TIM, EST, LAW, SEC, "
                        "FLT) to run; only the sessions they need are run, as short as they "
                        "allow")
    parser.add_argument("--junit", metavar="FILE", help="write the JUnit XML verdict here")
    parser.add_argument("--jobs", "-j", type=int, default=1, metavar="N",
                        help="run up to N sessions side by side, longest first (default 1, "
                        "one after the other): a whole campaign takes about as long as its "
                        "longest session, 'active' (~140 s) instead of ~250 s. udp_host only; "
                        "as root each session in a network namespace of its own; not with "
                        "--fsw external")
    parser.add_argument("--rt-priority", type=int, default=0, metavar="N",
                        help="every session's plant loop and flight software under SCHED_FIFO "
                        "priority N (1-98; edt-bench run --rt-priority; needs root or "
                        "CAP_SYS_NICE; default 0, the normal scheduler)")
    opt.add_out_argument(parser, "the campaign's run folders, one per session",
                         shown="runs/verify-<UTC timestamp>, or under $EDT_RUNS_DIR")
    opt.add_json_argument(parser, "the verdict")


def run(args) -> int:
    from bench.verify import report
    from bench.verify.requirements import select

    try:
        reqs = select(args.only)
    except ValueError as exc:
        raise BenchError(str(exc)) from None
    if args.list:
        if args.json:
            print(json.dumps([{"id": r.id, "title": r.title, "text": r.text,
                               "icd": r.icd_section, "method": r.method, "bound": r.bound,
                               "limit": r.limit, "compare": r.compare, "unit": r.unit,
                               "sessions": list(r.sessions), "needs": list(r.needs)}
                              for r in reqs]))
        else:
            print(report.listing(reqs))
        return 0
    from bench.verify.campaign import run_campaign

    result = run_campaign(reqs, args)
    if args.json:
        print(json.dumps(result.to_json()))
    else:
        print(report.table(result.outcomes))
        print(f"campaign folder {result.out}; wall {result.wall_s:.0f} s"
              + (f"; JUnit {result.junit}" if result.junit else ""))
    return exit_code(result.outcomes)


def exit_code(outcomes) -> int:
    """0 all passed, 1 a failure or an unmeasured one, 3 only not-applicable ones short."""
    if all(o.status == "passed" for o in outcomes):
        return 0
    if any(o.status in ("failed", "error") for o in outcomes):
        return EXIT_FAILED
    return EXIT_NOT_APPLICABLE


if __name__ == "__main__":
    from bench.cli import run_standalone as _main
    sys.exit(_main(sys.modules[__name__], "edt-bench verify"))
