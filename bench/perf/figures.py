"""What the benchmarks of bench/perf share around their measurement: the command line of
``python -m bench.perf.NAME`` (its module docstring as the help, ``--json``), counts below 1
refused with an ``error:`` line, the figures printed as one JSON object or as text, and the
mean cost of one call."""
from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable


def parser(module: str, doc: str) -> argparse.ArgumentParser:
    """The parser of ``python -m MODULE``: ``doc`` (the module docstring) as its description,
    with ``--json``."""
    ap = argparse.ArgumentParser(prog=f"python -m {module}", description=doc,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    return ap


def at_least_one(args: argparse.Namespace, *names: str) -> bool:
    """True when every count ``names`` (the options' dest names) is >= 1; else False, after
    ``error: --a and --b must be at least 1`` on stderr (the caller exits 2)."""
    if all(getattr(args, n) >= 1 for n in names):
        return True
    flags = " and ".join("--" + n.replace("_", "-") for n in names)
    print(f"error: {flags} must be at least 1", file=sys.stderr)
    return False


def count_and_repeats(module: str, doc: str, argv, count: str, default: int, what: str,
                      repeats: int, repeats_what: str) -> argparse.Namespace | None:
    """The arguments of a benchmark that repeats a count of operations: ``--COUNT N`` (``what``,
    default ``default``) and ``--repeats`` (``repeats_what``, default ``repeats``) besides
    ``--json``; None (after an ``error:`` line) when one is below 1."""
    ap = parser(module, doc)
    ap.add_argument(f"--{count}", type=int, default=default, help=f"{what} (default {default})")
    ap.add_argument("--repeats", type=int, default=repeats,
                    help=f"{repeats_what} (default {repeats})")
    args = ap.parse_args(argv)
    return args if at_least_one(args, count, "repeats") else None


def show(fig, as_json: bool, text: Callable[[], None]) -> int:
    """Print ``fig`` as one JSON object (``--json``), else ``text()`` prints it; exit code 0."""
    if as_json:
        print(json.dumps(fig))
    else:
        text()
    return 0


def per_call_s(fn: Callable[[], object], n: int) -> float:
    """The mean wall time of ``fn()`` over ``n`` calls in a row, s (warm it up first)."""
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n
