"""Lock-step throughput and latency, the fast paths against the reference paths, in one run.

Runs ``edt-bench run --speed lockstep`` ``--repeats`` times in each of two modes, alternated
(reference, fast, reference, fast, ...) so that both see the same machine:

* ``reference``: ``EDT_PERF_REFERENCE=1`` (:mod:`protocols.fastpath`) in the processes'
  environment: cantools encode/decode, ``hmac.new`` per MAC, edt-fsw's checkpoint written
  (``fsync``) inside the cycle -- the code paths as they were before issue 21;
* ``fast``: the default paths (what every run uses).

Both modes authenticate and verify every frame the same way (the fast paths are tested byte
for byte against the reference ones). Printed per mode: min and median over the repeats of
``sim_per_wall`` (simulated seconds per wall second of the loop), ms per step, the loop's
latency p50/p99 and its maximum over every run (TAM emitted -> command applied), the
emission lateness p99 and maximum (paced runs), and the CPU time a step costs all the
processes together (supervisor with its recorder and ground link, plant, edt-fsw: user +
system, from ``getrusage(RUSAGE_CHILDREN)``; each repeat also runs ``--short-s`` to subtract
the start-up: ``(cpu(long) - cpu(short)) / (steps(long) - steps(short))``, after one untimed
short run per mode has filled the caches); then the ratio
fast / reference of the medians. On a machine shared with other work the wall figures follow
its load; the CPU per step much less so. Compare the two modes of one invocation, not figures
of different invocations.

usage:
  python -m bench.perf.lockstep_speed                      # 3600 s, 3 repeats per mode
  python -m bench.perf.lockstep_speed --duration 600 --repeats 2 --json
  python -m bench.perf.lockstep_speed --speed 1 --duration 120 --short-s 10   # 1 Hz latency
  python -m bench.perf.lockstep_speed --speed 1 --duration 600 --short-s 10 --repeats 1 \\
      --modes fast                      # issue 21's 10-minute 1 Hz run, the default paths only
  python -m bench.perf.lockstep_speed --batch --fsw '.build/edt-fsw-c -i {interface} \\
      -c {channel} --bus-kwargs port={port} --key-file {key_file}'
  python -m bench.perf.lockstep_speed --speed 1 --duration 600 --short-s 10 --repeats 1 \\
      --modes fast --rt-priority 10     # the same under SCHED_FIFO 10 (root)
"""
from __future__ import annotations

import json
import os
import resource
import statistics
import sys
import tempfile
from pathlib import Path

from bench.perf.latency_breakdown import breakdown, percentiles
from bench.perf.loop_latency import (add_run_arguments, lockstep_parser, run_bench, run_flags,
                                     unique_bus)
from protocols.fastpath import ENV

MODES = ("reference", "fast")


def _children_cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def _run(mode: str, args, out: Path, duration: float) -> tuple[dict, float]:
    """The summary of one run in ``mode`` and the CPU seconds it cost."""
    old = os.environ.get(ENV)
    try:
        if mode == "reference":
            os.environ[ENV] = "1"
        else:
            os.environ.pop(ENV, None)
        extra = ["--scenario", args.scenario, "--speed", args.speed,
                 "--duration", f"{duration:g}", *run_flags(args)]
        cpu0 = _children_cpu_s()
        s = run_bench(extra, out, unique_bus(args.batch))
        cpu = _children_cpu_s() - cpu0
    finally:
        if old is None:
            os.environ.pop(ENV, None)
        else:
            os.environ[ENV] = old
    if not s.get("ok") or not s.get("completed"):
        raise SystemExit(f"error: the {mode} run did not complete cleanly ({out})")
    return s, cpu


def _one(mode: str, args, out: Path) -> tuple[dict, dict | None]:
    """One repeat's figures, and a paced run's latency segments per step (else None)."""
    short, cpu_short = _run(mode, args, out.with_name(out.name + "_short"), args.short_s)
    s, cpu = _run(mode, args, out, args.duration)
    segments = breakdown(out)["segments"] if args.speed != "lockstep" else None
    return {"sim_per_wall": s["sim_per_wall"], "ms_per_step": 1e3 * s["loop_wall_s"] / s["steps"],
            "cpu_ms_per_step": 1e3 * (cpu - cpu_short) / max(s["steps"] - short["steps"], 1),
            "latency_p50_ms": s["latency_ms"]["p50"], "latency_p99_ms": s["latency_ms"]["p99"],
            "latency_max_ms": s["latency_ms"]["max"],
            "lateness_p99_ms": (s.get("lateness_ms") or {}).get("p99") or 0.0,
            "lateness_max_ms": (s.get("lateness_ms") or {}).get("max") or 0.0,
            "deadline_misses": s["deadline_misses"], "lockstep_timeouts": s["lockstep_timeouts"]}, \
        segments


