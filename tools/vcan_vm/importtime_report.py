"""Summarise ``python -X importtime`` logs: where a process's start-up time goes.

Usage: python tools/vcan_vm/importtime_report.py FILE... [--top N]

For each log (stderr of ``-X importtime`` or ``PYTHONPROFILEIMPORTTIME=1``): the number of
modules, the sum of their own import times, that sum per top-level package (numpy, pandas,
the project's packages, ...), and the slowest direct imports (indentation level 0 and 1) with
their cumulative time. tools/vcan_vm/startup_profile.sh writes such logs inside the micro-VM.
"""
from __future__ import annotations

import argparse
import collections
import re
from pathlib import Path

LINE = re.compile(r"import time:\s+(\d+) \|\s+(\d+) \|( *)(\S+)")


def parse(path: Path) -> list[tuple[int, int, int, str]]:
    """(self us, cumulative us, level, module) per imported module, in log order."""
    rows = []
    for line in path.read_text(errors="replace").splitlines():
        m = LINE.match(line)
        if m:
            rows.append((int(m[1]), int(m[2]), (len(m[3]) - 1) // 2, m[4]))
    return rows


def report(path: Path, top: int) -> str:
    rows = parse(path)
    total = sum(r[0] for r in rows)
    per = collections.Counter()
    for own, _cum, _lvl, name in rows:
        per[name.split(".")[0]] += own
    out = [f"== {path}: {len(rows)} modules, {total / 1e6:.2f} s of imports"]
    out += [f"   {name:30s} {us / 1e6:8.2f} s  {100 * us / max(total, 1):5.1f} %"
            for name, us in per.most_common(top)]
    direct = sorted((r for r in rows if r[2] <= 1), key=lambda r: -r[1])[:top]
    out.append("   slowest direct imports (cumulative):")
    out += [f"   {'  ' * lvl}{name:30s} {cum / 1e6:8.2f} s" for _own, cum, lvl, name in direct]
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="+", type=Path)
    ap.add_argument("--top", type=int, default=12)
    args = ap.parse_args(argv)
    for path in args.files:
        print(report(path, args.top))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
