"""Soak: the ``active`` scenario in real time for an hour (or ``--minutes M``), watched.

One ``edt-bench run --scenario active --speed 1 --duration 60*M`` on a host-only bus of its
own, while this script samples every minute the resident memory (``VmRSS``) of the plant, of
edt-fsw and of the supervisor (``edt-bench run``, which holds the recorder) and the machine's
load (``/proc/loadavg``; the machine is shared, so the figures are read beside it). At the end
it prints:

* end-to-end latency (TAM_SC emitted -> EDT_SWITCH_CMD applied) and emission lateness, p50 /
  p99 / max [ms], and the deadline misses (> run.deadline_ms, 100 ms);
* each process's RSS per minute and its growth after the first 5 minutes (the imports, numba
  kernels and buffers are in place by then; for runs of less than 15 minutes the baseline is
  the sample at a third of the run);
* frames sent by their producer, received by their consumer and recorded by the passive
  recorder, per frame name.

``--json`` prints one object: ``latency_ms`` and ``lateness_ms`` (``p50``, ``p99``, ``max``),
``deadline_misses``, ``rss_growth_pct`` (per process), ``frames`` (per name: ``sent``,
``received``, ``recorded``), plus ``rss_mb`` (the samples), ``load`` and ``run`` (exit code,
ok, run folder).

usage:
  python -m bench.perf.soak                    # 60 minutes
  python -m bench.perf.soak --minutes 3 --json
  python -m bench.perf.soak --minutes 10 -i socketcan -c vcan0   # on a real vcan0

``make test`` runs a 15 s smoke of it on each bus (hil_tests/test_soak.py); the figures of a
soak belong here, not in the tests.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from bench.perf import figures
from bench.perf.loop_latency import unique_bus

ROOT = Path(__file__).resolve().parents[2]
SAMPLE_S = 60.0
BASELINE_MIN = 5.0


def rss_mb(pid: int) -> float | None:
    """Resident memory of ``pid`` [MiB] (``VmRSS``), None when it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except (OSError, ValueError):
        pass
    return None


def children(pid: int) -> dict[str, int]:
    """The plant and edt-fsw among the children of the supervisor ``pid``."""
    out = {}
    try:
        kids = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except OSError:
        return out
    for kid in kids:
        try:
            cmd = Path(f"/proc/{kid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if "firmware_sim.process" in cmd:
            out["edt-fsw"] = int(kid)
        elif "bench.commands.plant" in cmd:
            out["plant"] = int(kid)
    return out


def loadavg() -> list[float]:
    try:
        return [float(x) for x in Path("/proc/loadavg").read_text().split()[:3]]
    except OSError:
        return []


class Sampler(threading.Thread):
    """RSS of the run's three processes and the load, every ``period_s`` (and at the start)."""

    def __init__(self, sup: subprocess.Popen, period_s: float = SAMPLE_S):
        super().__init__(daemon=True)
        self.sup, self.period_s = sup, period_s
        self.samples: list[dict] = []
        self.stop = threading.Event()

    def sample(self, t_min: float) -> None:
        pids = {"supervisor": self.sup.pid, **children(self.sup.pid)}
        self.samples.append({"t_min": round(t_min, 2), "load": loadavg(),
                             "rss_mb": {name: rss_mb(pid) for name, pid in pids.items()}})

    def run(self) -> None:
        t0 = time.monotonic()
        while not children(self.sup.pid) and self.sup.poll() is None:
            time.sleep(0.5)
        k = 0
        while not self.stop.is_set() and self.sup.poll() is None:
            self.sample((time.monotonic() - t0) / 60.0)
            k += 1
            self.stop.wait(max(0.0, t0 + k * self.period_s - time.monotonic()))


def growth_pct(samples: list[dict], minutes: float) -> dict:
    """RSS growth per process from the baseline sample to the last one [%]."""
    base_t = BASELINE_MIN if minutes >= 3 * BASELINE_MIN else minutes / 3.0
    out = {}
    names = {n for s in samples for n in s["rss_mb"]}
    for name in sorted(names):
        series = [(s["t_min"], s["rss_mb"].get(name)) for s in samples
                  if s["rss_mb"].get(name) is not None]
        base = next((v for t, v in series if t >= base_t - 1e-6), None)
        if base is None or not series:
            out[name] = None
            continue
        out[name] = round(100.0 * (series[-1][1] - base) / base, 2)
    return out


def soak(minutes: float, out: Path, sample_s: float = SAMPLE_S,
         bus: list[str] | None = None) -> dict:
    """Run the soak (see the module docstring) and return its figures. ``bus``: the run's bus
    options (``-i``, ``-c``, ``--bus-kwargs``); default a udp_host group of its own."""
    cmd = [sys.executable, "-m", "bench.commands.run", "--scenario", "active", "--speed", "1",
           "--duration", f"{minutes * 60:g}", "--rerun", "off", "--json", "--out", str(out),
           *(bus or unique_bus())]
    t0 = time.monotonic()
    with open(out.parent / f"{out.name}.stderr", "w") as err:
        sup = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, text=True, cwd=ROOT)
        sampler = Sampler(sup, sample_s)
        sampler.start()
        stdout, _ = sup.communicate()
    sampler.stop.set()
    sampler.join(timeout=5)
    try:
        s = json.loads(stdout.strip().splitlines()[-1])
    except (IndexError, json.JSONDecodeError):
        raise SystemExit(f"soak: edt-bench run printed no summary (exit {sup.returncode}); "
                         f"see {out.parent / (out.name + '.stderr')}") from None
    return {
        "minutes": minutes, "wall_s": round(time.monotonic() - t0, 1),
        "latency_ms": {k: s["latency_ms"].get(k) for k in ("p50", "p99", "max")},
        "lateness_ms": {k: s["lateness_ms"].get(k) for k in ("p50", "p99", "max")},
        "deadline_misses": s["deadline_misses"],
        "rss_growth_pct": growth_pct(sampler.samples, minutes),
        "frames": {name: {k: f.get(k) for k in ("sent", "received", "recorded")}
                   for name, f in s["frames"].items()},
        "rss_mb": sampler.samples,
        "load": {"start": sampler.samples[0]["load"] if sampler.samples else loadavg(),
                 "end": loadavg()},
        "run": {"exit_code": sup.returncode, "ok": s.get("ok"), "steps": s.get("steps"),
                "run_folder": str(out), "plant_stalls": s.get("plant_stalls"),
                "overruns": s.get("overruns"), "lost_frames": s.get("bus_integrity", {})
                .get("lost_frames")},
    }


