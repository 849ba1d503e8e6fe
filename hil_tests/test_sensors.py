"""Sensors (bench.plant.sensors): TAM noise statistics, quantisation, saturation, R^TS."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from bench.errors import BenchError
from bench.plant import sensors as sn
from bench.plant.libration import r_ts
from bench.wire_format import reading_format, sensor_config

N = 20000
FMT = reading_format()          # the bus frames' LSBs and ranges (protocols/edt.dbc)
BUS = {"lsb_nt": FMT.tam_lsb_nt, "range_nt": FMT.tam_range_nt}


def test_tam_noise_mean_and_sigma_within_statistical_bounds():
    rng = np.random.default_rng(42)
    b = np.array([12345.0, -23456.0, 3456.0])
    x = np.array([sn.tam_reading(b, rng, **BUS)[0] for _ in range(N)])
    err = x - b
    # mean: standard error σ/√N = 50/141 = 0.35 nT; 5σ/√N = 1.8 nT bound. Quantisation adds
    # a ±1 nT error that the 50-nT noise dithers to zero mean.
    assert np.all(np.abs(err.mean(axis=0)) < 5 * 50 / math.sqrt(N))
    # σ: quantisation adds LSB²/12 = 0.33 nT² to 2500 nT² → σ 50.003; the standard error of a
    # sample σ is σ/√(2N) = 0.25 nT; bound 5 of those.
    sd = err.std(axis=0, ddof=1)
    expected = math.sqrt(50.0 ** 2 + 2.0 ** 2 / 12)
    assert np.all(np.abs(sd - expected) < 5 * expected / math.sqrt(2 * N))
    # the three axes are independent: |correlation| < 5/√N
    c = np.corrcoef(err.T)
    assert np.abs(c[np.triu_indices(3, 1)]).max() < 5 / math.sqrt(N)


def test_bias_and_scale_error():
    rng = np.random.default_rng(3)
    b = np.array([20000.0, -10000.0, 5000.0])
    bias = (100.0, -50.0, 0.0)
    scale = (0.01, 0.0, -0.02)
    x = np.array([sn.tam_reading(b, rng, 50.0, bias, scale, **BUS)[0] for _ in range(N)])
    expected = (1 + np.array(scale)) * b + np.array(bias)
    assert np.all(np.abs(x.mean(axis=0) - expected) < 5 * 50 / math.sqrt(N))


def test_quantisation_step_is_the_protocol_lsb():
    rng = np.random.default_rng(0)
    x = np.array([sn.tam_reading([1001.3, -7.7, 0.2], rng, **BUS)[0] for _ in range(200)])
    assert np.all(np.abs(x / 2.0 - np.round(x / 2.0)) < 1e-9)    # multiples of 2 nT
    # noise-free: rounds to nearest multiple of 2 nT
    q, status = sn.tam_reading([1001.3, -7.7, 0.2], rng, sigma_nt=0.0, **BUS)
    np.testing.assert_array_equal(q, [1002.0, -8.0, 0.0])
    assert status == sn.STATUS_VALID
    assert sn.quantise(0.049e-3 * 3, 0.05e-3) == pytest.approx(0.15e-3)


def test_saturation():
    rng = np.random.default_rng(0)
    q, status = sn.tam_reading([70000.0, -10.0, -90000.0], rng, sigma_nt=0.0, **BUS)
    assert status == sn.STATUS_SATURATED
    np.testing.assert_array_equal(q, [65534.0, -10.0, -65534.0])
    q, status = sn.tam_reading([65534.0, 0.0, 0.0], rng, sigma_nt=0.0, **BUS)   # at the limit: valid
    assert status == sn.STATUS_VALID


def test_selftest_fail_flag():
    s = sn.Sensors(sensor_config(tam_tet_selftest_fail=True), np.random.default_rng(1))
    assert s.tam_sc([1.0, 2.0, 3.0])[1] == sn.STATUS_VALID
    assert s.tam_tet([1.0, 2.0, 3.0], 0.1, 0.2)[1] == sn.STATUS_SELFTEST_FAIL


def test_rts_orthonormal():
    for a, b in [(0.0, 0.0), (0.3, -0.2), (2.0, 1.3), (-3.0, -1.5)]:
        m = r_ts(a, b)
        np.testing.assert_allclose(m @ m.T, np.eye(3), atol=1e-15)
        assert np.linalg.det(m) == pytest.approx(1.0, abs=1e-15)


def test_b_tether_from_known_geometry():
    # α = 90°, β = 0: the tether lies along ϑ, so tether axis i = ϑ̂, j = −r̂, k = ĥ.
    b_orb = np.array([100.0, 200.0, 300.0])
    np.testing.assert_allclose(sn.b_tether_nt(b_orb, math.pi / 2, 0.0), [200.0, -100.0, 300.0],
                               atol=1e-12)
    # β = 90° (tether along −ĥ): i = −ĥ, j = ϑ̂, k = r̂
    np.testing.assert_allclose(sn.b_tether_nt(b_orb, 0.0, math.pi / 2), [-300.0, 200.0, 100.0],
                               atol=1e-12)
    # a vertical tether reads the orbital field unchanged
    np.testing.assert_allclose(sn.b_tether_nt(b_orb, 0.0, 0.0), b_orb, atol=0)


def test_ammeter_quantised_clipped_and_seeded():
    s1 = sn.Sensors(sensor_config(), rng=np.random.default_rng(5))
    s2 = sn.Sensors(sensor_config(), rng=np.random.default_rng(5))
    a = [s1.ammeter(0.0734) for _ in range(100)]
    assert a == [s2.ammeter(0.0734) for _ in range(100)]            # same seed, same readings
    assert all(abs(x / 0.05e-3 - round(x / 0.05e-3)) < 1e-6 for x in a)
    # σ 10 µA ≪ LSB/2 = 25 µA: readings within two LSB of the truth
    assert max(abs(x - 0.0734) for x in a) <= 2 * 0.05e-3
    assert s1.ammeter(-1.0) == 0.0
    assert s1.ammeter(10.0) == pytest.approx(3.27675)
    assert s1.cathode_status() == sn.CATHODE_NOMINAL


@pytest.mark.parametrize("kw", [{"tam_sigma_nt": -1.0},
                                {"reading": dataclasses.replace(FMT, tam_lsb_nt=0.0)},
                                {"tam_sc_bias_nt": (1.0, 2.0)},
                                {"current_sigma_a": float("nan")}])
def test_bad_config_is_a_clear_error(kw):
    with pytest.raises(BenchError, match="sensors:"):
        sn.Sensors(sn.SensorConfig(**kw))


def test_non_finite_field_is_a_clear_error():
    with pytest.raises(BenchError, match="finite"):
        sn.tam_reading([float("nan"), 0.0, 0.0], np.random.default_rng(0))


def test_reading_format_is_the_dbcs():
    # protocols/edt.dbc (the contract's table in docs/architecture.md): BX/BY/BZ int16 x 2 nT,
    # used symmetrically (+-65534 nT); CURRENT uint16 x 0.05 mA.
    assert FMT == sn.ReadingFormat(tam_lsb_nt=2.0, tam_range_nt=65534.0, current_lsb_a=0.05e-3,
                                   current_range_a=3.27675)


def test_without_a_format_the_readings_are_the_models():
    # No bus format handed in: neither quantised nor clipped (and no SATURATED status).
    s = sn.Sensors(sn.SensorConfig(tam_sigma_nt=0.0, current_sigma_a=0.0),
                   np.random.default_rng(0))
    q, status = s.tam_sc([1001.3, -7.7, 90000.0])
    np.testing.assert_array_equal(q, [1001.3, -7.7, 90000.0])
    assert status == sn.STATUS_VALID
    assert s.ammeter(0.07341) == 0.07341 and s.ammeter(5.0) == 5.0
