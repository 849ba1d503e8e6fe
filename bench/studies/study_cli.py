"""The command line the Monte Carlo studies share (:mod:`bench.studies.floors`,
:mod:`~bench.studies.restarts`, :mod:`~bench.studies.sensitivity`): the campaign's size, run
length and seed (:class:`bench.studies.montecarlo.MonteCarloConfig`, the paper's 300 runs of
1000 s by default), ``--json``, and progress on stderr. A study adds its own options."""
from __future__ import annotations

import argparse
import sys

from bench.options import add_json_argument, add_seed_argument


def study_parser(doc: str) -> argparse.ArgumentParser:
    """A parser described by the first line of ``doc`` with --runs, --duration, --seed and
    --json."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--runs", type=int, default=300, help="Monte Carlo runs (default 300, the "
                    "paper's)")
    ap.add_argument("--duration", type=float, default=1000.0,
                    help="simulated s per run (default 1000, the paper's)")
    add_seed_argument(ap, "the campaign's initial states and noise", default=1)
    add_json_argument(ap)
    return ap


def progress(message: str) -> None:
    """A study's progress line, on stderr (stdout holds the result)."""
    print(message, file=sys.stderr, flush=True)
