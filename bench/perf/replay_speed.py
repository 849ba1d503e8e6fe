"""How fast ``edt-bench replay`` feeds a 3000 s log into edt-fsw, beside the closed loop.

Prints, for one 3000 s log of the ``demo`` scenario (lock-step; a ``fsw_crash_restart`` at
2200 s, so the replay restarts its edt-fsw once):

1. the closed loop that made it (``edt-bench run --speed lockstep``): wall time, the baseline;
2. its replay into edt-fsw against its own recorded answers: wall time in all (start-up,
   restart, diff), the lock-step feeding alone, and simulated seconds per wall second;
3. the ratios: replay / closed loop, and the replay's wall time / the 10 s target (issue 20:
   a 3000 s log in <= 10 s of wall time on a 2-core machine).

usage:
  python -m bench.perf.replay_speed               # makes the run, then replays it (twice)
  python -m bench.perf.replay_speed --run DIR     # replay an existing run folder
  python -m bench.perf.replay_speed --run DIR --fsw '.build/edt-fsw-c -i {interface} \
      -c {channel} --key-file {key_file}'       # the C flight software (port: EDT_BUS_PORT)
"""
from __future__ import annotations

import argparse
import json
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
TARGET_S = 10.0


def bench(*argv) -> tuple[float, subprocess.CompletedProcess]:
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "bench.cli", *map(str, argv)], cwd=ROOT,
                       capture_output=True, text=True)
    return time.monotonic() - t0, r


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", type=Path, help="an existing run folder to replay")
    ap.add_argument("--repeats", type=int, default=2, help="replays (the best is reported)")
    ap.add_argument("--fsw", default="edt-fsw", help="the flight software (as edt-bench "
                    "replay --fsw), e.g. '.build/edt-fsw-c -i {interface} -c {channel} "
                    "--key-file {key_file}'")
    args = ap.parse_args(argv)
    run_wall = None
    if args.run is None:
        args.run = Path(tempfile.mkdtemp(prefix="replay-speed-")) / "demo"
        group = f"239.255.{random.randint(100, 250)}.{random.randint(1, 254)}"
        run_wall, r = bench("run", "--scenario", "demo", "--speed", "lockstep", "--rerun",
                            "off", "--mavlink", "off", "--out", args.run, "--json",
                            "-i", "udp_host", "-c", group)   # never the default group
        if r.returncode not in (0, 4):
            sys.exit(f"edt-bench run: exit {r.returncode}\n{r.stderr[-2000:]}")
        print(f"closed loop (edt-bench run --speed lockstep, 3000 s): {run_wall:.1f} s wall")
    best = None
    for _ in range(max(1, args.repeats)):
        wall, r = bench("replay", args.run, "--json", "--fsw", args.fsw)
        if r.returncode not in (0, 1):      # 1: answers differ (timing is what this measures)
            sys.exit(f"edt-bench replay: exit {r.returncode}\n{r.stderr[-2000:]}")
        rep = json.loads(r.stdout)
        if best is None or wall < best[0]:
            best = (wall, rep)
    wall, rep = best
    sim_s = rep["steps"] * rep["period_s"]
    feed = rep["replay"]["feed_wall_s"]
    print(f"replay of {sim_s:.0f} s ({rep['steps']} steps, {len(rep['starts'])} start(s) of "
          f"{rep['fsw']}"
          f"): {wall:.1f} s wall in all (process start to exit), "
          f"{feed:.1f} s of lock-step feeding ({sim_s / feed:.0f} sim s per wall s); "
          f"identical to the recording: {rep['identical']}"
          + ("" if rep["ok"] else f" (diverged: {', '.join(rep['diff']['diverged'][:4])})"))
    if run_wall is not None:
        print(f"ratio replay / closed loop: {wall / run_wall:.2f} (in all), "
              f"{feed / run_wall:.2f} (feeding)")
    print(f"ratio to the {TARGET_S:g} s target: {wall / TARGET_S:.2f} (in all), "
          f"{feed / TARGET_S:.2f} (feeding); target met: {wall <= TARGET_S}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
