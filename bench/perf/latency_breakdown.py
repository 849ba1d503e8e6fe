"""Where a paced run's latency goes, step by step: a run folder's ``bus.log`` and ``truth.npz``.

The latency (``TAM_SC`` emitted -> the plant's switch unit took the command, the summary's
``latency_ms``) is cut into four segments:

* ``plant sends``: ``TAM_SC`` -> ``SIM_TIME`` of the step on the wire (the plant's frames and
  their PDUs, sent back to back);
* ``flight software``: ``SIM_TIME`` -> ``EDT_SWITCH_CMD`` of the step on the wire (the last
  PDU, the flight software's receive, cycle and send);
* ``plant wakes``: the command on the wire -> the plant has read it;
* ``plant takes``: read -> the switch unit took it (decode, MAC, plausibility).

The first two are the recorder's kernel receive times (``bus.log``; a loopback datagram is
delivered to every socket during its ``sendto``), the last is the plant's clock
(``truth.npz`` ``cmd_rx_ns``, ``cmd_apply_ns``); ``plant wakes`` is the plant's read time less
``emit_ns`` less the first two (the two clocks meet only in differences: ``emit_ns`` is taken
just before ``TAM_SC``'s send). Steps without all of it (step 0, the handshake; a lost or late
command) are left out and counted. It prints p50 / p90 / p99 / max of each segment and of
the whole, and the worst steps with their segments.

usage:
  python -m bench.perf.latency_breakdown runs/<ts>
  python -m bench.perf.latency_breakdown runs/<ts> --worst 10 --json
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

SEGMENTS = ("plant sends", "flight software", "plant wakes", "plant takes", "total")


def breakdown(run_dir: str | Path) -> dict:
    """The segments [ms] of every complete step of ``run_dir`` (module docstring):
    ``{"steps": [...], "segments": {name: [ms, ...]}, "left_out": n}``."""
    from bench.replay.log import read_log
    from protocols.codec import Codec

    run = Path(run_dir)
    log = read_log(run / "bus.log", Codec())
    with np.load(run / "truth.npz") as z:
        emit, rx, apply = (np.asarray(z[c], dtype=np.int64)
                           for c in ("emit_ns", "cmd_rx_ns", "cmd_apply_ns"))
    wire = {}
    for step in log.steps:
        tam = next((r.t_s for r in step.inputs if r.name == "TAM_SC"), None)
        sim = next((r.t_s for r in reversed(step.inputs) if r.name == "SIM_TIME"), None)
        cmd = next((r.t_s for r in step.answers if r.name == "EDT_SWITCH_CMD"), None)
        if None not in (tam, sim, cmd) and tam <= sim <= cmd:
            wire[step.k] = (tam, sim, cmd)
    steps, seg = [], {name: [] for name in SEGMENTS}
    n = len(emit)
    for k in range(1, n):
        if k not in wire or emit[k] <= 0 or rx[k] < emit[k] or apply[k] < rx[k]:
            continue
        tam, sim, cmd = wire[k]
        sends, fsw = (sim - tam) * 1e3, (cmd - sim) * 1e3
        read = (rx[k] - emit[k]) / 1e6
        parts = (sends, fsw, read - sends - fsw, (apply[k] - rx[k]) / 1e6,
                 (apply[k] - emit[k]) / 1e6)
        steps.append(k)
        for name, v in zip(SEGMENTS, parts):
            seg[name].append(float(v))
    return {"run": str(run), "steps": steps, "segments": seg, "left_out": max(n - 1, 0) - len(steps)}


def percentiles(values) -> dict:
    v = np.asarray(values, float)
    if v.size == 0:
        return {"p50": None, "p90": None, "p99": None, "max": None, "n": 0}
    p50, p90, p99 = np.percentile(v, [50, 90, 99])
    return {"p50": float(p50), "p90": float(p90), "p99": float(p99), "max": float(v.max()),
            "n": int(v.size)}


def report(b: dict, worst: int) -> dict:
    total = np.asarray(b["segments"]["total"])
    order = np.argsort(-total)[:worst] if total.size else []
    return {"run": b["run"], "left_out": b["left_out"],
            "segments_ms": {name: percentiles(v) for name, v in b["segments"].items()},
            "worst": [{"step": b["steps"][i],
                       **{name: round(b["segments"][name][i], 3) for name in SEGMENTS}}
                      for i in order]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.perf.latency_breakdown",
                                 description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir", help="a run folder of edt-bench run (bus.log, truth.npz)")
    ap.add_argument("--worst", type=int, default=5, help="the slowest steps to list (default 5)")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = ap.parse_args(argv)
    run = Path(args.run_dir)
    missing = [f for f in ("bus.log", "truth.npz") if not (run / f).is_file()]
    if missing:
        print(f"error: {run}: no {' or '.join(missing)} (a run folder of edt-bench run)",
              file=sys.stderr)
        return 2
    from bench.errors import BenchError
    try:
        rep = report(breakdown(run), max(args.worst, 0))
    except (BenchError, OSError, KeyError, ValueError) as exc:
        print(f"error: {run}: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(rep))
        return 0
    n = rep["segments_ms"]["total"]["n"]
    print(f"{run}: {n} steps ({rep['left_out']} left out: the handshake, lost or late commands)")
    print(f"  {'segment [ms]':<16} {'p50':>7} {'p90':>7} {'p99':>7} {'max':>7}")
    for name, p in rep["segments_ms"].items():
        if p["n"]:
            print(f"  {name:<16} {p['p50']:7.3f} {p['p90']:7.3f} {p['p99']:7.3f} {p['max']:7.3f}")
    if rep["worst"]:
        print("  the slowest steps: " + "; ".join(
            f"{w['step']}: {w['total']:.2f} = " + " + ".join(f"{w[s]:.2f}" for s in SEGMENTS[:4])
            for w in rep["worst"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
