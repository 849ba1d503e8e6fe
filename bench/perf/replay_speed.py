"""How fast ``edt-bench replay`` feeds a 3000 s log into edt-fsw (issue 20: <= 10 s of wall).

Prints, for one 3000 s log of the ``demo`` scenario (lock-step; a ``fsw_crash_restart`` at
2200 s, so the replay restarts its edt-fsw once):

1. the closed loop that made it (``edt-bench run --speed lockstep``): wall time, a baseline
   (only when this script makes the run);
2. per replay into the flight software, against its own recorded answers: the wall time in
   all (process start to exit: imports, reading the log, the flight software's starts and
   restart, the diff), the lock-step feeding alone (``feed_wall_s``), what is not feeding,
   simulated seconds per wall second (in all, and feeding), and the CPU time of the replay
   and its flight software (user + system: steadier than the wall time on a shared machine);
3. over the ``--repeats`` replays (the machine is shared: read the min and the median), the
   same figures' min / median, the ratio to the 10 s target, and with ``--reference`` the
   ratio against replays with ``EDT_PERF_REFERENCE=1`` (the reference paths: cantools, re-keyed
   HMAC, in-cycle checkpoint writes; :mod:`protocols.fastpath`), measured in the same run,
   alternating with the others so that both see the same load.

usage:
  python -m bench.perf.replay_speed                    # makes the run, then 3 replays
  python -m bench.perf.replay_speed --run DIR --repeats 5 --reference
  python -m bench.perf.replay_speed --run DIR --fsw '.build/edt-fsw-c -i {interface} \
      -c {channel} --key-file {key_file}'       # the C flight software (port: EDT_BUS_PORT)

Run it in a network namespace of its own where the machine allows (``tools/netns_run.sh``);
the figures move with the machine's load, so the load average is printed with them.
"""
from __future__ import annotations

import argparse
import json
import os
import random
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.perf.figures import at_least_one

ROOT = Path(__file__).resolve().parents[2]
TARGET_S = 10.0


def bench(*argv, env=None) -> tuple[float, subprocess.CompletedProcess]:
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "bench.cli", *map(str, argv)], cwd=ROOT,
                       capture_output=True, text=True, env=env)
    return time.monotonic() - t0, r


def make_run(out: Path) -> float:
    """A 3000 s lock-step demo run in ``out``; its wall time [s]."""
    group = f"239.255.{random.randint(100, 250)}.{random.randint(1, 254)}"
    wall, r = bench("run", "--scenario", "demo", "--speed", "lockstep", "--rerun", "off",
                    "--mavlink", "off", "--out", out, "--json", "-i", "udp_host", "-c", group)
    if r.returncode not in (0, 4):                 # never the default group (above)
        sys.exit(f"edt-bench run: exit {r.returncode}\n{r.stderr[-2000:]}")
    return wall


def replay_once(run: Path, fsw: str, reference: bool) -> dict:
    """One ``edt-bench replay --json``: its figures (wall, feeding, sim s)."""
    env = dict(os.environ)
    env.pop("EDT_PERF_REFERENCE", None)
    if reference:
        env["EDT_PERF_REFERENCE"] = "1"
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    wall, r = bench("replay", run, "--json", "--fsw", fsw, env=env)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    # the replayer and its flight software (a waited-for grandchild), user + system
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if r.returncode not in (0, 1):      # 1: answers differ (timing is what this measures)
        sys.exit(f"edt-bench replay: exit {r.returncode}\n{r.stderr[-2000:]}")
    rep = json.loads(r.stdout)
    sim_s = rep["steps"] * rep["period_s"]
    feed = rep["replay"]["feed_wall_s"]
    return {"wall_s": wall, "feed_s": feed, "other_s": wall - feed, "sim_s": sim_s, "cpu_s": cpu,
            "steps": rep["steps"], "starts": len(rep["starts"]), "fsw": rep["fsw"],
            "identical": rep["identical"], "ok": rep["ok"],
            "diverged": rep["diff"].get("diverged", [])[:4],
            "load": os.getloadavg()[0]}


