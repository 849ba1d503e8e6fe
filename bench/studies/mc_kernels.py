"""The compiled part of the Table 1 Monte Carlo: plant truth + TAMs, the flight software over
them, and the Cramer-Rao reference.

Per run the plant (:func:`bench.plant.kernels.advance`: orbit with J2, rigid tether in inertial
axes with gravity-gradient and ED torque, OML current, IGRF order 10) is integrated at
``truth_nsub`` RK4 steps per second and read at 1 Hz (:func:`truth_run`); the flight software
then runs over those readings (:func:`fsw_over_inputs`), which is
:func:`firmware_sim.step.fsw_step` sample by sample -- the step ``edt-fsw`` runs.  The two can
run one after the other because the FSW does not act on the plant here (the switch law's
command is recorded, not applied).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from bench.plant.kernels import advance, sensor_field_nt
from bench.plant.libration import angles_from_state
from bench.plant.parameters import P_CM
from firmware_sim import control, ekf, model, step

# columns of a run's readings (what the FSW receives on the bus)
M_SC = slice(0, 3)          # spacecraft TAM, nT, orbital axes
M_TET = slice(3, 6)         # tether TAM, nT, tether axes
M_CURRENT_MA = 6            # cathode current I(0), mA
N_MEAS = 7
# columns of the FSW's per-sample flags
F_CONVERGED, F_CLOSED, F_REASON = range(3)
N_FLAGS = 3


@njit(cache=True, nogil=True)
def truth_run(y0, n_samples, truth_nsub, plant_p, env, noise_nt, out_truth, out_meas):
    """One run's truth (alpha, beta and their rates from the plant) and its 1 Hz readings.

    ``env`` = ``Environment.kernel_args()``.  TAMs: the field at the spacecraft (r - C_M u) in
    orbital and tether axes plus the white noise ``noise_nt[0]`` / ``noise_nt[1]`` (no
    quantisation: the paper's Monte Carlo); ammeter: the plant's cathode current of the step
    before the sample.
    """
    g, h, nmax, gmst0_rad, ut0_h, ion = env
    noise_sc_nt, noise_tet_nt = noise_nt[0], noise_nt[1]
    y = y0.copy()
    t = 0.0
    c_m = plant_p[P_CM]
    current_a = 0.0
    for k in range(n_samples):
        alpha, beta, alpha_rate, beta_rate = angles_from_state(y[0:3], y[3:6], y[6:9], y[9:12])
        out_truth[k, 0] = alpha
        out_truth[k, 1] = beta
        out_truth[k, 2] = alpha_rate
        out_truth[k, 3] = beta_rate
        b_orb_nt, b_tet_nt = sensor_field_nt(t, y, alpha, beta, c_m, g, h, nmax, gmst0_rad)
        out_meas[k, M_SC] = b_orb_nt + noise_sc_nt[k]
        out_meas[k, M_TET] = b_tet_nt + noise_tet_nt[k]
        out_meas[k, M_CURRENT_MA] = current_a * 1e3
        if k + 1 < n_samples:
            t, y, el = advance(t, y, 1.0, truth_nsub, True, plant_p, g, h, nmax, gmst0_rad, ut0_h,
                               ion)
            current_a = el[2]


@njit(cache=True, nogil=True)
def fsw_over_inputs(st, cfg, meas, out_est, out_nis, out_flags, t0_s=0.0):
    """The flight software over one run's readings: one :func:`firmware_sim.step.fsw_step`
    per sample k at t = t0_s + k s, every reading VALID.  ``st`` is updated in place; the
    estimate, NIS and (converged, closed, reason) of every sample go to the ``out_*`` arrays."""
    for k in range(meas.shape[0]):
        step.fsw_step(st, cfg, t0_s + k, meas[k, M_SC].copy(), step.STATUS_VALID,
                      meas[k, M_TET].copy(), step.STATUS_VALID, meas[k, M_CURRENT_MA],
                      control.GROUND_NONE)
        s = st[0]
        out_est[k, :] = s.x
        out_nis[k] = s.nis
        out_flags[k, F_CONVERGED] = s.converged
        out_flags[k, F_CLOSED] = s.closed
        out_flags[k, F_REASON] = s.reason


@njit(cache=True, nogil=True)
def _one_run(y0, n_samples, truth_nsub, plant_p, env, fsw, noise, outs):
    """The truth, then the FSW over its readings; fsw = (config, power-on state), outs =
    (truth, est, nis, meas, flags) of this run."""
    cfg, st0 = fsw
    out_truth, out_est, out_nis, out_meas, out_flags = outs
    truth_run(y0, n_samples, truth_nsub, plant_p, env, noise, out_truth, out_meas)
    fsw_over_inputs(st0.copy(), cfg, out_meas, out_est, out_nis, out_flags)


# 18 parameters: a numba parallel loop cannot take tuples, so the environment's six arrays and
# scalars (Environment.kernel_args()), the FSW records and the five outputs come one by one.
@njit(cache=True, parallel=True)
def runs_parallel(y0s, n_samples, truth_nsub, plant_p, g, h, nmax, gmst0_rad, ut0_h, ion, cfg,
                  st0, noise, out_truth, out_est, out_nis, out_meas, out_flags):
    """Every run of ``y0s`` on the numba thread pool."""
    for i in prange(y0s.shape[0]):
        _one_run(y0s[i], n_samples, truth_nsub, plant_p, (g, h, nmax, gmst0_rad, ut0_h, ion),
                 (cfg, st0), noise[i], (out_truth[i], out_est[i], out_nis[i], out_meas[i],
                                        out_flags[i]))


# 18 parameters: the same signature as runs_parallel (the two are interchangeable).
@njit(cache=True, nogil=True)
def runs_serial(y0s, n_samples, truth_nsub, plant_p, g, h, nmax, gmst0_rad, ut0_h, ion, cfg,
                st0, noise, out_truth, out_est, out_nis, out_meas, out_flags):
    """As :func:`runs_parallel`, one run after the other (a Dask task; releases the GIL)."""
    for i in range(y0s.shape[0]):
        _one_run(y0s[i], n_samples, truth_nsub, plant_p, (g, h, nmax, gmst0_rad, ut0_h, ion),
                 (cfg, st0), noise[i], (out_truth[i], out_est[i], out_nis[i], out_meas[i],
                                        out_flags[i]))


# 13 parameters: as runs_parallel without the FSW (a parallel loop cannot take tuples).
@njit(cache=True, parallel=True)
def truths_parallel(y0s, n_samples, truth_nsub, pp, g, h, nmax, gmst0_rad, ut0_h, ion, noise,
                    out_truth, out_meas):
    """:func:`truth_run` of every initial state of ``y0s`` (no flight software), in parallel."""
    for i in prange(y0s.shape[0]):
        truth_run(y0s[i], n_samples, truth_nsub, pp, (g, h, nmax, gmst0_rad, ut0_h, ion),
                  noise[i], out_truth[i], out_meas[i])


@njit(cache=True, nogil=True)
def _crlb_one_run(truth, meas, r_var, p0, im_ratio, out_sigma):
    """:func:`crlb_sigma` of one run (its own compiled function: the small algebra ekf._mm is
    ``inline="always"``, and inlined straight into a prange body it gave wrong results --
    zeros from the third sample -- whenever another kernel had inlined it first in the same
    process, e.g. the active deorbit's; numba 0.68)."""
    p = p0.copy()
    J = np.zeros((4, 4))
    Phi = np.eye(4)
    for k in range(truth.shape[0]):
        x = truth[k].copy()
        b = meas[k, M_SC] * 1e-9
        HP = ekf._mm(ekf.jacobian_h(x, b), Phi)
        J += ekf._mm(HP.T, HP) / r_var
        P = ekf._mm(ekf._mm(Phi, ekf.inv_spd(J)), Phi.T)
        for j in range(4):
            v = P[j, j]
            out_sigma[k, j] = math.sqrt(v) if v >= 0 else np.inf   # NaN: singular
        p[model.P_IM] = max(meas[k, M_CURRENT_MA] * 1e-3, 0.0) * im_ratio
        Phi = ekf._mm(np.eye(4) + model.jacobian_f(x, p, b), Phi)


@njit(cache=True, parallel=True)
def crlb_sigma(truth, meas, cfg, out_sigma):
    """Cramer-Rao bound of the filtered state: the 1-sigma of each state at sample k that an
    unbiased estimator using samples 0..k could reach at best (no prior, no process noise).

    Information of the state at t_0 from Eqs. 25-27 linearised along the TRUE trajectory,
    ``J_k = sum_i Phi_i^T H_i^T R^-1 H_i Phi_i`` with ``R = R_TAM,tet + R_TAM,sat`` (Eq. 27
    for isotropic TAMs) and ``Phi_i`` the product of ``I + F dt`` (Eq. 33) of the flight model;
    ``P_k = Phi_k J_k^-1 Phi_k^T``.  ``inf`` while J is singular (the first sample fixes two
    angles, not four states).  Truth-based: a reference for the statistics, not FSW input.
    """
    # plain values out of the record: a parallel loop cannot carry a record scalar
    r_var = cfg[0].r_sc_t2[0] + cfg[0].r_tet_t2[0]
    p0 = cfg[0].p.copy()
    im_ratio = cfg[0].im_over_icathode
    for i in prange(truth.shape[0]):
        _crlb_one_run(truth[i], meas[i], r_var, p0, im_ratio, out_sigma[i])
