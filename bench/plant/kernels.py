"""The coupled plant's compiled kernels: orbit, libration, field, ionosphere, bare-tether current.

State (ECI, SI) ``y = [r(3), v(3), u(3), w(3)]``: centre-of-mass position and velocity, tether
unit vector u (spacecraft → ballast, the paper's τ) and its inertial angular velocity w ⊥ u::

    r̈ = a_grav(r) + F_ED/M             two-body + J2 (orbit.accel_m_s2), ED force Eq. 8
    u̇ = w × u,  J ẇ = M_G + M_ED       libration.py (Eqs. 29, 30)

Where each quantity is evaluated
--------------------------------
- B (IGRF, ``nmax`` 10 by default, ECEF → ECI by GMST) at the centre of mass, re-evaluated at
  every Runge–Kutta stage; it drives F_ED, M_ED and E_m.
- n_e (ionosphere) and the current at the centre of mass, once per step.
- E_m = ((v − ω_E × r) × B) · u (the plasma co-rotates with the Earth). The OML current is
  computed with the exact solution of ``oml.solve_current`` at the start of each step and
  HELD over the step (a zero-order hold: the current depends on n_e, which varies on the
  orbital time scale, and on E_m; the step-halving test in test_simulator.py bounds the
  error); it is zero when the switch is open, E_m ≤ 0 or n_e ≤ 0.
- The TAMs sit at the spacecraft, i.e. at r − C_M u (C_M ≈ 350 m below the CoM for the
  optimized system); :func:`sensor_field_nt` evaluates the field there (a ~5 nT difference).

Integrator: fixed-step RK4 (:func:`rk4_held_current`); after each step ``|u| = 1`` and
``w ⊥ u`` are restored (libration.project). Altitudes are ``|r| − R_EARTH_M`` (the paper's
a − R_E of Eq. 12) unless named ``*_geodetic_*``.

Every kernel takes the parameter vector ``p`` (:meth:`parameters.SystemParams.vector`) and the
field/ionosphere arguments ``g, h, nmax, gmst0_rad, ut_epoch_h, ion``
(:meth:`parameters.Environment.kernel_args`) as separate arguments: numba compiles no Python
objects, so a kernel's argument list (up to 12) is that pack plus its own few inputs.
"""
from __future__ import annotations

import math
from collections import namedtuple

import numba
import numpy as np

from bench.plant import constants as C
from bench.plant.frames import ecef_to_geodetic, eci_to_ecef, gmst_rad
from bench.plant.igrf import b_eci_nt
from bench.plant.ionosphere import ne_at_eci_m3
from bench.plant.libration import (angles_from_state, ed_force_n, ed_power_normalised,
                                   ed_torque_n_m, gravity_torque_n_m, mean_motion_rad_s,
                                   project, r_ts, v_tilde)
from bench.plant.oml import solve_current
from bench.plant.orbit import accel_m_s2, orbital_frame
from bench.plant.parameters import P_CM, P_J, P_LCU, P_MASS, P_NSTR, P_RW, P_SIGMA, P_VDROP

# The electrodynamic record ``el`` (float64, N_EL) of one step, from :func:`electrodynamics`:
EL_E_M = 0              # motional field E_m along the tether, V/m
EL_N_E = 1              # electron density at the centre of mass, m^-3
EL_I_CATHODE = 2        # cathode current I(0), A (held over the step)
EL_I_MEAN = 3           # along-tether mean current I_m, A (held over the step)
EL_C_ED = 4             # distance of the ED force's centre above the cathode, m
N_EL = 5

#: Derived truth of :func:`truth_core` (SI; angles rad, lat/lon deg, b_orb_nt nT at the CoM in
#: orbital axes, f_ed_n N in ECI, d_ed_m the ED centre's distance above the CoM).
TruthRecord = namedtuple("TruthRecord", (
    "alt_m", "alpha_rad", "beta_rad", "alpha_rate_rad_s", "beta_rate_rad_s", "v_tilde",
    "omega0_rad_s", "ed_power_norm", "lat_deg", "lon_deg", "alt_geodetic_m", "b_orb_nt",
    "f_ed_n", "d_ed_m"))


@numba.njit(cache=True)
def _b_eci_t(r, t, g, h, nmax, gmst0_rad):
    return b_eci_nt(r, t, gmst0_rad, g, h, nmax) * 1e-9


@numba.njit(cache=True)
def electron_density_m3(ion, r, t, gmst0_rad, ut_epoch_h):
    """n_e (m^-3) at the ECI position ``r`` and time ``t`` (``ion`` = Ionosphere.params)."""
    return ne_at_eci_m3(ion[0], ion[1], ion[2], ion[3], ion[4], ion[5], ion[6], ion[7],
                        ion[8], ion[9], ion[10], ion[11], r, t, gmst0_rad, ut_epoch_h)


