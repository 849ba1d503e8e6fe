"""Timing of the closed loop on this host, beside the host's own scheduling noise.

Prints, for one run:

1. the real-time loop (``edt-bench run --speed 1``, default >= 10 min): end-to-end latency
   (TAM_SC emitted -> EDT_SWITCH_CMD applied, plant clock), emission lateness, deadline misses,
   edt-fsw's per-stage latency;
2. in the same minutes, a plain Python absolute-deadline loop in another process (1 Hz,
   ``time.sleep`` to the deadline), its cycles in turn without a spin and with 300 µs and
   1 ms ones (the plant's pacer: ``pacing.spin_ns_for``): the machine's scheduling noise, the
   floor under figure 1's lateness;
3. lock-step throughput (simulated seconds per wall second of the loop) as a ratio to real time;
4. ``--recv``: the receive design choice: a frame ping-pong between two processes, received in
   the main thread (blocking ``bus.recv``, what the plant does) vs a receive thread handing
   frames over a ``queue.Queue``.

Targets (issue 5): end-to-end p99 <= 5 ms (stretch 2 ms), lateness p99 <= 1 ms, zero misses,
lock-step >= 200x (stretch 1000x).

usage:
  python -m bench.perf.loop_latency                  # 10 min real time + lock-step 1 h sim
  python -m bench.perf.loop_latency --minutes 1 --lockstep-s 1200 --recv
"""
from __future__ import annotations

import argparse
import json
import os
import queue
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]


def noise_loop(seconds: float, period_s: float = 1.0,
               spins_ns: tuple[int, ...] = (0, 300_000, 1_000_000)) -> dict:
    """Lateness of a plain absolute-deadline loop, its cycles taking the spin windows in turn
    (0: sleep only; the plant's pacer spins 300 us at fast paces, up to 1 ms at slow ones)."""
    t0 = time.monotonic_ns()
    period = int(period_s * 1e9)
    names = {s: "sleep" if s == 0 else f"sleep+spin {s / 1e6:g} ms" for s in spins_ns}
    late: dict[str, list[int]] = {n: [] for n in names.values()}
    k = 1
    while (k * period) < seconds * 1e9:
        deadline = t0 + k * period
        spin = spins_ns[k % len(spins_ns)]
        now = time.monotonic_ns()
        if deadline - spin - now > 0:
            time.sleep((deadline - spin - now) / 1e9)
        now = time.monotonic_ns()
        while now < deadline:
            now = time.monotonic_ns()
        late[names[spin]].append(now - deadline)
        k += 1
    return {name: pct_ms(v) for name, v in late.items()}


def pct_ms(values_ns) -> dict:
    v = np.asarray(values_ns, float) / 1e6
    if v.size == 0:
        return {"p50": None, "p99": None, "max": None, "n": 0}
    return {"p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99)),
            "max": float(v.max()), "n": int(v.size)}


def lockstep_parser(module: str, doc: str, duration_s: float, what: str):
    """The argument parser of a lock-step benchmark ``python -m bench.perf.MODULE`` with its
    ``--duration`` (``what``: the help's words for the runs it sets)."""
    import argparse

    ap = argparse.ArgumentParser(prog=f"python -m bench.perf.{module}", description=doc,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=duration_s,
                    help=f"simulated seconds {what} (default {duration_s:g})")
    return ap


def add_run_arguments(ap, runs: str = "runs") -> None:
    """The options of the lock-step benchmarks that choose what ``edt-bench run`` flies:
    ``--scenario``, ``--no-mavlink``, ``--fsw CMD``, ``--batch``."""
    ap.add_argument("--scenario", default="default", help="scenario (default: default)")
    ap.add_argument("--no-mavlink", action="store_true", help=f"{runs} without the ground link")
    ap.add_argument("--fsw", metavar="CMD", help="the flight software (edt-bench run --fsw), e.g. "
                    "'.build/edt-fsw-c -i {interface} -c {channel} --bus-kwargs port={port} "
                    "--key-file {key_file}' (its own code paths are its own: the benchmarks' "
                    "switches act on the Python processes)")
    ap.add_argument("--batch", action="store_true", help="--bus-kwargs batch=1: the plant sends "
                    "each step's frames in one datagram (docs/icd.md 2.2; edt-bench run does so "
                    "for its own edt-fsw anyway): for a --fsw that reads batches, e.g. edt-fsw-c")
    ap.add_argument("--rt-priority", type=int, metavar="N", help="edt-bench run --rt-priority N: "
                    "the plant's loop and the flight software under SCHED_FIFO N (root)")


