"""``make demo``'s scenario N times: the surprises each run showed (issue 23).

Each run is what ``make demo`` runs (``python -m bench.demo``: the ``demo`` scenario, 3000 s
of simulated time at 60x, edt-fsw killed at 2200 s and a new one 30 s later), on a host-only
bus of its own (others' runs would cross-talk on the default group), with the ground link on
(a MAVLink port of its own) and the recording saved (``--rerun save``, what ``make demo``
does on a host without a display). Per run it prints the unplanned events
(:func:`bench.loop.results.unplanned.unplanned`: silences and switch-watchdog trips that no injected
fault explains) and the deadline misses outside planned silences, beside the run's totals and
the machine's load; at the end the counts over the runs (min / median / max).

A run's wall time is ~50 s at 60x plus each edt-fsw's start-up (a cold numba cache compiles
for minutes: warm it with one run first). ``--speed`` and ``--duration`` shorten a run; the
fault stays at the scenario's 2200 s unless ``--fault-at`` moves it (a copy of demo.toml with
the kill moved, in the output folder).

usage:
  python -m bench.perf.demo_repeat                       # 10 runs, as make demo
  python -m bench.perf.demo_repeat -n 2 --speed 120 --json
  python -m bench.perf.demo_repeat -n 3 --rerun off --mavlink off   # the same without them
  python -m bench.perf.demo_repeat -n 2 --speed 10 --duration 600 --fault-at 200   # loaded host

Exit code: 0 when every run completed without an unplanned event, 1 otherwise, 2 bad input.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def scenario_file(base: Path, args) -> Path | None:
    """The demo scenario with its kill moved to ``--fault-at`` (None: the demo's own)."""
    if args.fault_at is None:
        return None
    text = (ROOT / "bench" / "scenarios" / "demo.toml").read_text()
    moved = re.sub(r'^fsw_crash_restart = "[0-9.]+:', f'fsw_crash_restart = "{args.fault_at:g}:',
                   text, count=1, flags=re.M)
    if moved == text:
        raise SystemExit("error: bench/scenarios/demo.toml has no fsw_crash_restart to move")
    path = base / "demo_scenario.toml"
    path.write_text(moved)
    return path


def demo_command(out: Path, args, scenario: Path | None = None) -> list[str]:
    """The ``python -m bench.demo`` command line of one run."""
    from bench.perf.loop_latency import unique_bus

    mav = args.mavlink if args.mavlink != "on" else f"127.0.0.1:{_free_udp_port()}"
    cmd = [sys.executable, "-m", "bench.demo", "--json", "--out", str(out), "--rerun",
           args.rerun, "--mavlink", mav, *unique_bus()]
    if scenario is not None:
        cmd += ["--scenario", str(scenario)]
    if args.speed:
        cmd += ["--speed", f"{args.speed:g}"]
    if args.duration:
        cmd += ["--duration", f"{args.duration:g}"]
    return cmd


def one_run(i: int, base: Path, args) -> dict:
    """Run the demo once; its figures (or why it failed)."""
    from bench.loop.results.unplanned import of_run

    out = base / f"run{i:02d}"
    load = os.getloadavg()[0]
    t0 = time.monotonic()
    res = subprocess.run(demo_command(out, args, scenario_file(base, args)),
                         capture_output=True, text=True, cwd=ROOT,
                         stdin=subprocess.DEVNULL, timeout=args.timeout)
    wall = time.monotonic() - t0
    row = {"run": i, "folder": str(out), "exit_code": res.returncode, "wall_s": round(wall, 1),
           "load_before": round(load, 1), "load_after": round(os.getloadavg()[0], 1)}
    try:
        summary = json.loads((out / "summary.json").read_text())
        found = of_run(out)
    except (OSError, ValueError) as exc:
        row["error"] = f"no summary ({exc}); stderr: {res.stderr[-500:]}"
        return row
    row.update(completed=summary.get("completed"), ok=summary.get("ok"),
               unplanned=[f"t = {t:.0f} s: {text}" for t, text in found["events"]],
               n_unplanned=len(found["events"]),
               misses_outside=found["deadline_misses"],
               misses_total=summary.get("deadline_misses"),
               watchdog_trips=summary.get("watchdog_trips"),
               planned_silences=[(s["from_s"], s.get("to_s"))
                                 for s in found["planned_silences"]])
    return row


def _line(r: dict) -> str:
    if "error" in r:
        return f"run {r['run']}: ERROR {r['error']}"
    head = (f"run {r['run']}: {r['n_unplanned']} unplanned events, "
            f"{r['misses_outside']} deadline misses outside planned silences "
            f"({r['misses_total']} in all, {r['watchdog_trips']} watchdog trips), "
            f"planned silences {r['planned_silences']}, completed {r['completed']}, "
            f"wall {r['wall_s']} s, load {r['load_before']} -> {r['load_after']}")
    return "\n".join([head] + [f"    {e}" for e in r["unplanned"]])


def _spread(values: list) -> str:
    if not values:
        return "n/a"
    return f"min {min(values)} / median {statistics.median(values):g} / max {max(values)}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.perf.demo_repeat",
                                 description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog=__doc__.split("usage:")[1].split("Exit code")[0])
    ap.add_argument("-n", "--runs", type=int, default=10, help="how many runs (default 10)")
    ap.add_argument("--speed", type=float, help="N x real time (default: the demo's 60)")
    ap.add_argument("--duration", type=float, metavar="S", help="sim seconds (default 3000)")
    ap.add_argument("--fault-at", type=float, metavar="S",
                    help="move the demo's fsw_crash_restart to S s (still 30 s down); with a "
                    "--duration shorter than the demo's 2200 s")
    ap.add_argument("--rerun", default="save", help="the demo's --rerun (default save)")
    ap.add_argument("--mavlink", default="on",
                    help="on (a free local port, default), off, or ADDR:PORT")
    ap.add_argument("--out", metavar="DIR", help="where the run folders go (default: a "
                    "temporary folder, kept)")
    ap.add_argument("--timeout", type=float, default=1800.0, help="per run [s wall]")
    ap.add_argument("--json", action="store_true", help="one JSON object at the end")
    args = ap.parse_args(argv)
    if args.runs < 1 or (args.speed is not None and not args.speed > 0):
        print("error: --runs must be >= 1 and --speed > 0", file=sys.stderr)
        return 2
    base = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="edt-demo-repeat-"))
    base.mkdir(parents=True, exist_ok=True)
    print(f"demo_repeat: {args.runs} runs of make demo's scenario (speed "
          f"{args.speed or 60:g}, rerun {args.rerun}, ground link {args.mavlink}) in {base}",
          file=sys.stderr, flush=True)
    rows = []
    for i in range(args.runs):
        try:
            rows.append(one_run(i, base, args))
        except subprocess.TimeoutExpired:
            rows.append({"run": i, "error": f"timed out after {args.timeout:g} s"})
        print(_line(rows[-1]), file=sys.stderr if args.json else sys.stdout, flush=True)
    good = [r for r in rows if "error" not in r]
    total = {"runs": len(rows), "failed": len(rows) - len(good),
             "unplanned": _spread([r["n_unplanned"] for r in good]),
             "misses_outside_planned": _spread([r["misses_outside"] for r in good]),
             "runs_with_unplanned": sum(1 for r in good if r["n_unplanned"])}
    if args.json:
        print(json.dumps({"runs": rows, "total": total}))
    else:
        print(f"over {total['runs']} runs ({total['failed']} failed): unplanned events "
              f"{total['unplanned']}; deadline misses outside planned silences "
              f"{total['misses_outside_planned']}; runs with an unplanned event "
              f"{total['runs_with_unplanned']}")
    clean = not total["failed"] and not total["runs_with_unplanned"] and \
        all(r.get("completed") for r in good)
    return 0 if clean else 1


if __name__ == "__main__":
    sys.exit(main())
