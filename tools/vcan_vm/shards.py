"""Split the vcan stage's bus tests into shards, one per User-Mode Linux guest.

Usage::

    python tools/vcan_vm/shards.py plan N [--durations FILE]     # N lines of module paths
    python tools/vcan_vm/shards.py record FILE WINDOWS.json...   # remember module durations

A UML guest has one virtual CPU, and its processes spend most of their wall time waiting for
the host (every guest syscall and page fault is a round trip through ptrace), not computing:
N guests side by side finish the stage in about 1/N of one guest's time. Each guest has its
own ``vcan0`` and its own candump, so each shard's recording is checked on its own.

``plan`` takes every ``hil_tests/test_*.py`` that carries ``mark.bus`` (the browser module
aside: it runs in ``make test-browser``) and hands whole modules out longest first, each to
the shard with the least work so far (a module's tests share module-scoped runs, so a module
never splits). A module's expected time is its sum of test windows in the last run that
recorded it (``record``: the ``windows.json`` of each guest, written by candump_windows.py),
else in the seed file committed beside this script (``durations.json``, measured on the
project's 2-core machine), else :data:`DEFAULT_S`. The durations only order the work: a wrong
figure makes the stage slower, never a test pass or fail.
"""
from __future__ import annotations

import json
import re
import sys
from pathlib import Path

from tool_cli import tool_parser

ROOT = Path(__file__).resolve().parents[2]
SEED = Path(__file__).with_name("durations.json")
#: Expected guest seconds of a module with no recorded duration.
DEFAULT_S = 60.0
_BUS = re.compile(r"pytest\.mark\.bus\b")
_BROWSER = re.compile(r"pytest\.mark\.browser\b")


def bus_modules(root: Path = ROOT) -> list[str]:
    """The test modules with bus tests, relative to ``root``, sorted."""
    out = []
    for path in sorted((root / "hil_tests").glob("test_*.py")):
        text = path.read_text(encoding="utf-8", errors="replace")
        if _BUS.search(text) and not _BROWSER.search(text):
            out.append(path.relative_to(root).as_posix())
    return out


def _load(path: Path | None) -> dict[str, float]:
    try:
        data = json.loads(path.read_text()) if path else {}
    except (OSError, ValueError):
        return {}
    return {k: float(v) for k, v in data.items()
            if isinstance(k, str) and isinstance(v, (int, float))} if isinstance(data, dict) else {}


def plan(n: int, modules: list[str], durations: dict[str, float]) -> list[list[str]]:
    """``modules`` in ``n`` shards of about equal expected time (module doc); empty shards
    are dropped."""
    shards: list[list[str]] = [[] for _ in range(n)]
    load = [0.0] * n
    for mod in sorted(modules, key=lambda m: (-durations.get(m, DEFAULT_S), m)):
        i = min(range(n), key=lambda j: (load[j], j))
        shards[i].append(mod)
        load[i] += durations.get(mod, DEFAULT_S)
    return [sorted(s) for s in shards if s]


def module_seconds(windows: list[dict]) -> dict[str, float]:
    """Sum of the test windows per module file (``nodeid`` up to ``::``) [s]."""
    out: dict[str, float] = {}
    for w in windows:
        mod = w["nodeid"].split("::")[0]
        out[mod] = out.get(mod, 0.0) + max(0.0, w["end_s"] - w["start_s"])
    return out


def main(argv=None) -> int:
    ap, sub = tool_parser(__doc__)
    p = sub.add_parser("plan", help="print N shards, one line of module paths each")
    p.add_argument("n", type=int)
    p.add_argument("--durations", type=Path, help="recorded durations (overrides the seed)")
    p.add_argument("--only", default="", help="space-separated module paths: shard only these "
                   "(the stage's default set, test_vcan.sh); default every bus module")
    r = sub.add_parser("record", help="merge the modules' durations of a run into FILE")
    r.add_argument("file", type=Path)
    r.add_argument("windows", type=Path, nargs="+")
    args = ap.parse_args(argv)
    if args.cmd == "plan":
        if not 1 <= args.n <= 16:
            print("error: shards: N must be in 1..16", file=sys.stderr)
            return 2
        durations = {**_load(SEED), **_load(args.durations)}
        modules = bus_modules()
        if args.only.split():
            unknown = sorted(set(args.only.split()) - set(modules))
            if unknown:
                print(f"error: shards: not bus test modules: {' '.join(unknown)}", file=sys.stderr)
                return 2
            modules = [m for m in modules if m in args.only.split()]
        for shard in plan(args.n, modules, durations):
            print(" ".join(shard))
        return 0
    seen: dict[str, float] = {}
    for path in args.windows:
        try:
            seen.update(module_seconds(json.loads(path.read_text())))
        except (OSError, ValueError, KeyError, TypeError) as exc:
            print(f"error: shards: {path}: {exc}", file=sys.stderr)
            return 1
    merged = {**_load(args.file), **{k: round(v, 1) for k, v in seen.items()}}
    args.file.parent.mkdir(parents=True, exist_ok=True)
    args.file.write_text(json.dumps(dict(sorted(merged.items())), indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
