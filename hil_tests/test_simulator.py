"""The coupled plant (bench.plant.simulator): step convergence, power balance, guards, hooks.

The ionosphere is the ``constant`` model here (no PyIRI grid needed): the tests exercise the
coupling, not the environment models, which have their own tests.
"""
from __future__ import annotations

import math
import time

import numpy as np
import pytest

from bench.errors import BenchError
from bench.perf.figures import per_call_s
from bench.plant import constants as C
from bench.plant import simulator as S
from bench.plant.libration import r_ts
from bench.plant.orbit import potential_j_kg
from bench.wire_format import sensor_config


@pytest.fixture(scope="module")
def env():
    return S.Environment.build(ionosphere="constant", ne_m3=5e11)


def test_deorbit_step_halving_converges(env):
    # Half a day with the paper's n_e = 5e11 (I_m ≈ 0.17 A, 12 km of decay) and a libration
    # of a few degrees; the decimated series (every 60 s) at dt = 20, 10, 5 s against 2.5 s.
    init = S.InitialState(alpha_rad=0.05, beta_rad=0.1)
    series = {dt: S.run_deorbit(environment=env, initial=init, dt_s=dt, max_days=0.5).series
              for dt in (20.0, 10.0, 5.0, 2.5)}
    ref = series[2.5]
    err = {}
    for dt in (20.0, 10.0, 5.0):
        s = series[dt]
        n = min(len(s["t_s"]), len(ref["t_s"]))
        np.testing.assert_array_equal(s["t_s"][:n], ref["t_s"][:n])
        err[dt] = (np.abs(s["alt_m"][:n] - ref["alt_m"][:n]).max(),
                   np.abs(s["beta_rad"][:n] - ref["beta_rad"][:n]).max())
    decay_m = ref["alt_m"][0] - ref["alt_m"][-1]
    assert decay_m > 5e3                                    # the ED drag really acts
    # The current is held over a step, so the scheme is first order in dt for the ED part:
    # the error must shrink at least ~linearly on halving (ratio > 1.6 allows for the
    # reference's own error) ...
    assert err[20.0][0] > 1.6 * err[10.0][0] and err[10.0][0] > 1.6 * err[5.0][0]
    assert err[20.0][1] > 1.6 * err[10.0][1]
    # ... and at the default 20 s it is far below what matters: < 1e-3 of the decay in
    # altitude (measured 2.5 m of 12.5 km) and < 1e-4 rad (0.006°) in β (measured 8e-6 rad).
    assert err[20.0][0] < 1e-3 * decay_m
    assert err[20.0][1] < 1e-4


def test_orbital_energy_change_equals_ed_work(env):
    # Independent balance: d/dt (v²/2 + U_J2) = F_ED · v / M. The work is integrated with the
    # trapezoidal rule from truth() at 10 s samples over one orbit.
    plant = S.Plant(environment=env, max_substep_s=10.0)
    m = plant.system.mass_kg

    def energy():
        y = plant.y
        return 0.5 * float(y[3:6] @ y[3:6]) + potential_j_kg(y[0:3], True)

    e0 = energy()
    work = 0.0
    tr = plant.truth()
    p_prev = np.dot(tr["f_ed_n"], tr["v_eci_m_s"]) / m
    for _ in range(580):
        plant.step(10.0)
        tr = plant.truth()
        p_now = np.dot(tr["f_ed_n"], tr["v_eci_m_s"]) / m
        work += 0.5 * (p_prev + p_now) * 10.0
        p_prev = p_now
    de = energy() - e0
    assert work < 0 and de < 0                         # a drag
    # RK4 energy error without ED at 10 s is ~1e-9 relative of E (2.9e7 J/kg) ≈ 0.03 J/kg;
    # the trapezoid on a smooth power and the held current (current from the step start,
    # field per stage) differ at first order in dt: measured 1.1e-4 of the work (−974 J/kg
    # here); tolerance 1e-3, which still fails for any missing factor in F/M or a lost stage.
    assert de == pytest.approx(work, rel=1e-3)


def test_em_sign_and_force_consistency(env):
    plant = S.Plant(environment=env)
    for _ in range(40):
        plant.step(60.0)
        tr = plant.truth()
        r = np.array(tr["r_eci_m"])
        v_rel = np.array(tr["v_eci_m_s"]) - np.cross([0, 0, C.OMEGA_EARTH_RAD_S], r)
        f = np.array(tr["f_ed_n"])
        # F = I_m L u × B, E_m = (v_rel × B)·u  →  F · v_rel = −I_m L E_m exactly
        assert np.dot(f, v_rel) == pytest.approx(-tr["i_mean_a"] * 1000.0 * tr["e_m_v_m"],
                                                 rel=1e-9, abs=1e-15)
        if tr["e_m_v_m"] <= 0:
            assert tr["current_a"] == 0.0 and tr["i_mean_a"] == 0.0
        else:
            assert tr["current_a"] > tr["i_mean_a"] > 0      # I(0) is the maximum of I(x)


