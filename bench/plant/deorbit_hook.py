"""The deorbit with a Python control hook: the :class:`~bench.plant.plant.Plant` stepped at 1 s.

Each step the controller gets the sensor readings and decides the switch (the path of
``edt-bench deorbit --control active --active-engine python``: slow, for cross-checks against
the compiled loop). The statistics, the series and the stop rule are those of the passive loop
(:mod:`bench.plant.deorbit_stats`).
"""
from __future__ import annotations

import math

import numpy as np

from bench.plant import constants as C
from bench.plant.deorbit_stats import (ST_STEPS, DeorbitResult, accumulate, close_block,
                                       deorbit_summary, new_series, new_stats, report_progress,
                                       series_dict, store_row, track_libration)
from bench.plant.libration import mean_motion_rad_s, v_tilde
from bench.plant.plant import Plant

REPORT_EVERY_STEPS = 21600          # progress every 0.25 day, like the compiled chunks


# 11 parameters: run_deorbit's validated arguments, passed on as they are.
def run_controlled(sysp, env, init, alt_end_m, decimate_s, max_days, progress, controller,
                   sensors, seed, clock):
    """Active-control deorbit: 1 s steps, ``controller.step(t_s, tam_sc_nt, tam_tet_nt,
    current_a, tam_sc_status, tam_tet_status) -> bool`` decides the switch every step
    (arguments as ``run_deorbit``)."""
    plant = Plant(sysp, env, init, sensors, seed)
    dec_every = max(1, int(round(decimate_s)))
    n_max = int(math.ceil(max_days * 86400.0 - 1e-9))
    out = new_series(n_max, dec_every)
    n_out = 0
    r0 = float(np.linalg.norm(plant.y[0:3]))
    stats = new_stats(r0)
    a_end = C.R_EARTH_M + alt_end_m
    wall0 = clock()
    k = 0
    while k < n_max:
        m = plant.measure()
        closed = bool(controller.step(plant.t_s, m["tam_sc_nt"], m["tam_tet_nt"],
                                      m["current_a"], m["tam_sc_status"], m["tam_tet_status"]))
        if closed != plant.switch_closed:
            plant.set_switch(closed)
        el = plant.electrodynamics
        y = plant.y
        alt = math.sqrt(y[0] * y[0] + y[1] * y[1] + y[2] * y[2]) - C.R_EARTH_M
        accumulate(stats, plant.t_s, 1.0, alt, el, alt_end_m)
        if k % dec_every == 0:
            # libration statistics from the decimated samples only (the Python loop's cost;
            # a 60 s sample of a ~3000 s libration misses a peak by < 0.2 %)
            alpha, beta, alpha_rate, beta_rate = plant.angles()
            vt = v_tilde(alpha, beta, alpha_rate, beta_rate, mean_motion_rad_s(y[0:3]))
            track_libration(stats, plant.t_s, alpha, beta, vt)
            store_row(out[n_out], plant.t_s, alt, alpha, beta, alpha_rate, beta_rate, vt, el,
                      plant.switch_closed)
            n_out += 1
        plant.step(1.0)
        k += 1
        stats[ST_STEPS] = k
        if close_block(stats, plant.t_s, alt_end_m):
            break
        if progress is not None and k % REPORT_EVERY_STEPS == 0:
            report_progress(progress, stats, init, r0, a_end, plant.t_s, clock() - wall0)
    wall = clock() - wall0
    result = deorbit_summary(sysp, init, alt_end_m, plant.t_s, plant.y, stats, wall, 1.0, k)
    return DeorbitResult(result, series_dict(out, n_out))
