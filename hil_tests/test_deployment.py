"""Sec. III passive deployment (bench.plant.deployment): CW invariants, momentum, and the
quasi-steady closed form that the paper's inputs must follow.

The paper claims 105-135 min and a final rate < 0.5 m/s; this model gives 154-182 min and
0.56-0.57 m/s. docs/physics_electrodynamics.md explains why (the two claims are inconsistent
with friction proportional to the rate balancing a gravity gradient proportional to the
length); the tests assert the physics the model must obey, not the paper's numbers.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from bench.plant import deployment as dep

M_S, M_B = 25.0, 3.5
W0 = dep.mean_motion_rad_s(300e3)


@pytest.fixture(scope="module")
def paper_runs():
    return {v0: dep.simulate_deployment(v0) for v0 in dep.PAPER_V0_M_S}


def test_mean_motion_300_km():
    # sqrt(mu / a^3) at a = 6678.137 km: 1.1569e-3 rad/s (period 90.5 min)
    assert 2 * math.pi / W0 / 60 == pytest.approx(90.52, abs=0.01)


def test_jacobi_integral_conserved_without_friction():
    # friction off, short tether: both masses fly free CW arcs, the Jacobi integral of each is
    # constant. RK4 at 0.5 s over ~100 s with w0 dt ~ 6e-4: error ~1e-13 relative; the last
    # record is linearly interpolated inside a step, so it is excluded.
    r = dep.simulate_deployment(2.0, friction_kg_s=0.0, length_m=200.0, dt_s=0.5,
                                record_every_s=0.5)
    e = dep.jacobi_energy_j(r.states[:-1], M_S, M_B, W0)
    assert np.max(np.abs(e - e[0])) / abs(e[0]) < 1e-10
    assert r.deployed and r.deploy_time_s == pytest.approx(100.0, rel=0.01)  # ~ L / v0


def test_jacobi_integral_changes_by_the_friction_work(paper_runs):
    # dE_J/dt = -T rho' (the only non-conservative force is the spool friction). The friction
    # switches on at d_t = 100 m inside an RK4 step: an O(dt) local error there. Observed
    # |E_J + W - E_J(0)| ~ 2e-6 J against W ~ 40 J; bound 1e-6 W.
    r = paper_runs[2.0]
    e = dep.jacobi_energy_j(r.states[:-1], M_S, M_B, W0)
    work = r.states[:-1, 8]
    assert work[-1] > 10.0
    assert np.max(np.abs(e + work - e[0])) < 1e-6 * work[-1]


def test_centre_of_mass_stays_at_the_origin(paper_runs):
    # internal forces only: m_s r_s + m_b r_b and the total momentum stay zero (round-off of
    # positions ~1e3 m x 1e-16 x steps ~ 1e-9 m).
    for r in paper_runs.values():
        s = r.states
        com = (M_S * s[:, 0:2] + M_B * s[:, 2:4]) / (M_S + M_B)
        mom = M_S * s[:, 4:6] + M_B * s[:, 6:8]
        assert np.max(np.abs(com)) < 1e-7
        assert np.max(np.abs(mom)) < 1e-10


def _quasi_steady():
    """Closed form of the friction-limited phase (derived in docs/physics_electrodynamics.md).

    With the tether at a steady in-plane angle alpha and d_t = d exp(gamma t):
    radial balance  m_red gamma^2 d + c gamma d = 3 w0^2 m_red d cos^2(alpha)
    angular balance 2 gamma w0 + 3 w0^2 sin(alpha) cos(alpha) = 0.
    """
    m_red = M_S * M_B / (M_S + M_B)
    c = dep.FRICTION_KG_S
    g = 3 * W0 ** 2 * m_red / c
    alpha = 0.0
    for _ in range(100):
        alpha = 0.5 * math.asin(-4 * g / (3 * W0))
        g = 3 * W0 ** 2 * m_red * math.cos(alpha) ** 2 / (c * (1 + g * m_red / c))
    return g, alpha


def test_final_rate_follows_the_quasi_steady_law(paper_runs):
    gamma, alpha = _quasi_steady()
    for r in paper_runs.values():
        # the libration transient left by the ejection oscillates about the steady state with
        # ~1.5 % in rate and ~0.9 deg in angle (observed); bounds 3 % and 1.5 deg.
        assert r.final_rate_m_s == pytest.approx(gamma * 2400.0, rel=0.03)
        assert math.degrees(r.final_alpha_rad) == pytest.approx(math.degrees(alpha), abs=1.5)
    # the paper's qualitative claim: the final rate is almost independent of v0
    rates = [r.final_rate_m_s for r in paper_runs.values()]
    assert (max(rates) - min(rates)) / np.mean(rates) < 0.03


def test_late_phase_is_exponential(paper_runs):
    # from 1 km to the end the length grows as exp(gamma t): the time from 1 km to 2.4 km is
    # ln(2.4)/gamma within the same 3 % as above.
    gamma, _ = _quasi_steady()
    for r in paper_runs.values():
        k = np.searchsorted(r.length_m, 1000.0)
        t_pred = math.log(2400.0 / r.length_m[k]) / gamma
        assert r.deploy_time_s - r.t_s[k] == pytest.approx(t_pred, rel=0.03)


def test_friction_nullifies_the_ejection_velocity_and_times_order(paper_runs):
    # Sec. III: "a sudden velocity reduction ... almost nullifies the initial relative
    # velocity"; faster ejection deploys sooner. Friction time constant m_red/c = 61 s.
    times = [paper_runs[v].deploy_time_s for v in dep.PAPER_V0_M_S]
    assert all(a > b for a, b in zip(times, times[1:]))
    for v0, r in paper_runs.items():
        assert r.deployed
        assert r.min_rate_after_free_m_s < 0.05 * v0
        assert r.max_rate_m_s == pytest.approx(v0, rel=0.01)  # the free first 100 m


def test_documented_difference_from_the_paper(paper_runs):
    # docs/physics_electrodynamics.md: in the friction-limited phase d_t' = gamma d_t, so the
    # final rate is gamma L. A final rate < 0.5 m/s means 1/gamma > 80 min, and growing from
    # d_1 <= 400 m (100 m free + v0 m_red/c coasting) to 2.4 km then takes > 80 ln 6 = 143
    # min: the paper's 105-135 min and < 0.5 m/s cannot both hold. This model gives the
    # rate just above 0.5 m/s and times above that bound (154-182 min).
    for r in paper_runs.values():
        assert r.deploy_time_s / 60 > 143.0
        assert 0.5 < r.final_rate_m_s < 0.6


def _reference_deploy_time_s(v0, c=dep.FRICTION_KG_S, length=2400.0):
    """Second integrator: scipy DOP853 on the same CW equations, the tether taut throughout
    (rho' > 0 in these runs: the minimum rate is > 2 cm/s), the friction switched on by an
    event at rho = 100 m and the end found by an event at rho = L."""
    from scipy.integrate import solve_ivp

    def rhs(t, y, fric):
        xs, ys, xb, yb, vxs, vys, vxb, vyb = y
        rx, ry = xb - xs, yb - ys
        rho = math.hypot(rx, ry)
        ux, uy = rx / rho, ry / rho
        tension = fric * max(ux * (vxb - vxs) + uy * (vyb - vys), 0.0)
        w = W0
        return [vxs, vys, vxb, vyb,
                3 * w * w * xs + 2 * w * vys + tension * ux / M_S,
                -2 * w * vxs + tension * uy / M_S,
                3 * w * w * xb + 2 * w * vyb - tension * ux / M_B,
                -2 * w * vxb - tension * uy / M_B]

    def reach(target):
        ev = lambda t, y, fric: math.hypot(y[2] - y[0], y[3] - y[1]) - target  # noqa: E731
        ev.terminal = True
        return ev

    m = M_S + M_B
    y0 = [0, 0, 0, 0, -v0 * M_B / m, 0, v0 * M_S / m, 0]
    # start a hair after ejection so that rho > 0 in the RHS (free flight: exact straight
    # line along r for 1 ms, error ~ w^2 (1 ms)^2 ~ 1e-12)
    tau = 1e-3
    y0 = [y0[0] + y0[4] * tau, 0, y0[2] + y0[6] * tau, 0, y0[4], 0, y0[6], 0]
    a = solve_ivp(rhs, (tau, 1e5), y0, args=(0.0,), events=reach(dep.FREE_LENGTH_M),
                  method="DOP853", rtol=1e-11, atol=1e-9)
    b = solve_ivp(rhs, (a.t_events[0][0], 1e5), a.y_events[0][0], args=(c,),
                  events=reach(length), method="DOP853", rtol=1e-11, atol=1e-9)
    return b.t_events[0][0]


@pytest.mark.parametrize("v0", [1.5, 3.0])
def test_against_a_second_integrator(paper_runs, v0):
    # RK4 at 0.25 s with the friction switch inside a step vs DOP853 with event-located
    # switch: the step-size study below shows RK4's error is ~0.03 %; allow 0.1 %.
    assert paper_runs[v0].deploy_time_s == pytest.approx(_reference_deploy_time_s(v0),
                                                         rel=1e-3)


def test_step_size_convergence():
    a = dep.simulate_deployment(2.0, dt_s=0.25).deploy_time_s
    b = dep.simulate_deployment(2.0, dt_s=0.125).deploy_time_s
    # the friction switch makes the scheme first order near it: 0.03 % at 0.25 s (observed)
    assert a == pytest.approx(b, rel=3e-4)


@pytest.mark.parametrize("kw,match", [({"v0_m_s": -1.0}, "v0_m_s"),
                                      ({"length_m": math.nan}, "length_m"),
                                      ({"dt_s": 60.0}, "too coarse"),
                                      ({"friction_kg_s": -0.1}, "friction")])
def test_bad_input(kw, match):
    with pytest.raises(ValueError, match=match):
        dep.simulate_deployment(**kw)


def test_not_deployed_is_reported_not_raised():
    r = dep.simulate_deployment(0.5, t_max_s=600.0)
    assert not r.deployed and math.isnan(r.deploy_time_s) and r.final_length_m < 2400.0


def test_deploy_cli_json(capsys, tmp_path):
    from bench.cli import main

    png = tmp_path / "d.png"
    assert main(["deploy", "--v0", "2.0", "--json", "--plot", str(png)]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("deploy_time_min", "final_rate_m_s", "max_rate_m_s", "final_alpha_deg",
                "sweep"):
        assert key in out
    assert len(out["sweep"]) == 4 and png.stat().st_size > 10_000
