"""Orbit (bench.plant.orbit): invariants, closed forms and the J2 nodal regression.

Reference figures (measured, 650 km / 65°, RK4 dt = 10 s): two-body energy error 1.2e-9 and
|h| error 5e-10 over 50 orbits; with J2, E and h_z to 7e-10 and 4e-10 over 2 days; RAAN rate
within 0.05 % of the first-order closed form.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from bench.errors import BenchError
from bench.plant import orbit
from bench.plant.constants import J2, MU_EARTH_M3_S2, R_EARTH_M

INC = math.radians(65.0)


def _period_s(r0):
    return 2 * math.pi * math.sqrt(np.linalg.norm(r0) ** 3 / MU_EARTH_M3_S2)


def _energy(rs, vs, with_j2):
    return 0.5 * np.sum(vs**2, axis=1) + np.array([orbit.potential_j_kg(r, with_j2) for r in rs])


def test_two_body_conserves_energy_and_angular_momentum():
    """50 orbits at dt = 10 s. Bound 1e-8 relative: ~10× RK4's measured error at this step and
    far below the ED decay (~1e-5 of E per orbit), so it proves the integrator is not the story.
    Halving the step must shrink the error by ≥ 12× (RK4 is 4th order: 16×; energy often 32×)."""
    r0, v0 = orbit.circular_state(650e3, INC, 0.3, 0.1)
    errs = {}
    for dt in (20.0, 10.0):
        _, rs, vs = orbit.propagate(r0, v0, 50 * _period_s(r0), dt, j2=False)
        e = _energy(rs, vs, False)
        h = np.cross(rs, vs)
        errs[dt] = (np.max(np.abs(e / e[0] - 1)),
                    np.max(np.linalg.norm(h - h[0], axis=1)) / np.linalg.norm(h[0]))
    assert errs[10.0][0] < 1e-8 and errs[10.0][1] < 1e-8
    assert errs[20.0][0] / errs[10.0][0] > 12 and errs[20.0][1] / errs[10.0][1] > 12


def test_circular_orbit_stays_circular_two_body():
    """Two-body circular state: e stays ≈ 0 and |r| constant. Bounds 1e-8 and 1 m over 50 orbits
    (RK4 phase/energy error at dt = 10 s is ~1e-9, i.e. ~1 cm in radius)."""
    r0, v0 = orbit.circular_state(650e3, INC, 1.0, 2.0)
    el0 = orbit.elements(r0, v0)
    assert el0.e < 1e-12
    _, rs, vs = orbit.propagate(r0, v0, 50 * _period_s(r0), 10.0, j2=False)
    el = orbit.elements(rs, vs)
    assert np.max(el.e) < 1e-8
    assert np.max(np.abs(np.linalg.norm(rs, axis=1) - (R_EARTH_M + 650e3))) < 1.0


def test_j2_conserves_energy_and_polar_angular_momentum():
    """J2 is zonal and time independent: E (with the J2 potential) and h_z are invariants while
    |h| is not (it oscillates by O(J2)). Bound 1e-8 as above; |h| must change by > 1e-4."""
    r0, v0 = orbit.circular_state(650e3, INC)
    _, rs, vs = orbit.propagate(r0, v0, 2 * 86400.0, 10.0, j2=True)
    e = _energy(rs, vs, True)
    h = np.cross(rs, vs)
    assert np.max(np.abs(e / e[0] - 1)) < 1e-8
    assert np.max(np.abs(h[:, 2] / h[0, 2] - 1)) < 1e-8
    assert np.max(np.abs(np.linalg.norm(h, axis=1) / np.linalg.norm(h[0]) - 1)) > 1e-4


@pytest.mark.parametrize("inc_deg", [65.0, 28.5, 98.0])
def test_raan_drift_matches_closed_form(inc_deg):
    """Secular dΩ/dt = −(3/2) n J2 (R/p)² cos i, fitted over 2 days (≈ 30 orbits, so the
    twice-per-orbit short-period terms average out). The formula is first order in J2, and the
    osculating mean a, e stand in for the mean elements: both leave O(J2) ≈ 1e-3 relative, so the
    bound is 5e-3 relative (plus 1e-10 rad/s absolute for the near-polar case)."""
    r0, v0 = orbit.circular_state(650e3, math.radians(inc_deg), 0.5)
    t, rs, vs = orbit.propagate(r0, v0, 2 * 86400.0, 10.0)
    el = orbit.elements(rs, vs)
    rate = np.polyfit(t, np.unwrap(el.raan_rad), 1)[0]
    expect = orbit.raan_rate_j2_rad_s(float(np.mean(el.a_m)), float(np.mean(el.e)),
                                      math.radians(inc_deg))
    assert abs(rate - expect) < 5e-3 * abs(expect) + 1e-10
    # prograde orbits regress (westward), retrograde (sun-synchronous-like) advance
    assert np.sign(rate) == -np.sign(math.cos(math.radians(inc_deg)))


def test_j2_acceleration_is_the_gradient_of_the_potential():
    """a = −∇U by central differences (step 1 m: truncation ~ U''' h² ≈ 1e-13 m/s²; rounding
    ~ 1e-16 × 6e7 / 1 m ≈ 6e-9 m/s²), so 1e-7 m/s² against |a| ≈ 8 m/s²."""
    rng = np.random.default_rng(2)
    for _ in range(20):
        r = rng.normal(size=3)
        r *= (R_EARTH_M + rng.uniform(150e3, 1000e3)) / np.linalg.norm(r)
        grad = np.empty(3)
        for k in range(3):
            d = np.zeros(3)
            d[k] = 1.0
            grad[k] = (orbit.potential_j_kg(r + d, True) - orbit.potential_j_kg(r - d, True)) / 2
        np.testing.assert_allclose(orbit.accel_m_s2(r), -grad, atol=1e-7)
    # the J2 part is ~1e-3 of gravity: removing it must show
    r = np.array([R_EARTH_M + 650e3, 0.0, 0.0])
    rel = np.linalg.norm(orbit.accel_m_s2(r) - orbit.accel_two_body_m_s2(r)) / np.linalg.norm(
        orbit.accel_two_body_m_s2(r))
    assert rel == pytest.approx(1.5 * J2 * (R_EARTH_M / np.linalg.norm(r)) ** 2, rel=1e-12)


def test_orbital_frame_matches_the_contract():
    rng = np.random.default_rng(4)
    for _ in range(10):
        r, v = orbit.circular_state(rng.uniform(200e3, 800e3), rng.uniform(0.1, 3.0),
                                    rng.uniform(0, 6.28), rng.uniform(0, 6.28))
        v = v + rng.normal(size=3) * 50.0  # slightly non-circular
        R = orbit.orbital_frame(r, v)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-14)  # right-handed (r, ϑ, h)
        np.testing.assert_allclose(R[0], r / np.linalg.norm(r), atol=1e-15)
        h = np.cross(r, v)
        np.testing.assert_allclose(R[2], h / np.linalg.norm(h), atol=1e-15)
        assert R[1] @ v > 0  # ϑ̂ points along the motion
        # b_orb = R @ b_eci: the position itself is (|r|, 0, 0) in orbital axes
        np.testing.assert_allclose(R @ r, [np.linalg.norm(r), 0, 0], atol=1e-6)


def test_circular_state_and_elements_round_trip():
    r, v = orbit.circular_state(650e3, INC, 1.2, 0.7)
    el = orbit.elements(r, v)
    assert el.a_m == pytest.approx(R_EARTH_M + 650e3, rel=1e-12)
    assert el.inc_rad == pytest.approx(INC, abs=1e-12)
    assert el.raan_rad == pytest.approx(1.2, abs=1e-12)
    assert el.arg_lat_rad == pytest.approx(0.7, abs=1e-12)
    assert np.linalg.norm(v) == pytest.approx(math.sqrt(MU_EARTH_M3_S2 / (R_EARTH_M + 650e3)))


def test_elements_of_an_ellipse_at_perigee():
    """Vis-viva closed form: at perigee r_p = a(1 − e), v_p = √(μ(1 + e)/r_p)."""
    a, e = 7.2e6, 0.05
    rp = a * (1 - e)
    el = orbit.elements(np.array([rp, 0, 0.0]), np.array([0, math.sqrt(MU_EARTH_M3_S2 * (1 + e) / rp), 0.0]))
    assert el.a_m == pytest.approx(a, rel=1e-12) and el.e == pytest.approx(e, abs=1e-12)
    assert el.inc_rad == pytest.approx(0.0, abs=1e-12)


def test_accel_extra_tangential_decay_matches_gauss():
    """A small constant drag f along −v̂ decays a circular orbit at da/dt = −2 f √(a³/μ)
    (Gauss's equation for e ≈ 0). 5 orbits at 1e-5 m/s² (≈ 110 m per orbit); the eccentricity
    it excites is ~f/(n² a) ≈ 1e-6, so 1 % on the fitted slope is generous."""
    f = 1e-5
    r0, v0 = orbit.circular_state(650e3, INC)

    def drag(t, r, v):
        return -f * v / np.linalg.norm(v)

    t, rs, vs = orbit.propagate(r0, v0, 5 * _period_s(r0), 10.0, accel_extra=drag, j2=False)
    a = orbit.elements(rs, vs).a_m
    slope = np.polyfit(t, a, 1)[0]
    expect = -2 * f * math.sqrt(a[0] ** 3 / MU_EARTH_M3_S2)
    assert slope == pytest.approx(expect, rel=1e-2)
    # with accel_extra = 0 the Python loop reproduces the compiled gravity-only loop
    _, rs0, _ = orbit.propagate(r0, v0, 600.0, 10.0, accel_extra=lambda t, r, v: np.zeros(3))
    _, rs1, _ = orbit.propagate(r0, v0, 600.0, 10.0)
    np.testing.assert_allclose(rs0, rs1, atol=1e-6)


def test_propagate_ends_exactly_at_t_span():
    r0, v0 = orbit.circular_state(650e3, INC)
    t, rs, _ = orbit.propagate(r0, v0, 95.0, 10.0)
    assert t[-1] == 95.0 and rs.shape == (11, 3)


@pytest.mark.parametrize("call, match", [
    (lambda: orbit.circular_state(float("nan"), 1.0), "altitude"),
    (lambda: orbit.circular_state(650e3, float("inf")), "inc_rad"),
    (lambda: orbit.propagate(np.ones(3) * 7e6, np.zeros(3), 100.0, 0.0), "dt_s"),
    (lambda: orbit.propagate(np.ones(3) * 7e6, np.zeros(3), -1.0, 1.0), "t_span_s"),
    (lambda: orbit.propagate(np.zeros(3), np.zeros(3), 100.0, 1.0), "finite"),
    (lambda: orbit.elements(np.ones(3), np.ones(2)), r"\(3,\)"),
    (lambda: orbit.propagate(np.array([7e6, 0, 0]), np.array([0, 7.5e3, 0]), 100.0, 10.0,
                             accel_extra=lambda t, r, v: np.zeros(2)), "accel_extra"),
])
def test_bad_input_is_an_actionable_error(call, match):
    with pytest.raises(BenchError, match=match):
        call()
