"""The flight dynamics model of the tether libration (paper Sec. V, Eqs. 16-18'', 28-32).

State ``x = [alpha, beta, alpha_dot, beta_dot]`` (rad, rad/s): the in-plane and out-of-plane
libration angles of the rigid tether in the orbital frame (r, theta, h) of a circular orbit with
constant rate ``omega0``.  The tether unit vector (spacecraft -> ballast) in orbital axes is the
first row of R^TS (Eq. 20)::

    tau = (ca cb, sa cb, -sb),   j = (-sa, ca, 0),   k = (ca sb, sa sb, cb)

This model is written from the paper, independently of the plant (which integrates the tether
in inertial axes).  Derivation (short enough to keep here):

Lagrangian in the orbiting frame, rod of inertia J about any axis normal to tau::

    L = J/2 [beta_dot^2 + (alpha_dot + w0)^2 cb^2] + 3/2 J w0^2 ca^2 cb^2

(the gravity-gradient potential -3/2 (mu/a^3) J (tau . r)^2, Eq. 29).  Lagrange's equations give
Eq. 28 with the gravity terms of Eq. 31 -- with the CORRECTED out-of-plane term ``cos^2 alpha``
(physics notes Sec. 2; the paper prints ``sin^2 alpha``)::

    alpha_ddot = 2 (alpha_dot + w0) beta_dot tan(b) - 3 w0^2 sa ca + Q_alpha / (J cb^2)
    beta_ddot  = -[(alpha_dot + w0)^2 + 3 w0^2 ca^2] sb cb + Q_beta / J

ED terms, derived here (the printed signs of Eq. 31 are not used).  The force
F_ED = I_m L tau x b (Eq. 8) acts at d_ED tau from the centre of mass, so M_ED = d_ED tau x F_ED
(Eq. 30) and the generalised forces are Q_q = d_ED F_ED . d(tau)/dq with d(tau)/d(alpha) = cb j,
d(tau)/d(beta) = -k; with (tau x b).j = -b.k and (tau x b).k = b.j::

    Q_alpha = -d_ED I_m L cb (b . k),      Q_beta = -d_ED I_m L (b . j)

The Jacobi integral of this Lagrangian is the paper's Hamiltonian (Eq. 16) and its rate equals
the power of the ED torque, ``dV/dt = M_ED . omega_rel = Q_alpha alpha_dot + Q_beta beta_dot``,
so ``dVtilde/dt = 2 M_ED . omega_rel / (J w0^2)`` (tested).

Parameter vector ``p`` (SI): ``p[P_OMEGA0]`` orbit rate w0 (rad/s), ``p[P_J]`` J (kg m^2),
``p[P_DED]`` d_ED (m, positive when C_ED lies above C_M), ``p[P_L]`` conductive length L (m),
``p[P_IM]`` mean tether current I_m (A, positive flowing up from the cathode).
``b_orb_t`` is the field in orbital axes (T).
"""
from __future__ import annotations

import numpy as np
from numba import njit

P_OMEGA0 = 0
P_J = 1
P_DED = 2
P_L = 3
P_IM = 4
N_PARAMS = 5


def make_params(omega0_rad_s: float, inertia_kg_m2: float, d_ed_m: float,
                length_m: float, i_mean_a: float = 0.0) -> np.ndarray:
    """Pack the model parameters into the vector ``p`` used by the compiled functions."""
    p = np.zeros(N_PARAMS)
    p[P_OMEGA0] = omega0_rad_s
    p[P_J] = inertia_kg_m2
    p[P_DED] = d_ed_m
    p[P_L] = length_m
    p[P_IM] = i_mean_a
    return p


@njit(cache=True)
def f(x, p, b_orb_t):
    """State derivative ``x_dot = f(x)`` (Eq. 31 corrected, ED terms as derived above)."""
    a, b, ad, bd = x[0], x[1], x[2], x[3]
    w0 = p[P_OMEGA0]
    k_ed = p[P_DED] * p[P_L] * p[P_IM] / p[P_J]     # d_ED I_m L / J  (1/(T s^2))
    sa, ca = np.sin(a), np.cos(a)
    sb, cb = np.sin(b), np.cos(b)
    tb = sb / cb
    br, bt, bh = b_orb_t[0], b_orb_t[1], b_orb_t[2]
    w = ad + w0
    out = np.empty(4)
    out[0] = ad
    out[1] = bd
    # Q_alpha / (J cb^2) = -k_ed (b.k)/cb = -k_ed [(br ca + bt sa) tan b + bh]
    out[2] = 2.0 * w * bd * tb - 3.0 * w0 * w0 * sa * ca - k_ed * ((br * ca + bt * sa) * tb + bh)
    # Q_beta / J = -k_ed (b.j) = k_ed (br sa - bt ca);  cos^2(alpha): physics notes Sec. 2
    out[3] = -(w * w + 3.0 * w0 * w0 * ca * ca) * sb * cb + k_ed * (br * sa - bt * ca)
    return out


