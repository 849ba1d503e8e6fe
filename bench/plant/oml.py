"""Bare-tether current: OML electron collection with the ohmic drop (paper Eqs. 1-10).

The bare copper segment runs from the hollow cathode at the spacecraft (x = 0) up to its top
end x = L. In the nondimensional variables of the paper (Eq. 1 and below it)

    xi = x / L*,   i = I / I*,   phi = Phi / (E_m L*)

the current and bias profiles obey (Eq. 2, Sanmartin et al. 1993)

    di/dxi = -(3/4) phi^(1/2)        (OML collection where phi > 0)
    dphi/dxi = 1 - i                  (motional field minus ohmic drop)

with i(l) = 0 (no collector at the top, Eq. 3) and phi(0) = phi_C at the cathode. The paper
takes an ideal hollow cathode, phi_C = 0; with a cathode voltage drop dV_C > 0 the bench uses
phi_C = -dV_C / (E_m L*) and, on the part of the tether below plasma potential (phi < 0),
neglects ion collection (the ion current is sqrt(m_i/m_e) ~ 170 times weaker): di/dxi = 0 there.

Exact solution (no quadrature of the ODE): d/dxi[(1 - i)^2 - phi^(3/2)] = 0, so with i(l) = 0

    (1 - i)^2 = 1 - phi_A^(3/2) + max(phi, 0)^(3/2) =: S(phi)^2,     phi_A = phi(l),

and xi(phi) = int_{phi_C}^{phi} dpsi / S(psi). The two-point problem is the ONE equation
xi(phi_A) = l in phi_A. We parametrise phi_A^(3/2) = sin^2(theta), so 1 - phi_A^(3/2) =
cos^2(theta) and i(0) = 1 - cos(theta) keep full relative precision at both ends (l -> 0 and
i(0) -> 1), and solve it by Newton's method safeguarded by bisection inside a bracket.
Writing g = 1/S - 1 >= 0:

    l           = (phi_A - phi_C) + Gamma,          Gamma = int g dphi
    int i dxi   = Gamma                             (because dphi/dxi = 1 - i)
    int xi i dxi = Gamma^2/2 - phi_C Gamma + int phi g dphi

so the mean current and C_ED need only the two integrals of g, evaluated by Gauss-Legendre
after the substitution phi = phi_A t^4 (which removes the phi^(3/2) and phi^(-3/4) endpoint
behaviour), on panels graded geometrically towards t = 0 when i(0) -> 1.

Ideal cathode, l >= 4: the solution saturates (phi_A = 1): phi = 0 and i = 1 on
[0, l - 4], then phi = ((xi - l + 4)/4)^4; the mean current is exactly (1 - 1/l) I*.

A double-strand tether is modelled as n identical, independent strands in parallel: each sees
the same E_m and n_e, the currents add and C_ED is unchanged. This assumes the strands are
separated by more than a few sheath radii (centimetres at LEO densities and ~100 V bias) so
that their OML sheaths do not shield each other; closely spaced strands would collect less.

All SI units. The scalar solver is ``numba.njit(cache=True)`` so the simulator can call it in
its compiled loop.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from bench.plant.constants import E_CHARGE_C, M_ELECTRON_KG
from bench.plant.oml_quadrature import length_and_slope, newton_bracketed, positive_part

#: Below this nondimensional length (ideal cathode) the short-tether closed form of Eq. 4 is
#: used: its relative error is O(l^{3/2}) ~ 1e-12, smaller than the root's round-off there.
L_SHORT_LIMIT = 1e-8

#: Ideal cathode: from this l on the saturated solution (exact for l >= 4) is used. Below 4,
#: 4 - l ~ 3.45 eps^(1/6) with eps = (1 - i(0))^2, so at 4 - l = 1e-3 the exact solution has
#: 1 - i(0) ~ 2e-11 and its I_m, C_ED differ from the saturated forms by < 1e-9.
L_SATURATED = 4.0 - 1e-3

#: C_ED / L of the short-tether limit (Eq. 10).
C_ED_SHORT_OVER_L = 5.0 / 14.0


@numba.njit(cache=True)
def characteristic_scales(e_m_v_m, n_e_m3, r_w_m, sigma_s_m):
    """Characteristic length L* and short-circuit current I* of a round bare wire (Eq. 1).

    OML current per unit length of a cylinder of perimeter p = 2 pi r_w at bias Phi > 0:
    dI/dx = e n_e (p/pi) sqrt(2 e Phi / m_e). Scaling Eq. 2 with I* = sigma E_m pi r_w^2 and
    Phi = E_m L* phi gives the 3/4 of Eq. 2 when

        L*^(3/2) = 3 pi sigma r_w sqrt(m_e E_m) / (8 e n_e sqrt(2 e)).

    Parameters
    ----------
    e_m_v_m : float
        Motional electric field along the tether, V/m (> 0 for collection).
    n_e_m3 : float
        Electron density, m^-3.
    r_w_m : float
        Wire radius, m.
    sigma_s_m : float
        Wire conductivity, S/m.

    Returns
    -------
    (L_star_m, I_star_a) : tuple of float
        ``(inf, 0.0)`` when any input is not positive or is NaN (no collection).
    """
    if not (e_m_v_m > 0.0 and n_e_m3 > 0.0 and r_w_m > 0.0 and sigma_s_m > 0.0):
        return math.inf, 0.0
    l32 = (3.0 * math.pi * sigma_s_m * r_w_m * math.sqrt(M_ELECTRON_KG * e_m_v_m)
           / (8.0 * E_CHARGE_C * n_e_m3 * math.sqrt(2.0 * E_CHARGE_C)))
    l_star = l32 ** (2.0 / 3.0)
    i_star = sigma_s_m * e_m_v_m * math.pi * r_w_m * r_w_m
    return l_star, i_star


# Cases returned by _solve
_NO_CURRENT = 0
_SHORT = 1
_GENERAL = 2
_SATURATED = 3

#: Cathode bias |phi_C| below which the ideal-cathode solution is used: the outputs differ by
#: O(|phi_C|) relative, and 1 - i(0) ~ |phi_C| / l stays far above double underflow.
PHI_C_NEGLIGIBLE = 1e-100


@numba.njit(cache=True)
def _solve(l, c):
    """Classify and solve xi(phi_A) = l. Returns (case, sin theta, cos theta)."""
    if not (l > c):
        return _NO_CURRENT, 0.0, 1.0
    if c == 0.0 and l < L_SHORT_LIMIT:
        return _SHORT, 0.0, 1.0
    if c == 0.0 and l >= L_SATURATED:
        return _SATURATED, 1.0, 0.0
    quarter = 0.25 * math.pi
    r2 = math.sqrt(0.5)
    f_mid, _ = length_and_slope(r2, r2, c)   # xi at theta = pi/4, i(0) = 1 - 1/sqrt(2)
    # Bounds: phi_A <= l - c (since l >= phi_A - phi_C) and, with c > 0, l >= c / cos(theta).
    p15 = min(1.0, (l - c) ** 1.5)
    d = l - c
    if f_mid >= l:
        # lower half, x = theta in (0, min(pi/4, theta_max)]; guess from the short-tether
        # relation l - c ~ phi_A + 0.3 phi_A^{5/2}
        hi = min(quarter, math.asin(math.sqrt(p15)))
        phi0 = d / (1.0 + 0.3 * d ** 1.5)
        x0 = math.asin(math.sqrt(min(phi0 ** 1.5, 1.0)))
        th = newton_bracketed(l, c, 0.0, hi, x0, False)
        return _GENERAL, math.sin(th), math.cos(th)
    # upper half, x = psi = pi/2 - theta in [psi_min, pi/4); guess from the saturation
    # asymptote 4 - l ~ 3.45 (1 - i(0))^{1/3}, or cos(theta) ~ c / (l - 4) beyond l = 4
    lo = math.acos(math.sqrt(p15))
    if c > 0.0:
        lo = max(lo, math.asin(min(1.0, c / l)))
    q0 = ((4.0 - min(d, 4.0)) / 3.45) ** 3
    if c > 0.0 and l > 4.0:
        q0 = max(q0, c / (l - 4.0 + 3.45 * q0 ** (1.0 / 3.0)))
    x0 = math.asin(min(q0, r2))
    psi = newton_bracketed(l, c, lo, quarter, x0, True)
    return _GENERAL, math.cos(psi), math.sin(psi)


@numba.njit(cache=True)
def solve_nondimensional(l, phi_c):
    """Exact nondimensional solution of Eq. 2 with i(l) = 0, phi(0) = phi_c <= 0.

    Parameters
    ----------
    l : float
        Nondimensional length L / L*.
    phi_c : float
        Cathode-end bias phi(0) = -dV_C / (E_m L*); 0 for the ideal hollow cathode.

    Returns
    -------
    (i_cathode, i_mean, c_ed_over_l, phi_a) : tuple of float
        i(0), (1/l) int_0^l i dxi, C_ED / L and phi(l). With no current (l <= -phi_c, or
        l <= 0) the first three are 0 and phi_a = phi_c + l.
    """
    c = -phi_c if phi_c < -PHI_C_NEGLIGIBLE else 0.0
    case, s, co = _solve(l, c)
    if case == _NO_CURRENT:
        return 0.0, 0.0, 0.0, l - c
    if case == _SHORT:
        l32 = l ** 1.5
        return 0.5 * l32, 0.3 * l32, C_ED_SHORT_OVER_L, l
    if case == _SATURATED:
        gamma = l - 1.0
        moment = 0.5 * gamma * gamma + 0.3
        return 1.0, gamma / l, moment / (l * gamma), 1.0
    g_pos, m_pos = positive_part(s, co, 1.0)
    # i(0) = 1 - cos(theta), written s^2 / (1 + cos) to keep precision as l -> 0
    i0 = s * s / (1.0 + co)
    g0 = i0 / co                           # 1/S - 1 on the negative-bias segment
    gamma = g_pos + c * g0
    moment_g = m_pos - 0.5 * c * c * g0
    moment = 0.5 * gamma * gamma + c * gamma + moment_g
    return i0, gamma / l, moment / (l * gamma), s ** (4.0 / 3.0)


@numba.njit(cache=True)
def solve_current(e_m_v_m, n_e_m3, length_m, r_w_m, sigma_s_m, n_strands, cathode_drop_v):
    """Bare-tether current of the whole tether: exact OML + ohmic solution of Eq. 2.

    Parameters
    ----------
    e_m_v_m : float
        Motional field along the tether (v_rel x B) . tau, V/m; tau points from the cathode
        (spacecraft) to the top. ``<= 0``: the cathode is at the wrong end, no current.
    n_e_m3 : float
        Ambient electron density, m^-3.
    length_m : float
        Bare (conductive) length L, m.
    r_w_m : float
        Wire radius, m.
    sigma_s_m : float
        Conductivity, S/m.
    n_strands : float
        Number of identical parallel strands (2 for Micro-EDOARD).
    cathode_drop_v : float
        Hollow-cathode voltage drop dV_C >= 0, V (0: ideal cathode, the paper's Eq. 3).

    Returns
    -------
    (i_cathode_a, i_mean_a, c_ed_m, phi_a) : tuple of float
        Cathode current I(0) and mean current I_m = (1/L) int I dx, both summed over the
        strands (A); the ED-force application point C_ED measured from the cathode (Eq. 9/10,
        m); and the nondimensional top bias phi_A. With no current all are 0 (c_ed_m = 0: the
        force is zero, its point immaterial). NaN or +-inf in any input gives zeros and
        phi_a = NaN (the flag).
    """
    if not (math.isfinite(e_m_v_m) and math.isfinite(n_e_m3) and math.isfinite(length_m)
            and math.isfinite(r_w_m) and math.isfinite(sigma_s_m) and math.isfinite(n_strands)
            and math.isfinite(cathode_drop_v)):
        return 0.0, 0.0, 0.0, math.nan
    if not (e_m_v_m > 0.0 and n_e_m3 > 0.0 and length_m > 0.0 and n_strands > 0.0
            and r_w_m > 0.0 and sigma_s_m > 0.0):
        return 0.0, 0.0, 0.0, 0.0
    l_star, i_star = characteristic_scales(e_m_v_m, n_e_m3, r_w_m, sigma_s_m)
    l = length_m / l_star
    drop = cathode_drop_v if cathode_drop_v > 0.0 else 0.0
    phi_c = -drop / (e_m_v_m * l_star)
    i0, im, ced, phi_a = solve_nondimensional(l, phi_c)
    if im == 0.0:
        return 0.0, 0.0, 0.0, phi_a
    return n_strands * i_star * i0, n_strands * i_star * im, ced * length_m, phi_a


def short_tether(l):
    """Short-tether approximation of Eq. 4 (ohmic drop neglected, phi ~ xi).

    Returns
    -------
    (i_cathode, i_mean, c_ed_over_l) : tuple of float
        i(0) = l^{3/2}/2, I_m / I* = (3/10) l^{3/2} (Eq. 6), C_ED / L = 5/14 (Eq. 10).
    """
    l32 = float(l) ** 1.5
    return 0.5 * l32, 0.3 * l32, C_ED_SHORT_OVER_L


def short_tether_current(xi, l):
    """Nondimensional current profile of Eq. 4: i(xi) = (l^{3/2} - xi^{3/2}) / 2."""
    xi = np.asarray(xi, dtype=float)
    return 0.5 * (l ** 1.5 - np.clip(xi, 0.0, l) ** 1.5)


@numba.njit(cache=True)
def _profile_positive(s, co, t_nodes):
    n = t_nodes.shape[0]
    xi_inc = np.empty(n)
    cur = np.empty(n)
    phi = np.empty(n)
    a = s * s
    phi_a = s ** (4.0 / 3.0)
    for j in range(n):
        t = t_nodes[j]
        g, _ = positive_part(s, co, t)
        t6 = t ** 6
        phi[j] = phi_a * t * t * t * t
        xi_inc[j] = phi[j] + g
        sj = math.sqrt(co * co + a * t6)
        cur[j] = a * (1.0 - t6) / (1.0 + sj)
    return xi_inc, cur, phi


def current_profile(l, phi_c=0.0, n_points=201):
    """Nondimensional profiles xi, i(xi), phi(xi) of the exact solution (for plots and tests).

    Parameters
    ----------
    l : float
        Nondimensional length L / L* (> 0).
    phi_c : float
        Cathode-end bias (<= 0).
    n_points : int
        Number of points on the collecting (phi > 0) part; the negative-bias or saturated
        segment adds its two end points.

    Returns
    -------
    (xi, i, phi) : tuple of numpy arrays, xi increasing from 0 to l.
    """
    l = float(l)
    c = -float(phi_c) if phi_c < -PHI_C_NEGLIGIBLE else 0.0
    if not (l > 0.0) or n_points < 2:
        raise ValueError(f"current_profile needs l > 0 and n_points >= 2 (got l={l}, "
                         f"n_points={n_points})")
    case, sn, co = _solve(l, c)
    if case == _NO_CURRENT:
        xi = np.linspace(0.0, l, n_points)
        return xi, np.zeros_like(xi), -c + xi
    if case == _SHORT:
        xi = np.linspace(0.0, l, n_points)
        return xi, short_tether_current(xi, l), xi.copy()
    if case == _SATURATED:
        s = np.linspace(0.0, 4.0, n_points)
        xi = np.concatenate(([0.0], l - 4.0 + s)) if l > 4.0 else s
        phi = np.clip(xi - (l - 4.0), 0.0, None) ** 4 / 256.0
        return xi, 1.0 - phi ** 0.75, phi
    # phi = phi_A t^4 with phi uniform in [0, phi_A]
    t = np.linspace(0.0, 1.0, n_points) ** 0.25
    xi_inc, cur, phi = _profile_positive(sn, co, t)
    xi_c = c / co                      # length of the negative-bias segment
    i0 = sn * sn / (1.0 + co)
    if c > 0.0:
        xi = np.concatenate(([0.0], xi_c + xi_inc))
        cur = np.concatenate(([i0], cur))
        phi = np.concatenate(([-c], phi))
    else:
        xi = xi_inc
    xi[-1] = l   # the root satisfies xi(phi_A) = l to ~1e-15; pin the end exactly
    return xi, cur, phi
