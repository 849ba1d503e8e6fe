"""Rigid-dumbbell tether attitude: gravity-gradient and electrodynamic torques.

Formulation (singularity-free, inertial axes)
---------------------------------------------
The tether is a rigid rod with inertia ``J = diag{0, J, J}`` about the system's centre of
mass (paper, Eq. 16). Its attitude is the ECI unit vector ``u`` (the paper's τ, pointing from
the spacecraft at the bottom, cathode, x = 0, up to the ballast) and its inertial angular
velocity ``w`` with ``w ⊥ u`` (the spin about the rod axis carries no inertia)::

    u̇ = w × u,        J ẇ = M_G + M_ED

    M_G  = 3 (μ/r³) J (u·r̂)(u × r̂)        Eq. 29 for J = diag{0, J, J}: r̂ × (J r̂)
    M_ED = d_ED u × F_ED                    Eq. 30, d_ED = C_ED − C_M along u
    F_ED = I_m L (u × B)                    Eq. 8

Sign of the current: electrons collected on the anodic (upper) bare segment flow down to the
hollow cathode at the spacecraft, so the conventional current flows along +u and
F_ED · v = −I_m L E_m < 0 whenever E_m = (v_rel × B)·u > 0: the force is a drag.

Because both torques are ⊥ u, ``d(w·u)/dt = ẇ·u + w·(w×u) = 0`` exactly; a fixed-step
integrator drifts from ``|u| = 1`` and ``w·u = 0`` only at its truncation level, and
:func:`project` restores both after every step (``u ← u/|u|``, ``w ← w − (w·u)u``), which
changes the state by that truncation error only.

Angles
------
Relative to the orbital frame (r̂, ϑ̂, ĥ) (rows of ``orbit.orbital_frame``), the tether direction is
τ_orb = (cα cβ, sα cβ, −sβ) (first row of R^TS, Eq. 20), so α = atan2(τ_ϑ, τ_r),
β = −asin(τ_h). The frame rotates at Ω = (r × v)/r² (the ĥ rate); its small rotation about r̂
caused by out-of-plane accelerations (J2: ~1e-6 rad/s, ED force: ~1e-9 rad/s) is neglected in
the conversion to angle rates. The rod's angular velocity relative to the frame is then
ω_rel = α̇ cβ k + β̇ j, with j, k the second and third rows of R^TS.

The Lyapunov function Ṽ is Eq. 18'' CORRECTED (physics notes §2, the paper misprints α̇ for
α̇²)::

    Ṽ = (β̇² + α̇² cos²β)/ω0² + 3 sin²α + 3 cos²α sin²β + sin²β

:func:`angle_rates_eq31` is an independent second formulation (Lagrange equations in α, β
on a circular orbit, derived in ``docs/physics_dynamics.md``), Eq. 28/31 with the corrected
out-of-plane term ``3 ω0² cos²α`` and ED terms derived here from Eq. 30 in the contract's
frame; the paper's printed ED signs follow a different β convention and are not used.
All functions are numba ``njit`` and take SI units (B in tesla).
"""
from __future__ import annotations

import math

import numba
import numpy as np

from bench.plant.constants import MU_EARTH_M3_S2
from bench.plant.orbit import orbital_frame


@numba.njit(cache=True)
def _cross(a, b):
    out = np.empty(3)
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]
    return out


@numba.njit(cache=True)
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@numba.njit(cache=True)
def frame_rate_rad_s(r_eci_m, v_eci_m_s):
    """Angular velocity (ECI, rad/s) of the orbital frame: (r × v)/r² (ĥ component only)."""
    h = _cross(r_eci_m, v_eci_m_s)
    r2 = _dot(r_eci_m, r_eci_m)
    return h / r2


@numba.njit(cache=True)
def mean_motion_rad_s(r_eci_m):
    """ω0 = √(μ/r³) at the current radius (rad/s), used in Ṽ and the gravity gradient."""
    rn = math.sqrt(_dot(r_eci_m, r_eci_m))
    return math.sqrt(MU_EARTH_M3_S2 / (rn * rn * rn))


