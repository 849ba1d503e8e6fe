"""The compiled active deorbit (bench/studies/active_deorbit.py) against the Python-hook path.

The reference is ``run_deorbit(..., controller=FswController(...))``: the Plant object stepped
from Python and ``FlightSoftware.cycle`` (the code ``edt-fsw`` runs) deciding the switch.  The
compiled loop calls the same firmware_sim functions and the same plant kernels, so with the
field evaluated at every RK4 stage (``field_per_stage=True``, the plant's own rule) the two must
agree to the last bit -- with sensor noise off and, because both draw the same
``default_rng(seed)`` stream, with noise on too.  The default (field held over the 1 s step)
is compared with stated tolerances.

Arc: 650 km, 65 deg, constant n_e = 5e11 m^-3 (no PyIRI cache needed), libration started at
alpha = 10 deg, beta = 5 deg (Vtilde ~ 0.12) with Vtilde_th = 0.01, so after the estimator's
warm-up the law opens and closes the circuit every quarter libration period.
"""
from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest

from bench.studies.active_deorbit import fsw_config, run_active_deorbit
from bench.errors import BenchError
from bench.studies.fsw_adapter import FswController
from bench.plant import simulator as S
from bench.wire_format import sensor_config

ARC_DAYS = 1.0 / 24.0            # 3600 one-second cycles
V_TH = 0.01
QUIET = sensor_config(tam_sigma_nt=0.0, current_sigma_a=0.0)  # deterministic readings (LSB kept)
SERIES = ("alt_m", "alpha_rad", "beta_rad", "alpha_rate_rad_s", "beta_rate_rad_s", "v_tilde",
          "current_a", "switch_closed")


@pytest.fixture(scope="module")
def env():
    return S.Environment.build(ionosphere="constant", ne_m3=5e11, progress=False)


@pytest.fixture(scope="module")
def init():
    return S.InitialState(alpha_rad=math.radians(10.0), beta_rad=math.radians(5.0))


@pytest.fixture(scope="module")
def python_quiet(env, init):
    ctl = FswController(step_s=0.1, v_tilde_threshold=V_TH)
    res = S.run_deorbit(None, env, init, controller=ctl, sensors=QUIET, max_days=ARC_DAYS)
    return res, ctl.summary()


def _compiled(env, init, **kw):
    kw.setdefault("config", fsw_config(step_s=0.1, v_tilde_threshold=V_TH))
    kw.setdefault("sensors", QUIET)
    return run_active_deorbit(None, env, init, max_days=ARC_DAYS, **kw)


def test_the_law_acts_on_this_arc(python_quiet):
    """Guard: the comparison below is only worth something if the switch toggles."""
    reasons = python_quiet[1]["fsw_reasons"]
    assert reasons.get("POWER_POSITIVE", 0) > 100 and reasons.get("POWER_NEGATIVE", 0) > 100
    assert np.any(np.diff(python_quiet[0].series["switch_closed"]) != 0)


def test_same_code_same_result_field_per_stage(env, init, python_quiet):
    """Same decisions cycle by cycle (counts per reason) and the same trajectory, exactly."""
    py, py_sum = python_quiet
    c = _compiled(env, init, field_per_stage=True)
    assert c.summary["fsw_reasons"] == py_sum["fsw_reasons"]
    assert c.summary["switch_open_fraction"] == py_sum["switch_open_fraction"]
    assert c.summary["fsw_filter_resets"] == py_sum["fsw_filter_resets"]
    for k in SERIES:
        # the same compiled functions on the same inputs: equal to the last bit (measured 0)
        np.testing.assert_array_equal(c.series[k], py.series[k], err_msg=k)


def test_same_noise_stream_with_noise_on(env, init):
    """50 nT TAM noise, seed 3: both engines draw default_rng(3) in the same order."""
    days = 1200.0 / 86400.0
    ctl = FswController(step_s=0.1, v_tilde_threshold=V_TH)
    py = S.run_deorbit(None, env, init, controller=ctl, sensors=sensor_config(), seed=3,
                       max_days=days)
    c = run_active_deorbit(None, env, init, fsw_config(step_s=0.1, v_tilde_threshold=V_TH),
                           seed=3, max_days=days, field_per_stage=True)
    assert c.summary["fsw_reasons"] == ctl.summary()["fsw_reasons"]
    np.testing.assert_array_equal(c.series["alpha_rad"], py.series["alpha_rad"])
    other = run_active_deorbit(None, env, init, fsw_config(step_s=0.1, v_tilde_threshold=V_TH),
                               seed=4, max_days=days, field_per_stage=True)
    # a different seed gives different estimates (the noise really enters the EKF)
    assert not np.array_equal(other.series["v_tilde_est"], c.series["v_tilde_est"])


