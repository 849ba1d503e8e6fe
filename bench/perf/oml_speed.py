"""Time the compiled bare-tether solver: prints microseconds per ``oml.solve_current`` call.

Run: ``.venv/bin/python -m bench.perf.oml_speed``. The inputs sweep the LEO range the
deorbit sees (E_m 5..250 V/km, n_e 1e9..3e12 m^-3, ideal cathode and a 10 V drop), so the
figure includes the root iterations of realistic cases, not one cached easy point.
"""
from __future__ import annotations

import os
import time

import numba
import numpy as np

from bench.plant import oml
from bench.plant.constants import COPPER_LENGTH_M, SIGMA_CU_S_M, WIRE_RADIUS_M


@numba.njit(cache=True)
def _loop(e_m, n_e, drop):
    acc = 0.0
    for k in range(e_m.shape[0]):
        i0, im, ced, pa = oml.solve_current(e_m[k], n_e[k], COPPER_LENGTH_M, WIRE_RADIUS_M,
                                            SIGMA_CU_S_M, 2.0, drop[k])
        acc += im
    return acc


def main(n_calls: int = 200_000) -> None:
    rng = np.random.default_rng(1)
    e_m = rng.uniform(5e-3, 0.25, n_calls)
    n_e = 10 ** rng.uniform(9.0, 12.5, n_calls)
    drop = np.where(rng.random(n_calls) < 0.5, 0.0, 10.0)
    t0 = time.perf_counter()
    _loop(e_m[:10], n_e[:10], drop[:10])
    t_compile = time.perf_counter() - t0
    t0 = time.perf_counter()
    c0 = time.process_time()
    _loop(e_m, n_e, drop)
    dt = time.perf_counter() - t0
    dc = time.process_time() - c0
    print(f"oml.solve_current: {1e6 * dt / n_calls:.2f} us/call wall, "
          f"{1e6 * dc / n_calls:.2f} us/call CPU over {n_calls} calls "
          f"(random LEO inputs, 2 strands, half with a 10 V cathode drop); "
          f"first call incl. compile/cache load {t_compile:.2f} s")
    for l in (0.44, 1.5, 3.0):
        e = 0.06
        l_star, _ = oml.characteristic_scales(e, 5e11, WIRE_RADIUS_M, SIGMA_CU_S_M)
        n = 5e11 * (l_star * l / COPPER_LENGTH_M) ** 1.5
        k = 50_000
        c0 = time.process_time()
        _loop(np.full(k, e), np.full(k, n), np.zeros(k))
        print(f"  l = {l:4.2f}: {1e6 * (time.process_time() - c0) / k:.2f} us/call CPU")


if __name__ == "__main__":
    print(f"(load average {os.getloadavg()[0]:.1f}: on a shared machine wall time per call is "
          "inflated by contention; CPU time is the cost)")
    main()
