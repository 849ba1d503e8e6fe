"""Bare-tether OML current (bench.plant.oml): closed forms, invariants, an independent BVP.

Layers: (1) the Eq. 1 scaling law and the notes' numbers; (2) closed-form limits — the
short-tether expansion to its first correction, derived by hand below, and the saturated
long-tether solution; (3) an independent solution of Eq. 2 by scipy's solve_bvp and by
shooting with solve_ivp; (4) edge guards (E_m <= 0, NaN, n_e = 0, cathode drop > EMF).
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad, solve_bvp, solve_ivp

from bench.plant import oml
from bench.plant.constants import SIGMA_AL_S_M, SIGMA_CU_S_M, WIRE_RADIUS_M

E_PAPER = 0.060      # 60 V/km
NE_PAPER = 5e11


# ---------------------------------------------------------------- Eq. 1 and the notes
def test_characteristic_length_matches_eq1_reference_point():
    # Eq. 1: L* = 2.66 km at sigma_al, r_w = 0.1 mm, 100 V/km, 1e11 m^-3 (printed to 3
    # significant figures, so +-5 m is the printed precision).
    l_star, _ = oml.characteristic_scales(0.1, 1e11, 1e-4, SIGMA_AL_S_M)
    assert abs(l_star - 2660.0) < 5.0


@pytest.mark.parametrize("sig,r,e,n", [
    (SIGMA_CU_S_M, 3e-4, 0.06, 5e11), (SIGMA_CU_S_M, 1e-4, 0.2, 4e10),
    (2.0 * SIGMA_AL_S_M, 5e-4, 0.01, 3e12)])
def test_characteristic_length_follows_eq1_scaling_law(sig, r, e, n):
    # Eq. 1 as printed, evaluated with the exact reference value at the reference point:
    # the exponents 2/3, 2/3, 1/3, -2/3 must hold to round-off.
    l_ref, _ = oml.characteristic_scales(0.1, 1e11, 1e-4, SIGMA_AL_S_M)
    law = (l_ref * (sig / SIGMA_AL_S_M) ** (2 / 3) * (r / 1e-4) ** (2 / 3) * (e / 0.1) ** (1 / 3)
           * (1e11 / n) ** (2 / 3))
    l_star, i_star = oml.characteristic_scales(e, n, r, sig)
    assert l_star == pytest.approx(law, rel=1e-12)
    assert i_star == pytest.approx(sig * e * math.pi * r * r, rel=1e-14)


def test_notes_numbers_l_044_and_88_ma():
    # physics notes sec. 2: L* ~ 2.26 km, l ~ 0.44 (not the paper's 0.2), I* ~ 1.0 A, and
    # Eq. 6 gives 88 mA at l = 0.44 (the paper prints 65 mA). Rounding of the notes: 2 digits.
    l_star, i_star = oml.characteristic_scales(E_PAPER, NE_PAPER, WIRE_RADIUS_M, SIGMA_CU_S_M)
    assert l_star == pytest.approx(2260.0, abs=10.0)
    assert 1000.0 / l_star == pytest.approx(0.44, abs=0.005)
    assert i_star == pytest.approx(1.0, abs=0.01)
    _, im_short, _ = oml.short_tether(1000.0 / l_star)
    assert im_short * i_star == pytest.approx(0.088, abs=0.001)


def test_ohmic_drop_lowers_the_current_below_eq6():
    # The exact solution collects less than Eq. 6 (phi <= xi because dphi/dxi = 1 - i <= 1).
    _, im, _, _ = oml.solve_current(E_PAPER, NE_PAPER, 1000.0, WIRE_RADIUS_M, SIGMA_CU_S_M,
                                    1.0, 0.0)
    l_star, i_star = oml.characteristic_scales(E_PAPER, NE_PAPER, WIRE_RADIUS_M, SIGMA_CU_S_M)
    assert im < oml.short_tether(1000.0 / l_star)[1] * i_star


# ---------------------------------------------------------------- short-tether limit
# Expanding the first integral for small l (by hand): l = phi_A + (3/10) phi_A^{5/2} + O(l^4),
# so i(0) = (l^{3/2}/2)(1 - 0.2 l^{3/2}) and I_m/I* = 0.3 l^{3/2}(1 - 0.1875 l^{3/2}), each up
# to O(l^3). The defect (1 - exact/short) / l^{3/2} must approach 0.2 and 0.1875 with an error
# O(l^{3/2}) (we allow 2 l^{3/2}: coefficients of the next order are O(1)).
@pytest.mark.parametrize("l", [1e-1, 1e-2, 1e-3, 1e-4])
def test_short_tether_limit_with_first_correction(l):
    i0, im, ced, _ = oml.solve_nondimensional(l, 0.0)
    s0, sm, sc = oml.short_tether(l)
    l32 = l ** 1.5
    tol = 2.0 * l32 + 1e-6  # + round-off of (1 - ratio)/l^1.5 at l = 1e-4 (eps / 1e-6)
    assert (1.0 - i0 / s0) / l32 == pytest.approx(0.2, abs=tol)
    assert (1.0 - im / sm) / l32 == pytest.approx(0.1875, abs=tol)
    assert sc == 5.0 / 14.0
    assert abs(ced - sc) < l32  # C_ED -> 5/14 L at least as fast as l^{3/2}


def test_short_tether_convergence_order_of_c_ed():
    # C_ED/L - 5/14 = O(l^{3/2}): halving l twice divides the defect by 4^{1.5} = 8 (+-15 %,
    # the next order is O(l^3)).
    d = [oml.solve_nondimensional(l, 0.0)[2] - 5.0 / 14.0 for l in (0.08, 0.02)]
    assert d[0] / d[1] == pytest.approx(8.0, rel=0.15)


def test_short_tether_profile_eq4():
    xi = np.linspace(0.0, 0.5, 11)
    i = oml.short_tether_current(xi, 0.5)
    assert i[0] == pytest.approx(0.5 * 0.5 ** 1.5) and i[-1] == 0.0
    # mean of the profile = 0.3 l^{3/2} (Eq. 6), by quadrature of Eq. 4
    mean = quad(lambda x: float(oml.short_tether_current(x, 0.5)), 0, 0.5,
                epsabs=0, epsrel=1e-12)[0] / 0.5
    assert mean == pytest.approx(0.3 * 0.5 ** 1.5, rel=1e-10)


# ---------------------------------------------------------------- long-tether limit
@pytest.mark.parametrize("l", [4.0, 8.0, 16.0])
def test_long_tether_mean_current(l):
    # Ideal cathode, l >= 4: the solution saturates (phi = 0, i = 1 on [0, l-4]) and the mean
    # current is EXACTLY (1 - 1/l) I* (the asymptotic form is exact for this model: with
    # phi_C = 0 there is no negative-bias segment and no ion collection to correct it).
    i0, im, ced, pa = oml.solve_nondimensional(l, 0.0)
    assert im == pytest.approx(1.0 - 1.0 / l, rel=1e-14)
    assert i0 == 1.0 and pa == 1.0
    # C_ED from the explicit saturated profile by independent quadrature
    def i_of(x):
        return 1.0 if x <= l - 4.0 else 1.0 - ((x - l + 4.0) / 4.0) ** 3
    num = quad(lambda x: x * i_of(x), 0, l, points=[l - 4.0])[0]
    den = quad(i_of, 0, l, points=[l - 4.0])[0]
    assert ced == pytest.approx(num / (l * den), rel=1e-10)


def test_long_tether_is_the_limit_of_the_general_branch():
    # Just below the switch to the saturated form the general solution must agree with it:
    # the difference is O((1 - i0)^2) ~ 1e-22 there; 1e-9 leaves room for quadrature.
    lo = oml.L_SATURATED * (1 - 1e-12)
    g = oml.solve_nondimensional(lo, 0.0)
    s = oml.solve_nondimensional(oml.L_SATURATED, 0.0)
    for a, b in zip(g, s):
        assert a == pytest.approx(b, abs=1e-9)


# Saturation asymptotics (derived by hand): with eps = (1 - i0)^2 and phi = eps^{2/3} u,
# l = eps^{1/6} G(phi_A / eps^{2/3}), G(U) = int_0^U du / sqrt(1 + u^{3/2}) ~ 4 U^{1/4} - C,
# C = int_0^inf [u^{-3/4} - (1 + u^{3/2})^{-1/2}] du, so 1 - i0 ~ ((4 - l)/C)^3 and
# I_m/I* - (1 - 1/l) = (1 - phi_A)/l ~ (2/3) ((4 - l)/C)^6 / l, as l -> 4 from below.
_C_SAT = (quad(lambda u: u ** -0.75 - (1 + u ** 1.5) ** -0.5, 0, 1)[0]
          + quad(lambda u: u ** -0.75 - (1 + u ** 1.5) ** -0.5, 1, np.inf)[0])


@pytest.mark.parametrize("l", [3.0, 3.5, 3.8])
def test_approach_to_the_long_tether_limit(l):
    i0, im, _, _ = oml.solve_nondimensional(l, 0.0)
    x = (4.0 - l) / _C_SAT
    # next order of the expansion is relative O(eps^{1/6}) ~ (4 - l)/C: at l = 3 that is 0.3,
    # observed 1e-3; 1 % covers it with margin yet fails for a wrong exponent or constant.
    assert 1.0 - i0 == pytest.approx(x ** 3, rel=1e-2)
    assert im - (1.0 - 1.0 / l) == pytest.approx((2.0 / 3.0) * x ** 6 / l, rel=1e-2)


def test_cathode_drop_long_tether_tends_to_ideal():
    # With phi_C < 0 the tether never saturates, and as phi_C -> 0 it tends to 1 - 1/l.
    ims = [oml.solve_nondimensional(8.0, -c)[1] for c in (0.1, 0.01, 0.001)]
    assert ims[0] < ims[1] < ims[2] < 1.0 - 1.0 / 8.0
    assert ims[2] == pytest.approx(1.0 - 1.0 / 8.0, abs=0.01)


# ---------------------------------------------------------------- independent reference
def _bvp(l, phi_c):
    """Eq. 2 solved by scipy's collocation BVP solver (no use of the first integral)."""
    def f(x, y):
        i, phi = y
        return np.vstack((-0.75 * np.sqrt(np.clip(phi, 0.0, None)), 1.0 - i))

    def bc(ya, yb):
        return np.array([yb[0], ya[1] - phi_c])

    x = np.linspace(0.0, l, 100)
    y0 = np.vstack((np.clip(0.5 * (l ** 1.5 - x ** 1.5), 0, 0.99), phi_c + 0.5 * x))
    # tol 1e-6 on the collocation residual: tighter tolerances do not converge because of the
    # sqrt(phi) kink where phi crosses 0 (the solution itself still agrees to ~1e-9).
    sol = solve_bvp(f, bc, x, y0, tol=1e-6, max_nodes=10000)
    assert sol.success, sol.message
    return sol


