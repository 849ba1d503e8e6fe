"""The run summary (bench.loop.results.summary): statistics against numpy, the energy semi-major axis
against the plant's own potential and the vis-viva closed form, frame accounting."""
import math

import numpy as np
import pytest

from bench.loop.results import summary as sm
from bench.plant.constants import MU_EARTH_M3_S2


def test_percentiles_match_numpy_within_hdr_resolution():
    rng = np.random.default_rng(3)
    ns = rng.lognormal(mean=np.log(2e6), sigma=0.6, size=5000).astype(np.int64)
    p = sm.percentiles_ms(ns)
    # HDR histogram with 3 significant digits on µs values: relative error <= 0.1 % (+1 µs).
    for q, key in ((50, "p50"), (99, "p99")):
        ref = np.percentile(ns, q) / 1e6
        assert abs(p[key] - ref) <= 1e-3 * ref + 2e-3, (key, p[key], ref)
    assert p["max"] == pytest.approx(ns.max() / 1e6) and p["n"] == 5000
    assert sm.percentiles_ms([])["p50"] is None


def test_estimate_errors_wrap_and_skip():
    t = np.arange(400.0)
    truth = np.full(400, math.pi - 0.005)
    est = truth + 0.01  # crosses +pi: the wrapped error is +0.01 rad, not -2 pi + 0.01
    est = (est + math.pi) % (2 * math.pi) - math.pi
    rate_true = np.zeros(400)
    rate_est = np.where(t < 100, 1.0, 1e-3 + 1e-4 * np.sin(t))  # transient in the first 100 s
    e = sm.estimate_errors({"t_s": t, "alpha_rad": truth, "est_alpha_rad": est,
                            "alpha_rate_rad_s": rate_true, "est_alpha_rate_rad_s": rate_est})
    assert e["alpha"]["mean"] == pytest.approx(math.degrees(0.01), rel=1e-9)
    assert e["alpha"]["sigma"] < 1e-9 and e["alpha"]["n"] == 300
    assert e["alpha_rate"]["mean"] == pytest.approx(math.degrees(1e-3), rel=0.02)
    assert e["beta"]["mean"] is None and e["beta"]["n"] == 0


def test_energy_sma_equals_plant_potential_and_vis_viva():
    from bench.plant.orbit import potential_j_kg
    r = np.array([6.9e6, 1.0e5, 1.5e6])
    v = np.array([-200.0, 7.3e3, 1.0e3])
    e_ref = 0.5 * v @ v + potential_j_kg(r, True)
    assert sm.energy_sma_m(r, v) == pytest.approx(-MU_EARTH_M3_S2 / (2 * e_ref), rel=1e-12)
    # Without J2 this is vis-viva: a = 1 / (2/r - v^2/mu); J2 changes it by < 0.2 % at LEO.
    a_vv = 1.0 / (2.0 / np.linalg.norm(r) - v @ v / MU_EARTH_M3_S2)
    assert abs(sm.energy_sma_m(r, v) - a_vv) < 2e-3 * a_vv


def test_frame_table_sources():
    plant = {"sent": {"TAM_SC": 10, "TAM_TETHER": 9, "EDT_HK": 10, "SIM_TIME": 10},
             "receiver": {"accepted": {"EDT_SWITCH_CMD": 10, "FSW_HEALTH": 9},
                          "rejects_by_frame": {"FSW_HEALTH": {"bad_crc": 1}}}}
    fsw = {"cycles": 10, "send_errors": 0,
           "receiver": {"accepted": {"TAM_SC": 8, "TAM_TETHER": 9},
                        "rejects_by_frame": {"TAM_SC": {"bad_crc": 2}}}}
    rec = {"accepted": {"TAM_SC": 8, "EDT_SWITCH_CMD": 10}, "rejects_by_frame": {}}
    t = sm.frame_table(plant, fsw, rec)
    assert t["TAM_SC"] == {"sent": 10, "received": 8, "rejected": 2, "recorded": 8,
                           "by": "edt-fsw"}
    assert t["FSW_HEALTH"]["received"] == 9 and t["FSW_HEALTH"]["rejected"] == 1
    assert t["EDT_SWITCH_CMD"]["sent"] == 10
    t2 = sm.frame_table(plant, None, rec)  # no FSW stats: the recorder's counts stand in
    assert t2["TAM_SC"]["by"] == "recorder" and t2["EDT_SWITCH_CMD"]["sent"] is None
