"""Quadrature and root finding of the exact OML solution (:mod:`bench.plant.oml`).

xi(phi_A) and its two integrals of g = 1/S - 1 are Gauss-Legendre sums after the substitution
phi = phi_A t^4, on panels graded geometrically towards t = 0 where S^2 = cos^2 + sin^2 t^6
has its branch points (|t| = t_s = (cos/sin)^(1/3)); the one equation xi(phi_A) = l is solved
by Newton's method safeguarded by bisection. The derivation is in ``oml``'s module doc.
"""
from __future__ import annotations

import math

import numba
import numpy as np

GL_N = 16
_x, _w = np.polynomial.legendre.leggauss(GL_N)
GL_T = 0.5 * (_x + 1.0)      # nodes on [0, 1]
GL_WT = 0.5 * _w             # weights on [0, 1]

MAX_PANELS = 160   # t_s >= (1e-104)^(1/3): <= 116 panels
MAX_ROOT_ITER = 100


@numba.njit(cache=True)
def panel_sums(a, eps, phi_a, lo, hi, slope):
    """Gauss-Legendre sums over t in [lo, hi] (phi = phi_A t^4) of g dphi and, ``slope``
    False, of phi g dphi; ``slope`` True, of dphi / S^3 (the two operand orders kept as the
    value and the slope were first written, so both stay bit for bit what they were)."""
    g_sum = 0.0
    o_sum = 0.0
    h = hi - lo
    for k in range(GL_N):
        t = lo + h * GL_T[k]
        t3 = t * t * t
        t6 = t3 * t3
        s2 = eps + a * t6
        s = math.sqrt(s2)
        w = h * GL_WT[k] * 4.0 * phi_a * t3
        if slope:
            g_sum += w * a * (1.0 - t6) / (s * (1.0 + s))
            o_sum += w / (s2 * s)
        else:
            # g = 1/S - 1 = (1 - S^2) / (S (1 + S)), free of cancellation when S -> 1.
            w = w * (a * (1.0 - t6) / (s * (1.0 + s)))
            g_sum += w
            o_sum += w * phi_a * t3 * t
    return g_sum, o_sum


@numba.njit(cache=True)
def graded_sums(a, eps, phi_a, t_s, t_end, slope):
    """panel_sums over [0, t_end]: one panel up to the branch points' t_s, then panels that
    double in width towards t_end (a sliver at the end joins the last one)."""
    if t_s >= 1.0 or t_end <= t_s:
        return panel_sums(a, eps, phi_a, 0.0, t_end, slope)
    g_sum, o_sum = panel_sums(a, eps, phi_a, 0.0, t_s, slope)
    lo = t_s
    for _ in range(MAX_PANELS):
        hi = min(2.0 * lo, t_end)
        if t_end - hi < 0.25 * (hi - lo):  # avoid a sliver panel at the end
            hi = t_end
        g, o = panel_sums(a, eps, phi_a, lo, hi, slope)
        g_sum += g
        o_sum += o
        lo = hi
        if lo >= t_end:
            break
    return g_sum, o_sum


@numba.njit(cache=True)
def length_and_slope(sn, co, c):
    """xi(phi_A) = l and its derivative d l / d theta, given sin and cos of theta.

    dl/dtheta = d phi_A/dtheta + c sin/cos^2 + sin cos int_0^{phi_A} dphi / S^3, since g = 0
    at phi = phi_A and d(1/S)/dtheta = sin cos / S^3 at fixed phi.
    """
    if sn <= 0.0:
        return c, math.inf
    if co <= 0.0:  # theta = pi/2: saturated (only reached with c = 0)
        return (4.0 if c == 0.0 else math.inf), math.inf
    a = sn * sn
    eps = co * co
    phi_a = sn ** (4.0 / 3.0)
    t_s = (co / sn) ** (1.0 / 3.0)
    g_pos, d_int = graded_sums(a, eps, phi_a, t_s, 1.0, True)
    length = phi_a + c / co + g_pos
    slope = (4.0 / 3.0) * phi_a / sn * co + c * sn / eps + sn * co * d_int
    return length, slope


@numba.njit(cache=True)
def root_sincos(x, upper):
    """(sin theta, cos theta) for the root variable x: theta = x, or psi = pi/2 - theta = x
    in the upper half (then cos theta = sin psi keeps its relative precision as i(0) -> 1)."""
    if upper:
        return math.cos(x), math.sin(x)
    return math.sin(x), math.cos(x)


@numba.njit(cache=True)
def newton_bracketed(l, c, lo, hi, x, upper):
    """Root of xi = l for x in [lo, hi]: Newton steps, bisection when a step leaves the
    bracket (Numerical Recipes' rtsafe). x = theta (upper False, xi increasing in x) or
    x = pi/2 - theta (upper True, xi decreasing in x); xi - l changes sign on [lo, hi]."""
    if not (lo < x < hi):
        x = 0.5 * (lo + hi)
    f_tol = 8.0 * 2.220446049250313e-16 * l
    sign = -1.0 if upper else 1.0
    for _ in range(MAX_ROOT_ITER):
        sn, co = root_sincos(x, upper)
        f, df = length_and_slope(sn, co, c)
        f = sign * (f - l)           # increasing in x in both cases
        if abs(f) <= f_tol:
            return x
        if f < 0.0:
            lo = x
        else:
            hi = x
        step = f / df if df > 0.0 else math.inf
        x_new = x - step
        if not (lo < x_new < hi):
            x_new = 0.5 * (lo + hi)
        if abs(x_new - x) <= 4.0 * 2.220446049250313e-16 * abs(x_new) or hi - lo <= 1e-300:
            return x_new
        x = x_new
    return x


@numba.njit(cache=True)
def positive_part(sin_t, cos_t, t_end):
    """Integrals of g and phi*g over phi in [0, phi_A t_end^4]; panels graded towards t = 0.

    S^2 = cos^2 + sin^2 t^6 has its branch points at |t| = t_s = (cos/sin)^(1/3); on a panel
    of width ~ its distance from them Gauss-Legendre (16 nodes) converges to ~1e-14.
    """
    if sin_t <= 0.0 or t_end <= 0.0:
        return 0.0, 0.0
    a = sin_t * sin_t
    eps = cos_t * cos_t
    phi_a = sin_t ** (4.0 / 3.0)
    t_s = (cos_t / sin_t) ** (1.0 / 3.0)
    return graded_sums(a, eps, phi_a, t_s, t_end, False)