@pytest.mark.parametrize("l,phi_c", [(0.44, 0.0), (1.5, 0.0), (3.0, 0.0), (0.8, -0.1),
                                     (2.5, -0.3)])
def test_exact_solution_agrees_with_solve_bvp(l, phi_c):
    sol = _bvp(l, phi_c)
    i0, im, ced, pa = oml.solve_nondimensional(l, phi_c)
    # solve_bvp at residual tol 1e-6 (150-330 nodes) reproduces the end values to ~1e-9;
    # 1e-7 is the bound we can rely on from its error control.
    assert sol.sol(0.0)[0] == pytest.approx(i0, abs=1e-7)
    assert sol.sol(l)[1] == pytest.approx(pa, abs=1e-7)
    mean = quad(lambda x: sol.sol(x)[0], 0, l, limit=200)[0] / l
    first = quad(lambda x: x * sol.sol(x)[0], 0, l, limit=200)[0]
    assert mean == pytest.approx(im, rel=1e-5)
    assert first / (l * mean * l) == pytest.approx(ced, rel=1e-5)
    # First integral along the independent profile: (1-i)^2 - max(phi,0)^{3/2} is constant
    # and equals 1 - phi_A^{3/2} of the exact solution.
    xs = np.linspace(0, l, 50)
    i, phi = sol.sol(xs)
    inv = (1 - i) ** 2 - np.clip(phi, 0, None) ** 1.5
    assert np.max(np.abs(inv - (1 - pa ** 1.5))) < 1e-6


