"""Replay a recorded run into a flight software, and diff its answers against a golden log.

The plant's recorded frames (SIM_TIME, TAM_SC, TAM_TETHER, EDT_HK, and GND_CMD as recorded)
go to the flight software in lock-step, open loop, no plant: per step the step's frames, each
authenticated again under a fresh key (the original run's is gone), then the flight software's
EDT_SWITCH_CMD(STEP k) and the frames that follow it, then the next step. Its answers are
recorded, never applied, and compared signal by signal (EDT_SWITCH_CMD's SWITCH_CMD and
REASON, FSW_STATE_ANG, FSW_STATE_RATE, FSW_PARAMS, FSW_HEALTH) with the golden log, or with
the run's own recorded answers when no --golden is given. Where the recording has an outage
(no answer for 2 or more steps: the flight software was killed and restarted) the replay
stops its flight software after the last answered step and starts a new one for the first
answered step after it (edt-fsw: from the checkpoint the original's resumed from, as the run's
fsw_stats.json says). The frames the recorder refused (bus_rejected.log) are fed as they were
on the bus, never authenticated again. docs/replay.md; the replay node: docs/icd.md 14.

RUN_OR_LOG: a run folder (its bus.log, and its fsw.toml: the [fsw] table the run's edt-fsw
flew) or a candump log (a fsw.toml beside it is used the same way; .gz is read too).

Tolerance: per signal, one LSB of its DBC scale (ALPHA 1e-6 rad, NIS 0.05 ...); exact for a
discrete signal (SWITCH_CMD, REASON, MODE, GND_OVR, the flags, RESETS). --tolerance FILE.toml
overrides, in the signal's units:  [FSW_STATE_ANG]  ALPHA = 5e-6

examples:
  edt-bench replay runs/20261224T211500.000Z                   into edt-fsw, vs its own answers
  edt-bench replay RUN --golden hil_tests/data/replay/demo_600/golden.log.gz --json
  edt-bench replay hil_tests/data/replay/demo_600/golden.log.gz \\
      --golden hil_tests/data/replay/demo_600/golden.log.gz      a golden log replays itself
  edt-bench replay RUN --fsw '.build/edt-fsw-c -i {interface} -c {channel} --key-file {key_file}'
  edt-bench replay RUN --golden G.log.gz --update-golden           rewrite G, say what changed
  edt-bench replay RUN --out /tmp/replay1     report.json, answers.log, replay.log, fsw files

Bus: -i/-c as everywhere; by default a host-only udp_host group of the replay's own (never the
bench's default group, so a replay cannot disturb a live run); with --fsw external the bus as
resolved (your flight software must be on it, with the key of --key-file).

Exit codes: 0 every output within tolerance, no frame missing or extra (with --update-golden:
the golden log was written); 1 outside tolerance, frames missing or extra, or an answer that
did not authenticate (the report names each signal and its first diverging step); 2 bad input
(a log that is not a candump log, truncated, without SIM_TIME, whose steps jump; a bad
--tolerance file; --out not empty; a flight software that never answered).
"""
from __future__ import annotations

import json
import sys

HELP = "feed a recorded run to a flight software in lock-step and diff its answers (golden log)"


def add_arguments(parser) -> None:
    from bench.loop.fsw_command import add_fsw_arguments
    from protocols.bus import add_bus_arguments

    from bench import options as opt

    parser.add_argument("source", metavar="RUN_OR_LOG",
                        help="a run folder (bus.log, fsw.toml) or a candump log (.log, .log.gz)")
    parser.add_argument("--golden", metavar="LOG",
                        help="the golden log to compare with (default: the log's own recorded "
                        "answers)")
    parser.add_argument("--tolerance", metavar="FILE.toml",
                        help="per-signal tolerances in the signal's units ([FRAME] SIGNAL = "
                        "value); default one LSB, exact for discrete signals")
    opt.add_out_argument(parser, "the replay's folder (a new or empty one; written whole or "
                         "not at all)", shown="nothing is kept")
    parser.add_argument("--update-golden", action="store_true",
                        help="rewrite --golden LOG with this replay's answers and say what "
                        "changed (exit 0)")
    parser.add_argument("--duration", type=float, metavar="S",
                        help="replay only the first S s of simulation time (default: the whole "
                        "log)")
    parser.add_argument("--step-timeout", type=float, default=2.0, metavar="S",
                        help="wall time to wait for a step's answers [s] (default 2)")
    opt.add_json_argument(parser, "the report")
    add_fsw_arguments(parser)
    add_bus_arguments(parser)


def human(report: dict) -> str:
    from bench.replay.diff import table, verdict_lines

    r = report["replay"]
    lines = [f"replay of {report['source']}: steps {report['first_step']}..{report['last_step']} "
             f"into {report['fsw']}",
             f"  answered {r['answered']} steps, {r['unanswered']} unanswered; "
             f"{r['sim_s_per_wall_s']} sim s per wall s ({r['feed_wall_s']} s feeding, "
             f"{r['wall_s']} s in all)",
             f"  reference: {report['reference']['kind']} {report['reference']['path']}"]
    for o in report["outages"]:
        lines.append(f"  outage: answers stop after step {o['last_answered']}, a new flight "
                     f"software from step {o['restart_at']}")
    for k, v in report.get("restart_checkpoints", {}).get("original", {}).items():
        kept = report["restart_checkpoints"]["kept"].get(str(v))
        how = ("kept" if kept else "NOT seen: the replay's resumes from its last") \
            if kept is not None else "the last answered step's"
        lines.append(f"  the new flight software at step {k} resumes from the checkpoint of "
                     f"step {v}, as the original's did ({how})")
    if r["unauthenticated"]:
        lines.append(f"  answers that did not authenticate: {r['unauthenticated']}")
    lines += ["", table(report["diff"]), ""]
    verdicts = verdict_lines(report["diff"])
    if "golden_updated" in report:
        lines += golden_lines(report["golden_updated"])
    elif report["ok"]:
        lines.append("ok: every output within tolerance"
                     + (" (bit-identical)" if report["identical"] else ""))
    else:
        lines += [f"FAIL: {v}" for v in verdicts] or ["FAIL: see the counts above"]
    return "\n".join(lines)


def golden_lines(g: dict) -> list[str]:
    """What --update-golden did, and what changed against the old reference."""
    if not g["written"]:
        return [f"golden log {g['path']} NOT written: the replay was not clean (answers that "
                f"did not authenticate, or steps cut short; see above)"]
    what = ("a new file" if g["new"] else "changed" if g["changed"]
            else "unchanged (byte for byte)")
    out = [f"golden log {g['path']} written: {what}"]
    out += [f"  changed vs {g['compared_with']}: {v}" for v in g["changes"]]
    if g["changed"] and not g["new"] and not g["changes"]:
        out.append("  every output within tolerance of the old one (the bytes differ: inputs, "
                   "or values within tolerance)")
    return out


def run(args) -> int:
    from bench.loop.fsw_command import from_args
    from bench.replay.pipeline import Options, replay

    opts = Options(args.source, from_args(args), args, args.golden, args.tolerance, args.out,
                   args.update_golden, args.step_timeout,
                   args.fsw_wait if args.fsw_wait else 120.0, args.duration)
    report = replay(opts)
    if args.json:
        print(json.dumps(report))
    else:
        print(human(report))
    sys.stdout.flush()
    return int(report["exit_code"])
