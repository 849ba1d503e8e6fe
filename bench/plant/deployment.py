"""Passive tether deployment of the paper's Sec. III (Eq. 15, Figs. 2-3).

Model
-----
Two point masses, the spacecraft m_s and the ejected ballast m_b (the spool travels with
the ballast and pays the tether out), move in the rotating orbital frame (r, theta, h) of a
circular orbit with mean motion omega0, origin at the system's centre of mass. Relative to
that origin each mass obeys the Clohessy-Wiltshire (Hill) equations (Ref. 11 of the paper):

    x'' = 3 omega0^2 x + 2 omega0 y' + f_x / m      (r: tidal 2 w^2 x + centrifugal w^2 x)
    y'' = -2 omega0 x'             + f_y / m      (theta: tidal -w^2 y and centrifugal +w^2 y
                                                   cancel)
    z'' = -omega0^2 z              + f_z / m      (h: tidal; stays 0 for an in-plane start)

i.e. the paper's gravity-gradient force 3 m x omega0^2 along r (which in CW already contains
the centrifugal term) and the Coriolis force -2 m omega0 x v with omega0 = [0 0 omega0].
The deployment starts in the orbit plane along r, so the motion stays planar (z = 0).

The tether is a massless string of deployed length d_t (its mass is neglected: the two end
masses are constant). It is taut when the separation rho = |r_b - r_s| equals d_t and the
masses separate (rho' > 0); then it pays out (d_t = rho) against the spool friction of
Eq. 15, which is the tether tension:

    T = 0                      for d_t <= 100 m (the first 100 m are wound outside the spool)
    T = 0.05 kg/s * d_t'       beyond,

applied equal and opposite on both masses along the tether, opposing the deployment. When
rho' < 0 the string goes slack (T = 0, d_t keeps its maximum). The spring ejection gives the
ballast the relative velocity v0 along +r (away from the Earth: the tether runs up from the
cathode at the spacecraft), momentum conserved. Deployment ends when d_t reaches the full
length (2.4 km for the optimized system: Eq. 15's range 0.1 <= d_t <= 2.4 km).

Invariants used by the tests: the Jacobi integral of the CW equations,
E_J = sum m [(x'^2 + y'^2)/2 - (3/2) omega0^2 x^2], changes only by the friction work,
dE_J/dt = -T rho'; internal forces leave the centre of mass at rest at the origin.

Integrator: classical RK4 with a fixed step (the paper's choice), in numba.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from bench.plant.constants import M_BALLAST_KG, M_SPACECRAFT_KG, MU_EARTH_M3_S2, R_EARTH_M

FRICTION_KG_S = 0.05          # Eq. 15
FREE_LENGTH_M = 100.0         # Eq. 15: no friction for the first 0.1 km
FULL_LENGTH_M = 2400.0        # Eq. 15's upper limit = L' of the optimized system
ALTITUDE_M = 300e3            # Sec. III
PAPER_V0_M_S = (1.5, 2.0, 2.5, 3.0)


@numba.njit(cache=True)
def _rhs(s, d_t, m_s, m_b, w, c_f, free_len):
    """Time derivative of the state (xs, ys, xb, yb, vxs, vys, vxb, vyb, work)."""
    rx = s[2] - s[0]
    ry = s[3] - s[1]
    rho = math.sqrt(rx * rx + ry * ry)
    tension = 0.0
    rho_dot = 0.0
    ux = 0.0
    uy = 0.0
    if rho > 0.0:
        ux = rx / rho
        uy = ry / rho
        rho_dot = ux * (s[6] - s[4]) + uy * (s[7] - s[5])
        if rho_dot > 0.0 and rho >= d_t * (1.0 - 1e-12) and max(rho, d_t) > free_len:
            tension = c_f * rho_dot
    out = np.empty(9)
    out[0] = s[4]
    out[1] = s[5]
    out[2] = s[6]
    out[3] = s[7]
    w2 = w * w
    # spacecraft: tension pulls it towards the ballast (+u); ballast: towards the spacecraft
    out[4] = 3.0 * w2 * s[0] + 2.0 * w * s[5] + tension * ux / m_s
    out[5] = -2.0 * w * s[4] + tension * uy / m_s
    out[6] = 3.0 * w2 * s[2] + 2.0 * w * s[7] - tension * ux / m_b
    out[7] = -2.0 * w * s[6] - tension * uy / m_b
    out[8] = tension * rho_dot            # power dissipated by the spool friction
    return out


@numba.njit(cache=True)
def _integrate(s0, m_s, m_b, w, c_f, free_len, full_len, dt, t_max, every):
    n_max = int(t_max / dt) + 1
    n_rec = n_max // every + 2
    rec_t = np.empty(n_rec)
    rec_s = np.empty((n_rec, 9))
    rec_d = np.empty(n_rec)
    s = s0.copy()
    d_t = 0.0
    t = 0.0
    k_rec = 0
    rec_t[0] = 0.0
    rec_s[0] = s
    rec_d[0] = 0.0
    k_rec = 1
    t_end = -1.0
    s_end = s.copy()
    for n in range(1, n_max):
        k1 = _rhs(s, d_t, m_s, m_b, w, c_f, free_len)
        k2 = _rhs(s + 0.5 * dt * k1, d_t, m_s, m_b, w, c_f, free_len)
        k3 = _rhs(s + 0.5 * dt * k2, d_t, m_s, m_b, w, c_f, free_len)
        k4 = _rhs(s + dt * k3, d_t, m_s, m_b, w, c_f, free_len)
        s_new = s + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        rho = math.hypot(s_new[2] - s_new[0], s_new[3] - s_new[1])
        d_new = max(d_t, rho)
        if d_new >= full_len:
            # linear interpolation of the crossing inside the step
            f = (full_len - d_t) / (d_new - d_t) if d_new > d_t else 1.0
            t_end = t + f * dt
            s_end = s + f * (s_new - s)
            d_t = full_len
            s = s_new
            t = t + dt
            break
        s = s_new
        d_t = d_new
        t = t + dt
        if n % every == 0 and k_rec < n_rec:
            rec_t[k_rec] = t
            rec_s[k_rec] = s
            rec_d[k_rec] = d_t
            k_rec += 1
    if t_end >= 0.0:
        if k_rec < n_rec:
            rec_t[k_rec] = t_end
            rec_s[k_rec] = s_end
            rec_d[k_rec] = full_len
            k_rec += 1
    else:
        s_end = s
    return rec_t[:k_rec], rec_s[:k_rec], rec_d[:k_rec], t_end, s_end, d_t


@dataclass
class DeploymentResult:
    """Outcome of one deployment run (SI units; angles in rad).

    ``deployed`` is False when t_max elapsed first; then the deployment time is NaN and the
    "final" values are those at t_max.
    """

    v0_m_s: float
    deployed: bool
    deploy_time_s: float
    final_rate_m_s: float
    max_rate_m_s: float
    final_alpha_rad: float
    final_length_m: float
    free_phase_end_s: float
    min_rate_after_free_m_s: float
    omega0_rad_s: float
    t_s: np.ndarray
    length_m: np.ndarray
    rate_m_s: np.ndarray
    alpha_rad: np.ndarray
    states: np.ndarray    # (N, 9): xs, ys, xb, yb, vxs, vys, vxb, vyb, friction work (J)

    def summary(self) -> dict:
        return {
            "v0_m_s": self.v0_m_s,
            "deployed": self.deployed,
            "deploy_time_min": self.deploy_time_s / 60.0,
            "final_rate_m_s": self.final_rate_m_s,
            "max_rate_m_s": self.max_rate_m_s,
            "min_rate_after_free_m_s": self.min_rate_after_free_m_s,
            "free_phase_end_min": self.free_phase_end_s / 60.0,
            "final_alpha_deg": math.degrees(self.final_alpha_rad),
            "final_length_m": self.final_length_m,
        }


def mean_motion_rad_s(altitude_m: float) -> float:
    """omega0 = sqrt(mu / a^3) of a circular orbit at this altitude."""
    a = R_EARTH_M + altitude_m
    return math.sqrt(MU_EARTH_M3_S2 / a ** 3)


def _kinematics(states):
    rx = states[:, 2] - states[:, 0]
    ry = states[:, 3] - states[:, 1]
    rho = np.hypot(rx, ry)
    dvx = states[:, 6] - states[:, 4]
    dvy = states[:, 7] - states[:, 5]
    with np.errstate(invalid="ignore", divide="ignore"):
        # at zero separation the rate is the relative speed (the ejection instant)
        rho_dot = np.where(rho > 0, (rx * dvx + ry * dvy) / rho, np.hypot(dvx, dvy))
    return rho, rho_dot, np.arctan2(ry, rx)


def jacobi_energy_j(states, m_s_kg, m_b_kg, omega0_rad_s):
    """CW Jacobi integral sum m [(x'^2 + y'^2)/2 - (3/2) w^2 x^2] per recorded state, J."""
    w2 = omega0_rad_s ** 2
    e = 0.0
    for m, ix, ivx in ((m_s_kg, 0, 4), (m_b_kg, 2, 6)):
        e = e + m * (0.5 * (states[:, ivx] ** 2 + states[:, ivx + 1] ** 2)
                     - 1.5 * w2 * states[:, ix] ** 2)
    return e


def _check_inputs(positive: dict, non_negative: dict) -> None:
    """ValueError naming the first input that is not a finite number in its range."""
    for name, val in positive.items():
        if not (isinstance(val, (int, float)) and math.isfinite(val) and val > 0):
            raise ValueError(f"{name} must be a finite number > 0 (got {val!r})")
    for name, val in non_negative.items():
        if not (isinstance(val, (int, float)) and math.isfinite(val) and val >= 0):
            raise ValueError(f"{name} must be a finite number >= 0 (got {val!r})")
    dt_s = positive["dt_s"]
    if dt_s > 10.0:
        raise ValueError(f"dt_s = {dt_s} s is too coarse for the ~60 s friction time scale; "
                         "use <= 10 s (default 0.25 s)")


def simulate_deployment(v0_m_s: float = 2.0, altitude_m: float = ALTITUDE_M,
                        length_m: float = FULL_LENGTH_M, m_s_kg: float = M_SPACECRAFT_KG,
                        m_b_kg: float = M_BALLAST_KG, friction_kg_s: float = FRICTION_KG_S,
                        free_length_m: float = FREE_LENGTH_M, dt_s: float = 0.25,
                        t_max_s: float = 6 * 3600.0, record_every_s: float = 5.0
                        ) -> DeploymentResult:
    """Run the Sec. III passive deployment.

    Parameters
    ----------
    v0_m_s : float
        Spring ejection speed of the ballast relative to the spacecraft, along +r.
    altitude_m : float
        Circular-orbit altitude (300 km in the paper).
    length_m : float
        Full tether length at which deployment ends (2.4 km).
    m_s_kg, m_b_kg : float
        Spacecraft and ejected (ballast + spool) masses.
    friction_kg_s : float
        Spool friction coefficient of Eq. 15 (0.05 kg/s).
    free_length_m : float
        Friction-free initial length (100 m).
    dt_s : float
        RK4 step; the fastest time scale is the friction one, m_red / c ~ 60 s.
    t_max_s : float
        Give up after this time (reported as ``deployed = False``).
    record_every_s : float
        Spacing of the recorded time series.
    """
    _check_inputs(positive={"v0_m_s": v0_m_s, "length_m": length_m, "m_s_kg": m_s_kg,
                            "m_b_kg": m_b_kg, "dt_s": dt_s, "t_max_s": t_max_s,
                            "record_every_s": record_every_s},
                  non_negative={"friction_kg_s": friction_kg_s, "free_length_m": free_length_m,
                                "altitude_m": altitude_m})
    w = mean_motion_rad_s(altitude_m)
    m_tot = m_s_kg + m_b_kg
    s0 = np.zeros(9)
    # Spring impulse: relative velocity v0 along +r, total momentum zero (CoM at rest).
    s0[4] = -v0_m_s * m_b_kg / m_tot
    s0[6] = v0_m_s * m_s_kg / m_tot
    every = max(1, int(round(record_every_s / dt_s)))
    t, st, d, t_end, s_end, d_last = _integrate(s0, float(m_s_kg), float(m_b_kg), w,
                                                float(friction_kg_s), float(free_length_m),
                                                float(length_m), float(dt_s),
                                                float(t_max_s), every)
    return _result(v0_m_s, free_length_m, w, t, st, d, t_end, s_end, d_last)


def _result(v0_m_s, free_length_m, w, t, st, d, t_end, s_end, d_last) -> DeploymentResult:
    """:func:`simulate_deployment`'s result from its integration."""
    rho, rho_dot, alpha = _kinematics(st)
    # deployment rate d_t' = rho' while paying out, 0 while slack
    paying = (rho >= d * (1 - 1e-9)) & (rho_dot > 0)
    rate = np.where(paying, rho_dot, 0.0)
    deployed = t_end >= 0.0
    _, rd_end, a_end = _kinematics(s_end[None, :])
    after = d > free_length_m
    free_end = float(t[np.argmax(after)]) if np.any(after) else math.nan
    return DeploymentResult(
        v0_m_s=float(v0_m_s),
        deployed=bool(deployed),
        deploy_time_s=float(t_end) if deployed else math.nan,
        final_rate_m_s=float(max(rd_end[0], 0.0)),
        max_rate_m_s=float(np.max(rate)),
        final_alpha_rad=float(a_end[0]),
        final_length_m=float(d_last),
        free_phase_end_s=free_end,
        min_rate_after_free_m_s=float(np.min(rate[after])) if np.any(after) else math.nan,
        omega0_rad_s=w,
        t_s=t, length_m=d, rate_m_s=rate, alpha_rad=alpha, states=st,
    )


def steady_rate_estimate_m_s(length_m, altitude_m=ALTITUDE_M, m_s_kg=M_SPACECRAFT_KG,
                             m_b_kg=M_BALLAST_KG, friction_kg_s=FRICTION_KG_S):
    """Quasi-static payout rate where friction balances the radial gravity gradient.

    c d_t' = 3 omega0^2 m_red d_t (tether along r, inertia and Coriolis neglected), so the
    length grows as exp(t / tau) with tau = c / (3 omega0^2 m_red).
    """
    w = mean_motion_rad_s(altitude_m)
    m_red = m_s_kg * m_b_kg / (m_s_kg + m_b_kg)
    return 3.0 * w * w * m_red * length_m / friction_kg_s
