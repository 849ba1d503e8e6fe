"""The C flight software against edt-fsw, measured in the same run of this benchmark.

Prints (issue 18, "Benchmarks"; issue 21's goal for the C flight software):

1. **cycle time in process**: the same synthetic cycles (:func:`bench.perf.fsw_cycle.
   synthetic_inputs`: 200 RK4 substeps + update + law each) through edt-fsw's
   ``FlightSoftware.cycle`` and through the C core's ``fsw_cycle`` (one ctypes call each,
   ``firmware_sim.c_core``), p50/p99/max and the ratio;
2. **the closed loop in lock-step**: ``edt-bench run --speed lockstep`` of the same scenario and
   duration (default ``default``, 3600 s) with ``--fsw edt-fsw`` and with ``--fsw
   '.build/edt-fsw-c ...'``: ``sim_per_wall`` (simulated s per wall s of the loop), the run's
   wall time, latency (TAM emitted -> command applied) and each flight software's own stage
   timings from its report (``compute``: SIM_TIME received -> cycle done; ``total``: -> last
   frame sent). The two runs share the host, one after the other;
3. with ``--realtime-min M``, the same at 1 Hz real time (issue 21: 10 min): latency p50 / p99
   / max, lateness, deadline misses.

usage:
  python -m bench.perf.fsw_c_cycle                       # 3000 cycles, 3600 s lock-step each
  python -m bench.perf.fsw_c_cycle --cycles 500 --lockstep-s 600 --json
  python -m bench.perf.fsw_c_cycle --cycles 0 --lockstep-s 0 --realtime-min 10
"""
from __future__ import annotations

import argparse
import ctypes
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.perf import figures
from bench.perf.fsw_cycle import synthetic_inputs
from bench.commands.run import EXIT_BUS_NOT_CLEAN
from bench.perf.loop_latency import unique_bus
from firmware_sim import c_core
from firmware_sim.config import FSWConfig
from firmware_sim.cycle import FlightSoftware

ROOT = Path(__file__).resolve().parents[2]
BINARY = ROOT / ".build" / "edt-fsw-c"
C_REPORT = "edt-fsw-c.json"


def c_command(binary: Path = BINARY) -> str:
    """The ``--fsw`` command that flies the C flight software with the run's configuration
    (the ``[fsw]`` table the supervisor writes) and its report in the run folder."""
    return (f"{binary} -i {{interface}} -c {{channel}} --key-file {{key_file}} "
            f"--config {{run_dir}}/fsw.toml --stats-file {{run_dir}}/{C_REPORT}")


def _pct_us(ns) -> dict:
    us = np.asarray(ns, float) / 1e3
    return {"p50_us": float(np.percentile(us, 50)), "p99_us": float(np.percentile(us, 99)),
            "max_us": float(us.max()), "n": int(us.size)}


def cycle_times(cycles: int) -> dict:
    """Both cores on the same inputs, each warmed up on two cycles first."""
    cfg = FSWConfig()
    inputs = synthetic_inputs(cfg, cycles)
    out = {}
    py = FlightSoftware(cfg)
    for t_s, sc, tet, cur in inputs[:2]:
        FlightSoftware(cfg).cycle(t_s, sc, tet, cur)
    ns = []
    for t_s, sc, tet, cur in inputs:
        t = time.perf_counter_ns()
        py.cycle(t_s, sc, tet, cur)
        ns.append(time.perf_counter_ns() - t)
    out["edt-fsw"] = _pct_us(ns)
    c = c_core.CFlightSoftware(cfg)
    lib, st, cf, i, o = c.lib, ctypes.byref(c.state), ctypes.byref(c.cfg), c._in, c._out
    i.tam_sc_present = i.tam_tet_present = i.current_present = 1
    i.ground_code = -1
    ns = []
    for t_s, sc, tet, cur in inputs:       # the struct filled outside the timed call
        i.t_s, i.current_ma = t_s, cur
        for j in range(3):
            i.tam_sc_nt[j], i.tam_tet_nt[j] = float(sc[j]), float(tet[j])
        t = time.perf_counter_ns()
        lib.fsw_cycle(st, cf, ctypes.byref(i), ctypes.byref(o))
        ns.append(time.perf_counter_ns() - t)
    out["edt-fsw-c"] = _pct_us(ns)
    # the two ran the same filter on the same inputs: their last estimates must agree
    x_py = np.array(py.state[0]["x"])
    out["last_estimate_diff_rad"] = float(np.max(np.abs(x_py - np.array(o.x_hat[:]))))
    return out