def _print(fig: dict) -> None:
    def row(name, d):
        return f"  {name:<10} p50 {d['p50']:.3f}  p99 {d['p99']:.3f}  max {d['max']:.3f} ms"
    print(f"soak: active scenario, real time, {fig['minutes']:g} min "
          f"(wall {fig['wall_s']:.0f} s), run folder {fig['run']['run_folder']}")
    print(f"load (1/5/15 min): start {fig['load']['start']}, end {fig['load']['end']}")
    print(row("latency", fig["latency_ms"]))
    print(row("lateness", fig["lateness_ms"]))
    print(f"  deadline misses {fig['deadline_misses']}; plant stalls "
          f"{(fig['run']['plant_stalls'] or {}).get('count')}; exit {fig['run']['exit_code']}")
    names = sorted({n for s in fig["rss_mb"] for n in s["rss_mb"]})
    print("RSS [MiB] per minute:  t_min  " + "  ".join(f"{n:>10}" for n in names) + "   load")
    for s in fig["rss_mb"]:
        vals = "  ".join(f"{(s['rss_mb'].get(n) or float('nan')):10.1f}" for n in names)
        print(f"                      {s['t_min']:5.1f}  {vals}   {s['load'][:1]}")
    print("RSS growth after the baseline [%]: " +
          ", ".join(f"{n} {v}" for n, v in fig["rss_growth_pct"].items()))
    print("frames         sent  received  recorded")
    for name, f in fig["frames"].items():
        print(f"  {name:<14} {f['sent']!s:>6} {f['received']!s:>9} {f['recorded']!s:>9}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.perf.soak", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=60.0, help="length (default 60)")
    ap.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    ap.add_argument("--out", metavar="DIR", help="run folder (default: a temporary one)")
    ap.add_argument("--sample-s", type=float, default=SAMPLE_S,
                    help=f"seconds between RSS samples (default {SAMPLE_S:g})")
    ap.add_argument("-i", "--interface", help="python-can interface of the run's bus (default: "
                    "udp_host on a group and port of its own)")
    ap.add_argument("-c", "--channel", help="the bus's channel (with -i)")
    ap.add_argument("--bus-kwargs", nargs="+", metavar="K=V", default=[],
                    help="more bus options (with -i), as edt-bench run takes them")
    args = ap.parse_args(argv)
    if not 0.25 <= args.minutes <= 24 * 60:
        print("error: --minutes must be in 0.25..1440", file=sys.stderr)
        return 2
    if not 1.0 <= args.sample_s <= 3600:
        print("error: --sample-s must be in 1..3600", file=sys.stderr)
        return 2
    if bool(args.interface) != bool(args.channel) or (args.bus_kwargs and not args.interface):
        print("error: -i and -c go together (and --bus-kwargs needs them)", file=sys.stderr)
        return 2
    bus = None
    if args.interface:
        bus = ["-i", args.interface, "-c", args.channel]
        bus += ["--bus-kwargs", *args.bus_kwargs] if args.bus_kwargs else []
    base = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="edt-soak-")) / "run"
    base.parent.mkdir(parents=True, exist_ok=True)
    fig = soak(args.minutes, base, args.sample_s, bus)
    return figures.show(fig, args.json, lambda: _print(fig))


if __name__ == "__main__":
    sys.exit(main())