def test_open_switch_and_flipped_tether_carry_no_current(env):
    plant = S.Plant(environment=env)
    assert plant.truth()["current_a"] > 0
    plant.set_switch(False)
    plant.step(1.0)
    tr = plant.truth()
    assert tr["current_a"] == 0.0 and np.all(np.array(tr["f_ed_n"]) == 0.0)
    assert plant.measure()["current_a"] <= 2 * 0.05e-3     # ammeter noise + LSB only
    # a tether pointing down (α = 180°): the cathode is at the top end, E_m < 0 → no current
    down = S.Plant(environment=env, initial=S.InitialState(alpha_rad=math.pi))
    tr = down.truth()
    assert tr["e_m_v_m"] < 0 and tr["current_a"] == 0.0


def test_substeps_equal_repeated_unit_steps(env):
    a = S.Plant(environment=env)
    b = S.Plant(environment=env)
    a.step(10.0)
    for _ in range(10):
        b.step(1.0)
    np.testing.assert_allclose(a.y, b.y, rtol=1e-13, atol=1e-9)


def test_measure_is_the_field_at_the_spacecraft_in_both_frames(env):
    from bench.plant.sensors import SensorConfig
    plant = S.Plant(environment=env, initial=S.InitialState(alpha_rad=0.2, beta_rad=-0.3),
                    sensors=SensorConfig(tam_sigma_nt=0.0))
    plant.step(100.0)
    tr, m = plant.truth(), plant.measure()
    sc = np.array(m["tam_sc_nt"])
    # the TAMs sit C_M ≈ 350 m below the CoM: the field differs by ~ 3|B| C_M / r ≈ 6 nT
    assert np.abs(sc - np.array(tr["b_orb_nt"])).max() < 20.0
    # the tether TAM reads R^TS b_sc to within the 2-nT quantisation of each (≤ 1 nT each
    # axis before rotation → ≤ √3 nT after)
    tet = r_ts(tr["alpha_rad"], tr["beta_rad"]) @ sc
    assert np.abs(np.array(m["tam_tet_nt"]) - tet).max() <= 1.0 + math.sqrt(3) + 1e-9
    assert m["deployed_length_m"] == pytest.approx(2400.0)
    assert set(m) == {"tam_sc_nt", "tam_tet_nt", "tam_sc_status", "tam_tet_status",
                      "current_a", "deployed_length_m", "cathode_status"}


def test_truth_has_the_contract_keys(env):
    tr = S.Plant(environment=env).truth()
    for k in ("t_s", "alt_m", "alpha_rad", "beta_rad", "alpha_rate_rad_s", "beta_rate_rad_s",
              "v_tilde", "current_a", "i_mean_a", "e_m_v_m", "n_e_m3", "b_orb_nt", "f_ed_n",
              "r_eci_m", "v_eci_m_s", "u_eci", "lat_deg", "lon_deg", "switch_closed",
              "d_ed_m"):
        assert k in tr
    assert tr["alt_m"] == pytest.approx(650e3, abs=1e-6)
    assert tr["v_tilde"] == pytest.approx(0.0, abs=1e-20)
    # the optimized system is nearly balanced: d_ED = C_ED − C_M is a few metres (Sec. II)
    assert abs(tr["d_ed_m"]) < 30.0


def test_step_cost_well_under_a_millisecond(env):
    plant = S.Plant(environment=env)
    plant.step(1.0)
    per_step_s = per_call_s(lambda: plant.step(1.0), 500)
    # measured ~40 µs (bench/perf/deorbit_speed.py prints it); 1 ms ± nothing is the
    # requirement of the 1 Hz loop at 1000x real time, a 25x margin for a loaded machine
    assert per_step_s < 1e-3


def test_bad_inputs_are_clear_errors(env):
    plant = S.Plant(environment=env)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(BenchError, match="dt_s"):
            plant.step(bad)
    with pytest.raises(BenchError, match="beta"):
        S.Plant(environment=env, initial=S.InitialState(beta_rad=math.pi / 2))
    with pytest.raises(BenchError, match="strands"):
        S.SystemParams.from_system(None, n_strands=0)
    with pytest.raises(BenchError, match="end altitude"):
        S.run_deorbit(environment=env, alt_end_m=700e3)
    with pytest.raises(BenchError, match="ionosphere"):
        S.Environment.build(ionosphere="chapman")