def line(tag: str, f: dict) -> str:
    return (f"{tag}: {f['wall_s']:6.2f} s wall in all ({f['sim_s'] / f['wall_s']:4.0f}x), "
            f"{f['feed_s']:6.2f} s feeding ({f['sim_s'] / f['feed_s']:4.0f}x, "
            f"{1e3 * f['feed_s'] / f['steps']:.2f} ms/step), {f['other_s']:5.2f} s not "
            f"feeding, {f['cpu_s']:5.2f} s CPU; identical {f['identical']}; load {f['load']:.1f}"
            + ("" if f["ok"] else f" (diverged: {', '.join(f['diverged'])})"))


def summary(tag: str, runs: list[dict]) -> dict:
    """min / median of the figures of ``runs``; printed."""
    sim_s = runs[0]["sim_s"]
    out = {}
    for key in ("wall_s", "feed_s", "other_s", "cpu_s"):
        values = [r[key] for r in runs]
        out[key] = (min(values), statistics.median(values))
    w, f = out["wall_s"], out["feed_s"]
    print(f"{tag} ({len(runs)} replays) min / median: {w[0]:.2f} / {w[1]:.2f} s wall in all "
          f"({sim_s / w[0]:.0f}x / {sim_s / w[1]:.0f}x sim per wall), {f[0]:.2f} / {f[1]:.2f} s "
          f"feeding ({sim_s / f[0]:.0f}x / {sim_s / f[1]:.0f}x), not feeding "
          f"{out['other_s'][0]:.2f} / {out['other_s'][1]:.2f} s, CPU {out['cpu_s'][0]:.2f} / "
          f"{out['cpu_s'][1]:.2f} s")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog=__doc__.split("\n\n", 1)[1])
    ap.add_argument("--run", type=Path, help="an existing run folder to replay")
    ap.add_argument("--repeats", type=int, default=3, help="replays (default 3; the min and "
                    "the median are reported)")
    ap.add_argument("--reference", action="store_true", help="also as many replays with "
                    "EDT_PERF_REFERENCE=1 (the reference paths), alternating: the baseline")
    ap.add_argument("--fsw", default="edt-fsw", help="the flight software (as edt-bench "
                    "replay --fsw), e.g. '.build/edt-fsw-c -i {interface} -c {channel} "
                    "--key-file {key_file}'")
    args = ap.parse_args(argv)
    if not at_least_one(args, "repeats"):
        return 2
    run_wall = None
    if args.run is None:
        args.run = Path(tempfile.mkdtemp(prefix="replay-speed-")) / "demo"
        run_wall = make_run(args.run)
        print(f"closed loop (edt-bench run --speed lockstep, 3000 s, {args.run}): "
              f"{run_wall:.1f} s wall")
    fast, ref = [], []
    for i in range(args.repeats):
        fast.append(replay_once(args.run, args.fsw, reference=False))
        print(line(f"replay {i + 1}", fast[-1]), flush=True)
        if args.reference:
            ref.append(replay_once(args.run, args.fsw, reference=True))
            print(line(f"replay {i + 1}, EDT_PERF_REFERENCE=1", ref[-1]), flush=True)
    f0 = fast[0]
    print(f"replay of {f0['sim_s']:.0f} s ({f0['steps']} steps, {f0['starts']} start(s) of "
          f"{f0['fsw']}) from {args.run}")
    s = summary("replay", fast)
    if ref:
        r = summary("reference paths (EDT_PERF_REFERENCE=1)", ref)
        print(f"ratio reference / replay (median): {r['wall_s'][1] / s['wall_s'][1]:.2f} "
              f"(in all), {r['feed_s'][1] / s['feed_s'][1]:.2f} (feeding), "
              f"{r['cpu_s'][1] / s['cpu_s'][1]:.2f} (CPU)")
    if run_wall is not None:
        print(f"ratio replay / closed loop (median): {s['wall_s'][1] / run_wall:.2f} "
              f"(in all), {s['feed_s'][1] / run_wall:.2f} (feeding)")
    wall_min, wall_med = s["wall_s"]
    print(f"ratio to the {TARGET_S:g} s target (min / median): {wall_min / TARGET_S:.2f} / "
          f"{wall_med / TARGET_S:.2f} (in all), {s['feed_s'][0] / TARGET_S:.2f} / "
          f"{s['feed_s'][1] / TARGET_S:.2f} (feeding); target met (median in all): "
          f"{wall_med <= TARGET_S}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