def run_flags(args) -> list[str]:
    """``edt-bench run``'s flags for what :func:`add_run_arguments` chose (the scenario and the
    bus aside)."""
    return [*(["--mavlink", "off"] if args.no_mavlink else []),
            *(["--fsw", args.fsw] if args.fsw else []),
            *(["--rt-priority", str(args.rt_priority)] if args.rt_priority else [])]


def unique_bus(batch: bool = False) -> list[str]:
    """A host-only udp_host group and port of this run alone (others' runs would cross-talk on
    the default group); ``batch``: the plant batches each step's frames (docs/icd.md 2.2)."""
    rng = np.random.default_rng()
    g = rng.integers(0, 1 << 16)
    return ["-i", "udp_host", "-c", f"239.255.{g >> 8}.{g & 0xFF}", "--bus-kwargs",
            f"port={int(rng.integers(40000, 60000))}", *(["batch=1"] if batch else [])]


def run_bench(args_extra: list[str], out: Path, bus: list[str]) -> dict:
    cmd = [sys.executable, "-m", "bench.commands.run", "--json", "--rerun", "off",
           "--out", str(out), *args_extra, *bus]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if res.returncode != 0:
        print(res.stderr[-3000:], file=sys.stderr)
        raise SystemExit(f"edt-bench run failed ({res.returncode}): {' '.join(cmd)}")
    return json.loads(res.stdout)


def _echo(bus_kwargs: dict, n: int) -> None:
    import can
    bus = can.Bus(**bus_kwargs)
    got = 0
    while got < n:
        msg = bus.recv(timeout=5.0)
        if msg is None:
            break
        bus.send(msg)
        got += 1
    bus.shutdown()


def recv_compare(n: int = 500) -> dict:
    """RTT of a frame ping-pong: direct recv in the main thread vs a thread + queue."""
    import can
    import multiprocessing as mp
    out = {}
    for mode in ("main-thread recv", "recv thread + queue"):
        group = f"239.255.{np.random.randint(0, 255)}.{np.random.randint(1, 255)}"
        kw = {"interface": "udp_host", "channel": group,
              "port": int(np.random.randint(40000, 60000)), "receive_own_messages": False}
        p = mp.get_context("spawn").Process(target=_echo, args=(kw, n))
        p.start()
        bus = can.Bus(**kw)
        time.sleep(1.0)
        q: queue.Queue = queue.Queue()
        stop = threading.Event()
        if mode.startswith("recv thread"):
            def pump():
                while not stop.is_set():
                    m = bus.recv(timeout=0.1)
                    if m is not None:
                        q.put(m)
            th = threading.Thread(target=pump, daemon=True)
            th.start()
        rtt = []
        msg = can.Message(arbitration_id=0x40, data=bytes(8), is_extended_id=False)
        for _ in range(n):
            t0 = time.monotonic_ns()
            bus.send(msg)
            if mode.startswith("recv thread"):
                try:
                    q.get(timeout=1.0)
                except queue.Empty:
                    continue
            elif bus.recv(timeout=1.0) is None:
                continue
            rtt.append(time.monotonic_ns() - t0)
            time.sleep(0.002)
        stop.set()
        p.join(timeout=10)
        bus.shutdown()
        out[mode] = pct_ms(rtt)
    return out


def _parse(argv):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=10.0,
                    help="real-time run length in minutes (default 10)")
    ap.add_argument("--lockstep-s", type=float, default=3600.0,
                    help="simulated seconds of the lock-step throughput run (default 3600)")
    ap.add_argument("--scenario", default="default", help="scenario (default: default)")
    ap.add_argument("--recv", action="store_true", help="also compare receive designs")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    ap.add_argument("--bus", nargs=argparse.REMAINDER, default=None,
                    help="bus flags for edt-bench run, e.g. --bus -i socketcan -c vcan0 "
                    "(default: udp_host on a random group and port of this run)")
    return ap.parse_args(argv)


