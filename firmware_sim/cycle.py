"""One flight-software cycle: (state, measurements) -> (state, command, telemetry).

:class:`FlightSoftware` is pure apart from its own state: no bus, clock, file or logger.  The
``edt-fsw`` process (:mod:`firmware_sim.process`), the Monte Carlo study and the offline active
deorbit all drive this same object (or, in the Monte Carlo kernel, the same compiled
:func:`firmware_sim.ekf.predict` / :func:`firmware_sim.ekf.update`).

Per cycle at time ``t_s``:

1. predict from the previous cycle's time with the field and current held from it
   (``firmware_sim.ekf.predict``); a gap above ``max_gap_s`` or a clock going backwards
   reinitialises the filter / skips the prediction;
2. update when both TAM readings are present and finite (else predict only);
3. health: NIS above ``nis_bound`` for ``diverge_cycles`` updates in a row -> diverged; for
   ``reset_cycles`` -> filter reset (counted); a TAM silent ``silent_cycles`` cycles -> flagged;
   healthy = at least ``warmup_cycles`` updates, rate 1-sigma <= ``rate_sigma_max_rad_s``, not
   diverged, no TAM flagged (else the law gives WATCHDOG);
4. the switch law (:func:`firmware_sim.control.law`) on the estimate.

Steps 2-4 are the compiled functions :func:`update_step` (update + NIS bookkeeping) and
:func:`decide` (health, Vtilde, ED power, law): the Python cycle here (and so ``edt-fsw``) and
the compiled offline deorbit (``bench.active_deorbit``) call the same two functions, with
:func:`firmware_sim.ekf.predict` before them; only the bookkeeping of the state (attributes
here, arrays there) is written twice.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from numba import njit

from firmware_sim import control, ekf, model
from firmware_sim.config import FSWConfig

NT = 1e-9


@njit(cache=True)
def rate_sigma(Y):
    """Largest 1-sigma of the two rate estimates from the information matrix (rad/s)."""
    P = ekf.inv_spd(Y)
    v = max(P[2, 2], P[3, 3])
    return math.sqrt(v) if v >= 0 else math.inf       # NaN (Y not SPD) -> inf: unhealthy


@njit(cache=True)
def update_step(x, Y, b_tet_t, b_sc_t, r_sc, r_tet, innov, n_iter, high_nis, nis_bound,
                diverge_cycles, reset_cycles):
    """Measurement update and the NIS health bookkeeping of one cycle (step 2-3).

    Returns ``(x, Y, nis, updated, high_nis, diverged, reset)``: ``updated`` when the update
    gave a finite estimate (then ``high_nis`` counts the consecutive updates with NIS above
    ``nis_bound`` and ``diverged`` is ``high_nis >= diverge_cycles``); ``reset`` asks the
    caller to reinitialise the filter (``high_nis >= reset_cycles``, or a non-finite update,
    which leaves x and Y unchanged).
    """
    x_new, y_new, nis = ekf.update(x, Y, b_tet_t, b_sc_t, r_sc, r_tet, innov, n_iter)
    if not (np.all(np.isfinite(x_new)) and np.all(np.isfinite(y_new))):
        return x, Y, nis, False, high_nis, False, True
    high_nis = high_nis + 1 if nis > nis_bound else 0
    return (x_new, y_new, nis, True, high_nis, high_nis >= diverge_cycles,
            high_nis >= reset_cycles)


@njit(cache=True)
def decide(x, Y, p, b_hold_t, i_m_power_a, updates, diverged, sc_missing, tet_missing,
           warmup_cycles, rate_sigma_max_rad_s, mode_code, v_tilde_threshold,
           power_threshold_w, safe_closed, ground_code):
    """Health, Vtilde, ED power and the switch law of one cycle (steps 3-4).

    healthy = at least ``warmup_cycles`` updates, not diverged, no TAM flagged and the rate
    1-sigma (:func:`rate_sigma`) <= ``rate_sigma_max_rad_s``.  Vtilde is Eq. 18'' (corrected)
    at the estimate with the configured w0; the power ``M_ED . omega_rel`` uses the field held
    from the spacecraft TAM and ``i_m_power_a`` (the last flowing current, so that the sign
    is known while the circuit is open); ``p[P_IM]`` is set to it.

    Returns ``(closed, reason, v_tilde, ed_power_w, healthy)``.
    """
    healthy = (updates >= warmup_cycles and not diverged and not sc_missing
               and not tet_missing and rate_sigma(Y) <= rate_sigma_max_rad_s)
    vt = model.v_tilde(x, p[model.P_OMEGA0])
    p[model.P_IM] = i_m_power_a
    power = model.ed_power_w(x, p, b_hold_t)
    closed, reason = control.law(mode_code, vt, power, healthy, v_tilde_threshold,
                                 power_threshold_w, safe_closed, ground_code)
    return closed, reason, vt, power, healthy


@dataclass(slots=True)
class CycleResult:
    """What one cycle decided and knows (angles rad, rates rad/s, power W, field nT)."""

    switch_closed: bool
    reason: int
    x_hat: np.ndarray
    v_tilde: float
    ed_power: float
    nis: float
    diverged: bool
    resets: int
    tam_sc_missing: bool
    tam_tet_missing: bool
    updated: bool = False
    healthy: bool = False
    innovation_nt: np.ndarray | None = None


def _vec3(v) -> np.ndarray | None:
    """A finite 3-vector in tesla from nT, or None (absent or not finite)."""
    if v is None:
        return None
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.size != 3 or not np.all(np.isfinite(a)):
        return None
    return a * NT


class FlightSoftware:
    """The estimator + controller with its state; one :meth:`cycle` per 1 Hz sample."""

    def __init__(self, config: FSWConfig | None = None):
        self.config = (config or FSWConfig()).validate()
        c = self.config
        self.p = model.make_params(c.omega0, c.inertia_kg_m2, c.d_ed_m, c.conductive_length_m)
        self._q = np.full(4, c.q)
        self._r_sc = np.full(3, (c.sigma_tam_sc_nt * NT) ** 2)
        self._r_tet = np.full(3, (c.sigma_tam_tet_nt * NT) ** 2)
        self._phi = ekf.PHI_PAPER if c.phi == "paper" else ekf.PHI_SUBSTEP
        self._mode_code = control.MODE_CODES[c.mode]
        self.ground_closed: bool | None = None
        self.resets = 0
        self.cycles = 0
        self.time_faults = 0
        self._sc_silent = 0
        self._tet_silent = 0
        self._b_hold_t = np.zeros(3)
        self._i_m_a = 0.0                 # I_m of the last HK reading (propagation)
        self._i_m_power_a = c.current_ref_a * c.im_over_icathode   # for the power sign
        self._innov = np.zeros(3)
        self._init_filter()

    def _init_filter(self) -> None:
        self.x = np.zeros(4)
        self.Y = np.eye(4) * self.config.p0_inv
        self.t_prev: float | None = None
        self.updates = 0
        self._high_nis = 0
        self.diverged = False

    def rate_sigma_rad_s(self) -> float:
        """Largest 1-sigma of the two rate estimates, from the information matrix (rad/s)."""
        return float(rate_sigma(self.Y))

    def reset(self) -> None:
        """Reinitialise the estimate (x0 = 0, Y0 = p0_inv I) and count it."""
        self.resets += 1
        t_prev = self.t_prev
        self._init_filter()
        self.t_prev = t_prev

    def cycle(self, t_s: float, tam_sc_nt=None, tam_tet_nt=None,
              current_a: float | None = None) -> CycleResult:
        """Run one cycle.

        Parameters
        ----------
        t_s : float
            Sample time (s), e.g. SIM_TIME.
        tam_sc_nt : array_like (3,) or None
            Spacecraft TAM, orbital axes (nT); None when no valid frame arrived.
        tam_tet_nt : array_like (3,) or None
            Tether TAM, tether axes (nT); None when no valid frame arrived.
        current_a : float or None
            Cathode current I(0) from EDT_HK (A); None keeps the last one.
        """
        c = self.config
        self.cycles += 1
        b_sc = _vec3(tam_sc_nt)
        b_tet = _vec3(tam_tet_nt)
        if self.t_prev is not None:
            dt = float(t_s) - self.t_prev
            if not math.isfinite(dt) or dt <= 0:
                self.time_faults += 1
            elif dt > c.max_gap_s:
                self.reset()
            else:
                self.p[model.P_IM] = self._i_m_a
                self.x, self.Y = ekf.predict(self.x, self.Y, self.p, self._b_hold_t, dt,
                                             c.step_s, self._q, self._phi)
        if math.isfinite(t_s) and (self.t_prev is None or t_s > self.t_prev):
            self.t_prev = float(t_s)

        self._sc_silent = 0 if b_sc is not None else self._sc_silent + 1
        self._tet_silent = 0 if b_tet is not None else self._tet_silent + 1
        nis = float("nan")
        updated = False
        if b_sc is not None and b_tet is not None:
            x_new, y_new, nis, updated, self._high_nis, diverged, do_reset = update_step(
                self.x, self.Y, b_tet, b_sc, self._r_sc, self._r_tet, self._innov,
                c.update_iterations, self._high_nis, c.nis_bound, c.diverge_cycles,
                c.reset_cycles)
            if updated:
                self.x, self.Y = x_new, y_new
                self.updates += 1
                self.diverged = diverged
            if do_reset:
                self.reset()
        if b_sc is not None:
            self._b_hold_t = b_sc
        if current_a is not None and math.isfinite(current_a):
            self._i_m_a = max(float(current_a), 0.0) * c.im_over_icathode
            if self._i_m_a > 1e-6:
                self._i_m_power_a = self._i_m_a

        sc_missing = self._sc_silent >= c.silent_cycles
        tet_missing = self._tet_silent >= c.silent_cycles
        ground = (control.GROUND_NONE if self.ground_closed is None
                  else int(bool(self.ground_closed)))
        closed, reason, vt, power, healthy = decide(
            self.x, self.Y, self.p, self._b_hold_t, self._i_m_power_a, self.updates,
            self.diverged, sc_missing, tet_missing, c.warmup_cycles, c.rate_sigma_max_rad_s,
            self._mode_code, c.v_tilde_threshold, c.power_threshold_w, c.safe_closed, ground)
        closed, reason, vt, power = bool(closed), int(reason), float(vt), float(power)
        healthy, updated, nis = bool(healthy), bool(updated), float(nis)
        return CycleResult(closed, reason, self.x.copy(), vt, power, nis, self.diverged,
                           self.resets, sc_missing, tet_missing, updated, healthy,
                           self._innov / NT if updated else None)
