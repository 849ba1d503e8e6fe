"""Where a lock-step step goes: a sampling profile of every process of one ``edt-bench run``.

Runs ``edt-bench run --speed lockstep`` under ``py-spy record --subprocesses`` (the supervisor
with its recorder and ground-link threads, the plant, ``edt-fsw``) and prints, per process or
thread, the functions that cost the most *while the lock-step loop ran* (samples outside the
loop's function -- imports, numba cache loads, warm-up -- are left out), as:

* ``self``: samples whose innermost frame is that line (what the time is spent *on*);
* ``incl``: samples with that function anywhere on the stack (what the time is spent *under*);
* ``us/step``: samples / rate / steps, the cost of that entry per lock-step step.

py-spy samples without pausing the processes (``--nonblocking``) and skips idle threads, but
a thread blocked in ``select`` while its process runs is still sampled on some kernels: read
``select`` lines as waiting, not work. On a loaded machine py-spy falls behind its rate
(it says so on stderr); the shares stay meaningful, the ``us/step`` then under-read.

usage:
  python -m bench.perf.step_profile                      # 1200 s lock-step, top 12
  python -m bench.perf.step_profile --duration 600 --top 20 --rate 250
  python -m bench.perf.step_profile --raw FILE           # only re-read a py-spy raw file
  python -m bench.perf.step_profile --batch --fsw '.build/edt-fsw-c -i {interface} \\
      -c {channel} --bus-kwargs port={port} --key-file {key_file}'   # around the C FSW

Needs py-spy (the ``perf`` extra: ``pip install -e '.[perf]'``; root or ptrace permission to
read the children).
"""
from __future__ import annotations

import collections
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from bench.perf.loop_latency import add_run_arguments, lockstep_parser, run_flags, unique_bus

ROOT = Path(__file__).resolve().parents[2]

#: (role, how a process/thread is recognised, the function the lock-step loop runs under, its
#: file: py-spy names a function by its qualified name or, newer versions, by its bare name)
ROLES = (
    ("plant", "bench.commands.plant", "PlantLoop.run", "bench/loop/plant_node/process.py"),
    ("edt-fsw", "firmware_sim.process", "serve", "firmware_sim/shell.py"),
    ("recorder", None, "Recorder._run", "bench/loop/recorder/node.py"),
    ("ground link", None, "MavlinkLink._run", "bench/loop/ground/mavlink_link.py"),
    ("supervisor", None, "Supervisor._run", "bench/loop/supervisor.py"),
)


def _frame_name(frame: str, line: bool) -> str:
    """``func (path:line)`` -> ``func path`` (``:line`` kept when ``line``)."""
    if " (" not in frame:
        return frame
    func, where = frame.split(" (", 1)
    where = where.rstrip(")")
    return f"{func} {where if line else where.rsplit(':', 1)[0]}"


def _is_loop(frame: str, loop: str, path: str) -> bool:
    """True when a py-spy frame ``func (path:line)`` is the loop function ``loop`` of ``path``."""
    func, _, where = frame.partition(" (")
    return func in (loop, loop.rsplit(".", 1)[-1]) and where.split(":", 1)[0].endswith(path)


def _role(process: str, frames: list[str]) -> tuple[str, str, str] | None:
    """(role, loop function, its file) of a stack, or None when it is not one we profile."""
    for role, marker, loop, path in ROLES:
        if marker is not None and marker in process:
            return role, loop, path
    for role, marker, loop, path in ROLES:
        if marker is None and any(_is_loop(f, loop, path) for f in frames):
            return role, loop, path
    return None


def parse_raw(lines) -> dict:
    """Per role: loop samples, self samples per leaf line, inclusive samples per function."""
    out: dict = {}
    for text in lines:
        text = text.rstrip("\n")
        if not text or " " not in text:
            continue
        stack, count = text.rsplit(" ", 1)
        try:
            n = int(count)
        except ValueError:
            continue
        frames = stack.split(";")
        procs = [f for f in frames if f.startswith("process ")]
        rest = [f for f in frames if not f.startswith("process ")]
        found = _role(procs[-1] if procs else "", rest)
        if found is None or not any(_is_loop(f, found[1], found[2]) for f in rest):
            continue
        role = found[0]
        r = out.setdefault(role, {"samples": 0, "self": collections.Counter(),
                                  "incl": collections.Counter()})
        r["samples"] += n
        r["self"][_frame_name(rest[-1], True)] += n
        for name in {_frame_name(f, False) for f in rest}:
            r["incl"][name] += n
    return out