@numba.njit(cache=True)
def electrodynamics(t, y, closed, p, g, h, nmax, gmst0_rad, ut_epoch_h, ion):
    """``(el, b_eci_t)`` at the start of a step: the record ``EL_*`` of E_m, n_e and the
    currents held over the step, and the field (ECI, T) at the CoM, reused by RK4 stage 1."""
    r = y[0:3]
    v = y[3:6]
    u = y[6:9]
    b = _b_eci_t(r, t, g, h, nmax, gmst0_rad)
    vrel = v.copy()
    vrel[0] += C.OMEGA_EARTH_RAD_S * r[1]          # v − ω_E ẑ × r
    vrel[1] -= C.OMEGA_EARTH_RAD_S * r[0]
    vb0 = vrel[1] * b[2] - vrel[2] * b[1]
    vb1 = vrel[2] * b[0] - vrel[0] * b[2]
    vb2 = vrel[0] * b[1] - vrel[1] * b[0]
    e_m = vb0 * u[0] + vb1 * u[1] + vb2 * u[2]
    n_e = electron_density_m3(ion, r, t, gmst0_rad, ut_epoch_h)
    el = np.zeros(N_EL)
    el[EL_E_M] = e_m
    el[EL_N_E] = n_e
    el[EL_C_ED] = 5.0 / 14.0 * p[P_LCU]           # short-tether limit (Eq. 4) when no current
    if closed and e_m > 0.0 and n_e > 0.0:
        i_cathode_a, i_mean_a, c_ed_m, _phi = solve_current(e_m, n_e, p[P_LCU], p[P_RW],
                                                            p[P_SIGMA], p[P_NSTR], p[P_VDROP])
        if math.isfinite(i_mean_a) and i_mean_a > 0.0:
            el[EL_I_CATHODE] = i_cathode_a
            el[EL_I_MEAN] = i_mean_a
            el[EL_C_ED] = c_ed_m
    return el, b


@numba.njit(cache=True)
def state_derivative(y, i_mean_a, d_ed_m, p, b_eci_t):
    """ẏ with the field ``b_eci_t`` (ECI, T) at r given and the mean current held."""
    r = y[0:3]
    u = y[6:9]
    w = y[9:12]
    dy = np.empty(12)
    acc = accel_m_s2(r)
    m_ext = np.zeros(3)
    if i_mean_a != 0.0:
        f = ed_force_n(i_mean_a, p[P_LCU], u, b_eci_t)
        acc += f / p[P_MASS]
        m_ext = ed_torque_n_m(d_ed_m, u, f)
    mg = gravity_torque_n_m(r, u, p[P_J])
    dy[0:3] = y[3:6]
    dy[3:6] = acc
    dy[6] = w[1] * u[2] - w[2] * u[1]
    dy[7] = w[2] * u[0] - w[0] * u[2]
    dy[8] = w[0] * u[1] - w[1] * u[0]
    dy[9:12] = (mg + m_ext) / p[P_J]
    return dy


@numba.njit(cache=True)
def _derivative_at(t, y, i_mean_a, d_ed_m, p, g, h, nmax, gmst0_rad):
    """ẏ; the field is evaluated only when a current flows."""
    if i_mean_a != 0.0:
        b = _b_eci_t(y[0:3], t, g, h, nmax, gmst0_rad)
    else:
        b = np.zeros(3)
    return state_derivative(y, i_mean_a, d_ed_m, p, b)


@numba.njit(cache=True)
def _rk4_combine(y, dt, k1, k2, k3, k4):
    """y + dt/6 (k1 + 2 k2 + 2 k3 + k4), then |u| = 1 and w ⊥ u restored (libration.project)."""
    yn = y + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    u, w = project(yn[6:9], yn[9:12])
    yn[6:9] = u
    yn[9:12] = w
    return yn


# 11 parameters: the state, the held current and lever arm, and the field model (g, h, nmax,
# GMST) that the inner stages evaluate; numba compiles no objects to group them in.
@numba.njit(cache=True)
def rk4_held_current(t, y, dt, i_mean_a, d_ed_m, p, g, h, nmax, gmst0_rad, b0):
    """One RK4 step with the current held; ``b0`` is the field at (t, r) for stage 1."""
    k1 = state_derivative(y, i_mean_a, d_ed_m, p, b0)
    k2 = _derivative_at(t + 0.5 * dt, y + 0.5 * dt * k1, i_mean_a, d_ed_m, p, g, h, nmax,
                        gmst0_rad)
    k3 = _derivative_at(t + 0.5 * dt, y + 0.5 * dt * k2, i_mean_a, d_ed_m, p, g, h, nmax,
                        gmst0_rad)
    k4 = _derivative_at(t + dt, y + dt * k3, i_mean_a, d_ed_m, p, g, h, nmax, gmst0_rad)
    return _rk4_combine(y, dt, k1, k2, k3, k4)