@njit(cache=True)
def jacobian_f(x, p, b_orb_t):
    """Analytic Jacobian ``F = df/dx`` (4 x 4) of :func:`f`."""
    a, b, ad, bd = x[0], x[1], x[2], x[3]
    w0 = p[P_OMEGA0]
    k_ed = p[P_DED] * p[P_L] * p[P_IM] / p[P_J]
    sa, ca = np.sin(a), np.cos(a)
    sb, cb = np.sin(b), np.cos(b)
    tb = sb / cb
    sec2 = 1.0 / (cb * cb)
    br, bt, bh = b_orb_t[0], b_orb_t[1], b_orb_t[2]
    w = ad + w0
    F = np.zeros((4, 4))
    F[0, 2] = 1.0
    F[1, 3] = 1.0
    F[2, 0] = -3.0 * w0 * w0 * (ca * ca - sa * sa) - k_ed * (bt * ca - br * sa) * tb
    F[2, 1] = 2.0 * w * bd * sec2 - k_ed * (br * ca + bt * sa) * sec2
    F[2, 2] = 2.0 * bd * tb
    F[2, 3] = 2.0 * w * tb
    F[3, 0] = 6.0 * w0 * w0 * sa * ca * sb * cb + k_ed * (br * ca + bt * sa)
    F[3, 1] = -(w * w + 3.0 * w0 * w0 * ca * ca) * (cb * cb - sb * sb)
    F[3, 2] = -2.0 * w * sb * cb
    return F


@njit(cache=True)
def v_tilde(x, omega0_rad_s):
    """Nondimensional Lyapunov function (Eq. 18'' CORRECTED: alpha_dot^2 cos^2 beta).

    Vtilde = (beta_dot^2 + alpha_dot^2 cb^2)/w0^2 + 3 sa^2 + 3 ca^2 sb^2 + sb^2; 0 at the
    local vertical, 3 + sin^2(beta) for a tether at rest in the (theta, h) plane.
    """
    sa, ca = np.sin(x[0]), np.cos(x[0])
    sb, cb = np.sin(x[1]), np.cos(x[1])
    w2 = omega0_rad_s * omega0_rad_s
    return ((x[3] * x[3] + x[2] * x[2] * cb * cb) / w2
            + 3.0 * sa * sa + 3.0 * ca * ca * sb * sb + sb * sb)


@njit(cache=True)
def v_tilde_sigma(x, P, omega0_rad_s):
    """1-sigma of Vtilde from the state covariance ``P``: the linear part ``sqrt(g^T P g)``
    (g the gradient of :func:`v_tilde`) plus the mean bias of the quadratic rate terms,
    ``(P_33 cb^2 + P_44) / w0^2`` (the rates enter Vtilde squared)."""
    sa, ca = np.sin(x[0]), np.cos(x[0])
    sb, cb = np.sin(x[1]), np.cos(x[1])
    w2 = omega0_rad_s * omega0_rad_s
    g = np.empty(4)
    g[0] = 6.0 * sa * ca * cb * cb
    g[1] = 2.0 * sb * cb * (3.0 * ca * ca + 1.0 - x[2] * x[2] / w2)
    g[2] = 2.0 * x[2] * cb * cb / w2
    g[3] = 2.0 * x[3] / w2
    v = 0.0
    for i in range(4):
        for j in range(4):
            v += g[i] * P[i, j] * g[j]
    if not v >= 0.0:                       # NaN (P not a covariance): unknown
        return np.inf
    return np.sqrt(v) + (P[2, 2] * cb * cb + P[3, 3]) / w2


@njit(cache=True)
def ed_power_w(x, p, b_orb_t):
    """Mechanical power of the ED torque, ``M_ED . omega_rel`` (W), with I_m = ``p[P_IM]``.

    Positive: the current pumps energy into the libration (Sec. V).
    """
    a, b, ad, bd = x[0], x[1], x[2], x[3]
    sa, ca = np.sin(a), np.cos(a)
    sb, cb = np.sin(b), np.cos(b)
    br, bt, bh = b_orb_t[0], b_orb_t[1], b_orb_t[2]
    b_dot_k = br * ca * sb + bt * sa * sb + bh * cb
    b_dot_j = -br * sa + bt * ca
    c = p[P_DED] * p[P_IM] * p[P_L]
    return -c * (cb * b_dot_k * ad + b_dot_j * bd)