def _run(args, raw: Path, out: Path) -> dict:
    pyspy = shutil.which("py-spy") or str(Path(sys.executable).with_name("py-spy"))
    if not Path(pyspy).exists():
        raise SystemExit("error: py-spy is not installed (.venv/bin/python -m pip install -e "
                         "'.[perf]', or pip install py-spy)")
    cmd = [pyspy, "record", "--subprocesses", "--nonblocking", "--rate", str(args.rate),
           "--format", "raw", "--output", str(raw), "--",
           sys.executable, "-m", "bench.commands.run", "--json", "--rerun", "off",
           *run_flags(args), "--out", str(out), "--scenario", args.scenario, "--speed", "lockstep",
           "--duration", f"{args.duration:g}", *unique_bus(args.batch)]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if res.returncode != 0 or not (out / "summary.json").exists():
        print(res.stderr[-3000:], file=sys.stderr)
        raise SystemExit(f"error: the profiled run failed ({res.returncode}): {' '.join(cmd)}")
    behind = [ln for ln in res.stderr.splitlines() if "behind in sampling" in ln]
    summary = json.loads((out / "summary.json").read_text())
    return {"summary": summary, "behind": behind[-1] if behind else None}


def report(prof: dict, rate: int, steps: int, top: int) -> list[str]:
    lines = []
    for role, *_how in ROLES:
        r = prof.get(role)
        if not r:
            continue
        total = r["samples"]
        per_step = 1e6 / rate / max(steps, 1)
        lines.append(f"{role}: {total} samples in the loop = {total * per_step:.0f} us/step")
        lines.append(f"  {'self (innermost line)':<72} {'share':>6} {'us/step':>8}")
        for name, n in r["self"].most_common(top):
            lines.append(f"  {name[:72]:<72} {100 * n / total:5.1f}% {n * per_step:8.1f}")
        lines.append(f"  {'incl (function on the stack)':<72} {'share':>6} {'us/step':>8}")
        for name, n in _inclusive(r["incl"], total, top):
            lines.append(f"  {name[:72]:<72} {100 * n / total:5.1f}% {n * per_step:8.1f}")
    return lines


def _inclusive(incl: collections.Counter, total: int, top: int) -> list[tuple[str, int]]:
    """The top inclusive entries below 100 % (the loop's own callers are always 100 %)."""
    return [(k, n) for k, n in incl.most_common() if n < total][:top]


def main(argv=None) -> int:
    ap = lockstep_parser("step_profile", __doc__, 1200.0, "of the lock-step run")
    ap.add_argument("--rate", type=int, default=200, help="py-spy samples per second (200)")
    ap.add_argument("--top", type=int, default=12, help="rows per table (default 12)")
    add_run_arguments(ap, "run")       # with --fsw CMD only the Python processes are profiled
    ap.add_argument("--raw", type=Path, help="only read this py-spy raw file (needs --steps)")
    ap.add_argument("--steps", type=int, help="steps of the --raw run")
    ap.add_argument("--keep", type=Path, help="keep the raw profile in this file")
    ap.add_argument("--json", action="store_true", help="print the tables as JSON")
    args = ap.parse_args(argv)
    if args.rate < 1 or args.top < 1 or args.duration <= 0:
        print("error: --rate, --top and --duration must be positive", file=sys.stderr)
        return 2
    if args.raw is not None:
        if args.steps is None or not args.raw.exists():
            print("error: --raw needs an existing file and --steps", file=sys.stderr)
            return 2
        prof, steps, head = parse_raw(args.raw.open(errors="replace")), args.steps, f"profile {args.raw}"
    else:
        tmp = Path(tempfile.mkdtemp(prefix="step_profile_"))
        raw = tmp / "profile.txt"
        got = _run(args, raw, tmp / "run")
        s = got["summary"]
        steps = int(s["steps"])
        prof = parse_raw(raw.open(errors="replace"))
        head = (f"lock-step {s['sim_time_s']:g} s ({steps} steps) in {s['loop_wall_s']:.2f} s of "
                f"loop = {s['sim_per_wall']:.0f}x real time, {s['loop_wall_s'] / steps * 1e3:.2f}"
                f" ms/step; py-spy {args.rate}/s, host load {os.getloadavg()[0]:.2f}"
                + (f"; {got['behind']}" if got["behind"] else ""))
        if args.keep:
            shutil.copy(raw, args.keep)
        shutil.rmtree(tmp, ignore_errors=True)
    if args.json:
        print(json.dumps({"head": head, "steps": steps, "rate": args.rate, "roles": {
            k: {"samples": v["samples"], "self": v["self"].most_common(args.top),
                "incl": _inclusive(v["incl"], v["samples"], args.top)}
            for k, v in prof.items()}}))
        return 0
    print(head)
    print("\n".join(report(prof, args.rate, steps, args.top)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