@numba.njit(cache=True)
def rk4_field_held(y, dt, i_mean_a, d_ed_m, p, b_eci_t):
    """One RK4 step with the current and the field ``b_eci_t`` (ECI, T) held over all four
    stages: one IGRF evaluation per step instead of four (the compiled active deorbit's
    default; its module doc bounds the error)."""
    k1 = state_derivative(y, i_mean_a, d_ed_m, p, b_eci_t)
    k2 = state_derivative(y + 0.5 * dt * k1, i_mean_a, d_ed_m, p, b_eci_t)
    k3 = state_derivative(y + 0.5 * dt * k2, i_mean_a, d_ed_m, p, b_eci_t)
    k4 = state_derivative(y + dt * k3, i_mean_a, d_ed_m, p, b_eci_t)
    return _rk4_combine(y, dt, k1, k2, k3, k4)


# 12 parameters: the step, the switch, and the environment models flattened (field: g, h,
# nmax, GMST; ionosphere: ut_epoch_h, ion) because numba compiles no objects.
@numba.njit(cache=True)
def advance(t, y, dt_total, n_sub, closed, p, g, h, nmax, gmst0_rad, ut_epoch_h, ion):
    """``n_sub`` RK4 steps covering ``dt_total`` s: returns (t, y, el of the last step)."""
    dt = dt_total / n_sub
    el = np.zeros(N_EL)
    for _ in range(n_sub):
        el, b0 = electrodynamics(t, y, closed, p, g, h, nmax, gmst0_rad, ut_epoch_h, ion)
        y = rk4_held_current(t, y, dt, el[EL_I_MEAN], el[EL_C_ED] - p[P_CM], p, g, h, nmax,
                             gmst0_rad, b0)
        t += dt
    return t, y, el


@numba.njit(cache=True)
def truth_core(t, y, el, p, g, h, nmax, gmst0_rad):
    """The derived truth (:data:`TruthRecord`) of state ``y`` with the held ``el``."""
    r = y[0:3]
    v = y[3:6]
    u = y[6:9]
    w = y[9:12]
    alpha, beta, alpha_rate, beta_rate = angles_from_state(r, v, u, w)
    w0 = mean_motion_rad_s(r)
    b_eci = _b_eci_t(r, t, g, h, nmax, gmst0_rad)
    f = ed_force_n(el[EL_I_MEAN], p[P_LCU], u, b_eci)
    d_ed = el[EL_C_ED] - p[P_CM]
    m_ed = ed_torque_n_m(d_ed, u, f)
    lat, lon, alt_gd = ecef_to_geodetic(eci_to_ecef(r, gmst_rad(t, gmst0_rad)))
    b_orb = orbital_frame(r, v) @ (b_eci * 1e9)
    alt = math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2]) - C.R_EARTH_M
    return TruthRecord(alt, alpha, beta, alpha_rate, beta_rate,
                       v_tilde(alpha, beta, alpha_rate, beta_rate, w0), w0,
                       ed_power_normalised(r, v, w, m_ed, p[P_J]), math.degrees(lat),
                       math.degrees(lon), alt_gd, b_orb, f, d_ed)


@numba.njit(cache=True, inline="always")
def _mat_vec3(m, x):
    """m @ x for a 3 x 3 matrix written out (numba's @ goes through BLAS: ~1 us a call)."""
    out = np.empty(3)
    for i in range(3):
        out[i] = m[i, 0] * x[0] + m[i, 1] * x[1] + m[i, 2] * x[2]
    return out


@numba.njit(cache=True)
def sensor_field_nt(t, y, alpha_rad, beta_rad, c_m_m, g, h, nmax, gmst0_rad):
    """The true field (nT) where both TAMs sit, at the spacecraft r − C_M u.

    Returns ``(b_orb_nt, b_tet_nt)``: in orbital axes (the spacecraft TAM) and in tether axes
    (R^TS(α, β) b_orb, Eqs. 19–20; the tether TAM). ``alpha_rad``, ``beta_rad`` are the
    libration angles of ``y`` (``libration.angles_from_state``), which callers already have.
    """
    r = y[0:3]
    b_orb = _mat_vec3(orbital_frame(r, y[3:6]), b_eci_nt(r - c_m_m * y[6:9], t, gmst0_rad, g,
                                                          h, nmax))
    return b_orb, _mat_vec3(r_ts(alpha_rad, beta_rad), b_orb)