@pytest.mark.parametrize("l", [1e-6, 0.01, 0.3, 1.0, 2.0, 3.5, 20.0])
@pytest.mark.parametrize("c", [0.0, 0.05, 1.0])
def test_root_and_mean_current_by_independent_quadrature(l, c):
    # xi(phi_A) = int_{-c}^{phi_A} dphi / S must return l, and int (1/S - 1) dphi = l I_m/I*,
    # with S^2 = 1 - phi_A^{3/2} + max(phi, 0)^{3/2}: scipy's adaptive quad (not our
    # Gauss-Legendre panels), with the kink at phi = 0 given as a break point.
    i0, im, _, pa = oml.solve_nondimensional(l, -c)
    if c == 0.0 and l >= oml.L_SATURATED:
        pytest.skip("saturated: phi_A = 1 and xi(phi) has a flat segment (tested above)")
    if im == 0.0:
        assert l <= c
        return
    a = pa ** 1.5
    inv_s = lambda p: 1.0 / math.sqrt(1.0 - a + max(p, 0.0) ** 1.5)  # noqa: E731
    pts = [0.0] if c > 0 else None
    length = quad(inv_s, -c, pa, points=pts, epsabs=0, epsrel=1e-12, limit=200)[0]
    # 1/S - 1 written as (1 - S^2) / (S (1 + S)) so that tiny l does not cancel
    g = lambda p: (a - max(p, 0.0) ** 1.5) * inv_s(p) / (1.0 + 1.0 / inv_s(p))  # noqa: E731
    gamma = quad(g, -c, pa, points=pts, epsabs=1e-300, epsrel=1e-10, limit=200)[0]
    # quad at epsrel 1e-12 / 1e-10; the solver's own tolerance is ~1e-15 relative
    assert length == pytest.approx(l, rel=1e-9)
    assert gamma / l == pytest.approx(im, rel=1e-8)