def run_lockstep(args: list[str], out: Path) -> dict:
    """``edt-bench run`` (as bench.perf.loop_latency.run_bench); a run that completed with an
    unclean bus (exit 3: on a loaded host the passive recorder's socket can overflow) still
    has its timing figures, reported with ``ok`` false and why."""
    cmd = [sys.executable, "-m", "bench.commands.run", "--json", "--rerun", "off", "--out",
           str(out), *args, *unique_bus()]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if res.returncode not in (0, EXIT_BUS_NOT_CLEAN):
        print(res.stderr[-3000:], file=sys.stderr)
        raise SystemExit(f"edt-bench run failed ({res.returncode}): {' '.join(cmd)}")
    return json.loads(res.stdout)


def _unclean(s: dict) -> str:
    bi = s.get("bus_integrity") or {}
    parts = [f"{k} {v['total']}" for k, v in bi.items() if isinstance(v, dict) and v.get("total")]
    drops = bi.get("os_drops") or {}
    parts += [f"{k} os_drops {v}" for k, v in drops.items() if v]
    return ", ".join(parts)


def lockstep(scenario: str, seconds: float, fsw: str, tmp: Path, label: str,
             speed: str = "lockstep") -> dict:
    """One run of ``label`` (edt-fsw or edt-fsw-c) at ``speed``: its figures."""
    out = tmp / f"{label}-{speed}"
    t0 = time.monotonic()
    s = run_lockstep(["--scenario", scenario, "--speed", speed, "--duration", f"{seconds:g}",
                      "--fsw", fsw], out)
    wall = time.monotonic() - t0
    if label == "edt-fsw-c":
        report = json.loads((Path(s.get("run_dir", out)) / C_REPORT).read_text())
        stages = {k: v for k, v in report["latency"].items() if k in ("compute", "total")}
    else:
        stages = {k: v for k, v in (s.get("fsw_stage_latency_us") or {}).items()
                  if k in ("compute", "total")}
    return {"ok": s.get("ok"), "unclean": "" if s.get("ok") else _unclean(s),
            "sim_time_s": s["sim_time_s"], "loop_wall_s": s["loop_wall_s"],
            "sim_per_wall": s["sim_per_wall"], "run_wall_s": wall,
            "latency_ms": s["latency_ms"], "lateness_ms": s.get("lateness_ms"),
            "fsw_stage_us": stages,
            "deadline_misses": s.get("deadline_misses"), "run_dir": str(out)}


def _fmt_stage(d: dict) -> str:
    return " ".join(f"{k} p50 {v['p50_us']:.0f} / p99 {v['p99_us']:.0f} us"
                    for k, v in d.items() if v and v.get("p50_us") is not None)


