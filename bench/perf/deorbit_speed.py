"""Wall time of the full passive deorbit (650 → 200 km, libration, PyIRI, IGRF 10, exact OML).

Usage::

    .venv/bin/python -m bench.perf.deorbit_speed [--repeats 3] [--dt-s 20] [--json]

Prints the wall time (min / median over ``--repeats``, after one warm-up that loads the
numba cache), the sim/real ratio, RK4 steps per second, the Plant.step cost of the closed
loop, and where the time goes: each njit kernel of a step is timed alone inside a compiled
loop over the same number of calls the deorbit makes (4 IGRF field evaluations per step:
one at the step start reused by RK4 stage 1, three more stages; one n_e lookup; one OML solve
when E_m > 0; the RK4 arithmetic with gravity, J2 and both torques; the per-step libration
statistics). The shares are of the measured deorbit wall time; the rest is loop overhead.

The ionosphere grid must be cached (``edt-bench ionosphere`` builds it); this script never
builds it silently. The machine's load is printed because the figures scale with it.
"""
from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time

import numba
import numpy as np

from bench.perf import figures
from bench.plant import simulator as S
from bench.plant.kernels import electron_density_m3, rk4_field_held
from bench.plant.igrf import b_eci_nt
from bench.plant.libration import angles_from_state, mean_motion_rad_s, v_tilde
from bench.plant.oml import solve_current
from bench.plant.orbit import circular_state


@numba.njit(cache=True)
def _loop_igrf(rs, ts, g, h, nmax, gmst0_rad, n):
    acc = 0.0
    m = rs.shape[0]
    for k in range(n):
        acc += b_eci_nt(rs[k % m], ts[k % m], gmst0_rad, g, h, nmax)[0]
    return acc


@numba.njit(cache=True)
def _loop_ne(rs, ts, gmst0_rad, ut0, ion, n):
    acc = 0.0
    m = rs.shape[0]
    for k in range(n):
        acc += electron_density_m3(ion, rs[k % m], ts[k % m], gmst0_rad, ut0)
    return acc


@numba.njit(cache=True)
def _loop_oml(e_m, n_e, length, r_w, sigma, n_str, n):
    acc = 0.0
    m = e_m.shape[0]
    for k in range(n):
        acc += solve_current(e_m[k % m], n_e[k % m], length, r_w, sigma, n_str, 0.0)[1]
    return acc


@numba.njit(cache=True)
def _loop_rk4_no_field(y0, p, b, n):
    # kernels.rk4_held_current's arithmetic with a fixed field: the integrator's own cost
    y = y0.copy()
    for _ in range(n):
        y = rk4_field_held(y, 20.0, 0.07, 9.0, p, b)
    return y[0]


@numba.njit(cache=True)
def _loop_stats(y, n):
    acc = 0.0
    for _ in range(n):
        a, b, ad, bd = angles_from_state(y[0:3], y[3:6], y[6:9], y[9:12])
        acc += v_tilde(a, b, ad, bd, mean_motion_rad_s(y[0:3]))
    return acc


def _timed(fn, *args):
    fn(*args[:-1], 10)      # compile / load
    t0 = time.perf_counter()
    fn(*args)
    return time.perf_counter() - t0


def _full_deorbits(env, dt_s, repeats):
    """One warm-up (loads or compiles every kernel: a 650 -> 640 km run), then ``repeats``
    timed full deorbits; returns (walls_s, the last result)."""
    S.run_deorbit(environment=env, dt_s=dt_s, alt_end_m=640e3, clock=time.perf_counter)
    walls, res = [], None
    for _ in range(max(1, repeats)):
        res = S.run_deorbit(environment=env, dt_s=dt_s, clock=time.perf_counter)
        walls.append(res.summary["wall_s"])
    return walls, res


def _kernel_times_s(env, summary):
    """Each kernel alone in a compiled loop over the number of calls the deorbit made."""
    steps = summary["steps"]
    m = 2000
    rng = np.random.default_rng(1)
    rs = np.array([circular_state(rng.uniform(200e3, 650e3), math.radians(65), 0.0,
                                  rng.uniform(0, 2 * math.pi))[0] for _ in range(m)])
    ts = rng.uniform(0, 1e7, m)
    f = env.field
    sysp = S.SystemParams(**summary["system"])
    pv = sysp.vector()
    e_m = rng.uniform(0.01, 0.15, m)
    n_e = 10 ** rng.uniform(10, 12, m)
    n_oml = int(round(steps * (1 - summary["fraction_em_nonpositive"])))
    y0 = S.InitialState(alpha_rad=0.02, beta_rad=0.1).vector()
    b = np.array([1e-5, -2e-5, 2.5e-5])
    return {
        "igrf (4 per step)": _timed(_loop_igrf, rs, ts, f.g, f.h, f.nmax, f.gmst0_rad, 4 * steps),
        "ionosphere (1 per step)": _timed(_loop_ne, rs, ts, f.gmst0_rad, 0.0,
                                          env.ionosphere.params, steps),
        "oml (1 per step with E_m > 0)": _timed(_loop_oml, e_m, n_e, sysp.copper_length_m,
                                                sysp.wire_radius_m, sysp.sigma_s_m,
                                                float(sysp.n_strands), n_oml),
        "rk4 arithmetic (gravity+J2, torques)": _timed(_loop_rk4_no_field, y0, pv, b, steps),
        "libration statistics": _timed(_loop_stats, y0, steps),
    }


