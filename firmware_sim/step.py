"""The one flight-software step: (state, one sample of bus inputs) -> (state, command, estimate).

``edt-fsw`` (through :class:`firmware_sim.cycle.FlightSoftware`), the Monte Carlo of Table 1
and the offline active deorbit all call :func:`fsw_step`; nothing of a cycle is computed
anywhere else.  The state and the configuration are numpy records
(:mod:`firmware_sim.records`: ``STATE_DTYPE``, ``CONFIG_DTYPE``, one constructor each,
``new_state`` and ``make_config``, re-exported here), so that compiled callers hold them as
plain arrays.

Inputs are what the bus carries (units of ``protocols/edt.dbc``): both TAMs in nT with their
STATUS, the cathode current in mA, the sample time in s; a reading that is absent, not
finite or whose STATUS is not VALID counts as missing.

Per step, at sample time ``t_s``:

1. time update of every live hypothesis from the previous step's time, with the field and
   current held from it (:func:`firmware_sim.ekf.predict`); a clock going backwards skips it
   (``time_faults``), a gap above ``max_gap_s`` reinitialises;
2. with both TAMs: seeding when there is no hypothesis (``estimator`` "robust": the branches of
   :mod:`firmware_sim.acquisition`; "paper": x0 = 0, (P0-)^-1 = p0_inv I), the measurement
   update of every hypothesis, likelihood scores, pruning and selection; NIS health of the
   selected one (``diverged`` after ``diverge_cycles`` high-NIS updates in a row, which in the
   robust estimator also re-seeds the branches of that sample beside it -- the NIS-gated
   branch check; reinitialisation after ``reset_cycles``);
3. the field and current are held for the next prediction;
4. converged = one hypothesis left, ``warmup_cycles`` updates, a warm start's NIS gate
   passed (``validate_left`` = 0; a cold start has none), its own angle and rate 1-sigma
   below ``angle_sigma_max_rad`` / ``rate_sigma_max_rad_s`` (once converged: below
   ``converged_exit_factor`` times them), not diverged, and the estimate inside what the bus
   can carry (joint range, rates, Vtilde); Vtilde (Eq. 18''), ED power and
   the switch law (:func:`firmware_sim.control.law`): ACQUIRING until converged, WATCHDOG for
   a silent TAM or a diverged filter.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from firmware_sim import acquisition, control, ekf, model
from firmware_sim.records import (CONFIG_DTYPE, ESTIMATOR_PAPER, ESTIMATOR_ROBUST,
                                  ESTIMATORS, NH, NT, PHASE_ACQUIRING, PHASE_EMPTY,
                                  PHASE_LOCKED, STATE_DTYPE, STATUS_VALID, WARM_REJECTED,
                                  WARM_VALIDATED, init_state, make_config, new_state)

__all__ = ["fsw_step", "coast", "make_config", "new_state", "init_state", "CONFIG_DTYPE",
           "STATE_DTYPE", "ESTIMATORS", "ESTIMATOR_PAPER", "ESTIMATOR_ROBUST", "PHASE_EMPTY",
           "PHASE_ACQUIRING", "PHASE_LOCKED", "NH", "NT", "STATUS_VALID"]

@njit(cache=True)
def _reinitialise(s):
    """Drop every hypothesis (counted as a reset); the next sample pair seeds again."""
    s.halive[:] = 0
    s.phase = PHASE_EMPTY
    s.high_nis = 0
    s.diverged = False
    s.resets += 1


@njit(cache=True)
def _seed(s, c, b_sc, b_tet):
    """Start hypotheses from one sample pair in the free slots; scores restart at 0.

    Paper: one hypothesis at x0 = 0 with (P0-)^-1 = p0_inv I.  Robust: the in-range branches
    of :func:`acquisition.branches` (:func:`acquisition.plausible_seed`) not already carried by
    a live hypothesis (within 10 x ``merge_rad``), with the prior of
    :func:`acquisition.seed_prior`.
    """
    if c.estimator == ESTIMATOR_PAPER:
        s.hx[0, :] = 0.0
        s.hY[0, :, :] = 0.0
        for i in range(4):
            s.hY[0, i, i] = c.p0_inv
        s.halive[0] = 1
        s.hfresh[0] = 1
        s.hupdates[0] = 0
        s.hscore[0] = 0.0
        s.best = 0
        s.phase = PHASE_LOCKED
        return
    half_min = acquisition.half_separation_min(b_sc, c.r_sc_t2, c.r_tet_t2)
    br = acquisition.branches(b_sc, b_tet, half_min)
    for i in range(NH):
        s.hscore[i] = 0.0
    for j in range(2):
        a, b = br[j, 0], br[j, 1]
        if not acquisition.plausible_seed(a, b):
            continue
        carried = False
        for i in range(NH):
            if s.halive[i] and (abs(acquisition.wrap_pi(s.hx[i, 0] - a)) < 10 * c.merge_rad
                                and abs(acquisition.wrap_pi(s.hx[i, 1] - b))
                                < 10 * c.merge_rad):
                carried = True
        if carried:
            continue
        for i in range(NH):
            if not s.halive[i]:
                acquisition.seed_prior(s.hx[i], s.hY[i], a, b, c.angle_prior_rad,
                                       c.rate_prior_rad_s)
                s.halive[i] = 1
                s.hfresh[i] = 1
                s.hupdates[i] = 0
                break
    n_alive = 0
    for i in range(NH):
        if s.halive[i]:
            n_alive += 1
            s.best = i
    s.phase = (PHASE_EMPTY if n_alive == 0 else PHASE_LOCKED if n_alive == 1
               else PHASE_ACQUIRING)


@njit(cache=True)
def _predict_all(s, c, interval_s):
    p = c.p.copy()
    p[model.P_IM] = s.i_mean_a
    b_hold = s.b_hold_t.copy()
    for i in range(NH):
        if s.halive[i]:
            x, Y = ekf.predict(s.hx[i].copy(), s.hY[i].copy(), p, b_hold, interval_s,
                               c.step_s, c.q, c.phi_mode)
            s.hx[i, :] = x
            s.hY[i, :, :] = Y


@njit(cache=True)
def coast(st, cfg, t_to_s):
    """Predict every live hypothesis from the state's time to ``t_to_s`` as predict-only
    cycles of at most 1 s (what a running FSW without measurements would have done); the
    state's time becomes ``t_to_s``.  A warm restart bridges its gap with this
    (:mod:`firmware_sim.restart`)."""
    s = st[0]
    c = cfg[0]
    while s.t_prev < t_to_s:
        dt = min(1.0, t_to_s - s.t_prev)
        _predict_all(s, c, dt)
        s.t_prev = t_to_s if dt < 1.0 else s.t_prev + 1.0


@njit(cache=True)
def _warm_check(s, c):
    """A warm start is trusted only after its first ``warm_nis_updates`` updates pass a NIS
    gate: their sum below ``warm_nis_sum_bound`` (chi-square, 3 N dof, 99.9 %).  As the sum
    only grows, it fails as soon as it exceeds the bound: then the bank is dropped and the
    next sample pair starts the cold start.  Returns False when it failed."""
    s.validate_nis_sum += s.nis
    s.validate_left -= 1
    if not s.validate_nis_sum <= c.warm_nis_sum_bound:          # NaN fails too
        s.validate_left = 0
        s.warm = WARM_REJECTED
        s.warm_t = s.t_prev
        _reinitialise(s)
        return False
    if s.validate_left == 0:
        s.warm = WARM_VALIDATED
        s.warm_t = s.t_prev
    return True


@njit(cache=True)
def _update_all(s, c, b_sc, b_tet):
    """Update every live hypothesis, score, prune, select; NIS health of the selection."""
    nis_h = np.full(NH, np.nan)
    innov_h = np.zeros((NH, 3))
    innov = np.zeros(3)
    r_sc = c.r_sc_t2.copy()
    r_tet = c.r_tet_t2.copy()
    # scores only matter while several hypotheses compete (they restart at 0 at each seeding)
    competing = c.estimator == ESTIMATOR_ROBUST and s.phase == PHASE_ACQUIRING
    for i in range(NH):
        if not s.halive[i]:
            continue
        x = s.hx[i].copy()
        Y = s.hY[i].copy()
        scored = competing and not s.hfresh[i]
        ld = acquisition.log_det_s(x, Y, b_sc, r_sc, r_tet) if scored else 0.0
        xn, yn, nis = ekf.update(x, Y, b_tet, b_sc, r_sc, r_tet, innov, c.n_iter)
        if not (np.all(np.isfinite(xn)) and np.all(np.isfinite(yn)) and math.isfinite(ld)):
            s.halive[i] = 0                  # a non-finite update: this one is gone
            continue
        s.hx[i, :] = xn
        s.hY[i, :, :] = yn
        s.hupdates[i] += 1
        if scored:
            s.hscore[i] += nis + ld
        s.hfresh[i] = 0
        nis_h[i] = nis
        innov_h[i, :] = innov
    best = -1
    for i in range(NH):
        if s.halive[i] and (best < 0 or s.hscore[i] < s.hscore[best]):
            best = i
    if best < 0:
        _reinitialise(s)
        return
    for i in range(NH):
        if s.halive[i] and i != best:
            d = max(abs(acquisition.wrap_pi(s.hx[i, 0] - s.hx[best, 0])),
                    abs(acquisition.wrap_pi(s.hx[i, 1] - s.hx[best, 1])))
            if s.hscore[i] - s.hscore[best] > c.prune_gate or d < c.merge_rad:
                s.halive[i] = 0
    n_alive = 0
    for i in range(NH):
        if s.halive[i]:
            n_alive += 1
    s.phase = PHASE_LOCKED if n_alive == 1 else PHASE_ACQUIRING
    s.best = best
    s.nis = nis_h[best]
    s.innov_t[:] = innov_h[best]
    s.updated = True
    if s.validate_left > 0 and not _warm_check(s, c):
        return
    s.high_nis = s.high_nis + 1 if s.nis > c.nis_bound else 0
    s.diverged = s.high_nis >= c.diverge_cycles
    if s.high_nis >= c.reset_cycles:
        _reinitialise(s)
    elif (c.estimator == ESTIMATOR_ROBUST and s.high_nis == c.diverge_cycles
          and s.phase == PHASE_LOCKED):
        s.branch_checks += 1                     # NIS-gated branch check
        _seed(s, c, b_sc, b_tet)


@njit(cache=True)
def _finite3(v):
    return v.shape[0] == 3 and math.isfinite(v[0]) and math.isfinite(v[1]) and \
        math.isfinite(v[2])


@njit(cache=True)
def _decide(s, c, ground_code):
    """Step 4: the estimate, converged / healthy, Vtilde, ED power and the law."""
    p = c.p.copy()
    if s.phase == PHASE_EMPTY:
        s.x[:] = 0.0                             # the paper's x0; never reported as valid
        s.angle_sigma_rad = np.inf
        s.rate_sigma_rad_s = np.inf
        s.v_tilde_sigma = np.inf
    else:
        b = s.best
        s.x[:] = s.hx[b]
        P = ekf.inv_spd(s.hY[b].copy())
        va = max(P[0, 0], P[1, 1])
        vr = max(P[2, 2], P[3, 3])
        s.angle_sigma_rad = math.sqrt(va) if va >= 0 else np.inf   # NaN (not SPD) -> inf
        s.rate_sigma_rad_s = math.sqrt(vr) if vr >= 0 else np.inf
        s.v_tilde_sigma = model.v_tilde_sigma(s.x.copy(), P, p[model.P_OMEGA0])
    x = s.x.copy()
    p[model.P_IM] = s.i_mean_power_a
    s.v_tilde = model.v_tilde(x, p[model.P_OMEGA0])
    s.ed_power_w = model.ed_power_w(x, p, s.b_hold_t.copy())
    in_range = (acquisition.in_joint_range(acquisition.wrap_pi(x[0]),
                                           acquisition.wrap_pi(x[1]))
                and abs(x[2]) <= c.rate_valid_max_rad_s and abs(x[3]) <= c.rate_valid_max_rad_s
                and s.v_tilde <= c.v_tilde_valid_max)
    # hysteresis: a converged estimate stays so while its 1-sigma is within
    # converged_exit_factor x the entry bounds (an observability dip does not flap the law)
    f = c.converged_exit_factor if s.converged else 1.0
    s.converged = (s.phase == PHASE_LOCKED and s.hupdates[s.best] >= c.warmup_cycles
                   and not s.diverged and in_range and s.validate_left == 0
                   and s.angle_sigma_rad <= f * c.angle_sigma_max_rad
                   and s.rate_sigma_rad_s <= f * c.rate_sigma_max_rad_s
                   and s.v_tilde_sigma <= f * c.v_tilde_sigma_max)
    s.sc_missing = s.sc_silent >= c.silent_cycles
    s.tet_missing = s.tet_silent >= c.silent_cycles
    fault = s.diverged or s.sc_missing or s.tet_missing
    s.healthy = s.converged and not fault
    health = (control.HEALTH_FAULT if fault else control.HEALTH_OK if s.converged
              else control.HEALTH_ACQUIRING)
    closed, reason = control.law(c.mode_code, s.v_tilde, s.ed_power_w, health,
                                 c.v_tilde_threshold, c.power_threshold_w, c.safe_closed,
                                 ground_code)
    s.closed = closed
    s.reason = reason


@njit(cache=True)
def fsw_step(st, cfg, t_s, sc_nt, sc_status, tet_nt, tet_status, current_ma, ground_code):
    """One cycle of the flight software (module doc), in place on the state record ``st``.

    Parameters
    ----------
    st, cfg : record arrays (1,)
        :data:`STATE_DTYPE` (updated) and :data:`CONFIG_DTYPE`.
    t_s : float
        Sample time (SIM_TIME), s.
    sc_nt, tet_nt : (3,) float arrays
        Spacecraft TAM (orbital axes) and tether TAM (tether axes), nT; NaN when absent.
    sc_status, tet_status : int
        Their STATUS; anything but VALID (0) counts as missing.
    current_ma : float
        EDT_HK cathode current I(0), mA; NaN keeps the last one.
    ground_code : int
        :data:`firmware_sim.control.GROUND_NONE`, 0 (open) or 1 (closed).

    The outputs are the state's output fields (``x``, ``closed``, ``reason``, ``converged``,
    ``nis``, ...).
    """
    s = st[0]
    c = cfg[0]
    s.cycles += 1
    sc_ok = sc_status == STATUS_VALID and _finite3(sc_nt)
    tet_ok = tet_status == STATUS_VALID and _finite3(tet_nt)
    if s.has_prev:
        dt = t_s - s.t_prev
        if not dt > 0.0:                         # backwards, repeated or NaN
            s.time_faults += 1
        elif dt > c.max_gap_s:
            _reinitialise(s)
        else:
            _predict_all(s, c, dt)
    if math.isfinite(t_s) and (not s.has_prev or t_s > s.t_prev):
        s.t_prev = t_s
        s.has_prev = True
    s.sc_silent = 0 if sc_ok else s.sc_silent + 1
    s.tet_silent = 0 if tet_ok else s.tet_silent + 1
    s.updated = False
    s.nis = np.nan
    b_sc = sc_nt * NT
    if sc_ok and tet_ok:
        b_tet = tet_nt * NT
        if s.phase == PHASE_EMPTY:
            _seed(s, c, b_sc, b_tet)
        if s.phase != PHASE_EMPTY:
            _update_all(s, c, b_sc, b_tet)
    if sc_ok:
        s.b_hold_t[:] = b_sc
    if math.isfinite(current_ma):
        s.i_mean_a = max(current_ma * 1e-3, 0.0) * c.im_over_icathode
        if s.i_mean_a > 1e-6:
            s.i_mean_power_a = s.i_mean_a
    _decide(s, c, ground_code)