@numba.njit(cache=True)
def r_ts(alpha_rad, beta_rad):
    """R^TS (Eq. 20): orbital axes → tether axes; rows are the tether axes i (= τ), j, k."""
    ca = math.cos(alpha_rad)
    sa = math.sin(alpha_rad)
    cb = math.cos(beta_rad)
    sb = math.sin(beta_rad)
    out = np.empty((3, 3))
    out[0, 0] = ca * cb
    out[0, 1] = sa * cb
    out[0, 2] = -sb
    out[1, 0] = -sa
    out[1, 1] = ca
    out[1, 2] = 0.0
    out[2, 0] = ca * sb
    out[2, 1] = sa * sb
    out[2, 2] = cb
    return out


@numba.njit(cache=True)
def gravity_torque_n_m(r_eci_m, u_eci, j_kg_m2):
    """M_G = 3 (μ/r³) J (u·r̂)(u × r̂) (Eq. 29 for a rod, ECI, N·m)."""
    rn = math.sqrt(_dot(r_eci_m, r_eci_m))
    rhat = r_eci_m / rn
    c = _dot(u_eci, rhat)
    k = 3.0 * MU_EARTH_M3_S2 / (rn * rn * rn) * j_kg_m2 * c
    return k * _cross(u_eci, rhat)


@numba.njit(cache=True)
def ed_force_n(i_mean_a, length_m, u_eci, b_eci_t):
    """F_ED = I_m L (u × B) (Eq. 8, ECI, N); conventional current along +u."""
    return (i_mean_a * length_m) * _cross(u_eci, b_eci_t)


@numba.njit(cache=True)
def ed_torque_n_m(d_ed_m, u_eci, f_ed_n):
    """M_ED = d_ED u × F_ED (Eq. 30, ECI, N·m); d_ED = C_ED − C_M, positive above the CoM."""
    return d_ed_m * _cross(u_eci, f_ed_n)


@numba.njit(cache=True)
def attitude_rates(r_eci_m, u_eci, w_eci, j_kg_m2, m_ext_n_m):
    """(u̇, ẇ) of the rod: u̇ = w × u, ẇ = (M_G + M_ext)/J (M_ext ⊥ u, e.g. M_ED)."""
    mg = gravity_torque_n_m(r_eci_m, u_eci, j_kg_m2)
    udot = _cross(w_eci, u_eci)
    wdot = (mg + m_ext_n_m) / j_kg_m2
    return udot, wdot


@numba.njit(cache=True)
def project(u_eci, w_eci):
    """Restore |u| = 1 and w ⊥ u after an integration step (see the module docstring)."""
    un = math.sqrt(_dot(u_eci, u_eci))
    u = u_eci / un
    w = w_eci - _dot(w_eci, u) * u
    return u, w


@numba.njit(cache=True)
def angles_from_state(r_eci_m, v_eci_m_s, u_eci, w_eci):
    """Libration angles and rates (α, β, α̇, β̇) in rad and rad/s relative to the orbital frame.

    α = atan2(τ_ϑ, τ_r), β = −asin(τ_h) (contract); rates from τ̇_orb = R ((w − Ω) × u),
    Ω = (r × v)/r². β̇ = −τ̇_h / cos β and α̇ = (τ_r τ̇_ϑ − τ_ϑ τ̇_r)/cos²β are singular only at
    β = ±90° (the tether along the orbit normal), where α is undefined anyway.
    """
    rot = orbital_frame(r_eci_m, v_eci_m_s)
    om = frame_rate_rad_s(r_eci_m, v_eci_m_s)
    tau = rot @ u_eci
    tdot = rot @ _cross(w_eci - om, u_eci)
    th = min(1.0, max(-1.0, tau[2]))
    beta = -math.asin(th)
    alpha = math.atan2(tau[1], tau[0])
    cb2 = tau[0] * tau[0] + tau[1] * tau[1]
    cb = math.sqrt(cb2)
    beta_rate = -tdot[2] / cb
    alpha_rate = (tau[0] * tdot[1] - tau[1] * tdot[0]) / cb2
    return alpha, beta, alpha_rate, beta_rate


