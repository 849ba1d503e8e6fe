"""What every deorbit loop records: the run statistics, the decimated series and the summary.

Shared by the passive loop (:mod:`bench.plant.deorbit`), the Python-hook loop
(:mod:`bench.plant.deorbit_hook`) and the compiled active loop of the offline studies.

The statistics vector ``stats`` (float64, :data:`N_STATS`) is carried between compiled chunks;
:func:`new_stats` is its one constructor and the ``ST_*`` indices below its layout (times in s
since the start, altitudes ``|r| − R_E`` in m, currents in A). A one-orbit *block* lasts one
orbital period at the radius it starts with; the stop rule and the harmonic-mean current are
built from the blocks' mean altitudes.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numba
import numpy as np

from bench.plant import constants as C
from bench.plant.design import deorbit_days_eq12, eq12_coefficient_dipole
from bench.plant.kernels import EL_E_M, EL_I_CATHODE, EL_I_MEAN, EL_N_E
from bench.plant.orbit import elements

ST_BLOCK_T0_S = 0           # start time of the current block
ST_BLOCK_ALT_INT = 1        # ∫ alt dt over the current block (m s)
ST_BLOCK_LEN_S = 2          # length of the current block (one period at its start radius)
ST_PREV_ALT_M = 3           # mean altitude of the block before the last one
ST_PREV_MID_S = 4           # ... and its mid time
ST_LAST_ALT_M = 5           # mean altitude of the last closed block (0 before the first)
ST_LAST_MID_S = 6           # ... and its mid time
ST_I_CATHODE_INT = 7        # ∫ I_cathode dt (A s)
ST_I_MEAN_INT = 8           # ∫ I_m dt (A s)
ST_EM_NONPOS_S = 9          # time with E_m ≤ 0
ST_MAX_ABS_ALPHA = 10       # max |α| (rad)
ST_MAX_ABS_BETA = 11        # max |β| (rad)
ST_STEPS = 12               # steps taken
ST_STOPPED = 13             # 1 once a block's mean altitude is ≤ the end altitude
ST_MAX_V_TILDE = 14         # max Ṽ
ST_BLOCK_I_MEAN_INT = 15    # ∫ I_m dt over the current block (A s)
ST_HARM_DA_OVER_I = 16      # Σ Δ(a^{5/2}) / Ī_block (the harmonic mean's denominator)
ST_HARM_DA = 17             # Σ Δ(a^{5/2})
ST_PREV_RADIUS_M = 18       # mean radius of the last block (where the next Δ a^{5/2} starts)
ST_FIRST_BELOW_S = 19       # first time the instantaneous altitude was ≤ the end (the first
                            # perigee pass below it; 0 if none yet)
ST_TUMBLE_S = 20            # first time Ṽ ≥ 3 (tumbling possible; −1 if never)
N_STATS = 21

#: Columns of the decimated series (:func:`store_row`), in order.
OUT_COLS = ("t_s", "alt_m", "alpha_rad", "beta_rad", "alpha_rate_rad_s", "beta_rate_rad_s",
            "v_tilde", "current_a", "i_mean_a", "e_m_v_m", "n_e_m3", "switch_closed")
N_OUT = len(OUT_COLS)


@dataclass
class DeorbitResult:
    """Outcome of a deorbit run: summary figures and the decimated series."""

    summary: dict
    series: dict = field(repr=False)


def no_clock():
    """The wall clock of a run given none: always 0 (its speed figures are then None)."""
    return 0.0


def new_stats(r0_m):
    """The statistics vector at the start of a run from the initial radius ``r0_m`` (m)."""
    stats = np.zeros(N_STATS)
    stats[ST_BLOCK_LEN_S] = 2.0 * math.pi * math.sqrt(r0_m ** 3 / C.MU_EARTH_M3_S2)
    stats[ST_PREV_RADIUS_M] = r0_m      # the first block's Δ(a^{5/2}) starts at the initial radius
    stats[ST_TUMBLE_S] = -1.0           # no Ṽ ≥ 3 yet
    return stats


def new_series(n_steps, dec_every, extra_cols=0):
    """A zeroed buffer for the decimated series of at most ``n_steps`` steps (+ extra columns)."""
    return np.zeros((n_steps // dec_every + 2, N_OUT + extra_cols))


def series_dict(out, n_out, cols=OUT_COLS):
    """The first ``n_out`` rows of ``out`` as ``{column: array}``."""
    return {k: out[:n_out, i].copy() for i, k in enumerate(cols)}


@numba.njit(cache=True)
def accumulate(stats, t, dt, alt, el, alt_end_m):
    """Per-step integrals of the run statistics (left-point rule, like the held current)."""
    stats[ST_BLOCK_ALT_INT] += alt * dt
    stats[ST_I_CATHODE_INT] += el[EL_I_CATHODE] * dt
    stats[ST_I_MEAN_INT] += el[EL_I_MEAN] * dt
    stats[ST_BLOCK_I_MEAN_INT] += el[EL_I_MEAN] * dt
    if el[EL_E_M] <= 0.0:
        stats[ST_EM_NONPOS_S] += dt
    if alt <= alt_end_m and stats[ST_FIRST_BELOW_S] == 0.0:
        stats[ST_FIRST_BELOW_S] = t


@numba.njit(cache=True)
def close_block(stats, t, alt_end_m):
    """Close the one-orbit block if it is complete; True when its mean altitude ≤ the end."""
    if t - stats[ST_BLOCK_T0_S] < stats[ST_BLOCK_LEN_S]:
        return False
    blen = t - stats[ST_BLOCK_T0_S]
    mean_alt = stats[ST_BLOCK_ALT_INT] / blen
    i_blk = stats[ST_BLOCK_I_MEAN_INT] / blen
    a_blk = C.R_EARTH_M + mean_alt
    if stats[ST_PREV_RADIUS_M] > 0.0:
        da = stats[ST_PREV_RADIUS_M] ** 2.5 - a_blk ** 2.5
        if i_blk > 0.0 and da > 0.0:
            stats[ST_HARM_DA_OVER_I] += da / i_blk
            stats[ST_HARM_DA] += da
    stats[ST_PREV_RADIUS_M] = a_blk
    stats[ST_PREV_ALT_M] = stats[ST_LAST_ALT_M]
    stats[ST_PREV_MID_S] = stats[ST_LAST_MID_S]
    stats[ST_LAST_ALT_M] = mean_alt
    stats[ST_LAST_MID_S] = stats[ST_BLOCK_T0_S] + 0.5 * blen
    stats[ST_BLOCK_T0_S] = t
    stats[ST_BLOCK_ALT_INT] = 0.0
    stats[ST_BLOCK_I_MEAN_INT] = 0.0
    stats[ST_BLOCK_LEN_S] = 2.0 * math.pi * math.sqrt(a_blk ** 3 / C.MU_EARTH_M3_S2)
    if mean_alt <= alt_end_m:
        stats[ST_STOPPED] = 1.0
        return True
    return False


@numba.njit(cache=True)
def track_libration(stats, t, alpha_rad, beta_rad, v_tilde):
    """Update the libration extremes and the first time Ṽ reaches 3."""
    if abs(alpha_rad) > stats[ST_MAX_ABS_ALPHA]:
        stats[ST_MAX_ABS_ALPHA] = abs(alpha_rad)
    if abs(beta_rad) > stats[ST_MAX_ABS_BETA]:
        stats[ST_MAX_ABS_BETA] = abs(beta_rad)
    if v_tilde > stats[ST_MAX_V_TILDE]:
        stats[ST_MAX_V_TILDE] = v_tilde
    if v_tilde >= 3.0 and stats[ST_TUMBLE_S] < 0.0:   # Ṽ = 3: the energy at which it can tumble
        stats[ST_TUMBLE_S] = t


@numba.njit(cache=True)
def store_row(o, t, alt, alpha_rad, beta_rad, alpha_rate, beta_rate, v_tilde, el, closed):
    """One row of the decimated series, in the order of :data:`OUT_COLS`."""
    o[0] = t
    o[1] = alt
    o[2] = alpha_rad
    o[3] = beta_rad
    o[4] = alpha_rate
    o[5] = beta_rate
    o[6] = v_tilde
    o[7] = el[EL_I_CATHODE]
    o[8] = el[EL_I_MEAN]
    o[9] = el[EL_E_M]
    o[10] = el[EL_N_E]
    o[11] = 1.0 if closed else 0.0


def report_progress(progress, stats, init, a_start_m, a_end_m, t_s, wall_s):
    """Call ``progress(fraction, info)``; the fraction is in a^{5/2} (Eq. 12's time scale)."""
    last_alt = stats[ST_LAST_ALT_M]
    a_now = C.R_EARTH_M + (last_alt if last_alt != 0.0 else init.alt_m)
    frac = (a_start_m ** 2.5 - a_now ** 2.5) / (a_start_m ** 2.5 - a_end_m ** 2.5)
    progress(min(1.0, max(0.0, frac)), {"day": t_s / 86400.0, "alt_km": last_alt / 1e3,
                                        "wall_s": wall_s})


def _end_time_s(stats, alt_end_m, t_s):
    """When the one-orbit mean altitude crossed ``alt_end_m``: interpolated between the mid
    times of the last two blocks (``t_s`` if the run did not get there)."""
    if not (stats[ST_STOPPED] and stats[ST_PREV_MID_S] > 0.0):
        return t_s
    a0, t0 = stats[ST_PREV_ALT_M], stats[ST_PREV_MID_S]
    a1, t1 = stats[ST_LAST_ALT_M], stats[ST_LAST_MID_S]
    return t0 + (a0 - alt_end_m) / (a0 - a1) * (t1 - t0) if a0 != a1 else t1


def _eq12_days(sysp, init, alt_end_m, i_harm_a, i_time_mean_a):
    """Eq. 12's constant-current deorbit time with the run's currents and two coefficients."""
    inc = init.inc_rad
    a1m = C.R_EARTH_M + init.alt_m
    a2m = C.R_EARTH_M + alt_end_m
    eq12 = {}
    for key, cur in (("harmonic", i_harm_a), ("time_mean", i_time_mean_a)):
        for cname, coef in (("paper", 5e-10), ("dipole", eq12_coefficient_dipole())):
            if cur > 0 and math.cos(inc) > 0:
                eq12[key, cname] = deorbit_days_eq12(sysp.mass_kg, sysp.copper_length_m, cur,
                                                     inc, a1m, a2m, coeff=coef)
    return eq12


def deorbit_summary(sysp, init, alt_end_m, t, y, stats, wall, dt_s, steps):
    """The summary figures of a run that ended at time ``t`` in state ``y`` (``edt-bench
    deorbit --help`` describes them); ``wall`` is the run's wall time in s (0: unknown)."""
    reached = bool(stats[ST_STOPPED])
    t_end = _end_time_s(stats, alt_end_m, t)
    el0 = elements(*np.split(init.vector()[0:6], 2))
    el1 = elements(y[0:3], y[3:6])
    t_sim = max(t, 1e-9)
    i_mean_time = stats[ST_I_MEAN_INT] / t_sim
    i_harm = (stats[ST_HARM_DA] / stats[ST_HARM_DA_OVER_I]
              if stats[ST_HARM_DA_OVER_I] > 0 else 0.0)
    eq12 = _eq12_days(sysp, init, alt_end_m, i_harm, i_mean_time)
    a2m = C.R_EARTH_M + alt_end_m
    return {
        "reached": reached,
        "deorbit_days": t_end / 86400.0 if reached else None,
        "simulated_days": t / 86400.0,
        "alt_start_km": init.alt_m / 1e3, "alt_end_km": alt_end_m / 1e3,
        "stop_rule": "one-orbit mean of |r| - R_E <= alt_end (time interpolated between "
                     "block mid-times)",
        "first_below_end_days": (stats[ST_FIRST_BELOW_S] / 86400.0
                                 if stats[ST_FIRST_BELOW_S] > 0 else None),
        "eccentricity_end": float(el1.e),
        "tumble_day": stats[ST_TUMBLE_S] / 86400.0 if stats[ST_TUMBLE_S] >= 0 else None,
        # the fastest relative rotation, √Ṽ ω0, must be resolved by the step: beyond
        # 0.1 rad per step (≈ 60 steps per turn) RK4 and the held current are not converged
        "step_resolves_libration": bool(math.sqrt(max(stats[ST_MAX_V_TILDE], 0.0))
                                        * math.sqrt(C.MU_EARTH_M3_S2 / a2m ** 3) * dt_s < 0.1),
        "max_abs_alpha_deg": math.degrees(stats[ST_MAX_ABS_ALPHA]),
        "max_abs_beta_deg": math.degrees(stats[ST_MAX_ABS_BETA]),
        "max_v_tilde": stats[ST_MAX_V_TILDE],
        "mean_current_ma": i_mean_time * 1e3,
        "mean_cathode_current_ma": stats[ST_I_CATHODE_INT] / t_sim * 1e3,
        "harmonic_mean_current_ma": i_harm * 1e3,
        "eq12_days_with_harmonic_current": eq12.get(("harmonic", "paper")),
        "eq12_days_with_time_mean_current": eq12.get(("time_mean", "paper")),
        "eq12_days_dipole_coefficient": eq12.get(("time_mean", "dipole")),
        "fraction_em_nonpositive": stats[ST_EM_NONPOS_S] / t_sim,
        "inclination_start_deg": math.degrees(el0.inc_rad),
        "inclination_end_deg": math.degrees(el1.inc_rad),
        "inclination_drift_deg": math.degrees(el1.inc_rad - el0.inc_rad),
        "dt_s": dt_s, "steps": steps,
        "wall_s": wall if wall > 0 else None,
        "sim_real_ratio": t / wall if wall > 0 else None,
        "steps_per_s": steps / wall if wall > 0 else None,
        "system": asdict(sysp),
    }
