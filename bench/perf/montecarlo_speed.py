"""Wall time of the Table 1 Monte Carlo and its ratio to a straightforward per-run loop.

- compiled: :func:`bench.studies.montecarlo.run_campaign` (numba prange over runs; plant truth and
  EKF in one kernel), the full campaign (default 300 runs x 1000 s, EKF RK4 at 0.005 s);
  measured after a warm-up call so compile/cache-load time is printed apart;
- straightforward: a Python loop per run and per second over the bench's objects --
  ``bench.plant.simulator.Plant.step(1.0)`` for the truth, ``firmware_sim.cycle.FlightSoftware``
  for the EKF (the same compiled predict/update, driven from Python), noise from numpy --
  measured on ``--loop-runs`` runs of ``--loop-duration`` s and EXTRAPOLATED linearly to the
  full campaign (said so in the output).

    .venv/bin/python -m bench.perf.montecarlo_speed [--runs 300] [--duration 1000] [--json]
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from bench.perf import figures


def straightforward_loop(cfg, n_runs: int, duration_s: float) -> float:
    """Wall seconds of the per-run Python loop for ``n_runs`` runs of ``duration_s``."""
    from bench.studies import montecarlo as mc
    from bench.plant.libration import r_ts
    from bench.plant.parameters import SystemParams
    from bench.plant.simulator import Plant
    from firmware_sim.cycle import FlightSoftware

    setup = mc._Setup(cfg)
    sysp = SystemParams.from_system(None)
    children = np.random.SeedSequence(cfg.seed).spawn(cfg.runs)
    w0 = cfg.fsw.omega0_resolved_rad_s
    t0 = time.perf_counter()
    for i in range(n_runs):
        init, noise = mc.run_inputs(cfg, children[i], w0)
        plant = Plant(sysp, setup.env, init, None, seed=i)
        fsw = FlightSoftware(cfg.fsw)
        for k in range(int(duration_s) + 1):
            tr = plant.truth()
            b_orb = np.array(tr["b_orb_nt"])
            b_tet = r_ts(tr["alpha_rad"], tr["beta_rad"]) @ b_orb
            fsw.cycle(float(k), b_orb + noise[0, k], b_tet + noise[1, k],
                      tr["current_a"] * 1e3)
            plant.step(1.0)
    return time.perf_counter() - t0


def _print(out: dict) -> None:
    wall, loop_full = out["wall_s"], out["loop_extrapolated_s"]
    print(f"Monte Carlo {out['runs']} runs x {out['duration_s']:g} s, EKF RK4 at "
          f"{out['ekf_step_s']} s: {wall:.1f} s wall ({out['executed']}; warm-up/compile "
          f"{out['warmup_s']:.1f} s not included)")
    print(f"straightforward per-run Python loop (Plant.step + FlightSoftware.cycle): "
          f"{out['loop_measured_s']:.1f} s measured for {out['loop_measured_runs']} runs x "
          f"{out['loop_measured_duration_s']:g} s, EXTRAPOLATED to the full campaign: "
          f"{loop_full:.0f} s ({loop_full / 60:.1f} min) -> ratio {loop_full / wall:.1f}x")


def main(argv=None) -> int:
    from bench.studies import montecarlo as mc

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=300)
    ap.add_argument("--duration", type=float, default=1000.0)
    ap.add_argument("--loop-runs", type=int, default=2)
    ap.add_argument("--loop-duration", type=float, default=100.0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    cfg = mc.MonteCarloConfig(runs=args.runs, duration_s=args.duration)
    t0 = time.perf_counter()
    mc.run_campaign(mc.MonteCarloConfig(runs=2, duration_s=5.0, skip_s=1.0))
    warm_s = time.perf_counter() - t0
    res = mc.run_campaign(cfg)
    wall = res["wall_s"]
    loop_s = straightforward_loop(cfg, args.loop_runs, args.loop_duration)
    per_run_sample = loop_s / (args.loop_runs * (args.loop_duration + 1))
    loop_full = per_run_sample * args.runs * (args.duration + 1)
    out = {"runs": args.runs, "duration_s": args.duration, "ekf_step_s": cfg.fsw.step_s,
           "wall_s": wall, "executed": res["executed"], "warmup_s": warm_s,
           "loop_measured_s": loop_s, "loop_measured_runs": args.loop_runs,
           "loop_measured_duration_s": args.loop_duration,
           "loop_extrapolated_s": loop_full, "speedup": loop_full / wall}
    return figures.show(out, args.json, lambda: _print(out))


if __name__ == "__main__":
    raise SystemExit(main())
