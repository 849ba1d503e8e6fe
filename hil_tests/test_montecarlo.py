"""The Table 1 Monte Carlo (bench.montecarlo): same code as the FSW, partition-independent."""
import math

import numpy as np
import pytest

from bench import montecarlo as mc
from bench.plant.libration import v_tilde
from firmware_sim.config import FSWConfig
from firmware_sim.cycle import FlightSoftware

SMALL = dict(runs=4, duration_s=60.0, seed=7, skip_s=20.0)


def test_kernel_drives_the_ekf_exactly_like_flightsoftware():
    """Feed FlightSoftware.cycle the kernel's own measurements: the estimates agree to
    rounding (same compiled predict/update; only the Python/njit drivers differ)."""
    cfg = mc.MonteCarloConfig(runs=1, duration_s=40.0, seed=3, skip_s=10.0)
    out = mc.simulate_runs(cfg, [0], parallel=False)
    meas, est = out["meas"][0], out["est"][0]
    fsw = FlightSoftware(cfg.fsw)
    for k in range(cfg.n_samples):
        r = fsw.cycle(float(k), meas[k, 0:3], meas[k, 3:6], meas[k, 6])
        # 1e-9 relative: the same floating-point operations in the same order; the slack is
        # for the measurement round trip through float64 nT
        assert np.allclose(r.x_hat, est[k], rtol=1e-9, atol=1e-14), k


def test_initial_states_respect_the_amplitude_bound_for_the_whole_run():
    """Vtilde <= 3 sin^2(30 deg) at t = 0 -> |alpha| <= 30 deg, |beta| <= 25.7 deg throughout
    (the truth is the plant's inertial integration, not the bound's own formula)."""
    cfg = mc.MonteCarloConfig(runs=6, duration_s=300.0, seed=11, fsw=FSWConfig(step_s=0.5))
    out = mc.simulate_runs(cfg, range(6), parallel=False)
    truth = out["truth"]
    w0 = cfg.fsw.omega0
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
    """With the iterated update (option), every run converges from x0 = 0, the NIS of the
    updates after the transient averages 3 (chi-square, 3 dof) within 15 % (4 runs x 40
    samples, correlated; the J2/IGRF truth vs the flight model is a real mismatch), and the
    1-sigma errors are of the order of Table 1 (within a factor 5 for the angles)."""
    # statistics from 150 s: run 2 (weakly observable geometry, see the next test) needs ~140 s
    res = mc.run_campaign(mc.MonteCarloConfig(**{**SMALL, "duration_s": 200.0, "skip_s": 150.0},
                                              fsw=FSWConfig(update_iterations=10)))
    assert res["convergence"]["unconverged_runs"] == 0
    assert res["nis_mean"] == pytest.approx(3.0, rel=0.15)
    for s in ("alpha", "beta"):
        assert res[s]["sigma_error"] < 5 * mc.PAPER_TABLE1[s]["sigma_error"]
    assert res["runs"] == 4 and res["wall_s"] > 0


def test_paper_update_can_miss_large_initial_angles_the_iterated_one_does_not():
    """Run 2 of seed 7 starts at alpha = -12 deg, beta = +18 deg: the paper's single
    linearisation at x0 = 0 locks onto wrong rates (NIS stays high, resets do not help within
    200 s); the iterated update converges, slowly here because the field geometry leaves one
    combination of alpha and beta weakly observable (docs/estimator.md, "then better")."""
    long = {**SMALL, "duration_s": 200.0}
    paper = mc.simulate_runs(mc.MonteCarloConfig(**long), [2], parallel=False)
    it = mc.simulate_runs(mc.MonteCarloConfig(**long, fsw=FSWConfig(update_iterations=10)),
                          [2], parallel=False)
    assert np.degrees(np.abs(paper["truth"][0, 0, :2])).min() > 10
    assert np.isnan(mc.convergence_time_s(paper["est"] - paper["truth"])[0])
    assert mc.convergence_time_s(it["est"] - it["truth"])[0] < 190


def test_bad_configuration_is_a_bench_error():
    from bench.errors import BenchError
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
    assert len(res["plots"]) == 4
    assert (tmp_path / "fig08_angle_errors.png").stat().st_size > 1000
    assert "montecarlo:" in out.err
