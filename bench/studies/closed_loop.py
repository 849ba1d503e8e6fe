"""Closed-loop convergence of a scenario over sensor-noise seeds: declared vs truth-judged.

For each seed the compiled closed loop (:func:`bench.studies.active_deorbit.run_active_deorbit`:
the scenario's plant, the bus's reading format and noise, the flight software's one step with
the configuration ``edt-bench run`` hands edt-fsw -- its ``fsw.toml`` -- and the law acting on
the plant) runs ``--duration`` seconds.  Per run:

- **declared**: the first sample with FSW_HEALTH.CONVERGED (what the bus says), s;
- **truth-judged**: the first sample from which all four errors stay inside the band
  (0.3 deg, 0.01 deg/s) to the end, s (NaN: outside at the end);
- samples declared while the truth is outside the band (of all declared), and the largest
  angle error then.

No run is selected with the truth: every seed is reported.  The summary line's statistics over
the runs are unconditioned; "declared - truth-judged" is over all runs too.

    .venv/bin/python -m bench.studies.closed_loop [--scenario active] [--seeds 10]
        [--duration 300] [--json]
"""
from __future__ import annotations

import argparse
import json
import sys
import tomllib

import numpy as np

from bench.errors import BenchError
from bench.loop import scenario as scenario_mod
from bench.loop.plant_factory import build_plant
from bench.loop.supervisor import fsw_table
from bench.studies import mc_stats as S
from bench.studies.active_deorbit import run_active_deorbit
from bench.studies.active_kernels import TRACE_COLS
from firmware_sim.config import FSWConfig

_EST = [TRACE_COLS.index(c) for c in ("alpha_est_rad", "beta_est_rad", "alpha_rate_est_rad_s",
                                      "beta_rate_est_rad_s")]
_TRUTH = ("alpha_rad", "beta_rad", "alpha_rate_rad_s", "beta_rate_rad_s")


def setup(scenario: str):
    """(plant, FSWConfig) of the scenario as ``edt-bench run`` resolves it."""
    cfg = scenario_mod.resolve(scenario, environ={})
    plant = build_plant(cfg, progress=False)
    table = tomllib.loads(fsw_table(cfg))["fsw"]
    return plant, FSWConfig(**table).validate()


def one_run(plant, fsw_cfg: FSWConfig, seed: int, duration_s: int) -> dict:
    """The figures of the module doc for one noise seed."""
    res = run_active_deorbit(plant.system, plant.env, plant.initial, config=fsw_cfg,
                             sensors=plant.sensors.config, seed=seed, decimate_s=1.0,
                             max_days=duration_s / 86400.0, trace_steps=duration_s)
    tr, se = res.trace, res.series
    t_tr = tr[:, TRACE_COLS.index("t_s")]
    rows = np.searchsorted(se["t_s"], t_tr)          # the truth at each traced sample
    if np.any(rows >= se["t_s"].size) or not np.allclose(se["t_s"][rows], t_tr):
        raise BenchError("closed_loop: the series does not hold every traced sample")
    truth = np.stack([se[c][rows] for c in _TRUTH], axis=1)
    err = S.angle_errors(truth, tr[:, _EST])
    inside = S.inside_band(err)
    conv = tr[:, TRACE_COLS.index("converged")] > 0.5
    declared = float(t_tr[np.argmax(conv)]) if conv.any() else float("nan")
    judged = float(S._settle_time_s(inside[None])[0])
    bad = conv & ~inside
    return {"seed": seed, "declared_s": declared, "judged_s": judged,
            "declared_samples": int(conv.sum()), "declared_outside_band": int(bad.sum()),
            "max_angle_err_declared_deg": float(np.degrees(np.abs(err[conv, :2])).max())
            if conv.any() else None}


def _dist(v) -> str:
    f = np.asarray(v, dtype=float)
    ok = f[np.isfinite(f)]
    if not ok.size:
        return "never"
    return (f"median {np.median(ok):.0f}, max {ok.max():.0f} s, within 60 s "
            f"{int(np.sum(f <= 60))} of {f.size}" + (f", never {int(np.sum(~np.isfinite(f)))}"
                                                    if ok.size < f.size else ""))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="active")
    ap.add_argument("--seeds", type=int, default=10, help="noise seeds 0..N-1 (default 10)")
    ap.add_argument("--duration", type=int, default=300, help="s per run (default 300)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.seeds < 1 or args.duration < 10:
        ap.error("need --seeds >= 1 and --duration >= 10")
    try:
        plant, fsw_cfg = setup(args.scenario)
        runs = [one_run(plant, fsw_cfg, s, args.duration) for s in range(args.seeds)]
    except BenchError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({"scenario": args.scenario, "runs": runs}))
        return 0
    print(f"{args.scenario}: {args.seeds} noise seeds x {args.duration} s, compiled closed loop")
    print("| seed | declared (s) | truth-judged (s) | declared samples "
          "outside the band | max angle error while declared |")
    print("|---|---|---|---|---|")
    for r in runs:
        m = r["max_angle_err_declared_deg"]
        print(f"| {r['seed']} | {r['declared_s']:.0f} | {r['judged_s']:.0f} | "
              f"{r['declared_outside_band']} of "
              f"{r['declared_samples']} | "
              + ("–" if m is None else f"{m:.2f}°") + " |")
    print(f"declared: {_dist([r['declared_s'] for r in runs])}")
    print(f"truth-judged: {_dist([r['judged_s'] for r in runs])}")
    print(f"samples declared while outside the band: "
          f"{sum(r['declared_outside_band'] for r in runs)} in "
          f"{sum(r['declared_outside_band'] > 0 for r in runs)} runs")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
