"""The records of the flight-software step: its configuration and its state, one constructor
each (:func:`make_config`, :func:`new_state`), and the codes they use.

Both are numpy structured arrays of one element so that compiled callers (the Monte Carlo and
the offline active deorbit kernels) hold them as plain arguments; :mod:`firmware_sim.step`
reads and writes their fields by name.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from firmware_sim import control, ekf, model

NH = 4                     # hypothesis slots: 2 seeds + 2 more from a branch check
NT = 1e-9
STATUS_VALID = 0           # TAM_SC / TAM_TETHER STATUS "VALID" (protocols/edt.dbc)

ESTIMATOR_PAPER = 0        # the paper's self-initialising EKF (x0 = 0, diffuse prior)
ESTIMATOR_ROBUST = 1       # branch hypotheses + likelihood selection (module acquisition)
ESTIMATORS = {"paper": ESTIMATOR_PAPER, "robust": ESTIMATOR_ROBUST}

PHASE_EMPTY = 0            # no hypothesis: seeded by the next sample with both TAMs
PHASE_ACQUIRING = 1        # several hypotheses alive
PHASE_LOCKED = 2           # one hypothesis: the filter tracks

WARM_NONE = 0              # a cold start (power-on state)
WARM_VALIDATING = 1        # started from a checkpoint, its NIS gate still open
WARM_VALIDATED = 2         # ... and it passed
WARM_REJECTED = 3          # ... and it failed: reinitialised (a cold start from then on)

CONFIG_DTYPE = np.dtype([
    ("p", np.float64, (model.N_PARAMS,)),   # flight model (model.make_params; P_IM set per step)
    ("im_over_icathode", np.float64),
    ("i_mean_power_init_a", np.float64),     # I_m for the power sign before any current flowed
    ("r_sc_t2", np.float64, (3,)), ("r_tet_t2", np.float64, (3,)),
    ("q", np.float64, (4,)), ("p0_inv", np.float64), ("step_s", np.float64),
    ("phi_mode", np.int64), ("n_iter", np.int64), ("estimator", np.int64),
    ("angle_prior_rad", np.float64), ("rate_prior_rad_s", np.float64),
    ("prune_gate", np.float64), ("merge_rad", np.float64),
    ("nis_bound", np.float64), ("diverge_cycles", np.int64), ("reset_cycles", np.int64),
    ("silent_cycles", np.int64), ("warmup_cycles", np.int64),
    ("angle_sigma_max_rad", np.float64), ("rate_sigma_max_rad_s", np.float64),
    ("v_tilde_sigma_max", np.float64), ("converged_exit_factor", np.float64),
    ("rate_valid_max_rad_s", np.float64), ("v_tilde_valid_max", np.float64),
    ("max_gap_s", np.float64),
    ("warm_nis_updates", np.int64), ("warm_nis_sum_bound", np.float64),
    ("mode_code", np.int64), ("v_tilde_threshold", np.float64),
    ("power_threshold_w", np.float64), ("safe_closed", np.bool_),
], align=True)

STATE_DTYPE = np.dtype([
    # hypothesis bank
    ("hx", np.float64, (NH, 4)), ("hY", np.float64, (NH, 4, 4)), ("hscore", np.float64, (NH,)),
    ("halive", np.int64, (NH,)), ("hfresh", np.int64, (NH,)),     # 0/1 (numba: no bool arrays
    ("hupdates", np.int64, (NH,)),                                   # inside records)
    ("best", np.int64), ("phase", np.int64),
    # bookkeeping
    ("t_prev", np.float64), ("has_prev", np.bool_), ("high_nis", np.int64),
    ("diverged", np.bool_), ("resets", np.int64), ("branch_checks", np.int64),
    ("cycles", np.int64), ("time_faults", np.int64),
    ("sc_silent", np.int64), ("tet_silent", np.int64),
    ("b_hold_t", np.float64, (3,)), ("i_mean_a", np.float64), ("i_mean_power_a", np.float64),
    # warm start: updates left to check, their NIS sum, WARM_* and when it was decided
    ("validate_left", np.int64), ("validate_nis_sum", np.float64),
    ("warm", np.int64), ("warm_t", np.float64),
    # outputs of the last step
    ("x", np.float64, (4,)), ("innov_t", np.float64, (3,)), ("nis", np.float64),
    ("updated", np.bool_), ("converged", np.bool_), ("healthy", np.bool_),
    ("sc_missing", np.bool_), ("tet_missing", np.bool_), ("closed", np.bool_),
    ("reason", np.int64), ("v_tilde", np.float64), ("ed_power_w", np.float64),
    ("angle_sigma_rad", np.float64), ("rate_sigma_rad_s", np.float64),
    ("v_tilde_sigma", np.float64),
], align=True)


def make_config(c) -> np.ndarray:
    """The compiled configuration (one record) from a validated ``FSWConfig``."""
    r = np.zeros(1, dtype=CONFIG_DTYPE)
    r["p"][0] = model.make_params(c.omega0_resolved_rad_s, c.inertia_kg_m2, c.d_ed_m,
                                  c.conductive_length_m)
    r["im_over_icathode"] = c.im_over_icathode
    r["i_mean_power_init_a"] = c.current_ref_a * c.im_over_icathode
    r["r_sc_t2"][0] = (c.sigma_tam_sc_nt * NT) ** 2
    r["r_tet_t2"][0] = (c.sigma_tam_tet_nt * NT) ** 2
    r["q"][0] = c.q
    for name in ("p0_inv", "step_s", "nis_bound", "diverge_cycles", "reset_cycles",
                 "silent_cycles", "warmup_cycles", "angle_sigma_max_rad",
                 "converged_exit_factor", "v_tilde_sigma_max",
                 "rate_sigma_max_rad_s", "rate_valid_max_rad_s", "v_tilde_valid_max",
                 "max_gap_s", "v_tilde_threshold", "power_threshold_w", "safe_closed",
                 "prune_gate", "merge_rad", "angle_prior_rad", "warm_nis_updates"):
        r[name] = getattr(c, name)
    r["phi_mode"] = ekf.PHI_PAPER if c.phi == "paper" else ekf.PHI_SUBSTEP
    r["n_iter"] = c.update_iterations
    r["estimator"] = ESTIMATORS[c.estimator]
    r["rate_prior_rad_s"] = c.rate_prior_resolved_rad_s
    r["warm_nis_sum_bound"] = c.warm_nis_sum_bound_resolved
    r["mode_code"] = control.MODE_CODES[c.mode]
    return r


@njit(cache=True)
def init_state(st, cfg):
    """Power-on state: no hypothesis, nothing held, no counts (in place)."""
    s = st[0]
    c = cfg[0]
    s.halive[:] = 0
    s.hfresh[:] = 0
    s.hupdates[:] = 0
    s.hscore[:] = 0.0
    s.hx[:, :] = 0.0
    s.hY[:, :, :] = 0.0
    s.best = 0
    s.phase = PHASE_EMPTY
    s.t_prev = 0.0
    s.has_prev = False
    s.high_nis = 0
    s.diverged = False
    s.resets = 0
    s.branch_checks = 0
    s.cycles = 0
    s.time_faults = 0
    s.sc_silent = 0
    s.tet_silent = 0
    s.b_hold_t[:] = 0.0
    s.i_mean_a = 0.0
    s.i_mean_power_a = c.i_mean_power_init_a
    s.validate_left = 0
    s.validate_nis_sum = 0.0
    s.warm = WARM_NONE
    s.warm_t = np.nan
    s.x[:] = 0.0
    s.innov_t[:] = 0.0
    s.nis = np.nan
    s.updated = False
    s.converged = False
    s.healthy = False
    s.sc_missing = False
    s.tet_missing = False
    s.closed = True
    s.reason = control.REASON_MODE
    s.v_tilde = 0.0
    s.ed_power_w = 0.0
    s.angle_sigma_rad = np.inf
    s.rate_sigma_rad_s = np.inf
    s.v_tilde_sigma = np.inf


def new_state(cfg: np.ndarray) -> np.ndarray:
    """A power-on state record for the configuration ``cfg`` (:func:`make_config`)."""
    st = np.zeros(1, dtype=STATE_DTYPE)
    init_state(st, cfg)
    return st