class _OpenEveryOtherMinute:
    """Trivial test controller: closed for 60 s, open for 60 s; records what it was given."""

    def __init__(self):
        self.calls = []

    def step(self, t_s, tam_sc_nt, tam_tet_nt, current_a, *_status):
        self.calls.append((t_s, np.array(tam_sc_nt), np.array(tam_tet_nt), current_a))
        return int(t_s // 60) % 2 == 0


def test_controller_hook(env):
    ctl = _OpenEveryOtherMinute()
    res = S.run_deorbit(environment=env, controller=ctl, max_days=600 / 86400.0,
                        decimate_s=10.0, sensors=sensor_config())
    assert len(ctl.calls) == 600                       # once per 1 s step
    ts = np.array([c[0] for c in ctl.calls])
    np.testing.assert_allclose(np.diff(ts), 1.0)
    for _, sc, tet, _ in ctl.calls[:5]:
        assert sc.shape == (3,) and tet.shape == (3,)
        assert np.all(np.abs(sc / 2.0 - np.round(sc / 2.0)) < 1e-9)   # 2-nT protocol LSB
    sw = res.series["switch_closed"]
    cur = res.series["current_a"]
    t = res.series["t_s"]
    assert np.all(cur[sw == 0.0] == 0.0)               # open → no current
    assert np.all(cur[(sw == 1.0) & (res.series["e_m_v_m"] > 0)] > 0)
    assert set(np.unique(sw)) == {0.0, 1.0}
    np.testing.assert_array_equal(sw, ((t // 60) % 2 == 0).astype(float))


def test_reduced_deorbit_end_to_end(env):
    # 650 → 630 km with n_e 10x the paper's (1-2 orbits would be too short for the one-orbit
    # stop rule; this is ~ a third of a day): the pipeline, the stop rule and the summary.
    fast = S.Environment.build(ionosphere="constant", ne_m3=5e12)
    res = S.run_deorbit(environment=fast, alt_end_m=630e3, clock=time.perf_counter)
    s = res.summary
    assert s["reached"]
    # stop rule: the one-orbit mean crossed 630 km between the last two block mid-times
    assert 0 < s["deorbit_days"] <= s["simulated_days"]
    t, alt = res.series["t_s"], res.series["alt_m"]
    t_orb = 2 * math.pi * math.sqrt((C.R_EARTH_M + 630e3) ** 3 / C.MU_EARTH_M3_S2)
    last = t > t[-1] - t_orb
    prev = (t > t[-1] - 2 * t_orb) & ~last
    # these windows match the stop rule's blocks to within the 60-s sampling: ≤ 60 s of a
    # ~6 km/orbit decay and of the J2 ripple → ≲ 0.2 km; 0.5 km tolerance
    assert alt[last].mean() <= 630e3 + 500.0
    assert alt[prev].mean() > 630e3 - 500.0
    assert 0 <= s["fraction_em_nonpositive"] < 0.5     # ~4 % over a full deorbit
    assert s["mean_cathode_current_ma"] > s["mean_current_ma"] > 0
    assert s["max_abs_beta_deg"] < 90
    for k in ("deorbit_days", "max_abs_alpha_deg", "max_abs_beta_deg", "mean_current_ma",
              "wall_s", "sim_real_ratio", "harmonic_mean_current_ma",
              "eq12_days_with_harmonic_current", "inclination_drift_deg",
              "fraction_em_nonpositive"):
        assert k in s and s[k] is not None and np.isfinite(s[k])


class _AlwaysClosed:
    def step(self, t_s, tam_sc_nt, tam_tet_nt, current_a, *_status):
        return True


def test_always_closed_controller_reproduces_the_compiled_passive_loop(env):
    # The Python hook path (Plant at 1 s) and the njit passive loop at dt = 1 s do the same
    # arithmetic; they may differ only by compiler reordering (~1e-12 relative).
    kw = dict(environment=env, max_days=1200 / 86400.0, decimate_s=10.0)
    a = S.run_deorbit(controller=_AlwaysClosed(), **kw).series
    b = S.run_deorbit(dt_s=1.0, **kw).series
    assert len(a["t_s"]) == len(b["t_s"]) == 120
    for k in ("t_s", "alt_m", "alpha_rad", "beta_rad", "current_a", "e_m_v_m"):
        np.testing.assert_allclose(a[k], b[k], rtol=1e-9, atol=1e-12, err_msg=k)


def test_tumbling_is_flagged():
    # A Ṽ above 3 from the start (α = 90°, in the horizontal plane, with a rate) must be
    # reported as a tumble at t = 0, and a spin of 20 ω0 is not resolved by 20-s steps.
    env = S.Environment.build(ionosphere="constant", ne_m3=5e11)
    w0 = math.sqrt(C.MU_EARTH_M3_S2 / (C.R_EARTH_M + 650e3) ** 3)
    init = S.InitialState(alpha_rad=math.pi / 2, alpha_rate_rad_s=20 * w0)
    s = S.run_deorbit(environment=env, initial=init, max_days=0.05).summary
    assert s["tumble_day"] == 0.0
    assert s["max_v_tilde"] > 3
    assert s["step_resolves_libration"] is False
    quiet = S.run_deorbit(environment=env, max_days=0.05).summary
    assert quiet["tumble_day"] is None and quiet["step_resolves_libration"] is True