@numba.njit(cache=True)
def state_from_angles(r_eci_m, v_eci_m_s, alpha_rad, beta_rad, alpha_rate_rad_s,
                      beta_rate_rad_s):
    """Inverse of :func:`angles_from_state`: (u, w) in ECI with w ⊥ u.

    ω_rel = α̇ cβ k + β̇ j (orbital axes), w = Rᵀ ω_rel + Ω, then the component along u
    (a spin about the rod axis, which carries no inertia) is removed.
    """
    rot = orbital_frame(r_eci_m, v_eci_m_s)
    rts = r_ts(alpha_rad, beta_rad)
    cb = math.cos(beta_rad)
    w_rel_orb = np.empty(3)
    for k in range(3):
        w_rel_orb[k] = alpha_rate_rad_s * cb * rts[2, k] + beta_rate_rad_s * rts[1, k]
    u = rot.T @ rts[0].copy()
    w = rot.T @ w_rel_orb + frame_rate_rad_s(r_eci_m, v_eci_m_s)
    return project(u, w)


@numba.njit(cache=True)
def v_tilde(alpha_rad, beta_rad, alpha_rate_rad_s, beta_rate_rad_s, omega0_rad_s):
    """Nondimensional Lyapunov function Ṽ, Eq. 18'' CORRECTED (α̇² cos²β; physics notes §2)."""
    sa = math.sin(alpha_rad)
    ca = math.cos(alpha_rad)
    sb = math.sin(beta_rad)
    cb = math.cos(beta_rad)
    kin = (beta_rate_rad_s ** 2 + alpha_rate_rad_s ** 2 * cb * cb) / (omega0_rad_s ** 2)
    return kin + 3.0 * sa * sa + 3.0 * ca * ca * sb * sb + sb * sb


@numba.njit(cache=True)
def ed_power_normalised(r_eci_m, v_eci_m_s, w_eci, m_ed_n_m, j_kg_m2):
    """2 (M_ED · ω_rel)/(J ω0²): the rate of Ṽ the ED torque causes (1/s).

    ω_rel = w − Ω is the rod's angular velocity relative to the orbital frame; the paper's
    control law (Sec. V) opens the circuit when this power is positive.
    """
    om = frame_rate_rad_s(r_eci_m, v_eci_m_s)
    w0 = mean_motion_rad_s(r_eci_m)
    return 2.0 * _dot(m_ed_n_m, w_eci - om) / (j_kg_m2 * w0 * w0)


@numba.njit(cache=True)
def angle_rates_eq31(x, omega0_rad_s, j_kg_m2, d_ed_m, i_mean_a, length_m, b_orb_t):
    """Eq. 28/31 corrected: ẋ for x = (α, β, α̇, β̇) on a circular orbit of rate ω0.

    From the Lagrangian L = ½J[β̇² + (α̇+ω0)² cos²β] + (3/2) ω0² J cos²α cos²β with the
    generalised forces Q_α = cβ (M_ED·k), Q_β = M_ED·j, and
    M_ED = d_ED I_m L u × (u × b) = −d_ED I_m L (b − (b·i) i)::

        α̈ = 2(α̇ + ω0) β̇ tan β − 3 ω0² sα cα − d_ED I_m L b_k / (J cβ)
        β̈ = −[(α̇ + ω0)² + 3 ω0² cos²α] sβ cβ − d_ED I_m L b_j / J

    with b_j = −sα b_r + cα b_ϑ and b_k = cα sβ b_r + sα sβ b_ϑ + cβ b_h (tether axes).
    """
    a = x[0]
    b = x[1]
    ad = x[2]
    bd = x[3]
    sa = math.sin(a)
    ca = math.cos(a)
    sb = math.sin(b)
    cb = math.cos(b)
    bj = -sa * b_orb_t[0] + ca * b_orb_t[1]
    bk = ca * sb * b_orb_t[0] + sa * sb * b_orb_t[1] + cb * b_orb_t[2]
    q = d_ed_m * i_mean_a * length_m
    w0 = omega0_rad_s
    out = np.empty(4)
    out[0] = ad
    out[1] = bd
    out[2] = (2.0 * (ad + w0) * bd * sb / cb - 3.0 * w0 * w0 * sa * ca
              - q * bk / (j_kg_m2 * cb))
    out[3] = -((ad + w0) ** 2 + 3.0 * w0 * w0 * ca * ca) * sb * cb - q * bj / j_kg_m2
    return out
