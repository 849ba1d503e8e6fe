"""Wall time of ``edt-bench verify``: per session and in all, against a plain run.

Runs the campaign (``--fsw``, ``--only`` and the bus flags are verify's) and, in the same
invocation, the baseline: one plain ``edt-bench run`` of the lock-step session's length with
nothing scripted, so that the campaign's cost reads as a ratio on whatever host it runs on.
Prints one line per session (wall s, steps, steps per wall second, the plant's wait for the
first answer), the campaign's total and its verdict counts, the baseline's, and the ratios.
``--jobs N``: the campaign once more with ``edt-bench verify --jobs N`` (sessions side by
side), its sessions and verdict counts, and its wall as a ratio to the one-at-a-time
campaign's of the same invocation (which runs first: the second finds the caches warm, so
the ratio leans a little its way).

usage:
  python -m bench.perf.verify_wall [--fsw CMD] [--only IDS] [-i udp_host -c GROUP
                                   --bus-kwargs port=P] [--no-baseline] [--jobs N]
(run it under tools/netns_run.sh for FLT-03's bus_down)
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _run(cmd: list[str]) -> tuple[float, dict]:
    t0 = time.monotonic()
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    wall = time.monotonic() - t0
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("{")]
    if not lines:
        sys.exit(f"error: {' '.join(cmd[:4])} ... printed no JSON (exit {res.returncode}):\n"
                 f"{res.stderr[-2000:]}")
    return wall, json.loads(lines[-1])


def _startup_s(folder: str) -> float | None:
    try:
        return json.loads((Path(folder) / "plant_stats.json").read_text()).get("sync_wall_s")
    except (OSError, json.JSONDecodeError):
        return None


def _campaign(cmd: list[str], title: str) -> tuple[float, dict]:
    """Run one campaign and print its sessions and verdict counts; (wall s, verdict)."""
    wall, v = _run(cmd)
    print(title)
    print(f"{'session':<10} {'wall s':>8} {'steps':>6} {'steps/s':>8} {'handshake s':>11}")
    for name, s in v["sessions"].items():
        up = _startup_s(s["run_folder"])
        rate = s["steps"] / s["wall_s"] if s["wall_s"] else 0.0
        print(f"{name:<10} {s['wall_s']:>8.1f} {s['steps']:>6} {rate:>8.1f} "
              f"{'-' if up is None else f'{up:.1f}':>11}")
    n: dict[str, int] = {}
    for r in v["requirements"]:
        n[r["status"]] = n.get(r["status"], 0) + 1
    print(f"campaign   {wall:>8.1f} s wall ({v['wall_s']:.1f} s in sessions); "
          f"{len(v['requirements'])} requirements: "
          + ", ".join(f"{k} {c}" for k, c in sorted(n.items())))
    return wall, v


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--fsw", default="edt-fsw")
    ap.add_argument("--only")
    ap.add_argument("-i", "--interface")
    ap.add_argument("-c", "--channel")
    ap.add_argument("--bus-kwargs", nargs="*", default=[])
    ap.add_argument("--no-baseline", action="store_true")
    ap.add_argument("--jobs", type=int, default=1, metavar="N",
                    help="also run the campaign with verify --jobs N and print the ratio")
    a = ap.parse_args(argv)
    bus = (["-i", a.interface] if a.interface else []) + \
        (["-c", a.channel] if a.channel else []) + \
        (["--bus-kwargs", *a.bus_kwargs] if a.bus_kwargs else [])
    tmp = Path(tempfile.mkdtemp(prefix="verify-wall-"))
    def verify(out: str, *extra: str) -> list[str]:
        return [sys.executable, "-m", "bench.commands.verify", "--json", "--fsw", a.fsw,
                "--out", str(tmp / out), *bus, *extra] + (["--only", a.only] if a.only else [])

    wall, v = _campaign(verify("campaign"), f"edt-bench verify --fsw {a.fsw!r}"
                        f"{' --only ' + a.only if a.only else ''}")
    if a.jobs > 1:
        pwall, _pv = _campaign(verify("campaign_jobs", "--jobs", str(a.jobs)),
                               f"the same with --jobs {a.jobs}")
        print(f"ratio      --jobs {a.jobs} / one at a time: {pwall / wall:.2f} of the wall")
    if a.no_baseline or "lockstep" not in v["sessions"]:
        return 0
    steps = v["sessions"]["lockstep"]["steps"] or 400
    base_cmd = [sys.executable, "-m", "bench.commands.run", "--speed", "lockstep",
                "--duration", str(steps), "--json", "--rerun", "off", "--mavlink", "off",
                "--out", str(tmp / "baseline"), "--fsw", a.fsw, *bus]
    bwall, b = _run(base_cmd)
    brate = b.get("steps", 0) / bwall if bwall else 0.0
    print(f"baseline   {bwall:>8.1f} s wall: edt-bench run --speed lockstep --duration {steps} "
          f"({b.get('steps')} steps, {brate:.1f} steps/s, handshake "
          f"{_startup_s(tmp / 'baseline') or 0:.1f} s)")
    ls = v["sessions"]["lockstep"]
    print(f"ratios     lockstep session / baseline {ls['wall_s'] / bwall:.2f}; "
          f"whole campaign / baseline {wall / bwall:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
