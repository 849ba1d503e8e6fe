"""Compute time of one flight-software cycle (predict 200 RK4 substeps + update + law).

Prints p50/p99/max in microseconds over N cycles of a synthetic 1 Hz run (the compiled
functions are warmed up first, so compile/cache-load time is excluded and printed apart).

    .venv/bin/python -m bench.perf.fsw_cycle [--cycles 3000] [--step-s 0.005]
"""
from __future__ import annotations

import argparse
import math
import time

import numpy as np

from bench.perf import figures
from firmware_sim import ekf, model
from firmware_sim.config import FSWConfig
from firmware_sim.options import add_fsw_arguments, fsw_overrides
from firmware_sim.cycle import FlightSoftware


def synthetic_inputs(cfg: FSWConfig, cycles: int, seed: int = 1) -> list[tuple]:
    """The cycles' inputs ``(t_s, tam_sc_nt, tam_tet_nt, current_ma)`` of a synthetic 1 Hz run:
    a libration from 2/5 deg propagated by the flight model itself, a dipole-like field, 50 nT
    TAM noise, 66 mA (the flight software's commands do not feed back: the same inputs for
    any flight software, e.g. bench.perf.fsw_c_cycle's C one)."""
    rng = np.random.default_rng(seed)
    x = np.array([math.radians(2), math.radians(5), 0.0, 0.0])
    p = model.make_params(cfg.omega0_resolved_rad_s, cfg.inertia_kg_m2, cfg.d_ed_m,
                          cfg.conductive_length_m, 0.04)
    out = []
    for k in range(cycles):
        u = cfg.omega0_resolved_rad_s * k
        b = 2.5e-5 * np.array([-2 * 0.9 * math.sin(u), 0.9 * math.cos(u), -0.42])
        sc = b * 1e9 + rng.normal(0, 50, 3)
        tet = ekf.rts(x[0], x[1]) @ b * 1e9 + rng.normal(0, 50, 3)
        out.append((float(k), sc, tet, 66.0))         # EDT_HK current, mA
        x = model.rk4_propagate(x, p, b, 0.005, 200)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=3000)
    add_fsw_arguments(ap, ["step_s"])
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    cfg = FSWConfig(**fsw_overrides(args))
    t0 = time.perf_counter()
    warm = FlightSoftware(cfg)
    warm.cycle(0.0, [2e4, 1e3, -2e4], [2e4, 1e3, -2e4], 50.0)
    warm.cycle(1.0, [2e4, 1e3, -2e4], [2e4, 1e3, -2e4], 50.0)
    load_s = time.perf_counter() - t0
    fsw = FlightSoftware(cfg)
    dt_ns = []
    for t_s, sc, tet, cur in synthetic_inputs(cfg, args.cycles):
        t = time.perf_counter_ns()
        fsw.cycle(t_s, sc, tet, cur)
        dt_ns.append(time.perf_counter_ns() - t)
    us = np.array(dt_ns) / 1e3
    out = {"cycles": args.cycles, "step_s": cfg.step_s, "substeps": round(1 / cfg.step_s),
           "p50_us": float(np.percentile(us, 50)), "p99_us": float(np.percentile(us, 99)),
           "max_us": float(us.max()), "warmup_s": load_s}
    return figures.show(out, args.json, lambda: print(
        f"fsw cycle ({out['substeps']} RK4 substeps + update + law), {args.cycles} cycles: "
        f"p50 {out['p50_us']:.1f} us, p99 {out['p99_us']:.1f} us, max {out['max_us']:.1f} us "
        f"(first-call compile/cache load {load_s:.2f} s)"))


if __name__ == "__main__":
    raise SystemExit(main())
