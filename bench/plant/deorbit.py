"""The passive deorbit: 650 → 200 km with libration (not orbit-averaged), compiled in chunks.

:func:`run_deorbit` runs the whole deorbit in chunked njit calls (~0.25 day each, so Python can
draw a progress bar between them) and stops when the mean altitude over one orbit,
``mean(|r|) − R_EARTH_M``, falls to ``alt_end_m`` (the time is interpolated between the
mid-times of the last two one-orbit blocks; :mod:`bench.plant.deorbit_stats`). With a
``controller`` it hands over to the Python-hook loop of :mod:`bench.plant.deorbit_hook`.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from bench.errors import BenchError
from bench.plant import constants as C
from bench.plant.deorbit_hook import run_controlled
from bench.plant.deorbit_stats import (ST_STEPS, ST_STOPPED, DeorbitResult, accumulate,
                                       close_block, deorbit_summary, new_series, new_stats,
                                       no_clock, report_progress, series_dict, store_row,
                                       track_libration)
from bench.plant.kernels import EL_C_ED, EL_I_MEAN, electrodynamics, rk4_held_current
from bench.plant.libration import angles_from_state, mean_motion_rad_s, v_tilde
from bench.plant.parameters import P_CM, Environment, InitialState, SystemParams


def check_run(where, init, alt_end_m, **positive):
    """Raise :class:`BenchError` unless every ``positive`` value is finite and > 0 and the end
    altitude lies between 0 and the start altitude; ``where`` names the caller."""
    for name, val in positive.items():
        if not (math.isfinite(val) and val > 0):
            raise BenchError(f"{where}: {name} must be a finite value > 0 (got {val!r})")
    if not (0.0 < alt_end_m < init.alt_m):
        raise BenchError(f"{where}: the end altitude must be between 0 and the start "
                         f"altitude {init.alt_m / 1e3:g} km (got {alt_end_m / 1e3:g} km)")


# 12 keyword parameters with defaults: the passive run's knobs and the Python hook's, one
# entry point for both (the CLI and the tests name what they set).
def run_deorbit(system=None, environment=None, initial=None, dt_s=20.0, alt_end_m=C.ALT_END_M,
                decimate_s=60.0, max_days=400.0, progress=None, controller=None,
                sensors=None, seed=0, clock=None):
    """The passive deorbit with libration (not orbit-averaged) until the one-orbit mean
    altitude reaches ``alt_end_m``.

    Parameters
    ----------
    system, environment, initial
        ``design.TetherSystem`` or ``SystemParams`` (None: the paper's optimized system),
        ``Environment`` (None: ``Environment.build()``), ``InitialState`` (None: defaults).
    dt_s : float
        Fixed RK4 step (s). 20 s resolves the ~50 min libration and the 97 min orbit
        (step-halving test in test_simulator.py). With a ``controller`` the step is 1 s.
    alt_end_m : float
        End altitude (m) of the one-orbit mean.
    decimate_s : float
        Interval of the stored series (s).
    max_days : float
        Give up (``reached = False``) after this many simulated days.
    progress : callable(fraction, info_dict) or None
        Called after each chunk (~0.25 day); fraction from the decay of a^{5/2} (Eq. 12 is
        linear in it), so it advances roughly uniformly in time.
    controller : object with ``step(t_s, tam_sc_nt, tam_tet_nt, current_a) -> bool``
        Active control hook: the plant steps at 1 s and each step asks the controller
        whether the circuit is closed, giving it the sensor readings (sensors.py).
    sensors, seed
        ``SensorConfig`` and noise seed of the controller's readings (with a controller only).
    clock : callable() -> float seconds, or None
        Injected wall clock (e.g. ``time.perf_counter``) for ``wall_s`` and the speed
        figures; the plant core reads no clock itself (None: those figures are None).

    Returns
    -------
    DeorbitResult
        ``summary`` (:func:`bench.plant.deorbit_stats.deorbit_summary`) and the decimated
        ``series`` (:data:`bench.plant.deorbit_stats.OUT_COLS`).
    """
    clock = clock if clock is not None else no_clock
    sysp = SystemParams.from_system(system)
    env = environment if environment is not None else Environment.build()
    init = initial if initial is not None else InitialState()
    check_run("run_deorbit", init, alt_end_m, dt_s=dt_s, decimate_s=decimate_s,
              max_days=max_days)
    if controller is not None:
        return run_controlled(sysp, env, init, alt_end_m, decimate_s, max_days, progress,
                              controller, sensors, seed, clock)
    return _run_passive(sysp, env, init, dt_s, alt_end_m, decimate_s, max_days, progress,
                        clock)


def _run_passive(sysp, env, init, dt_s, alt_end_m, decimate_s, max_days, progress, clock):
    """:func:`run_deorbit` without a controller: compiled chunks of ~0.25 day at ``dt_s``."""
    p = sysp.vector()
    kargs = env.kernel_args()
    y = init.vector()
    t = 0.0
    dec_every = max(1, int(round(decimate_s / dt_s)))
    n_max = int(math.ceil(max_days * 86400.0 / dt_s - 1e-9))
    out = new_series(n_max, dec_every)
    r0 = float(np.linalg.norm(y[0:3]))
    stats = new_stats(r0)
    a_end = C.R_EARTH_M + alt_end_m
    chunk = max(1, int(round(0.25 * 86400.0 / dt_s)))
    n_out = 0
    wall0 = clock()
    steps = 0
    while steps < n_max and stats[ST_STOPPED] == 0.0:
        n = min(chunk, n_max - steps)
        t, y, n_out = _deorbit_chunk(t, y, dt_s, n, dec_every, True, alt_end_m, p, *kargs,
                                     stats, out, n_out)
        steps = int(stats[ST_STEPS])
        if not np.all(np.isfinite(y)):
            raise BenchError(f"run_deorbit: the state became non-finite at day {t / 86400:.2f}")
        if progress is not None:
            report_progress(progress, stats, init, r0, a_end, t, clock() - wall0)
    wall = clock() - wall0
    series = series_dict(out, n_out)
    return DeorbitResult(deorbit_summary(sysp, init, alt_end_m, t, y, stats, wall, dt_s, steps),
                         series)


# A compiled chunk takes the whole loop state as arguments (17: the kernels' parameter pack,
# the statistics and the series buffer): numba compiles no objects, and one call per chunk
# keeps the Python overhead out of the per-step loop.
@numba.njit(cache=True)
def _deorbit_chunk(t, y, dt, n_steps, dec_every, closed, alt_end_m, p, g, h, nmax, gmst0_rad,
                   ut_epoch_h, ion, stats, out, n_out):
    """Up to ``n_steps`` passive steps; stops at the end of the first one-orbit block whose
    mean altitude ≤ ``alt_end_m``. ``stats`` (deorbit_stats) carries the running statistics
    between chunks. Returns (t, y, n_out)."""
    for _ in range(n_steps):
        el, b0 = electrodynamics(t, y, closed, p, g, h, nmax, gmst0_rad, ut_epoch_h, ion)
        rn = math.sqrt(y[0] * y[0] + y[1] * y[1] + y[2] * y[2])
        alt = rn - C.R_EARTH_M
        accumulate(stats, t, dt, alt, el, alt_end_m)
        k = int(stats[ST_STEPS])
        need_angles = (k % dec_every == 0)
        alpha, beta, alpha_rate, beta_rate = angles_from_state(y[0:3], y[3:6], y[6:9], y[9:12])
        vt = v_tilde(alpha, beta, alpha_rate, beta_rate, mean_motion_rad_s(y[0:3]))
        track_libration(stats, t, alpha, beta, vt)
        if need_angles and n_out < out.shape[0]:
            store_row(out[n_out], t, alt, alpha, beta, alpha_rate, beta_rate, vt, el, closed)
            n_out += 1
        y = rk4_held_current(t, y, dt, el[EL_I_MEAN], el[EL_C_ED] - p[P_CM], p, g, h, nmax,
                             gmst0_rad, b0)
        t += dt
        stats[ST_STEPS] += 1.0
        if close_block(stats, t, alt_end_m):
            break
    return t, y, n_out