@pytest.mark.parametrize("l,phi_c", [(0.44, 0.0), (2.0, 0.0), (1.2, -0.2)])
def test_shooting_from_the_cathode_lands_on_i_l_zero(l, phi_c):
    # Shoot Eq. 2 from xi = 0 with the solver's i(0) and phi_C (solve_ivp, DOP853): the
    # current must vanish at xi = l and the bias reach phi_A. rtol 1e-12 integration; 1e-7
    # allows the amplification of the O(1e-15) error in i(0) along the tether.
    i0, _, _, pa = oml.solve_nondimensional(l, phi_c)
    sol = solve_ivp(lambda x, y: [-0.75 * math.sqrt(max(y[1], 0.0)), 1.0 - y[0]], (0, l),
                    [i0, phi_c], method="DOP853", rtol=1e-12, atol=1e-14)
    assert sol.y[0, -1] == pytest.approx(0.0, abs=1e-7)
    assert sol.y[1, -1] == pytest.approx(pa, abs=1e-7)


@pytest.mark.parametrize("l,phi_c", [(0.44, 0.0), (2.0, 0.0), (3.5, 0.0), (1.0, -0.3),
                                     (9.0, 0.0)])
def test_current_profile_satisfies_eq2(l, phi_c):
    xi, i, phi = oml.current_profile(l, phi_c, n_points=2001)
    assert xi[0] == 0.0 and xi[-1] == l and np.all(np.diff(xi) >= 0)
    assert i[-1] == pytest.approx(0.0, abs=1e-15)
    # dphi/dxi = 1 - i on the profile (central differences on a fine grid; error O(h^2)):
    # integrate 1 - i by the trapezoid rule and compare with phi.
    phi_int = phi[0] + np.concatenate(([0.0], np.cumsum(0.5 * (2 - i[1:] - i[:-1])
                                                        * np.diff(xi))))
    assert np.max(np.abs(phi_int - phi)) < 1e-4
    # and i(0) of the profile equals the scalar solver's
    assert i[0] == pytest.approx(oml.solve_nondimensional(l, phi_c)[0], abs=1e-12)


# ---------------------------------------------------------------- physical bounds, guards
@pytest.mark.parametrize("phi_c", [0.0, -0.05, -0.5, -2.0])
def test_c_ed_between_third_and_half(phi_c):
    # Sec. II: C_ED between L/3 and L/2 for a bare tether.
    for l in np.geomspace(1e-3, 50.0, 40):
        i0, im, ced, _ = oml.solve_nondimensional(float(l), phi_c)
        if im == 0.0:
            continue
        assert 1.0 / 3.0 <= ced <= 0.5
        assert 0.0 < im <= i0 < 1.0 + 1e-15


def test_monotonic_in_density_and_field():
    n = np.geomspace(1e8, 1e13, 60)
    out = np.array([oml.solve_current(E_PAPER, x, 1000.0, WIRE_RADIUS_M, SIGMA_CU_S_M, 2.0,
                                      0.0) for x in n])
    assert np.all(np.diff(out[:, 0]) > 0) and np.all(np.diff(out[:, 1]) > 0)
    e = np.linspace(0.005, 0.25, 50)
    out = np.array([oml.solve_current(x, NE_PAPER, 1000.0, WIRE_RADIUS_M, SIGMA_CU_S_M, 2.0,
                                      5.0) for x in e])
    assert np.all(np.diff(out[:, 1]) > 0)


