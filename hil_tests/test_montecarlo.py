"""The Table 1 Monte Carlo (bench.studies.montecarlo): same code as the FSW, partition-independent."""
import math

import numpy as np
import pytest

from bench.studies import montecarlo as mc
from bench.plant.libration import v_tilde
from firmware_sim.config import FSWConfig
from firmware_sim.cycle import FlightSoftware

SMALL = dict(runs=4, duration_s=60.0, seed=7, skip_s=20.0)


@pytest.mark.parametrize("estimator", ["robust", "paper"])
def test_kernel_runs_exactly_the_flight_software(estimator):
    """Feed FlightSoftware.cycle (edt-fsw's object) the kernel's own readings: the same step
    on the same inputs gives the same estimates and commands to the last bit."""
    cfg = mc.MonteCarloConfig(runs=1, duration_s=60.0, seed=3, skip_s=10.0,
                              fsw=FSWConfig(estimator=estimator))
    out = mc.simulate_runs(cfg, [0], parallel=False)
    meas, est = out["meas"][0], out["est"][0]
    fsw = FlightSoftware(cfg.fsw)
    for k in range(cfg.n_samples):
        r = fsw.cycle(float(k), meas[k, 0:3], meas[k, 3:6], meas[k, 6])
        np.testing.assert_array_equal(r.x_hat, est[k], err_msg=str(k))
        assert (r.switch_closed, r.reason, r.converged) == (
            out["closed"][0, k], out["reason"][0, k], out["converged"][0, k])


def test_initial_states_respect_the_amplitude_bound_for_the_whole_run():
    """Vtilde <= 3 sin^2(30 deg) at t = 0 -> |alpha| <= 30 deg, |beta| <= 25.7 deg throughout
    (the truth is the plant's inertial integration, not the bound's own formula)."""
    cfg = mc.MonteCarloConfig(runs=6, duration_s=300.0, seed=11, fsw=FSWConfig(step_s=0.5))
    out = mc.simulate_runs(cfg, range(6), parallel=False)
    truth = out["truth"]
    w0 = cfg.fsw.omega0_resolved_rad_s
    for i in range(6):
        x0 = truth[i, 0]
        assert v_tilde(*x0, w0) <= 3 * math.sin(math.radians(30)) ** 2 * (1 + 1e-3)
    # J2 makes the true orbit rate differ from w0 by ~1e-3: a 0.5 deg margin covers it
    assert np.degrees(np.abs(truth[..., 0])).max() <= 30.5
    # 4 sin^2(beta) <= Vtilde <= 0.75
    assert np.degrees(np.abs(truth[..., 1])).max() <= math.degrees(math.asin(math.sqrt(
        0.75 / 4))) + 0.5


def test_runs_do_not_depend_on_the_partition():
    cfg = mc.MonteCarloConfig(**SMALL)
    whole = mc.simulate_runs(cfg, range(4), parallel=True)
    part = mc.simulate_runs(cfg, [2, 3], parallel=False)
    assert np.array_equal(whole["est"][2:], part["est"])
    assert np.array_equal(whole["truth"][2:], part["truth"])


def test_dask_local_cluster_gives_the_same_statistics():
    pytest.importorskip("distributed")
    cfg = mc.MonteCarloConfig(**SMALL)
    local = mc.run_campaign(cfg)
    dask = mc.run_campaign(cfg, workers=2, chunk_runs=1)
    assert "LocalCluster" in dask["executed"]
    for s in mc.STATES:
        assert dask[s] == local[s]
    assert dask["convergence"] == local["convergence"]


def test_small_campaign_is_consistent():
    """With the default (robust) FSW every run converges, the NIS of the updates after the
    transient averages 3 (chi-square, 3 dof) within 15 % (4 runs x 40 samples, correlated; the
    J2/IGRF truth vs the flight model is a real mismatch), and the headline 1-sigma errors --
    every sample from 150 s, nothing selected with the truth -- are within the issue's factor
    3 of Table 1 for all four states."""
    # statistics from 150 s: run 2 (weakly observable geometry) needs ~105 s
    res = mc.run_campaign(mc.MonteCarloConfig(**{**SMALL, "duration_s": 200.0, "skip_s": 150.0}))
    assert res["convergence"]["unconverged_runs"] == 0
    assert res["nis_mean"] == pytest.approx(3.0, rel=0.15)
    for s in mc.STATES:
        assert res[s] == res["all_after_skip"][s]                 # the headline pools all
        assert res[s]["sigma_error"] < 3 * mc.PAPER_TABLE1[s]["sigma_error"]
    assert res["declared_convergence"]["false_samples"] == 0
    assert res["runs"] == 4 and res["wall_s"] > 0 and res["estimator"] == "robust"