def _measure(args) -> tuple[dict, dict, dict]:
    """The real-time run beside the noise loop, then the lock-step run: (figures, rt, ls)."""
    bus = args.bus if args.bus else unique_bus()
    tmp = Path(tempfile.mkdtemp(prefix="loop_latency_"))
    seconds = args.minutes * 60.0
    print(f"loop_latency: {args.minutes:g} min real time (+ the same minutes of a plain "
          f"deadline loop in parallel), then {args.lockstep_s:g} s lock-step; host "
          f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}", file=sys.stderr)
    noise_result: dict = {}
    t_noise = threading.Thread(target=lambda: noise_result.update(
        noise_loop(seconds + 10.0)), daemon=True)
    # The noise loop runs in this process's thread while the bench runs in child processes:
    # it shares the host, not the GIL of the loop under test.
    t_noise.start()
    rt = run_bench(["--scenario", args.scenario, "--speed", "1", "--duration", f"{seconds:g}"],
                   tmp / "realtime", bus)
    t_noise.join()
    ls = run_bench(["--scenario", args.scenario, "--speed", "lockstep", "--duration",
                    f"{args.lockstep_s:g}"], tmp / "lockstep", bus)
    figures = {
        "realtime": {"sim_time_s": rt["sim_time_s"], "latency_ms": rt["latency_ms"],
                     "lateness_ms": rt["lateness_ms"], "deadline_misses": rt["deadline_misses"],
                     "overruns": rt["overruns"], "fsw_stage_latency_us":
                     rt["fsw_stage_latency_us"], "bus": rt["bus"]["why"]},
        "scheduling_noise_ms": noise_result,
        "lockstep": {"sim_time_s": ls["sim_time_s"], "loop_wall_s": ls["loop_wall_s"],
                     "ratio_to_real_time": ls["sim_per_wall"], "latency_ms": ls["latency_ms"]},
        "load_avg_1min": os.getloadavg()[0],
    }
    if args.recv:
        figures["recv_rtt_ms"] = recv_compare()
    return figures, rt, ls


def _row(name, d):
    return (f"  {name:<34} p50 {d['p50']:8.3f}  p99 {d['p99']:8.3f}  max {d['max']:8.3f} ms"
            f"  (n={d['n']})") if d and d.get("n") else f"  {name:<34} n/a"


def _print_report(figures: dict, rt: dict, ls: dict) -> None:
    print(f"real time, {rt['sim_time_s']:g} s at --speed 1 ({rt['bus']['why']}):")
    print(_row("end-to-end TAM -> command applied", rt["latency_ms"]))
    print(_row("emission lateness", rt["lateness_ms"]))
    print(f"  deadline misses (> {rt['deadline_ms']:g} ms) {rt['deadline_misses']}, "
          f"overruns {rt['overruns']}")
    for stage, d in (rt.get("fsw_stage_latency_us") or {}).items():
        if d.get("count"):
            print(f"  edt-fsw {stage:<26} p50 {d['p50_us'] / 1e3:8.3f}  p99 "
                  f"{d['p99_us'] / 1e3:8.3f}  max {d['max_us'] / 1e3:8.3f} ms")
    print("scheduling noise of this host (plain absolute-deadline loop, same minutes):")
    for name, d in figures["scheduling_noise_ms"].items():
        print(_row(f"lateness, {name}", d))
    print(f"lock-step: {ls['sim_time_s']:g} s simulated in {ls['loop_wall_s']:.2f} s of loop "
          f"wall = {ls['sim_per_wall']:.0f}x real time (target >= 200x, stretch 1000x)")
    if "recv_rtt_ms" in figures:
        print("receive design, frame ping-pong RTT between two processes (udp_host):")
        for name, d in figures["recv_rtt_ms"].items():
            print(_row(name, d))
    print(f"host load average (1 min) at the end: {figures['load_avg_1min']:.2f}")


def main(argv=None) -> int:
    args = _parse(argv)
    figures, rt, ls = _measure(args)
    if args.json:
        print(json.dumps(figures))
    else:
        _print_report(figures, rt, ls)
    return 0


if __name__ == "__main__":
    sys.exit(main())