def measure(args) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="lockstep_speed_"))
    modes = MODES if args.modes == "both" else (args.modes,)
    runs: dict[str, list[dict]] = {m: [] for m in modes}
    pooled: dict[str, dict[str, list]] = {m: {} for m in modes}   # paced: segments per step
    # one untimed short run per mode first: what a mode's first run loads or compiles into a
    # cache (numba's, the kernels' own) must not fall into its first timed short run, whose
    # CPU is subtracted (it made the reference mode's CPU per step come out negative)
    for mode in modes:
        _run(mode, args, tmp / f"{mode}_warmup", args.short_s)
    for k in range(args.repeats):
        for mode in modes:
            r, segments = _one(mode, args, tmp / f"{mode}{k}")
            runs[mode].append(r)
            for name, v in (segments or {}).items():
                pooled[mode].setdefault(name, []).extend(v)
            print(f"  {mode:<9} run {k + 1}: {r['sim_per_wall']:7.0f}x  {r['ms_per_step']:6.3f} "
                  f"ms/step  CPU {r['cpu_ms_per_step']:6.3f} ms/step  latency p50 "
                  f"{r['latency_p50_ms']:.3f} ms", file=sys.stderr)
    out = {"duration_s": args.duration, "repeats": args.repeats, "modes": {},
           "load_avg_1min": os.getloadavg()[0], "cores": os.cpu_count()}
    for mode, rs in runs.items():
        out["modes"][mode] = {k: {"min": min(r[k] for r in rs),
                                  "median": statistics.median(r[k] for r in rs),
                                  "max": max(r[k] for r in rs)}
                              for k in rs[0]}
        if pooled[mode]:       # every repeat's steps pooled (bench.perf.latency_breakdown)
            out["modes"][mode]["segments_ms"] = {name: percentiles(v)
                                                 for name, v in pooled[mode].items()}
    if len(modes) == 2:
        f, r = out["modes"]["fast"], out["modes"]["reference"]
        out["ratio_fast_to_reference"] = {
            k: f[k]["median"] / r[k]["median"]
            for k in ("sim_per_wall", "ms_per_step", "cpu_ms_per_step", "latency_p50_ms")}
    return out


def main(argv=None) -> int:
    ap = lockstep_parser("lockstep_speed", __doc__, 3600.0, "per run")
    ap.add_argument("--repeats", type=int, default=3, help="runs per mode (default 3)")
    ap.add_argument("--modes", choices=("both", "fast", "reference"), default="both",
                    help="both (default: the ratio fast / reference of one invocation), or one "
                    "mode alone (e.g. a 10-minute 1 Hz latency run of the default paths)")
    ap.add_argument("--short-s", type=float, default=60.0,
                    help="simulated seconds of the start-up run of each repeat (default 60)")
    ap.add_argument("--speed", default="lockstep", metavar="lockstep|N",
                    help="edt-bench run --speed (default lockstep; 1: the 1 Hz real-time loop, "
                    "for its latency and lateness, e.g. --speed 1 --duration 120 --short-s 10; "
                    "paced, the CPU column is the loops' wall-clock polling, not a step's cost)")
    add_run_arguments(ap)
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = ap.parse_args(argv)
    if args.repeats < 1 or not 0 < args.short_s < args.duration:
        print("error: --repeats must be >= 1 and 0 < --short-s < --duration", file=sys.stderr)
        return 2
    res = measure(args)
    if args.json:
        print(json.dumps(res))
        return 0
    rt = f", --rt-priority {args.rt_priority}" if args.rt_priority else ""
    print(f"--speed {args.speed}{rt}, {args.duration:g} s '{args.scenario}', {args.repeats} runs "
          f"per mode alternated; host {res['cores']} cores, load {res['load_avg_1min']:.2f} "
          f"(shared)")
    print(f"  {'mode':<10} {'sim_per_wall min/med':>22} {'ms/step min/med':>18} "
          f"{'CPU ms/step min/med':>20} {'latency p50 min/med ms':>24} {'p99 med':>8} "
          f"{'max max':>8} {'lateness p99 med':>17} {'max max':>8}")
    for mode, m in res["modes"].items():
        print(f"  {mode:<10} {m['sim_per_wall']['min']:10.0f} /{m['sim_per_wall']['median']:8.0f}x "
              f"{m['ms_per_step']['min']:8.3f} /{m['ms_per_step']['median']:7.3f} "
              f"{m['cpu_ms_per_step']['min']:10.3f} /{m['cpu_ms_per_step']['median']:7.3f} "
              f"{m['latency_p50_ms']['min']:11.3f} /{m['latency_p50_ms']['median']:9.3f} "
              f"{m['latency_p99_ms']['median']:8.3f} {m['latency_max_ms']['max']:8.3f} "
              f"{m['lateness_p99_ms']['median']:17.3f} {m['lateness_max_ms']['max']:8.3f}")
    for mode, m in res["modes"].items():
        if "segments_ms" in m:
            print(f"  {mode}: where the latency goes, every run's steps pooled "
                  f"(python -m bench.perf.latency_breakdown): " + "; ".join(
                      f"{name} p50 {p['p50']:.3f} p99 {p['p99']:.3f} max {p['max']:.3f}"
                      for name, p in m["segments_ms"].items() if p["n"]) + " ms")
    q = res.get("ratio_fast_to_reference")
    if q is None:
        return 0
    print(f"  fast / reference (medians): sim_per_wall x{q['sim_per_wall']:.2f}, ms/step "
          f"x{q['ms_per_step']:.2f}, CPU/step x{q['cpu_ms_per_step']:.2f}, latency p50 "
          f"x{q['latency_p50_ms']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
