"""Libration dynamics (bench.plant.libration): invariants, closed forms, a second formulation.

Layer 1 (closed forms / invariants): Ṽ conserved with the current off; small-oscillation
frequencies √3·ω0 (in-plane) and 2·ω0 (out-of-plane); Ṽ = 3 + sin²β̄ at α = π/2.
Layer 2 (independent reference): the inertial rod integration against Eq. 28/31 (corrected)
in angles integrated by scipy ``solve_ivp`` (DOP853, rtol 1e-10); dṼ/dt against the ED power
2 (M_ED · ω_rel)/(J ω0²).
Layer 3 (edge guards): angle/state round trip, w ⊥ u after projection, zero current → no ED.

The orbit here is an analytic Keplerian circle, so these tests exercise the attitude model
alone (the coupled plant is tested in test_simulator.py).
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from bench.plant import libration as lb
from bench.plant.constants import MU_EARTH_M3_S2, R_EARTH_M
from bench.plant.orbit import orbital_frame

R_M = R_EARTH_M + 650e3
N0 = math.sqrt(MU_EARTH_M3_S2 / R_M ** 3)          # ω0, rad/s
T_ORB_S = 2.0 * math.pi / N0
INC = math.radians(65.0)
E1 = np.array([1.0, 0.0, 0.0])
E2 = np.array([0.0, math.cos(INC), math.sin(INC)])
J_KG_M2 = 1.8e7          # order of the optimized dumbbell (m_red L'² ≈ 3 kg · (2.4 km)²)
L_M = 1000.0
B_ORB_T = np.array([5e-6, 2e-5, -2.5e-5])        # constant field in orbital axes (T)
# ED torque scale d·I·L·|B| ≈ 200 m · 0.5 A · 1 km · 33 µT ≈ 3.3 N·m vs J ω0² ≈ 21 N·m:
# large enough to change Ṽ by O(0.1) per orbit, so the ED terms are really exercised.
D_ED_M = 200.0
I_A = 0.5


def kepler(t_s):
    """Analytic circular orbit (r, v) in ECI."""
    c, s = math.cos(N0 * t_s), math.sin(N0 * t_s)
    return R_M * (c * E1 + s * E2), R_M * N0 * (-s * E1 + c * E2)


def rates(t_s, u, w, ed):
    r, v = kepler(t_s)
    m = np.zeros(3)
    if ed:
        b_eci = orbital_frame(r, v).T @ B_ORB_T
        m = lb.ed_torque_n_m(D_ED_M, u, lb.ed_force_n(I_A, L_M, u, b_eci))
    return lb.attitude_rates(r, u, w, J_KG_M2, m)


def rk4_step(t, u, w, dt_s, ed):
    """One classical RK4 step of (u, w) over dt_s from t, projected back on the constraints."""
    k1 = rates(t, u, w, ed)
    k2 = rates(t + dt_s / 2, u + dt_s / 2 * k1[0], w + dt_s / 2 * k1[1], ed)
    k3 = rates(t + dt_s / 2, u + dt_s / 2 * k2[0], w + dt_s / 2 * k2[1], ed)
    k4 = rates(t + dt_s, u + dt_s * k3[0], w + dt_s * k3[1], ed)
    u = u + dt_s / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
    w = w + dt_s / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    return lb.project(u, w)


def integrate_inertial(x0, t_end_s, dt_s, ed=False):
    """Fixed-step RK4 of (u, w) with projection; returns rows (t, α, β, α̇, β̇)."""
    r, v = kepler(0.0)
    u, w = lb.state_from_angles(r, v, *x0)
    out = [(0.0,) + lb.angles_from_state(r, v, u, w)]
    t = 0.0
    n_steps = int(round(t_end_s / dt_s))
    for _ in range(n_steps):
        u, w = rk4_step(t, u, w, dt_s, ed)
        t += dt_s
        r, v = kepler(t)
        out.append((t,) + lb.angles_from_state(r, v, u, w))
    return np.array(out)


def v_series(rows):
    return np.array([lb.v_tilde(a, b, ad, bd, N0) for _, a, b, ad, bd in rows])


def test_v_tilde_closed_form_tether_in_theta_h_plane():
    # Paper Sec. V: α = π/2, rates 0 → Ṽ = 3 + sin²β̄ (with the corrected Eq. 18'').
    for beta in np.linspace(-3.0, 3.0, 13):
        assert lb.v_tilde(math.pi / 2, beta, 0.0, 0.0, N0) == pytest.approx(
            3.0 + math.sin(beta) ** 2, abs=1e-14)
    assert lb.v_tilde(0.0, 0.0, 0.0, 0.0, N0) == 0.0
    # the kinetic term is quadratic in α̇ (the misprint α̇ cos²β would make this linear)
    assert lb.v_tilde(0.0, 0.0, 2 * N0, 0.0, N0) == pytest.approx(4.0, rel=1e-14)
    assert lb.v_tilde(0.0, 0.0, -N0, 0.0, N0) == pytest.approx(1.0, rel=1e-14)


def test_round_trip_angles_state():
    r, v = kepler(1234.0)
    for x in [(0.3, -0.2, 1e-4, -2e-4), (-2.5, 1.2, -3e-4, 5e-5), (math.pi / 2, 0.4, 0, 0)]:
        u, w = lb.state_from_angles(r, v, *x)
        assert abs(np.linalg.norm(u) - 1.0) < 1e-15
        assert abs(np.dot(u, w)) < 1e-18        # w ⊥ u to round-off of |w| ~ 1e-3 rad/s
        back = lb.angles_from_state(r, v, u, w)
        np.testing.assert_allclose(back, x, rtol=0, atol=1e-12)
        # the tether direction in orbital axes is the first row of R^TS (Eq. 20)
        tau = orbital_frame(r, v) @ u
        np.testing.assert_allclose(tau, lb.r_ts(x[0], x[1])[0], atol=1e-15)


def test_gravity_torque_matches_rigid_body_formula():
    # Independent form: M = 3 μ/r³ r̂ × (I r̂) with I = J (1 − u uᵀ), the general body formula.
    rng = np.random.default_rng(1)
    for _ in range(5):
        r = rng.normal(size=3)
        r *= R_M / np.linalg.norm(r)
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        inertia = J_KG_M2 * (np.eye(3) - np.outer(u, u))
        rh = r / np.linalg.norm(r)
        ref = 3 * MU_EARTH_M3_S2 / R_M ** 3 * np.cross(rh, inertia @ rh)
        np.testing.assert_allclose(lb.gravity_torque_n_m(r, u, J_KG_M2), ref,
                                   rtol=1e-12, atol=1e-12 * np.abs(ref).max())


def test_ed_force_is_a_drag_when_em_positive():
    r, v = kepler(0.0)
    b = np.array([1e-6, -3e-6, 2.5e-5])
    for u in (r / np.linalg.norm(r), np.array([0.6, 0.0, 0.8])):
        e_m = np.dot(np.cross(v, b), u)
        f = lb.ed_force_n(0.1, L_M, u, b)
        # F·v = −I L E_m (Eq. 8 with the current along +u)
        assert np.dot(f, v) == pytest.approx(-0.1 * L_M * e_m, rel=1e-12)
        if e_m > 0:
            assert np.dot(f, v) < 0
    assert np.all(lb.ed_force_n(0.0, L_M, u, b) == 0.0)


def test_v_tilde_conserved_without_current():
    x0 = (0.4, 0.3, 0.0, 2e-4)     # Ṽ ≈ 0.8: a large libration, strongly nonlinear
    rows = integrate_inertial(x0, 4 * T_ORB_S, 20.0)
    v = v_series(rows)
    # RK4 truncation: per-step error ~ (ω dt)^5 with ω ≈ 2 ω0 → 4 orbits × 290 steps ×
    # (0.043)^5 ≈ 5e-5 relative as a worst case; the measured drift is smaller (5.5e-8 at
    # 20 s, 1.7e-6 at 40 s: the 2^5 of a fifth-order local error). 1e-6 leaves an 18× margin
    # and is still 1e5 below the printed-Eq.-31 drift (0.41..0.68, physics notes §2).
    assert np.ptp(v) < 1e-6, np.ptp(v)
    # and the drift shrinks with the step: order ≥ 3 on halving 40 → 20 s (measured 30×)
    v40 = v_series(integrate_inertial(x0, 4 * T_ORB_S, 40.0))
    assert np.ptp(v40) > 8 * np.ptp(v)


def _crossing_period_s(t, x):
    """Mean period from linearly interpolated upward zero crossings."""
    idx = np.nonzero((x[:-1] < 0) & (x[1:] >= 0))[0]
    tc = t[idx] - x[idx] * (t[idx + 1] - t[idx]) / (x[idx + 1] - x[idx])
    assert len(tc) >= 5
    return (tc[-1] - tc[0]) / (len(tc) - 1)


def test_small_oscillation_frequencies():
    # in-plane only and out-of-plane only, amplitude 0.01 rad: the nonlinear frequency shift
    # is O(amplitude²) ≈ 1e-4 relative
    rows = integrate_inertial((0.01, 0.0, 0.0, 0.0), 8 * T_ORB_S, 20.0)
    p_in = _crossing_period_s(rows[:, 0], rows[:, 1])
    rows = integrate_inertial((0.0, 0.01, 0.0, 0.0), 8 * T_ORB_S, 20.0)
    p_out = _crossing_period_s(rows[:, 0], rows[:, 2])
    # linear interpolation of crossings sampled every 20 s of a ~3000 s sine: error in each
    # crossing time ≲ (ω dt)² dt/8 ≈ 0.01 s, over ≥ 5 periods → ≪ 1e-4; tolerance 1e-3 relative
    assert p_in == pytest.approx(2 * math.pi / (math.sqrt(3) * N0), rel=1e-3)
    assert p_out == pytest.approx(2 * math.pi / (2 * N0), rel=1e-3)


@pytest.mark.parametrize("ed", [False, True], ids=["gravity-only", "constant-ED"])
def test_inertial_matches_eq31_in_angles(ed):
    x0 = (0.3, 0.2, 0.0, 1e-4)
    rows = integrate_inertial(x0, 3 * T_ORB_S, 10.0, ed=ed)
    sol = solve_ivp(lambda t, x: lb.angle_rates_eq31(x, N0, J_KG_M2, D_ED_M if ed else 0.0,
                                                     I_A, L_M, B_ORB_T),
                    (0.0, rows[-1, 0]), np.array(x0), method="DOP853", rtol=1e-10,
                    atol=1e-13, t_eval=rows[:, 0])
    assert sol.success
    # RK4 at 10 s: global error ~ (ω dt)^4 · ω T ≈ (0.02)^4 · 40 ≈ 6e-6 as a bound; measured
    # ~2e-8 rad. 1e-6 rad (0.2 arcsec) and 1e-9 rad/s leave margin for both yet fail at once
    # for a sign error in any ED term (that changes α, β by ~0.1 rad here).
    np.testing.assert_allclose(rows[:, 1], sol.y[0], atol=1e-6)
    np.testing.assert_allclose(rows[:, 2], sol.y[1], atol=1e-6)
    np.testing.assert_allclose(rows[:, 3], sol.y[2], atol=1e-9)
    np.testing.assert_allclose(rows[:, 4], sol.y[3], atol=1e-9)
    if ed:  # the ED torque really acted: Ṽ changed by much more than the tolerances
        v = v_series(rows)
        assert np.ptp(v) > 0.05


def test_v_tilde_rate_equals_normalised_ed_power():
    # dṼ/dt from a central difference of Ṽ along the inertial trajectory vs the ED power
    # 2 (M_ED · ω_rel)/(J ω0²) computed from the torque and the relative angular velocity.
    x0 = (0.2, -0.3, 1e-4, -2e-4)
    dt = 1.0
    rows = integrate_inertial(x0, 600.0, dt, ed=True)
    v = v_series(rows)
    dvdt = (v[2:] - v[:-2]) / (2 * dt)
    # recompute the state at those times with the same integrator for the power
    r0, v0 = kepler(0.0)
    u, w = lb.state_from_angles(r0, v0, *x0)
    powers = []
    t = 0.0
    for k in range(len(rows) - 1):
        if k >= 1:
            r, vv = kepler(t)
            b_eci = orbital_frame(r, vv).T @ B_ORB_T
            m = lb.ed_torque_n_m(D_ED_M, u, lb.ed_force_n(I_A, L_M, u, b_eci))
            powers.append(lb.ed_power_normalised(r, vv, w, m, J_KG_M2))
        u, w = rk4_step(t, u, w, dt, True)
        t += dt
    powers = np.array(powers)
    assert np.abs(powers).max() > 1e-4          # the torque does work (max 1.4e-4 1/s)
    # central difference error ~ V''' dt²/6 ≈ (2ω0)³·V·dt²/6 ≈ 1e-9 1/s (measured 9e-11);
    # 1e-3 of the power scale is ample and catches any wrong factor (2, J, ω0) or sign.
    np.testing.assert_allclose(dvdt, powers, atol=1e-3 * np.abs(powers).max())


def test_projection_restores_constraints():
    u = np.array([0.6, 0.0, 0.81])
    w = np.array([1e-3, 2e-3, -1e-3])
    u2, w2 = lb.project(u, w)
    assert abs(np.linalg.norm(u2) - 1) < 1e-15
    assert abs(np.dot(u2, w2)) < 1e-18
