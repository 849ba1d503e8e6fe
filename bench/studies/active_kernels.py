"""The compiled closed loop of the active deorbit: plant, sensors and the flight software's step.

Per 1 s step, at plant time t (the order of the Python-hook loop
``bench.plant.deorbit_hook.run_controlled`` with :class:`bench.studies.fsw_adapter.FswController`,
tested bit for bit in hil_tests/test_active_deorbit.py):

1. sensors (:func:`sense`): the field at the spacecraft (:func:`bench.plant.kernels.
   sensor_field_nt`) read by the two TAMs (:func:`bench.plant.sensors.tam_quantise`: error
   model, LSB, range clip, STATUS) and the ammeter on the cathode current held since the last
   decision (:func:`bench.plant.sensors.ammeter_quantise`), the current handed to the FSW as
   EDT_HK carries it (:func:`current_reading_ma`);
2. the FSW cycle: :func:`firmware_sim.step.fsw_step`, the step ``edt-fsw`` runs;
3. a changed decision re-evaluates the held current (switch open: none flows);
4. statistics (as the passive loop, libration tracked every step), decimated series;
5. one RK4 step of 1 s.  With ``field_per_stage`` False (default) the field B from step 1's
   evaluation at the centre of mass is held over the four RK4 stages (one IGRF evaluation
   for the dynamics per step instead of four): over 1 s the spacecraft moves 7.5 km, B changes
   by ~3 * 7.5 / 6900 ~ 0.3 % in magnitude along the track -- the held field is a first-order
   error of ~0.15 % in the average of the ED force over the step, which alternates in sign
   around the orbit; the measured effect is in the test (a 1 h arc) and docs/estimator.md
   (a 2 h arc) (:func:`bench.plant.kernels.rk4_field_held`).  True re-evaluates B at each
   stage exactly as the plant does.

The chunk's arguments are grouped in tuples (run, plant, fsw, sensors, outputs) so that the
compiled signature stays readable; their layouts are documented at :func:`active_chunk`.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from bench.plant import constants as C
from bench.plant.deorbit_stats import (ST_STEPS, accumulate, close_block, store_row,
                                       track_libration)
from bench.plant.kernels import (electrodynamics, rk4_field_held, rk4_held_current,
                                 sensor_field_nt)
from bench.plant.libration import angles_from_state, mean_motion_rad_s, v_tilde
from bench.plant.parameters import P_CM
from bench.plant.sensors import ammeter_quantise, tam_quantise
from firmware_sim import control, step

# sensor vector (bench.studies.active_deorbit.sensor_vector)
S_SIG, S_LSB, S_RANGE, S_ISIG, S_ILSB, S_IRANGE, S_ILSB_MA, S_SC_FAIL, S_TET_FAIL = range(9)
S_SC_BIAS, S_TET_BIAS, S_SC_SCALE, S_TET_SCALE = (slice(9, 12), slice(12, 15), slice(15, 18),
                                                  slice(18, 21))
N_SENS = 21
# loop counters: switch state, open steps, then the cycles per reason code
L_CLOSED, L_OPEN, L_REASONS = 0, 1, 2
N_LOOP = L_REASONS + len(control.REASON_NAMES)
# decimated FSW columns beside the plant's (bench.plant.deorbit_stats.OUT_COLS)
EXTRA_COLS = ("v_tilde_est", "reason", "alpha_est_rad", "beta_est_rad", "converged")
# per-step trace of the FSW's inputs and outputs (the three-path test; empty = off)
TRACE_COLS = ("t_s", "sc_x_nt", "sc_y_nt", "sc_z_nt", "sc_status", "tet_x_nt", "tet_y_nt",
              "tet_z_nt", "tet_status", "current_ma", "alpha_est_rad", "beta_est_rad",
              "alpha_rate_est_rad_s", "beta_rate_est_rad_s", "closed", "reason", "converged")


@numba.njit(cache=True)
def current_reading_ma(current_a, lsb_ma):
    """The ammeter reading (A) as the FSW decodes it from EDT_HK.CURRENT: whole LSBs of
    ``lsb_ma`` (the DBC's scale, in mA), so that the offline paths hand the step the same
    number the bus would (for a reading already on the bus's grid this is exact)."""
    return np.rint(current_a * 1e3 / lsb_ma) * lsb_ma


@numba.njit(cache=True)
def sense(t, y, alpha, beta, c_m, env, sens, z, i_cathode_a):
    """Step 1: (sc_nt, sc_status, tet_nt, tet_status, current_ma) from the noise row ``z``
    (spacecraft TAM 3, tether TAM 3, ammeter 1 standard normals)."""
    g, h, nmax, gmst0_rad = env[0], env[1], env[2], env[3]
    b_orb, b_tet = sensor_field_nt(t, y, alpha, beta, c_m, g, h, nmax, gmst0_rad)
    sc_nt, sc_status = tam_quantise(b_orb, sens[S_SIG] * z[0:3], sens[S_SC_BIAS],
                                    sens[S_SC_SCALE], sens[S_LSB], sens[S_RANGE],
                                    sens[S_SC_FAIL] != 0.0)
    tet_nt, tet_status = tam_quantise(b_tet, sens[S_SIG] * z[3:6], sens[S_TET_BIAS],
                                      sens[S_TET_SCALE], sens[S_LSB], sens[S_RANGE],
                                      sens[S_TET_FAIL] != 0.0)
    cur_a = ammeter_quantise(i_cathode_a, sens[S_ISIG] * z[6], sens[S_ILSB], sens[S_IRANGE])
    return sc_nt, sc_status, tet_nt, tet_status, current_reading_ma(cur_a, sens[S_ILSB_MA])


@numba.njit(cache=True)
def _trace(row, t, sc_nt, sc_status, tet_nt, tet_status, current_ma, s):
    row[0] = t
    row[1:4] = sc_nt
    row[4] = sc_status
    row[5:8] = tet_nt
    row[8] = tet_status
    row[9] = current_ma
    row[10:14] = s.x
    row[14] = s.closed
    row[15] = s.reason
    row[16] = s.converged


@numba.njit(cache=True)
def _record(outputs, n_out, t, alt, lib, el, s):
    """Step 4's decimated row: the plant's columns (``lib`` = alpha, beta, their rates and
    Vtilde of the truth) and :data:`EXTRA_COLS` from the FSW's state ``s``."""
    stats, out, out_x, _trace_rows = outputs
    alpha, beta, alpha_rate, beta_rate, vt = lib
    store_row(out[n_out], t, alt, alpha, beta, alpha_rate, beta_rate, vt, el, s.closed)
    ox = out_x[n_out]
    ox[0] = s.v_tilde
    ox[1] = s.reason
    ox[2] = s.x[0]
    ox[3] = s.x[1]
    ox[4] = s.converged


@numba.njit(cache=True)
def active_chunk(t, y, n_out, run, plant, fsw, sensors, outputs):
    """Up to ``run[0]`` one-second steps of the closed loop (module doc); returns (t, y, n_out).

    run = (n_steps, decimate_every, alt_end_m, field_per_stage); plant = (p, env) with ``env``
    = ``Environment.kernel_args()``; fsw = (state, config, loop) -- the step's records and the
    :data:`L_CLOSED` ... counters; sensors = (sens, noise) -- :data:`S_SIG` ... and one row of
    standard normals per step; outputs = (stats, series, extra series, trace) -- the
    ``bench.plant.deorbit_stats`` statistics and series, :data:`EXTRA_COLS`, :data:`TRACE_COLS`
    rows (as many steps as it has rows are traced).  All arrays are updated in place.
    """
    n_steps, dec_every, alt_end_m, field_per_stage = run
    p, env = plant
    st, cfg, loop = fsw
    sens, noise = sensors
    stats, out, _out_x, trace = outputs
    g, h, nmax, gmst0_rad, ut0_h, ion = env
    c_m = p[P_CM]
    s = st[0]
    for k in range(n_steps):
        closed_prev = loop[L_CLOSED] == 1
        el, b0 = electrodynamics(t, y, closed_prev, p, g, h, nmax, gmst0_rad, ut0_h, ion)
        r = y[0:3]
        alpha, beta, alpha_rate, beta_rate = angles_from_state(r, y[3:6], y[6:9], y[9:12])
        sc_nt, sc_status, tet_nt, tet_status, cur_ma = sense(t, y, alpha, beta, c_m, env, sens,
                                                             noise[k], el[2])
        step.fsw_step(st, cfg, t, sc_nt, sc_status, tet_nt, tet_status, cur_ma,
                      control.GROUND_NONE)
        steps_done = int(stats[ST_STEPS])
        if steps_done < trace.shape[0]:
            _trace(trace[steps_done], t, sc_nt, sc_status, tet_nt, tet_status, cur_ma, s)
        loop[L_REASONS + s.reason] += 1
        if not s.closed:
            loop[L_OPEN] += 1
        if s.closed != closed_prev:              # 3. the switch acts from this step on
            loop[L_CLOSED] = 1 if s.closed else 0
            el, b0 = electrodynamics(t, y, s.closed, p, g, h, nmax, gmst0_rad, ut0_h, ion)
        alt = math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2]) - C.R_EARTH_M
        accumulate(stats, t, 1.0, alt, el, alt_end_m)
        vt = v_tilde(alpha, beta, alpha_rate, beta_rate, mean_motion_rad_s(r))
        track_libration(stats, t, alpha, beta, vt)
        if steps_done % dec_every == 0 and n_out < out.shape[0]:
            _record(outputs, n_out, t, alt, (alpha, beta, alpha_rate, beta_rate, vt), el, s)
            n_out += 1
        if field_per_stage:                      # 5. the plant over the next second
            y = rk4_held_current(t, y, 1.0, el[3], el[4] - c_m, p, g, h, nmax, gmst0_rad, b0)
        else:
            y = rk4_field_held(y, 1.0, el[3], el[4] - c_m, p, b0)
        t += 1.0
        stats[ST_STEPS] += 1.0
        if close_block(stats, t, alt_end_m):
            break
    return t, y, n_out