def _print(fig: dict) -> None:
    cyc = fig.get("cycle")
    if cyc:
        py, c = cyc["edt-fsw"], cyc["edt-fsw-c"]
        print(f"cycle in process ({py['n']} cycles, 200 RK4 substeps + update + law):")
        for name, d in (("edt-fsw", py), ("edt-fsw-c", c)):
            print(f"  {name:<10} p50 {d['p50_us']:8.1f}  p99 {d['p99_us']:8.1f}  "
                  f"max {d['max_us']:8.1f} us")
        print(f"  C / Python: p50 {c['p50_us'] / py['p50_us']:.2f}x, p99 "
              f"{c['p99_us'] / py['p99_us']:.2f}x (last estimates differ by "
              f"{cyc['last_estimate_diff_rad']:.1e} rad)")
    ls = fig.get("lockstep")
    if ls:
        print(f"lock-step, scenario {fig['scenario']}, {fig['lockstep_s']:g} s each:")
        for name, d in ls.items():
            lat = d["latency_ms"] or {}
            print(f"  {name:<10} {d['sim_per_wall']:7.0f}x real time (loop {d['loop_wall_s']:.1f}"
                  f" s, run {d['run_wall_s']:.1f} s), latency p50 {lat.get('p50', math.nan):.2f}"
                  f" / p99 {lat.get('p99', math.nan):.2f} ms, ok {d['ok']}"
                  f"{' (' + d['unclean'] + ')' if d['unclean'] else ''}; "
                  f"{_fmt_stage(d['fsw_stage_us'])}")
        if len(ls) == 2:
            print(f"  C / Python lock-step ratio: "
                  f"{ls['edt-fsw-c']['sim_per_wall'] / ls['edt-fsw']['sim_per_wall']:.2f}x "
                  f"(issue 21 goal: >= 3000x with the C flight software)")
    rt = fig.get("realtime")
    if rt:
        print(f"1 Hz real time, scenario {fig['scenario']}, {fig['realtime_min']:g} min each "
              f"(issue 21 goal with the C flight software: p99 <= 1.0 ms, max <= 5 ms):")
        for name, d in rt.items():
            lat, late = d["latency_ms"] or {}, d["lateness_ms"] or {}
            print(f"  {name:<10} latency p50 {lat.get('p50', math.nan):.3f} / p99 "
                  f"{lat.get('p99', math.nan):.3f} / max {lat.get('max', math.nan):.3f} ms, "
                  f"lateness p99 {late.get('p99', math.nan):.3f} ms, deadline misses "
                  f"{d['deadline_misses']}, ok {d['ok']}; {_fmt_stage(d['fsw_stage_us'])}")
    print(f"host: {os.cpu_count()} cores, load {fig['load_avg_1min']:.2f} at the end")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="\n".join(__doc__.splitlines()[1:]))
    ap.add_argument("--cycles", type=int, default=3000, help="in-process cycles (0: skip)")
    ap.add_argument("--lockstep-s", type=float, default=3600.0,
                    help="simulated seconds of each lock-step run (0: skip)")
    ap.add_argument("--realtime-min", type=float, default=0.0,
                    help="minutes of a 1 Hz real-time run with each (default 0: skip; issue 21 "
                         "measures 10)")
    ap.add_argument("--scenario", default="default")
    ap.add_argument("--json", action="store_true", help="the figures as one JSON object")
    args = ap.parse_args(argv)
    if not BINARY.exists():
        print(f"error: {BINARY} is missing: make fsw-c", file=sys.stderr)
        return 2
    fig: dict = {"scenario": args.scenario, "lockstep_s": args.lockstep_s,
                 "realtime_min": args.realtime_min}
    tmp = Path(tempfile.mkdtemp(prefix="fsw_c_cycle_"))
    if args.cycles > 0:
        fig["cycle"] = cycle_times(args.cycles)
    if args.lockstep_s > 0:
        fig["lockstep"] = {
            "edt-fsw": lockstep(args.scenario, args.lockstep_s, "edt-fsw", tmp, "edt-fsw"),
            "edt-fsw-c": lockstep(args.scenario, args.lockstep_s, c_command(), tmp,
                                  "edt-fsw-c")}
    if args.realtime_min > 0:
        sec = 60.0 * args.realtime_min
        fig["realtime"] = {
            "edt-fsw": lockstep(args.scenario, sec, "edt-fsw", tmp, "edt-fsw", "1"),
            "edt-fsw-c": lockstep(args.scenario, sec, c_command(), tmp, "edt-fsw-c", "1")}
    fig["load_avg_1min"] = os.getloadavg()[0]
    return figures.show(fig, args.json, lambda: _print(fig))


if __name__ == "__main__":
    raise SystemExit(main())