def _plant_costs_us(env):
    """The closed loop's costs: Plant.step(1 s), and truth() + measure(), in us per call."""
    plant = S.Plant(environment=env)
    plant.step(1.0)
    step_s = figures.per_call_s(lambda: plant.step(1.0), 2000)
    return step_s * 1e6, figures.per_call_s(lambda: (plant.truth(), plant.measure()), 500) * 1e6


def _print_report(out, f107, dt_s):
    print(f"passive deorbit 650 -> 200 km, F10.7 = {f107:g}, dt = {dt_s:g} s: "
          f"{out['deorbit_days']:.1f} days, {out['steps']} RK4 steps")
    print(f"  wall       min {out['wall_s_min']:.1f} s, median {out['wall_s_median']:.1f} s over "
          f"{out['repeats']} run(s)  (load average {out['loadavg_1min_start']:.1f} -> "
          f"{out['loadavg_1min_end']:.1f} on {out['cpus']} CPUs)")
    print(f"  sim/real   {out['sim_real_ratio']:.3g}x;  {out['steps_per_s']:.0f} steps/s, "
          f"{out['us_per_step']:.1f} us/step")
    print(f"  loop plant Plant.step(1 s) {out['plant_step_1s_us']:.1f} us; truth()+measure() "
          f"{out['plant_truth_plus_measure_us']:.1f} us")
    print("  where the time goes (each kernel alone, same number of calls):")
    parts = out["kernel_s"]
    for k, v in out["share_of_wall"].items():
        extra = f"  ({parts[k]:.2f} s)" if k in parts else ""
        print(f"    {k:40s} {100 * v:5.1f} %{extra}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=1, help="timed full deorbits (default 1)")
    ap.add_argument("--dt-s", type=float, default=20.0, help="RK4 step (default 20 s)")
    ap.add_argument("--f107", type=float, default=150.0)
    ap.add_argument("--json", action="store_true", help="one JSON object on stdout")
    args = ap.parse_args(argv)

    from bench.plant import ionosphere as io
    from bench.plant.constants import EPOCH_DEFAULT_ISO
    from datetime import datetime
    epoch = datetime.fromisoformat(EPOCH_DEFAULT_ISO)
    if not io.cache_path(epoch.date(), args.f107).exists():
        print(f"error: no cached ionosphere grid for {epoch.date()} F10.7={args.f107:g}; run "
              f"'edt-bench ionosphere --date {epoch.date()} --f107 {args.f107:g}' first",
              file=sys.stderr)
        return 2
    env = S.Environment.build(epoch=epoch, f107=args.f107, progress=False)
    load0 = os.getloadavg()[0]
    walls, res = _full_deorbits(env, args.dt_s, args.repeats)
    s = res.summary
    wall_min = min(walls)
    parts = _kernel_times_s(env, s)
    plant_step_us, truth_measure_us = _plant_costs_us(env)
    out = {
        "deorbit_days": s["deorbit_days"], "dt_s": args.dt_s, "steps": s["steps"],
        "wall_s_min": wall_min, "wall_s_median": statistics.median(walls),
        "repeats": len(walls),
        "sim_real_ratio": s["simulated_days"] * 86400.0 / wall_min,
        "steps_per_s": s["steps"] / wall_min,
        "us_per_step": wall_min / s["steps"] * 1e6,
        "plant_step_1s_us": plant_step_us,
        "plant_truth_plus_measure_us": truth_measure_us,
        "share_of_wall": {k: v / wall_min for k, v in parts.items()},
        "kernel_s": parts,
        "loadavg_1min_start": load0, "loadavg_1min_end": os.getloadavg()[0],
        "cpus": os.cpu_count(),
    }
    out["share_of_wall"]["other (loop, calls, allocation)"] = max(
        0.0, 1.0 - sum(out["share_of_wall"].values()))
    return figures.show(out, args.json, lambda: _print_report(out, args.f107, args.dt_s))


if __name__ == "__main__":
    sys.exit(main())