@njit(cache=True)
def ed_torque_orb(x, p, b_orb_t):
    """ED torque M_ED = d_ED I_m L tau x (tau x b) in orbital axes (N m), Eq. 30."""
    sa, ca = np.sin(x[0]), np.cos(x[0])
    sb, cb = np.sin(x[1]), np.cos(x[1])
    tau = np.array([ca * cb, sa * cb, -sb])
    fvec = np.cross(tau, b_orb_t) * (p[P_IM] * p[P_L])
    return p[P_DED] * np.cross(tau, fvec)


# 11 scalar parameters on purpose: the RK4 hot loop calls it with no array allocated.
@njit(cache=True, inline="always")
def _f4(sa, ca, sb, cb, ad, bd, w0, k_ed, br, bt, bh):
    """Scalar form of :func:`f` from the sines and cosines (no allocation; the RK4 hot loop)."""
    tb = sb / cb
    w = ad + w0
    add = 2.0 * w * bd * tb - 3.0 * w0 * w0 * sa * ca - k_ed * ((br * ca + bt * sa) * tb + bh)
    bdd = -(w * w + 3.0 * w0 * w0 * ca * ca) * sb * cb + k_ed * (br * sa - bt * ca)
    return add, bdd


@njit(cache=True, inline="always")
def _shift(s, c, d):
    """sin and cos of (x + d) from s = sin x, c = cos x: angle addition with the Taylor series
    of sin d, cos d to 5th/6th order (exact to rounding for |d| < 1e-2, the RK4 stage
    increments are ~1e-5 rad); larger d uses the library sin and cos."""
    if abs(d) < 1e-2:
        d2 = d * d
        sd = d * (1.0 - d2 / 6.0 * (1.0 - d2 / 20.0 * (1.0 - d2 / 42.0)))
        cd = 1.0 - d2 / 2.0 * (1.0 - d2 / 12.0 * (1.0 - d2 / 30.0))
    else:
        sd = np.sin(d)
        cd = np.cos(d)
    return s * cd + c * sd, c * cd - s * sd


@njit(cache=True)
def rk4_step(x, p, b_orb_t, dt_s):
    """One classical RK4 step of :func:`f` with the field and current held constant."""
    return rk4_propagate(x, p, b_orb_t, dt_s, 1)


@njit(cache=True)
def rk4_propagate(x, p, b_orb_t, dt_s, n_steps):
    """Propagate ``x`` over ``n_steps`` RK4 steps of ``dt_s`` (the paper: 0.005 s, Sec. V).

    The field and the current are held constant over the interval (the spacecraft TAM reading
    and the HK current of the interval's start).  Trigonometric functions are evaluated once
    per step; the stages shift them by angle addition (:func:`_shift`), which is exact to
    rounding and saves three quarters of the sin/cos calls of the hot loop.
    """
    w0 = p[P_OMEGA0]
    k_ed = p[P_DED] * p[P_L] * p[P_IM] / p[P_J]
    br, bt, bh = b_orb_t[0], b_orb_t[1], b_orb_t[2]
    a, b, ad, bd = x[0], x[1], x[2], x[3]
    h = dt_s
    hh = 0.5 * h
    for _ in range(n_steps):
        sa, ca = np.sin(a), np.cos(a)
        sb, cb = np.sin(b), np.cos(b)
        k1a, k1b = ad, bd
        k1c, k1d = _f4(sa, ca, sb, cb, ad, bd, w0, k_ed, br, bt, bh)
        sa2, ca2 = _shift(sa, ca, hh * k1a)
        sb2, cb2 = _shift(sb, cb, hh * k1b)
        k2a, k2b = ad + hh * k1c, bd + hh * k1d
        k2c, k2d = _f4(sa2, ca2, sb2, cb2, k2a, k2b, w0, k_ed, br, bt, bh)
        sa3, ca3 = _shift(sa, ca, hh * k2a)
        sb3, cb3 = _shift(sb, cb, hh * k2b)
        k3a, k3b = ad + hh * k2c, bd + hh * k2d
        k3c, k3d = _f4(sa3, ca3, sb3, cb3, k3a, k3b, w0, k_ed, br, bt, bh)
        sa4, ca4 = _shift(sa, ca, h * k3a)
        sb4, cb4 = _shift(sb, cb, h * k3b)
        k4a, k4b = ad + h * k3c, bd + h * k3d
        k4c, k4d = _f4(sa4, ca4, sb4, cb4, k4a, k4b, w0, k_ed, br, bt, bh)
        a += h / 6.0 * (k1a + 2.0 * k2a + 2.0 * k3a + k4a)
        b += h / 6.0 * (k1b + 2.0 * k2b + 2.0 * k3b + k4b)
        ad += h / 6.0 * (k1c + 2.0 * k2c + 2.0 * k3c + k4c)
        bd += h / 6.0 * (k1d + 2.0 * k2d + 2.0 * k3d + k4d)
    out = np.empty(4)
    out[0] = a
    out[1] = b
    out[2] = ad
    out[3] = bd
    return out