def test_field_held_over_the_step(env, init, python_quiet):
    """Default engine: B evaluated once per 1 s step for the dynamics.

    Measured on this 1 h arc (3600 cycles, quiet sensors): altitude 4 mm, angles 2e-7 rad,
    the same reason in every cycle.  Bounds: angles 1e-5 rad (50x below the EKF's ~5e-4 rad
    1-sigma angle error, so no decision can hinge on it except at a power zero crossing),
    altitude 1 m (the held field changes the ED force by <= 0.3 %, ~7e-7 m/s^2; even as a
    secular error over 1 h that is <= 5 m, and it alternates around the orbit), decisions:
    <= 1 % of the cycles and of the 60 s switch samples differ (a toggle moves by a step where
    the estimated power crosses zero).
    """
    py, py_sum = python_quiet
    c = _compiled(env, init)
    s = c.summary
    n = s["fsw_cycles"]
    assert n == py_sum["fsw_cycles"]
    for name in set(s["fsw_reasons"]) | set(py_sum["fsw_reasons"]):
        assert abs(s["fsw_reasons"].get(name, 0) - py_sum["fsw_reasons"].get(name, 0)) <= 0.01 * n
    assert abs(s["switch_open_fraction"] - py_sum["switch_open_fraction"]) <= 0.01
    assert np.mean(c.series["switch_closed"] != py.series["switch_closed"]) <= 0.01
    assert np.max(np.abs(c.series["alt_m"] - py.series["alt_m"])) < 1.0
    for k in ("alpha_rad", "beta_rad"):
        assert np.max(np.abs(c.series[k] - py.series[k])) < 1e-5, k


@pytest.mark.parametrize("field_per_stage", [True, False])
def test_passive_mode_reproduces_the_passive_run(env, init, field_per_stage):
    """FSW mode ``passive`` (always closed) against the passive ``run_deorbit`` at dt = 1 s:
    exact with the field per stage; with the field held, the bounds of the test above."""
    pas = S.run_deorbit(None, env, init, dt_s=1.0, max_days=ARC_DAYS)
    c = _compiled(env, init, config=fsw_config(mode="passive"), field_per_stage=field_per_stage)
    assert c.summary["switch_open_fraction"] == 0.0
    assert c.summary["fsw_reasons"] == {"MODE": c.summary["fsw_cycles"]}
    for k in ("alt_m", "alpha_rad", "beta_rad", "v_tilde", "current_a"):
        if field_per_stage:
            np.testing.assert_array_equal(c.series[k], pas.series[k], err_msg=k)
    if not field_per_stage:
        assert np.max(np.abs(c.series["alt_m"] - pas.series["alt_m"])) < 1.0
        assert np.max(np.abs(c.series["beta_rad"] - pas.series["beta_rad"])) < 1e-5
    for k in ("max_abs_alpha_deg", "max_abs_beta_deg", "mean_current_ma"):
        # the passive loop tracks the same per-step maxima; held field: 1e-5 relative
        # (angles 1e-5 rad of ~0.17 rad -> < 1e-4 relative; current follows E_m ~ B)
        assert c.summary[k] == pytest.approx(pas.summary[k], rel=0 if field_per_stage else 1e-4)


def test_bad_input_is_a_bench_error(env, init):
    with pytest.raises(BenchError, match="mode"):
        fsw_config(mode="auto")
    with pytest.raises(BenchError, match="end altitude"):
        run_active_deorbit(None, env, init, alt_end_m=700e3, max_days=0.01)
    with pytest.raises(BenchError, match="max_days"):
        run_active_deorbit(None, env, init, max_days=float("nan"))


def test_a_failed_tam_is_missing_in_both_engines(env, init):
    """An injected tether-TAM self-test failure: its STATUS is not VALID, so the FSW's step
    never updates -- ACQUIRING for the first silent_cycles - 1 cycles, then WATCHDOG (TAM
    missing) -- in the compiled engine exactly as in the Python-hook one."""
    sens = sensor_config(tam_tet_selftest_fail=True)
    days = 60 / 86400
    ctl = FswController(step_s=0.1, v_tilde_threshold=V_TH)
    S.run_deorbit(None, env, init, controller=ctl, sensors=sens, max_days=days)
    c = run_active_deorbit(None, env, init, fsw_config(step_s=0.1, v_tilde_threshold=V_TH),
                           sensors=sens, max_days=days)
    n_silent = fsw_config().silent_cycles
    expected = {"ACQUIRING": n_silent - 1, "WATCHDOG": 60 - (n_silent - 1)}
    assert ctl.summary()["fsw_reasons"] == expected
    assert c.summary["fsw_reasons"] == expected


def test_cli_json_keys(capsys):
    from bench.commands import deorbit

    ap = argparse.ArgumentParser()
    deorbit.add_arguments(ap)
    args = ap.parse_args(["--control", "active", "--ionosphere", "constant", "--max-days",
                          "0.01", "--v-tilde-threshold", "0.01", "--json", "--no-progress"])
    rc = deorbit.run(args)
    out = json.loads(capsys.readouterr().out)
    assert rc == 1                                   # 0.01 day does not reach 200 km
    for k in ("deorbit_days", "max_abs_alpha_deg", "max_abs_beta_deg", "switch_open_fraction",
              "fsw_reasons", "fsw_filter_resets", "engine"):
        assert k in out, k
    assert out["engine"] == "compiled" and out["fsw_cycles"] == 864
    args.step_s = 0.0          # --fsw-step-s (dest: the FSWConfig field)
    with pytest.raises(BenchError, match="fsw-step-s"):
        deorbit.run(args)
