"""Sec. II design (bench.plant.design): masses, C_M, J, Eq. 14', Eq. 12 — against closed forms
written out here from the paper, a discretised tether, and a dipole-field orbit decay."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from bench.plant import design
from bench.plant.constants import MU_EARTH_M3_S2, R_EARTH_M
from bench.plant.design import TetherSystem


def test_copper_mass():
    # notes sec. 3: 2 strands x 1 km x pi (0.3 mm)^2 x 8960 kg/m^3 = 5.07 kg
    assert TetherSystem.optimized().copper_mass_kg == pytest.approx(
        2 * 1000.0 * math.pi * 0.3e-3 ** 2 * 8960.0, rel=1e-14)
    assert TetherSystem.optimized().copper_mass_kg == pytest.approx(5.07, abs=0.005)
    # the paper's optimized system: 1.4 km Kevlar weighing 0.56 kg, L' = 2.4 km
    o = TetherSystem.optimized()
    assert o.kevlar_mass_kg == pytest.approx(0.56) and o.total_length_m == pytest.approx(2400)


def test_eq11_basic_centre_of_mass():
    # Eq. 11 with the paper's m_c = 2.5 kg: C_M = (L/M)(m_b + m_c/2), M = 31 kg -> 0.153 L
    b = TetherSystem(strand_mass_kg=2.5)
    assert b.c_m_m == pytest.approx(1000.0 / 31.0 * (3.5 + 1.25), rel=1e-14)
    assert b.c_m_m / 1000.0 == pytest.approx(0.153, abs=0.0005)
    # the arm C_ED - C_M ~ L/5 (Sec. II)
    assert b.d_ed_short_m / 1000.0 == pytest.approx(0.2, abs=0.01)


def _eq13(m_s, m_b, m_c, lam, L, lp):
    """Eq. 13 as printed (double strand, m_c per strand) with M including the Kevlar."""
    M = m_s + 2 * m_c + m_b + lam * (lp - L)
    return (m_b * lp + m_c * L + 0.5 * lam * (lp ** 2 - L ** 2)) / M


def test_eq14p_root_and_substitution_into_eq14():
    lp = design.kevlar_length_eq14p(25.0, 3.5, 0.4e-3, 2.5, 1000.0)
    assert lp / 1e3 == pytest.approx(2.47, abs=0.005)   # notes: 2.47 km (paper prints 2.4)
    # substituting back into Eq. 14 (C_M of Eq. 13 = 5/14 L), independently of Eq. 14'
    assert _eq13(25.0, 3.5, 2.5, 0.4e-3, 1000.0, lp) == pytest.approx(5000.0 / 14.0, rel=1e-12)
    # Eq. 14' as printed has one negative and one positive root; ours is the positive one
    lam, L, mb, mc, Mp = 0.4e-3, 1000.0, 3.5, 2.5, 25.0 + 5.0 + 3.5
    roots = np.roots([lam / 2, mb - 5 / 14 * lam * L, L * (-5 / 14 * Mp + mc - lam / 7 * L)])
    assert sorted(roots)[0] < 0 and sorted(roots)[1] == pytest.approx(lp, rel=1e-12)


def test_optimized_eq14p_variant_balances_c_m_on_c_ed():
    e = TetherSystem.optimized("eq14p")
    assert e.c_m_m == pytest.approx(e.c_ed_short_m, rel=1e-12)
    # and the general C_M equals Eq. 13 written out
    assert e.c_m_m == pytest.approx(_eq13(25.0, 3.5, e.strand_mass, 0.4e-3, 1000.0,
                                          e.total_length_m), rel=1e-14)


def _discretised(system, n=200_000):
    """Centre of mass and J of the system with the tether cut into n point masses."""
    L, lp = system.copper_length_m, system.total_length_m
    x_cu = (np.arange(n) + 0.5) * L / n
    m_cu = np.full(n, system.copper_mass_kg / n)
    xs = [np.array([0.0, lp]), x_cu]
    ms = [np.array([system.m_spacecraft_kg, system.m_ballast_kg]), m_cu]
    if lp > L:
        xs.append(L + (np.arange(n) + 0.5) * (lp - L) / n)
        ms.append(np.full(n, system.kevlar_mass_kg / n))
    x = np.concatenate(xs)
    m = np.concatenate(ms)
    cm = np.sum(m * x) / np.sum(m)
    return cm, np.sum(m * (x - cm) ** 2)


@pytest.mark.parametrize("system", [TetherSystem.basic(), TetherSystem.optimized(),
                                    TetherSystem.optimized("eq14p")])
def test_c_m_and_inertia_against_discretised_tether(system):
    cm, j = _discretised(system)
    # midpoint rule: exact for the centroid of a uniform segment; its second moment is short by
    # m h^2/12 per element -> relative 1/(12 n^2) ~ 2e-12; 1e-9 covers it.
    assert system.c_m_m == pytest.approx(cm, rel=1e-12)
    assert system.inertia_kg_m2 == pytest.approx(j, rel=1e-9)


def test_inertia_massless_tether_limit():
    s = TetherSystem(copper_density_kg_m3=1e-12, kevlar_length_m=500.0,
                     kevlar_linear_density_kg_m=0.0)
    m_red = 25.0 * 3.5 / 28.5
    assert s.inertia_kg_m2 == pytest.approx(m_red * 1500.0 ** 2, rel=1e-9)


def test_eq12_basic_configuration_130_days():
    # notes sec. 3: M = 31 kg, L = 1 km, I = 65 mA, i = 65 deg, 650 -> 200 km: ~130 days
    # (paper: "about four months"). Paper's R_E = 6378 km.
    d = design.deorbit_days_eq12(31.0, 1000.0, 0.065, math.radians(65.0), 7028e3, 6578e3)
    assert d == pytest.approx(130.0, abs=1.0)


def _dipole_b(r_vec, b0=design.B0_DIPOLE_T):
    """Axial dipole, moment along -z (Earth): B = B0 (R/r)^3 [3 (m.r) r - m]."""
    r = np.linalg.norm(r_vec)
    rh = r_vec / r
    m = np.array([0.0, 0.0, -1.0])
    return b0 * (R_EARTH_M / r) ** 3 * (3 * np.dot(m, rh) * rh - m)


def test_eq12_coefficient_from_the_dipole_model():
    inc = math.radians(65.0)
    a1, a2 = R_EARTH_M + 650e3, R_EARTH_M + 200e3
    h_hat = np.array([0.0, -math.sin(inc), math.cos(inc)])   # orbit normal, RAAN = 0
    # 1) the field normal to the orbit plane is B0 (R/a)^3 cos i all around the orbit
    for u in np.linspace(0, 2 * math.pi, 13):
        r_hat = np.array([math.cos(u), math.sin(u) * math.cos(inc), math.sin(u) * math.sin(inc)])
        assert abs(np.dot(r_hat, h_hat)) < 1e-15
        bh = np.dot(_dipole_b(a1 * r_hat), h_hat)
        assert bh == pytest.approx(design.B0_DIPOLE_T * (R_EARTH_M / a1) ** 3 * math.cos(inc),
                                   rel=1e-12)
    # 2) integrate da/dt = -2 a^2 F v / (mu M), F = I L B_h, from a1 to a2 (solve_ivp)
    M, L, I = 31.0, 1000.0, 0.065

    def dadt(t, y):
        a = y[0]
        bh = design.B0_DIPOLE_T * (R_EARTH_M / a) ** 3 * math.cos(inc)
        return [-2 * a * a * I * L * bh * math.sqrt(MU_EARTH_M3_S2 / a) / (MU_EARTH_M3_S2 * M)]

    hit = lambda t, y: y[0] - a2  # noqa: E731
    hit.terminal = True
    sol = solve_ivp(dadt, (0, 1e9), [a1], events=hit, rtol=1e-11, atol=1e-3)
    t_days = sol.t_events[0][0] / 86400.0
    coeff = design.eq12_coefficient_dipole()
    assert design.deorbit_days_eq12(M, L, I, inc, a1, a2, coeff=coeff) == pytest.approx(
        t_days, rel=1e-6)   # solve_ivp's event location limits it to ~1e-7 (observed)
    # 3) the number: ~5.25e-10 (notes, 3 digits) vs the paper's rounded 5e-10
    assert coeff == pytest.approx(5.25e-10, rel=0.005)


def test_eq12_rejects_nonsense():
    with pytest.raises(ValueError, match="I > 0"):
        design.deorbit_days_eq12(31.0, 1000.0, 0.0, 1.0, 7e6, 6.6e6)
    with pytest.raises(ValueError):
        design.deorbit_days_eq12(31.0, 1000.0, 0.065, math.radians(90.0), 7e6, 6.6e6)


def test_bad_systems_raise_clear_errors():
    with pytest.raises(ValueError, match="m_ballast_kg"):
        TetherSystem(m_ballast_kg=-1.0)
    with pytest.raises(ValueError, match="n_strands"):
        TetherSystem(n_strands=0)
    with pytest.raises(ValueError, match="kevlar"):
        TetherSystem.optimized("wool")
    with pytest.raises(ValueError, match="shorter than the copper"):
        design.kevlar_length_eq14p(25.0, 30.0, 0.4e-3, 2.5, 1000.0)


def test_system_current_uses_strands():
    o = TetherSystem.optimized()
    b = TetherSystem.basic()
    assert o.current(0.06, 5e11)[1] == pytest.approx(2 * b.current(0.06, 5e11)[1], rel=1e-15)


def test_design_cli_json(capsys, tmp_path):
    from bench.cli import main

    png = tmp_path / "oml.png"
    assert main(["design", "--json", "--plot", str(png)]) == 0
    assert png.stat().st_size > 10_000
    out = json.loads(capsys.readouterr().out)
    for key in ("total_length_km", "kevlar_length_km", "copper_mass_kg", "c_m_over_L",
                "c_ed_over_L", "eq12_deorbit_days_basic", "l", "L_star_km", "I_star_a",
                "I_m_short_a", "I_m_exact_a", "F_ED_exact_mN"):
        assert key in out
    assert out["total_length_km"] == pytest.approx(2.4)
    assert out["realistic_ne"]["n_e_m3"] == 4e10
    assert out["realistic_ne"]["I_m_exact_a"] < out["paper_ne"]["I_m_exact_a"]


def test_design_cli_bad_input(capsys):
    from bench.cli import main

    assert main(["design", "--ne-m3", "-1"]) == 2
    assert "error: --ne-m3 must be > 0" in capsys.readouterr().err


@pytest.mark.parametrize("n", [1, 2, 3])
@pytest.mark.parametrize("target", [None, 0.36, 0.40])
def test_balanced_length_puts_c_m_on_the_target(n, target):
    # generalised Eq. 14' (any strand count, any C_ED target): substituting the root back as
    # the Kevlar length must give C_M = target (the general C_M is itself checked above
    # against Eq. 13 and a discretised tether).
    from dataclasses import replace

    s = TetherSystem(n_strands=n)
    c_ed = None if target is None else target * s.copper_length_m
    lp = s.balanced_total_length_m(c_ed)
    b = replace(s, kevlar_length_m=lp - s.copper_length_m)
    want = (5.0 / 14.0 if target is None else target) * s.copper_length_m
    assert b.c_m_m == pytest.approx(want, rel=1e-12)