def test_crlb_of_a_static_geometry_is_the_linear_regression_closed_form():
    """Independent check of mc_kernels.crlb_sigma: a tether at rest at alpha = beta = 0 in a
    field that does not turn, with no dynamics (w0 ~ 0, no ED torque): each angle is then
    observed alone (H_alpha = (b_t, -b_r, 0), H_beta = (-b_h, 0, b_r) at x = 0, orthogonal for
    b_h = 0) and drifts at its constant rate, so the bound is that of a straight-line fit to N
    samples of noise s / |H|, s^2 = 2 sigma^2 (Eq. 27): at the last sample
    var = s^2 / |H|^2 (4N - 2) / (N (N + 1)), and the slope's var = s^2 / |H|^2 12 / (N (N^2 - 1))."""
    from bench.studies import mc_kernels as K
    from firmware_sim import step
    n = 50
    truth = np.zeros((1, n, 4))
    meas = np.zeros((1, n, K.N_MEAS))
    b_r, b_t = 1.2e4, 3.0e4                                 # nT
    meas[0, :, K.M_SC] = (b_r, b_t, 0.0)
    cfg = step.make_config(FSWConfig(omega0_rad_s=1e-12, d_ed_m=0.0))
    out = np.zeros((1, n, 4))
    K.crlb_sigma(truth, meas, cfg, out)
    s2 = 2 * (50e-9) ** 2
    for j, h2 in ((0, (b_r ** 2 + b_t ** 2) * 1e-18), (1, b_r ** 2 * 1e-18)):
        angle = math.sqrt(s2 / h2 * (4 * n - 2) / (n * (n + 1)))
        rate = math.sqrt(s2 / h2 * 12 / (n * (n * n - 1)))
        # rel 1e-6: w0 = 1e-12 rad/s leaves terms ~1e-24 in F
        assert out[0, -1, j] == pytest.approx(angle, rel=1e-6)
        assert out[0, -1, j + 2] == pytest.approx(rate, rel=1e-6)
    assert np.all(np.isinf(out[0, 0]))                     # one sample: four states unknown


def test_bad_configuration_is_a_bench_error():
    from bench.errors import BenchError
    with pytest.raises(Exception, match="estimator"):
        FSWConfig(estimator="magic").validate()
    with pytest.raises(BenchError, match="truth step must divide 1 s"):
        mc.MonteCarloConfig(truth_step_s=0.3).validate()
    with pytest.raises(BenchError, match="--runs"):
        mc.MonteCarloConfig(runs=0).validate()


def test_cli_json_is_exactly_one_object(capsys, tmp_path):
    import json

    from bench.cli import main
    rc = main(["montecarlo", "--runs", "2", "--duration", "30", "--skip", "5", "--json",
               "--plot", str(tmp_path)])
    out = capsys.readouterr()
    assert rc == 0
    res = json.loads(out.out)          # exactly one JSON document on stdout
    assert set(mc.STATES) <= set(res) and res["runs"] == 2
    assert {"mean_error", "sigma_error"} <= set(res["alpha"])
    assert "wall_s" in res and "convergence_s" in res
    # the keys the issue keeps, and the labelled secondary pool
    assert {"max", "unconverged_runs"} <= set(res["convergence"])
    assert set(mc.STATES) <= set(res["all_after_skip"]) and set(mc.STATES) <= set(
        res["converged_subset"])
    assert "SELECTED WITH THE TRUTH" in res["statistics"]
    assert len(res["plots"]) == 4
    assert (tmp_path / "fig08_angle_errors.png").stat().st_size > 1000
    assert "montecarlo:" in out.err