def test_double_strand_doubles_current_keeps_c_ed():
    one = oml.solve_current(E_PAPER, NE_PAPER, 1000.0, WIRE_RADIUS_M, SIGMA_CU_S_M, 1.0, 0.0)
    two = oml.solve_current(E_PAPER, NE_PAPER, 1000.0, WIRE_RADIUS_M, SIGMA_CU_S_M, 2.0, 0.0)
    assert two[0] == 2 * one[0] and two[1] == 2 * one[1] and two[2] == one[2]


@pytest.mark.parametrize("e_m", [0.0, -0.06, -1e-9])
def test_no_current_when_field_not_positive(e_m):
    assert oml.solve_current(e_m, NE_PAPER, 1000.0, WIRE_RADIUS_M, SIGMA_CU_S_M, 2.0, 0.0) \
        == (0.0, 0.0, 0.0, 0.0)


def test_zero_density_or_length_gives_zero():
    for args in [(E_PAPER, 0.0, 1000.0), (E_PAPER, NE_PAPER, 0.0), (E_PAPER, -1.0, 1000.0)]:
        assert oml.solve_current(*args, WIRE_RADIUS_M, SIGMA_CU_S_M, 2.0, 0.0)[:3] == (0, 0, 0)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("pos", range(7))
def test_nan_input_gives_zeros_and_flag(pos, bad):
    args = [E_PAPER, NE_PAPER, 1000.0, WIRE_RADIUS_M, SIGMA_CU_S_M, 2.0, 0.0]
    args[pos] = bad
    i0, im, ced, flag = oml.solve_current(*args)
    assert (i0, im, ced) == (0.0, 0.0, 0.0) and math.isnan(flag)


def test_cathode_drop_reduces_current_and_cuts_it_above_the_emf():
    # EMF of the bare segment: E_m L = 60 V. A drop above it leaves the whole tether below
    # plasma potential: no electron collection, no current.
    base = [E_PAPER, NE_PAPER, 1000.0, WIRE_RADIUS_M, SIGMA_CU_S_M, 2.0]
    ims = [oml.solve_current(*base, d)[1] for d in (0.0, 5.0, 20.0, 59.0)]
    assert all(a > b > 0 for a, b in zip(ims, ims[1:]))
    assert oml.solve_current(*base, 61.0)[:3] == (0.0, 0.0, 0.0)
    assert oml.solve_current(*base, 61.0)[3] < 0.0  # phi_A negative: the flag-free reason


def test_tiny_length_is_finite_and_short_tether():
    i0, im, ced, _ = oml.solve_nondimensional(1e-12, 0.0)
    assert i0 == pytest.approx(0.5e-18) and ced == 5.0 / 14.0


def test_profile_rejects_bad_input():
    with pytest.raises(ValueError, match="l > 0"):
        oml.current_profile(0.0)


# ---------------------------------------------------------------- properties (hypothesis)
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=300, deadline=None)
@given(e_m=st.floats(1e-4, 0.5), log_ne=st.floats(8.0, 13.5), length=st.floats(1.0, 2e4),
       drop=st.floats(0.0, 100.0), n=st.integers(1, 3))
def test_physical_bounds_hold_everywhere(e_m, log_ne, length, drop, n):
    # For any input: 0 <= I_m <= I(0) <= n I*; C_ED in [L/3, L/2] when current flows; the
    # ohmic drop and the cathode drop only reduce the collection below Eq. 4's (phi <= xi
    # everywhere since dphi/dxi = 1 - i <= 1 and phi(0) <= 0), so I(0) and I_m stay below
    # the short-tether values; more cathode drop, less current.
    ne = 10.0 ** log_ne
    i0, im, ced, pa = oml.solve_current(e_m, ne, length, WIRE_RADIUS_M, SIGMA_CU_S_M, n, drop)
    l_star, i_star = oml.characteristic_scales(e_m, ne, WIRE_RADIUS_M, SIGMA_CU_S_M)
    s0, sm, _ = oml.short_tether(length / l_star)
    assert 0.0 <= im <= i0 <= n * i_star * (1 + 1e-12)
    assert i0 <= n * i_star * s0 * (1 + 1e-12) and im <= n * i_star * sm * (1 + 1e-12)
    if im > 0:
        assert length / 3 * (1 - 1e-12) <= ced <= length / 2 * (1 + 1e-12)
        assert pa <= 1.0
    more = oml.solve_current(e_m, ne, length, WIRE_RADIUS_M, SIGMA_CU_S_M, n, drop + 5.0)
    assert more[1] <= im
